"""The dashboard's web app (Starlette on uvicorn): the page, its JSON and its live stream.

Routes: `/` (the page, static files in `static/`), `/api/state` (everything, JSON),
`/api/events` (server-sent events: a `snapshot`, then an `update` with what changed, at most
every `tick_s`), `/api/jobs/{id}` (a job's whole status), `POST /api/jobs/{id}/cancel`,
`/records/{file}` (a job's MCAP segment, as a download: from the data directory, else in
chunks from the recorder shard that holds it) and `/healthz`. With credentials every
route but `/healthz` asks for HTTP basic auth. On a loopback address only loopback host names
are served, so a web page elsewhere cannot reach the dashboard through DNS rebinding.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import contextlib
import json
import logging
import os
import re
import secrets
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    JSONResponse,
    PlainTextResponse,
    Response,
    StreamingResponse,
)
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send

from bus import DexlabError
from bus.throttle import Throttle
from schemas.errors import Error, ErrorCode
from schemas.records import RecordChunk
from services.dashboard.board import Board
from services.dashboard.feed import Feed

log = logging.getLogger(__name__)

STATIC = Path(__file__).with_name("static")
JOB_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,128}$")
LOOPBACK_HOSTS = ["127.0.0.1", "localhost", "::1", "[::1]"]
CSRF_HEADER = "x-dexlab-dashboard"
"""Required on POSTs: a form or script on another site cannot send it without a CORS
preflight, which this server never grants."""
POLL_S = 0.5
KEEP_ALIVE_S = 15.0
STATUS_OF = {ErrorCode.NOT_FOUND: 404, ErrorCode.INVALID: 400, ErrorCode.BAD_JSON: 400,
             ErrorCode.TIMEOUT: 503, ErrorCode.UNAVAILABLE: 503, ErrorCode.LIMIT: 429}


@dataclass(frozen=True)
class Credentials:
    """The one user and password the dashboard accepts (HTTP basic auth)."""

    user: str
    password: str

    @classmethod
    def parse(cls, text: str, where: str) -> Credentials:
        """`user:password` (the first non-empty line of a file, or an environment variable)."""
        line = next((s.strip() for s in text.splitlines() if s.strip()), "")
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise ValueError(f"{where}: expected one line user:password")
        return cls(user, password)

    def check(self, header: str | None) -> bool:
        """Whether an `Authorization` header carries these credentials (constant time)."""
        scheme, _, value = (header or "").partition(" ")
        if scheme.lower() != "basic":
            return False
        try:
            user, _, password = base64.b64decode(value, validate=True).decode().partition(":")
        except (binascii.Error, UnicodeDecodeError):
            return False
        return (secrets.compare_digest(user.encode(), self.user.encode())
                & secrets.compare_digest(password.encode(), self.password.encode()))


class BasicAuth:
    """ASGI middleware: 401 with a basic-auth challenge unless the request has the credentials."""

    def __init__(self, app: ASGIApp, credentials: Credentials) -> None:
        self.app, self.credentials = app, credentials

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"] != "/healthz":
            headers = dict(scope["headers"])
            auth = headers.get(b"authorization", b"").decode("latin-1")
            if not self.credentials.check(auth):
                response = PlainTextResponse("credentials required", status_code=401, headers={
                    "WWW-Authenticate": 'Basic realm="dexlab dashboard", charset="UTF-8"'})
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)


class Hub:
    """Every open event stream's queue, and the task that sends them the board's deltas."""

    def __init__(self, board: Board, tick_s: float = 0.25, queue_size: int = 64) -> None:
        self.board, self.tick_s, self.queue_size = board, tick_s, queue_size
        self.queues: set[asyncio.Queue[str | None]] = set()
        self.warn = Throttle(log)
        self.closing = False
        """Set when the server stops: the streams end within `POLL_S` instead of holding the
        server's graceful shutdown until its timeout."""

    def join(self) -> tuple[asyncio.Queue[str | None], str]:
        """A new stream's queue and its first message (the snapshot), taken together so that
        no delta falls between them."""
        q: asyncio.Queue[str | None] = asyncio.Queue(self.queue_size)
        self.queues.add(q)
        return q, "retry: 1000\n" + sse("snapshot", self.board.snapshot())

    def leave(self, q: asyncio.Queue[str | None]) -> None:
        self.queues.discard(q)

    async def run(self) -> None:
        """Send each delta to every stream; a stream too slow to keep up is ended (its page
        reconnects by itself and starts again from a snapshot)."""
        while True:
            await asyncio.sleep(self.tick_s)
            try:
                delta = self.board.take_delta()
                message = sse("update", delta) if delta else None
            except Exception:  # a bug must not stop every page's updates
                self.warn.error("dashboard: could not build updates", exc_info=True)
                continue
            if message is None:
                continue
            for q in list(self.queues):
                try:
                    q.put_nowait(message)
                except asyncio.QueueFull:
                    self.leave(q)
                    while not q.empty():
                        q.get_nowait()
                    q.put_nowait(None)


def sse(event: str, data: dict[str, Any]) -> str:
    """One server-sent event."""
    return f"event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


def _error(error: Error) -> JSONResponse:
    return JSONResponse({"error": error.model_dump(mode="json")},
                        status_code=STATUS_OF.get(error.code, 502))


def _remote(feed: Feed, recorder: str, first: RecordChunk) -> Iterator[bytes]:
    """A file another recorder holds, chunk by chunk from `first` up to the size it had then
    (it may grow meanwhile); a recorder that stops answering ends the body short."""
    yield first.data
    offset = first.offset + len(first.data)
    while offset < first.size:
        try:
            chunk = feed.read_record(recorder, first.job_id, first.file, offset,
                                     first.size - offset)
        except DexlabError as exc:
            feed.warn.warn(f"recordings of recorder {recorder} ended short", f": {exc}")
            return
        if not chunk.data:
            return
        yield chunk.data
        offset += len(chunk.data)


def _download(name: str, size: int, body: Iterator[bytes]) -> Response:
    """A recording file as an attachment of `size` bytes."""
    return StreamingResponse(body, media_type="application/octet-stream", headers={
        "Content-Length": str(size), "Content-Disposition": f'attachment; filename="{name}"'})


def _job_id(request: Request) -> str:
    job_id = request.path_params["job_id"]
    if not JOB_ID.fullmatch(job_id):
        raise DexlabError(Error(code=ErrorCode.INVALID, field="job_id",
                                message=f"job_id: {job_id[:40]!r} is no job id"))
    return job_id


async def _on_job(call: Callable[[str], BaseModel], request: Request) -> Response:
    """`call` (a feed request about one job) on the path's job id, off the event loop: its
    reply as JSON, or the error it or the id raised."""
    try:
        reply = await run_in_threadpool(call, _job_id(request))
    except DexlabError as exc:
        return _error(exc.error)
    return JSONResponse(reply.model_dump(mode="json"))


def create_app(board: Board, feed: Feed, records: Path | None = None,
               credentials: Credentials | None = None, loopback: bool = True,
               tick_s: float = 0.25) -> Starlette:
    """The dashboard app over a board that `feed` keeps up to date."""
    hub = Hub(board, tick_s)

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def healthz(request: Request) -> Response:
        return PlainTextResponse("ok")

    async def state(request: Request) -> Response:
        return JSONResponse(board.snapshot())

    async def events(request: Request) -> Response:
        q, first = hub.join()

        async def stream() -> AsyncIterator[str]:
            try:
                yield first
                quiet = 0.0
                while not hub.closing:
                    try:
                        message = await asyncio.wait_for(q.get(), timeout=POLL_S)
                    except TimeoutError:
                        quiet += POLL_S
                        if quiet >= KEEP_ALIVE_S:  # proxies close silent connections
                            yield ": keep-alive\n\n"
                            quiet = 0.0
                        continue
                    if message is None:
                        return
                    quiet = 0.0
                    yield message
            finally:
                hub.leave(q)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store"})

    async def job(request: Request) -> Response:
        return await _on_job(feed.status, request)

    async def cancel(request: Request) -> Response:
        if CSRF_HEADER not in request.headers:
            return _error(Error(code=ErrorCode.INVALID, field=CSRF_HEADER,
                                message=f"a cancel must carry the {CSRF_HEADER} header"))
        return await _on_job(feed.cancel, request)

    async def record(request: Request) -> Response:
        name = request.path_params["name"]
        found = board.record_file(name)
        recorder = found[1].get("recorder") if found is not None else None
        if found is not None and recorder is not None:  # on a recorder shard elsewhere
            try:
                first = await run_in_threadpool(feed.read_record, recorder, found[0], name, 0,
                                                feed.chunk_bytes)
            except DexlabError as exc:
                return _error(exc.error)
            return _download(name, first.size, _remote(feed, recorder, first))
        if found is None or records is None or not (records / name).is_file():
            return _error(Error(code=ErrorCode.NOT_FOUND, field="name",
                                message=f"no recording {name[:80]!r}"))
        f = (records / name).open("rb")
        size = os.fstat(f.fileno()).st_size

        def snapshot() -> Iterator[bytes]:
            """The file's first `size` bytes: a recording still being written grows while it
            is sent, and the response must end where its Content-Length says."""
            with f:
                left = size
                while left > 0 and (chunk := f.read(min(left, 1 << 20))):
                    left -= len(chunk)
                    yield chunk

        return _download(name, size, snapshot())

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        task = asyncio.create_task(hub.run())
        try:
            yield
        finally:
            task.cancel()
            for q in list(hub.queues):
                with contextlib.suppress(asyncio.QueueFull):
                    q.put_nowait(None)

    middleware = [Middleware(TrustedHostMiddleware, allowed_hosts=LOOPBACK_HOSTS)] if (
        loopback) else []
    if credentials is not None:
        middleware.append(Middleware(BasicAuth, credentials=credentials))
    routes = [
        Route("/", index), Route("/healthz", healthz), Route("/api/state", state),
        Route("/api/events", events), Route("/api/jobs/{job_id}", job),
        Route("/api/jobs/{job_id}/cancel", cancel, methods=["POST"]),
        Route("/records/{name}", record),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, middleware=middleware, lifespan=lifespan)
    app.state.hub = hub
    return app
