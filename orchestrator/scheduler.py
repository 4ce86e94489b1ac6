"""In-memory lease bookkeeping: queues of pending trials per job, leases with deadlines.

Fair sharing: each trial of a lease batch goes to the job with the fewest trials out on lease
right now (ties to the job served longest ago), so several jobs progress together whatever
their sizes. A learner's group of trials (an ES entry's generation) is leased whole to one
worker when the batch has room for it, so the worker that finishes it can report it at once.
Thread-safe behind its own short lock: the lease path (zenoh query threads) and the result
path (the job driver) never wait on each other's longer work.
"""

from __future__ import annotations

import heapq
import itertools
import threading
from collections import deque
from dataclasses import dataclass, field

TrialKey = tuple[str, str]  # (job_id, trial_id)


@dataclass
class LeaseInfo:
    """Who holds a trial and until when."""

    worker_id: str
    deadline: float
    attempt: int


@dataclass
class Grant:
    """One trial leased by `lease`: what the lease reply and the attempt record need."""

    job_id: str
    trial_id: str
    attempt: int
    deadline: float
    body: str  # the request's JSON, serialised once when the learner asked for it
    group: str | None = None


@dataclass
class _Trial:
    kind: str
    body: str
    attempts: int = 0
    revoked: bool = False  # its last lease expired or its worker died
    group: str | None = None


@dataclass
class _JobQueue:
    lease_s: float
    pending: dict[str, deque[str]] = field(default_factory=dict)  # kind -> trial ids
    trials: dict[str, _Trial] = field(default_factory=dict)  # every open trial of the job
    groups: dict[str, int] = field(default_factory=dict)  # open trials by group
    leased: int = 0
    last_served: int = 0

    def pending_count(self, kinds: set[str] | None = None) -> int:
        return sum(len(q) for k, q in self.pending.items() if kinds is None or k in kinds)

    def open(self, trial_id: str, trial: _Trial) -> None:
        """Make `trial` open (not yet queued)."""
        self.trials[trial_id] = trial
        if trial.group is not None:
            self.groups[trial.group] = self.groups.get(trial.group, 0) + 1

    def drop(self, trial_id: str) -> _Trial | None:
        """Forget an open trial (concluded or closed); None if it was not open."""
        trial = self.trials.pop(trial_id, None)
        if trial is not None and trial.group is not None:
            _count_down(self.groups, trial.group)
        return trial


class Scheduler:
    """Pending queues, open trials and leases of every active job."""

    def __init__(self) -> None:
        self._jobs: dict[str, _JobQueue] = {}
        self._leases: dict[TrialKey, LeaseInfo] = {}
        self._held: dict[str, int] = {}  # leases held, by worker
        self._granted: list[tuple[str, str, int, str]] = []
        self._tick = 0
        self._lock = threading.Lock()

    def add_job(self, job_id: str, lease_s: float) -> None:
        """Make a job known (its trials are leased for `lease_s` seconds each)."""
        with self._lock:
            self._jobs.setdefault(job_id, _JobQueue(lease_s))

    def add(self, job_id: str, trials: list[tuple[str, str, str]],
            attempts: dict[str, int] | None = None,
            groups: dict[str, str] | None = None) -> None:
        """Queue `(trial_id, kind, request JSON)` trials of a job, with their earlier attempts
        (a resumed job's) and their groups (`Ask.group`); the job must be known."""
        attempts, groups = attempts or {}, groups or {}
        with self._lock:
            q = self._jobs[job_id]
            for trial_id, kind, body in trials:
                q.open(trial_id, _Trial(kind, body, attempts.get(trial_id, 0),
                                        group=groups.get(trial_id)))
                q.pending.setdefault(kind, deque()).append(trial_id)

    def remove_job(self, job_id: str) -> None:
        """Forget a finished or cancelled job: its queue, its trials and its leases."""
        with self._lock:
            q = self._jobs.pop(job_id, None)
            if q is None:
                return
            for trial_id in q.trials:
                self._drop_lease((job_id, trial_id))

    def lease(self, worker_id: str, kinds: set[str], n: int, now: float,
              workers: int = 1) -> list[Grant]:
        """Hand up to `n` trials of `kinds` to `worker_id`, fairly across jobs: one trial at a
        time by rank, or a group of trials at once (`_pick`). A group goes whole, or as much of
        it as fits when it comes first; a later one that does not fit waits for the worker's
        next ask, and its job sits out the rest of the batch.

        A worker keeps busy while one group's results travel if it holds part of another, so
        with fewer than two open groups for each of the `workers` live workers, each group is
        split among as many workers as that takes (`_spread`)."""
        grants: list[Grant] = []
        with self._lock:
            spread = _spread(workers, sum(len(q.groups) for q in self._jobs.values()))
            taken: dict[str, dict[str, int]] = {}  # this batch's trials by job and group
            ranked = [(q.leased, q.last_served, job_id) for job_id, q in self._jobs.items()
                      if q.pending_count(kinds)]
            heapq.heapify(ranked)
            while ranked and len(grants) < n:
                _, _, job_id = heapq.heappop(ranked)
                q = self._jobs[job_id]
                kind = next(k for k, ids in q.pending.items() if ids and k in kinds)
                picked = _pick(q, q.pending[kind], n - len(grants), not grants, spread,
                               taken.setdefault(job_id, {}))
                if not picked:
                    continue  # this job sits out the rest of the batch
                grants += [self._grant(worker_id, job_id, q, t, now) for t in picked]
                self._tick += 1
                q.last_served = self._tick
                if q.pending_count(kinds):
                    heapq.heappush(ranked, (q.leased, q.last_served, job_id))
        return grants

    def _grant(self, worker_id: str, job_id: str, q: _JobQueue, trial_id: str,
               now: float) -> Grant:
        """Lease one trial popped from its queue (under the lock)."""
        t = q.trials[trial_id]
        t.attempts += 1
        t.revoked = False
        info = LeaseInfo(worker_id, now + q.lease_s, t.attempts)
        self._leases[(job_id, trial_id)] = info
        self._held[worker_id] = self._held.get(worker_id, 0) + 1
        q.leased += 1
        self._granted.append((job_id, trial_id, t.attempts, worker_id))
        return Grant(job_id, trial_id, t.attempts, info.deadline, t.body, t.group)

    @property
    def granted_unrecorded(self) -> int:
        """Leases granted since the last `take_granted`."""
        return len(self._granted)

    def take_granted(self) -> list[tuple[str, str, int, str]]:
        """`(job, trial, attempt, worker)` of the leases granted since the last call, for the
        driver to persist with its next commit (a restart then knows every attempt number)."""
        with self._lock:
            out, self._granted = self._granted, []
        return out

    def regrant(self, granted: list[tuple[str, str, int, str]]) -> None:
        """Give back what `take_granted` returned when it could not be written."""
        with self._lock:
            self._granted[:0] = granted

    def accept(self, job_id: str, trial_id: str, worker_id: str, attempt: int) -> str | None:
        """The trial's kind if a result counts: its trial is open and it comes from the live
        lease (or, with no lease known, e.g. after a restart, from the last attempt, not
        revoked); else None. An accepted trial is closed, so a duplicate is refused."""
        with self._lock:
            q = self._jobs.get(job_id)
            t = q.trials.get(trial_id) if q else None
            if q is None or t is None:
                return None  # unknown, finished or counted already
            holder = self._leases.get((job_id, trial_id))
            if holder is not None:
                if holder.worker_id != worker_id or holder.attempt != attempt:
                    return None  # a revoked lease's late result
                self._drop_lease((job_id, trial_id))
                q.leased -= 1
            elif attempt != t.attempts or t.revoked:
                return None
            else:
                q.pending[t.kind].remove(trial_id)
            q.drop(trial_id)
            return t.kind

    def close(self, job_id: str, trial_id: str) -> None:
        """End a trial without a result (it lost its every lease): drop it, its lease or its
        place in the queue (a lost lease is re-queued before it is found out of attempts)."""
        with self._lock:
            q = self._jobs.get(job_id)
            t = q.drop(trial_id) if q else None
            if q is None or t is None:
                return
            if self._drop_lease((job_id, trial_id)) is not None:
                q.leased -= 1
            else:
                q.pending[t.kind].remove(trial_id)

    def _drop_lease(self, key: TrialKey) -> LeaseInfo | None:
        info = self._leases.pop(key, None)
        if info is not None:
            _count_down(self._held, info.worker_id)
        return info

    def _requeue(self, key: TrialKey) -> int:
        self._drop_lease(key)
        q = self._jobs[key[0]]
        q.leased -= 1
        t = q.trials[key[1]]
        t.revoked = True
        q.pending[t.kind].appendleft(key[1])  # a re-issue goes before new work
        return t.attempts

    def expire(self, now: float) -> list[tuple[str, str, int]]:
        """Re-queue every lease past its deadline; returns `(job, trial, attempts so far)`."""
        with self._lock:
            late = [k for k, info in self._leases.items() if info.deadline < now]
            return [(*k, self._requeue(k)) for k in late]

    def release_worker(self, worker_id: str) -> list[tuple[str, str, int]]:
        """Re-queue every lease a (dead) worker held; returns `(job, trial, attempts)`."""
        with self._lock:
            held = [k for k, info in self._leases.items() if info.worker_id == worker_id]
            return [(*k, self._requeue(k)) for k in held]

    def open_trials(self, job_id: str) -> int:
        """Trials of the job asked for and not yet concluded (queued or on lease)."""
        with self._lock:
            q = self._jobs.get(job_id)
            return len(q.trials) if q else 0

    def fair_share(self, worker_id: str, kinds: set[str], workers: int) -> int:
        """How many more trials `worker_id` may take so that every one of `workers` workers
        holds about as many as the others: the queue and all leases held, shared out, less
        what it holds (at least 1 while it holds none and there is work)."""
        with self._lock:
            queued = sum(q.pending_count(kinds) for q in self._jobs.values())
            if not queued:
                return 0
            mine = self._held.get(worker_id, 0)
            share = -(-(queued + len(self._leases)) // max(1, workers)) - mine
            return max(share, 0 if mine else 1)

    def queued_total(self, kinds: set[str] | None = None) -> int:
        """Trials waiting for a lease, over every job (of `kinds`, if given)."""
        with self._lock:
            return sum(q.pending_count(kinds) for q in self._jobs.values())


SCAN = 256
"""How far into a job's queue a lease looks past groups the batch may take no more of."""


def _pick(q: _JobQueue, ids: deque[str], room: int, first: bool, spread: int,
          taken: dict[str, int]) -> list[str]:
    """Take the next trials for a batch out of a job's queue `ids`: one ungrouped trial, or the
    run of a group's trials in a row, at most `room`. A group goes whole unless it is the
    batch's first (then as much as fits); split `spread` ways, a batch takes its part of
    each group (`taken` counts them) and looks past groups whose part it has."""
    for i, trial_id in enumerate(itertools.islice(ids, SCAN)):
        group = q.trials[trial_id].group
        if group is None:
            del ids[i]
            return [trial_id]
        part = -(-q.groups[group] // spread) - taken.get(group, 0)
        if spread > 1 and part <= 0:
            continue
        run = 0
        for other in itertools.islice(ids, i, i + room + 1):
            if q.trials[other].group != group:
                break
            run += 1
        want = min(run, part) if spread > 1 else run
        if want > room and not first:
            return []
        take = min(want, room)
        ids.rotate(-i)
        out = [ids.popleft() for _ in range(take)]
        ids.rotate(i)
        taken[group] = taken.get(group, 0) + take
        return out
    return []


def _spread(workers: int, groups: int) -> int:
    """Among how many workers to split each open group so that every one of `workers` holds
    parts of about two groups (1: lease groups whole)."""
    if groups == 0:
        return 1
    return max(1, min(workers, -(-2 * workers // groups)))


def _count_down(counts: dict[str, int], key: str) -> None:
    """One fewer of `key` in `counts`, which holds no zeros."""
    left = counts[key] - 1
    if left:
        counts[key] = left
    else:
        del counts[key]
