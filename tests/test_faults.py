"""Faults during a job: a frozen worker, a store restart under load, a router restart.

Each job ends done with every trial counted once (status, SQLite and MCAP agree), and nothing
the store acknowledged is lost. A worker SIGKILLed mid-trial and an orchestrator restarted
mid-job are in test_jobs_bus.py; a cut network link is in test_multihost.py.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable

import pytest

from bus import request
from client import Client, DexlabError
from dexlab.stack import Stack
from schemas.codec import decode
from schemas.es import EsTableJob
from schemas.es_lookup import EsLookupQuery
from schemas.jobs import JobState, JobStatus
from schemas.store import Primitive, PutReply
from schemas.trials import TrialOutcome, TrialOutcomes
from services.recorder_files import summarize
from tests.test_jobs_bus import assert_counted_once, small_table, trial_rows
from tests.test_store import es_primitive as _es_primitive


def es_primitive(i: int, table: str) -> Primitive:
    """Test primitive `i` of `table`, with an id unique across tables."""
    return _es_primitive(i, table).model_copy(update={"id": f"{table}.{i}"})


def long_table(generations: int, lease_s: float = 30.0) -> EsTableJob:
    """The 2 x 2 test table, run for exactly `generations` (no entry stops early)."""
    spec = small_table(generations)
    optimizer = spec.optimizer.model_copy(update={"threshold": -1e-9})
    return spec.model_copy(update={"optimizer": optimizer, "lease_s": lease_s})


def until(condition: Callable[[], bool], timeout: float, what: str) -> None:
    """Wait for `condition`, failing the test with `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what} (not within {timeout} s)")
        time.sleep(0.05)


def wait_through_outages(dx: Client, job_id: str, timeout: float) -> JobStatus:
    """Poll a job's status until it is final, riding out moments when nothing answers."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            status = dx.job(job_id).status(timeout=2.0)
            if status.state.final:
                return status
        except DexlabError:
            pass
        time.sleep(0.2)
    pytest.fail(f"job {job_id} did not finish within {timeout} s")


def freeze_holding_a_lease(st: Stack, job_id: str, mark: str) -> set[tuple[str, int]]:
    """SIGSTOP worker-1 at a moment it holds leases of the job; those (trial, attempt)s."""
    for _ in range(300):
        st.kill("worker-1", signal.SIGSTOP)
        time.sleep(0.03)
        held = {(r[0], r[2]) for r in trial_rows(st.data_dir, job_id)
                if r[1] == "pending" and mark in (r[3] or "")}
        if held:
            return held  # the batch it holds (one running, the rest queued)
        st.kill("worker-1", signal.SIGCONT)
        time.sleep(0.01)
    pytest.fail("worker-1 never held a lease")


@pytest.mark.slow(15)
def test_frozen_worker_loses_its_lease_and_its_late_result_is_dropped(stack_factory):
    st = stack_factory(workers=2)
    frozen = st.procs["worker-1"]
    mark = f"-{frozen.pid}-"
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(long_table(40, lease_s=1.5))
        until(lambda: job.status().trials_done >= 4, 60, "the job never started")
        held: set[tuple[str, int]] = set()  # (trial id, attempt) the frozen worker held
        late: list[TrialOutcome] = []
        sub = dx.session.declare_subscriber(
            dx.keys.trial_results(job.id),
            lambda s: late.extend(o for o in decode(TrialOutcomes, s.payload.to_bytes()).outcomes
                                  if (o.trial_id, o.attempt) in held and mark in o.worker_id))
        # Frozen while its lease reply was still on the wire, a worker never runs those trials
        # (its query timed out meanwhile): that is a fault lost cleanly, and it freezes again.
        for _freeze in range(3):
            held.update(freeze_holding_a_lease(st, job.id, mark))
            time.sleep(3.5)  # past the 1.5 s lease, short of zenoh's own link lease
            st.kill("worker-1", signal.SIGCONT)
            deadline = time.monotonic() + 20
            while not late and time.monotonic() < deadline:
                time.sleep(0.05)
            if late:
                break
        else:
            pytest.fail("the frozen worker's result never arrived after 3 freezes")
        sub.undeclare()
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE, status.error
        rows = {r[0]: r for r in trial_rows(st.data_dir, job.id)}
        for o in late:
            row = rows[o.trial_id]
            assert row[1] == "done" and row[2] > o.attempt  # re-issued, then counted ...
            assert mark not in row[3]  # ... from the other worker, not the late one
        assert_counted_once(st, dx, job.id)
        path = st.data_dir / "records" / f"{job.id}.mcap"
        until(lambda: path.exists() and summarize(path)["finished"], 20,
              "the job's recording was never finished")
        record = summarize(path)
        assert record["channels"]["/trials/result"] > status.trials_done + status.trials_failed


@pytest.mark.slow(10)
def test_store_restart_under_writes_and_lookups_loses_nothing_acknowledged(stack_factory):
    st = stack_factory(processes=("store",), workers=1)
    stop = threading.Event()
    acked: list[int] = []
    answers: list[list[float]] = []
    lookup_errors: list[str] = []
    query = EsLookupQuery(table="lk", hand_config=[0.15] * 16, goal=[1.5, 0, 0, 0, 0, 0])

    def writer() -> None:
        with Client(connect=st.endpoint, prefix=st.prefix, timeout=2.0) as c:
            i = 0
            while not stop.is_set():
                try:
                    request(c.session, c.keys.store("put"), es_primitive(i, "w"), PutReply,
                            timeout=2.0)
                except DexlabError:
                    time.sleep(0.05)  # the store is down: retry the same (idempotent) put
                    continue
                acked.append(i)
                i += 1

    def reader() -> None:
        with Client(connect=st.endpoint, prefix=st.prefix, timeout=2.0) as c:
            while not stop.is_set():
                try:
                    answers.append(c.store.lookup(query).command)
                except DexlabError as exc:
                    lookup_errors.append(str(exc))
                    time.sleep(0.05)

    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        for i in range(4):
            request(dx.session, dx.keys.store("put"), es_primitive(i, "lk"), PutReply)
        expected = dx.store.lookup(query).command
        threads = [threading.Thread(target=fn) for fn in (writer, reader)]
        for t in threads:
            t.start()
        job = dx.submit(small_table(generations=3))
        until(lambda: len(acked) >= 50, 60, "the writer never got going")
        st.kill("store", signal.SIGKILL)
        acked_before_kill = len(acked)
        time.sleep(2.0)
        st.start_store()
        st.wait_ready(timeout=30)
        served_before = len(answers)
        time.sleep(1.0)
        stop.set()
        for t in threads:
            t.join(timeout=10)
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE, status.error
        assert len(dx.store.list(table="t")) == 4  # the job's primitives waited in its outbox
        assert len(acked) > acked_before_kill  # writes went on after the restart
        stored = {p.id: p for p in dx.store.list(table="w", limit=100_000)}
        for i in acked:  # nothing acknowledged is lost, and it reads back as written
            want = es_primitive(i, "w")
            got = stored[want.id]
            assert got.data == want.data and got.quality == want.quality
        assert len(answers) > served_before  # lookups came back by themselves ...
        assert all(a == expected for a in answers)  # ... and every answer was the right one
        assert lookup_errors  # the outage was seen (so the test did cut the store)
        assert_counted_once(st, dx, job.id)


@pytest.mark.slow(10)
def test_router_restart_services_reconnect_by_themselves(stack_factory):
    st = stack_factory(workers=2, router_in_process=False)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(long_table(30, lease_s=3.0))
        until(lambda: job.status().trials_done >= 6, 60, "the job never started")
        st.kill("router", signal.SIGKILL)
        done_at_kill = len([r for r in trial_rows(st.data_dir, job.id) if r[1] == "done"])
        time.sleep(1.0)
        st.start_router()
        status = wait_through_outages(dx, job.id, timeout=120)
        assert status.state == JobState.DONE, status.error
        rows = trial_rows(st.data_dir, job.id)
        assert len([r for r in rows if r[1] == "done"]) > done_at_kill
        assert all(r[1] in ("done", "failed") for r in rows)
        assert status.trials_done + status.trials_failed == len(rows)  # each counted once
        assert len(dx.store.list(table="t")) == 4
        record = st.data_dir / "records" / f"{job.id}.mcap"
        deadline = time.monotonic() + 10
        while not summarize(record)["finished"] and time.monotonic() < deadline:
            time.sleep(0.1)
        assert summarize(record)["final_state"] == "done"  # the recorder reconnected too
        st.wait_ready(timeout=30)  # and both workers are back
