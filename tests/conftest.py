"""Fixtures: a free loopback port per test, real Dexlab stacks on it (router + processes), and
a bare router with two sessions."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

os.environ.setdefault("MUJOCO_GL", "egl")

from bus import open_session
from services.router import open_router
from services.stack import Stack


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked slow run first, so that parallel workers do not end on one long test
    (`pytest -m "not slow"` leaves them out)."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def stack_factory(tmp_path: Path, endpoint: str) -> Iterator:
    """Build stacks on this test's port; every one is stopped when the test ends."""
    made: list[Stack] = []

    def make(workers: int = 1, start: bool = True, **kw) -> Stack:
        st = Stack(data_dir=tmp_path / "data", endpoint=endpoint, workers=workers,
                   prefix=kw.pop("prefix", "dexlab/test"), **kw)
        made.append(st)
        return st.start() if start else st

    yield make
    for st in made:
        st.stop()


@pytest.fixture
def bus(endpoint: str) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A router, a session for the recorder and one for the test (publisher, stand-in)."""
    router = open_router([endpoint])
    for_recorder, for_test = open_session(endpoint), open_session(endpoint)
    yield for_recorder, for_test
    for_recorder.close()
    for_test.close()
    router.close()
