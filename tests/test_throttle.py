"""Log lines per received message are throttled: one line per key and interval, with a count.

The throttle alone on a clock the test moves, then a real orchestrator (in this process, on a
real router and store) flooded with malformed result batches: a few lines carry the whole
count, and the orchestrator still runs the job afterwards.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from bus import open_session
from bus.throttle import OVERFLOW, Throttle
from client import Client
from dexlab.stack import Stack
from orchestrator.service import Orchestrator, OrchestratorConfig
from schemas.jobs import JobState
from schemas.null import NullJob
from tests.test_batches import PlayedWorker
from tests.test_dashboard import wait_until

LOGGER = "tests.throttle"


def counts(caplog: pytest.LogCaptureFixture, what: str) -> list[int]:
    """The count each captured line about `what` carries."""
    return [int(re.search(r"\(x(\d+)", r.getMessage())[1]) for r in caplog.records
            if r.getMessage().startswith(what)]


def test_a_flood_of_one_key_is_one_line_per_interval_with_its_count(caplog):
    now = [100.0]
    warn = Throttle(logging.getLogger(LOGGER), every_s=10.0, max_keys=3, clock=lambda: now[0])
    caplog.set_level(logging.WARNING, LOGGER)
    key = "malformed results batch on trials/j-1/results"
    for i in range(3250):
        warn.warn(key, f": bad batch {i}")
    assert [r.getMessage() for r in caplog.records] == [f"{key} (x1): bad batch 0"]
    now[0] = 105.0
    warn.flush()  # a service that stops says what it counted
    assert caplog.records[-1].getMessage() == (
        f"{key} (x3249 in the last 5.0 s): bad batch 3249")
    now[0] = 120.0
    warn.warn(key, ": later")
    assert caplog.records[-1].getMessage() == f"{key} (x1): later"
    assert warn.seen(key) == 3251 and len(caplog.records) == 3

    try:
        raise ValueError("broken")
    except ValueError:
        warn.error("b", exc_info=True)
        warn.error("b", exc_info=True)  # counted, with its traceback for later
    now[0] = 121.0
    warn.flush()
    said = caplog.records[-2:]
    assert [r.getMessage() for r in said] == ["b (x1)", "b (x1 in the last 1.0 s)"]
    assert all(r.levelno == logging.ERROR and r.exc_info for r in said)

    warn.warn("c", ": first")
    warn.warn("d", ": one key too many")  # max_keys: further keys share one count
    warn.warn("e", ": and another")
    now[0] = 122.0
    warn.flush()
    assert [r.getMessage() for r in caplog.records[-3:]] == [
        "c (x1): first", f"{OVERFLOW} (x1) [the last: d]: one key too many",
        f"{OVERFLOW} (x1 in the last 1.0 s) [the last: e]: and another"]


def test_counts_are_said_when_their_interval_ends_without_another_occurrence(caplog):
    caplog.set_level(logging.WARNING, LOGGER)
    warn = Throttle(logging.getLogger(LOGGER), every_s=0.2)
    for _ in range(50):
        warn.warn("burst")
    wait_until(lambda: sum(counts(caplog, "burst")) == 50, "the burst's whole count said")
    assert len(counts(caplog, "burst")) <= 3


@pytest.fixture
def orchestrator(tmp_path: Path, endpoint: str) -> Iterator[tuple[Stack, Orchestrator]]:
    st = Stack(data_dir=tmp_path / "data", endpoint=endpoint, workers=0, recorders=0,
               prefix="dexlab/throttle", services_in_process=True)
    st.start_router()
    st.start_store()
    session = open_session(endpoint)
    orch = Orchestrator(session, OrchestratorConfig(data_dir=st.data_dir, keys=st.keys))
    try:
        orch.start()
        st.wait_ready(timeout=30)
        yield st, orch
    finally:
        orch.stop()
        session.close()
        st.stop()


def test_a_thousand_malformed_batches_are_a_few_lines_and_the_job_goes_on(orchestrator,
                                                                          caplog):
    st, orch = orchestrator
    caplog.set_level(logging.WARNING, "orchestrator.service")
    orch.warn.every_s = 3600.0  # one interval however slow the machine: the count is exact
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=4, width=4))
        key = st.keys.trial_results(job.id)
        what = f"dropped malformed result batches on {key}"
        bad = [b"{", b"[]", b'{"job_id": 7}', b'{"job_id": "%s", "outcomes": 1}' % job.id.encode()]
        for i in range(1000):
            dx.session.put(key, bad[i % len(bad)],
                           congestion_control=zenoh.CongestionControl.BLOCK)
        wait_until(lambda: orch.warn.seen(what) == 1000, "the orchestrator took all 1000")

        worker = PlayedWorker(st.endpoint, st.keys, "w-after-the-flood")
        leases = worker.lease(4, wait_s=1.0)
        assert len(leases) == 4
        worker.put([worker.outcome(le) for le in leases])
        assert job.wait(timeout=30).state == JobState.DONE
        worker.die()
    orch.warn.flush()
    said = counts(caplog, what)
    assert said == [1, 999]  # the first at once, the rest as one line with their count
