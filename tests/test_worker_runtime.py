"""A worker turns whatever a trial does into an outcome: results, failures with reasons."""

from __future__ import annotations

import time

from bus import trace
from schemas.es import EsTrialRequest, EsTrialResult
from schemas.trials import Lease
from workers.executors.es import EsTrialExecutor
from workers.runtime import FLUSH_S, closes_group, run_trial, should_put


def lease(request: EsTrialRequest) -> Lease:
    return Lease(job_id="j-1", trial_id="t-1", attempt=2, deadline=time.time() + 30,
                 request=request)


class RaisingExecutor:
    """A stand-in executor whose trial raises, to test the worker's error path."""

    kind = "es_trial"

    def run(self, request: EsTrialRequest) -> EsTrialResult:
        raise ZeroDivisionError("boom")


class NanExecutor:
    """A stand-in executor that returns NaN, to test the worker's finiteness check."""

    kind = "es_trial"

    def run(self, request: EsTrialRequest) -> EsTrialResult:
        return EsTrialResult(perception=[float("nan")] * 10, true_perception=[0.0] * 10,
                             hand_config=[0.0] * 16, grasp_forces=[1.0] * 4)


def test_a_real_trial_becomes_a_result_with_its_attempt():
    out = run_trial(EsTrialExecutor(), lease(EsTrialRequest(seed=3)), "w-1")
    assert out.error is None and out.result is not None
    assert (out.job_id, out.trial_id, out.worker_id, out.attempt) == ("j-1", "t-1", "w-1", 2)
    assert out.result.wall_s > 0 and len(out.result.perception) == 10


def test_step_budget_exceptions_and_nan_become_failed_trials():
    budget = run_trial(EsTrialExecutor(), lease(EsTrialRequest(step_budget=3)), "w-1")
    assert budget.result is None and "StepBudgetExceeded" in budget.error
    raised = run_trial(RaisingExecutor(), lease(EsTrialRequest()), "w-1")
    assert raised.result is None and "ZeroDivisionError: boom" in raised.error
    nan = run_trial(NanExecutor(), lease(EsTrialRequest()), "w-1")
    assert nan.result is None and "finite number" in nan.error and "perception.0" in nan.error
    missing = run_trial(None, lease(EsTrialRequest()), "w-1")
    assert missing.result is None and "does not run 'es_trial'" in missing.error


def test_a_generation_of_fast_trials_goes_back_in_one_batch_and_a_slow_result_at_once():
    fast = 0.2 * FLUSH_S
    # three 0.2 x FLUSH_S trials queued: the first two outcomes wait, the third goes with them
    assert not should_put(1, 0.0, fast, now=False)
    assert not should_put(2, fast, fast, now=False)
    assert should_put(3, 2 * fast, fast, now=True)
    # a trial as long as FLUSH_S never keeps the one before it waiting
    assert should_put(1, 0.0, FLUSH_S, now=False)
    # the oldest may not wait past FLUSH_S, and a full batch goes at once
    assert should_put(4, 0.9 * FLUSH_S, fast, now=False)
    assert should_put(8, 0.0, fast, now=False, max_held=8)
    assert not should_put(0, 1.0, fast, now=True)


def test_the_last_held_trial_of_a_group_closes_it():
    def of(trial_id: str, group: str | None) -> Lease:
        return lease(EsTrialRequest()).model_copy(update={"trial_id": trial_id, "group": group})

    queue = [of("e1-gen3-2", "e1"), of("e2-gen0-0", "e2"), of("x", None)]
    assert not closes_group(of("e1-gen3-1", "e1"), queue)  # e1-gen3-2 is still to run
    assert closes_group(of("e3-gen1-2", "e3"), queue)  # e3's learner waits on it alone now
    assert not closes_group(of("y", None), [])  # ungrouped: the batch rules decide
    wire = Lease.model_validate_json(of("e1-gen0-0", "e1").model_dump_json())
    assert wire.group == "e1"


def test_trace_marks_steps_on_one_clock_only_while_enabled(tmp_path):
    trace.mark("before")  # off: nothing is written anywhere
    trace.enable(tmp_path)
    try:
        trace.mark("worker.put")
        trace.mark("worker.sent")
    finally:
        trace.enable(None)
    trace.mark("after")
    marks = trace.read(tmp_path)
    assert [point for _, point in marks] == ["worker.put", "worker.sent"]
    assert marks[0][0] <= marks[1][0] <= time.time_ns()
