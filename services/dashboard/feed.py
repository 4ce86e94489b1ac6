"""The dashboard's side of the bus: what it subscribes to and asks, fed into a `Board`.

Zenoh's callbacks only decode and hand the board what they got (events of jobs it knows,
outcome counts per worker, liveliness); everything that queries (`jobs/list`, `jobs/{id}` for
a job first heard of in an event or just finished, `store/list`) runs on one refresher thread,
as does listing each job's MCAP files: those in its own data directory, and those every
recorder shard holds elsewhere (`records/list`; their bytes come by `read_record`). An event
of a job id the orchestrator has not confirmed changes nothing. The dashboard's only write is
`cancel`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path
from typing import Any

import zenoh

from bus import BusTimeout, DexlabError, request, request_all, undeclare_all
from bus.throttle import Throttle
from schemas.codec import WireError, decode
from schemas.errors import Error, ErrorCode
from schemas.jobs import CancelReply, JobEvent, JobsList, JobsQuery, JobStatus
from schemas.keys import Keys
from schemas.records import (
    CHUNK_BYTES,
    MAX_LISTED_JOBS,
    RecordChunk,
    RecordRead,
    RecordsList,
    RecordsQuery,
)
from schemas.store import ListQuery, PrimitiveList
from schemas.trials import TrialOutcomes
from services.dashboard.board import Board, primitive_row
from services.segments import segments

log = logging.getLogger(__name__)

MAX_VERIFYING = 256
"""Unconfirmed job ids waiting to be asked about; events of further new ids are dropped."""
STORE_GAP_S = 1.0
"""The store is listed at most this often when jobs say they stored primitives (an es_table
stores one per entry), besides every `store_every_s` for what was written otherwise."""


class Feed:
    """Keeps a `Board` up to date from one zenoh session until `stop`."""

    def __init__(self, session: zenoh.Session, keys: Keys, board: Board,
                 records: Path | None = None, timeout_s: float = 5.0,
                 list_every_s: float = 2.0, store_every_s: float = 5.0,
                 records_every_s: float = 2.0, jobs_limit: int = 200,
                 primitives_limit: int = 2000, chunk_bytes: int = CHUNK_BYTES) -> None:
        self.session, self.keys, self.board, self.records = session, keys, board, records
        self.chunk_bytes = min(chunk_bytes, CHUNK_BYTES)
        """The most bytes asked of a recorder at once when serving its file."""
        self.warn = Throttle(log)
        """What it logs per sample or refresh, once per key and interval with a count."""
        self.timeout_s = timeout_s
        self.list_every_s, self.store_every_s = list_every_s, store_every_s
        self.records_every_s = records_every_s
        self.jobs_limit, self.primitives_limit = jobs_limit, primitives_limit
        self._verify: set[str] = set()
        self._verify_lock = threading.Lock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dashboard-feed", daemon=True)
        self._decls: list[Any] = []
        self._recent_final: dict[str, float] = {}
        """Finished jobs whose records are read once more `records_every_s` later (the
        recorder finishes a file a moment after the job's last event)."""

    def start(self) -> Feed:
        k, live = self.keys, self.session.liveliness()
        self._decls = [
            self.session.declare_subscriber(k.all_job_events, self._guard(self._on_event)),
            self.session.declare_subscriber(k.all_trial_results, self._guard(self._on_results)),
            live.declare_subscriber(k.all_workers, self._guard(self._on_worker), history=True),
            live.declare_subscriber(f"{k.prefix}/services/*/*", self._guard(self._on_service),
                                    history=True),
        ]
        self._thread.start()
        return self

    def stop(self) -> None:
        undeclare_all(self._decls)
        self._stopping.set()
        self._wake.set()
        self._thread.join(timeout=10)
        self.warn.flush()

    def cancel(self, job_id: str) -> CancelReply:
        """Cancel a job (the one thing the dashboard may change); a server `Error` is raised."""
        return request(self.session, self.keys.job_cancel(job_id), None, CancelReply,
                       self.timeout_s)

    def status(self, job_id: str) -> JobStatus:
        """A job's whole status, its result included."""
        return request(self.session, self.keys.job(job_id), None, JobStatus, self.timeout_s)

    def read_record(self, recorder: str, job_id: str, name: str, offset: int,
                    length: int) -> RecordChunk:
        """Up to `length` bytes (at most `chunk_bytes`) of a recording file another recorder
        holds, from `offset`; its `Error` (or an answer to another question) is raised."""
        ask = RecordRead(job_id=job_id, file=name, offset=offset,
                         length=max(1, min(length, self.chunk_bytes)))
        chunk = request(self.session, self.keys.records_read(recorder), ask, RecordChunk,
                        self.timeout_s)
        if (chunk.job_id, chunk.file, chunk.offset) != (job_id, name, offset) or len(
                chunk.data) > ask.length:
            raise DexlabError(Error(code=ErrorCode.INTERNAL, field="file", message=(
                f"recorder {recorder} answered another part than {name!r} at {offset}")))
        return chunk

    # zenoh's threads ------------------------------------------------------------------------
    def _guard(self, fn: Callable[[zenoh.Sample], None]) -> Callable[[zenoh.Sample], None]:
        """A callback that drops what it cannot decode and what was put on a wildcard key:
        nothing received stops the feed."""
        def on_sample(sample: zenoh.Sample) -> None:
            if not Keys.is_concrete(str(sample.key_expr)):
                return
            try:
                fn(sample)
            except WireError as exc:
                log.debug("dropped a malformed sample on %s: %s", sample.key_expr, exc)
            except Exception:
                self.warn.warn(f"could not take samples ({fn.__name__})",
                               f"; the last on {str(sample.key_expr)[:200]}", exc_info=True)
        return on_sample

    def _on_event(self, sample: zenoh.Sample) -> None:
        event = decode(JobEvent, sample.payload.to_bytes())
        if event.job_id != Keys.last(str(sample.key_expr), 2):
            return  # published on another job's key
        if not self.board.on_event(event):
            with self._verify_lock:
                if len(self._verify) < MAX_VERIFYING:
                    self._verify.add(event.job_id)
        if event.state.final or event.job_id in self._verify:
            self._wake.set()

    def _on_results(self, sample: zenoh.Sample) -> None:
        batch = decode(TrialOutcomes, sample.payload.to_bytes())
        counts: dict[str, int] = {}
        for o in batch.outcomes:
            counts[o.worker_id] = counts.get(o.worker_id, 0) + 1
        now = time.time()
        for worker_id, n in counts.items():
            self.board.on_results(worker_id, n, now)

    def _on_worker(self, sample: zenoh.Sample) -> None:
        self.board.on_worker(Keys.last(str(sample.key_expr)),
                             sample.kind == zenoh.SampleKind.PUT)

    def _on_service(self, sample: zenoh.Sample) -> None:
        name = Keys.last(str(sample.key_expr), 2)
        self.board.on_service(f"{name}/{Keys.last(str(sample.key_expr))}",
                              sample.kind == zenoh.SampleKind.PUT)

    # the refresher thread -------------------------------------------------------------------
    def _run(self) -> None:
        """Ask what the subscriptions cannot tell, each on its own period; a failure is logged
        and tried again on the next period."""
        due = {"list": 0.0, "store": 0.0, "records": 0.0}
        store_wanted, store_read = False, 0.0
        while not self._stopping.is_set():
            now = time.monotonic()
            self._step("verify", self._verify_new)
            self._step("results", self._read_results)
            if now >= due["list"]:
                self._step("list", self._list_jobs)
                due["list"] = now + self.list_every_s
            store_wanted |= self.board.wants_primitives()
            if now >= due["store"] or (store_wanted and now >= store_read + STORE_GAP_S):
                self._step("store", self._list_primitives)
                due["store"], store_read, store_wanted = now + self.store_every_s, now, False
            if now >= due["records"]:
                self._step("records", self._read_records)
                due["records"] = now + self.records_every_s
            self._wake.wait(0.25)
            self._wake.clear()

    def _step(self, what: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except BusTimeout as exc:
            log.debug("dashboard %s: %s", what, exc)
        except Exception:
            self.warn.warn(f"dashboard {what} failed", exc_info=True)

    def _verify_new(self) -> None:
        with self._verify_lock:
            ids, self._verify = list(self._verify), set()
        for job_id in ids:
            try:
                self.board.set_job(self.status(job_id))
            except DexlabError as exc:
                if exc.code not in (ErrorCode.NOT_FOUND, ErrorCode.INVALID):
                    raise

    def _read_results(self, per_round: int = 5) -> None:
        """The results (so the final curves) of finished jobs not read yet, a few a round."""
        for job_id in self.board.needs_result()[:per_round]:
            self.board.set_job(self.status(job_id))
            self.board.result_read(job_id)
            self._recent_final[job_id] = time.monotonic()

    def _list_jobs(self) -> None:
        lists = request_all(self.session, self.keys.jobs_list, JobsQuery(limit=self.jobs_limit),
                            JobsList, self.timeout_s)
        for lst in lists:
            for status in lst.jobs:
                self.board.set_job(status)

    def _list_primitives(self) -> None:
        prims = request(self.session, self.keys.store("list"),
                        ListQuery(limit=self.primitives_limit), PrimitiveList,
                        self.timeout_s).primitives
        self.board.set_primitives([primitive_row(p) for p in prims])

    def _read_records(self) -> None:
        """Each unfinished (or just finished) job's MCAP segment files: those in the data
        directory (as the recorder names them, `services.segments`), then those that
        recorders elsewhere hold (named once: a local file is served from disk)."""
        now = time.monotonic()
        wanted = set(self.board.job_ids(unfinished=True))
        for job_id, when in list(self._recent_final.items()):
            wanted.add(job_id)
            if now - when > 3 * self.records_every_s:
                del self._recent_final[job_id]
        held = self._list_recorders(sorted(wanted))
        for job_id in wanted:
            files = []
            for path in segments(job_id, self.records) if self.records is not None else []:
                with suppress(OSError):  # a file removed meanwhile
                    files.append({"name": path.name, "bytes": path.stat().st_size})
            names = {f["name"] for f in files}
            for f in held.get(job_id, []):
                if f["name"] not in names:
                    names.add(f["name"])
                    files.append(f)
            if files:
                self.board.set_records(job_id, files)

    def _list_recorders(self, job_ids: list[str]) -> dict[str, list[dict[str, Any]]]:
        """The segment files every recorder holds of these jobs, with the recorder to read
        each from; none when no recorder answers."""
        held: dict[str, list[dict[str, Any]]] = {}
        for i in range(0, len(job_ids), MAX_LISTED_JOBS):
            try:
                lists = request_all(self.session, self.keys.records_list,
                                    RecordsQuery(job_ids=job_ids[i:i + MAX_LISTED_JOBS]),
                                    RecordsList, self.timeout_s)
            except BusTimeout as exc:
                log.debug("dashboard records: %s", exc)
                return held
            for lst in lists:
                for f in lst.files:
                    held.setdefault(f.job_id, []).append(
                        {"name": f.name, "bytes": f.bytes, "recorder": lst.recorder})
        return held
