"""A running job in the driver's memory: its learner, its counters and its held progress event."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from orchestrator.learners import Learner, PartedLearner
from schemas.jobs import JobEvent


@dataclass
class ActiveJob:
    """A running job in memory: its learner and its counters."""

    row_id: str
    spec: Any
    learner: Learner
    seq: int = 0
    event_seq: int = 0
    trials_done: int = 0
    trials_failed: int = 0
    consecutive_failures: int = 0
    finishing: bool = False
    parts_synced: bool = False  # the stored checkpoint parts match the learner's last write
    log_ends: dict[int, int] = field(default_factory=dict)
    """Each checkpoint log's length as written (where its next value goes)."""
    held_event: Callable[[], JobEvent] | None = None
    """A progress event waiting for its turn (made when it is published)."""
    progress_at: float = 0.0  # when its last progress event was published (monotonic)
    parted: bool = field(init=False)
    """Its learner checkpoints in parts (asked once: a protocol check costs 10 us a call)."""

    def __post_init__(self) -> None:
        self.parted = isinstance(self.learner, PartedLearner)
