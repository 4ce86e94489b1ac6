"""The job driver: owns the active jobs and their learners, and tells them results in batches.

Result batches from the workers wait in an inbox; one driver thread takes everything that has
arrived, checks each outcome against its live lease, tells the learners, asks their next
trials, checkpoints what changed and records the lease attempts granted since, all in one
SQLite transaction (group commit), then publishes and hands the new trials to parked workers.
The lease path (orchestrator.leases) only touches the scheduler, so it never waits for this.
A transaction that fails (a full disk, an I/O error) takes the in-memory state of its jobs back
with it: they are reloaded from their last commit and the change is retried. What a change
publishes waits in orchestrator.publish until it commits; learned primitives leave through
orchestrator.outbox; workers' tokens are followed by orchestrator.liveness.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import zenoh

from bus import DexlabError, trace
from bus.throttle import Throttle
from orchestrator.active import ActiveJob
from orchestrator.jobdb import JobDB, JobRow, Writes, dumps
from orchestrator.learners import LEARNERS, Learner, PartedLearner
from orchestrator.learners.base import FailingLearner
from orchestrator.liveness import Liveness
from orchestrator.migrations import migrate_checkpoint, migrate_spec
from orchestrator.outbox import Outbox
from orchestrator.publish import Publisher
from orchestrator.scheduler import Scheduler
from schemas.errors import Error, ErrorCode
from schemas.jobs import JOB_SPEC, JobSpec, JobState
from schemas.keys import Keys
from schemas.trials import TrialOutcome, TrialResult
from schemas.versions import CHECKPOINT_VERSION, NewerDataError

log = logging.getLogger(__name__)

Concluded = tuple[str, TrialResult | None, str | None, str | None]
"""(trial id, result or None, error, worker id) of one counted trial."""


@dataclass
class DriverConfig:
    """Limits and timings of the driver; defaults suit one machine."""

    max_attempts: int = 5
    max_active_jobs: int = 1000
    max_queued_trials: int = 200_000
    max_inbox: int = 100_000
    worker_grace_s: float = 1.5
    store_timeout_s: float = 5.0
    tick_s: float = 0.05
    retry_s: float = 1.0  # wait this long after a failed commit before writing again
    progress_s: float = 0.1
    """The most often a job's progress event is published: one due sooner is held, replaced by
    any later one, and published on a tick or before the job's next other event."""
    record_leases_s: float = 0.5
    """The longest a granted lease waits to be recorded when no commit comes first: a tick
    writes it then, so a worker's round trip of a generation costs one transaction, not two."""


class JobDriver:
    """Jobs, learners and their SQLite state; every learner call happens under `lock`."""

    def __init__(self, session: zenoh.Session, keys: Keys, db: JobDB, sched: Scheduler,
                 wake_leases: Callable[[], None], cfg: DriverConfig) -> None:
        self.db = db
        self.sched = sched
        self.wake_leases = wake_leases
        self.cfg = cfg
        self.active: dict[str, ActiveJob] = {}
        self.refused: dict[str, str] = {}
        """Unfinished jobs of a newer data version (why, by id): not run, and never written,
        so the newer Dexlab that wrote them resumes them."""
        self.lock = threading.RLock()
        self.publisher = Publisher(session, keys, cfg.progress_s)
        self._inbox: deque[TrialOutcome] = deque()
        self._cond = threading.Condition()
        self._dropped = 0
        self.warn = Throttle(log)
        """What it logs per batch, step or retry, once per key and interval with a count."""
        self._stop = threading.Event()
        self.outbox = Outbox(session, keys, db, self.warn, self._stop, cfg.store_timeout_s,
                             cfg.retry_s, lambda: tuple(self.refused), self._finish_soon)
        self._threads = [threading.Thread(target=self._run, name="job-driver", daemon=True),
                         self.outbox.thread]
        self.workers = Liveness(cfg.worker_grace_s)
        self._finish_due = False  # a job may be finished (its learner done, its outbox empty)
        self._retry: set[str] = set()  # jobs reloaded after a failed commit, to pump again
        self._retry_at = 0.0
        self.failed_commits = 0

    # lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        """Resume every unfinished job from its checkpoint, then start the driver threads."""
        with self.lock:
            for row in self.db.jobs(states=(JobState.QUEUED, JobState.RUNNING), limit=10**9):
                self._resume(row)
            self._flush()
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        self.outbox.wake()
        with self._cond:
            self._cond.notify_all()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=5)
        self.warn.flush()

    def _resume(self, row: JobRow) -> None:
        if self._load(row):
            self._commit({row.id: []})

    def _load(self, row: JobRow) -> bool:
        """Make a stored job active as its last commit left it; False when its checkpoint is
        of a newer data version (left exactly as it is, in `refused`) or cannot be read (the
        job marked failed)."""
        try:
            stored = migrate_spec(row.kind, row.spec, row.checkpoint_version)
            spec = JOB_SPEC.validate_python(stored)
            state = migrate_checkpoint(row.kind, self.db.checkpoint(row), row.checkpoint_version)
            if stored != row.spec:  # later loads find it migrated (their version is current)
                with self.db.transaction() as c:
                    self.db.update_job(c, row.id, spec=stored)
            learner = LEARNERS[row.kind].from_state(spec, state)
        except NewerDataError as exc:
            why = f"job {row.id}: {exc}"
            self.refused = {**self.refused, row.id: why}  # replaced whole: other threads read it
            log.warning("not running %s", why)
            return False
        except Exception as exc:
            with self.db.transaction() as c:
                self.db.update_job(c, row.id, state=JobState.FAILED,
                                   error=f"could not resume from checkpoint: {exc}")
            return False
        job = ActiveJob(row.id, spec, learner, trials_done=row.trials_done,
                        trials_failed=row.trials_failed,
                        consecutive_failures=row.consecutive_failures, event_seq=row.event_seq)
        job.seq = self.db.trial_count(row.id)
        pending = self.db.trials(row.id, state="pending")
        self.sched.add_job(row.id, spec.lease_s)
        self.sched.add(row.id, [(t.trial_id, t.kind, t.request) for t in pending],
                       attempts={t.trial_id: t.attempts for t in pending},
                       groups={t.trial_id: t.group for t in pending if t.group is not None},
                       holders={t.trial_id: t.worker_id for t in pending if t.worker_id})
        self.active[row.id] = job
        job.finishing = learner.done
        return True

    # submit and cancel ------------------------------------------------------------------
    def submit(self, job_id: str, spec: JobSpec, learner: Learner) -> None:
        """Start a job whose learner the caller created (outside the lock: it may be slow)."""
        with self.lock:
            if len(self.active) >= self.cfg.max_active_jobs:
                raise DexlabError(Error(code=ErrorCode.LIMIT, message=(
                    f"{len(self.active)} jobs are active, the limit is "
                    f"{self.cfg.max_active_jobs}: wait for some to finish or cancel them")))
            queued = self.sched.queued_total()
            if queued >= self.cfg.max_queued_trials:
                raise DexlabError(Error(code=ErrorCode.LIMIT, message=(
                    f"{queued} trials are queued, the limit is "
                    f"{self.cfg.max_queued_trials}: add workers or wait")))
            job = ActiveJob(job_id, spec, learner)
            self.active[job_id] = job
            self.sched.add_job(job_id, spec.lease_s)

            def insert(c: Any) -> None:
                self.db.insert_job(c, job_id, spec.kind, spec.name, spec.model_dump(mode="json"),
                                   JobState.RUNNING)
                self.publisher.event(job, "submitted", JobState.RUNNING, message=spec.kind)

            failure = self._commit({job_id: []}, first=insert)
            if failure is not None:
                raise DexlabError(Error(code=ErrorCode.INTERNAL, message=(
                    f"the job could not be written ({failure}); nothing was started")))

    def cancel(self, job_id: str) -> bool:
        """End an active job as cancelled; False when it is not active here."""
        with self.lock:
            job = self.active.get(job_id)
            if job is None:
                return False
            failure = self._end(job, JobState.CANCELLED, "cancelled by request")
            self._flush()
            if failure is not None:
                raise DexlabError(Error(code=ErrorCode.INTERNAL, message=(
                    f"the cancel could not be written ({failure}); the job goes on")))
            return True

    # results ----------------------------------------------------------------------------
    def offer(self, outcomes: list[TrialOutcome]) -> None:
        """Queue a worker's batch for the driver (called from zenoh's subscriber thread)."""
        with self._cond:
            if len(self._inbox) + len(outcomes) > self.cfg.max_inbox:
                self._dropped += len(outcomes)  # their leases expire and are re-issued
                self.warn.warn("inbox full: dropped outcome batches",
                               f"; {self._dropped} outcomes so far")
                return
            self._inbox.extend(outcomes)
            self._cond.notify()

    def _run(self) -> None:
        next_tick = 0.0
        while not self._stop.is_set():
            with self._cond:
                if not self._inbox:  # a group is whatever arrived while the last commit ran
                    self._cond.wait(timeout=max(0.0, next_tick - time.time()))
                batch = list(self._inbox)
                self._inbox.clear()
            try:
                if batch:
                    self._process(batch)
                if self._finish_due:
                    self._finish_stored()
                if time.time() >= next_tick:
                    self._tick(time.time())
                    next_tick = time.time() + self.cfg.tick_s
            except Exception:
                self.warn.error("job driver step failed", exc_info=True)

    def _process(self, batch: list[TrialOutcome]) -> None:
        """Count the outcomes that come from live leases, then commit them as one group."""
        trace.mark("orchestrator.driver")
        with self.lock:
            by_job: dict[str, list[Concluded]] = {}
            for o in batch:
                job = self.active.get(o.job_id)
                kind = job and self.sched.accept(o.job_id, o.trial_id, o.worker_id, o.attempt)
                if not kind:
                    continue  # unknown, finished, duplicate or a revoked lease's late result
                result, error = o.result, o.error
                if result is not None and result.kind != kind:
                    result, error = None, "result kind does not match the request"
                by_job.setdefault(o.job_id, []).append((o.trial_id, result, error, o.worker_id))
            if by_job:
                self._commit(by_job)

    def _commit(self, by_job: dict[str, list[Concluded]],
                first: Callable[[Any], None] | None = None) -> str | None:
        """One transaction: tell each job its outcomes, pump it, record granted leases (after
        `first`, e.g. a new job's row). None when it committed, else why it did not.

        Each job's new trials are handed to parked workers as soon as its learner has asked
        for them, before they are written, so the lease round trip overlaps the writes and the
        COMMIT. That is safe: if this transaction is lost, the restarted job re-asks the same
        trials (learners are pure and seeded) and a result for a trial it does not know is
        dropped; only results told in a committed transaction ever count.
        """
        mark, granted = self.publisher.mark(), self.sched.take_granted()
        try:
            with self.db.transaction() as c:
                if first is not None:
                    first(c)
                w = Writes()
                for job_id, items in by_job.items():
                    job = self.active.get(job_id)
                    if job is None:
                        continue
                    w.concluded += [("failed" if r is None else "done", wk, e, job_id, t)
                                    for t, r, e, wk in items]
                    if self._tell(w, job, items):
                        trace.mark("orchestrator.told")
                        self._pump(c, w, job)
                # the granted leases include the pumps' new trials: written after them
                w.leases += [(a, wk, j, t) for j, t, a, wk in granted]
                self.publisher.trials(w.issued)
                self.db.write(c, w)
        except sqlite3.Error as exc:
            self._roll_back(list(by_job), mark, granted, exc)
            return f"{type(exc).__name__}: {exc}"
        self._flush()
        return None

    def _roll_back(self, job_ids: list[str], mark: int,
                   granted: list[tuple[str, str, int, str]], exc: sqlite3.Error) -> None:
        """A transaction failed: forget what it would have published, and reload its jobs as
        their last commit left them (memory must never run ahead of the database). Results it
        held are lost and their trials leased again; the jobs are pumped again after
        `retry_s`."""
        self.failed_commits += 1
        self.warn.error("a transaction failed; its jobs are reloaded from their last commit",
                        f"; the last of jobs {', '.join(job_ids)[:400] or '-'} "
                        f"({type(exc).__name__}: {exc}), retried in {self.cfg.retry_s:.1f} s")
        self.publisher.forget(mark)
        self.sched.regrant(granted)
        self._retry_at = time.time() + self.cfg.retry_s
        for job_id in job_ids:
            self.sched.remove_job(job_id)
            self.active.pop(job_id, None)
            self._retry.discard(job_id)
            try:
                row = self.db.job(job_id)
                if row is not None and not JobState(row.state).final and self._load(row):
                    self._retry.add(job_id)
            except sqlite3.Error as again:  # reads fail too: the job resumes on restart
                log.error("could not reload job %s (%s); it resumes on restart", job_id, again)

    def _tell(self, w: Writes, job: ActiveJob, items: list[Concluded]) -> bool:
        """Tell the learner each outcome; False when that ended the job (failed)."""
        for trial_id, result, error, _worker in items:
            if result is None:
                job.trials_failed += 1
                job.consecutive_failures += 1
            else:
                job.trials_done += 1
                job.consecutive_failures = 0
            try:
                job.learner.tell(trial_id, result, error)
            except Exception as exc:
                log.error("learner of %s failed: %s", job.row_id, traceback.format_exc())
                self._end(job, JobState.FAILED, f"learner error: {type(exc).__name__}: {exc}", w)
                return False
            if job.consecutive_failures >= job.spec.max_consecutive_failures:
                self._end(job, JobState.FAILED, (f"{job.consecutive_failures} trials failed in a "
                                                 f"row; the last one: {error}"), w)
                return False
        return True

    def _pump(self, c: Any, w: Writes, job: ActiveJob) -> None:
        """Ask the learner for trials and lease them out, then gather their rows, its
        checkpoint and its row's fields into `w`, and write its primitives; inside a
        transaction."""
        try:
            asks = job.learner.ask()
            primitives = job.learner.take_primitives()
            progress = job.learner.progress()
            done = job.learner.done
        except Exception as exc:
            log.error("learner of %s failed: %s", job.row_id, traceback.format_exc())
            self._end(job, JobState.FAILED, f"learner error: {type(exc).__name__}: {exc}", w)
            return
        budget = job.spec.trial_step_budget
        new: list[tuple[str, str, str]] = []
        issued: list[str] = []
        for ask in asks:
            job.seq += 1
            req, body = ask.request, ask.body
            if req.step_budget > budget:  # the job's budget caps every trial it asks for
                req, body = req.model_copy(update={"step_budget": budget}), None
            if body is None:
                body = req.model_dump_json()
            new.append((ask.key, req.kind, body))
            w.trials.append((job.row_id, ask.key, req.kind, body, job.seq, ask.group))
            issued.append(f'{{"trial_id":{json.dumps(ask.key)},"seq":{job.seq},'
                          f'"request":{body}}}')
        if new:
            trace.mark("orchestrator.asked")
            self.sched.add(job.row_id, new,
                           groups={a.key: a.group for a in asks if a.group is not None})
            self.wake_leases()
            w.issued[job.row_id] = issued
        for prim in primitives:
            primitive_id = self.outbox.add(c, job.row_id, job.spec, prim)
            self.publisher.event(job, "primitive", JobState.RUNNING, progress,
                                 message=primitive_id, data={"primitive_id": primitive_id})
        stalled = not done and not asks and self.sched.open_trials(job.row_id) == 0
        self.publisher.event(job, "progress", JobState.RUNNING, progress)
        fields: dict[str, Any] = dict(checkpoint=self._checkpoint(w, job),
                                      checkpoint_version=CHECKPOINT_VERSION,
                                      progress=progress.model_dump(),
                                      trials_done=job.trials_done, trials_failed=job.trials_failed,
                                      consecutive_failures=job.consecutive_failures,
                                      event_seq=job.event_seq)
        if done and not job.finishing:
            job.finishing = self._finish_due = True
            fields["result"] = job.learner.result()
        w.update(job.row_id, **fields)
        if stalled:
            self._end(job, JobState.FAILED, "the learner asked for no trial and waits for none", w)

    def _checkpoint(self, w: Writes, job: ActiveJob) -> dict[str, Any]:
        """The learner's state for its job row. A parted learner's changed parts go to rows of
        their own and their new history values to log rows (everything after a write that did
        not commit: the whole logs then), and the job row gets the rest. Where each log goes
        on is kept in memory: a transaction that fails reloads the job, which writes whole."""
        learner = job.learner
        if not job.parted:
            return learner.state()
        full = not job.parts_synced
        head, parts, logs = cast(PartedLearner, learner).checkpoint(full=full)
        job.parts_synced = False
        w.parts += [(job.row_id, i, dumps(v)) for i, v in parts.items()]
        if full:
            w.cleared.append(job.row_id)
            job.log_ends = {}
        for i, values in logs.items():
            end = job.log_ends.get(i, 0)
            w.logs += [(job.row_id, i, end + k, dumps(v)) for k, v in enumerate(values)]
            job.log_ends[i] = end + len(values)
        self.db.after_commit(lambda: setattr(job, "parts_synced", True))
        return head

    def _end(self, job: ActiveJob, state: JobState, message: str,
             w: Writes | None = None) -> str | None:
        """Finish a job (done, failed or cancelled): persist, announce, drop its leases. In a
        transaction of its own (`w` None) it says why, if that transaction failed; else its
        row's fields join `w`."""
        self.sched.remove_job(job.row_id)
        self.active.pop(job.row_id, None)
        fields: dict[str, Any] = {"state": state, "event_seq": job.event_seq + 1,
                                  "trials_done": job.trials_done,
                                  "trials_failed": job.trials_failed}
        final = None
        if state != JobState.DONE:
            fields["error"] = message
        else:  # a done job's progress reads complete: what was done (a learner may stop early)
            final = job.learner.progress()
            final = final.model_copy(update={"total": min(final.total, final.done)})
            fields["progress"] = final.model_dump()
        kind = {JobState.DONE: "done", JobState.FAILED: "failed"}.get(state, "cancelled")
        mark = self.publisher.mark()
        self.publisher.event(job, kind, state, final, message=message)
        if w is not None:
            w.update(job.row_id, **fields)
            return None
        try:
            with self.db.transaction() as c2:
                self.db.update_job(c2, job.row_id, **fields)
        except sqlite3.Error as exc:
            self._roll_back([job.row_id], mark, [], exc)
            return f"{type(exc).__name__}: {exc}"
        return None

    def _flush(self) -> None:
        """Serve parked workers again (results just counted lowered what they hold, so their
        fair share may have room now), then publish what the last change produced."""
        self.wake_leases()
        self.publisher.publish()

    # background -------------------------------------------------------------------------
    def _tick(self, now: float) -> None:
        """Publish held progress events that are due, re-issue expired and dead workers'
        leases, fail trials out of attempts, finish jobs whose primitives are all stored, and
        record leases granted `record_leases_s` ago with no commit since."""
        gone = self.workers.gone(now)
        lost = self.sched.expire(now)
        for w in gone:
            lost += self.sched.release_worker(w)
        with self.lock:
            self.publisher.release_due(self.active.values(), time.monotonic())
            if now < self._retry_at:  # the database refused a write a moment ago
                self._flush()  # (lost leases are queued again; attempts are checked later)
                return
            failed: dict[str, list[Concluded]] = {}
            for job_id, trial_id, attempts in lost:
                if job_id in self.active and attempts >= self.cfg.max_attempts:
                    self.sched.close(job_id, trial_id)
                    failed.setdefault(job_id, []).append((trial_id, None, (
                        f"lost {self.cfg.max_attempts} leases (dead or frozen workers)"), None))
            self._finish_stored()
            retry, self._retry = self._retry, set()
            failed.update({j: [] for j in retry if j in self.active and j not in failed})
            if failed or self.sched.unrecorded_for(time.monotonic()) >= self.cfg.record_leases_s:
                self._commit(failed)
            else:
                self._flush()

    def _finish_stored(self) -> None:
        """End as done every job whose learner is done and whose primitives are all stored
        (as failed, with its reason, when the learner says it failed)."""
        with self.lock:
            self._finish_due = False
            for job in [j for j in self.active.values() if j.finishing]:
                if self.db.outbox_count(job.row_id) == 0:
                    failure = (job.learner.failure if isinstance(job.learner, FailingLearner)
                               else None)
                    self._end(job, JobState.FAILED if failure else JobState.DONE,
                              failure or "done")
            self._flush()

    def _finish_soon(self) -> None:
        """Primitives were stored: have the driver thread finish the jobs they completed."""
        with self._cond:
            self._finish_due = True
            self._cond.notify()
