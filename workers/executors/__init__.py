"""Executors by trial kind: one line per kind registers it (ARCHITECTURE.md, extension points)."""

from __future__ import annotations

from workers.executors.base import Executor, StepBudgetExceeded, TrialFailed
from workers.executors.dmp import DmpDemoExecutor, DmpExecExecutor
from workers.executors.es import EsTrialExecutor
from workers.executors.novelty import NoveltyPushExecutor, SomBabbleExecutor
from workers.executors.null import NullExecutor

EXECUTORS: dict[str, type[Executor]] = {
    "es_trial": EsTrialExecutor,
    "dmp_demo": DmpDemoExecutor,
    "dmp_exec": DmpExecExecutor,
    "som_babble": SomBabbleExecutor,
    "novelty_push": NoveltyPushExecutor,
    "null": NullExecutor,
}

__all__ = ["EXECUTORS", "Executor", "StepBudgetExceeded", "TrialFailed"]
