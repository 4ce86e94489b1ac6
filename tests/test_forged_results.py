"""Results count only from a lease the orchestrator granted, over the real bus.

A forger holds a worker's credentials (the secure profile cannot tell one worker from
another), so it can put on any job's results key: the orchestrator must count nothing that
does not answer a live lease (or, after a restart, the attempt and worker recorded in SQLite).
"""

from __future__ import annotations

import threading
import time

from bus import open_session, request
from client import Client
from schemas.codec import decode, encode
from schemas.jobs import JobState
from schemas.null import NullJob, NullTrialResult
from schemas.trials import IssuedTrials, LeaseReply, LeaseRequest, TrialOutcome, TrialOutcomes


def outcomes(job_id: str, worker: str, trials: list[tuple[str, int]],
             fail: bool = False) -> bytes:
    return encode(TrialOutcomes(job_id=job_id, outcomes=[
        TrialOutcome(job_id=job_id, trial_id=t, worker_id=worker, attempt=a,
                     result=None if fail else NullTrialResult(echo=0),
                     error="forged failure" if fail else None) for t, a in trials]))


def test_forged_results_for_queued_leased_elsewhere_finished_and_unknown_trials_count_nothing(
        stack_factory):
    st = stack_factory(workers=0)  # no worker takes its trials but the ones leased below
    issued: list[str] = []
    seen = threading.Event()
    with Client(connect=st.endpoint, prefix=st.prefix) as dx, \
            open_session(st.endpoint) as forger:
        keys = dx.keys

        def on_issued(sample) -> None:
            issued.extend(t.trial_id for t in decode(IssuedTrials,
                                                     sample.payload.to_bytes()).trials)
            seen.set()

        sub = forger.declare_subscriber(keys.trial_requests("*"), on_issued)
        job = dx.submit(NullJob(trials=6, width=6))
        assert seen.wait(30), "the job's trials were never announced"
        sub.undeclare()
        results = keys.trial_results(job.id)
        queued = [(t, a) for t in issued for a in (0, 1, 2)]
        forger.put(results, outcomes(job.id, "w-forger", queued))  # only queued: none counts
        forger.put(results, outcomes(job.id, "w-forger", queued, fail=True))
        forger.put(results, outcomes(job.id, "w-forger", [("t-unknown", 1), ("t-x", 0)]))

        (lease,) = request(forger, keys.lease, LeaseRequest(
            worker_id="w-real", kinds=["null"], max_trials=1), LeaseReply).leases
        mine = [(lease.trial_id, lease.attempt)]
        forger.put(results, outcomes(job.id, "w-forger", mine))  # leased elsewhere
        forger.put(results, outcomes(job.id, "w-forger", mine, fail=True))
        forger.put(results, outcomes(job.id, "w-real", [(lease.trial_id, lease.attempt + 1)]))
        forger.put(results, outcomes(job.id, "w-real", mine))  # the one that counts
        forger.put(results, outcomes(job.id, "w-real", mine, fail=True))  # finished
        forger.put(results, outcomes(job.id, "w-forger", mine))
        (last,) = request(forger, keys.lease, LeaseRequest(
            worker_id="w-real", kinds=["null"], max_trials=1), LeaseReply).leases
        forger.put(results, outcomes(job.id, "w-real", [(last.trial_id, last.attempt)]))
        for _ in range(600):  # the puts arrive in order: the last real result is told last
            status = job.status()
            if status.trials_done + status.trials_failed >= 2:
                break
            time.sleep(0.05)
        assert (status.trials_done, status.trials_failed) == (2, 0)
        assert status.state == JobState.RUNNING

        st.start_worker()  # the rest run on a real worker, as leased
        status = job.wait(timeout=60)
        assert status.state == JobState.DONE, status.error
        assert (status.trials_done, status.trials_failed) == (6, 0)
