"""Zenoh sessions and request/reply over queryables, shared by the client and every service.

Config building (explicit endpoints, no multicast), typed `get` with `Error` replies raised as
`DexlabError`, and a queryable wrapper that turns anything a handler raises into an `Error`
reply instead of a crash. Imports only zenoh, pydantic and `schemas`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel, TypeAdapter

from bus.throttle import Throttle
from schemas.codec import MAX_PAYLOAD_BYTES, WireError, decode, encode
from schemas.errors import Error, ErrorCode
from schemas.keys import DEFAULT_ENDPOINT, Keys

log = logging.getLogger(__name__)
_warn = Throttle(log)
T = TypeVar("T")


class DexlabError(Exception):
    """A server's `Error` reply, raised in the caller with its code, message and field."""

    def __init__(self, error: Error) -> None:
        where = f" [{error.field}]" if error.field else ""
        super().__init__(f"{error.code}: {error.message}{where}")
        self.error = error

    @property
    def code(self) -> ErrorCode:
        return self.error.code


class BusTimeout(DexlabError):
    """No reply within the timeout: the service is down, frozen or unreachable."""


def make_config(mode: str = "client", connect: list[str] | None = None,
                listen: list[str] | None = None, config_file: Path | None = None,
                overrides: dict[str, Any] | None = None) -> zenoh.Config:
    """A zenoh config with explicit endpoints and multicast scouting off (unless a file says)."""
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    settings: dict[str, Any] = {"mode": mode}
    if not config_file:
        settings["scouting/multicast/enabled"] = False
    if connect:
        settings["connect/endpoints"] = connect
    if listen is not None:
        settings["listen/endpoints"] = listen
    settings.update(overrides or {})
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(connect: str | list[str] | None = DEFAULT_ENDPOINT, *, mode: str = "client",
                 listen: list[str] | None = None, config_file: Path | None = None,
                 overrides: dict[str, Any] | None = None) -> zenoh.Session:
    """Open a zenoh session connected to the given router endpoint(s)."""
    endpoints = [connect] if isinstance(connect, str) else connect
    return zenoh.open(make_config(mode, endpoints, listen, config_file, overrides))


def open_service_session(connect: list[str], config_file: Path | None = None) -> zenoh.Session:
    """A long-running service's session: it waits for the router instead of exiting, so the
    services of one deployment may start in any order (zenoh's `connect/timeout_ms: -1`)."""
    return open_session(connect, config_file=config_file, overrides={"connect/timeout_ms": -1})


def request(session: zenoh.Session, key: str, payload: BaseModel | dict | None,
            answer: type[T] | TypeAdapter[T], timeout: float = 5.0) -> T:
    """`get` one reply from `key` and validate it as `answer`; an `Error` reply is raised."""
    body = encode(payload) if payload is not None else b"{}"
    for reply in session.get(key, payload=body, timeout=timeout):
        if reply.ok is not None:
            return decode(answer, reply.ok.payload.to_bytes(), max_bytes=64 * MAX_PAYLOAD_BYTES)
        error = _error_of(reply.err.payload.to_bytes(), key, timeout)
        raise (BusTimeout if error.code == ErrorCode.TIMEOUT else DexlabError)(error)
    raise BusTimeout(Error(code=ErrorCode.UNAVAILABLE,
                           message=f"nothing answers {key}: is the service running and connected?"))


def request_all(session: zenoh.Session, key: str, payload: BaseModel | dict | None,
                answer: type[T] | TypeAdapter[T], timeout: float = 5.0) -> list[T]:
    """`get` from every queryable on `key` (orchestrator shards) and validate each reply; an
    `Error` reply is raised, and no reply at all is `BusTimeout` as for `request`."""
    body = encode(payload) if payload is not None else b"{}"
    out: list[T] = []
    replies = session.get(key, payload=body, timeout=timeout, target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE)
    for r in replies:
        if r.ok is None:
            raise DexlabError(_error_of(r.err.payload.to_bytes(), key, timeout))
        out.append(decode(answer, r.ok.payload.to_bytes(), max_bytes=64 * MAX_PAYLOAD_BYTES))
    if not out:
        raise BusTimeout(Error(code=ErrorCode.UNAVAILABLE, message=(
            f"nothing answers {key}: is the service running and connected?")))
    return out


def _error_of(raw: bytes, key: str, timeout: float) -> Error:
    """The `Error` an error reply carries (zenoh's own timeout text becomes `timeout`)."""
    try:
        return decode(Error, raw)
    except WireError:
        text = raw.decode(errors="replace")
        if "timeout" in text.lower():
            return Error(code=ErrorCode.TIMEOUT, message=f"no reply from {key} within {timeout} s")
        return Error(code=ErrorCode.INTERNAL, message=text[:500])


Handler = Callable[[zenoh.Query], BaseModel | bytes | None]


def serve(session: zenoh.Session, key: str, handler: Handler) -> zenoh.Queryable:
    """Declare a queryable whose handler returns a model (or its JSON bytes); failures become
    `Error` replies, and so does a query on a wildcard key expression (it names no one key, so
    nothing is answered, changed or long-polled for it). A handler that returns None keeps the
    query and answers later with `reply` (long-polls), or leaves it unanswered (a shard that
    does not own the subject).
    """

    def on_query(query: zenoh.Query) -> None:
        if not Keys.is_concrete(str(query.key_expr)):
            _reply_error(query, Error(code=ErrorCode.INVALID, field="key_expr", message=(
                f"a wildcard query ({query.key_expr}) is refused: ask one exact key")))
            return
        try:
            answer = handler(query)
            if answer is not None:
                query.reply(query.key_expr, answer if isinstance(answer, bytes)
                            else encode(answer))
        except WireError as exc:
            _reply_error(query, exc.error)
        except DexlabError as exc:
            _reply_error(query, exc.error)
        except Exception as exc:  # a service must outlive any handler bug
            _warn.error(f"handler for {key} failed", f": {type(exc).__name__}: {exc}",
                        exc_info=True)
            _reply_error(query, Error(code=ErrorCode.INTERNAL,
                                      message=f"{type(exc).__name__}: {exc}"))

    return session.declare_queryable(key, on_query)


def reply_bytes(query: zenoh.Query, body: bytes) -> None:
    """Answer a query a handler deferred; a querier that has gone away is not an error."""
    try:
        query.reply(query.key_expr, body)
    except Exception:
        log.debug("could not reply to %s", query.key_expr)


def _reply_error(query: zenoh.Query, error: Error) -> None:
    try:
        query.reply_err(encode(error))
    except Exception:  # the querier may be gone; nothing left to tell
        log.debug("could not reply to %s", query.key_expr)


def undeclare_all(declared: Iterable[Any]) -> None:
    """Undeclare every subscriber, queryable and token a service declared; one that fails (its
    session already closing) is logged at debug level and the others still go."""
    for d in declared:
        try:
            d.undeclare()
        except Exception:
            log.debug("undeclare failed", exc_info=True)


def payload_of(query: zenoh.Query) -> bytes | None:
    """The query's payload bytes, or None."""
    return query.payload.to_bytes() if query.payload is not None else None


def wait_for_signal() -> None:
    """Block until SIGINT or SIGTERM: the lifetime of every Dexlab service process."""
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.wait(0.5):
        pass
