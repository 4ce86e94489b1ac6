"""Jobs through the real bus: router, orchestrator, store, recorder and worker processes.

Each test runs real ES trials (MuJoCo) on real workers, on its own loopback port, and checks
the delivery promise: every trial executed at least once and counted exactly once.
"""

from __future__ import annotations

import signal
import sqlite3
import time
from pathlib import Path

import pytest

from client import Client, DexlabError
from schemas.errors import ErrorCode
from schemas.es import EsGoal, EsPrimitiveJob, EsTableJob, ObjectSpec, OptimizerSpec
from schemas.es_lookup import EsCombineQuery
from schemas.jobs import JobState
from services.recorder_files import summarize_job
from services.segments import segments


def small_primitive(generations: int = 4, **kw) -> EsPrimitiveJob:
    return EsPrimitiveJob(goal=EsGoal(pose=(10, 0, 0, 0, 0, 0)),
                          optimizer=OptimizerSpec(max_generations=generations), **kw)


def small_table(generations: int = 6) -> EsTableJob:
    return EsTableJob(objects=[ObjectSpec(name="box"), ObjectSpec(size_mm=(60, 46, 40),
                                                                  name="box46")],
                      goals=[EsGoal(pose=(10, 0, 0, 0, 0, 0)), EsGoal(pose=(0, 10, 0, 0, 0, 0))],
                      optimizer=OptimizerSpec(max_generations=generations), table="t")


def trial_rows(data_dir: Path, job_id: str) -> list[tuple[str, str, int, str | None]]:
    """(trial_id, state, attempts, worker_id) of a job, read from the orchestrator's SQLite."""
    with sqlite3.connect(data_dir / "orchestrator.sqlite") as db:
        return db.execute("SELECT trial_id, state, attempts, worker_id FROM trials WHERE job_id=?",
                          (job_id,)).fetchall()


def assert_counted_once(st, dx: Client, job_id: str) -> None:
    """Every trial asked was counted once: status, SQLite and the MCAP record agree."""
    status = dx.job(job_id).status()
    rows = trial_rows(st.data_dir, job_id)
    assert all(state in ("done", "failed") for _, state, _, _ in rows)
    assert status.trials_done + status.trials_failed == len(rows)
    assert len({r[0] for r in rows}) == len(rows)
    records = st.data_dir / "records"  # a job's recording may span segment files

    def recording() -> dict:
        return summarize_job(segments(job_id, records))

    deadline = time.monotonic() + 10
    while not (recording()["finished"] and recording()["final_state"]) and (
            time.monotonic() < deadline):
        time.sleep(0.1)
    summary = recording()
    assert summary["channels"]["/trials/request"] == len(rows)
    assert summary["final_state"] == status.state


def test_job_runs_submit_lease_result_done(stack_factory):
    st = stack_factory(workers=1)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(small_primitive())
        events = list(job.events(timeout=60))
        status = job.status()
        assert status.state == JobState.DONE, status.error
        assert status.trials_done == len(trial_rows(st.data_dir, job.id)) >= 12
        assert [e.seq for e in events] == sorted(e.seq for e in events)
        assert events[-1].type == "done"
        prims = dx.store.list(job_id=job.id)
        assert len(prims) == 1 and prims[0].data.kind == "es"
        assert prims[0].provenance.job_kind == "es_primitive"
        listed = dx.jobs()[0]  # the listing leaves the result (the learning curve) to jobs/{id}
        assert listed.job_id == job.id and listed.result is None
        assert status.result is not None and len(status.result["history"]) >= 4
        assert_counted_once(st, dx, job.id)


@pytest.mark.slow(5)
def test_two_workers_share_one_job(stack_factory):
    st = stack_factory(workers=2)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(small_table())
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE, status.error
        workers = {w for _, _, _, w in trial_rows(st.data_dir, job.id)}
        assert len(workers) == 2
        table = {p.id: p.data for p in dx.store.list(table="t")}
        assert len(table) == 4
        assert_counted_once(st, dx, job.id)
        # section 2: "scaling and adding" two stored primitives makes a diagonal move
        x_id, y_id = f"{job.id}.o0-goal0", f"{job.id}.o0-goal1"
        both = dx.store.lookup(EsCombineQuery(primitive_ids=[x_id, y_id], scales=[0.5, 0.5]))
        assert both.goal[:2] == [5.0, 5.0]
        assert both.command == pytest.approx(
            [0.5 * (a + b) for a, b in zip(table[x_id].command, table[y_id].command, strict=True)])
        with pytest.raises(DexlabError) as err:
            dx.store.lookup(EsCombineQuery(primitive_ids=[x_id, "nope"], scales=[1, 1]))
        assert err.value.code == ErrorCode.NOT_FOUND and err.value.error.field == "primitive_ids.1"


def _freeze_while_holding_a_lease(st, name: str, data_dir: Path, job_id: str) -> None:
    """SIGSTOP `name` at a moment it holds a lease (a pending trial leased to it)."""
    for _ in range(200):
        st.kill(name, signal.SIGSTOP)
        time.sleep(0.05)
        held = [r for r in trial_rows(data_dir, job_id) if r[1] == "pending" and r[2] >= 1]
        if held:
            return
        st.kill(name, signal.SIGCONT)
        time.sleep(0.01)
    pytest.fail("the worker never held a lease")


@pytest.mark.slow(5)
def test_worker_killed_mid_trial_is_replaced(stack_factory):
    st = stack_factory(workers=1)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(small_table(generations=8))
        while job.status().trials_done < 6:
            time.sleep(0.05)
        _freeze_while_holding_a_lease(st, "worker-1", st.data_dir, job.id)
        st.kill("worker-1", signal.SIGKILL)
        st.start_worker("worker-2")
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE, status.error
        rows = trial_rows(st.data_dir, job.id)
        assert max(attempts for _, _, attempts, _ in rows) >= 2  # the held trial was re-issued
        assert_counted_once(st, dx, job.id)


def test_orchestrator_restart_resumes_without_rerunning(stack_factory):
    st = stack_factory(processes=("orchestrator",), workers=1)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(small_table(generations=8))
        while job.status().trials_done < 12:
            time.sleep(0.05)
        st.kill("orchestrator", signal.SIGKILL)
        before = {t: a for t, s, a, _ in trial_rows(st.data_dir, job.id) if s == "done"}
        st.start_orchestrator()
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE, status.error
        after = {t: (s, a) for t, s, a, _ in trial_rows(st.data_dir, job.id)}
        assert all(after[t] == ("done", a) for t, a in before.items())  # none re-run
        assert len(dx.store.list(table="t")) == 4
        assert status.trials_done == len(after)
        with sqlite3.connect(st.data_dir / "orchestrator.sqlite") as db:  # one row an entry
            assert db.execute("SELECT COUNT(*) FROM checkpoint_parts WHERE job_id=?",
                              (job.id,)).fetchone()[0] == 4


def test_several_jobs_share_the_workers_and_cancel(stack_factory):
    st = stack_factory(workers=2)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        a = dx.submit(small_primitive(generations=30, name="a"))
        b = dx.submit(small_primitive(generations=30, name="b"))
        c = dx.submit(small_primitive(generations=200, name="c"))
        time.sleep(1.0)
        assert c.cancel().state == JobState.CANCELLED
        sa, sb = a.wait(timeout=120), b.wait(timeout=120)
        assert sa.state == sb.state == JobState.DONE
        assert c.status().state == JobState.CANCELLED
        assert abs(sa.trials_done - sb.trials_done) <= 6  # both progressed, neither starved


def test_job_whose_trials_keep_failing_fails_with_the_reason(stack_factory):
    st = stack_factory(workers=1)
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(small_primitive(trial_step_budget=5, max_consecutive_failures=4))
        status = job.wait(timeout=60)
        assert status.state == JobState.FAILED
        assert "4 trials failed in a row" in status.error
        assert "StepBudgetExceeded" in status.error
