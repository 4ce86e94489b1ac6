"""Which shard of a service owns which job: a stable hash of the job id, modulo the shard count.

Orchestrators and recorders shard by job. Every orchestrator shard of a deployment is started
with the same count (`--shard I/N`) and keeps its own SQLite file; a job lives its whole life
on the shard its id hashes to. Keep N fixed for a data directory: a job's shard follows from
its id, so changing N strands jobs on the wrong shard. Recorder shards (their own count) each
write the recordings of the jobs they own, so no two write one job's file.
"""

from __future__ import annotations

import uuid
import zlib
from dataclasses import dataclass


@dataclass(frozen=True)
class Shard:
    """This process's place among `count` shards of its service."""

    index: int = 0
    count: int = 1

    def __post_init__(self) -> None:
        if not 0 <= self.index < self.count:
            raise ValueError(f"shard {self.index}/{self.count}: need 0 <= index < count")

    @classmethod
    def parse(cls, text: str) -> Shard:
        """`"I/N"` (e.g. `"0/2"`), as `--shard` takes it."""
        try:
            index, count = (int(v) for v in text.split("/"))
        except ValueError:
            raise ValueError(f"--shard {text!r}: give INDEX/COUNT, e.g. 0/2") from None
        return cls(index, count)

    @staticmethod
    def of(key: str, count: int) -> int:
        """The shard a job id (or a submit's route) hashes to."""
        return zlib.crc32(key.encode()) % count

    def owns(self, job_id: str) -> bool:
        return self.count == 1 or self.of(job_id, self.count) == self.index

    def takes_submit(self, route: str | None) -> bool:
        """A submit goes to the shard its `route` hashes to (shard 0 without one)."""
        if self.count == 1:
            return True
        return self.of(route, self.count) == self.index if route else self.index == 0

    def new_job_id(self) -> str:
        """A fresh job id that hashes to this shard."""
        while True:
            job_id = "j-" + uuid.uuid4().hex[:12]
            if self.owns(job_id):
                return job_id

    @property
    def db_name(self) -> str:
        """This orchestrator shard's SQLite file name in the data directory."""
        return "orchestrator.sqlite" if self.count == 1 else (
            f"orchestrator-{self.index}of{self.count}.sqlite")

    @property
    def name(self) -> str:
        """`IofN`, as liveliness tokens and recordings name the shard."""
        return f"{self.index}of{self.count}"
