"""The `trials/lease` queryable: batches of leases to workers, long-polls while there is no work.

A worker asks for as many trials as its credit allows and gets up to that many in one reply
(at most its fair share of the queue, so one fast worker does not take a whole generation from
the others). With no work the query is parked until trials appear or its `wait_s` runs out; a
worker's newer query supersedes its parked one (answered empty at once), so with several
orchestrator shards a worker is never stuck behind a shard that has nothing for it. The reply
is assembled from each request's JSON serialised once, when the learner asked for it.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from bus import payload_of, reply_bytes, trace
from orchestrator.scheduler import Grant, Scheduler
from schemas.codec import decode
from schemas.trials import LeaseRequest


def lease_reply_json(grants: list[Grant], retry_after_s: float = 0.0) -> bytes:
    """A `LeaseReply`'s JSON, with each request's stored JSON spliced in as it is."""
    leases = ",".join(
        f'{{"job_id":{json.dumps(g.job_id)},"trial_id":{json.dumps(g.trial_id)},'
        f'"attempt":{g.attempt},"deadline":{g.deadline!r},"request":{g.body}'
        + ("}" if g.group is None else f',"group":{json.dumps(g.group)}}}')
        for g in grants)
    return f'{{"leases":[{leases}],"retry_after_s":{retry_after_s!r}}}'.encode()


EMPTY = lease_reply_json([])


@dataclass
class _Parked:
    query: zenoh.Query
    request: LeaseRequest
    kinds: set[str]
    until: float


class LeaseDesk:
    """Answers lease queries from the scheduler's queues; parks them while there is no work."""

    def __init__(self, sched: Scheduler, live_workers: Callable[[], int],
                 max_parked: int = 4096, gone: Callable[[str], bool] = lambda w: False) -> None:
        self.sched = sched
        self.live_workers = live_workers
        self.gone = gone
        self.max_parked = max_parked
        self._parked: dict[str, _Parked] = {}  # by worker id: one parked query per worker
        self._lock = threading.Lock()

    def on_query(self, query: zenoh.Query) -> bytes | None:
        """The queryable's handler: leases now, or park (None: answered later by `wake`)."""
        req = decode(LeaseRequest, payload_of(query))
        kinds = set(req.kinds)
        grants = self._grant(req, kinds)
        if grants:
            trace.mark("orchestrator.leased")
            return lease_reply_json(grants)
        if req.wait_s <= 0:
            return lease_reply_json([], retry_after_s=0.2)
        with self._lock:
            old = self._parked.pop(req.worker_id, None)
            if len(self._parked) >= self.max_parked:
                parked = None
            else:
                parked = self._parked[req.worker_id] = _Parked(query, req, kinds,
                                                               time.time() + req.wait_s)
        if old is not None:
            reply_bytes(old.query, EMPTY)  # superseded by the worker's newer query
        if parked is None:
            return lease_reply_json([], retry_after_s=0.2)
        self._serve(parked)  # trials may have appeared between the grant and the parking
        return None

    def _grant(self, req: LeaseRequest, kinds: set[str]) -> list[Grant]:
        """Up to the worker's credit, capped at its fair share of the work out and queued; none
        to a worker whose liveliness token went (a lease granted after its leases were released
        would wait out `lease_s`)."""
        if self.gone(req.worker_id):
            return []
        workers = self.live_workers()
        share = self.sched.fair_share(req.worker_id, kinds, workers)
        if share == 0:
            return []
        return self.sched.lease(req.worker_id, kinds, min(req.max_trials, share), time.time(),
                                workers=workers)

    def wake(self) -> None:
        """Serve parked queries (oldest first) with the trials there are for them; one whose
        worker already holds its fair share stays parked (answering it empty would only make
        the worker ask again at once)."""
        with self._lock:
            waiting = sorted(self._parked.values(), key=lambda p: p.until)
        for p in waiting:
            self._serve(p)

    def _serve(self, p: _Parked) -> None:
        """Answer one parked query with leases if there are any for it; else leave it parked."""
        worker = p.request.worker_id
        if not self.sched.queued_total(p.kinds):
            return
        with self._lock:
            if self._parked.get(worker) is not p:
                return  # answered or superseded meanwhile
            del self._parked[worker]
        grants = self._grant(p.request, p.kinds)
        if grants:
            reply_bytes(p.query, lease_reply_json(grants))
            trace.mark("orchestrator.leased")
            return
        with self._lock:
            if worker not in self._parked:
                self._parked[worker] = p
                return
        reply_bytes(p.query, EMPTY)  # the worker asked anew meanwhile

    def forget(self, worker_id: str) -> None:
        """Answer 'none' to the parked query of a worker whose token went, so that no later
        wake leases trials to it."""
        with self._lock:
            p = self._parked.pop(worker_id, None)
        if p is not None:
            reply_bytes(p.query, EMPTY)

    def expire(self, now: float) -> None:
        """Answer 'none' to parked queries whose wait is over."""
        with self._lock:
            done = [w for w, p in self._parked.items() if p.until <= now]
            queries = [self._parked.pop(w).query for w in done]
        for q in queries:
            reply_bytes(q, EMPTY)

    def close(self) -> None:
        """Answer every parked query (the service is stopping)."""
        with self._lock:
            queries = [p.query for p in self._parked.values()]
            self._parked = {}
        for q in queries:
            reply_bytes(q, lease_reply_json([], retry_after_s=1.0))
