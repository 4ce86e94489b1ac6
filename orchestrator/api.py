"""The `jobs/**` queryable: submit, list, status and cancel, answered by the owning shard.

One queryable on `jobs/**` (a `jobs/*` one would also match `jobs/submit` and `jobs/list`).
With several shards every shard sees every query: a submit is taken by the shard its `route`
parameter hashes to, `jobs/{id}` and its cancel by the shard the id hashes to (the others stay
silent), and `jobs/list` by every shard (the client merges the lists).
"""

from __future__ import annotations

from typing import Any

import zenoh

from bus import DexlabError, payload_of, request
from bus.shards import Shard
from orchestrator.driver import JobDriver
from orchestrator.jobdb import JobRow
from orchestrator.learners import LEARNERS
from orchestrator.learners.base import TableLearner
from schemas.codec import decode
from schemas.errors import Error, ErrorCode
from schemas.jobs import (
    JOB_SPEC,
    CancelReply,
    JobsList,
    JobSpec,
    JobsQuery,
    JobStatus,
    Progress,
    SubmitReply,
)
from schemas.keys import Keys
from schemas.store import GetQuery, ListQuery, Primitive, PrimitiveList


class JobsApi:
    """Answers the job API from the driver's database and active jobs."""

    def __init__(self, session: zenoh.Session, keys: Keys, driver: JobDriver, shard: Shard,
                 store_timeout_s: float) -> None:
        self.session = session
        self.keys = keys
        self.driver = driver
        self.shard = shard
        self.store_timeout_s = store_timeout_s

    def on_query(self, query: zenoh.Query) -> Any:
        parts = str(query.key_expr)[len(self.keys.prefix) + 1:].split("/")
        if parts == ["jobs", "submit"]:
            if not self.shard.takes_submit(query.parameters.get("route")):
                return None
            return self._submit(payload_of(query))
        if parts == ["jobs", "list"]:
            q = decode(JobsQuery, payload_of(query) or b"{}")
            rows = self.driver.db.jobs(state=q.state, limit=q.limit)
            return JobsList(jobs=[self._status(r, with_result=False) for r in rows])
        if len(parts) in (2, 3) and not self.shard.owns(parts[1]):
            return None
        if len(parts) == 2:
            return self._status(self._row(parts[1]))
        if len(parts) == 3 and parts[2] == "cancel":
            return self._cancel(parts[1])
        raise DexlabError(Error(code=ErrorCode.NOT_FOUND,
                                message=f"no such job API: {query.key_expr}"))

    def _row(self, job_id: str) -> JobRow:
        row = self.driver.db.job(job_id)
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
        primitives = {pid: self._fetch_primitive(pid) for pid in cls.required_primitives(spec)}
        if isinstance(cls, TableLearner):
            for kind, table in cls.required_tables(spec):
                primitives.update((p.id, p) for p in self._fetch_table(kind, table))
        try:
            learner = cls.create(spec, primitives)
        except (ValueError, KeyError) as exc:
            raise DexlabError(Error(code=ErrorCode.INVALID,
                                    message=f"cannot start job: {exc}")) from None
        job_id = self.shard.new_job_id()
        self.driver.submit(job_id, spec, learner)
        return SubmitReply(job_id=job_id)

    def _fetch_primitive(self, primitive_id: str) -> Primitive:
        try:
            return request(self.session, self.keys.store("get"), GetQuery(id=primitive_id),
                           Primitive, timeout=self.store_timeout_s)
        except DexlabError as exc:
            raise DexlabError(Error(code=exc.code, field="primitive",
                                    message=f"needed primitive {primitive_id!r}: {exc}")) from None

    def _fetch_table(self, kind: str, table: str) -> list[Primitive]:
        """Every `kind` primitive of `table`; not_found naming `table` when there is none."""
        try:
            found = request(self.session, self.keys.store("list"),
                            ListQuery(kind=kind, table=table, limit=100_000), PrimitiveList,
                            timeout=self.store_timeout_s).primitives
        except DexlabError as exc:
            raise DexlabError(Error(code=exc.code, field="table",
                                    message=f"needed table {table!r}: {exc}")) from None
        if not found:
            raise DexlabError(Error(code=ErrorCode.NOT_FOUND, field="table",
                                    message=f"table {table!r} holds no {kind!r} primitives"))
        return found

    def _status(self, row: JobRow, with_result: bool = True) -> JobStatus:
        active = row.id in self.driver.active
        live = self.driver.db.job(row.id) if active else row
        assert live is not None
        return JobStatus(job_id=live.id, kind=live.kind, name=live.name, state=live.state,
                         progress=Progress(**live.progress), trials_done=live.trials_done,
                         trials_failed=live.trials_failed,
                         trials_pending=self.driver.sched.open_trials(row.id) if active else 0,
                         error=live.error, result=live.result if with_result else None,
                         spec=live.spec if with_result else None,
                         created_at=live.created_at, updated_at=live.updated_at)

    def _cancel(self, job_id: str) -> CancelReply:
        row = self._row(job_id)
        if self.driver.cancel(job_id):
            return CancelReply(job_id=job_id, state="cancelled")
        return CancelReply(job_id=job_id, state=row.state)

