"""The recorder: each announced job's trial requests, trial results and events, in MCAP files.

Zenoh's threads only enqueue samples; one writer thread validates each batch once and writes one
message per trial, as JSON with our models' JSON Schemas as channel schemas, and what the trials
recorded (`schemas.recording`) as Foxglove's well-known schemas (`services.foxglove_frames`:
the hand and object moving, fingertip forces, the camera with vision's annotations, plot values;
a result's `recording` goes there, not into its JSON copy). Results come whole on
`trials/{job}/recordings` (the orchestrator's copy on `results` leaves the recordings out).
Every message of a job is on one time base, the job's simulated time (trials end to end as
counted; foxglove-sdk's native writer sets `publish_time` to it too); each file holds the job's spec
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
dashboards elsewhere. This module wires the service; its parts: `services.recorder_ingest`
(bounds, queue, verifier, samples), `services.recorder_checks` (issued trials, acknowledgements),
`services.recorder_encoding` (channels, messages) and `services.recorder_files` (segments).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from bus import undeclare_all
from bus.shards import Shard
from bus.throttle import Throttle
from schemas.codec import WireError
from schemas.jobs import JobEvent, JobStatus
from schemas.keys import Keys
from schemas.trials import IssuedReply
from services.issued import Ack, IssuedAsker, Ledgers
from services.recorder_checks import TrialChecks
from services.recorder_encoding import JobViews, encode_batch
from services.recorder_files import SegmentFiles
from services.recorder_ingest import (
    ENDS,
    Batch,
    HeldBatches,
    Inbox,
    Limits,
    Recent,
    Stats,
    Verdict,
    Verifier,
    split,
)
from services.records_api import RecordsApi

log = logging.getLogger(__name__)


class Recorder(TrialChecks):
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
        self._inbox = Inbox(lim.queue_samples, lim.queue_bytes)
        self._verdicts: deque[tuple[str, Verdict, JobStatus | None]] = deque()
        self._verifier = Verifier(session, self.keys, lim, self._on_verdict)
        self._ledgers = Ledgers(lim.ledgers, lim.ledger_trials)
        """Each job's issued and recorded trials, and its results held for their requests."""
        self._answers: deque[tuple[str, list[str], IssuedReply | None]] = deque()
        self._asker = IssuedAsker(session, self.keys, lim.verify_timeout_s, lim.verify_tries,
                                  lim.retry_s, self._on_answer)
        self._owed: dict[str, list[Ack]] = {}
        """Acknowledgements due once each job's file is flushed, by job."""
        self._forged = self._duplicates = 0
        self._files = SegmentFiles(self.dir, max_open, self.shard.name, self._lost)
        """Open files by job, least recently written first."""
        self._held: dict[str, HeldBatches] = {}
        self._held_bytes = 0
        self._known = Recent(lim.known_ids)
        self._unknown = Recent(lim.unknown_ids)
        self._closed = Recent(lim.closed_ids)
        self._finishing: dict[str, float] = {}
        """Jobs whose final event was recorded, and when to finish them (monotonic)."""
        self._views = JobViews(lim.views)
        self._ended: dict[str, JobStatus] = {}
        """Jobs that had ended when the orchestrator was first asked about them (their final
        event was put while no recorder was up) and whose final event was not recorded: their
        file ends with one made from this status."""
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
        return len(self._files.by_job)

    @property
    def peak_open_files(self) -> int:
        """The most MCAP files that were open at once."""
        return self._files.peak_open

    @property
    def stats(self) -> Stats:
        """What happened to the samples so far."""
        return Stats(received=self._inbox.accepted, queue_full=self._inbox.refused,
                     processed=self._processed, malformed=self._malformed,
                     unannounced=self._unannounced, written=self._written,
                     forged=self._forged, duplicates=self._duplicates)

    def sizes(self) -> dict[str, int]:
        """How much each bounded structure holds now (see `Limits`)."""
        return {"queued": len(self._inbox), "open_files": len(self._files.by_job),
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
        undeclare_all(self._decls)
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
        for job_id in list(self._files.by_job):
            self._finish_file(job_id)

    def ingest(self, channel: str, key: str, payload: bytes, log_time: int) -> None:
        """Validate one sample and write it, hold it until its job is confirmed, or drop it;
        counted as processed once that is done (its other counters already tell what)."""
        try:
            job_id = Keys.last(key, 2)  # trials/{job}/..., jobs/{job}/events
            if job_id in self._closed and channel == "result" and job_id in self._ledgers:
                self._straggler(job_id, split(channel, job_id, payload, log_time, self._apis))
                return
            if job_id in self._closed or job_id in self._unknown:
                self._unannounced += 1
                return
            batch = split(channel, job_id, payload, log_time, self._apis)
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

    def _lost(self, what: str, job_id: str) -> None:
        """A job's file could not be written out: its batches are not acknowledged (their
        workers put them again)."""
        self._failed(what)
        self._owed.pop(job_id, None)

    def _hold(self, job_id: str, batch: Batch) -> None:
        """Keep a batch of a job id not yet confirmed, asking the orchestrator about it first."""
        lim = self.limits
        held = self._held.get(job_id)
        if held is None:
            if len(self._held) >= lim.verifying:
                self._unannounced += 1
                self._warn.warn("dropped samples: too many new job ids are being verified")
                return
            held = self._held[job_id] = HeldBatches()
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
        held = self._held.pop(job_id, None) or HeldBatches()
        self._held_bytes -= held.bytes
        if verdict is Verdict.KNOWN:
            self._known.add(job_id)
            self._views.get(job_id).status = status
            if status is not None and status.state in ENDS:  # finished like after its event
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

    def _write(self, job_id: str, batch: Batch) -> None:
        """Append a confirmed job's batch to its open file (opening one), each message at its
        place on the job's time base; a final event starts the job's grace period."""
        seg = self._files.by_job.get(job_id)
        view = self._views.get(job_id)
        if seg is None:
            seg = self._files.open(job_id, view)
        else:
            self._files.by_job.move_to_end(job_id)
        written = self._files.write(seg, encode_batch(view, batch, self._warn), batch.received)
        if batch.channel == "request":
            view.requests(batch.items)
        seg.dirty, seg.last_write = True, time.monotonic()
        self._written += written
        if batch.final:
            self._files.outcomes[job_id] = batch.items[-1]
            self._ended.pop(job_id, None)
            self._finishing.setdefault(job_id, seg.last_write + self.limits.final_grace_s)

    def _finish_file(self, job_id: str) -> None:
        """Finish the job's open file (if it has one); a job that had ended when first asked
        about gets its final event first, made from its status (the orchestrator put the real
        one while no recorder was up; `seq` 0 marks one it did not put)."""
        status = self._ended.pop(job_id, None)
        if job_id not in self._files.by_job:
            return
        if status is not None:
            event = JobEvent(job_id=job_id, seq=0, type=ENDS[status.state], state=status.state,
                             progress=status.progress, message=status.error or "",
                             time=status.updated_at)
            try:
                self._write(job_id, Batch("event", [event], time.time_ns(), 0))
                self._files.outcomes[job_id] = event
            except Exception:  # a full disk: the file is finished without it
                self._failed(f"the end of {job_id!r}")
        self._files.close(job_id)

    def _tick(self, now: float) -> None:
        """Finish ended jobs (once none of their results waits for the orchestrator's word,
        or `final_hold_s` after their grace) and files idle for `idle_s`; write out the others'
        open chunks."""
        for job_id, when in list(self._finishing.items()):
            if when > now or (now < when + self.limits.final_hold_s
                              and self._ledgers.holds(job_id)):
                continue
            try:
                self._finish_file(job_id)
            finally:  # after the file is closed: `finishing` counts the job until then
                del self._finishing[job_id]
            self._closed.add(job_id)
            self._known.discard(job_id)
            self._views.forget(job_id)
        self._files.flush(now, self.idle_s)
        self._ask_held(now)
        dropped = self._ledgers.trim()
        if dropped:
            self._unannounced += dropped
            self._warn.warn("dropped held results of jobs it had to forget")
        self._acknowledge()
