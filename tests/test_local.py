"""The local loop's contract with a learner: run every ask, stop when done, refuse a stall."""

from __future__ import annotations

from typing import Any

import pytest

from orchestrator.learners.base import Ask
from orchestrator.local import run_local
from schemas.es import EsTrialRequest, EsTrialResult


class Countdown:
    """A minimal learner: one trial per ask; after `n` tells the next ask ends it (as a
    novelty run does when no face is left in reach), or, with `stall`, just asks nothing."""

    def __init__(self, n: int, stall: bool = False) -> None:
        self.n, self.stall, self.told, self.finished = n, stall, 0, False

    def ask(self) -> list[Ask]:
        if self.told >= self.n:
            self.finished = not self.stall
            return []
        return [Ask(f"t{self.told}", EsTrialRequest(command=[0.0] * 6, seed=self.told))]

    def tell(self, key: str, result: Any, error: str | None = None) -> None:
        self.told += 1

    @property
    def done(self) -> bool:
        return self.finished


def fake_trial(req: EsTrialRequest) -> EsTrialResult:
    """No physics: these tests are about the loop, not a trial."""
    return EsTrialResult(perception=[0.0] * 10, true_perception=[0.0] * 10,
                         hand_config=[0.0] * 16, grasp_forces=[0.0] * 4)


def test_a_learner_that_finishes_while_asking_ends_the_loop() -> None:
    learner = run_local(Countdown(3), fake_trial)
    assert learner.done and learner.told == 3


def test_a_learner_that_asks_nothing_and_is_not_done_is_a_stall() -> None:
    with pytest.raises(RuntimeError, match="asked for no trial"):
        run_local(Countdown(2, stall=True), fake_trial)
