"""In-memory lease bookkeeping: queues of pending trials per job, leases with deadlines.

Fair sharing: a lease goes to the job with the fewest trials out on lease right now (ties to
the job served longest ago), so several jobs progress together whatever their sizes.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class LeaseInfo:
    """Who holds a trial and until when."""

    worker_id: str
    deadline: float
    attempt: int


@dataclass
class _JobQueue:
    pending: deque[tuple[str, str]] = field(default_factory=deque)  # (trial_id, kind)
    leased: int = 0
    last_served: int = 0


TrialKey = tuple[str, str]  # (job_id, trial_id)


class Scheduler:
    """Pending queues and leases; the orchestrator service calls it under its lock."""

    def __init__(self) -> None:
        self._jobs: dict[str, _JobQueue] = {}
        self._leases: dict[TrialKey, LeaseInfo] = {}
        self._kinds: dict[TrialKey, str] = {}
        self._tick = 0

    def add(self, job_id: str, trial_id: str, kind: str, front: bool = False) -> None:
        """Queue a trial (front: a re-issue goes before new work)."""
        q = self._jobs.setdefault(job_id, _JobQueue())
        self._kinds[(job_id, trial_id)] = kind
        (q.pending.appendleft if front else q.pending.append)((trial_id, kind))

    def remove_job(self, job_id: str) -> None:
        """Forget a finished or cancelled job: its queue and its leases."""
        self._jobs.pop(job_id, None)
        for key in [k for k in self._leases if k[0] == job_id]:
            del self._leases[key]
        for key in [k for k in self._kinds if k[0] == job_id]:
            del self._kinds[key]

    def lease(self, worker_id: str, kinds: set[str], now: float,
              lease_s: Callable[[str], float] = lambda job_id: 30.0,
              attempts: Callable[[TrialKey], int] = lambda key: 0) -> TrialKey | None:
        """Hand the next trial of one of `kinds` to `worker_id`, fairly across jobs.

        `lease_s(job_id)` is the job's lease length, `attempts(key)` the trial's leases so far.
        """
        best: tuple[int, int, str] | None = None
        for job_id, q in self._jobs.items():
            if any(kind in kinds for _, kind in q.pending):
                rank = (q.leased, q.last_served, job_id)
                if best is None or rank < best:
                    best = rank
        if best is None:
            return None
        job_id = best[2]
        q = self._jobs[job_id]
        i = next(i for i, (_, kind) in enumerate(q.pending) if kind in kinds)
        trial_id = q.pending[i][0]
        del q.pending[i]
        key = (job_id, trial_id)
        attempt = attempts(key) + 1
        self._leases[key] = LeaseInfo(worker_id, now + lease_s(job_id), attempt)
        q.leased += 1
        self._tick += 1
        q.last_served = self._tick
        return key

    def holder(self, key: TrialKey) -> LeaseInfo | None:
        return self._leases.get(key)

    def complete(self, key: TrialKey) -> None:
        """The trial's result was accepted: end its lease."""
        if self._leases.pop(key, None) is not None and key[0] in self._jobs:
            self._jobs[key[0]].leased -= 1
        self._kinds.pop(key, None)

    def _requeue(self, key: TrialKey) -> None:
        del self._leases[key]
        q = self._jobs.get(key[0])
        if q is not None:
            q.leased -= 1
            q.pending.appendleft((key[1], self._kinds[key]))

    def expire(self, now: float) -> list[TrialKey]:
        """Re-queue every lease past its deadline; returns their keys."""
        late = [k for k, info in self._leases.items() if info.deadline < now]
        for key in late:
            self._requeue(key)
        return late

    def release_worker(self, worker_id: str) -> list[TrialKey]:
        """Re-queue every lease a (dead) worker held."""
        held = [k for k, info in self._leases.items() if info.worker_id == worker_id]
        for key in held:
            self._requeue(key)
        return held

    def pending(self, job_id: str) -> int:
        q = self._jobs.get(job_id)
        return len(q.pending) if q else 0

    def leased(self, job_id: str) -> int:
        q = self._jobs.get(job_id)
        return q.leased if q else 0

    def queued_total(self) -> int:
        return sum(len(q.pending) for q in self._jobs.values())
