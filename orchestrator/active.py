"""A running job in the driver's memory: its learner, its counters and its held progress event."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from orchestrator.learners import Learner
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
    held_event: JobEvent | None = None  # a progress event waiting for its turn
    progress_at: float = 0.0  # when its last progress event was published (monotonic)
