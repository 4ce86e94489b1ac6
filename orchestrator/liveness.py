"""The workers' liveliness tokens as the job driver sees them: alive, just gone, departed."""

from __future__ import annotations

import threading
import time

DEPARTED_S = 600.0
"""How long a worker whose token went is remembered as gone (leased nothing meanwhile)."""


class Liveness:
    """Which workers hold a token; a worker's leases go `grace_s` after its token went (a
    router restart drops every token for a moment)."""

    def __init__(self, grace_s: float) -> None:
        self.grace_s = grace_s
        self._lock = threading.Lock()
        self._dead_since: dict[str, float] = {}
        self.alive: set[str] = set()
        self.departed: dict[str, float] = {}
        """Workers whose token went and has not come back (when), leased nothing; kept
        `DEPARTED_S`."""

    def changed(self, worker_id: str, alive: bool) -> None:
        """A worker's liveliness token appeared or went."""
        with self._lock:
            if alive:
                self.alive.add(worker_id)
                self._dead_since.pop(worker_id, None)
                self.departed.pop(worker_id, None)
            else:
                self.alive.discard(worker_id)
                self._dead_since[worker_id] = self.departed[worker_id] = time.time()

    def gone(self, now: float) -> list[str]:
        """The workers whose token went `grace_s` ago or more, each once (their leases go);
        departures older than `DEPARTED_S` are forgotten."""
        with self._lock:
            gone = [w for w, t in self._dead_since.items() if now - t >= self.grace_s]
            for w in gone:
                del self._dead_since[w]
            for w in [w for w, t in self.departed.items() if now - t >= DEPARTED_S]:
                del self.departed[w]
        return gone
