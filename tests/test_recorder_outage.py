"""A recorder SIGKILLed mid-job and started again a few seconds later loses no recording: the
workers kept every batch it had not acknowledged and put them again when its token came back,
and the new recorder asked the orchestrator about the trials issued while it was down. Back
after its job ended, it learns the end from the orchestrator's status and finishes the file."""

from __future__ import annotations

import json
import random
import signal
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from mcap.reader import NonSeekingReader

from bench.bench_recorder import StandInOrchestrator, es_batch
from bus import open_session
from client import Client
from schemas.codec import encode
from schemas.jobs import JobState
from schemas.null import NullJob
from services.recorder import Limits, Recorder
from services.recorder_files import summarize, summarize_job
from services.router import open_router
from services.segments import segments
from tests.test_faults import until
from tests.test_jobs_bus import trial_rows
from tests.test_recorder import KEYS, REAL, put, recorded, send_event


def test_a_recorder_down_mid_job_loses_no_trial_of_the_recording(stack_factory):
    st = stack_factory(processes=("recorder",), workers=1)
    records = st.data_dir / "records"
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=300, width=16, sleep_s=0.005, name="outage"))
        until(lambda: segments(job.id, records), 60, "the recorder never started the job's file")
        st.kill("recorder", signal.SIGKILL)  # mid-job: it confirmed the job and began writing
        down_at = job.status().trials_done
        until(lambda: job.status().trials_done >= down_at + 60, 60,
              "no trial ran while the recorder was down")
        st.kill("worker-1", signal.SIGSTOP)  # the job cannot end before the recorder is back
        try:
            st.start_recorder()
            until(lambda: any(r.ok for r in dx.session.liveliness().get(
                st.keys.service("recorder", "*"), timeout=1.0)), 60, "the recorder is back")
        finally:
            st.kill("worker-1", signal.SIGCONT)
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE and status.trials_done == 300

        until(lambda: last_finished(job.id, records), 30,
              "the new recorder never finished the job's file")
    check_recording(st.data_dir, job.id, 300)


def test_a_recorder_back_after_its_job_ended_finishes_the_whole_recording(stack_factory):
    st = stack_factory(processes=("recorder",), workers=1)
    records = st.data_dir / "records"
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        job = dx.submit(NullJob(trials=200, width=16, sleep_s=0.005, name="ended"))
        until(lambda: segments(job.id, records), 60, "the recorder never started the job's file")
        st.kill("recorder", signal.SIGKILL)
        status = job.wait(timeout=120)  # its final event is put while no recorder is up
        assert status.state == JobState.DONE and status.trials_done == 200
        st.start_recorder()
        # well within the 30 s after which an idle file is finished anyway
        until(lambda: last_finished(job.id, records), 20,
              "the new recorder never finished the job's file")
    check_recording(st.data_dir, job.id, 200)
    last = summarize(segments(job.id, records)[-1])
    assert last["final_state"] == "done" and last["channels"]["/job/events"] == 1


class SlowToAnswer(StandInOrchestrator):
    """The stand-in orchestrator, answering `jobs/{id}/trials` only once `answer` is set (an
    orchestrator slow to say what a recorder back from an outage missed)."""

    def __init__(self, session: zenoh.Session, *args: Any) -> None:
        self.asked_trials, self.answer = threading.Event(), threading.Event()
        super().__init__(session, *args)

    def _answer(self, query: zenoh.Query) -> Any:
        if str(query.key_expr).endswith("/trials"):
            self.asked_trials.set()
            self.answer.wait(30)
        return super()._answer(query)


def test_a_job_that_ends_while_its_results_await_the_orchestrator_is_finished_with_them(
        endpoint, tmp_path):
    issued, outcomes = es_batch(REAL, 0, 4, random.Random(5))
    router = open_router([endpoint])
    for_recorder, for_test = open_session(endpoint), open_session(endpoint)
    stand_in = SlowToAnswer(for_test, KEYS, {REAL}, {REAL: issued.trials})
    rec = Recorder(for_recorder, tmp_path, KEYS, limits=Limits(
        final_grace_s=0.1, early_s=0.0, flush_s=0.05, linger_s=0.0, verify_timeout_s=30.0))
    try:
        rec.start()
        put(for_test, KEYS.trial_recordings(REAL), encode(outcomes))  # their requests missed
        assert stand_in.asked_trials.wait(30), "the recorder never asked about the trials"
        send_event(for_test, REAL, 9, JobState.DONE)
        until(lambda: rec.stats.written == 1, 30, "the final event was written")
        time.sleep(1.0)  # ten times the grace: the file waits for the answer, not for it
        assert rec.sizes()["finishing"] == 1 and rec.open_files == 1
        stand_in.answer.set()
        until(lambda: rec.sizes()["finishing"] == 0, 30, "the job's file was finished")
        assert rec.open_files == 0 and rec.stats.unannounced == 0
    finally:
        stand_in.answer.set()
        rec.stop()
        stand_in.close()
        for_test.close()
        for_recorder.close()
        router.close()
    messages = recorded(segments(REAL, tmp_path / "records"))
    assert [m["trial_id"] for m in messages["/trials/request"]] == [
        t.trial_id for t in issued.trials]
    assert [m["trial_id"] for m in messages["/trials/result"]] == [
        o.trial_id for o in outcomes.outcomes]
    assert [m["state"] for m in messages["/job/events"]] == ["done"]


def last_finished(job_id: str, records: Path) -> bool:
    """Whether the new recorder finished a file of its own for the job."""
    paths = segments(job_id, records)
    return len(paths) > 1 and summarize(paths[-1])["finished"]


def check_recording(data_dir: Path, job_id: str, trials: int) -> None:
    """The job's files hold each of its `trials` trials' request and result once, and its
    end."""
    rows = trial_rows(data_dir, job_id)
    assert len(rows) == trials and all(r[1] in ("done", "failed") for r in rows)
    paths = segments(job_id, data_dir / "records")
    summary = summarize_job(paths)
    assert summary["final_state"] == "done"
    assert not summary["files"][0]["finished"]  # the killed recorder's file, as far as it got
    assert summary["channels"]["/trials/request"] == len(rows)  # each request once
    got = results(paths)
    assert {trial for trial, _ in got} == {r[0] for r in rows}  # every counted trial ...
    assert len(got) == len(set(got)) == summary["channels"]["/trials/result"]  # ... once


def results(paths: list[Path]) -> list[tuple[str, int]]:
    """(trial id, attempt) of every result in a job's segment files, an unfinished one read
    as far as it goes."""
    out = []
    for path in paths:
        with path.open("rb") as f:
            try:
                for _s, _c, message in NonSeekingReader(f).iter_messages(
                        topics=["/trials/result"], log_time_order=False):
                    item = json.loads(message.data)
                    out.append((item["trial_id"], item["attempt"]))
            except Exception:  # a killed recorder's file ends in the middle of a record
                pass
    return out
