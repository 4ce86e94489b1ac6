"""The `null` trial and job kinds: a trial that returns at once (or after `sleep_s`).

Built in for benchmarks and tests of the platform itself (`dexlab bench dispatch`, the batch
fault tests): they measure and exercise leasing, batching and counting without MuJoCo.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.base import Finite, JobSpecBase, TrialRequestBase, TrialResultBase


class NullTrialRequest(TrialRequestBase):
    """Return at once, after `sleep_s`, or fail with a reason when `fail` is set."""

    kind: Literal["null"] = "null"
    sleep_s: Finite = Field(0.0, ge=0, le=60, description="Wall time the trial takes.")
    fail: bool = Field(False, description="Fail the trial (TrialFailed) instead of answering.")


class NullTrialResult(TrialResultBase):
    """The request's seed, echoed: lets a test check that each result answers its request."""

    kind: Literal["null"] = "null"
    echo: int = Field(ge=0)


class NullJob(JobSpecBase):
    """Run `trials` null trials, at most `width` in flight at once; nothing is learned."""

    kind: Literal["null"] = "null"
    trials: int = Field(1000, ge=1, le=10_000_000, description="Null trials to run.")
    width: int = Field(64, ge=1, le=100_000, description="Trials asked for at a time.")
    sleep_s: Finite = Field(0.0, ge=0, le=60, description="Wall time of each trial.")
    fail_every: int = Field(0, ge=0, description="Make every n-th trial fail (0: none).")
    group: int = Field(0, ge=0, le=10_000, description=(
        "Ask trials in groups of this many that the learner waits on together, as an ES "
        "generation is: `width // group` chains, each asking its next group only when the "
        "last one is all told (0: every trial on its own)."))

