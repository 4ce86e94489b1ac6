"""Lease bookkeeping: fair shares across jobs, batches, kinds, expiry, dead workers, acceptance."""

from __future__ import annotations

from orchestrator.scheduler import Scheduler


def queued(s: Scheduler, job: str, ids: list[str], kind: str = "k") -> None:
    s.add_job(job, lease_s=30.0)
    s.add(job, [(t, kind, "{}") for t in ids])


def test_a_batch_alternates_between_jobs_whatever_their_sizes():
    s = Scheduler()
    queued(s, "big", [f"b{i}" for i in range(10)])
    queued(s, "small", [f"s{i}" for i in range(3)])
    grants = s.lease("w", {"k"}, 6, 0.0)
    assert [g.job_id for g in grants].count("big") == 3 == [g.job_id for g in grants].count(
        "small")
    assert [g.trial_id for g in grants if g.job_id == "big"] == ["b0", "b1", "b2"]
    assert len(s.lease("w", {"k"}, 100, 0.0)) == 7 and s.queued_total() == 0


def test_kinds_filter_and_attempts_count_up_from_a_resumed_trial():
    s = Scheduler()
    s.add_job("j", lease_s=5.0)
    s.add("j", [("a", "dmp_exec", "{}"), ("b", "es_trial", "{}")], attempts={"a": 2})
    assert [g.trial_id for g in s.lease("w", {"es_trial"}, 8, 0.0)] == ["b"]
    assert s.lease("w", {"es_trial"}, 8, 0.0) == []
    (g,) = s.lease("w", {"dmp_exec"}, 8, 0.0)
    assert (g.trial_id, g.attempt, g.deadline) == ("a", 3, 5.0)
    assert sorted(s.take_granted()) == [("j", "a", 3, "w"), ("j", "b", 1, "w")]
    assert s.take_granted() == []


def test_expired_and_dead_workers_leases_go_back_to_the_front():
    s = Scheduler()
    s.add_job("j", lease_s=5.0)
    s.add("j", [(t, "k", "{}") for t in ("t1", "t2", "t3")])
    s.lease("w1", {"k"}, 1, 0.0)
    s.lease("w2", {"k"}, 1, 6.0)
    assert s.expire(now=10.0) == [("j", "t1", 1)]
    assert s.release_worker("w2") == [("j", "t2", 1)]
    assert s.open_trials("j") == 3 and s.queued_total() == 3
    assert s.lease("w3", {"k"}, 1, 11.0)[0].trial_id == "t2"  # re-issues come before new work
    s.remove_job("j")
    assert s.lease("w3", {"k"}, 1, 11.0) == [] and s.queued_total() == 0


def test_a_result_counts_once_and_only_from_the_live_lease():
    s = Scheduler()
    queued(s, "j", ["t1", "t2"])
    s.lease("w1", {"k"}, 2, 0.0)
    assert s.accept("j", "t1", "w2", 1) is None  # another worker
    assert s.accept("j", "t1", "w1", 2) is None  # another attempt
    assert s.accept("j", "t1", "w1", 1) == "k"
    assert s.accept("j", "t1", "w1", 1) is None  # a duplicate
    s.release_worker("w1")
    assert s.accept("j", "t2", "w1", 1) is None  # revoked: its worker died
    (g,) = s.lease("w2", {"k"}, 1, 0.0)
    assert s.accept("j", "t2", "w2", g.attempt) == "k" and s.open_trials("j") == 0


def test_after_a_restart_the_last_recorded_attempt_counts():
    s = Scheduler()
    s.add_job("j", lease_s=30.0)
    s.add("j", [("t", "k", "{}")], attempts={"t": 3}, holders={"t": "w-old"})
    assert s.accept("j", "t", "w-old", 2) is None
    assert s.accept("j", "t", "w-forger", 3) is None  # the attempt, but not its worker
    assert s.accept("j", "t", "w-old", 3) == "k"
    assert s.queued_total() == 0 and s.lease("w", {"k"}, 1, 0.0) == []


def test_results_count_only_from_a_granted_lease():
    """Forged results for queued, leased-elsewhere, finished and unknown trials count nothing."""
    s = Scheduler()
    s.add_job("j", lease_s=30.0)
    s.add("j", [(f"t{i}", "k", "{}") for i in range(4)])
    assert all(s.accept("j", f"t{i}", "w1", a) is None for i in range(4) for a in (0, 1, 2))
    (g,) = s.lease("w1", {"k"}, 1, 0.0)
    assert s.accept("j", g.trial_id, "w-forger", g.attempt) is None  # leased elsewhere
    assert s.accept("j", g.trial_id, "w1", g.attempt) == "k"
    assert s.accept("j", g.trial_id, "w1", g.attempt) is None  # finished
    assert s.accept("j", "t-unknown", "w1", 1) is None and s.accept("j-x", "t0", "w1", 1) is None
    assert s.queued_total() == 3  # the queued trials are still to run
    s.add("j", [("r", "k", "{}")], attempts={"r": 2})  # resumed, its worker not recorded
    assert s.accept("j", "r", "w1", 2) is None


def test_fair_share_counts_what_each_worker_already_holds():
    s = Scheduler()
    queued(s, "j", [f"t{i}" for i in range(12)])
    assert s.fair_share("a", {"k"}, workers=2) == 6
    s.lease("a", {"k"}, 6, 0.0)
    assert s.fair_share("a", {"k"}, workers=2) == 0  # a holds its half; b gets the rest
    assert s.fair_share("b", {"k"}, workers=2) == 6
    s.lease("b", {"k"}, 6, 0.0)
    assert s.fair_share("b", {"k"}, workers=2) == 0  # nothing queued
    s.add("j", [("t12", "k", "{}")])
    assert s.fair_share("c", {"k"}, workers=3) == 5  # a newcomer holding nothing
    assert s.fair_share("a", {"k"}, workers=1) == 7
    s.release_worker("a")
    assert s.fair_share("a", {"k"}, workers=2) == 7


def test_a_closed_trial_leaves_its_queue_even_after_its_lease_was_requeued():
    s = Scheduler()
    s.add_job("j", lease_s=1.0)
    s.add("j", [("t1", "k", "{}"), ("t2", "k", "{}")])
    s.lease("w", {"k"}, 2, 0.0)
    assert sorted(t for _, t, _ in s.expire(now=5.0)) == ["t1", "t2"]  # both re-queued
    s.close("j", "t1")  # out of attempts: it must not be leased again
    assert s.queued_total() == 1 and s.open_trials("j") == 1
    assert [g.trial_id for g in s.lease("w", {"k"}, 8, 6.0)] == ["t2"]


def grouped(s: Scheduler, job: str, groups: dict[str, int]) -> None:
    """Queue `groups` (name: size) of a job, each group's trials in a row."""
    s.add_job(job, lease_s=30.0)
    trials = [(f"{g}-{i}", "k", "{}") for g, n in groups.items() for i in range(n)]
    s.add(job, trials, groups={t: t.split("-")[0] for t, _, _ in trials})


def test_one_worker_gets_whole_groups_and_a_group_that_does_not_fit_waits():
    s = Scheduler()
    grouped(s, "j", {"a": 3, "b": 3})
    grants = s.lease("w", {"k"}, 5, 0.0, workers=1)
    assert [(g.trial_id, g.group) for g in grants] == [("a-0", "a"), ("a-1", "a"), ("a-2", "a")]
    assert [g.trial_id for g in s.lease("w", {"k"}, 2, 0.0, workers=1)] == ["b-0", "b-1"]
    queued(s, "other", ["x"])  # a job of ungrouped trials fills the room a group left
    assert [g.trial_id for g in s.lease("w", {"k"}, 8, 0.0, workers=1)] == ["x", "b-2"]


def test_with_fewer_than_two_groups_a_worker_each_group_is_split_among_workers():
    s = Scheduler()
    grouped(s, "j", {"a": 3, "b": 3})
    first = s.lease("w1", {"k"}, 6, 0.0, workers=2)
    assert [g.trial_id for g in first] == ["a-0", "a-1", "b-0", "b-1"]
    assert [g.trial_id for g in s.lease("w2", {"k"}, 6, 0.0, workers=2)] == ["a-2", "b-2"]
    for t, w in [("a-0", "w1"), ("a-1", "w1"), ("a-2", "w2")]:
        assert s.accept("j", t, w, 1) == "k"
    grouped(s, "j2", {"c": 4, "d": 4, "e": 4, "f": 4})  # 5 open groups: no need to split
    assert [g.group for g in s.lease("w1", {"k"}, 8, 0.0, workers=2)] == ["c"] * 4 + ["d"] * 4
