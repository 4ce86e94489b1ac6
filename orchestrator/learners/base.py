"""The one learner protocol every job kind implements (ask/tell, pure, checkpointable).

A learner never does I/O and draws all randomness from its own seeded generator, so the same
code runs in a unit test, in a local loop (`orchestrator.local`) and in the service.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, Self, TypeVar, runtime_checkable

from schemas.jobs import JobSpec, Progress
from schemas.store import Primitive, PrimitiveData
from schemas.trials import TrialRequest, TrialResult

S = TypeVar("S")


def expect_spec(spec: JobSpec, kind: type[S], learner: type) -> S:
    """`spec` as the job kind `learner` runs, or a ValueError naming both kinds."""
    if not isinstance(spec, kind):
        wanted = kind.model_fields["kind"].default  # type: ignore[attr-defined]
        raise ValueError(f"{learner.__name__} runs {wanted} jobs, not {spec.kind}")
    return spec


class SpecLearner:
    """The defaults learners share: `job`, the job kind a learner runs; `needs`, the spec field
    naming the one stored primitive it needs (none by default); and `create`/`from_state` for
    a learner built from its spec alone, as `cls(spec)` and `cls(spec, state)`."""

    job: ClassVar[type]
    needs: ClassVar[str | None] = None

    @classmethod
    def required_primitives(cls, spec: JobSpec) -> list[str]:
        """The id the spec's `needs` field holds, or none."""
        if cls.needs is None:
            return []
        return [getattr(expect_spec(spec, cls.job, cls), cls.needs)]

    @classmethod
    def create(cls, spec: JobSpec, primitives: dict[str, Primitive]) -> Self:
        """A fresh learner for `spec`."""
        return cls(expect_spec(spec, cls.job, cls))  # type: ignore[call-arg]

    @classmethod
    def needed(cls, spec: JobSpec, primitives: dict[str, Primitive],
               data: type, what: str) -> tuple[Any, Primitive]:
        """`spec` as the job kind this learner runs, and the fetched primitive its `needs`
        field names, or a ValueError where that is no stored `data` (`what` names it)."""
        spec = expect_spec(spec, cls.job, cls)
        wanted = getattr(spec, str(cls.needs))
        prim = primitives.get(wanted)
        if prim is None or not isinstance(prim.data, data):
            raise ValueError(f"{cls.needs}: {wanted!r} is not a stored {what}")
        return spec, prim

    @classmethod
    def from_state(cls, spec: JobSpec, state: dict[str, Any]) -> Self:
        """The learner a checkpoint described."""
        return cls(expect_spec(spec, cls.job, cls), state)  # type: ignore[call-arg]


@dataclass(frozen=True)
class Ask:
    """One trial the learner wants run; `key` is unique within the job and names the trial.

    `group` names the trials the learner waits on together (an ES entry's generation): they
    are leased to one worker when its share allows, and it puts their results as soon as it
    holds no more of them, so the learner that waits on them is told at once."""

    key: str
    request: TrialRequest
    group: str | None = None
    body: str | None = None
    """The request's JSON (exactly `request.model_dump_json()`) where the learner makes it
    cheaper than a dump; None: the driver dumps the request."""


@dataclass(frozen=True)
class NewPrimitive:
    """A finished primitive for the store; `key` is unique within the job (idempotent puts).

    It is stored as `{job}.{key}`, or at `id` where the job updates a primitive an earlier job
    stored (a novelty shape it recognised and extended): a new version in place, not a copy."""

    key: str
    table: str
    quality: float | None
    data: PrimitiveData
    id: str | None = None


@runtime_checkable
class Learner(Protocol):
    """Ask for trials, be told their outcomes, say when done; state() round-trips as JSON."""

    def ask(self) -> list[Ask]:
        """Trials to run now; empty while the learner waits for outstanding results."""
        ...

    def tell(self, key: str, result: TrialResult | None, error: str | None = None) -> None:
        """The outcome of trial `key`: a result, or None and the reason it failed."""
        ...

    @property
    def done(self) -> bool: ...

    def progress(self) -> Progress: ...

    def take_primitives(self) -> list[NewPrimitive]:
        """Primitives finished since the last call (each returned once)."""
        ...

    def result(self) -> dict[str, Any]:
        """A JSON-able summary of the finished job."""
        ...

    def state(self) -> dict[str, Any]:
        """Everything needed to resume: JSON-able, including the RNG state."""
        ...

    @classmethod
    def required_primitives(cls, spec: JobSpec) -> list[str]:
        """Ids of stored primitives the job needs (a DMP to reproduce, a SOM); fetched first."""
        ...

    @classmethod
    def create(cls, spec: JobSpec, primitives: dict[str, Primitive]) -> Learner:
        """A fresh learner for `spec`, given the primitives `required_primitives` named."""
        ...

    @classmethod
    def from_state(cls, spec: JobSpec, state: dict[str, Any]) -> Learner: ...


@runtime_checkable
class PartedLearner(Protocol):
    """A learner whose state is a list of independent parts (an ES table's entries).

    ``state()`` is ``{**head, "parts": [part, ...]}``; `checkpoint` hands out only the parts
    that changed, each without its growing history, plus the history values appended since,
    so the service rewrites one part of constant size per trial instead of the whole table (a
    trial's checkpoint costs O(1), not O(parts) nor O(generations)). `from_state` takes the
    assembled dict, each part's history under ``"log"``.
    """

    def checkpoint(self, full: bool) -> tuple[dict[str, Any], dict[int, dict[str, Any]],
                                              dict[int, list[Any]]]:
        """(the state without its parts, {index: state} of the parts changed since the last
        call, or of every part when `full`, {index: log values appended since, or all})."""
        ...


@runtime_checkable
class FailingLearner(Protocol):
    """A learner that can finish without success (a demonstration that dropped its object):
    once done, a `failure` ends the job failed with it as the error, after any primitives the
    learner kept are stored."""

    @property
    def failure(self) -> str | None: ...


@runtime_checkable
class TableLearner(Protocol):
    """A learner that reads whole stored tables (an ES table to look commands up in).

    The orchestrator lists each table at submission and passes its primitives to `create`
    with those `required_primitives` named (by id), as it fetches a DMP or a SOM, so the
    learner stays free of I/O and an empty table is a not_found `Error` at submit time.
    """

    @classmethod
    def required_tables(cls, spec: JobSpec) -> list[tuple[str, str]]:
        """(primitive kind, table) pairs the job reads whole."""
        ...


@runtime_checkable
class MemoryLearner(Protocol):
    """A learner that starts from what earlier jobs stored, if anything (a novelty job's known
    shapes and their push primitives).

    Like `TableLearner`'s tables, the orchestrator lists each at submission and passes their
    primitives to `create`; unlike them, an empty one is no error (a first job knows nothing).
    """

    @classmethod
    def memory_tables(cls, spec: JobSpec) -> list[tuple[str, str]]:
        """(primitive kind, table) pairs the job starts from, whole; empty ones too."""
        ...
