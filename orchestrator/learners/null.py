"""The `null` job's learner: asks for null trials, `width` at a time, until `trials` are counted.

Nothing is learned: it exists to drive the platform (leases, batches, counting, checkpoints)
at full speed in benchmarks and tests, through the same protocol as every learner. With
`group` set it asks the way a generational learner does: chains of groups, each group asked
when the chain's last one is all told, so the round trip between groups is on the path.
"""

from __future__ import annotations

from typing import Any

from orchestrator.learners.base import Ask, NewPrimitive, SpecLearner
from schemas.jobs import Progress
from schemas.null import NullJob, NullTrialRequest
from schemas.trials import TrialResult


class NullLearner(SpecLearner):
    """Counts outcomes; keeps `width` trials in flight."""

    job = NullJob

    def __init__(self, spec: NullJob, state: dict[str, Any] | None = None) -> None:
        self.spec = spec
        state = state or {}
        self.asked: int = state.get("asked", 0)
        self.told: int = state.get("told", 0)
        self.failed: int = state.get("failed", 0)
        self.outstanding: set[str] = set(state.get("outstanding", []))

    def ask(self) -> list[Ask]:
        """New trials up to `width` in flight and `trials` in all: one at a time, or whole
        groups, each of a chain whose last group is all told."""
        size = self.spec.group
        if size:
            busy = {int(k[1:]) // size for k in self.outstanding}  # groups still open
            room = max(1, self.spec.width // size) - len(busy)
            room = min(max(0, room) * size, self.spec.trials - self.asked)
        else:
            room = min(self.spec.width - len(self.outstanding), self.spec.trials - self.asked)
        asks = []
        for n in range(self.asked, self.asked + max(0, room)):
            fail = self.spec.fail_every > 0 and (n + 1) % self.spec.fail_every == 0
            key = f"t{n}"
            self.outstanding.add(key)
            asks.append(Ask(key, NullTrialRequest(seed=n, sleep_s=self.spec.sleep_s, fail=fail),
                            group=f"g{n // size}" if size else None))
        self.asked += len(asks)
        return asks

    def tell(self, key: str, result: TrialResult | None, error: str | None = None) -> None:
        """Count one outcome (a key not in flight, such as a duplicate, is ignored)."""
        if key not in self.outstanding:
            return
        self.outstanding.discard(key)
        self.told += 1
        self.failed += result is None

    @property
    def done(self) -> bool:
        return self.told >= self.spec.trials

    def progress(self) -> Progress:
        return Progress(done=self.told, total=self.spec.trials, unit="trials",
                        message=f"{self.failed} failed")

    def take_primitives(self) -> list[NewPrimitive]:
        """A null job learns nothing."""
        return []

    def result(self) -> dict[str, Any]:
        return {"trials": self.told, "failed": self.failed}

    def state(self) -> dict[str, Any]:
        return {"asked": self.asked, "told": self.told, "failed": self.failed,
                "outstanding": sorted(self.outstanding)}
