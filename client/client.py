"""The Python client: submit jobs, watch and cancel them, query the primitive store.

    with Client(connect="tcp/127.0.0.1:7447") as dx:
        job = dx.submit(EsPrimitiveJob(goal=EsGoal(pose=(25, 0, 0, 0, 0, 0))))
        status = job.wait(progress=True)
        table = dx.store.list(kind="es")
"""

from __future__ import annotations

import queue
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import zenoh
from pydantic import BaseModel
from tqdm import tqdm

from bus import BusTimeout, DexlabError, open_session, request, request_all
from schemas.codec import WireError, decode, encode
from schemas.errors import Error, ErrorCode
from schemas.es import EsApplyJob, EsGoal, EsScene, HandSpec, ObjectSpec
from schemas.es_lookup import EsApplyResult
from schemas.jobs import (
    JOB_SPEC,
    CancelReply,
    JobEvent,
    JobsList,
    JobSpec,
    JobsQuery,
    JobState,
    JobStatus,
    SubmitReply,
)
from schemas.keys import DEFAULT_ENDPOINT, DEFAULT_PREFIX, Keys
from schemas.store import (
    LOOKUP_ANSWER,
    LOOKUP_QUERY,
    DeleteQuery,
    DeleteReply,
    GetQuery,
    ListQuery,
    LookupAnswer,
    LookupManyReply,
    LookupQuery,
    Primitive,
    PrimitiveList,
    PutManyQuery,
    PutManyReply,
)


class DexlabUnreachable(BusTimeout):
    """No session could open: no router answers at the endpoints (or it refused this one)."""

    def __init__(self, connect: str | list[str], reason: str,
                 config_file: Path | None = None) -> None:
        where = ", ".join([connect] if isinstance(connect, str) else connect)
        reason = reason.split("  at ")[0].strip()  # zenoh appends its Rust source location
        hint = "start one with `dexlab up` or pass --connect"
        if config_file is not None:
            hint += f", and check the credentials and CA in {config_file}"
        detail = "" if reason.startswith("Unable to connect") else f"; zenoh says: {reason}"
        super().__init__(Error(code=ErrorCode.UNAVAILABLE,
                               message=f"no Dexlab router at {where} ({hint}){detail}"))
        self.reason = reason


class JobHandle:
    """A submitted job: status, events, wait, cancel."""

    def __init__(self, client: Client, job_id: str) -> None:
        self.client = client
        self.id = job_id

    def __repr__(self) -> str:
        return f"JobHandle({self.id!r})"

    def status(self, timeout: float | None = None) -> JobStatus:
        return self.client._request(self.client.keys.job(self.id), None, JobStatus, timeout)

    def cancel(self, timeout: float | None = None) -> CancelReply:
        return self.client._request(self.client.keys.job_cancel(self.id), None, CancelReply,
                                    timeout)

    @contextmanager
    def _event_inbox(self) -> Iterator[queue.Queue[JobEvent]]:
        """Subscribe to this job's events for the duration of a `with` block."""
        inbox: queue.Queue[JobEvent] = queue.Queue()

        def on_event(sample: zenoh.Sample) -> None:
            if not Keys.is_concrete(str(sample.key_expr)):
                return  # a wildcard put, not this job's orchestrator
            with suppress(WireError):
                inbox.put(decode(JobEvent, sample.payload.to_bytes()))

        sub = self.client.session.declare_subscriber(self.client.keys.job_events(self.id),
                                                     on_event)
        try:
            yield inbox
        finally:
            sub.undeclare()

    def events(self, timeout: float | None = None) -> Iterator[JobEvent]:
        """Progress events as they arrive, until the job ends (or `timeout` s of silence)."""
        with self._event_inbox() as inbox:
            status = self.status()
            if status.state.final:
                return
            while True:
                try:
                    event = inbox.get(timeout=timeout if timeout is not None else 1.0)
                except queue.Empty:
                    if timeout is not None:
                        return
                    if self.status().state.final:
                        return
                    continue
                yield event
                if event.state.final:
                    return

    def _status_while_waiting(self, last: JobStatus | None) -> JobStatus | None:
        """The status, or `last` while the orchestrator is unreachable (restarting)."""
        try:
            return self.status()
        except BusTimeout:
            return last

    def wait(self, timeout: float | None = None, progress: bool = False,
             poll_s: float = 0.5) -> JobStatus:
        """Block until the job ends; with `progress`, a progress bar fed by its events."""
        deadline = None if timeout is None else time.monotonic() + timeout
        bar = tqdm(desc=self.id, unit="step", dynamic_ncols=True) if progress else None
        try:
            with self._event_inbox() as inbox:
                status = self._status_while_waiting(None)
                while status is None or not status.state.final:
                    if deadline is not None and time.monotonic() > deadline:
                        state = status.state if status else "unreachable"
                        raise BusTimeout(Error(code=ErrorCode.TIMEOUT,
                                               message=f"job {self.id} still {state} after "
                                                       f"{timeout} s"))
                    try:
                        event = inbox.get(timeout=poll_s)
                    except queue.Empty:
                        status = self._status_while_waiting(status)
                        continue
                    if bar is not None:
                        p = event.progress
                        if p.total:
                            bar.total = p.total
                            bar.unit = p.unit
                            bar.n = p.done
                        best = f" best={p.best:.3g}" if p.best is not None else ""
                        bar.set_postfix_str(f"{p.message}{best}"[:60], refresh=False)
                        bar.refresh()
                    if event.state.final:
                        status = self._status_while_waiting(status)
                return status
        finally:
            if bar is not None:
                bar.close()


class StoreClient:
    """The primitive store: get, list, delete, lookup, and batches of puts and lookups."""

    def __init__(self, client: Client) -> None:
        self.client = client

    def get(self, primitive_id: str) -> Primitive:
        return self.client._request(self.client.keys.store("get"), GetQuery(id=primitive_id),
                                    Primitive)

    def list(self, kind: str | None = None, table: str | None = None,
             job_id: str | None = None, limit: int = 1000) -> list[Primitive]:
        q = ListQuery(kind=kind, table=table, job_id=job_id, limit=limit)
        return self.client._request(self.client.keys.store("list"), q, PrimitiveList).primitives

    def delete(self, primitive_id: str) -> bool:
        return self.client._request(self.client.keys.store("delete"),
                                    DeleteQuery(id=primitive_id), DeleteReply).deleted

    def lookup(self, query: LookupQuery | dict[str, Any]) -> LookupAnswer:
        try:
            q = LOOKUP_QUERY.validate_python(query) if isinstance(query, dict) else query
        except ValueError as exc:
            raise DexlabError(decode_error(exc, LOOKUP_QUERY)) from None
        return self.client._request(self.client.keys.store("lookup"), q, LOOKUP_ANSWER)

    def put_many(self, primitives: Sequence[Primitive]) -> PutManyReply:
        """Store up to `MAX_BATCH` primitives in one transaction: all, or none and the `Error`
        (raised) names the field. The secure profile lets only the orchestrator write."""
        return self.client._request(self.client.keys.store("put_many"),
                                    PutManyQuery(primitives=list(primitives)), PutManyReply)

    def lookup_many(self, queries: Sequence[LookupQuery | dict[str, Any]]
                    ) -> list[LookupAnswer | Error]:
        """Up to `MAX_BATCH` lookups in one round trip: per query, in order, its answer or its
        own `Error` (dicts go unvalidated, so the store names a bad one's field)."""
        raw = [q if isinstance(q, dict) else q.model_dump(mode="json") for q in queries]
        return request(self.client.session, self.client.keys.store("lookup_many"),
                       {"queries": raw}, LookupManyReply, self.client.timeout).answers


class Client:
    """A connection to a Dexlab deployment through its zenoh router."""

    def __init__(self, connect: str | list[str] = DEFAULT_ENDPOINT, prefix: str = DEFAULT_PREFIX,
                 timeout: float = 10.0, config_file: Path | None = None) -> None:
        self.keys = Keys(prefix)
        self.timeout = timeout
        try:
            self.session = open_session(connect, config_file=config_file)
        except zenoh.ZError as exc:
            raise DexlabUnreachable(connect, str(exc), config_file) from None
        self.store = StoreClient(self)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.session.close()

    def _request(self, key: str, payload: BaseModel | None, answer: Any,
                 timeout: float | None = None) -> Any:
        return request(self.session, key, payload, answer, timeout or self.timeout)

    def submit(self, spec: JobSpec | dict[str, Any]) -> JobHandle:
        """Validate `spec` here, send it, and return a handle; a server `Error` is raised."""
        if isinstance(spec, dict):
            try:
                spec = JOB_SPEC.validate_python(spec)
            except ValueError as exc:
                raise DexlabError(decode_error(exc, JOB_SPEC)) from None
        route = uuid.uuid4().hex  # picks the orchestrator shard that takes the job
        reply = request(self.session, f"{self.keys.submit}?route={route}", spec, SubmitReply,
                        self.timeout)
        return JobHandle(self, reply.job_id)

    def demonstrate(self, path: Path | str, **fields: Any) -> JobHandle:
        """Submit a dmp_demonstrate job whose operator motion is a demonstration file (CSV,
        .npy or MCAP; s, m, rad: client.demonstrations). A bad file raises ValueError
        naming the line or row; `fields` are the job's other fields (keep_failed, grasp, ...)."""
        from client.demonstrations import motion_from_file

        motion = motion_from_file(path).model_dump(mode="json", exclude_unset=True)
        return self.submit({**fields, "kind": "dmp_demonstrate", "motion": motion})

    def apply(self, obj: ObjectSpec, goal: EsGoal | Sequence[float], table: str = "default",
              hand: HandSpec | None = None, timeout: float | None = None,
              **fields: Any) -> EsApplyResult:
        """Use a learned ES table on `obj` (section 2.2): an es_apply job grasps it, looks its
        command up in `table` for `goal` (a 6-D pose or an EsGoal), executes it and reports
        what it did; `fields` are the job's others (command, store, noise, seed, ...). A job
        that does not finish raises DexlabError with its reason."""
        spec = EsApplyJob(scene=EsScene(hand=hand or HandSpec(), object=obj), table=table,
                          goal=goal if isinstance(goal, EsGoal) else EsGoal(pose=tuple(goal)),
                          **fields)
        job = self.submit(spec)
        status = job.wait(timeout=timeout)
        if status.state != JobState.DONE or status.result is None:
            raise DexlabError(Error(code=ErrorCode.INVALID,
                                    message=f"es_apply job {job.id} {status.state}: "
                                            f"{status.error}"))
        return EsApplyResult.model_validate(status.result)

    def job(self, job_id: str) -> JobHandle:
        return JobHandle(self, job_id)

    def jobs(self, state: JobState | None = None, limit: int = 100) -> list[JobStatus]:
        """The newest `limit` jobs (in `state`), merged from every orchestrator shard."""
        lists = request_all(self.session, self.keys.jobs_list,
                            JobsQuery(state=state, limit=limit), JobsList, self.timeout)
        jobs = [j for lst in lists for j in lst.jobs]
        return sorted(jobs, key=lambda j: j.created_at, reverse=True)[:limit]

    def send_raw(self, key: str, payload: bytes, timeout: float | None = None) -> bytes:
        """Send arbitrary bytes to a queryable (for tools and tests of the error path)."""
        for reply in self.session.get(key, payload=payload, timeout=timeout or self.timeout):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            raise DexlabError(decode(Error, reply.err.payload.to_bytes()))
        raise BusTimeout(Error(code=ErrorCode.UNAVAILABLE, message=f"nothing answers {key}"))


def decode_error(exc: ValueError, target: Any) -> Error:
    """An `Error` for a spec or query that failed validation on the client side (`target`: what
    it was validated as, for the nearest name of an unknown field)."""
    from pydantic import ValidationError

    if isinstance(exc, ValidationError):
        return Error.from_validation(exc, target)
    return Error(code=ErrorCode.INVALID, message=str(exc))


__all__ = ["BusTimeout", "Client", "DexlabError", "DexlabUnreachable", "JobHandle", "StoreClient",
           "encode"]
