"""Executors by trial kind: one line per kind registers it (ARCHITECTURE.md, extension points)."""

from __future__ import annotations

from workers.executors.base import Executor, StepBudgetExceeded, TrialFailed
from workers.executors.es import EsTrialExecutor

EXECUTORS: dict[str, type[Executor]] = {
    "es_trial": EsTrialExecutor,
}

__all__ = ["EXECUTORS", "Executor", "StepBudgetExceeded", "TrialFailed"]
