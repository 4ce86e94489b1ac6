"""The recorder's issued-trial checks: which trials a job issued and recorded (read back from
its files when the job is new to this recorder), results written only of trials the job issued
and only once, results of trials not seen yet held until the orchestrator says, and workers
acknowledged once their batches are written out; a part of `services.recorder.Recorder`."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import zenoh

from bus.throttle import Throttle
from schemas.codec import encode
from schemas.keys import Keys
from schemas.trials import MAX_BATCH, IssuedReply, IssuedTrial, RecordingAcks
from services.issued import Ack, Held, IssuedAsker, JobTrials, Ledgers, read_back
from services.recorder_encoding import JobViews
from services.recorder_files import SegmentFiles
from services.recorder_ingest import CHANNELS, Batch, Limits, Recent
from services.segments import segments


class TrialChecks:
    """The `Recorder`'s checks of results against the trials their job issued, and its
    acknowledgements; the recorder holds the state they use (declared here)."""

    session: zenoh.Session
    keys: Keys
    dir: Path
    limits: Limits
    _ledgers: Ledgers
    _asker: IssuedAsker
    _owed: dict[str, list[Ack]]
    _closed: Recent
    _files: SegmentFiles
    _views: JobViews
    _warn: Throttle
    _forged: int
    _duplicates: int
    _unannounced: int
    _write: Callable[[str, Batch], None]
    _failed: Callable[[str], None]

    def _trials(self, job_id: str) -> JobTrials:
        """What is known of the job's trials; a job new to this recorder (or forgotten) first
        reads back what its files already hold (a restarted recorder's predecessor's)."""
        trials = self._ledgers.get(job_id)
        if trials is not None:
            return trials
        trials = self._ledgers.add(job_id)
        if (self.dir / f"{job_id}.mcap").exists():
            seg = self._files.by_job.get(job_id)
            if seg is not None and seg.dirty:  # what it holds is read back from the file
                seg.writer.flush()
                seg.dirty = False
            issued, shown, recorded = read_back(segments(job_id, self.dir),
                                                CHANNELS["request"][0], CHANNELS["result"][0])
            trials.issued.update(issued)
            trials.recorded |= recorded
            self._views.get(job_id).requests(shown)
        return trials

    def _admit(self, job_id: str, batch: Batch) -> None:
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
            self._write(job_id, Batch("request", new, received, 0))
        if not trials.held:
            return
        out, acks, duplicates = trials.release()
        self._duplicates += duplicates
        for h in out:
            self._write(job_id, Batch("result", h.items, h.received, 0))
        for ack in acks:
            self._owe(job_id, ack)

    def _straggler(self, job_id: str, batch: Batch) -> None:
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

