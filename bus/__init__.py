"""The transport every Dexlab process shares: zenoh sessions, typed request/reply, lifetimes.

A package of its own so that `workers`, `orchestrator`, `services` and `client` all depend on it
(and on `schemas`) without depending on each other.
"""

from bus.rpc import (
    BusTimeout,
    DexlabError,
    make_config,
    open_service_session,
    open_session,
    payload_of,
    reply_bytes,
    request,
    request_all,
    serve,
    undeclare_all,
    wait_for_signal,
)

__all__ = ["BusTimeout", "DexlabError", "make_config", "open_service_session", "open_session",
           "payload_of", "reply_bytes", "request", "request_all", "serve", "undeclare_all",
           "wait_for_signal"]
