"""The recorder on a real router: only announced jobs are recorded, hostile samples are dropped,
at most `max_open` files are open, and every trial of real jobs lands in the jobs' segments."""

from __future__ import annotations

import json
import os
import random
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from mcap.reader import make_reader

from bench.bench_recorder import StandInOrchestrator, es_batch, event, forge
from bus import open_session
from bus.shards import Shard
from client import Client
from dexlab.cli import main as cli
from schemas.codec import encode
from schemas.jobs import JobEvent, JobState
from schemas.keys import Keys
from schemas.null import NullJob
from services.recorder import Limits, Recorder
from services.recorder_files import summarize_job
from services.segments import segments

KEYS = Keys("dexlab/rec")
REAL = "j-real0000001"


def wait_until(condition: Callable[[], bool], what: str, timeout: float = 30.0) -> None:
    """Poll `condition` until it holds; fail the test (not a timing assertion) if it never does."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.02)


@pytest.fixture
def recording(bus, tmp_path) -> Iterator[Callable[..., tuple[Recorder, StandInOrchestrator]]]:
    """Start a recorder (with the given options) beside a stand-in orchestrator knowing REAL."""
    made: list[tuple[Recorder, StandInOrchestrator]] = []

    def make(known: set[str] | None = None, **kw) -> tuple[Recorder, StandInOrchestrator]:
        stand_in = StandInOrchestrator(bus[1], KEYS, {REAL} if known is None else known)
        rec = Recorder(bus[0], tmp_path, KEYS, **kw).start()
        made.append((rec, stand_in))
        time.sleep(0.3)  # the subscriptions reach the router
        return rec, stand_in

    yield make
    for rec, stand_in in made:
        rec.stop()
        stand_in.close()


def put(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def send_trials(session: zenoh.Session, job_id: str, first: int, n: int) -> None:
    issued, outcomes = es_batch(job_id, first, n, random.Random(first))
    put(session, KEYS.trial_requests(job_id), encode(issued))
    put(session, KEYS.trial_recordings(job_id), encode(outcomes))


def send_event(session: zenoh.Session, job_id: str, seq: int, state: JobState) -> None:
    kind = "done" if state == JobState.DONE else "progress"
    put(session, KEYS.job_events(job_id), encode(event(job_id, seq, kind, state)))


def recorded(paths: list[Path]) -> dict[str, list[dict]]:
    """Every message of a job's segment files, decoded, by topic."""
    out: dict[str, list[dict]] = {}
    for path in paths:
        with path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def test_forged_job_ids_open_no_file_and_the_recorder_stays_bounded(recording, bus, tmp_path):
    rec, stand_in = recording(limits=Limits(unknown_ids=100, verifying=16,
                                            held_bytes_per_job=64 << 10, held_bytes=256 << 10))
    forged = forge(bus[1], KEYS, 300)  # a request, an outcome and an event for each
    wait_until(lambda: rec.stats.processed == 900 and rec.sizes()["verifying"] == 0,
               "the recorder handled every forged sample")
    assert list((tmp_path / "records").iterdir()) == []
    assert rec.peak_open_files == 0 and rec.stats.written == 0
    assert rec.stats.unannounced == 900 and rec.stats.malformed == 0
    sizes = rec.sizes()
    assert sizes["known"] == 0 and sizes["held_bytes"] == 0
    assert 0 < sizes["unknown"] <= 100  # asked and remembered, within its bound
    assert stand_in.asked and set(stand_in.asked) <= set(forged)

    (denied,) = forge(bus[1], KEYS, 1, tag="denied")  # one denied id is asked about once
    wait_until(lambda: rec.stats.processed == 903 and rec.sizes()["verifying"] == 0, "denied")
    assert stand_in.asked.count(denied) == 1
    for _ in range(20):
        send_event(bus[1], denied, 2, JobState.RUNNING)
    wait_until(lambda: rec.stats.processed == 923, "the repeats were handled")
    assert stand_in.asked.count(denied) == 1 and rec.stats.unannounced == 923
    assert list((tmp_path / "records").iterdir()) == []

    send_event(bus[1], REAL, 1, JobState.RUNNING)  # an announced job is recorded all the same
    send_trials(bus[1], REAL, 0, 4)
    send_event(bus[1], REAL, 2, JobState.DONE)
    paths = [tmp_path / "records" / f"{REAL}.mcap"]
    wait_until(lambda: paths[0].exists() and summarize_job(paths)["finished"], "REAL recorded")
    assert summarize_job(paths)["channels"] == {
        "/trials/request": 4, "/trials/result": 4, "/job/events": 2}
    assert os.listdir(tmp_path / "records") == [f"{REAL}.mcap"]


def test_malformed_payloads_on_every_key_are_dropped_and_recording_goes_on(recording, bus,
                                                                          tmp_path):
    rec, _ = recording()
    send_event(bus[1], REAL, 1, JobState.RUNNING)
    issued, outcomes = es_batch(REAL, 0, 2, random.Random(0))
    good_outcome = outcomes.model_dump(mode="json")
    nan = json.loads(json.dumps(good_outcome))
    nan["outcomes"][0]["result"]["perception"][0] = float("nan")
    mixed = json.loads(json.dumps(good_outcome))
    mixed["outcomes"][1]["job_id"] = "j-other"
    hostile = [b"", b"not json", b"{", b"[" * 100_000, b"[1, 2]", b"{}", b'"a string"',
               json.dumps({"job_id": REAL}).encode(), json.dumps(nan).encode(),
               json.dumps(mixed).encode(), json.dumps({**good_outcome, "job_id": "j-x"}).encode(),
               encode(event("j-elsewhere", 2, "progress", JobState.RUNNING)),
               json.dumps({**event(REAL, 2, "progress", JobState.RUNNING).model_dump(mode="json"),
                           "type": "exploded"}).encode(),
               b'{"job_id": "' + b"x" * (2 << 20) + b'"}']
    keys = [KEYS.trial_requests(REAL), KEYS.trial_recordings(REAL), KEYS.job_events(REAL)]
    for payload in hostile:
        for key in keys:
            put(bus[1], key, payload)
    too_long = "j" * 300  # no file can be named after it, and no job is
    put(bus[1], KEYS.job_events(too_long), encode(event(too_long, 1, "progress",
                                                        JobState.RUNNING)))
    sent = 1 + 3 * len(hostile) + 1
    wait_until(lambda: rec.stats.processed == sent, "every hostile sample was handled")
    assert rec.stats.malformed == sent - 1

    put(bus[1], KEYS.trial_requests(REAL), encode(issued))  # the recorder is still recording
    put(bus[1], KEYS.trial_recordings(REAL), encode(outcomes))
    send_event(bus[1], REAL, 3, JobState.DONE)
    paths = [tmp_path / "records" / f"{REAL}.mcap"]
    wait_until(lambda: paths[0].exists() and summarize_job(paths)["finished"],
               "the job's file was finished")
    messages = recorded(paths)
    assert [m["trial_id"] for m in messages["/trials/request"]] == [
        t.trial_id for t in issued.trials]
    assert [m["trial_id"] for m in messages["/trials/result"]] == [
        o.trial_id for o in outcomes.outcomes]
    assert [JobEvent.model_validate(m).seq for m in messages["/job/events"]] == [1, 3]
    assert os.listdir(tmp_path / "records") == [f"{REAL}.mcap"]


def test_beyond_max_open_the_least_recent_file_is_finished_and_a_new_segment_starts(
        recording, bus, tmp_path, capsys):
    jobs = ["j-a", "j-b", "j-c"]
    rec, _ = recording(known=set(jobs), max_open=2)
    done = 0
    for job in jobs:  # announced first, so the interleaving below is what reaches the files
        send_event(bus[1], job, 1, JobState.RUNNING)
        done += 1
        wait_until(lambda d=done: rec.stats.processed == d and rec.sizes()["known"] == d,
                   "the job was confirmed")
    for round_ in range(3):
        for job in jobs:
            send_trials(bus[1], job, round_ * 4, 4)
            done += 2
            wait_until(lambda d=done: rec.stats.processed == d, "the batch was handled")
            assert rec.open_files <= 2
    for job in jobs:
        send_event(bus[1], job, 2, JobState.DONE)
    wait_until(lambda: rec.open_files == 0 and rec.sizes()["finishing"] == 0, "all finished")
    assert rec.peak_open_files == 2

    for job in jobs:
        paths = segments(job, tmp_path / "records")
        assert len(paths) >= 3  # every round reopened the job's file
        assert [p.name for p in paths] == [f"{job}.mcap"] + [
            f"{job}.part{n}.mcap" for n in range(2, len(paths) + 1)]
        assert segments(paths[1], tmp_path / "records") == paths  # any segment names the job
        summary = summarize_job(paths)
        assert summary["finished"] and summary["final_state"] == "done"
        assert summary["job_id"] == job and summary["segments"] == len(paths)
        assert summary["channels"] == {"/job/events": 2, "/trials/request": 12,
                                       "/trials/result": 12}
        seqs = [m["seq"] for m in recorded(paths)["/trials/request"]]
        assert seqs == list(range(12))  # segments in order hold the trials in order
        cli(["record", "show", job, "--data", str(tmp_path)])
        shown = json.loads(capsys.readouterr().out)
        assert shown["channels"] == summary["channels"]
        assert [f["file"] for f in shown["files"]] == [str(p) for p in paths]


def test_an_idle_file_is_finished_and_the_next_message_starts_a_segment(recording, bus,
                                                                        tmp_path):
    rec, _ = recording(idle_s=0.3, limits=Limits(flush_s=0.1))
    send_trials(bus[1], REAL, 0, 3)
    wait_until(lambda: rec.stats.written == 6, "the first batch was written")
    wait_until(lambda: rec.open_files == 0, "the idle file was finished")
    first = tmp_path / "records" / f"{REAL}.mcap"
    assert summarize_job([first])["finished"]
    send_trials(bus[1], REAL, 3, 3)
    send_event(bus[1], REAL, 1, JobState.DONE)
    paths = [first, tmp_path / "records" / f"{REAL}.part2.mcap"]
    wait_until(lambda: paths[1].exists() and summarize_job(paths)["finished"], "part 2 ended")
    assert segments(REAL, tmp_path / "records") == paths
    assert summarize_job(paths)["channels"] == {"/trials/request": 6, "/trials/result": 6,
                                                "/job/events": 1}


class _Counted:
    """A file opened for writing, passed through, whose close is counted."""

    def __init__(self, f: Any, counter: _OpenRecords) -> None:
        self._f, self._counter = f, counter

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)

    def close(self) -> None:
        if not self._f.closed:
            self._counter.closed()
        self._f.close()


class _OpenRecords:
    """Counts exactly how many MCAP files in `directory` this process has open for writing at
    once: `Path.open` for writing there returns the file wrapped so that its close is counted
    too (the recorder runs in the test's process)."""

    def __init__(self, directory: Path, monkeypatch: pytest.MonkeyPatch) -> None:
        self.now = self.most = 0
        self._lock = threading.Lock()
        real = Path.open

        def counted(path: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            f = real(path, mode, *args, **kwargs)
            if "w" not in mode or path.suffix != ".mcap" or path.parent != directory:
                return f
            with self._lock:
                self.now += 1
                self.most = max(self.most, self.now)
            return _Counted(f, self)

        monkeypatch.setattr(Path, "open", counted)

    def closed(self) -> None:
        with self._lock:
            self.now -= 1


def test_three_real_jobs_through_two_open_files_record_every_trial_and_event(stack_factory,
                                                                          monkeypatch):
    st = stack_factory(workers=2, start=False)  # everything but the recorder, which runs here
    st.data_dir.mkdir(parents=True, exist_ok=True)
    st.start_router()
    st.start_store()
    st.start_orchestrator()
    for _ in range(st.workers):
        st.start_worker()
    st.wait_ready(timeout=60)
    records = st.data_dir / "records"
    with open_session(st.endpoint) as session, Client(connect=st.endpoint,
                                                      prefix=st.prefix) as dx:
        rec = Recorder(session, st.data_dir, st.keys, max_open=2).start()
        seen: dict[str, set[int]] = {}
        watch = session.declare_subscriber(st.keys.all_job_events, lambda s: seen.setdefault(
            str(s.key_expr).split("/")[-2], set()).add(json.loads(s.payload.to_bytes())["seq"]))
        time.sleep(0.3)
        fds = _OpenRecords(records, monkeypatch)
        try:
            jobs = [dx.submit(NullJob(trials=200, width=8, sleep_s=0.002, name=f"n{i}"))
                    for i in range(3)]
            statuses = [job.wait(timeout=180) for job in jobs]
            wait_until(lambda: all(summarize_job(segments(j.id, records))["finished"]
                                   and summarize_job(segments(j.id, records))["final_state"]
                                   == "done" for j in jobs), "every job's record ended", 60)
        finally:
            watch.undeclare()
            rec.stop()
    assert all(s.state == JobState.DONE and s.trials_done == 200 for s in statuses)
    assert fds.most == rec.peak_open_files <= 2  # three jobs at once through two open files
    assert fds.now == rec.open_files == 0
    assert rec.stats.malformed == 0 and rec.stats.queue_full == 0
    for job in jobs:
        messages = recorded(segments(job.id, records))
        requested = [m["trial_id"] for m in messages["/trials/request"]]
        assert len(requested) == len(set(requested)) == 200
        assert {m["trial_id"] for m in messages["/trials/result"]} == set(requested)
        events = [JobEvent.model_validate(m) for m in messages["/job/events"]]
        assert {e.job_id for e in events} == {job.id}
        assert sorted(e.seq for e in events) == sorted(seen[job.id])
        assert max(events, key=lambda e: e.seq).type == "done"


def test_two_recorder_shards_each_write_only_the_jobs_they_own(stack_factory):
    st = stack_factory(workers=1, recorders=2)
    records = st.data_dir / "records"
    with Client(connect=st.endpoint, prefix=st.prefix) as dx:
        jobs = [dx.submit(NullJob(trials=30, width=8, name=f"n{i}")) for i in range(3)]
        while len({Shard.of(j.id, 2) for j in jobs}) < 2:  # make sure both shards own jobs
            jobs.append(dx.submit(NullJob(trials=30, width=8)))
        assert all(job.wait(timeout=120).state == JobState.DONE for job in jobs)
        wait_until(lambda: all(summarize_job(segments(j.id, records))["finished"]
                               and summarize_job(segments(j.id, records))["final_state"]
                               == "done" for j in jobs), "every job's record ended", 60)
    for job in jobs:
        summary = summarize_job(segments(job.id, records))
        assert summary["segments"] == 1  # the other shard started no file of its own
        assert summary["files"][0]["recorder_shard"] == Shard(Shard.of(job.id, 2), 2).name
        results = recorded(segments(job.id, records))["/trials/result"]
        assert len({m["trial_id"] for m in results}) == 30


def test_captured_samples_replay_into_a_recorder_that_was_never_started(bus, tmp_path):
    rec = Recorder(bus[0], tmp_path, KEYS)  # no threads: this test's thread writes
    issued, outcomes = es_batch(REAL, 0, 3, random.Random(0))
    rec.confirm(REAL, None)
    for channel, key, body in [
            ("request", KEYS.trial_requests(REAL), encode(issued)),
            ("result", KEYS.trial_recordings(REAL), encode(outcomes)),
            ("event", KEYS.job_events(REAL), encode(event(REAL, 1, "done", JobState.DONE)))]:
        rec.ingest(channel, key, body, time.time_ns())
    rec.ingest("event", KEYS.job_events("j-forged00001"),
               encode(event("j-forged00001", 1, "done", JobState.DONE)), time.time_ns())
    rec.finish()
    summary = summarize_job(segments(REAL, tmp_path / "records"))
    assert summary["finished"] and summary["final_state"] == "done"
    assert summary["channels"]["/trials/request"] == summary["channels"]["/trials/result"] == 3
    assert rec.stats.processed == 4 and rec.sizes()["verifying"] == 1  # the forged id is held
    assert os.listdir(tmp_path / "records") == [f"{REAL}.mcap"]
