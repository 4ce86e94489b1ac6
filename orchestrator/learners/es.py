"""Learners of Fuentes & Nelson's first method: one primitive, or a table of objects x goals.

Each table entry (an object grasped by the hand, a perceptual goal) is learned by its own
optimiser (orchestrator/learners/es_entry.py: the search and its confirmed or verified stop);
the entries are asked together and warm-started by orchestrator/learners/es_engine.py.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, ClassVar, Self

from orchestrator.learners import es_warm
from orchestrator.learners.base import expect_spec
from orchestrator.learners.es_engine import EsEngine
from schemas.es import EsPrimitiveJob, EsScene, EsTableJob, ObjectSpec
from schemas.jobs import JobSpec, Progress
from schemas.store import Primitive


def _table_scene(spec: EsTableJob, obj: ObjectSpec) -> EsScene:
    """The scene of one prototype object grasped by the table's hand."""
    return EsScene(hand=spec.hand, object=obj, timestep_s=spec.timestep_s)


class _EsLearner(EsEngine):
    """What both ES learners build the same way: a fresh one from its spec and the stored table
    a warm start of mode 'table' starts from, or one from its checkpoint."""

    job: ClassVar[type[EsPrimitiveJob] | type[EsTableJob]]
    """The job kind the learner runs."""

    @classmethod
    def create(cls, spec: JobSpec, primitives: dict[str, Primitive]) -> Self:
        """A fresh learner for its job kind (with the table it warm-starts from)."""
        spec = expect_spec(spec, cls.job, cls)
        name = spec.warm_start.table
        table = None if name is None else es_warm.table_entries(list(primitives.values()), name)
        return cls(spec, table=table)  # type: ignore[call-arg]

    @classmethod
    def from_state(cls, spec: JobSpec, state: dict[str, Any]) -> Self:
        """The learner a checkpoint described (an empty one: the job never started)."""
        return cls(expect_spec(spec, cls.job, cls), state or None)  # type: ignore[call-arg]


class EsPrimitiveLearner(_EsLearner):
    """Learns one primitive (one object, one goal): the `es_primitive` job kind."""

    job = EsPrimitiveJob
    spec: EsPrimitiveJob

    def __init__(self, spec: EsPrimitiveJob, state: dict[str, Any] | None = None,
                 table: list[Primitive] | None = None) -> None:
        super().__init__(spec, [("primitive", spec.scene, spec.goal)], state, table=table)

    def progress(self) -> Progress:
        """Generations done of the budget, with the parent's current f."""
        e = self.entries[0]
        return Progress(done=e.generation, total=self.spec.optimizer.max_generations,
                        unit="generations", best=self._best(),
                        message=f"{e.trials} trials, phase {e.phase}")

    def result(self) -> dict[str, Any]:
        """The learned command, its final measurement and the per-generation f history."""
        return self.entries[0].summary(with_history=True)


class EsTableLearner(_EsLearner):
    """Learns table 1 of section 2.2 (prototype objects x perceptual goals): `es_table` jobs."""

    job = EsTableJob
    spec: EsTableJob

    def __init__(self, spec: EsTableJob, state: dict[str, Any] | None = None,
                 table: list[Primitive] | None = None) -> None:
        cells = [(f"o{i}-goal{j}", _table_scene(spec, obj), goal)
                 for i, obj in enumerate(spec.objects) for j, goal in enumerate(spec.goals)]
        super().__init__(spec, cells, state, objects=len(spec.objects), table=table)

    def progress(self) -> Progress:
        """Entries done of objects x goals; generations so far in the message."""
        finished = sum(e.phase == "done" for e in self.entries)
        gens = sum(e.generation for e in self.entries)
        budget = self.spec.optimizer.max_generations * len(self.entries)
        reached = sum(e.reached for e in self.entries)
        return Progress(done=finished, total=len(self.entries), unit="entries",
                        best=self._best(),
                        message=f"generations {gens}/{budget}, {reached} reached the threshold")

    def result(self) -> dict[str, Any]:
        """Per-entry commands, final perceptions, counts and per-generation f, plus totals."""
        return {"entries": [e.summary(with_history=True) for e in self.entries],
                "reached": sum(e.reached for e in self.entries),
                "failed": sum(e.failure is not None for e in self.entries),
                "stop_reasons": dict(Counter(  # entries finished before issue 25 name none
                    e.final.get("stop_reason", ", ".join(e.final["stop"]))
                    for e in self.entries if e.final)),
                "confirm_failures": sum(e.confirm_failures for e in self.entries),
                "trials": sum(e.trials for e in self.entries),
                "grasp_trials": sum(g["trials"] for g in self.grasps)}
