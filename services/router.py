"""The embedded router: a zenoh session in router mode (no zenohd needed on a laptop)."""

from __future__ import annotations

from pathlib import Path

import zenoh

from bus import make_config, wait_for_signal
from schemas.keys import DEFAULT_ENDPOINT


def open_router(listen: list[str] | None = None, config_file: Path | None = None) -> zenoh.Session:
    """A router-mode session listening on `listen` (default tcp/127.0.0.1:7447)."""
    return zenoh.open(make_config("router", listen=listen or [DEFAULT_ENDPOINT],
                                  config_file=config_file))


def main(listen: list[str], config_file: Path | None = None) -> None:
    """Run the router until SIGINT/SIGTERM."""
    router = open_router(listen, config_file)
    try:
        wait_for_signal()
    finally:
        router.close()
