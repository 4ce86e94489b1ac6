"""Trial requests and results (one pair per trial kind) and the lease protocol around them."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, TypeAdapter

from schemas.base import Finite, Wire
from schemas.dmp import DmpDemoRequest, DmpDemoResult, DmpExecRequest, DmpExecResult
from schemas.es import EsTrialRequest, EsTrialResult
from schemas.novelty import (
    NoveltyPushRequest,
    NoveltyPushResult,
    SomBabbleRequest,
    SomBabbleResult,
)

TrialRequest = Annotated[EsTrialRequest | SomBabbleRequest | NoveltyPushRequest
                         | DmpDemoRequest | DmpExecRequest,
                         Field(discriminator="kind")]
TrialResult = Annotated[EsTrialResult | SomBabbleResult | NoveltyPushResult
                        | DmpDemoResult | DmpExecResult,
                        Field(discriminator="kind")]

TRIAL_REQUEST = TypeAdapter(TrialRequest)
TRIAL_RESULT = TypeAdapter(TrialResult)


def trial_kinds() -> list[str]:
    """Every trial kind the contract knows."""
    members = getattr(TrialRequest.__origin__, "__args__", None) or (TrialRequest.__origin__,)
    return [m.model_fields["kind"].default for m in members]


class LeaseRequest(Wire):
    """A worker asking `trials/lease` for one trial of the kinds it runs."""

    worker_id: str = Field(min_length=1, max_length=128)
    kinds: list[str] = Field(min_length=1, max_length=32)
    wait_s: Finite = Field(0.0, ge=0, le=30, description="Long-poll: hold the query this long "
                           "for work to appear instead of answering 'none' at once.")


class Lease(Wire):
    """One trial handed to one worker until `deadline` (unix seconds)."""

    job_id: str
    trial_id: str
    attempt: int
    deadline: float
    request: TrialRequest


class LeaseReply(Wire):
    """A lease, or none and how long to wait before asking again."""

    lease: Lease | None = None
    retry_after_s: Finite = 0.0


class TrialOutcome(Wire):
    """What a worker puts on `trials/{job}/{trial}/result`: a result or the reason it failed."""

    job_id: str
    trial_id: str
    worker_id: str
    attempt: int = 1
    result: TrialResult | None = None
    error: str | None = Field(None, max_length=4000)
