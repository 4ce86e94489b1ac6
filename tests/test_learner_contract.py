"""The one contract every registered learner meets: created from its spec (and the stored
primitives it names), it asks wire-valid trials; its state survives JSON and `from_state`, after
which it asks exactly what the original asks; the same seed asks the same, another seed not.

The stored primitives a learner needs (a SOM, a DMP, an ES table) come from the data directory
release bcf9a82 wrote (tests/data/v1), opened through the store's own upgrade path.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from orchestrator.learners import LEARNERS
from orchestrator.learners.base import Learner, MemoryLearner, PartedLearner, TableLearner
from schemas.dmp import DmpDemonstrateJob, DmpRefineJob, DmpReproduceJob, OperatorMotion
from schemas.es import EsApplyJob, EsGoal, EsPrimitiveJob, EsTableJob, ObjectSpec
from schemas.jobs import JobSpec
from schemas.novelty import NoveltyExploreJob, PushWorld, SomCalibrateJob
from schemas.null import NullJob
from schemas.store import Primitive
from schemas.trials import TRIAL_REQUEST
from services.store.db import PrimitiveDB

WORLD = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)  # the v1 SOM's


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Primitive]]:
    """The fixture's primitives by kind."""
    path = tmp_path_factory.mktemp("store") / "primitives.sqlite"
    shutil.copy(Path(__file__).parent / "data" / "v1" / "primitives.sqlite", path)
    db = PrimitiveDB(path)
    out: dict[str, list[Primitive]] = {}
    for p in db.list():
        out.setdefault(p.kind, []).append(p)
    db.close()
    return out


EXAMPLES: dict[str, Callable[[dict[str, list[Primitive]], int], JobSpec]] = {
    "null": lambda s, seed: NullJob(trials=10, width=4, seed=seed),
    "es_primitive": lambda s, seed: EsPrimitiveJob(seed=seed),
    "es_table": lambda s, seed: EsTableJob(
        objects=[ObjectSpec(), ObjectSpec(size_mm=(60, 46, 40))], seed=seed,
        goals=[EsGoal(pose=(10, 0, 0, 0, 0, 0)), EsGoal(pose=(0, 10, 0, 0, 0, 0))]),
    "es_apply": lambda s, seed: EsApplyJob(table="v1", goal=EsGoal(pose=(15, 0, 0, 0, 0, 0)),
                                           seed=seed),
    "som_calibrate": lambda s, seed: SomCalibrateJob(world=WORLD, samples=200, batch=100,
                                                     seed=seed),
    "novelty_explore": lambda s, seed: NoveltyExploreJob(som_id=s["som"][0].id, world=WORLD,
                                                         seed=seed),
    "dmp_demonstrate": lambda s, seed: DmpDemonstrateJob(
        motion=OperatorMotion(translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8),
        seed=seed),
    "dmp_reproduce": lambda s, seed: DmpReproduceJob(dmp_id=s["dmp"][0].id, seed=seed),
    "dmp_refine": lambda s, seed: DmpRefineJob(dmp_id=s["dmp"][0].id, seed=seed),
}
"""An example spec of every job kind; a new learner adds its own here."""

SEEDLESS = {"null"}
"""Kinds whose asks draw nothing at random (a null trial's seed is its number)."""


def _create(kind: str, stored: dict[str, list[Primitive]], seed: int) -> tuple[JobSpec, Learner]:
    spec = EXAMPLES[kind](stored, seed)
    cls = LEARNERS[kind]
    by_id = {p.id: p for ps in stored.values() for p in ps}
    needed = {pid: by_id[pid] for pid in cls.required_primitives(spec)}
    tables = [*(cls.required_tables(spec) if isinstance(cls, TableLearner) else []),
              *(cls.memory_tables(spec) if isinstance(cls, MemoryLearner) else [])]
    for pkind, table in tables:
        needed.update((p.id, p) for p in stored.get(pkind, []) if p.table == table)
    return spec, cls.create(spec, needed)


def _asked(asks: list) -> list[tuple[str, str]]:
    return [(a.key, a.request.model_dump_json()) for a in asks]


def test_every_registered_learner_has_an_example() -> None:
    assert sorted(EXAMPLES) == sorted(LEARNERS)


@pytest.mark.parametrize("kind", sorted(LEARNERS))
def test_learner_speaks_the_contract(kind: str, stored: dict[str, list[Primitive]]) -> None:
    spec, learner = _create(kind, stored, seed=3)
    first = learner.ask()
    assert first and not learner.done
    assert len({a.key for a in first}) == len(first)
    for a in first:  # every request survives the bus and fits the job's step budget
        assert TRIAL_REQUEST.validate_json(a.request.model_dump_json()) == a.request
        assert a.request.step_budget <= spec.trial_step_budget
    state = json.loads(json.dumps(learner.state()))  # JSON, RNG included
    restored = LEARNERS[kind].from_state(spec, state)
    assert restored.progress() == learner.progress() and restored.done == learner.done
    if isinstance(learner, PartedLearner):
        head, parts, logs = learner.checkpoint(full=True)
        assembled = {**head, "parts": [{**parts[i], **({"log": logs[i]} if i in logs else {})}
                                       for i in sorted(parts)]}
        rebuilt = LEARNERS[kind].from_state(spec, json.loads(json.dumps(assembled)))
        assert rebuilt.state() == state  # what the database assembles restores the learner
    # told the same outcome (a failed trial: every learner takes those), both ask the same
    for lrn in (learner, restored):
        lrn.tell(first[0].key, None, "the contract test failed this trial")
    assert _asked(restored.ask()) == _asked(learner.ask())
    assert restored.state() == learner.state()


@pytest.mark.parametrize("kind", sorted(LEARNERS))
def test_same_seed_asks_the_same_and_another_seed_not(
        kind: str, stored: dict[str, list[Primitive]]) -> None:
    a = _asked(_create(kind, stored, seed=1)[1].ask())
    assert a == _asked(_create(kind, stored, seed=1)[1].ask())
    if kind not in SEEDLESS:
        assert a != _asked(_create(kind, stored, seed=2)[1].ask())
