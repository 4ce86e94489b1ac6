"""The one contract every registered learner meets: created from its spec (and the stored
primitives it names), it asks wire-valid trials; its state survives JSON and `from_state`, after
which it asks exactly what the original asks; the same seed asks the same, another seed not.

The stored primitives a learner needs (a SOM, a DMP, an ES table) come from a data directory's
store (tests/data/v1 holds one of each), opened from a copy through the store's upgrade path.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from dexlab.checks.outcome import Outcome, attempt
from orchestrator.learners import LEARNERS
from orchestrator.learners.base import Learner, MemoryLearner, PartedLearner, TableLearner
from schemas.dmp import DmpDemonstrateJob, DmpRefineJob, DmpReproduceJob, OperatorMotion
from schemas.es import EsApplyJob, EsGoal, EsPrimitiveJob, EsTableJob, ObjectSpec
from schemas.jobs import JobSpec
from schemas.novelty import NoveltyExploreJob, PushWorld, SomCalibrateJob
from schemas.null import NullJob
from schemas.params import kinds
from schemas.store import Primitive
from schemas.trials import TRIAL_REQUEST
from services.store.db import PrimitiveDB

Stored = dict[str, list[Primitive]]
"""Stored primitives by primitive kind."""

WORLD = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)  # the v1 SOM's


def stored_primitives(data_dir: Path) -> Stored:
    """The primitives of `data_dir`'s store by kind (none when it has no store), read from a
    copy so that opening it (which upgrades an older file) leaves the directory as it was."""
    source = data_dir / "primitives.sqlite"
    if not source.is_file():
        return {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "primitives.sqlite"
        shutil.copy(source, path)
        db = PrimitiveDB(path)
        out: Stored = {}
        for p in db.list():
            out.setdefault(p.kind, []).append(p)
        db.close()
    return out


def _first(stored: Stored, kind: str) -> Primitive:
    """The first stored primitive of `kind`, or an error saying which is missing."""
    if not stored.get(kind):
        raise LookupError(f"needs a stored {kind} primitive (give --data DIR, a data directory "
                          "whose store holds one, e.g. tests/data/v1)")
    return stored[kind][0]


EXAMPLES: dict[str, Callable[[Stored, int], JobSpec]] = {
    "null": lambda s, seed: NullJob(trials=10, width=4, seed=seed),
    "es_primitive": lambda s, seed: EsPrimitiveJob(seed=seed),
    "es_table": lambda s, seed: EsTableJob(
        objects=[ObjectSpec(), ObjectSpec(size_mm=(60, 46, 40))], seed=seed,
        goals=[EsGoal(pose=(10, 0, 0, 0, 0, 0)), EsGoal(pose=(0, 10, 0, 0, 0, 0))]),
    "es_apply": lambda s, seed: EsApplyJob(table=_first(s, "es").table,
                                           goal=EsGoal(pose=(15, 0, 0, 0, 0, 0)), seed=seed),
    "som_calibrate": lambda s, seed: SomCalibrateJob(world=WORLD, samples=200, batch=100,
                                                     seed=seed),
    "novelty_explore": lambda s, seed: NoveltyExploreJob(som_id=_first(s, "som").id, world=WORLD,
                                                         seed=seed),
    "dmp_demonstrate": lambda s, seed: DmpDemonstrateJob(
        motion=OperatorMotion(translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8),
        seed=seed),
    "dmp_reproduce": lambda s, seed: DmpReproduceJob(dmp_id=_first(s, "dmp").id, seed=seed),
    "dmp_refine": lambda s, seed: DmpRefineJob(dmp_id=_first(s, "dmp").id, seed=seed),
}
"""An example spec of every job kind; a new learner adds its own here."""

SEEDLESS = {"null"}
"""Kinds whose asks draw nothing at random (a null trial's seed is its number)."""


def known_kinds() -> list[str]:
    """Every job kind with a learner, an example or a place in `JobSpec`."""
    return sorted(set(LEARNERS) | set(EXAMPLES) | set(kinds(JobSpec)))


def registered(kind: str) -> str | None:
    """The kind is a job kind of the wire contract with a learner and an example spec here."""
    missing = [what for what, there in (
        ("a learner in orchestrator/learners/__init__.py", kind in LEARNERS),
        ("an example spec in dexlab/checks/learner.py's EXAMPLES", kind in EXAMPLES),
        ("a member of schemas/jobs.py's JobSpec", kind in kinds(JobSpec))) if not there]
    return f"has no {' and no '.join(missing)}" if missing else None


def create(kind: str, stored: Stored, seed: int) -> tuple[JobSpec, Learner]:
    """The example spec of `kind` and its learner, given the stored primitives it names."""
    spec = EXAMPLES[kind](stored, seed)
    cls = LEARNERS[kind]
    by_id = {p.id: p for ps in stored.values() for p in ps}
    wanted = cls.required_primitives(spec)
    absent = [pid for pid in wanted if pid not in by_id]
    if absent:
        raise LookupError(f"needs the stored primitives {absent}")
    needed = {pid: by_id[pid] for pid in wanted}
    tables = [*(cls.required_tables(spec) if isinstance(cls, TableLearner) else []),
              *(cls.memory_tables(spec) if isinstance(cls, MemoryLearner) else [])]
    for pkind, table in tables:
        needed.update((p.id, p) for p in stored.get(pkind, []) if p.table == table)
    return spec, cls.create(spec, needed)


def _asked(asks: list) -> list[tuple[str, str]]:
    return [(a.key, a.request.model_dump_json()) for a in asks]


def speaks_the_contract(kind: str, stored: Stored) -> str | None:
    """It asks distinct, wire-valid trials within the step budget; its state survives JSON and
    `from_state` (a parted learner's assembled checkpoint too), and, told the same failed trial,
    the restored learner asks what the original asks."""
    spec, learner = create(kind, stored, seed=3)
    first = learner.ask()
    if not first or learner.done:
        return "a fresh learner asked nothing" if not first else "a fresh learner is done"
    if len({a.key for a in first}) != len(first):
        return "its first asks repeat a key"
    for a in first:  # every request survives the bus and fits the job's step budget
        if TRIAL_REQUEST.validate_json(a.request.model_dump_json()) != a.request:
            return f"ask {a.key} changes on the way over the bus (JSON and back)"
        if a.body is not None and a.body != a.request.model_dump_json():
            return f"ask {a.key}'s body is not its request's JSON"
        if a.request.step_budget > spec.trial_step_budget:
            return (f"ask {a.key} has step_budget {a.request.step_budget}, over the job's "
                    f"trial_step_budget {spec.trial_step_budget}")
    state = json.loads(json.dumps(learner.state()))  # JSON, RNG included
    restored = LEARNERS[kind].from_state(spec, state)
    if restored.progress() != learner.progress() or restored.done != learner.done:
        return "restored from its state, its progress or done differs"
    if isinstance(learner, PartedLearner):
        head, parts, logs = learner.checkpoint(full=True)
        assembled = {**head, "parts": [{**parts[i], **({"log": logs[i]} if i in logs else {})}
                                       for i in sorted(parts)]}
        rebuilt = LEARNERS[kind].from_state(spec, json.loads(json.dumps(assembled)))
        if rebuilt.state() != state:  # what the database assembles restores the learner
            return "restored from its assembled checkpoint, its state differs"
    # told the same outcome (a failed trial: every learner takes those), both ask the same
    for lrn in (learner, restored):
        lrn.tell(first[0].key, None, "the contract check failed this trial")
    if _asked(restored.ask()) != _asked(learner.ask()):
        return "restored and told the same, it asks other trials than the original"
    if restored.state() != learner.state():
        return "restored and told the same, its state differs from the original's"
    return None


def seeded(kind: str, stored: Stored) -> str | None:
    """The same seed asks the same trials, another seed other ones (but for SEEDLESS kinds)."""
    a = _asked(create(kind, stored, seed=1)[1].ask())
    if a != _asked(create(kind, stored, seed=1)[1].ask()):
        return "seed 1 twice asked different trials"
    if kind not in SEEDLESS and a == _asked(create(kind, stored, seed=2)[1].ask()):
        return "seeds 1 and 2 asked the same trials"
    return None


def check(kind: str, stored: Stored) -> list[Outcome]:
    """Every check of `kind`, in order; the others need it registered first."""
    outcomes = [attempt(kind, "registered", lambda: registered(kind))]
    if outcomes[0].problem is not None:
        return outcomes
    return [*outcomes,
            attempt(kind, "speaks the contract", lambda: speaks_the_contract(kind, stored)),
            attempt(kind, "the same seed asks the same, another seed not",
                    lambda: seeded(kind, stored))]
