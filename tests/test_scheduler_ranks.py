"""The scheduler's kept ranks and counters against a brute-force reading of its queues.

The lease path keeps one heap of job ranks per trial kind and counters of queued trials and
open groups, instead of scanning every active job on each lease. Random sequences of what the
driver does (new jobs and trials, lease batches of several kinds, results, lost trials,
expiry, dead workers, finished jobs) must leave them saying what a scan of the queues says,
and every batch must start with the job a scan ranks best.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrator.scheduler import Scheduler

KINDS = ("a", "b")
WORKERS = ("w1", "w2", "w3")

op = st.one_of(
    st.tuples(st.just("add"), st.integers(0, 2), st.sampled_from(KINDS), st.integers(1, 6),
              st.booleans()),
    st.tuples(st.just("lease"), st.sampled_from(WORKERS),
              st.sets(st.sampled_from(KINDS), min_size=1), st.integers(1, 3),
              st.integers(1, 3)),
    st.tuples(st.just("result"), st.integers(0, 10 ** 6)),
    st.tuples(st.just("close"), st.integers(0, 10 ** 6)),
    st.tuples(st.just("expire"), st.floats(0, 40)),
    st.tuples(st.just("dead"), st.sampled_from(WORKERS)),
    st.tuples(st.just("finish"), st.integers(0, 2)),
)


def scanned_queue(s: Scheduler, kinds: set[str] | None) -> int:
    return sum(q.pending_count(kinds) for q in s._jobs.values())


def best_ranked(s: Scheduler, kinds: set[str]) -> set[str]:
    """The jobs a scan ranks first for a batch of `kinds`: fewest leased, then served
    longest ago (ties broken by id)."""
    ranks = [(q.leased, q.last_served, j) for j, q in s._jobs.items() if q.pending_count(kinds)]
    return {min(ranks)[2]} if ranks else set()


@settings(max_examples=500, deadline=None)
@given(st.lists(op, min_size=1, max_size=60))
def test_kept_ranks_and_counters_match_a_scan_of_the_queues(ops: list[tuple]) -> None:
    s = Scheduler()
    held: list[tuple[str, str, str, int]] = []  # (job, trial, worker, attempt) on lease
    counter = 0
    for o in ops:
        if o[0] == "add":
            _, j, kind, n, grouped = o
            job = f"j{j}"
            s.add_job(job, lease_s=10.0)
            ids = [f"t{counter + i}" for i in range(n)]
            counter += n
            s.add(job, [(t, kind, "{}") for t in ids],
                  groups={t: f"g{counter}" for t in ids} if grouped else None)
        elif o[0] == "lease":
            _, worker, kinds, n, workers = o
            expected = best_ranked(s, kinds)
            grants = s.lease(worker, kinds, n, 0.0, workers=workers)
            assert {g.job_id for g in grants[:1]} == expected
            held += [(g.job_id, g.trial_id, worker, g.attempt) for g in grants]
        elif o[0] in ("result", "close") and held:
            job, trial, worker, attempt = held.pop(o[1] % len(held))
            if o[0] == "result":
                s.accept(job, trial, worker, attempt)
            else:
                s.close(job, trial)
        elif o[0] == "expire":
            s.expire(o[1])
        elif o[0] == "dead":
            s.release_worker(o[1])
        elif o[0] == "finish":
            s.remove_job(f"j{o[1]}")
        assert s.queued_total() == scanned_queue(s, None)
        for kinds in ({"a"}, {"b"}, set(KINDS)):
            assert s.queued_total(kinds) == scanned_queue(s, kinds)
        assert s._groups == sum(len(q.groups) for q in s._jobs.values())
        for j, q in s._jobs.items():  # every job with queued work of a kind is in its heap
            for kind, ids in q.pending.items():
                if ids:
                    assert (*q.rank, j) in s._ranked[kind] and q.ranked[kind] == q.rank


def test_a_lease_costs_the_same_with_many_jobs_waiting_on_other_kinds() -> None:
    """A worker of a rare kind finds its one job among 5,000 of another kind without passing
    over them, and a batch passes over at most `PASS` jobs whose group does not fit."""
    s = Scheduler()
    for j in range(5000):
        s.add_job(f"es{j:04d}", lease_s=10.0)
        s.add(f"es{j:04d}", [(f"t{k}", "es_trial", "{}") for k in range(3)],
              groups={f"t{k}": "g" for k in range(3)})
    s.add_job("push", lease_s=10.0)
    s.add("push", [("p", "novelty_push", "{}")])
    assert [g.job_id for g in s.lease("w", {"novelty_push"}, 8, 0.0)] == ["push"]
    grants = s.lease("w", {"es_trial"}, 8, 0.0)  # two groups of 3, then room for 2 only
    assert [g.job_id for g in grants] == ["es0000"] * 3 + ["es0001"] * 3
    assert [g.job_id for g in s.lease("w", {"es_trial"}, 2, 0.0)] == ["es0002", "es0002"]
