"""In-memory lease bookkeeping: queues of pending trials per job, leases with deadlines.

Fair sharing: each trial of a lease batch goes to the job with the fewest trials out on lease
right now (ties to the job served longest ago), so several jobs progress together whatever
their sizes. A learner's group of trials (an ES entry's generation) is leased whole to one
worker when the batch has room for it, so the worker that finishes it can report it at once.
The jobs' ranks live in a heap per trial kind, kept up to date as leases come and go, and the
queued trials and open groups in counters, so a lease costs about the same with 10 active jobs
as with 10,000 (it scanned them all before: 5 ms a batch at 1,000 jobs, BENCHMARKS.md).
Thread-safe behind its own short lock: the lease path (zenoh query threads) and the result
path (the job driver) never wait on each other's longer work.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections import deque
from collections.abc import Iterable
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
    holder: str | None = None  # the worker of the last recorded attempt (a resumed job's)


@dataclass
class _JobQueue:
    lease_s: float
    pending: dict[str, deque[str]] = field(default_factory=dict)  # kind -> trial ids
    trials: dict[str, _Trial] = field(default_factory=dict)  # every open trial of the job
    groups: dict[str, int] = field(default_factory=dict)  # open trials by group
    leased: int = 0
    last_served: int = 0
    ranked: dict[str, tuple[int, int]] = field(default_factory=dict)
    """The rank (leased, last_served) of its live entry in each kind's heap it is in."""

    @property
    def rank(self) -> tuple[int, int]:
        return self.leased, self.last_served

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
        self._granted_at = 0.0  # when the oldest of `_granted` was granted (monotonic)
        self._tick = 0
        self._ranked: dict[str, list[tuple[int, int, str]]] = {}
        """By kind, a heap of (leased, last_served, job) of the jobs with queued trials of it,
        kept lazily: an entry whose job has gone, changed rank or emptied that queue is
        dropped when it comes up."""
        self._queued: dict[str, int] = {}  # queued trials by kind, over every job
        self._groups = 0  # open groups, over every job
        self._lock = threading.Lock()

    def add_job(self, job_id: str, lease_s: float) -> None:
        """Make a job known (its trials are leased for `lease_s` seconds each)."""
        with self._lock:
            self._jobs.setdefault(job_id, _JobQueue(lease_s))

    def add(self, job_id: str, trials: list[tuple[str, str, str]],
            attempts: dict[str, int] | None = None,
            groups: dict[str, str] | None = None,
            holders: dict[str, str] | None = None) -> None:
        """Queue `(trial_id, kind, request JSON)` trials of a job, with their earlier attempts
        and the workers that held them (a resumed job's) and their groups (`Ask.group`); the
        job must be known."""
        attempts, groups, holders = attempts or {}, groups or {}, holders or {}
        with self._lock:
            q = self._jobs[job_id]
            for trial_id, kind, body in trials:
                self._open(q, trial_id, _Trial(kind, body, attempts.get(trial_id, 0),
                                               group=groups.get(trial_id),
                                               holder=holders.get(trial_id)))
                self._enqueue(q, trial_id, kind)
            self._rank(job_id, q)

    def remove_job(self, job_id: str) -> None:
        """Forget a finished or cancelled job: its queue, its trials and its leases."""
        with self._lock:
            q = self._jobs.pop(job_id, None)
            if q is None:
                return  # its heap entries go stale with it
            for trial_id in q.trials:
                self._drop_lease((job_id, trial_id))
            for kind, ids in q.pending.items():
                if ids:
                    _count_down(self._queued, kind, len(ids))
            self._groups -= len(q.groups)

    def lease(self, worker_id: str, kinds: set[str], n: int, now: float,
              workers: int = 1) -> list[Grant]:
        """Hand up to `n` trials of `kinds` to `worker_id`, fairly across jobs: one trial at a
        time by rank, or a group of trials at once (`_pick`). A group goes whole, or as much of
        it as fits when it comes first; a later one that does not fit waits for the worker's
        next ask, and its job sits out the rest of the batch (after `PASS` such jobs the batch
        ends, so a lease never walks every job).

        A worker keeps busy while one group's results travel if it holds part of another, so
        with fewer than two open groups for each of the `workers` live workers, each group is
        split among as many workers as that takes (`_spread`)."""
        grants: list[Grant] = []
        with self._lock:
            spread = _spread(workers, self._groups)
            taken: dict[str, dict[str, int]] = {}  # this batch's trials by job and group
            passed: list[tuple[str, str]] = []  # (kind, job) popped, ranked again after
            sitting: set[str] = set()  # jobs whose next group did not fit: out of this batch
            while len(grants) < n and len(sitting) < PASS:
                top = self._top(kinds)
                if top is None:
                    break
                kind, job_id = top
                q = self._jobs[job_id]
                del q.ranked[kind]
                picked = [] if job_id in sitting else _pick(
                    q, q.pending[kind], n - len(grants), not grants, spread,
                    taken.setdefault(job_id, {}))
                if not picked:
                    passed.append((kind, job_id))
                    sitting.add(job_id)
                    continue
                _count_down(self._queued, kind, len(picked))
                grants += [self._grant(worker_id, job_id, q, t, now) for t in picked]
                self._tick += 1
                q.last_served = self._tick
                self._rank(job_id, q)
            for kind, job_id in passed:
                self._rank(job_id, self._jobs[job_id], [kind])
        return grants

    def _top(self, kinds: set[str]) -> tuple[str, str] | None:
        """(kind, job) of the best-ranked live entry over the heaps of `kinds`, popped; stale
        entries above it are dropped. A job first in several heaps gives the kind it queued
        first."""
        best: tuple[int, int, str] | None = None
        best_kind = ""
        for kind in kinds:
            heap = self._ranked.get(kind)
            while heap:
                leased, served, job_id = top = heap[0]
                q = self._jobs.get(job_id)
                if q is not None and q.ranked.get(kind) == (leased, served):
                    if q.pending.get(kind):
                        break
                    del q.ranked[kind]  # live but with nothing queued: out, so `_rank` puts
                    # it back when the kind's trials come again (else the job would starve)
                heapq.heappop(heap)  # stale: the job's live entry, if any, is further down
            else:
                continue
            if best is None or top < best or (top == best and self._queued_first(
                    self._jobs[top[2]], kind, best_kind)):
                best, best_kind = top, kind
        if best is None:
            return None
        heapq.heappop(self._ranked[best_kind])
        return best_kind, best[2]

    @staticmethod
    def _queued_first(q: _JobQueue, kind: str, other: str) -> bool:
        order = list(q.pending)
        return order.index(kind) < order.index(other)

    def _rank(self, job_id: str, q: _JobQueue, kinds: Iterable[str] | None = None) -> None:
        """Enter the job in the heap of each kind (of `kinds`) it has queued trials of, at its
        current rank, where it is not there at that rank already; a heap whose stale entries
        outnumber its live ones is rebuilt."""
        rank = q.rank
        for kind in q.pending if kinds is None else kinds:
            if q.ranked.get(kind) == rank or not q.pending[kind]:
                continue
            q.ranked[kind] = rank
            heap = self._ranked.setdefault(kind, [])
            heapq.heappush(heap, (*rank, job_id))
            if len(heap) > 2 * len(self._jobs) + 64:
                heap[:] = [(*jq.ranked[kind], j) for j, jq in self._jobs.items()
                           if kind in jq.ranked]
                heapq.heapify(heap)

    def _open(self, q: _JobQueue, trial_id: str, trial: _Trial) -> None:
        groups = len(q.groups)
        q.open(trial_id, trial)
        self._groups += len(q.groups) - groups

    def _drop(self, q: _JobQueue, trial_id: str) -> _Trial | None:
        groups = len(q.groups)
        trial = q.drop(trial_id)
        self._groups += len(q.groups) - groups
        return trial

    def _enqueue(self, q: _JobQueue, trial_id: str, kind: str, front: bool = False) -> None:
        """Queue a trial at the back (new work) or the front (a re-issue)."""
        ids = q.pending.setdefault(kind, deque())
        ids.appendleft(trial_id) if front else ids.append(trial_id)
        self._queued[kind] = self._queued.get(kind, 0) + 1

    def _unqueue(self, q: _JobQueue, trial_id: str, kind: str) -> None:
        """Take a trial out of the middle of its job's queue."""
        q.pending[kind].remove(trial_id)
        _count_down(self._queued, kind)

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
        if not self._granted:
            self._granted_at = time.monotonic()
        self._granted.append((job_id, trial_id, t.attempts, worker_id))
        return Grant(job_id, trial_id, t.attempts, info.deadline, t.body, t.group)

    def unrecorded_for(self, now: float) -> float:
        """How long (s, monotonic `now`) the oldest lease not yet taken has waited; 0 if none."""
        return now - self._granted_at if self._granted else 0.0

    def take_granted(self) -> list[tuple[str, str, int, str]]:
        """`(job, trial, attempt, worker)` of the leases granted since the last call, for the
        driver to persist with its next commit (a restart then knows every attempt number)."""
        with self._lock:
            out, self._granted = self._granted, []
        return out

    def regrant(self, granted: list[tuple[str, str, int, str]]) -> None:
        """Give back what `take_granted` returned when it could not be written."""
        with self._lock:
            if granted and not self._granted:
                self._granted_at = time.monotonic()
            self._granted[:0] = granted

    def accept(self, job_id: str, trial_id: str, worker_id: str, attempt: int) -> str | None:
        """The trial's kind if a result counts: its trial is open and it comes from a lease
        this orchestrator granted, the live one, or with no lease held (after a restart) the
        last recorded attempt and its worker, not revoked; never attempt 0 nor a trial that
        was only queued. Else None; an accepted trial is closed, so a duplicate is refused."""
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
                self._rank(job_id, q)
            elif (t.attempts == 0 or attempt != t.attempts or t.revoked
                  or worker_id != t.holder):
                return None  # never leased, leased since, or not this worker's lease
            else:
                self._unqueue(q, trial_id, t.kind)
            self._drop(q, trial_id)
            return t.kind

    def close(self, job_id: str, trial_id: str) -> None:
        """End a trial without a result (it lost its every lease): drop it, its lease or its
        place in the queue (a lost lease is re-queued before it is found out of attempts)."""
        with self._lock:
            q = self._jobs.get(job_id)
            t = self._drop(q, trial_id) if q else None
            if q is None or t is None:
                return
            if self._drop_lease((job_id, trial_id)) is not None:
                q.leased -= 1
                self._rank(job_id, q)
            else:
                self._unqueue(q, trial_id, t.kind)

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
        self._enqueue(q, key[1], t.kind, front=True)  # a re-issue goes before new work
        self._rank(key[0], q)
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
            queued = sum(self._queued.get(k, 0) for k in kinds)
            if not queued:
                return 0
            mine = self._held.get(worker_id, 0)
            share = -(-(queued + len(self._leases)) // max(1, workers)) - mine
            return max(share, 0 if mine else 1)

    def queued_total(self, kinds: set[str] | None = None) -> int:
        """Trials waiting for a lease, over every job (of `kinds`, if given)."""
        with self._lock:
            if kinds is None:
                return sum(self._queued.values())
            return sum(self._queued.get(k, 0) for k in kinds)


SCAN = 256
"""How far into a job's queue a lease looks past groups the batch may take no more of."""
PASS = 16
"""How many jobs a lease batch lets sit out (their next group does not fit what room is left)
before it ends with that room unused: the worker asks again, and they come first then."""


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


def _count_down(counts: dict[str, int], key: str, n: int = 1) -> None:
    """`n` fewer of `key` in `counts`, which holds no zeros."""
    left = counts[key] - n
    if left:
        counts[key] = left
    else:
        del counts[key]
