"""Bounded load: lookups flat out while a job runs; 1,000 jobs at once; the queue's limits.

The figures (rate, latency, memory) are printed, not asserted: bench/bench_load.py measures
them at length. What is asserted is behaviour under load: no errors, every job accepted or
refused with a reason, every accepted job ending, and the limits answering `LIMIT`.
"""

from __future__ import annotations

import time

import pytest

from bench.bench_load import drain, run_load, submit_many
from bus import open_session
from client import Client, DexlabError
from dexlab.stack import Stack
from orchestrator.driver import DriverConfig
from orchestrator.service import Orchestrator, OrchestratorConfig
from schemas.errors import ErrorCode
from schemas.es import EsGoal, EsPrimitiveJob, OptimizerSpec
from schemas.jobs import JobState
from schemas.keys import Keys
from tests.test_jobs_bus import small_table


@pytest.mark.slow(10)
def test_lookups_flat_out_while_a_job_runs_see_no_errors(tmp_path, endpoint):
    result = run_load(tmp_path / "data", endpoint, seconds=1.5, clients=2, workers=1)
    print(result.report())
    assert result.errors == []
    assert result.lookups > 100
    assert result.job_trials > 0 and result.job_state == JobState.RUNNING
    for name, before in result.rss_before.items():  # no leak of the order of the load
        assert result.rss_after[name] < before + 100, (name, before, result.rss_after[name])


@pytest.fixture
def bounded_stack(tmp_path, endpoint):
    """Router, store, recorder and an orchestrator with a low active-job limit, all in this
    process."""
    st = Stack(data_dir=tmp_path / "data", endpoint=endpoint, workers=0, prefix="dexlab/load",
               services_in_process=True)
    st.start_router()
    st.start_store()
    st.start_recorder()
    session = open_session(endpoint)
    orch = Orchestrator(session, OrchestratorConfig(
        data_dir=st.data_dir, keys=Keys(st.prefix),
        driver=DriverConfig(max_active_jobs=600))).start()
    st.wait_ready(timeout=60, workers=0)
    yield st, orch
    orch.stop()
    session.close()
    st.stop()


@pytest.mark.slow(15)
def test_a_thousand_jobs_at_once_are_accepted_or_refused_and_drain(bounded_stack):
    st, orch = bounded_stack
    real = EsPrimitiveJob(goal=EsGoal(pose=(10, 0, 0, 0, 0, 0)),
                          optimizer=OptimizerSpec(max_generations=1))
    doomed = real.model_copy(update={"trial_step_budget": 1, "max_consecutive_failures": 1})
    specs = [(real if i % 25 == 0 else doomed).model_copy(update={"name": f"q{i}"})
             for i in range(1000)]
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=30) as dx:
        out = submit_many(dx, specs)
        assert len(out.accepted) == 600 and len(out.refused) == 400
        assert len(set(out.accepted)) == 600
        for exc in out.refused:
            assert exc.code == ErrorCode.LIMIT and "the limit is 600" in str(exc)
        for _ in range(2):
            st.start_worker()
        st.wait_ready(timeout=60, workers=2)
        final = drain(dx, out.accepted, timeout=180)
        assert final.get("unfinished", 0) == 0 and sum(final.values()) == 600
        # as designed: the real jobs (every 25th) end done, the doomed ones failed; which 600
        # of the 1,000 were accepted depends on the order the concurrent submits arrived in
        by_name = {s.name: s.state for s in dx.jobs(limit=1000) if s.job_id in set(out.accepted)}
        real_names = {n for n in by_name if int(n[1:]) % 25 == 0}
        assert {by_name[n] for n in real_names} == {JobState.DONE}
        assert {by_name[n] for n in set(by_name) - real_names} == {JobState.FAILED}
        assert final[JobState.DONE] == len(real_names) >= 20
        assert orch.sched.queued_total() == 0 and not orch.active
        failed = dx.jobs(state=JobState.FAILED, limit=10)
        assert all("StepBudgetExceeded" in (s.error or "") for s in failed)
        assert all(s.trials_failed == 1 for s in failed)  # the failure was counted
        assert dx.submit(real).wait(timeout=60).state == JobState.DONE  # room again


def test_queue_length_limit_refuses_with_a_reason(bounded_stack, tmp_path):
    st, _ = bounded_stack
    keys = Keys("dexlab/queue")
    with open_session(st.endpoint) as session:
        orch = Orchestrator(session, OrchestratorConfig(
            data_dir=tmp_path / "queue", keys=keys,
            driver=DriverConfig(max_queued_trials=10))).start()
        try:
            with Client(connect=st.endpoint, prefix=keys.prefix) as dx:
                time.sleep(0.2)
                accepted = []
                with pytest.raises(DexlabError) as err:
                    for _ in range(20):  # nothing leases: the trials pile up
                        accepted.append(dx.submit(small_table()))
                assert err.value.code == ErrorCode.LIMIT
                assert "trials are queued, the limit is 10" in str(err.value)
                assert 1 <= len(accepted) < 20
                for job in accepted:
                    job.cancel()
                assert dx.submit(small_table()).id  # cancelling freed the queue
        finally:
            orch.stop()

