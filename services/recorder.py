"""The recorder: each announced job's trial requests, trial results and events, in MCAP files.

Zenoh's threads only enqueue samples; one writer thread validates each batch once and writes one
message per trial, as JSON with our models' JSON Schemas as channel schemas, and what the trials
recorded (`schemas.recording`) as Foxglove's well-known schemas (`services.foxglove_frames`:
the hand and object moving, fingertip forces, the camera with vision's annotations, plot values;
a result's `recording` goes there, not into its JSON copy). Results come whole on
`trials/{job}/recordings` (the orchestrator's copy on `results` leaves the recordings out).
Every message of a job is on one time base, the job's simulated time (trials end to end as
counted; `publish_time` keeps when the recorder received it); each file holds the job's spec
and seed and, once it ended, its outcome as metadata, and the MJCF of every scene shown as an
attachment.
A job id is recorded only once the orchestrator confirms it (a verifier thread asks `jobs/{id}`),
so forged ids open nothing; a result only of a trial the job issued (`services.issued`: a
result whose request was not seen is held, then the orchestrator is asked), and each trial's
attempt once. Once a batch of results is written out (or found nothing to write), its worker
is acknowledged (`recorder/acks/{worker}`): workers keep their batches until then and put them
again when a recorder comes back, so none is lost while the recorder is down. A job's file is
finished once none of its results waits for the orchestrator's word; one whose job had ended
when it was first asked about (its final event put while no recorder was up) ends with a final
event made from the job's status.
At most `max_open` files are open: an idle or least recently used one is finished and the
job's next message starts `<job>.partN.mcap`. Open files are flushed every
`flush_s` so a crash keeps most of the record (an unfinished file reads with `NonSeekingReader`).
Each recorder also lists and serves the files it wrote on the bus (`services.records_api`), for
dashboards elsewhere.
"""

from __future__ import annotations

import heapq
import json
import logging
import queue
import threading
import time
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable
from contextlib import suppress
from dataclasses import dataclass, field, replace
from enum import Enum
from functools import cache
from pathlib import Path
from typing import IO, Any

import zenoh
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from bus import BusTimeout, DexlabError, open_service_session, request, wait_for_signal
from bus.shards import Shard
from bus.throttle import Throttle
from schemas.codec import WireError, decode, encode
from schemas.errors import Error, ErrorCode
from schemas.export import json_schema
from schemas.jobs import JobEvent, JobState, JobStatus
from schemas.keys import Keys
from schemas.trials import (
    MAX_BATCH,
    IssuedReply,
    IssuedTrial,
    IssuedTrials,
    RecordingAcks,
    TrialOutcome,
    TrialOutcomes,
)
from schemas.versions import RECORDING_VERSION, NewerDataError
from services import foxglove_frames as fx
from services.issued import Ack, Held, IssuedAsker, JobTrials, Ledgers, ack_of, read_back
from services.records_api import RecordsApi
from services.segments import segments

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

_ENDS = {JobState.DONE: "done", JobState.FAILED: "failed", JobState.CANCELLED: "cancelled"}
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
class _Batch:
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
class _Held:
    """The messages of a job id held while the orchestrator is asked about it."""

    batches: list[_Batch] = field(default_factory=list)
    bytes: int = 0


@dataclass
class _Segment:
    """One open MCAP file of a job."""

    file: IO[bytes]
    writer: Writer
    channels: dict[str, int]
    """Channel ids by topic, registered on first use."""
    path: Path
    last_write: float
    job_id: str
    number: int
    """1 for `<job>.mcap`, N for `<job>.partN.mcap`."""
    shard: str
    """The recorder shard that writes it (`IofN`), named in each channel's metadata."""
    dirty: bool = False


class _Recent:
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


_Sample = tuple[str, str, bytes, int]
"""(channel, key, payload, receipt time in unix ns) as a subscriber callback got it."""


class _Inbox:
    """A bounded queue of samples: zenoh's threads put without blocking, one thread takes all."""

    def __init__(self, max_items: int, max_bytes: int) -> None:
        self.max_items, self.max_bytes = max_items, max_bytes
        self._items: list[_Sample] = []
        self._bytes = 0
        self._woken = False
        self._cond = threading.Condition()
        self.accepted = self.refused = 0

    def put(self, sample: _Sample) -> bool:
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

    def take(self, timeout: float) -> list[_Sample]:
        """Everything queued, after waiting up to `timeout` for something (or a `wake`)."""
        with self._cond:
            if not self._items and not self._woken:
                self._cond.wait(timeout)
            items, self._items, self._bytes, self._woken = self._items, [], 0, False
            return items

    def __len__(self) -> int:
        return len(self._items)


class _Verifier:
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


@cache
def _schema(channel: str) -> bytes:
    """A channel's JSON Schema, built once: every segment file repeats it."""
    return json.dumps(json_schema(CHANNELS[channel][1])).encode()


TOPICS: dict[str, fx.Topic] = {
    **{topic: fx.Topic(topic, topic.strip("/").replace("/", "."), "jsonschema", _schema(name),
                       "json") for name, (topic, _model) in CHANNELS.items()},
    **fx.TOPICS}
"""Every channel a segment may hold: ours in JSON, then the Foxglove ones."""

WITHOUT_RECORDING = {"result": {"recording"}}
"""A result's JSON copy leaves its recording out: the Foxglove channels hold it."""


def _refuse(message: str) -> WireError:
    """The error of a sample whose job id is refused, dropped like any malformed one."""
    return WireError(Error(code=ErrorCode.INVALID, field="job_id", message=message))


class Recorder:
    """Records each announced job of a prefix into `records/<job>.mcap` (then `.partN.mcap`),
    with at most `max_open` files open and none left open after `idle_s` without a message."""

    def __init__(self, session: zenoh.Session, data_dir: Path, keys: Keys | None = None, *,
                 max_open: int = 256, idle_s: float = 30.0, limits: Limits | None = None,
                 shard: Shard | None = None) -> None:
        if max_open < 1:
            raise ValueError("max_open: the recorder needs at least one open file")
        self.session = session
        self.keys = keys or Keys()
        self.shard = shard or Shard()
        """Which jobs this recorder writes (`--shard I/N`): the others' samples are dropped
        before they are queued."""
        self.dir = data_dir / "records"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.max_open, self.idle_s = max_open, idle_s
        self.limits = limits or Limits()
        lim = self.limits
        self._inbox = _Inbox(lim.queue_samples, lim.queue_bytes)
        self._verdicts: deque[tuple[str, Verdict, JobStatus | None]] = deque()
        self._verifier = _Verifier(session, self.keys, lim, self._on_verdict)
        self._ledgers = Ledgers(lim.ledgers, lim.ledger_trials)
        """Each job's issued and recorded trials, and its results held for their requests."""
        self._answers: deque[tuple[str, list[str], IssuedReply | None]] = deque()
        self._asker = IssuedAsker(session, self.keys, lim.verify_timeout_s, lim.verify_tries,
                                  lim.retry_s, self._on_answer)
        self._owed: dict[str, list[Ack]] = {}
        """Acknowledgements due once each job's file is flushed, by job."""
        self._forged = self._duplicates = 0
        self._segments: OrderedDict[str, _Segment] = OrderedDict()
        """Open files by job, least recently written first."""
        self._held: dict[str, _Held] = {}
        self._held_bytes = 0
        self._known = _Recent(lim.known_ids)
        self._unknown = _Recent(lim.unknown_ids)
        self._closed = _Recent(lim.closed_ids)
        self._finishing: dict[str, float] = {}
        """Jobs whose final event was recorded, and when to finish them (monotonic)."""
        self._views: OrderedDict[str, fx.JobView] = OrderedDict()
        """Each job's time base and scenes, the least recently written first."""
        self._outcomes: dict[str, JobEvent] = {}
        """The final event of each job with an open file (its outcome metadata)."""
        self._ended: dict[str, JobStatus] = {}
        """Jobs that had ended when the orchestrator was first asked about them (their final
        event was put while no recorder was up) and whose final event was not recorded: their
        file ends with one made from this status."""
        self._scenes = fx.SceneLibrary()
        self._peak_open = 0
        self._processed = self._malformed = self._unannounced = self._written = 0
        self._warn = Throttle(log)
        self._apis = {Keys.last(self.keys.submit), Keys.last(self.keys.jobs_list)}
        """`jobs/{id}` names another API for these ids: they are never asked about."""
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._decls: list[Any] = []

    # what a test or benchmark may read while it runs --------------------------------------
    @property
    def open_files(self) -> int:
        """MCAP files open right now."""
        return len(self._segments)

    @property
    def peak_open_files(self) -> int:
        """The most MCAP files that were open at once."""
        return self._peak_open

    @property
    def stats(self) -> Stats:
        """What happened to the samples so far."""
        return Stats(received=self._inbox.accepted, queue_full=self._inbox.refused,
                     processed=self._processed, malformed=self._malformed,
                     unannounced=self._unannounced, written=self._written,
                     forged=self._forged, duplicates=self._duplicates)

    def sizes(self) -> dict[str, int]:
        """How much each bounded structure holds now (see `Limits`)."""
        return {"queued": len(self._inbox), "open_files": len(self._segments),
                "verifying": len(self._held), "held_bytes": self._held_bytes,
                "finishing": len(self._finishing),
                "known": len(self._known), "unknown": len(self._unknown),
                "closed": len(self._closed), "ledgers": len(self._ledgers),
                "held_results": self._ledgers.totals.trials}

    # lifetime -----------------------------------------------------------------------------
    def start(self) -> Recorder:
        """Start the threads, then subscribe and announce the recorder's liveliness token, then
        serve its files (`services.records_api`, which reads them with `segments`)."""
        k = self.keys
        instance = f"{self.shard.name}-{uuid.uuid4().hex[:8]}"
        self._verifier.start()
        self._asker.start()
        self._thread.start()
        self._decls = [  # the token last: workers put their kept batches again when it appears
            self.session.declare_subscriber(k.all_trial_requests, self._sub("request")),
            self.session.declare_subscriber(k.all_trial_recordings, self._sub("result")),
            self.session.declare_subscriber(k.all_job_events, self._sub("event")),
            self.session.liveliness().declare_token(k.service("recorder", instance)),
        ]
        self._decls += RecordsApi(self.dir, instance).serve(self.session, k)
        return self

    def stop(self) -> None:
        """Stop listening, write what was received, finish every file."""
        for d in self._decls:
            d.undeclare()
        self._verifier.stop()
        self._asker.stop()
        self._stopping.set()
        self._inbox.wake()
        self._thread.join()
        self._warn.flush()

    def _sub(self, channel: str) -> Callable[[zenoh.Sample], None]:
        """A subscriber callback that only queues the sample (of a job this shard owns): zenoh's
        threads never wait."""
        put, shard = self._inbox.put, self.shard

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if not Keys.is_concrete(key) or (shard.count > 1
                                             and not shard.owns(Keys.last(key, 2))):
                return
            if not put((channel, key, sample.payload.to_bytes(), time.time_ns())):
                self._warn.warn("dropped samples: its queue is full")
        return on_sample

    def _on_verdict(self, job_id: str, verdict: Verdict, status: JobStatus | None) -> None:
        """Hand a verdict to the writer thread, which owns every file and buffer."""
        self._verdicts.append((job_id, verdict, status))
        self._inbox.wake()

    def _on_answer(self, job_id: str, asked: list[str], reply: IssuedReply | None) -> None:
        """Hand the orchestrator's word on held trial ids to the writer thread."""
        self._answers.append((job_id, asked, reply))
        self._inbox.wake()

    # the writer thread --------------------------------------------------------------------
    def _run(self) -> None:
        """Drain the inbox until stopped, settling verdicts first and housekeeping each tick."""
        next_tick = time.monotonic() + self.limits.flush_s
        while True:
            stopping = self._stopping.is_set()
            samples = self._inbox.take(max(0.0, next_tick - time.monotonic()))
            if samples and not stopping and self.limits.linger_s > 0:
                self._stopping.wait(self.limits.linger_s)
                samples += self._inbox.take(0.0)
            while self._verdicts:
                self._settle(*self._verdicts.popleft())
            while self._answers:
                self._answered(*self._answers.popleft())
            for sample in samples:
                self.ingest(*sample)
            if stopping and not samples:
                break
            now = time.monotonic()
            if now >= next_tick:
                self._tick(now)
                next_tick = now + self.limits.flush_s
        if self._held:
            log.info("recorder stopped while asking about %d job ids; their %d bytes are dropped",
                     len(self._held), self._held_bytes)
        self.finish()
        self._acknowledge()

    # replaying captured samples, without the bus or the threads ---------------------------
    def confirm(self, job_id: str, status: JobStatus | None) -> None:
        """Take `job_id` as announced, with its status, as the orchestrator's answer would
        (a replay of captured samples; the writer thread does this for a started recorder)."""
        self._settle(job_id, Verdict.KNOWN, status)

    def finish(self) -> None:
        """Finish every open file (a replay's end; `stop` does it for a started recorder)."""
        for job_id in list(self._segments):
            self._finish_file(job_id)

    def ingest(self, channel: str, key: str, payload: bytes, log_time: int) -> None:
        """Validate one sample and write it, hold it until its job is confirmed, or drop it;
        counted as processed once that is done (its other counters already tell what)."""
        try:
            job_id = Keys.last(key, 2)  # trials/{job}/..., jobs/{job}/events
            if job_id in self._closed and channel == "result" and job_id in self._ledgers:
                self._straggler(job_id, self._split(channel, job_id, payload, log_time))
                return
            if job_id in self._closed or job_id in self._unknown:
                self._unannounced += 1
                return
            batch = self._split(channel, job_id, payload, log_time)
            if job_id in self._known:
                self._admit(job_id, batch)
            else:
                self._hold(job_id, batch)
        except WireError as exc:
            self._malformed += 1
            self._warn.warn("dropped malformed samples", f"; the last on {key[:200]}: {exc}")
        except Exception:  # a full disk or a bug must not stop the recording of other jobs
            self._failed(f"a sample on {key[:200]}")
        finally:
            self._processed += 1

    def _failed(self, what: str) -> None:
        """Log an unexpected failure with its traceback, throttled like the rest."""
        self._warn.warn("could not record", f"; the last: {what}", exc_info=True)

    def _split(self, channel: str, job_id: str, payload: bytes, log_time: int) -> _Batch:
        """Validate one sample (once) and cut it into one MCAP message per trial."""
        if (not job_id or len(job_id) > MAX_JOB_ID or job_id.startswith(".")
                or "*" in job_id or "$" in job_id or job_id in self._apis):
            raise _refuse(f"job_id: {job_id[:40]!r}... is no job id")
        message: Any = decode(BATCHES[channel], payload)
        if message.job_id != job_id:
            raise _refuse(f"job_id: {message.job_id[:40]!r} published on the key of {job_id!r}")
        if channel == "event":
            return _Batch(channel, [message], log_time, len(payload), final=message.state.final)
        if channel == "request":
            return _Batch(channel, message.trials, log_time, len(payload))
        return _Batch(channel, message.outcomes, log_time, len(payload), ack=ack_of(message))

    def _hold(self, job_id: str, batch: _Batch) -> None:
        """Keep a batch of a job id not yet confirmed, asking the orchestrator about it first."""
        lim = self.limits
        held = self._held.get(job_id)
        if held is None:
            if len(self._held) >= lim.verifying:
                self._unannounced += 1
                self._warn.warn("dropped samples: too many new job ids are being verified")
                return
            held = self._held[job_id] = _Held()
            self._verifier.ask(job_id)
        size = batch.size
        if held.bytes + size > lim.held_bytes_per_job or self._held_bytes + size > lim.held_bytes:
            self._unannounced += 1
            self._warn.warn("dropped samples of a job id being verified: the buffer is full",
                            f"; the last of {job_id!r}")
            return
        held.batches.append(batch)
        held.bytes += size
        self._held_bytes += size

    def _settle(self, job_id: str, verdict: Verdict, status: JobStatus | None) -> None:
        """Write a confirmed job's held batches, or drop an unknown one's and remember it."""
        held = self._held.pop(job_id, None) or _Held()
        self._held_bytes -= held.bytes
        if verdict is Verdict.KNOWN:
            self._known.add(job_id)
            self._view(job_id).status = status
            if status is not None and status.state in _ENDS:  # finished like after its event
                self._ended[job_id] = status
                self._finishing.setdefault(job_id,
                                           time.monotonic() + self.limits.final_grace_s)
            for batch in held.batches:
                try:
                    self._admit(job_id, batch)
                except Exception:
                    self._failed(f"a held batch of {job_id!r}")
            return
        if verdict is Verdict.UNKNOWN:
            self._unknown.add(job_id)
        self._unannounced += len(held.batches)
        said = "does not know" if verdict is Verdict.UNKNOWN else "did not answer about"
        self._warn.warn(f"dropped samples of job ids the orchestrator {said}",
                        f"; the last {job_id!r}")

    # which trials a job issued, and acknowledgements ----------------------------------------
    def _trials(self, job_id: str) -> JobTrials:
        """What is known of the job's trials; a job new to this recorder (or forgotten) first
        reads back what its files already hold (a restarted recorder's predecessor's)."""
        trials = self._ledgers.get(job_id)
        if trials is not None:
            return trials
        trials = self._ledgers.add(job_id)
        if (self.dir / f"{job_id}.mcap").exists():
            seg = self._segments.get(job_id)
            if seg is not None and seg.dirty:  # what it holds is read back from the file
                seg.writer.flush()
                seg.dirty = False
            issued, shown, recorded = read_back(segments(job_id, self.dir),
                                                CHANNELS["request"][0], CHANNELS["result"][0])
            trials.issued.update(issued)
            trials.recorded |= recorded
            self._view(job_id).requests(shown)
        return trials

    def _admit(self, job_id: str, batch: _Batch) -> None:
        """Write a confirmed job's batch: requests not recorded yet, results only of trials the
        job issued and not recorded yet (those whose request is not known yet are held)."""
        if batch.channel == "event":
            self._write(job_id, batch)
            return
        trials = self._trials(job_id)
        if batch.channel == "request":
            self._issue(job_id, trials, batch.items, batch.received)
            return
        fresh, unknown, duplicates = trials.take(batch.items)
        self._duplicates += duplicates
        if fresh:
            self._write(job_id, replace(batch, items=fresh))
        if not unknown:
            self._owe(job_id, batch.ack)
            return
        lim, totals = self.limits, self._ledgers.totals
        size = batch.size * len(unknown) // len(batch.items)
        if (totals.trials + len(unknown) > lim.held_results
                or totals.bytes + size > lim.held_results_bytes):
            self._unannounced += len(unknown)
            self._warn.warn("dropped results waiting for their requests: the buffer is full",
                            f"; the last of {job_id!r}")
            return
        trials.hold(Held(unknown, batch.received, size, batch.ack, time.monotonic()))

    def _issue(self, job_id: str, trials: JobTrials, issued: list[IssuedTrial],
               received: int) -> None:
        """Write the requests of trials new to the job, then the held results they answer."""
        new = trials.issue(issued)
        if new:
            self._write(job_id, _Batch("request", new, received, 0))
        if not trials.held:
            return
        out, acks, duplicates = trials.release()
        self._duplicates += duplicates
        for h in out:
            self._write(job_id, _Batch("result", h.items, h.received, 0))
        for ack in acks:
            self._owe(job_id, ack)

    def _straggler(self, job_id: str, batch: _Batch) -> None:
        """Results of a job already finished: not written, but a batch put again whose
        results are all recorded is acknowledged (its first acknowledgement was lost)."""
        trials = self._ledgers.get(job_id)
        if trials is not None and trials.all_recorded(batch.items):
            self._duplicates += len(batch.items)
            self._owe(job_id, batch.ack)
        else:
            self._unannounced += 1

    def _ask_held(self, now: float) -> None:
        """Ask the orchestrator about the held results of each job held `early_s` or longer
        (one question per job at a time)."""
        for job_id, trials in self._ledgers.holding():
            oldest = trials.oldest()
            if not trials.asking and oldest is not None and now - oldest >= self.limits.early_s:
                trials.asking = True
                self._asker.ask(job_id, trials.held_ids(MAX_BATCH))

    def _answered(self, job_id: str, asked: list[str], reply: IssuedReply | None) -> None:
        """Write what the job issued of the asked ids (requests, then their results); drop
        the rest, counted as forged, or, when nobody answered, unacknowledged."""
        trials = self._ledgers.get(job_id)
        if trials is None:  # forgotten meanwhile, and its held results with it
            return
        trials.asking = False
        if job_id in self._closed:  # finished meanwhile: its file opens no further segment
            self._unannounced += trials.clear()
            return
        ids = set(asked)
        if reply is not None:
            self._issue(job_id, trials, [t for t in reply.trials if t.trial_id in ids],
                        time.time_ns())
        dropped, acks = trials.drop(ids, forged=reply is not None)
        for ack in acks:
            self._owe(job_id, ack)
        if not dropped:
            return
        if reply is None:
            self._unannounced += dropped
            self._warn.warn("dropped results the orchestrator did not confirm (not answered)",
                            f"; the last of {job_id!r}")
            return
        self._forged += dropped
        self._warn.warn(f"dropped results of trials job {job_id!r} never issued",
                        f": {dropped} now, {trials.forged} in all")

    def _owe(self, job_id: str, ack: Ack | None) -> None:
        """Acknowledge a batch once the job's file is flushed (at the next tick)."""
        if ack is not None:
            self._owed.setdefault(job_id, []).append(ack)

    def _acknowledge(self) -> None:
        """Tell each worker which of its batches are written out (after the tick's flush)."""
        by_worker: dict[str, list[str]] = {}
        for acks in self._owed.values():
            for worker, name in acks:
                by_worker.setdefault(worker, []).append(name)
        self._owed.clear()
        for worker, names in by_worker.items():
            for i in range(0, len(names), MAX_BATCH):
                try:
                    self.session.put(self.keys.recording_acks(worker),
                                     encode(RecordingAcks(batches=names[i:i + MAX_BATCH])),
                                     congestion_control=zenoh.CongestionControl.BLOCK)
                except Exception:  # the session closing: the worker puts them again
                    self._failed(f"acknowledging batches of {worker[:100]!r}")

    def _view(self, job_id: str) -> fx.JobView:
        """The job's time base and scenes (a new one if forgotten), as the most recent."""
        view = self._views.get(job_id)
        if view is None:
            view = self._views[job_id] = fx.JobView(job_id, self._scenes)
            while len(self._views) > self.limits.views:
                self._views.popitem(last=False)
        self._views.move_to_end(job_id)
        return view

    def _write(self, job_id: str, batch: _Batch) -> None:
        """Append a confirmed job's batch to its open file (opening one), each message at its
        place on the job's time base; a final event starts the job's grace period."""
        seg = self._segments.get(job_id)
        view = self._view(job_id)
        if seg is None:
            seg = self._open(job_id, view)
        else:
            self._segments.move_to_end(job_id)
        channel, received = TOPICS[CHANNELS[batch.channel][0]], batch.received
        written = 0
        for item in batch.items:
            exclude = None
            if batch.channel == "request":
                t, shown = view.clock_ns, []
            elif batch.channel == "result":
                failures = view.failures
                t, shown = view.outcome(item)
                if view.failures > failures:
                    self._warn.warn("could not show trials in Foxglove",
                                    f"; the last: {view.last_failure}")
                if getattr(item.result, "recording", None) is not None:
                    exclude = WITHOUT_RECORDING
            else:
                t, shown = view.event(item)
            self._add(seg, channel, t, item.model_dump_json(exclude=exclude).encode(), received)
            for out in shown:
                if isinstance(out, fx.Attachment):
                    seg.writer.add_attachment(create_time=received, log_time=out.log_time,
                                              name=out.name, media_type=out.media_type,
                                              data=out.data)
                else:
                    self._add(seg, TOPICS[out.topic], out.log_time, out.data, received)
                    written += 1
        if batch.channel == "request":
            view.requests(batch.items)
        seg.dirty, seg.last_write = True, time.monotonic()
        self._written += len(batch.items) + written
        if batch.final:
            self._outcomes[job_id] = batch.items[-1]
            self._ended.pop(job_id, None)
            self._finishing.setdefault(job_id, seg.last_write + self.limits.final_grace_s)

    def _finish_file(self, job_id: str) -> None:
        """Finish the job's open file (if it has one); a job that had ended when first asked
        about gets its final event first, made from its status (the orchestrator put the real
        one while no recorder was up; `seq` 0 marks one it did not put)."""
        status = self._ended.pop(job_id, None)
        if job_id not in self._segments:
            return
        if status is not None:
            event = JobEvent(job_id=job_id, seq=0, type=_ENDS[status.state], state=status.state,
                             progress=status.progress, message=status.error or "",
                             time=status.updated_at)
            try:
                self._write(job_id, _Batch("event", [event], time.time_ns(), 0))
                self._outcomes[job_id] = event
            except Exception:  # a full disk: the file is finished without it
                self._failed(f"the end of {job_id!r}")
        self._close(job_id)

    @staticmethod
    def _add(seg: _Segment, topic: fx.Topic, log_time: int, data: bytes, received: int) -> None:
        """Write one message on `topic`, registering its schema and channel on first use."""
        cid = seg.channels.get(topic.topic)
        if cid is None:
            sid = seg.writer.register_schema(name=topic.schema_name,
                                             encoding=topic.schema_encoding, data=topic.schema)
            cid = seg.channels[topic.topic] = seg.writer.register_channel(
                topic=topic.topic, message_encoding=topic.encoding, schema_id=sid,
                metadata={"job_id": seg.job_id, "segment": str(seg.number),
                          "schema_version": str(RECORDING_VERSION),
                          "recorder_shard": seg.shard})
        seg.writer.add_message(cid, log_time=log_time, data=data, publish_time=received)

    def _open(self, job_id: str, view: fx.JobView) -> _Segment:
        """Start the job's next segment file (with the job's metadata), finishing the least
        recently written beyond `max_open`."""
        while len(self._segments) >= self.max_open:
            self._close(next(iter(self._segments)))
        path = self.dir / f"{job_id}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = self.dir / f"{job_id}.part{n}.mcap"
        f = path.open("wb")
        try:
            writer = Writer(f, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
            writer.start(profile="", library="dexlab")
            if view.status is not None:
                writer.add_metadata("dexlab.job", fx.job_metadata(view.status))
        except BaseException:
            f.close()
            raise
        view.restart()
        seg = self._segments[job_id] = _Segment(f, writer, {}, path, time.monotonic(),
                                                job_id=job_id, number=n, shard=self.shard.name)
        self._peak_open = max(self._peak_open, len(self._segments))
        return seg

    def _close(self, job_id: str) -> None:
        """Finish a job's open file (with its outcome, once it ended); it is closed even when
        finishing fails (a full disk)."""
        seg = self._segments.pop(job_id)
        try:
            final = self._outcomes.pop(job_id, None)
            if final is not None:
                seg.writer.add_metadata("dexlab.outcome", fx.outcome_metadata(final))
            seg.writer.finish()
            seg.file.close()
        except Exception:
            self._failed(f"finishing {seg.path}")
            self._owed.pop(job_id, None)  # not written out: its workers put it again
            with suppress(OSError):
                seg.file.close()

    def _tick(self, now: float) -> None:
        """Finish ended jobs (once none of their results waits for the orchestrator's word,
        or `final_hold_s` after their grace) and files idle for `idle_s`; write out the others'
        open chunks."""
        for job_id, when in list(self._finishing.items()):
            if when > now or (now < when + self.limits.final_hold_s
                              and self._ledgers.holds(job_id)):
                continue
            del self._finishing[job_id]
            self._finish_file(job_id)
            self._closed.add(job_id)
            self._known.discard(job_id)
            self._views.pop(job_id, None)
        for job_id, seg in list(self._segments.items()):
            if now - seg.last_write >= self.idle_s:
                self._close(job_id)
            elif seg.dirty:
                try:
                    seg.writer.flush()
                    seg.dirty = False
                except Exception:
                    self._failed(f"flushing {seg.path}")
                    self._owed.pop(job_id, None)  # not written out: its workers put it again
                    self._close(job_id)
        self._ask_held(now)
        dropped = self._ledgers.trim()
        if dropped:
            self._unannounced += dropped
            self._warn.warn("dropped held results of jobs it had to forget")
        self._acknowledge()


def summarize(path: Path) -> dict[str, Any]:
    """Channels, message counts, time span, data version and the last job event of one segment
    file; raises NewerDataError for a file of a newer data version."""
    counts: dict[str, int] = {}
    first = last = None
    last_event: dict[str, Any] | None = None
    job_id: str | None = None
    shard: str | None = None
    finished = True
    with path.open("rb") as f:
        try:
            messages = list(make_reader(f).iter_messages())
        except Exception:
            finished = False
            f.seek(0)
            messages = []
            try:
                messages.extend(NonSeekingReader(f).iter_messages(log_time_order=False))
            except Exception:
                log.debug("unfinished recording ends early: %s", path)
    version = 1  # files of release 1 carry no version
    for _s, channel, message in messages:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        job_id = job_id or channel.metadata.get("job_id")
        shard = shard or channel.metadata.get("recorder_shard")
        version = max(version, int(channel.metadata.get("schema_version", 1)))
        first = message.log_time if first is None else min(first, message.log_time)
        last = message.log_time if last is None else max(last, message.log_time)
        if channel.topic == CHANNELS["event"][0]:
            last_event = json.loads(message.data)
    if version > RECORDING_VERSION:
        raise NewerDataError(f"recording {path.name}", version, RECORDING_VERSION)
    return {"file": str(path), "finished": finished, "data_version": version,
            "channels": counts, "messages": sum(counts.values()),
            "duration_s": ((last - first) / 1e9) if first is not None else 0.0,
            "job_id": last_event["job_id"] if last_event else job_id,
            "final_state": last_event["state"] if last_event else None,
            "recorder_shard": shard}


def summarize_job(paths: list[Path]) -> dict[str, Any]:
    """One job's recording across its segment files (in order): totals, then each file's."""
    files = [summarize(p) for p in paths]
    channels: dict[str, int] = {}
    for s in files:
        for topic, n in s["channels"].items():
            channels[topic] = channels.get(topic, 0) + n
    states = [s["final_state"] for s in files if s["final_state"]]
    return {"job_id": next((s["job_id"] for s in files if s["job_id"]), None),
            "segments": len(files), "finished": all(s["finished"] for s in files),
            "channels": channels, "messages": sum(channels.values()),
            "final_state": states[-1] if states else None, "files": files}


def wait_recorded(job_ids: Iterable[str], records: Path, timeout_s: float = 10.0) -> bool:
    """Wait until every job's recording is finished (the recorder finishes a job's file
    `final_grace_s` after its final event), so a stack stopped next keeps whole records; False
    when `timeout_s` passed first."""
    deadline = time.monotonic() + timeout_s
    pending = list(job_ids)
    while True:
        pending = [j for j in pending
                   if not (files := segments(j, records)) or not summarize_job(files)["finished"]]
        if not pending:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)


def main(connect: list[str], data_dir: Path, prefix: str, config_file: Path | None = None,
         max_open: int = 256, linger_s: float = Limits.linger_s,
         shard: Shard | None = None) -> None:
    """Run the recorder (shard `shard` of its count) until SIGINT/SIGTERM."""
    session = open_service_session(connect, config_file)
    rec = Recorder(session, data_dir, Keys(prefix), max_open=max_open,
                   limits=Limits(linger_s=linger_s), shard=shard).start()
    try:
        wait_for_signal()
    finally:
        rec.stop()
        session.close()
