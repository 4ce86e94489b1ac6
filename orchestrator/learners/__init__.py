"""Learners by job kind: one line per kind registers it (docs/architecture.md, extension points);
each module is imported when the orchestrator first runs a job of its kind (schemas.registry)."""

from __future__ import annotations

from orchestrator.learners.base import Ask, Learner, NewPrimitive, PartedLearner
from schemas.registry import LazyRegistry

LEARNERS: LazyRegistry[type[Learner]] = LazyRegistry({
    "es_primitive": "orchestrator.learners.es:EsPrimitiveLearner",
    "es_table": "orchestrator.learners.es:EsTableLearner",
    "es_apply": "orchestrator.learners.es_apply:EsApplyLearner",
    "dmp_demonstrate": "orchestrator.learners.dmp:DmpDemonstrateLearner",
    "dmp_reproduce": "orchestrator.learners.dmp:DmpReproduceLearner",
    "dmp_refine": "orchestrator.learners.dmp_refine:DmpRefineLearner",
    "som_calibrate": "orchestrator.learners.som_calibrate:SomCalibrateLearner",
    "novelty_explore": "orchestrator.learners.novelty:NoveltyExploreLearner",
    "null": "orchestrator.learners.null:NullLearner",
})

__all__ = ["LEARNERS", "Ask", "Learner", "NewPrimitive", "PartedLearner"]
