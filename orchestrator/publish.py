"""What a change of the job driver publishes (new trials, job events), held until it commits."""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from functools import partial
from typing import Any

import zenoh

from orchestrator.active import ActiveJob
from schemas.codec import encode
from schemas.jobs import JobEvent, JobState, Progress
from schemas.keys import Keys


class Publisher:
    """The puts of the driver's last change, until `publish` (or `forget` when its transaction
    failed); a job's progress events are throttled to one per `progress_s`."""

    def __init__(self, session: zenoh.Session, keys: Keys, progress_s: float) -> None:
        self.session = session
        self.keys = keys
        self.progress_s = progress_s
        self._outgoing: list[tuple[str, bytes]] = []

    def mark(self) -> int:
        """Where the puts held now end: `forget(mark)` drops every one added since."""
        return len(self._outgoing)

    def forget(self, mark: int) -> None:
        """Drop the puts added since `mark` (what a failed transaction would have published)."""
        del self._outgoing[mark:]

    def trials(self, issued: dict[str, list[str]]) -> None:
        """Hold the puts of new trial requests (each one JSON already): one a job."""
        self._outgoing += [(self.keys.trial_requests(job_id), (
            f'{{"job_id":{json.dumps(job_id)},"trials":[{",".join(trials)}]}}').encode())
            for job_id, trials in issued.items()]

    def event(self, job: ActiveJob, kind: str, state: JobState,
              progress: Progress | None = None, message: str = "",
              data: dict[str, Any] | None = None) -> None:
        """Publish one of the job's events with the next change; a progress event less than
        `progress_s` after the last is held instead (its seq is skipped if a later one
        replaces it), so a job of fast trials does not flood its subscribers."""
        job.event_seq += 1
        event = partial(JobEvent, job_id=job.row_id, seq=job.event_seq, type=kind, state=state,
                        progress=progress or Progress(), message=message, time=time.time(),
                        data=data)
        now = time.monotonic()
        if kind == "progress" and now - job.progress_at < self.progress_s:
            job.held_event = event  # made only if it is published: most are replaced
            return
        if kind == "progress":  # it replaces the one held
            job.held_event, job.progress_at = None, now
        else:  # a held progress goes before the event that follows it
            self.release(job, now)
        self._outgoing.append((self.keys.job_events(job.row_id), encode(event())))

    def release(self, job: ActiveJob, now: float) -> None:
        """Publish the job's held progress event with the next change, if it has one."""
        if job.held_event is not None:
            self._outgoing.append((self.keys.job_events(job.row_id), encode(job.held_event())))
            job.held_event, job.progress_at = None, now

    def release_due(self, jobs: Iterable[ActiveJob], now: float) -> None:
        """Publish, with the next change, the held progress events that are due by `now`."""
        for job in jobs:
            if job.held_event is not None and now - job.progress_at >= self.progress_s:
                self.release(job, now)

    def publish(self) -> None:
        """Put everything held, in order."""
        out, self._outgoing = self._outgoing, []
        for key, body in out:
            self.session.put(key, body)
