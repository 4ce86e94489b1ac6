"""The three services that hold state (the store, an orchestrator shard, a recorder shard),
each started on a session of its own: what `dexlab store|orchestrator|recorder` runs until a
signal, and what a stack with `services_in_process` runs as threads of its own process."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import zenoh

from bus import open_service_session, wait_for_signal
from bus.shards import Shard

ROLES = ("store", "orchestrator", "recorder")


class Running(Protocol):
    """A started service: `stop` ends its threads and undeclares what it declared."""

    def stop(self) -> None: ...


@dataclass(frozen=True)
class ServiceArgs:
    """What a service is started with (the command line's options)."""

    connect: list[str]
    data_dir: Path
    prefix: str
    config_file: Path | None = None
    shard: Shard = field(default_factory=Shard)
    max_open: int = 256
    """The recorder's MCAP files open at once."""
    linger_s: float | None = None
    """How long the recorder lets a burst gather before writing it (None: its default)."""


def start_service(role: str, args: ServiceArgs) -> tuple[Running, zenoh.Session]:
    """Open `role`'s session (waiting for the router) and start the service on it."""
    from schemas.keys import Keys

    if role not in ROLES:
        raise ValueError(f"{role}: not one of {', '.join(ROLES)}")
    session = open_service_session(args.connect, args.config_file)
    keys = Keys(args.prefix)
    try:
        service: Running
        if role == "store":
            from services.store.service import StoreService

            service = StoreService(session, args.data_dir, keys).start()
        elif role == "orchestrator":
            from orchestrator.service import Orchestrator, OrchestratorConfig

            service = Orchestrator(session, OrchestratorConfig(
                data_dir=args.data_dir, keys=keys, shard=args.shard)).start()
        else:
            from services.recorder import Recorder
            from services.recorder_ingest import Limits

            limits = Limits() if args.linger_s is None else Limits(linger_s=args.linger_s)
            service = Recorder(session, args.data_dir, keys, max_open=args.max_open,
                               limits=limits, shard=args.shard).start()
    except BaseException:
        session.close()
        raise
    return service, session


def run_until_signal(role: str, args: ServiceArgs) -> None:
    """Run one service until SIGINT/SIGTERM: the life of its process."""
    service, session = start_service(role, args)
    try:
        wait_for_signal()
    finally:
        service.stop()
        session.close()
