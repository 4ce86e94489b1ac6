"""A worker beside a newer orchestrator (a rack upgraded one machine at a time).

The orchestrator here is a STAND-IN (a queryable on `trials/lease` answering with a lease
reply a newer Dexlab might send): what is tested is the real worker, on a real router, with a
real null trial. Fields added to the envelope are ignored; a lease whose request this worker
cannot read comes back at once as a failed trial that names the field.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from bus import open_session
from schemas.codec import decode
from schemas.keys import Keys
from schemas.trials import LeaseRequest, TrialOutcome, TrialOutcomes
from services.router import open_router
from workers.runtime import Worker

KEYS = Keys("skew/v1")


def newer_reply(worker_id: str) -> bytes:
    """Two leases of job `j1`: one with envelope fields this Dexlab does not know, and one
    whose request carries a field its null trial does not know."""
    lease = {"job_id": "j1", "trial_id": "t-known", "attempt": 1, "deadline": time.time() + 60,
             "request": {"kind": "null"}, "group": None, "priority": 7}
    newer = {**lease, "trial_id": "t-newer", "request": {"kind": "null", "warp_factor": 9}}
    return json.dumps({"leases": [lease, newer], "retry_after_s": 0.0,
                       "orchestrator_version": "99"}).encode()


@pytest.fixture
def bus(endpoint: str) -> Iterator[zenoh.Session]:
    router = open_router([endpoint])
    session = open_session(endpoint)
    yield session
    session.close()
    router.close()


def test_a_worker_runs_what_it_can_read_and_fails_what_it_cannot_naming_the_field(
        bus: zenoh.Session, endpoint: str) -> None:
    outcomes: list[TrialOutcome] = []
    got = threading.Condition()
    answered = threading.Event()

    def on_lease(query: zenoh.Query) -> None:
        ask = decode(LeaseRequest, query.payload.to_bytes())
        if answered.is_set():  # later asks find nothing
            query.reply(query.key_expr, json.dumps({"leases": [], "retry_after_s": 0.5}))
            return
        answered.set()
        query.reply(query.key_expr, newer_reply(ask.worker_id))

    def on_results(sample: zenoh.Sample) -> None:
        with got:
            outcomes.extend(decode(TrialOutcomes, sample.payload.to_bytes()).outcomes)
            got.notify_all()

    queryable = bus.declare_queryable(KEYS.lease, on_lease)
    subscriber = bus.declare_subscriber(KEYS.trial_results("j1"), on_results)
    worker_session = open_session(endpoint)
    worker = Worker(worker_session, KEYS, kinds=["null"], worker_id="old-worker")
    stop = threading.Event()
    runner = threading.Thread(target=worker.run, args=(stop,), daemon=True)
    runner.start()
    try:
        with got:
            got.wait_for(lambda: len(outcomes) >= 2, timeout=15)
    finally:
        stop.set()
        runner.join(timeout=10)
        worker.close()
        worker_session.close()
        subscriber.undeclare()
        queryable.undeclare()
    by_trial = {o.trial_id: o for o in outcomes}
    assert set(by_trial) == {"t-known", "t-newer"}
    known, newer = by_trial["t-known"], by_trial["t-newer"]
    assert known.error is None and known.result is not None and known.result.kind == "null"
    assert (known.worker_id, known.attempt) == ("old-worker", 1)
    assert newer.result is None and "warp_factor" in newer.error
    assert "cannot read the lease" in newer.error and newer.worker_id == "old-worker"
