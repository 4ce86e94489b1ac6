"""The local loop: drive any learner to done in this process, one trial after another.

The same learner runs in the service; here `run_trial` stands in for the workers (an executor's
`run`, or a test's stand-in), so a job can be debugged or reproduced without a bus.
"""

from __future__ import annotations

from collections.abc import Callable

from orchestrator.learners.base import Learner
from schemas.jobs import Progress
from schemas.trials import TrialRequest, TrialResult


def run_local(learner: Learner, run_trial: Callable[[TrialRequest], TrialResult],
              on_progress: Callable[[Progress], None] | None = None) -> Learner:
    """Ask, run each trial, tell, until `learner.done`; an exception of `run_trial` is told as
    a failed trial with its message. Returns the learner (call `take_primitives`, `result`)."""
    while not learner.done:
        asks = learner.ask()
        if not asks:
            if learner.done:  # asking can finish a learner (nothing left to try)
                break
            raise RuntimeError("the learner asked for no trial and waits for none")
        for ask in asks:
            try:
                result = run_trial(ask.request)
            except Exception as exc:
                learner.tell(ask.key, None, f"{type(exc).__name__}: {exc}")
            else:
                learner.tell(ask.key, result)
        if on_progress is not None:
            on_progress(learner.progress())
    return learner
