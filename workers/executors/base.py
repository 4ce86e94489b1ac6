"""The one executor protocol every trial kind implements: a pure `run(request) -> result`."""

from __future__ import annotations

from typing import ClassVar, Protocol

from schemas.trials import TrialRequest, TrialResult


class TrialFailed(Exception):
    """A trial that cannot produce a result (unstable physics, step budget, bad command)."""


class StepBudgetExceeded(TrialFailed):
    """The trial needed more `mj_step` calls than its request allows."""


class Executor(Protocol):
    """Runs one trial kind; may cache compiled models by scene hash, holds no job state."""

    kind: ClassVar[str]

    def run(self, request: TrialRequest) -> TrialResult: ...

    def example_request(self) -> TrialRequest:
        """A small valid request, for the shared contract test."""
        ...
