"""Batched dispatch keeps the delivery promise: a trial is counted once, from its live lease.

The test plays a worker on the real bus (a session with a liveliness token, leasing batches and
putting result batches), so it can hold a batch, die with it, or send forged and late results;
the orchestrator, router and store are real processes or an in-process `Orchestrator`.
"""

from __future__ import annotations

import signal
import sqlite3
import threading
import time
from pathlib import Path

import pytest

from bus import open_session, request
from bus.shards import Shard
from client import Client, DexlabError
from dexlab.stack import Stack
from orchestrator.driver import DriverConfig
from orchestrator.service import Orchestrator, OrchestratorConfig
from schemas.codec import encode
from schemas.errors import ErrorCode
from schemas.jobs import JobEvent
from schemas.keys import Keys
from schemas.null import NullJob, NullTrialResult
from schemas.trials import Lease, LeaseReply, LeaseRequest, TrialOutcome, TrialOutcomes
from tests.test_faults import until


class PlayedWorker:
    """A worker played by the test: leases batches and puts what the test decides."""

    def __init__(self, endpoint: str, keys: Keys, name: str) -> None:
        self.session = open_session(endpoint)
        self.keys = keys
        self.name = name
        self.token = self.session.liveliness().declare_token(keys.worker(name))

    def lease(self, n: int, wait_s: float = 0.0) -> list[Lease]:
        ask = LeaseRequest(worker_id=self.name, kinds=["null"], max_trials=n, wait_s=wait_s)
        return request(self.session, self.keys.lease, ask, LeaseReply, timeout=10).leases

    def outcome(self, lease: Lease, **override) -> TrialOutcome:
        fields = dict(job_id=lease.job_id, trial_id=lease.trial_id, worker_id=self.name,
                      attempt=lease.attempt, result=NullTrialResult(echo=lease.request.seed))
        return TrialOutcome(**{**fields, **override})

    def put(self, outcomes: list[TrialOutcome]) -> None:
        job_id = outcomes[0].job_id
        self.session.put(self.keys.trial_results(job_id),
                         encode(TrialOutcomes(job_id=job_id, outcomes=outcomes)))

    def die(self) -> None:
        self.token.undeclare()
        self.session.close()


@pytest.fixture
def services(tmp_path: Path, endpoint: str):
    """Router and store processes; the test starts orchestrators in-process."""
    st = Stack(data_dir=tmp_path / "data", endpoint=endpoint, workers=0, prefix="dexlab/batch",
               services_in_process=True)
    st.start_router()
    st.start_store()
    session = open_session(endpoint)
    made: list[Orchestrator] = []

    def orchestrator(**driver) -> Orchestrator:
        cfg = OrchestratorConfig(data_dir=st.data_dir, keys=st.keys,
                                 driver=DriverConfig(**{"worker_grace_s": 0.2, **driver}))
        made.append(Orchestrator(session, cfg).start())
        st.wait_ready(timeout=30)  # its queryables have reached the router
        return made[-1]

    yield st, orchestrator
    for orch in made:
        orch.stop()
    session.close()
    st.stop()


def counted(data_dir: Path, job_id: str, db: str = "orchestrator.sqlite") -> dict[str, int]:
    """Trials of a job by state, from the orchestrator's SQLite."""
    with sqlite3.connect(data_dir / db) as c:
        return dict(c.execute("SELECT state, COUNT(*) FROM trials WHERE job_id=? GROUP BY state",
                              (job_id,)).fetchall())


def recorded_attempts(data_dir: Path, job_id: str) -> dict[str, int]:
    """Each leased trial's recorded attempt number (written by a commit or by a tick once
    `DriverConfig.record_leases_s` passed)."""
    with sqlite3.connect(data_dir / "orchestrator.sqlite") as c:
        return dict(c.execute("SELECT trial_id, attempts FROM trials WHERE job_id=? AND "
                              "attempts > 0", (job_id,)).fetchall())


def test_a_batch_counts_each_trial_once_and_only_from_its_live_lease(services):
    st, orchestrator = services
    orchestrator()
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=8, width=8))
        w = PlayedWorker(st.endpoint, st.keys, "w1")
        leases = w.lease(8)
        assert len(leases) == 8 and len({le.trial_id for le in leases}) == 8
        assert w.lease(8) == []  # all eight are out on lease
        forged = [w.outcome(leases[0], attempt=2), w.outcome(leases[1], worker_id="w-other"),
                  w.outcome(leases[2], result=None, error="x", job_id=job.id, attempt=0)]
        w.put(forged)
        time.sleep(0.3)
        assert job.status().trials_done + job.status().trials_failed == 0
        good = [w.outcome(le) for le in leases]
        w.put([*good[:3], *good[:3]])  # duplicates inside one batch
        w.put(good)  # and again, with the rest
        status = job.wait(timeout=30)
        w.put(good)  # after the end: nothing more is counted
        time.sleep(0.3)
        status = job.status()
        assert status.state == "done" and status.trials_done == 8 and status.trials_failed == 0
        assert status.result == {"trials": 8, "failed": 0}
        assert counted(st.data_dir, job.id) == {"done": 8}
        w.die()


def test_a_worker_that_dies_holding_a_batch_has_every_trial_reissued(services):
    st, orchestrator = services
    orchestrator()
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=6, width=6))
        w1 = PlayedWorker(st.endpoint, st.keys, "w1")
        held = w1.lease(6)
        assert len(held) == 6
        late = [w1.outcome(le) for le in held]
        w1.die()
        w2 = PlayedWorker(st.endpoint, st.keys, "w2")
        again: list[Lease] = []
        until(lambda: again.extend(w2.lease(6)) or len(again) == 6, 10,
              "the dead worker's batch was not re-issued")
        assert {le.trial_id for le in again} == {le.trial_id for le in held}
        assert all(le.attempt == 2 for le in again)
        w2.put(late)  # the dead worker's results, delivered late: not counted
        time.sleep(0.3)
        assert job.status().trials_done == 0
        w2.put([w2.outcome(le) for le in again])
        status = job.wait(timeout=30)
        assert status.state == "done" and status.trials_done == 6
        assert counted(st.data_dir, job.id) == {"done": 6}
        w2.die()


def test_a_worker_whose_token_went_is_leased_nothing_parked_or_asking(services):
    st, orchestrator = services
    orchestrator()
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        w1 = PlayedWorker(st.endpoint, st.keys, "w1")
        parked: list[list[Lease]] = []
        asking = threading.Thread(target=lambda: parked.append(w1.lease(6, wait_s=5.0)))
        asking.start()  # parked: there is no work yet
        time.sleep(0.5)
        w1.token.undeclare()  # its token goes while its query is parked (a SIGKILLed worker)
        time.sleep(0.5)
        job = dx.submit(NullJob(trials=6, width=6))
        asking.join(timeout=10)
        assert parked == [[]]  # answered 'none' when the token went, not served the new work
        assert w1.lease(6) == []  # and a query that still comes from it gets nothing
        w2 = PlayedWorker(st.endpoint, st.keys, "w2")
        got: list[Lease] = []
        until(lambda: got.extend(w2.lease(6)) or len(got) == 6, 10, "w2 was not leased the job")
        assert all(le.attempt == 1 for le in got)  # none waited out a lease on the gone worker
        w2.put([w2.outcome(le) for le in got])
        assert job.wait(timeout=30).trials_done == 6
        w1.session.close()
        w2.die()


def test_a_trial_that_loses_every_lease_fails_with_the_reason_and_the_job_goes_on(services):
    st, orchestrator = services
    orchestrator(max_attempts=2, tick_s=0.02)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=3, width=2, lease_s=0.2))
        w = PlayedWorker(st.endpoint, st.keys, "w1")
        first = w.lease(2)
        assert len(first) == 2
        again: list[Lease] = []  # each lease runs out unanswered; the second is the last
        until(lambda: again.extend(w.lease(2)) or len(again) == 2, 10, "no second lease")
        assert all(le.attempt == 2 for le in again)
        last: list[Lease] = []  # the job goes on: its third trial, and only that, comes next
        until(lambda: last.extend(w.lease(2)) or len(last) >= 1, 10, "no third trial")
        assert [le.trial_id for le in last] == ["t2"] and last[0].attempt == 1
        w.put([w.outcome(last[0])])
        status = job.wait(timeout=30)
        assert status.state == "done" and (status.trials_done, status.trials_failed) == (1, 2)
        assert status.result == {"trials": 3, "failed": 2}
        with sqlite3.connect(st.data_dir / "orchestrator.sqlite") as c:
            errors = dict(c.execute("SELECT trial_id, error FROM trials WHERE job_id=?",
                                    (job.id,)).fetchall())
        assert errors == {"t0": "lost 2 leases (dead or frozen workers)",
                          "t1": "lost 2 leases (dead or frozen workers)", "t2": None}
        w.die()


def test_results_the_orchestrator_never_committed_are_simply_rerun(tmp_path, endpoint):
    st = Stack(data_dir=tmp_path / "data", endpoint=endpoint, workers=0, prefix="dexlab/batch",
               services_in_process=True, processes=("orchestrator",))
    with st, Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=6, width=6, group=3))
        w = PlayedWorker(st.endpoint, st.keys, "w1")
        first = w.lease(6)
        assert [le.group for le in first] == ["g0"] * 3 + ["g1"] * 3
        until(lambda: recorded_attempts(st.data_dir, job.id) == {
            le.trial_id: 1 for le in first}, 20, "the lease attempts were never recorded")
        st.kill("orchestrator", signal.SIGSTOP)
        w.put([w.outcome(le) for le in first])  # arrives, never committed
        time.sleep(0.2)
        st.kill("orchestrator", signal.SIGKILL)
        st.start_orchestrator()
        st.wait_ready(timeout=60, workers=0)
        resumed = job.status()  # what the killed orchestrator left: its results uncounted
        assert (resumed.state, resumed.trials_done) == ("running", 0), resumed
        again: list[Lease] = []
        until(lambda: again.extend(w.lease(6)) or len(again) == 6, 20,
              "the resumed orchestrator did not re-issue the uncommitted trials")
        assert {le.trial_id for le in again} == {le.trial_id for le in first}
        assert all(le.attempt == 2 for le in again)
        assert {(le.trial_id, le.group) for le in again} == {  # groups are stored too
            (le.trial_id, le.group) for le in first}
        w.put([w.outcome(le) for le in first])  # the first attempt's results: stale now
        w.put([w.outcome(le) for le in again])
        status = job.wait(timeout=30)
        assert status.state == "done" and status.trials_done == 6
        assert counted(st.data_dir, job.id) == {"done": 6}
        w.die()


def test_a_group_goes_whole_to_one_worker_and_its_chain_goes_on_once_all_of_it_is_told(
        services):
    st, orchestrator = services
    orchestrator()
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=9, width=6, group=3))  # two chains of 3-trial groups
        w = PlayedWorker(st.endpoint, st.keys, "w1")
        first = w.lease(5)  # g1 (3 more) does not fit in what is left: it waits
        assert [(le.trial_id, le.group) for le in first] == [(f"t{i}", "g0") for i in range(3)]
        second = w.lease(5)
        assert [le.group for le in second] == ["g1"] * 3
        w.put([w.outcome(le) for le in first[:2]])
        time.sleep(0.3)
        assert w.lease(5) == []  # the chain waits on all of g0
        w.put([w.outcome(first[2])])
        third: list[Lease] = []
        until(lambda: third.extend(w.lease(5)) or third, 10, "g0's chain asked nothing more")
        assert [(le.trial_id, le.group) for le in third] == [(f"t{i}", "g2") for i in (6, 7, 8)]
        w.put([w.outcome(le) for le in second + third])
        status = job.wait(timeout=30)
        assert (status.state, status.trials_done) == ("done", 9)
        assert counted(st.data_dir, job.id) == {"done": 9}
        w.die()


def test_many_quick_trials_through_real_workers_are_each_counted_once(stack_factory):
    st = stack_factory(workers=2)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        jobs = [dx.submit(NullJob(trials=1500, width=200, fail_every=100)) for _ in range(2)]
        for job in jobs:
            status = job.wait(timeout=120)
            assert status.state == "done", status.error
            assert (status.trials_done, status.trials_failed) == (1485, 15)
            assert counted(st.data_dir, job.id) == {"done": 1485, "failed": 15}


def test_progress_events_of_a_fast_job_are_held_to_one_per_interval(stack_factory):
    st = stack_factory(workers=2)
    events: list[JobEvent] = []
    with open_session(st.endpoint) as session, Client(connect=st.endpoint,
                                                      prefix=st.prefix) as dx:
        sub = session.declare_subscriber(
            st.keys.all_job_events,
            lambda s: events.append(JobEvent.model_validate_json(s.payload.to_bytes())))
        time.sleep(0.3)
        t0 = time.monotonic()
        job = dx.submit(NullJob(trials=3000, width=64))
        assert job.wait(timeout=120).state == "done"
        until(lambda: events and events[-1].type == "done", 10, "the done event never came")
        elapsed = time.monotonic() - t0
        sub.undeclare()
    seqs = [e.seq for e in events]
    assert seqs == sorted(set(seqs))  # in order, none twice
    progress = [e for e in events if e.type == "progress"]
    assert len(progress) <= elapsed / DriverConfig.progress_s + 3
    assert seqs[-1] > len(events)  # some were held and replaced by later ones
    assert [e.progress.done for e in progress] == sorted(e.progress.done for e in progress)
    assert events[-1].progress.done == events[-1].progress.total == 3000


def test_two_shards_one_worker_and_three_jobs(stack_factory):
    st = stack_factory(workers=1, orchestrators=2)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        jobs = [dx.submit(NullJob(trials=300, width=32)) for _ in range(3)]
        while len({Shard.of(j.id, 2) for j in jobs}) < 2:  # make sure both shards own jobs
            jobs.append(dx.submit(NullJob(trials=300, width=32)))
        for job in jobs:
            status = job.wait(timeout=120)
            assert status.state == "done" and status.trials_done == 300
            own = f"orchestrator-{Shard.of(job.id, 2)}of2.sqlite"
            other = f"orchestrator-{1 - Shard.of(job.id, 2)}of2.sqlite"
            assert counted(st.data_dir, job.id, own) == {"done": 300}
            assert counted(st.data_dir, job.id, other) == {}
        assert {j.job_id for j in dx.jobs()} == {j.id for j in jobs}
        with pytest.raises(DexlabError) as err:
            dx.job("j-000000000000").status()
        assert err.value.code == ErrorCode.NOT_FOUND
        running = dx.submit(NullJob(trials=10**6, width=8))
        assert running.cancel().state == "cancelled"
        assert running.status().state == "cancelled"
