"""A worker process: holds a liveliness token, pulls batches of leases, runs executors, puts
outcomes in batches.

Stateless: every outcome is a function of its lease's request. Whatever a trial does (raises,
returns NaN, exceeds its step budget) becomes a failed outcome with the reason, and the worker
goes on to the next lease. A feeder thread keeps a small local queue of leases topped up (its
credit: about `BATCH_S` of work at the measured trial time), so the lease round trip overlaps
the trials; outcomes go back one batch per job when the queue runs dry, when a trial closes the
group of trials its learner waits on (an ES generation), or before the next trial would keep
the oldest of them waiting past `FLUSH_S`. What the trials recorded for viewers goes
on a key of its own, so the orchestrator decodes only what it counts; those batches are kept
(`workers.spool`) until a recorder acknowledges them, and put again when a recorder comes back.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import threading
import time
import uuid
from collections import deque
from collections.abc import Iterable
from itertools import count
from typing import Any

import zenoh
from pydantic import ValidationError

from bus import trace
from bus.throttle import Throttle
from schemas.codec import WireError, decode, encode
from schemas.errors import Error
from schemas.keys import Keys
from schemas.trials import Lease, LeaseReply, LeaseRequest, TrialOutcome, TrialOutcomes
from workers.executors import EXECUTORS, Executor, TrialFailed
from workers.spool import Redelivery, Spool

log = logging.getLogger(__name__)
warn = Throttle(log)
"""What a worker logs per lease or trial, once per key and interval with a count."""

LONG_POLL_S = 2.0
"""How long the orchestrator may hold a lease query while it has no work for this worker."""

BATCH_S = 0.05
"""Work to hold in the local queue: credit = BATCH_S / the mean trial time (at least 1)."""

FLUSH_S = 0.02
"""The longest a finished outcome waits for later ones to join its batch: it is put at once when
the next trial would keep it past this. A generation of 5 ms trials goes back in one batch (one
commit, one progress event), and a result of a slow trial is never held behind another."""

MAX_CREDIT = 64
"""The most trials one worker holds at once (queued and running)."""


def _non_finite(value: Any, path: str = "result") -> str | None:
    """The path of the first NaN or infinity inside a dumped result, or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return path
    if isinstance(value, dict):
        items: Iterable[tuple[str, Any]] = value.items()
    elif isinstance(value, list | tuple):
        items = ((str(i), v) for i, v in enumerate(value))
    else:
        return None
    for k, v in items:
        found = _non_finite(v, f"{path}.{k}")
        if found:
            return found
    return None


def should_put(held: int, waited_s: float, trial_s: float | None, now: bool,
               max_held: int = MAX_CREDIT) -> bool:
    """Whether to put the `held` finished outcomes: `now` (the queue ran dry, or the last one
    closed a group the learner waits on), they fill a batch, or one more trial (about
    `trial_s`) would keep the oldest, done `waited_s` ago, waiting past FLUSH_S."""
    return held > 0 and (now or held >= max_held or waited_s + (trial_s or 0.0) >= FLUSH_S)


def closes_group(finished: Lease, queue: Iterable[Lease]) -> bool:
    """Whether `finished` was the last of its group (`Lease.group`) that this worker holds:
    the learner may be waiting on nothing else."""
    return finished.group is not None and all(q.group != finished.group for q in queue)


def without_recording(outcome: TrialOutcome) -> TrialOutcome:
    """The outcome with its result's recording left out (itself when it recorded nothing)."""
    result = outcome.result
    if getattr(result, "recording", None) is None:
        return outcome
    return outcome.model_copy(update={"result": result.model_copy(update={"recording": None})})


def run_trial(executor: Executor | None, lease: Lease, worker_id: str) -> TrialOutcome:
    """Execute one leased trial on `executor` (None: not a kind this worker runs) and wrap its
    result or its failure as a `TrialOutcome`."""
    base = dict(job_id=lease.job_id, trial_id=lease.trial_id, worker_id=worker_id,
                attempt=lease.attempt)
    if executor is None:
        return TrialOutcome(**base, error=f"this worker does not run {lease.request.kind!r}")
    started = time.perf_counter()
    try:
        result = executor.run(lease.request)
    except TrialFailed as exc:
        return TrialOutcome(**base, error=f"{type(exc).__name__}: {exc}")
    except ValidationError as exc:  # a result it could not build: NaN from a diverged scene
        return TrialOutcome(**base, error="trial returned an invalid result: "
                            f"{Error.from_validation(exc).message}"[:4000])
    except Exception as exc:
        warn.warn(f"trials of {lease.request.kind} raised", f"; the last: {lease.trial_id}",
                  exc_info=True)
        return TrialOutcome(**base, error=f"trial raised {type(exc).__name__}: {exc}"[:4000])
    bad = _non_finite(result.model_dump())  # set after it was built (assignment is unchecked)
    if bad:
        return TrialOutcome(**base, error=f"trial returned a non-finite number at {bad}")
    result = result.model_copy(update={"wall_s": time.perf_counter() - started})
    return TrialOutcome(**base, result=result)


class Worker:
    """Pulls batches of trials of its kinds from the orchestrator(s) until stopped."""

    def __init__(self, session: zenoh.Session, keys: Keys | None = None,
                 kinds: list[str] | None = None, worker_id: str | None = None,
                 max_credit: int = MAX_CREDIT, spool: Spool | None = None) -> None:
        self.session = session
        self.keys = keys or Keys()
        unknown = sorted(set(kinds or ()) - set(EXECUTORS))
        if unknown:
            raise ValueError(f"no executor for trial kinds {unknown}; known: {sorted(EXECUTORS)}")
        self.kinds = sorted(kinds or EXECUTORS)
        self._executors: dict[str, Executor] = {}  # made at a kind's first trial
        self.worker_id = worker_id or (f"{socket.gethostname()}-{os.getpid()}-"
                                       f"{uuid.uuid4().hex[:4]}")
        self.max_credit = max_credit
        self.trials_run = 0
        self._queue: deque[Lease] = deque()
        self._running = 0
        self._trial_s: float | None = None  # a trial's recent wall time
        self._open_gets = 0
        self._partial_gets = 0  # open lease queries that already brought leases
        self._cond = threading.Condition()
        self.spool = spool or Spool()
        """Recording batches not yet acknowledged by a recorder."""
        self._batches = count()
        self._redelivery = Redelivery(session, self.keys, self.worker_id, self.spool).start()
        self._token = session.liveliness().declare_token(self.keys.worker(self.worker_id))

    def executor(self, kind: str) -> Executor | None:
        """This worker's executor of `kind`, made (and its module imported) at its first
        trial; None for a kind the worker does not run."""
        if kind not in self.kinds:
            return None
        if kind not in self._executors:
            self._executors[kind] = EXECUTORS[kind]()
        return self._executors[kind]

    @property
    def credit(self) -> int:
        """How many trials to hold: about BATCH_S of work (1 until a trial was timed)."""
        if self._trial_s is None:
            return 1
        return max(1, min(self.max_credit, int(BATCH_S / max(self._trial_s, 1e-6))))

    def _should_ask(self) -> bool:
        """Room below the low-water mark, and no lease query that may still bring work (one
        that brought leases but waits on another shard does not count)."""
        held = len(self._queue) + self._running
        return held <= max(1, self.credit // 2) and self._open_gets - self._partial_gets == 0 \
            and self._open_gets < 2

    def _feed(self, stop: threading.Event) -> None:
        """Lease loop: ask every shard with one query for the free credit; queue what comes."""
        idle = 0.0
        while not stop.is_set():
            with self._cond:
                while not stop.is_set() and not self._should_ask():
                    self._cond.wait(0.5)
                if stop.is_set():
                    return
                want = self.credit - len(self._queue) - self._running
                self._open_gets += 1
            ask = LeaseRequest(worker_id=self.worker_id, kinds=self.kinds, wait_s=LONG_POLL_S,
                               max_trials=max(1, want))
            got, answered, retry, partial = 0, False, 1.0, False
            try:
                for r in self.session.get(self.keys.lease, payload=encode(ask),
                                          timeout=LONG_POLL_S + 5.0,
                                          target=zenoh.QueryTarget.ALL,
                                          consolidation=zenoh.ConsolidationMode.NONE):
                    answered = True
                    trace.mark("worker.leases")
                    if r.ok is None:
                        log.debug("lease query failed: %s", r.err.payload.to_bytes()[:200])
                        continue
                    try:
                        reply = decode(LeaseReply, r.ok.payload.to_bytes())
                    except WireError as exc:
                        reply = self._salvage(r.ok.payload.to_bytes(), exc)
                        if reply is None:
                            continue
                    retry = min(retry, reply.retry_after_s)
                    if reply.leases:
                        got += len(reply.leases)
                        with self._cond:
                            self._queue.extend(reply.leases)
                            if not partial:
                                partial = True
                                self._partial_gets += 1
                            self._cond.notify_all()
                        trace.mark("worker.queued")
            except Exception as exc:  # the session is closing, or the router went away
                log.debug("lease query raised: %s", exc)
            finally:
                with self._cond:
                    self._open_gets -= 1
                    self._partial_gets -= partial
                    self._cond.notify_all()
            if got:
                idle = 0.0
            elif not answered:  # no orchestrator: back off
                stop.wait(min(1.0, 0.1 + idle))
                idle = min(1.0, idle + 0.1)
            else:
                stop.wait(min(max(retry, 0.01), 1.0))

    def _salvage(self, raw: bytes, exc: WireError) -> LeaseReply | None:
        """A lease reply that failed as a whole, read one lease at a time: the leases this
        worker can read are kept, and each one it cannot (a newer orchestrator's request) is
        put back at once as a failed trial that names the field, so the job counts it with
        that reason instead of waiting out its lease. None: not even that could be read."""
        try:
            leases = json.loads(raw)["leases"]
        except (ValueError, TypeError, KeyError):
            warn.warn("dropped malformed lease replies", f": {exc}")
            return None
        good: list[Lease] = []
        failed: list[TrialOutcome] = []
        for item in leases if isinstance(leases, list) else []:
            try:
                good.append(decode(Lease, json.dumps(item).encode()))
            except (WireError, TypeError, ValueError) as bad:
                try:
                    failed.append(TrialOutcome(
                        job_id=str(item["job_id"]), trial_id=str(item["trial_id"]),
                        worker_id=self.worker_id, attempt=int(item["attempt"]),
                        error=f"this worker cannot read the lease: {bad}"[:4000]))
                except (KeyError, TypeError, ValueError):
                    warn.warn("dropped leases it cannot read or name", f": {bad}")
        if failed:
            warn.warn("failed leased trials it cannot read (a newer orchestrator?)",
                      f"; {len(failed)} in the last reply: {failed[0].error}")
            try:
                self._put(failed)
            except ValueError as bad:  # a job id no batch can carry
                warn.warn("dropped the failures of leases it cannot name", f": {bad}")
        return LeaseReply(leases=good, retry_after_s=0.0 if good else 1.0)

    def run(self, stop: threading.Event) -> None:
        """Run leased trials until stopped, putting outcomes in batches."""
        feeders = [threading.Thread(target=self._feed, args=(stop,), daemon=True,
                                    name=f"lease-feeder-{i}") for i in range(2)]
        for t in feeders:
            t.start()
        done: list[TrialOutcome] = []
        first_done = 0.0
        try:
            while not stop.is_set():
                with self._cond:
                    if not self._queue and not done:
                        self._cond.wait(0.2)
                    lease = self._queue.popleft() if self._queue else None
                    self._running = int(lease is not None)
                    if lease is not None and len(self._queue) <= max(1, self.credit // 2):
                        self._cond.notify_all()  # below the low-water mark: ask for more
                if lease is not None:  # run even past its deadline: clocks differ by host
                    trace.mark("worker.start")
                    started = time.perf_counter()
                    done.append(run_trial(self.executor(lease.request.kind), lease,
                                          self.worker_id))
                    took = time.perf_counter() - started
                    trace.mark("worker.done")
                    # a falling time is believed at once (the first trial of a scene compiles
                    # its model), a rising one by halves
                    self._trial_s = took if self._trial_s is None or took < self._trial_s else (
                        0.5 * self._trial_s + 0.5 * took)
                    first_done = first_done or time.monotonic()
                with self._cond:
                    self._running = 0
                    empty = not self._queue
                    awaited = lease is not None and closes_group(lease, self._queue)
                    self._cond.notify_all()  # a feeder may ask now
                if should_put(len(done), time.monotonic() - first_done, self._trial_s,
                              empty or awaited, self.max_credit):
                    self._put(done)
                    done, first_done = [], 0.0
        finally:
            if done:
                self._put(done)
            with self._cond:
                self._cond.notify_all()  # feeders see `stop`; one in a long poll ends with it

    def _put(self, outcomes: list[TrialOutcome]) -> None:
        """Put outcomes as one `TrialOutcomes` batch per job: to the orchestrator without their
        recordings first, then whole to the recorder, kept in the spool until it
        acknowledges the batch (by its name)."""
        trace.mark("worker.put")
        by_job: dict[str, list[TrialOutcome]] = {}
        for o in outcomes:
            by_job.setdefault(o.job_id, []).append(o)
        for job_id, batch in by_job.items():
            counted = [without_recording(o) for o in batch]
            name = f"{next(self._batches):x}"
            body = encode(TrialOutcomes(job_id=job_id, outcomes=counted, batch=name))
            self.session.put(self.keys.trial_results(job_id), body)
            trace.mark("worker.sent")
            if any(c is not o for c, o in zip(counted, batch, strict=True)):
                body = encode(TrialOutcomes(job_id=job_id, outcomes=batch, batch=name))
            self._redelivery.keep(name, job_id, body)
            self.session.put(self.keys.trial_recordings(job_id), body)
        self.trials_run += len(outcomes)

    def close(self) -> None:
        self._token.undeclare()
        self._redelivery.close()


def main(connect: list[str], prefix: str, kinds: list[str] | None = None,
         config_file: Any = None) -> None:
    """Run one worker until SIGINT/SIGTERM."""
    import signal

    from bus import open_service_session

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_service_session(connect, config_file)
    worker = Worker(session, Keys(prefix), kinds)
    log.info("worker %s runs %s", worker.worker_id, worker.kinds)
    try:
        worker.run(stop)
    finally:
        log.info("worker %s stops after %d trials", worker.worker_id, worker.trials_run)
        warn.flush()
        worker.close()
        session.close()
