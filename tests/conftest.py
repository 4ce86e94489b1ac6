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
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as `dexlab` sets it (dexlab/__init__.py)

from bus import open_session
from dexlab.stack import Stack
from schemas.files import FILE_ROOTS_ENV
from services.router import open_router


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Spread the slow tests over pytest-xdist's workers and start them first, so that no
    worker ends the run alone on a queue of long tests (`pytest -m "not slow"` leaves them out).

    `--dist worksteal` hands worker k the k-th of N contiguous shares of this order (sizes as
    it cuts them) and later steals from the ends of the queues: so each share begins with its
    bin of slow tests, dealt longest first to the lightest bin by the seconds each mark names
    (a scheduling hint measured on 2 cores, asserted nowhere), and goes on with the other
    tests in file order, which keeps a module's tests and its fixtures together."""
    def seconds(item: pytest.Item) -> float:
        mark = item.get_closest_marker("slow")
        return float(mark.args[0]) if mark is not None and mark.args else 10.0

    slow = sorted((i for i in items if i.get_closest_marker("slow")), key=seconds, reverse=True)
    rest = [i for i in items if not i.get_closest_marker("slow")]
    n = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    bins: list[list[pytest.Item]] = [[] for _ in range(n)]
    for item in slow:
        min(bins, key=lambda b: sum(map(seconds, b))).append(item)
    order: list[pytest.Item] = []
    left = len(items)
    for k, chunk in enumerate(bins):
        size = left // (n - k)  # the share worksteal cuts for its k-th worker
        take = max(0, size - len(chunk))
        order += chunk + rest[:take]
        rest = rest[take:]
        left -= size
    items[:] = order + rest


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
    """Build stacks on this test's port; every one is stopped when the test ends. The store,
    orchestrator and recorder run as threads of the test's process except those the test names
    in `processes` (to kill, freeze or restart one, or read its log)."""
    made: list[Stack] = []

    def make(workers: int = 1, start: bool = True, **kw) -> Stack:
        kw.setdefault("services_in_process", True)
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


NOVELTY_WORLD_KW = dict(image_width=320, image_height=240, vision_period_s=0.05)
"""The small camera the novelty tests explore with."""


@pytest.fixture(autouse=True, scope="session")
def _job_files_under_pytests_temporary_directory(tmp_path_factory: pytest.TempPathFactory
                                                 ) -> None:
    """The tests' jobs name files they write under pytest's temporary directories: this
    process and the services and workers it starts may read them (schemas/files.py)."""
    os.environ[FILE_ROOTS_ENV] = str(tmp_path_factory.getbasetemp().parent)


@pytest.fixture(scope="session")
def som_14x14(tmp_path_factory: pytest.TempPathFactory):
    """The 14x14 map of 600 babbles that the novelty tests push with, calibrated on the real
    executor once per run: the first test process to need it writes it under pytest's base
    temporary directory (shared by the xdist workers) and the others read it (a lock, not a
    race, decides who calibrates)."""
    import fcntl

    from orchestrator.learners.som_calibrate import SomCalibrateLearner
    from orchestrator.local import run_local
    from schemas.novelty import PushWorld, SomCalibrateJob, SomData
    from schemas.store import Primitive, Provenance
    from workers.executors.novelty import SomBabbleExecutor

    spec = SomCalibrateJob(world=PushWorld(**NOVELTY_WORLD_KW), samples=600, batch=300,
                           rows=14, cols=14, epochs=30, test_points=0)
    root = tmp_path_factory.getbasetemp()
    shared = root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root
    cache = shared / "som_14x14.json"
    with (shared / "som_14x14.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not cache.exists():
            (prim,) = run_local(SomCalibrateLearner(spec),
                                SomBabbleExecutor().run).take_primitives()
            cache.write_text(prim.data.model_dump_json())
        data = SomData.model_validate_json(cache.read_text())
    return Primitive(id="j0.som", provenance=Provenance(job_id="j0", job_kind="som_calibrate",
                                                        created_at=0.0), data=data)
