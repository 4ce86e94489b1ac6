"""What the recorder takes in: its bounds, the channels it subscribes to, the queue its
subscribers fill, the verifier that asks the orchestrator about new job ids, and one sample
validated into a batch of MCAP messages."""

from __future__ import annotations

import heapq
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import zenoh
from pydantic import BaseModel

from bus import BusTimeout, DexlabError, request
from schemas.codec import WireError, decode
from schemas.errors import Error, ErrorCode
from schemas.jobs import JobEvent, JobState, JobStatus
from schemas.keys import Keys
from schemas.trials import IssuedTrial, IssuedTrials, TrialOutcome, TrialOutcomes
from services.issued import Ack, ack_of

log = logging.getLogger(__name__)

CHANNELS: dict[str, tuple[str, type[BaseModel]]] = {
    "request": ("/trials/request", IssuedTrial),
    "result": ("/trials/result", TrialOutcome),
    "event": ("/job/events", JobEvent),
}
"""Channel topic and model of each MCAP message: one per trial, or one per event."""

BATCHES: dict[str, type[BaseModel]] = {
    "request": IssuedTrials, "result": TrialOutcomes, "event": JobEvent}
"""What each subscription carries on the bus: a batch of one job's trials, or one event."""

MAX_JOB_ID = 128
"""Longer ids are refused before anything is asked: nothing legitimate is that long."""


@dataclass(frozen=True)
class Limits:
    """Every bound on what the recorder holds in memory, and how it asks about new job ids."""

    queue_samples: int = 8192
    """Samples received and not yet taken by the writer thread; more are dropped."""
    queue_bytes: int = 64 << 20
    """The same bound in payload bytes."""
    verifying: int = 256
    """Job ids being asked about at once; samples of further new ids are dropped."""
    held_bytes_per_job: int = 4 << 20
    """Messages held for one job id while the orchestrator is asked about it."""
    held_bytes: int = 32 << 20
    """Messages held for all job ids being asked about."""
    unknown_ids: int = 10_000
    """Ids the orchestrator said it does not know (newest kept): their samples drop unread."""
    known_ids: int = 100_000
    """Ids the orchestrator confirmed (the latest kept); a forgotten one is asked again."""
    closed_ids: int = 100_000
    """Jobs finished `final_grace_s` after their final event (newest kept): their stragglers
    are dropped."""
    final_grace_s: float = 1.0
    """Messages still recorded after a job's final event: zenoh runs the callbacks of different
    subscriptions on different threads, so a job's last results may come after its `done`."""
    final_hold_s: float = 10.0
    """How much longer a finished job's file stays open while results of it are held until
    the orchestrator says whether it issued them (a recorder back after an outage asks about
    what it missed; a question gives up after `verify_tries` of `verify_timeout_s`)."""
    verify_timeout_s: float = 2.0
    """How long one question to the orchestrator waits."""
    verify_tries: int = 3
    """Questions about one id before its held messages are dropped unconfirmed."""
    retry_s: float = 0.5
    """Wait before the second question; it doubles for each further one."""
    flush_s: float = 1.0
    """Every open file's chunk in progress is written out this often (the crash-loss window)."""
    linger_s: float = 0.2
    """The writer starts on what arrived this long after the first sample of a burst. A job's
    messages come at its generation's end, just when the orchestrator and the worker pass the
    next leases through the router; work started then slowed that round trip by a fifth on 2
    cores (BENCHMARKS.md), work started later overlaps the next trials instead. 200 ms gathers
    several generations into one burst: the writer wakes cold each time, and a real ES trial
    cost it 10-35% less CPU than with 10 ms (BENCHMARKS.md), with no longer a round trip."""
    views: int = 1024
    """Jobs whose time base and scenes are kept (the latest written); a job forgotten and seen
    again starts its clock anew."""
    early_s: float = 0.5
    """A result whose trial's request was not seen waits at least this long for it (the
    orchestrator announces trials after its commit; a fast trial's result may come first)
    before the orchestrator is asked whether the job issued it."""
    held_results: int = 50_000
    """Results held for all jobs until their trials' requests are known; more are dropped
    unacknowledged (their workers put them again)."""
    held_results_bytes: int = 32 << 20
    """The same bound in payload bytes."""
    ledgers: int = 4096
    """Jobs whose issued and recorded trials are remembered (the latest used); a forgotten
    job's are read back from its files when it is seen again."""
    ledger_trials: int = 2_000_000
    """Issued trial ids and recorded (trial, attempt) pairs remembered for all those jobs."""


class Verdict(Enum):
    """What the orchestrator said about a job id."""

    KNOWN = "known"
    UNKNOWN = "unknown"
    UNANSWERED = "unanswered"


_NOT_A_JOB = (ErrorCode.NOT_FOUND, ErrorCode.INVALID)
"""Error replies that mean "no such job"."""

ENDS = {JobState.DONE: "done", JobState.FAILED: "failed", JobState.CANCELLED: "cancelled"}
"""The final event type of each state a job ends in (as the orchestrator names them)."""


@dataclass(frozen=True)
class Stats:
    """Counters of a running recorder (samples are zenoh messages, messages are MCAP ones)."""

    received: int
    queue_full: int
    processed: int
    malformed: int
    unannounced: int
    written: int
    forged: int = 0
    """Results of trials their job never issued (the orchestrator said so): not written."""
    duplicates: int = 0
    """Results of a (trial, attempt) already recorded (a batch put again): written once."""


@dataclass(slots=True)
class Batch:
    """One validated sample: its trials (or its one event), each one MCAP message."""

    channel: str
    items: list[Any]
    received: int
    """Unix ns: each message's publish time."""
    size: int
    final: bool = False
    ack: Ack | None = None
    """Whom to acknowledge once its results are written (a named batch of results)."""


@dataclass
class HeldBatches:
    """The messages of a job id held while the orchestrator is asked about it."""

    batches: list[Batch] = field(default_factory=list)
    bytes: int = 0


class Recent:
    """A set of at most `size` strings that forgets the least recently added first."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[str, None] = OrderedDict()

    def add(self, item: str) -> None:
        self._items[item] = None
        self._items.move_to_end(item)
        if len(self._items) > self.size:
            self._items.popitem(last=False)

    def discard(self, item: str) -> None:
        self._items.pop(item, None)

    def __contains__(self, item: object) -> bool:
        return item in self._items

    def __len__(self) -> int:
        return len(self._items)


Sample = tuple[str, str, bytes, int]
"""(channel, key, payload, receipt time in unix ns) as a subscriber callback got it."""


class Inbox:
    """A bounded queue of samples: zenoh's threads put without blocking, one thread takes all."""

    def __init__(self, max_items: int, max_bytes: int) -> None:
        self.max_items, self.max_bytes = max_items, max_bytes
        self._items: list[Sample] = []
        self._bytes = 0
        self._woken = False
        self._cond = threading.Condition()
        self.accepted = self.refused = 0

    def put(self, sample: Sample) -> bool:
        """Queue one sample, or refuse it (False) when the queue is full."""
        size = len(sample[2])
        with self._cond:
            if len(self._items) >= self.max_items or self._bytes + size > self.max_bytes:
                self.refused += 1
                return False
            self._items.append(sample)
            self._bytes += size
            self.accepted += 1
            if len(self._items) == 1:
                self._cond.notify()
            return True

    def wake(self) -> None:
        """Make the taker return now even when nothing is queued."""
        with self._cond:
            self._woken = True
            self._cond.notify()

    def take(self, timeout: float) -> list[Sample]:
        """Everything queued, after waiting up to `timeout` for something (or a `wake`)."""
        with self._cond:
            if not self._items and not self._woken:
                self._cond.wait(timeout)
            items, self._items, self._bytes, self._woken = self._items, [], 0, False
            return items

    def __len__(self) -> int:
        return len(self._items)


class Verifier:
    """Asks the orchestrator (`jobs/{id}`) about job ids on a thread of its own, retrying when
    it does not answer, and reports each id's `Verdict` (and a known job's status) to
    `on_verdict`."""

    def __init__(self, session: zenoh.Session, keys: Keys, limits: Limits,
                 on_verdict: Callable[[str, Verdict, JobStatus | None], None]) -> None:
        self._session, self._keys, self._limits = session, keys, limits
        self._on_verdict = on_verdict
        self._todo: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder-verifier", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def ask(self, job_id: str) -> None:
        self._todo.put(job_id)

    def stop(self) -> None:
        self._stopping.set()
        self._todo.put(None)
        self._thread.join()

    def _run(self) -> None:
        """Ask about each id as it comes; retry unanswered ones later, doubling the wait."""
        due: list[tuple[float, int, str]] = []
        """(when to ask, questions asked so far, job id), soonest first."""
        while not self._stopping.is_set():
            wait = max(0.0, due[0][0] - time.monotonic()) if due else None
            try:
                job_id = self._todo.get(timeout=wait)
                if job_id is not None:
                    heapq.heappush(due, (time.monotonic(), 0, job_id))
            except queue.Empty:
                pass
            while due and due[0][0] <= time.monotonic() and not self._stopping.is_set():
                _, asked, job_id = heapq.heappop(due)
                verdict, status = self._ask(job_id)
                if verdict is None and asked + 1 < self._limits.verify_tries:
                    retry = self._limits.retry_s * 2 ** asked
                    heapq.heappush(due, (time.monotonic() + retry, asked + 1, job_id))
                else:
                    self._on_verdict(job_id, verdict or Verdict.UNANSWERED, status)

    def _ask(self, job_id: str) -> tuple[Verdict | None, JobStatus | None]:
        """KNOWN (with the job's status) or UNKNOWN from the orchestrator's answer; None when
        it gave none."""
        try:
            status = request(self._session, self._keys.job(job_id), None, JobStatus,
                             timeout=self._limits.verify_timeout_s)
        except BusTimeout:
            return None, None
        except DexlabError as exc:
            return (Verdict.UNKNOWN if exc.code in _NOT_A_JOB else None), None
        except WireError:  # an answer that is no status: whatever answers there is no job
            return Verdict.UNKNOWN, None
        except Exception:  # the session closing under it, say: ask again, then give up
            log.debug("recorder could not ask about %r", job_id, exc_info=True)
            return None, None
        if status.job_id != job_id:
            return Verdict.UNKNOWN, None
        return Verdict.KNOWN, status

def refuse(message: str) -> WireError:
    """The error of a sample whose job id is refused, dropped like any malformed one."""
    return WireError(Error(code=ErrorCode.INVALID, field="job_id", message=message))




def split(channel: str, job_id: str, payload: bytes, log_time: int, apis: set[str]) -> Batch:
    """Validate one sample (once) and cut it into one MCAP message per trial; `apis` are the
    ids `jobs/{id}` serves another API under, never a job's."""
    if (not job_id or len(job_id) > MAX_JOB_ID or job_id.startswith(".")
            or "*" in job_id or "$" in job_id or job_id in apis):
        raise refuse(f"job_id: {job_id[:40]!r}... is no job id")
    message: Any = decode(BATCHES[channel], payload)
    if message.job_id != job_id:
        raise refuse(f"job_id: {message.job_id[:40]!r} published on the key of {job_id!r}")
    if channel == "event":
        return Batch(channel, [message], log_time, len(payload), final=message.state.final)
    if channel == "request":
        return Batch(channel, message.trials, log_time, len(payload))
    return Batch(channel, message.outcomes, log_time, len(payload), ack=ack_of(message))
