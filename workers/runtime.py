"""A worker process: holds a liveliness token, pulls leases, runs executors, puts outcomes.

Stateless: every outcome is a function of its lease's request. Whatever a trial does (raises,
returns NaN, exceeds its step budget) becomes a failed outcome with the reason, and the worker
goes on to the next lease.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Iterable
from typing import Any

import zenoh

from bus import DexlabError, request
from schemas.codec import encode
from schemas.keys import Keys
from schemas.trials import Lease, LeaseReply, LeaseRequest, TrialOutcome
from workers.executors import EXECUTORS, Executor, TrialFailed

log = logging.getLogger(__name__)

LONG_POLL_S = 2.0
"""How long the orchestrator may hold a lease query while it has no work for this worker."""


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


def run_trial(executors: dict[str, Executor], lease: Lease, worker_id: str) -> TrialOutcome:
    """Execute one leased trial and wrap its result or its failure as a `TrialOutcome`."""
    base = dict(job_id=lease.job_id, trial_id=lease.trial_id, worker_id=worker_id,
                attempt=lease.attempt)
    executor = executors.get(lease.request.kind)
    if executor is None:
        return TrialOutcome(**base, error=f"this worker does not run {lease.request.kind!r}")
    started = time.perf_counter()
    try:
        result = executor.run(lease.request)
    except TrialFailed as exc:
        return TrialOutcome(**base, error=f"{type(exc).__name__}: {exc}")
    except Exception as exc:
        log.warning("trial %s raised: %s", lease.trial_id, traceback.format_exc())
        return TrialOutcome(**base, error=f"trial raised {type(exc).__name__}: {exc}"[:4000])
    bad = _non_finite(result.model_dump())
    if bad:
        return TrialOutcome(**base, error=f"trial returned a non-finite number at {bad}")
    result = result.model_copy(update={"wall_s": time.perf_counter() - started})
    return TrialOutcome(**base, result=result)


class Worker:
    """Pulls trials of its kinds from the orchestrator until stopped."""

    def __init__(self, session: zenoh.Session, keys: Keys | None = None,
                 kinds: list[str] | None = None, worker_id: str | None = None) -> None:
        self.session = session
        self.keys = keys or Keys()
        unknown = sorted(set(kinds or ()) - set(EXECUTORS))
        if unknown:
            raise ValueError(f"no executor for trial kinds {unknown}; known: {sorted(EXECUTORS)}")
        self.kinds = sorted(kinds or EXECUTORS)
        self.executors: dict[str, Executor] = {k: EXECUTORS[k]() for k in self.kinds}
        self.worker_id = worker_id or (f"{socket.gethostname()}-{os.getpid()}-"
                                       f"{uuid.uuid4().hex[:4]}")
        self.trials_run = 0
        self._token = session.liveliness().declare_token(self.keys.worker(self.worker_id))

    def run(self, stop: threading.Event) -> None:
        """The pull loop: lease, run, put; back off while there is no work or no orchestrator."""
        ask = LeaseRequest(worker_id=self.worker_id, kinds=self.kinds, wait_s=LONG_POLL_S)
        idle = 0.0
        while not stop.is_set():
            try:
                reply = request(self.session, self.keys.lease, ask, LeaseReply,
                                timeout=LONG_POLL_S + 5.0)
            except DexlabError as exc:
                log.debug("no lease: %s", exc)
                stop.wait(min(1.0, 0.1 + idle))
                idle = min(1.0, idle + 0.1)
                continue
            if reply.lease is None:
                stop.wait(min(max(reply.retry_after_s, 0.01), 1.0))
                continue
            idle = 0.0
            outcome = run_trial(self.executors, reply.lease, self.worker_id)
            self.session.put(self.keys.trial_result(outcome.job_id, outcome.trial_id),
                             encode(outcome))
            self.trials_run += 1

    def close(self) -> None:
        self._token.undeclare()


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
        worker.close()
        session.close()
