"""Learners by job kind: one line per kind registers it (ARCHITECTURE.md, extension points)."""

from __future__ import annotations

from orchestrator.learners.base import Ask, Learner, NewPrimitive
from orchestrator.learners.es import EsPrimitiveLearner, EsTableLearner

LEARNERS: dict[str, type[Learner]] = {
    "es_primitive": EsPrimitiveLearner,
    "es_table": EsTableLearner,
}

__all__ = ["LEARNERS", "Ask", "Learner", "NewPrimitive"]
