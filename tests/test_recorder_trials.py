"""The recorder records results only of trials their job issued, each (trial, attempt) once:
forged trial ids are counted and dropped, a result that comes before its request waits for
it, a batch put again is written once, and a restarted recorder knows what its files hold and
asks the orchestrator about the rest."""

from __future__ import annotations

import logging
import random
import time
from pathlib import Path

from bench.bench_recorder import StandInOrchestrator, es_batch
from bus import open_session
from client import Client
from schemas.codec import decode, encode
from schemas.jobs import JobState
from schemas.null import NullJob, NullTrialResult
from schemas.trials import TrialOutcome, TrialOutcomes
from services.recorder import Limits, Recorder
from services.recorder_files import summarize_job, wait_recorded
from services.segments import segments
from tests.test_jobs_bus import trial_rows
from tests.test_recorder import KEYS, REAL, put, recorded, wait_until
from workers.spool import Redelivery, Spool


def replay(rec: Recorder, channel: str, body: bytes) -> None:
    """Hand `rec` one sample of REAL as its subscriber would (no threads: this test writes)."""
    key = {"request": KEYS.trial_requests, "result": KEYS.trial_recordings,
           "event": KEYS.job_events}[channel](REAL)
    rec.ingest(channel, key, body, time.time_ns())


def results_of(paths: list[Path]) -> list[tuple[str, int]]:
    """(trial id, attempt) of every result in a job's finished segment files, in order."""
    return [(m["trial_id"], m["attempt"]) for m in recorded(paths).get("/trials/result", [])]


def test_a_result_before_its_request_waits_for_it_and_each_attempt_is_written_once(
        bus, tmp_path):
    rec = Recorder(bus[0], tmp_path, KEYS)
    rec.confirm(REAL, None)
    issued, outcomes = es_batch(REAL, 0, 3, random.Random(0))
    replay(rec, "result", encode(outcomes))  # the worker was faster than the announcement
    assert rec.sizes()["held_results"] == 3 and rec.stats.written == 0
    replay(rec, "request", encode(issued))
    assert rec.sizes()["held_results"] == 0
    replay(rec, "result", encode(outcomes))  # the same batch put again
    replay(rec, "request", encode(issued))  # and the same announcement
    retried = outcomes.outcomes[0].model_copy(update={"attempt": 2})
    replay(rec, "result", encode(TrialOutcomes(job_id=REAL, outcomes=[retried])))
    rec.finish()
    assert rec.stats.duplicates == 3 and rec.stats.forged == 0
    paths = segments(REAL, tmp_path / "records")
    assert [m["trial_id"] for m in recorded(paths)["/trials/request"]] == [
        t.trial_id for t in issued.trials]
    ids = [o.trial_id for o in outcomes.outcomes]
    assert results_of(paths) == [(t, 1) for t in ids] + [(ids[0], 2)]


def test_results_held_for_their_requests_stay_within_their_bound(bus, tmp_path):
    rec = Recorder(bus[0], tmp_path, KEYS, limits=Limits(held_results=4))
    rec.confirm(REAL, None)
    issued, outcomes = es_batch(REAL, 0, 7, random.Random(4))
    first, second = (TrialOutcomes(job_id=REAL, outcomes=outcomes.outcomes[i:j])
                     for i, j in ((0, 3), (3, 7)))
    replay(rec, "result", encode(first))
    replay(rec, "result", encode(second))  # 3 + 4 > 4: dropped, its worker puts it again
    assert rec.sizes()["held_results"] == 3 and rec.stats.unannounced == 4
    replay(rec, "request", encode(issued))
    replay(rec, "result", encode(second))
    rec.finish()
    assert results_of(segments(REAL, tmp_path / "records")) == [
        (o.trial_id, 1) for o in outcomes.outcomes]


def test_a_restarted_recorder_reads_back_what_its_files_hold(bus, tmp_path):
    first = Recorder(bus[0], tmp_path, KEYS)
    first.confirm(REAL, None)
    issued, outcomes = es_batch(REAL, 0, 4, random.Random(1))
    replay(first, "request", encode(issued))
    replay(first, "result", encode(outcomes))
    first.finish()

    second = Recorder(bus[0], tmp_path, KEYS)  # the same data directory, after a restart
    second.confirm(REAL, None)
    replay(second, "result", encode(outcomes))  # a worker puts a batch again
    assert second.stats.duplicates == 4 and second.stats.written == 0
    assert second.sizes()["held_results"] == 0 and second.open_files == 0
    more_issued, more = es_batch(REAL, 4, 2, random.Random(2))
    replay(second, "request", encode(more_issued))
    replay(second, "result", encode(more))
    second.finish()
    paths = segments(REAL, tmp_path / "records")
    assert [p.name for p in paths] == [f"{REAL}.mcap", f"{REAL}.part2.mcap"]
    assert summarize_job(paths)["channels"] == {"/trials/request": 6, "/trials/result": 6}
    assert results_of(paths) == [(o.trial_id, 1) for o in outcomes.outcomes + more.outcomes]


def test_a_kept_batch_is_put_again_when_the_recorder_comes_and_acknowledged_once_written(
        bus, tmp_path):
    """A recorder that never saw a job's announcement asks the orchestrator which of its
    results' trials it issued; the worker's spool empties once the batch is written."""
    issued, outcomes = es_batch(REAL, 0, 5, random.Random(3))
    named = outcomes.model_copy(update={"batch": "b1"})
    spool = Spool()
    redelivery = Redelivery(bus[1], KEYS, "w-bench", spool).start()
    stand_in = StandInOrchestrator(bus[1], KEYS, {REAL}, {REAL: issued.trials[:4]})
    forger = TrialOutcome(job_id=REAL, trial_id="forged-1", worker_id="w-bench",
                          result=NullTrialResult(echo=1))
    try:
        body = encode(named.model_copy(update={"outcomes": [*named.outcomes[:4], forger]}))
        spool.add("b1", REAL, body)
        put(bus[1], KEYS.trial_recordings(REAL), body)  # no recorder is up: nobody hears it
        rec = Recorder(bus[0], tmp_path, KEYS).start()
        try:
            wait_until(lambda: len(spool) == 0, "the batch was put again and acknowledged")
            assert redelivery.resent == 1 and spool.acked == 1
            assert rec.stats.forged == 1 and rec.stats.duplicates == 0
        finally:
            rec.stop()
    finally:
        redelivery.close()
        stand_in.close()
    paths = segments(REAL, tmp_path / "records")
    messages = recorded(paths)
    assert [m["trial_id"] for m in messages["/trials/request"]] == [
        t.trial_id for t in issued.trials[:4]]
    assert results_of(paths) == [(o.trial_id, 1) for o in outcomes.outcomes[:4]]


def test_forged_trial_ids_for_a_real_job_are_counted_and_not_written(stack_factory, caplog):
    st = stack_factory(workers=0, start=False)  # the recorder runs here, the worker comes later
    st.data_dir.mkdir(parents=True, exist_ok=True)
    st.start_router()
    st.start_store()
    st.start_orchestrator()
    st.wait_ready(timeout=60, workers=0)
    records = st.data_dir / "records"
    caplog.set_level(logging.WARNING, logger="services.recorder")
    with open_session(st.endpoint) as session, Client(connect=st.endpoint,
                                                      prefix=st.prefix) as dx:
        rec = Recorder(session, st.data_dir, st.keys).start()
        captured: list[bytes] = []
        try:
            wait_until(lambda: any(r.ok for r in dx.session.liveliness().get(
                st.keys.service("recorder", "*"), timeout=1.0)), "the recorder is up")
            job = dx.submit(NullJob(trials=40, width=8, name="trusted"))
            wait_until(lambda: rec.sizes()["known"] == 1, "the recorder confirmed the job")
            for first in range(0, 500, 100):  # no worker yet: the job cannot end meanwhile
                put(dx.session, st.keys.trial_recordings(job.id), encode(TrialOutcomes(
                    job_id=job.id, outcomes=[
                        TrialOutcome(job_id=job.id, trial_id=f"{job.id}.forged{i}",
                                     worker_id="w-forger", result=NullTrialResult(echo=i))
                        for i in range(first, first + 100)])))
            wait_until(lambda: rec.stats.forged == 500, "the forged results were judged")
            watch = dx.session.declare_subscriber(st.keys.trial_recordings(job.id),
                                                  lambda s: captured.append(s.payload.to_bytes()))
            st.start_worker()
            status = job.wait(timeout=120)
            assert wait_recorded([job.id], records, timeout_s=30)
            watch.undeclare()
            again = decode(TrialOutcomes, captured[0])  # a real batch, put again late
            put(dx.session, st.keys.trial_recordings(job.id), captured[0])
            wait_until(lambda: rec.stats.duplicates == len(again.outcomes),
                       "the batch put again was found recorded")
        finally:
            rec.stop()
    assert status.state == JobState.DONE and status.trials_done == 40
    rows = trial_rows(st.data_dir, job.id)
    paths = segments(job.id, records)
    assert len(paths) == 1  # the batch put again opened no segment
    messages = recorded(paths)
    issued = sorted(r[0] for r in rows)
    assert sorted(m["trial_id"] for m in messages["/trials/request"]) == issued
    assert sorted(t for t, _ in results_of(paths)) == issued  # exactly the issued, once each
    assert rec.stats.forged == 500 and rec.stats.malformed == 0
    said = [r.getMessage() for r in caplog.records if "never issued" in r.getMessage()]
    assert said and all(job.id in line for line in said)  # the job named, and the count
    assert said[-1].endswith(", 500 in all")

