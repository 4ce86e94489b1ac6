"""Trial requests and results (one pair per trial kind) and the lease protocol around them."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, TypeAdapter, model_validator

from schemas.base import Envelope, Finite, Wire
from schemas.dmp import DmpDemoRequest, DmpDemoResult, DmpExecRequest, DmpExecResult
from schemas.es import EsTrialRequest, EsTrialResult
from schemas.novelty import (
    NoveltyPushRequest,
    NoveltyPushResult,
    SomBabbleRequest,
    SomBabbleResult,
)
from schemas.null import NullTrialRequest, NullTrialResult

TrialRequest = Annotated[EsTrialRequest | SomBabbleRequest | NoveltyPushRequest
                         | DmpDemoRequest | DmpExecRequest | NullTrialRequest,
                         Field(discriminator="kind")]
TrialResult = Annotated[EsTrialResult | SomBabbleResult | NoveltyPushResult
                        | DmpDemoResult | DmpExecResult | NullTrialResult,
                        Field(discriminator="kind")]

TRIAL_REQUEST = TypeAdapter(TrialRequest)
TRIAL_RESULT = TypeAdapter(TrialResult)


def trial_kinds() -> list[str]:
    """Every trial kind the contract knows."""
    members = getattr(TrialRequest.__origin__, "__args__", None) or (TrialRequest.__origin__,)
    return [m.model_fields["kind"].default for m in members]


MAX_BATCH = 1024
"""The most trials one lease reply, result batch or request batch carries."""


class LeaseRequest(Envelope):
    """A worker asking `trials/lease` for up to `max_trials` trials of the kinds it runs."""

    worker_id: str = Field(min_length=1, max_length=128)
    kinds: list[str] = Field(min_length=1, max_length=32)
    wait_s: Finite = Field(0.0, ge=0, le=30, description="Long-poll: hold the query this long "
                           "for work to appear instead of answering 'none' at once.")
    max_trials: int = Field(1, ge=1, le=MAX_BATCH, description="Credit: how many trials the "
                            "worker can take now (its free queue depth); the reply holds at "
                            "most this many leases from each orchestrator shard.")


class Lease(Envelope):
    """One trial handed to one worker until `deadline` (unix seconds)."""

    job_id: str
    trial_id: str
    attempt: int
    deadline: float
    request: TrialRequest
    group: str | None = Field(None, max_length=256, description="The trials the learner waits "
                              "on together (an ES entry's generation): the worker puts results "
                              "as soon as it holds no more leases of their group.")


class LeaseReply(Envelope):
    """Leases (none: nothing to do, and how long to wait before asking again)."""

    leases: list[Lease] = Field(default_factory=list, max_length=MAX_BATCH)
    retry_after_s: Finite = 0.0


class TrialOutcome(Envelope):
    """One trial's result or the reason it failed, from the worker that held its lease."""

    job_id: str
    trial_id: str
    worker_id: str
    attempt: int = 1
    result: TrialResult | None = None
    error: str | None = Field(None, max_length=4000)


class TrialOutcomes(Envelope):
    """A batch of one job's outcomes: a worker puts it on `trials/{job}/results` with the
    recordings left out (what the orchestrator counts) and whole on `trials/{job}/recordings`
    (what the recorder and live views show)."""

    job_id: str = Field(min_length=1, max_length=128)
    outcomes: list[TrialOutcome] = Field(min_length=1, max_length=MAX_BATCH)
    batch: str | None = Field(None, max_length=64, description="The worker's name for this "
                              "batch, unique among its batches: the recorder acknowledges it "
                              "by this name (`RecordingAcks`) once it is written.")

    @model_validator(mode="after")
    def _one_job(self) -> TrialOutcomes:
        if any(o.job_id != self.job_id for o in self.outcomes):
            raise ValueError("outcomes: every outcome must belong to the batch's job_id")
        return self


class IssuedTrial(Wire):
    """A trial a learner asked for: its id, its place in the job and its request."""

    trial_id: str
    seq: int
    request: TrialRequest


class IssuedTrials(Wire):
    """What the orchestrator publishes on `trials/{job}/requests` when a learner asks (the
    recorder's view of the requests: a lease travels as a query reply it cannot see)."""

    job_id: str
    trials: list[IssuedTrial] = Field(min_length=1, max_length=100_000)


class IssuedQuery(Wire):
    """The recorder asking `jobs/{id}/trials` which of these trial ids the job issued: results
    it holds whose request announcement it never saw (it was down, or the result came first)."""

    trial_ids: list[str] = Field(min_length=1, max_length=MAX_BATCH)


class IssuedReply(Wire):
    """The orchestrator's answer to an `IssuedQuery`: those of the ids its job issued, with
    their requests as announced; an id left out was never issued."""

    job_id: str
    trials: list[IssuedTrial] = Field(default_factory=list, max_length=MAX_BATCH)


class RecordingAcks(Wire):
    """What a recorder puts on `recorder/acks/{worker}` once it wrote a worker's recording
    batches to its files (or found them nothing to write): the worker forgets them."""

    batches: list[str] = Field(min_length=1, max_length=MAX_BATCH)
