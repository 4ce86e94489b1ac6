"""Base classes every job spec, trial request and trial result derive from."""

from __future__ import annotations

from typing import Annotated

from pydantic import AllowInfNan, BaseModel, ConfigDict, Field

Finite = Annotated[float, AllowInfNan(False)]
"""A float that rejects NaN and infinities, checked inside pydantic-core (a Python validator
per float was a quarter of decoding a batch of leases). Every float of a `Wire` model is
finite by that model's config as well; the fields marked Finite were the ones checked before
the config was."""


class Wire(BaseModel):
    """A message on the bus: unknown fields are refused so typos are caught, not ignored, and
    no float anywhere in it (nested lists and dicts, an integer too large for a float) may be
    NaN or infinite, which JSON cannot carry: a model holding one would be written with null
    there, and that no longer reads back."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Envelope(Wire):
    """What carries trials between services (lease queries, leases, outcomes): fields it does
    not know are ignored, so a service older than its peer still reads what the peer added
    (a rack is upgraded one machine at a time). A field added to an envelope must therefore
    be one an older reader may safely ignore; what a trial is (its request and result) and
    everything a user sends stay strict."""

    model_config = ConfigDict(extra="ignore")


class JobSpecBase(Wire):
    """What every job kind carries besides its own parameters."""

    name: str = Field("", max_length=200, description="A label for people; not unique.")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="Seeds every random choice of the job.")
    max_consecutive_failures: int = Field(
        10, ge=1, le=10_000, description="Fail the job after this many failed trials in a row."
    )
    lease_s: float = Field(
        30.0, gt=0, le=3600, description="How long a worker may hold one trial before re-issue."
    )
    trial_step_budget: int = Field(
        200_000, ge=1, le=50_000_000, description="Each trial's budget of mj_step calls."
    )


class TrialRequestBase(Wire):
    """A trial is a pure function of its request; the seed drives its sensor noise."""

    seed: int = Field(0, ge=0, le=2**32 - 1)
    step_budget: int = Field(
        200_000, ge=1, le=50_000_000, description="Fail the trial past this many mj_step calls."
    )


class TrialResultBase(Wire):
    """What every trial result reports besides its own measurements."""

    sim_steps: int = Field(0, ge=0)
    wall_s: float = Field(0.0, ge=0)
