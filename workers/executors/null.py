"""The `null` executor: answers at once (or after `sleep_s`), for platform benchmarks and tests."""

from __future__ import annotations

import time
from typing import ClassVar

from schemas.null import NullTrialRequest, NullTrialResult
from workers.executors.base import TrialFailed


class NullExecutor:
    """Echoes the request's seed; fails on request. No physics."""

    kind: ClassVar[str] = "null"

    def run(self, request: NullTrialRequest) -> NullTrialResult:
        if request.sleep_s > 0:
            time.sleep(request.sleep_s)
        if request.fail:
            raise TrialFailed("the null trial was asked to fail")
        return NullTrialResult(echo=request.seed)

    def example_request(self) -> NullTrialRequest:
        """The smallest request: answer at once."""
        return NullTrialRequest(seed=1)
