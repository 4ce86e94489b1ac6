"""Executors by trial kind: one line per kind registers it (docs/architecture.md, extension points);
each module is imported when a worker first runs its kind (schemas.registry)."""

from __future__ import annotations

from schemas.registry import LazyRegistry
from workers.executors.base import Executor, StepBudgetExceeded, TrialFailed

EXECUTORS: LazyRegistry[type[Executor]] = LazyRegistry({
    "es_trial": "workers.executors.es:EsTrialExecutor",
    "dmp_demo": "workers.executors.dmp:DmpDemoExecutor",
    "dmp_exec": "workers.executors.dmp:DmpExecExecutor",
    "som_babble": "workers.executors.novelty:SomBabbleExecutor",
    "novelty_push": "workers.executors.novelty:NoveltyPushExecutor",
    "null": "workers.executors.null:NullExecutor",
})

__all__ = ["EXECUTORS", "Executor", "StepBudgetExceeded", "TrialFailed"]
