"""A worker's recording batches, kept until a recorder says it wrote them.

Every batch a worker puts on `trials/{job}/recordings` is kept here under its name
(`TrialOutcomes.batch`) until a recorder acknowledges it on `recorder/acks/{worker}`, which it
does once the batch is written out to its files. When a recorder's liveliness token appears
(a recorder started again after a crash), every kept batch of the jobs that recorder shard
owns is put again; a batch left unacknowledged for `RESEND_S` while its recorder is up is put
again too (that recorder dropped it: its queue was full), at most `MAX_RESENDS` times. The
recorder writes each trial of a batch put twice once. Nothing here is on the trial path: a
batch is kept as it is put, and acknowledgements arrive on a subscriber.

Bounded: at most `MAX_BATCHES` batches and `MAX_BYTES` bytes are kept; beyond either the
oldest is dropped and counted (`Spool.dropped`, and a throttled warning). Nothing is kept
until the worker has seen a recorder's token (a deployment without a recorder keeps nothing).
The spool lives in the worker's memory: a worker that dies loses what it kept.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import zenoh

from bus import undeclare_all
from bus.shards import Shard
from bus.throttle import Throttle
from schemas.codec import WireError, decode
from schemas.keys import Keys
from schemas.trials import RecordingAcks

log = logging.getLogger(__name__)

MAX_BATCHES = 4096
"""The most batches kept: about 30 s of a worker's output of fast trials."""

MAX_BYTES = 64 << 20
"""The most bytes kept (the batches as put, recordings included)."""

RESEND_S = 10.0
"""A batch unacknowledged this long while a recorder owning its job is up is put again. A
recorder acknowledges within about a second (its flush interval), so this only fires for a
batch it dropped."""

MAX_RESENDS = 5
"""A batch put again this often and still not acknowledged is dropped (and counted): its
recorder will not take it (a job it has finished or does not know)."""

_SHARD = re.compile(r"(?P<index>\d+)of(?P<count>\d+)-")
"""How a recorder's liveliness token names its shard: `IofN-<uuid>`."""


@dataclass(slots=True)
class _Kept:
    """One batch waiting for its acknowledgement."""

    job_id: str
    body: bytes
    sent: float
    """When it was last put (monotonic)."""
    resends: int = 0


class Spool:
    """Batches by name, oldest first, within `max_batches` and `max_bytes`; thread-safe."""

    def __init__(self, max_batches: int = MAX_BATCHES, max_bytes: int = MAX_BYTES,
                 max_resends: int = MAX_RESENDS) -> None:
        if max_batches < 1 or max_bytes < 1:
            raise ValueError("max_batches, max_bytes: a spool must hold at least one batch")
        self.max_batches, self.max_bytes, self.max_resends = max_batches, max_bytes, max_resends
        self._kept: OrderedDict[str, _Kept] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self._warn = Throttle(log)
        self.dropped = 0
        """Batches dropped unacknowledged: to stay within the bounds, or put again
        `max_resends` times."""
        self.acked = 0
        """Batches acknowledged (and forgotten)."""

    def add(self, name: str, job_id: str, body: bytes, now: float | None = None) -> None:
        """Keep a batch just put (before it is put: its acknowledgement may be quick),
        dropping the oldest beyond the bounds (one larger than `max_bytes` is not kept)."""
        with self._lock:
            if len(body) > self.max_bytes:
                dropped = 1
            else:
                self._kept[name] = _Kept(job_id, body, time.monotonic() if now is None else now)
                self._bytes += len(body)
                dropped = 0
            while self._kept and (len(self._kept) > self.max_batches
                                  or self._bytes > self.max_bytes):
                _, gone = self._kept.popitem(last=False)
                self._bytes -= len(gone.body)
                dropped += 1
            self.dropped += dropped
        if dropped:
            self._warn.warn("dropped unacknowledged recording batches, the oldest first",
                            f": {self.dropped} so far (kept at most {self.max_batches} "
                            f"batches, {self.max_bytes} bytes; is a recorder running?)")

    def ack(self, names: list[str]) -> int:
        """Forget the acknowledged batches; how many of them were kept."""
        n = 0
        with self._lock:
            for name in names:
                kept = self._kept.pop(name, None)
                if kept is not None:
                    self._bytes -= len(kept.body)
                    n += 1
            self.acked += n
        return n

    def due(self, shards: list[Shard], older_than_s: float = 0.0,
            now: float | None = None) -> list[tuple[str, str, bytes]]:
        """`(name, job_id, body)` of the batches to put again, oldest first, marked as put
        now: those of jobs one of the recorder `shards` owns, last put at least
        `older_than_s` ago (one already put again `max_resends` times is dropped instead)."""
        if not shards:
            return []
        now = time.monotonic() if now is None else now
        out = []
        given_up = 0
        with self._lock:
            for name, kept in list(self._kept.items()):
                if now - kept.sent < older_than_s or not any(s.owns(kept.job_id)
                                                             for s in shards):
                    continue
                if kept.resends >= self.max_resends:
                    del self._kept[name]
                    self._bytes -= len(kept.body)
                    given_up += 1
                    continue
                kept.sent, kept.resends = now, kept.resends + 1
                out.append((name, kept.job_id, kept.body))
            self.dropped += given_up
        if given_up:
            self._warn.warn("dropped recording batches no recorder acknowledged",
                            f": {given_up} put {self.max_resends} times again")
        return out

    @property
    def bytes(self) -> int:
        return self._bytes

    def __len__(self) -> int:
        return len(self._kept)


def recorder_shard(token_key: str) -> Shard:
    """The shard a recorder's liveliness token names (every job, for a token that names
    none)."""
    m = _SHARD.match(Keys.last(token_key))
    try:
        return Shard(int(m["index"]), int(m["count"])) if m else Shard()
    except ValueError:
        return Shard()


class Redelivery:
    """Keeps a worker's spool in step with the recorders: forgets what they acknowledge, and
    puts kept batches again when a recorder comes back or leaves one unacknowledged."""

    def __init__(self, session: zenoh.Session, keys: Keys, worker_id: str, spool: Spool,
                 resend_s: float = RESEND_S) -> None:
        self.session, self.keys, self.spool, self.resend_s = session, keys, spool, resend_s
        self.worker_id = worker_id
        self.resent = 0
        """Batches put again."""
        self.recorder_seen = False
        """Whether a recorder's token was ever seen: only then are batches worth keeping."""
        self._alive: dict[str, Shard] = {}
        """Recorders up now: liveliness token key -> the shard it writes."""
        self._appeared: list[Shard] = []
        self._cond = threading.Condition()
        self._stopping = False
        self._warn = Throttle(log)
        self._thread = threading.Thread(target=self._run, name="recording-resend", daemon=True)
        self._decls: list[Any] = []

    def start(self) -> Redelivery:
        self._thread.start()
        self._decls = [
            self.session.declare_subscriber(self.keys.recording_acks(self.worker_id),
                                            self._on_acks),
            self.session.liveliness().declare_subscriber(
                self.keys.service("recorder", "*"), self._on_recorder, history=True),
        ]
        return self

    def close(self) -> None:
        undeclare_all(self._decls)
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        self._thread.join(timeout=5)

    def keep(self, name: str, job_id: str, body: bytes) -> None:
        """Keep a batch about to be put, once a recorder was seen (see `Spool.add`)."""
        if self.recorder_seen:
            self.spool.add(name, job_id, body)

    def _on_acks(self, sample: zenoh.Sample) -> None:
        if not Keys.is_concrete(str(sample.key_expr)):
            return  # a wildcard put is every worker's, so no recorder's word to this one
        try:
            acks = decode(RecordingAcks, sample.payload.to_bytes())
        except WireError as exc:
            self._warn.warn(f"dropped malformed recording acknowledgements on "
                            f"{str(sample.key_expr)[:200]}", f": {exc}")
            return
        self.spool.ack(acks.batches)

    def _on_recorder(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.recorder_seen = True
                self._alive[key] = shard = recorder_shard(key)
                self._appeared.append(shard)
                self._cond.notify_all()
            else:
                self._alive.pop(key, None)

    def _run(self) -> None:
        """Put again every kept batch of a recorder that appeared, and every batch left
        unacknowledged for `resend_s` whose recorder is up."""
        while True:
            with self._cond:
                if not self._stopping and not self._appeared:
                    self._cond.wait(self.resend_s / 2)
                if self._stopping:
                    return
                appeared, self._appeared = self._appeared, []
                alive = list(self._alive.values())
            due = self.spool.due(appeared)
            due += self.spool.due(alive, older_than_s=self.resend_s)
            for _name, job_id, body in due:
                try:
                    self.session.put(self.keys.trial_recordings(job_id), body,
                                     congestion_control=zenoh.CongestionControl.BLOCK)
                    self.resent += 1
                except Exception:  # the session closing: the batch stays kept
                    log.debug("could not put a kept batch again", exc_info=True)

