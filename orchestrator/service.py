"""The orchestrator service: job submission, learners driven by trial results, leases to workers.

Zenoh wiring: one queryable on `jobs/**` (submit, list, status, cancel), the `trials/lease`
queryable workers pull from, a subscriber on trial results, and a liveliness subscriber on the
workers' tokens. Every change of a job is one SQLite transaction (orchestrator.jobdb).
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from bus import DexlabError, payload_of, reply, request, serve
from orchestrator.jobdb import JobDB, JobRow
from orchestrator.learners import LEARNERS, Learner, PartedLearner
from orchestrator.scheduler import Scheduler
from schemas.codec import WireError, decode, encode
from schemas.errors import Error, ErrorCode
from schemas.jobs import (
    JOB_SPEC,
    CancelReply,
    JobEvent,
    JobsList,
    JobSpec,
    JobsQuery,
    JobState,
    JobStatus,
    Progress,
    SubmitReply,
)
from schemas.keys import Keys
from schemas.store import GetQuery, Primitive, Provenance, PutReply
from schemas.trials import (
    TRIAL_REQUEST,
    Lease,
    LeaseReply,
    LeaseRequest,
    TrialOutcome,
    TrialRequest,
)

log = logging.getLogger(__name__)


@dataclass
class OrchestratorConfig:
    """Limits and timings of the orchestrator; defaults suit one machine."""

    data_dir: Path
    keys: Keys = field(default_factory=Keys)
    worker_grace_s: float = 1.5
    max_attempts: int = 5
    max_active_jobs: int = 1000
    max_queued_trials: int = 200_000
    max_waiting_leases: int = 4096
    store_timeout_s: float = 5.0
    tick_s: float = 0.05


@dataclass
class _Active:
    """A running job in memory: its learner and its open trials."""

    row_id: str
    spec: Any
    learner: Learner
    requests: dict[str, TrialRequest] = field(default_factory=dict)
    attempts: dict[str, int] = field(default_factory=dict)
    revoked: set[str] = field(default_factory=set)  # trials whose last lease expired or died
    seq: int = 0
    event_seq: int = 0
    trials_done: int = 0
    trials_failed: int = 0
    consecutive_failures: int = 0
    finishing: bool = False
    parts_synced: bool = False  # the stored checkpoint parts match the learner's last write


class Orchestrator:
    """Owns jobs and leases; every callback takes one lock, so learners see one thread."""

    def __init__(self, session: zenoh.Session, config: OrchestratorConfig) -> None:
        self.session = session
        self.cfg = config
        self.keys = config.keys
        self.db = JobDB(config.data_dir / "orchestrator.sqlite")
        self.sched = Scheduler()
        self.active: dict[str, _Active] = {}
        self.lock = threading.RLock()
        self._alive: set[str] = set()
        self._dead_since: dict[str, float] = {}
        self._outgoing: list[tuple[str, bytes]] = []
        self._waiting: list[tuple[zenoh.Query, LeaseRequest, float]] = []
        self._stop = threading.Event()
        self._decls: list[Any] = []
        self._thread = threading.Thread(target=self._loop, name="orchestrator-loop", daemon=True)
        self._store_backoff_until = 0.0

    # lifecycle --------------------------------------------------------------------------
    def start(self) -> Orchestrator:
        """Resume unfinished jobs from their checkpoints, then start serving."""
        with self.lock:
            for row in self.db.jobs(states=(JobState.QUEUED, JobState.RUNNING), limit=10**9):
                self._resume(row)
        k = self.keys
        self._decls = [
            self.session.liveliness().declare_token(
                self.keys.service("orchestrator", uuid.uuid4().hex[:8])),
            serve(self.session, f"{k.prefix}/jobs/**", self._on_jobs_query),
            serve(self.session, k.lease, self._on_lease),
            self.session.declare_subscriber(k.all_trial_results, self._on_result),
            self.session.liveliness().declare_subscriber(k.all_workers, self._on_liveliness,
                                                         history=True),
        ]
        self._thread.start()
        log.info("orchestrator serving under %s with %d resumed jobs", k.prefix, len(self.active))
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        with self.lock:
            for query, _req, _until in self._waiting:
                reply(query, LeaseReply(retry_after_s=1.0))
            self._waiting = []
        for d in self._decls:
            try:
                d.undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        with self.lock:
            self.db.close()

    def _resume(self, row: JobRow) -> None:
        try:
            spec = JOB_SPEC.validate_python(row.spec)
            learner = LEARNERS[row.kind].from_state(spec, self.db.checkpoint(row))
        except Exception as exc:
            with self.db.transaction() as c:
                self.db.update_job(c, row.id, state=JobState.FAILED,
                                   error=f"could not resume from checkpoint: {exc}")
            return
        job = _Active(row.id, spec, learner, trials_done=row.trials_done,
                      trials_failed=row.trials_failed,
                      consecutive_failures=row.consecutive_failures, event_seq=row.event_seq)
        job.seq = self.db.trial_count(row.id)
        for t in self.db.trials(row.id, state="pending"):
            job.requests[t.trial_id] = TRIAL_REQUEST.validate_json(t.request)
            job.attempts[t.trial_id] = t.attempts
            self.sched.add(row.id, t.trial_id, t.kind)
        self.active[row.id] = job
        job.finishing = learner.done
        with self.db.transaction() as c:
            self._pump(c, job)
        self._flush_outgoing()

    # jobs/** ----------------------------------------------------------------------------
    def _on_jobs_query(self, query: zenoh.Query) -> Any:
        parts = str(query.key_expr)[len(self.keys.prefix) + 1:].split("/")
        if parts == ["jobs", "submit"]:
            return self._submit(payload_of(query))
        if parts == ["jobs", "list"]:
            q = decode(JobsQuery, payload_of(query) or b"{}")
            rows = self.db.jobs(state=q.state, limit=q.limit)
            return JobsList(jobs=[self._status(r, with_result=False) for r in rows])
        if len(parts) == 2:
            return self._status(self._row(parts[1]))
        if len(parts) == 3 and parts[2] == "cancel":
            return self._cancel(parts[1])
        raise DexlabError(Error(code=ErrorCode.NOT_FOUND,
                                message=f"no such job API: {query.key_expr}"))

    def _row(self, job_id: str) -> JobRow:
        row = self.db.job(job_id)
        if row is None:
            raise DexlabError(Error(code=ErrorCode.NOT_FOUND, message=f"no job {job_id!r}",
                                    field="job_id"))
        return row

    def _submit(self, payload: bytes | None) -> SubmitReply:
        spec: JobSpec = decode(JOB_SPEC, payload)
        cls = LEARNERS.get(spec.kind)
        if cls is None:
            raise DexlabError(Error(code=ErrorCode.INVALID, field="kind",
                                    message=f"no learner for job kind {spec.kind!r} here"))
        with self.lock:
            if len(self.active) >= self.cfg.max_active_jobs:
                raise DexlabError(Error(code=ErrorCode.LIMIT, message=(
                    f"{len(self.active)} jobs are active, the limit is "
                    f"{self.cfg.max_active_jobs}: wait for some to finish or cancel them")))
            if self.sched.queued_total() >= self.cfg.max_queued_trials:
                raise DexlabError(Error(code=ErrorCode.LIMIT, message=(
                    f"{self.sched.queued_total()} trials are queued, the limit is "
                    f"{self.cfg.max_queued_trials}: add workers or wait")))
        primitives = {pid: self._fetch_primitive(pid) for pid in cls.required_primitives(spec)}
        try:
            learner = cls.create(spec, primitives)
        except (ValueError, KeyError) as exc:
            raise DexlabError(Error(code=ErrorCode.INVALID,
                                    message=f"cannot start job: {exc}")) from None
        job_id = "j-" + uuid.uuid4().hex[:12]
        with self.lock:
            job = _Active(job_id, spec, learner)
            self.active[job_id] = job
            with self.db.transaction() as c:
                self.db.insert_job(c, job_id, spec.kind, spec.name, spec.model_dump(mode="json"),
                                   JobState.RUNNING)
                self._event(job, "submitted", JobState.RUNNING, message=spec.kind)
                self._pump(c, job)
            self._flush_outgoing()
        return SubmitReply(job_id=job_id)

    def _fetch_primitive(self, primitive_id: str) -> Primitive:
        try:
            return request(self.session, self.keys.store("get"), GetQuery(id=primitive_id),
                           Primitive, timeout=self.cfg.store_timeout_s)
        except DexlabError as exc:
            raise DexlabError(Error(code=exc.code, field="primitive",
                                    message=f"needed primitive {primitive_id!r}: {exc}")) from None

    def _status(self, row: JobRow, with_result: bool = True) -> JobStatus:
        with self.lock:
            job = self.active.get(row.id)
            pending = (self.sched.pending(row.id) + self.sched.leased(row.id)) if job else 0
            live = self.db.job(row.id) if job else row
        assert live is not None
        return JobStatus(job_id=live.id, kind=live.kind, name=live.name, state=live.state,
                         progress=Progress(**live.progress), trials_done=live.trials_done,
                         trials_failed=live.trials_failed, trials_pending=pending,
                         error=live.error, result=live.result if with_result else None,
                         created_at=live.created_at,
                         updated_at=live.updated_at)

    def _cancel(self, job_id: str) -> CancelReply:
        with self.lock:
            row = self._row(job_id)
            job = self.active.get(job_id)
            if job is None:
                return CancelReply(job_id=job_id, state=row.state)
            self._end(job, JobState.CANCELLED, "cancelled by request")
            self._flush_outgoing()
        return CancelReply(job_id=job_id, state=JobState.CANCELLED)

    # trials/lease -----------------------------------------------------------------------
    def _on_lease(self, query: zenoh.Query) -> LeaseReply | None:
        req = decode(LeaseRequest, payload_of(query))
        with self.lock:
            lease = self._try_lease(req)
            if lease is not None:
                return LeaseReply(lease=lease)
            if req.wait_s > 0 and len(self._waiting) < self.cfg.max_waiting_leases:
                self._waiting.append((query, req, time.time() + req.wait_s))
                return None  # long-poll: answered by _serve_waiting when work appears
            return LeaseReply(retry_after_s=0.2)

    def _try_lease(self, req: LeaseRequest) -> Lease | None:
        """Lease the next fair trial of `req.kinds` to its worker, persisting the attempt."""
        def lease_s(job_id: str) -> float:
            return self.active[job_id].spec.lease_s

        def attempts(key: tuple[str, str]) -> int:
            return self.active[key[0]].attempts.get(key[1], 0)

        key = self.sched.lease(req.worker_id, set(req.kinds), time.time(), lease_s, attempts)
        if key is None:
            return None
        job = self.active[key[0]]
        info = self.sched.holder(key)
        assert info is not None
        job.attempts[key[1]] = info.attempt
        job.revoked.discard(key[1])
        with self.db.transaction() as c:
            self.db.set_trial(c, key[0], key[1], attempts=info.attempt, worker_id=req.worker_id)
        return Lease(job_id=key[0], trial_id=key[1], attempt=info.attempt,
                     deadline=info.deadline, request=job.requests[key[1]])

    def _serve_waiting(self, now: float | None = None) -> None:
        """Answer parked lease queries: with work if there is some, or 'none' once they expire."""
        keep = []
        for query, req, until in self._waiting:
            lease = self._try_lease(req)
            if lease is not None:
                reply(query, LeaseReply(lease=lease))
            elif now is not None and now >= until:
                reply(query, LeaseReply(retry_after_s=0.0))
            else:
                keep.append((query, req, until))
        self._waiting = keep

    # trials/*/*/result ------------------------------------------------------------------
    def _on_result(self, sample: zenoh.Sample) -> None:
        try:
            outcome = decode(TrialOutcome, sample.payload.to_bytes())
        except WireError as exc:
            log.warning("dropped a malformed trial result on %s: %s", sample.key_expr, exc)
            return
        with self.lock:
            job = self.active.get(outcome.job_id)
            key = (outcome.job_id, outcome.trial_id)
            if job is None or outcome.trial_id not in job.requests:
                return  # unknown, finished or duplicate: counted once already
            holder = self.sched.holder(key)
            current = job.attempts.get(outcome.trial_id, 0)
            if holder is not None and (holder.worker_id != outcome.worker_id
                                       or holder.attempt != outcome.attempt):
                return  # a revoked lease's late result
            if holder is None and (outcome.attempt != current
                                   or outcome.trial_id in job.revoked):
                return
            if (outcome.result is not None
                    and outcome.result.kind != job.requests[outcome.trial_id].kind):
                outcome = outcome.model_copy(update={
                    "result": None, "error": "result kind does not match the request"})
            self.sched.complete(key)
            self._conclude(job, outcome.trial_id, outcome.result, outcome.error,
                           outcome.worker_id)
            self._flush_outgoing()

    def _conclude(self, job: _Active, trial_id: str, result: Any, error: str | None,
                  worker_id: str | None) -> None:
        """Count one trial's outcome: tell the learner, checkpoint, ask more, all atomically."""
        del job.requests[trial_id]
        job.attempts.pop(trial_id, None)
        job.revoked.discard(trial_id)
        failed = result is None
        with self.db.transaction() as c:
            self.db.set_trial(c, job.row_id, trial_id, state="failed" if failed else "done",
                              worker_id=worker_id, error=error)
            if failed:
                job.trials_failed += 1
                job.consecutive_failures += 1
            else:
                job.trials_done += 1
                job.consecutive_failures = 0
            try:
                job.learner.tell(trial_id, result, error)
            except Exception as exc:
                log.error("learner of %s failed: %s", job.row_id, traceback.format_exc())
                self._end(job, JobState.FAILED, f"learner error: {type(exc).__name__}: {exc}", c)
                return
            if job.consecutive_failures >= job.spec.max_consecutive_failures:
                self._end(job, JobState.FAILED, (f"{job.consecutive_failures} trials failed in a "
                                                 f"row; the last one: {error}"), c)
                return
            self._pump(c, job)

    def _pump(self, c: Any, job: _Active) -> None:
        """Ask the learner for trials, store its primitives, checkpoint; inside a transaction."""
        try:
            asks = job.learner.ask()
            primitives = job.learner.take_primitives()
            progress = job.learner.progress()
            done = job.learner.done
        except Exception as exc:
            log.error("learner of %s failed: %s", job.row_id, traceback.format_exc())
            self._end(job, JobState.FAILED, f"learner error: {type(exc).__name__}: {exc}", c)
            return
        budget = job.spec.trial_step_budget
        for ask in asks:
            job.seq += 1
            req = ask.request
            if req.step_budget > budget:  # the job's budget caps every trial it asks for
                req = req.model_copy(update={"step_budget": budget})
            body = req.model_dump_json()
            self.db.insert_trial(c, job.row_id, ask.key, req.kind, body, job.seq)
            job.requests[ask.key] = req
            self.sched.add(job.row_id, ask.key, req.kind)
            self._outgoing.append((self.keys.trial_request(job.row_id, ask.key), body.encode()))
        for prim in primitives:
            record = Primitive(
                id=f"{job.row_id}.{prim.key}", table=prim.table, quality=prim.quality,
                provenance=Provenance(job_id=job.row_id, job_kind=job.spec.kind,
                                      settings=job.spec.model_dump(mode="json"),
                                      created_at=time.time()),
                data=prim.data)
            self.db.add_outbox(c, record.id, job.row_id, record.model_dump_json())
            self._event(job, "primitive", JobState.RUNNING, progress,
                        message=record.id, data={"primitive_id": record.id})
        stalled = not done and not asks and not job.requests
        self._event(job, "progress", JobState.RUNNING, progress)
        fields: dict[str, Any] = dict(checkpoint=self._checkpoint(c, job),
                                      progress=progress.model_dump(),
                                      trials_done=job.trials_done, trials_failed=job.trials_failed,
                                      consecutive_failures=job.consecutive_failures,
                                      event_seq=job.event_seq)
        if done and not job.finishing:
            job.finishing = True
            fields["result"] = job.learner.result()
        self.db.update_job(c, job.row_id, **fields)
        if stalled:
            self._end(job, JobState.FAILED, "the learner asked for no trial and waits for none", c)

    def _checkpoint(self, c: Any, job: _Active) -> dict[str, Any]:
        """The learner's state for its job row. A parted learner's changed parts go to rows of
        their own (all of them after a write that did not commit), and the row gets the rest."""
        learner = job.learner
        if not isinstance(learner, PartedLearner):
            return learner.state()
        head, parts = learner.checkpoint(full=not job.parts_synced)
        job.parts_synced = False
        self.db.put_parts(c, job.row_id, parts)
        self.db.after_commit(lambda: setattr(job, "parts_synced", True))
        return head

    def _end(self, job: _Active, state: JobState, message: str, c: Any = None) -> None:
        """Finish a job (done, failed or cancelled): persist, announce, drop its leases."""
        self.sched.remove_job(job.row_id)
        self.active.pop(job.row_id, None)
        fields: dict[str, Any] = {"state": state, "event_seq": job.event_seq + 1,
                                  "trials_done": job.trials_done,
                                  "trials_failed": job.trials_failed}
        if state != JobState.DONE:
            fields["error"] = message
        if c is None:
            with self.db.transaction() as c2:
                self.db.update_job(c2, job.row_id, **fields)
        else:
            self.db.update_job(c, job.row_id, **fields)
        kind = {JobState.DONE: "done", JobState.FAILED: "failed"}.get(state, "cancelled")
        self._event(job, kind, state, job.learner.progress() if state == JobState.DONE else None,
                    message=message)

    def _event(self, job: _Active, kind: str, state: JobState, progress: Progress | None = None,
               message: str = "", data: dict[str, Any] | None = None) -> None:
        job.event_seq += 1
        event = JobEvent(job_id=job.row_id, seq=job.event_seq, type=kind, state=state,
                         progress=progress or Progress(), message=message, time=time.time(),
                         data=data)
        self._outgoing.append((self.keys.job_events(job.row_id), encode(event)))

    def _flush_outgoing(self) -> None:
        """Publish what the last change produced, and hand new trials to parked workers."""
        if self._waiting:
            self._serve_waiting()
        out, self._outgoing = self._outgoing, []
        for key, body in out:
            self.session.put(key, body)

    # worker liveliness ------------------------------------------------------------------
    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        worker_id = Keys.last(str(sample.key_expr))
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(worker_id)
                self._dead_since.pop(worker_id, None)
            else:
                self._alive.discard(worker_id)
                self._dead_since[worker_id] = time.time()

    # background loop --------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.wait(self.cfg.tick_s):
            try:
                self._tick()
            except Exception:
                log.error("orchestrator tick failed: %s", traceback.format_exc())

    def _tick(self) -> None:
        now = time.time()
        with self.lock:
            lost = self.sched.expire(now)
            for worker_id, since in list(self._dead_since.items()):
                if now - since >= self.cfg.worker_grace_s:
                    del self._dead_since[worker_id]
                    lost += self.sched.release_worker(worker_id)
            for job_id, trial_id in lost:
                job = self.active.get(job_id)
                if job:
                    job.revoked.add(trial_id)
                if job and job.attempts.get(trial_id, 0) >= self.cfg.max_attempts:
                    self.sched.complete((job_id, trial_id))
                    self._conclude(job, trial_id, None,
                                   f"lost {self.cfg.max_attempts} leases (dead or frozen workers)",
                                   None)
            self._flush_outgoing()
            if self._waiting:
                self._serve_waiting(now)
        if now >= self._store_backoff_until:
            self._flush_store()
        with self.lock:
            for job in [j for j in self.active.values() if j.finishing]:
                if self.db.outbox_count(job.row_id) == 0:
                    self._end(job, JobState.DONE, "done")
            self._flush_outgoing()

    def _flush_store(self) -> None:
        """Write learned primitives to the store; keep them in the outbox until acknowledged."""
        for primitive_id, _job_id, payload in self.db.outbox():
            try:
                request(self.session, self.keys.store("put"),
                        Primitive.model_validate_json(payload), PutReply,
                        timeout=self.cfg.store_timeout_s)
            except DexlabError as exc:
                log.warning("store put of %s failed (%s); will retry", primitive_id, exc)
                self._store_backoff_until = time.time() + 1.0
                return
            self.db.remove_outbox(primitive_id)


def main(connect: list[str], data_dir: Path, prefix: str, config_file: Path | None = None) -> None:
    """Run the orchestrator until SIGINT/SIGTERM."""
    from bus import open_service_session, wait_for_signal

    session = open_service_session(connect, config_file)
    orch = Orchestrator(session, OrchestratorConfig(data_dir=data_dir, keys=Keys(prefix))).start()
    try:
        wait_for_signal()
    finally:
        orch.stop()
        session.close()
