"""Recorder cost: the recorder process's CPU seconds per trial, and what forged job ids open.

    .venv/bin/python bench/bench_recorder.py [--batches 1000] [--batch 16] [--forged 300] [--json]

A router and a stand-in orchestrator (a `jobs/**` queryable that knows one job) run in this
process; the recorder runs as its own process (`dexlab recorder`) and its CPU time is read from
/proc. Each batch is what an ES job puts on the bus for `--batch` trials: one `IssuedTrials`,
one `TrialOutcomes` of es_trial-sized outcomes and one progress event. Then `--forged`
well-formed messages for job ids nobody announced arrive; the files they opened are counted.
`--json` prints the figures as one JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from bus import DexlabError, open_session, payload_of, serve
from schemas.codec import decode, encode
from schemas.errors import Error, ErrorCode
from schemas.es import EsTrialRequest, EsTrialResult
from schemas.jobs import JobEvent, JobState, JobStatus, Progress
from schemas.keys import Keys
from schemas.trials import (
    IssuedQuery,
    IssuedReply,
    IssuedTrial,
    IssuedTrials,
    TrialOutcome,
    TrialOutcomes,
)
from services.recorder_files import summarize
from services.router import open_router

ROOT = Path(__file__).resolve().parent.parent
BLOCK = zenoh.CongestionControl.BLOCK


class StandInOrchestrator:
    """A `jobs/**` queryable that answers `jobs/{id}` for the ids in `known` (not_found for
    others) and counts the questions, and `jobs/{id}/trials` from the trials in `issued`: the
    orchestrator as the recorder sees it."""

    def __init__(self, session: zenoh.Session, keys: Keys, known: set[str] | None = None,
                 issued: dict[str, list[IssuedTrial]] | None = None) -> None:
        self.keys = keys
        self.known = set(known or ())
        self.issued = issued if issued is not None else {}
        """Each job's issued trials, by job id (a test may add to it)."""
        self.asked: list[str] = []
        self._queryable = serve(session, f"{keys.prefix}/jobs/**", self._answer)

    def _answer(self, query: zenoh.Query) -> JobStatus | IssuedReply:
        *_, job_id, last = str(query.key_expr).split("/")
        if last == "trials":
            asked = set(decode(IssuedQuery, payload_of(query)).trial_ids)
            return IssuedReply(job_id=job_id, trials=[
                t for t in self.issued.get(job_id, []) if t.trial_id in asked])
        job_id = last
        self.asked.append(job_id)
        if job_id not in self.known:
            raise DexlabError(Error(code=ErrorCode.NOT_FOUND, message=f"no job {job_id!r}"))
        now = time.time()
        return JobStatus(job_id=job_id, kind="es_primitive", state=JobState.RUNNING,
                         created_at=now, updated_at=now)

    def close(self) -> None:
        self._queryable.undeclare()


def es_batch(job_id: str, first: int, n: int, rng: random.Random
             ) -> tuple[IssuedTrials, TrialOutcomes]:
    """`n` es_trial requests and their outcomes, with the float precision numpy's give."""
    ids = [f"{job_id}.t{first + i}" for i in range(n)]
    issued = IssuedTrials(job_id=job_id, trials=[
        IssuedTrial(trial_id=t, seq=first + i, request=EsTrialRequest(
            command=[rng.gauss(0, 0.05) for _ in range(6)], seed=first + i))
        for i, t in enumerate(ids)])
    outcomes = TrialOutcomes(job_id=job_id, outcomes=[
        TrialOutcome(job_id=job_id, trial_id=t, worker_id="w-bench", result=EsTrialResult(
            perception=[rng.uniform(-30, 30) for _ in range(10)],
            true_perception=[rng.uniform(-30, 30) for _ in range(10)],
            hand_config=[rng.uniform(-1, 1) for _ in range(16)],
            grasp_forces=[rng.uniform(0, 2) for _ in range(4)],
            sim_steps=rng.randrange(1000, 5000), wall_s=rng.uniform(0.05, 0.2)))
        for t in ids])
    return issued, outcomes


def event(job_id: str, seq: int, kind: str, state: JobState, done: int = 0) -> JobEvent:
    return JobEvent(job_id=job_id, seq=seq, type=kind, state=state, time=time.time(),
                    progress=Progress(done=done))


def rss_mib(pid: int) -> float:
    """Resident memory of a process (MiB), from /proc."""
    status = Path(f"/proc/{pid}/status").read_text()
    return int(status.split("VmRSS:", 1)[1].split()[0]) / 1024


def cpu_s(pid: int) -> float:
    """User plus system CPU seconds of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_recorder(session: zenoh.Session, endpoint: str, keys: Keys, data: Path,
                   cwd: Path = ROOT) -> subprocess.Popen:
    """`dexlab recorder` (the code under `cwd`) as a process, once its liveliness token is up."""
    with (data / "recorder.log").open("wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "dexlab", "recorder", "--connect",
                                 endpoint, "--prefix", keys.prefix, "--data", str(data)],
                                cwd=cwd, stdout=subprocess.DEVNULL, stderr=err)
    deadline = time.monotonic() + 60
    while not any(r.ok for r in session.liveliness().get(keys.service("recorder", "*"),
                                                         timeout=1.0)):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the recorder did not start; see {data / 'recorder.log'}")
        time.sleep(0.1)
    return proc


def wait_finished(path: Path, timeout: float = 300.0) -> dict:
    """The summary of a recording once its file is finished."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and (summary := summarize(path))["finished"]:
            return summary
        time.sleep(0.1)
    raise TimeoutError(f"{path} was not finished within {timeout} s")


def feed(session: zenoh.Session, keys: Keys, job_id: str, batches: int, batch: int,
         rate: float) -> int:
    """Publish a job's submitted event, `batches` batches at `rate` batches/s, and its done
    event; return the trial count."""
    rng = random.Random(1)
    payloads = []
    for b in range(batches):
        issued, outcomes = es_batch(job_id, b * batch, batch, rng)
        payloads.append((encode(issued), encode(outcomes),
                         encode(event(job_id, b + 2, "progress", JobState.RUNNING, b * batch))))
    session.put(keys.job_events(job_id), encode(event(job_id, 1, "submitted", JobState.QUEUED)),
                congestion_control=BLOCK)
    started = time.monotonic()
    for b, (issued, outcomes, progress) in enumerate(payloads):
        session.put(keys.trial_requests(job_id), issued, congestion_control=BLOCK)
        session.put(keys.trial_recordings(job_id), outcomes, congestion_control=BLOCK)
        session.put(keys.job_events(job_id), progress, congestion_control=BLOCK)
        ahead = started + (b + 1) / rate - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    session.put(keys.job_events(job_id),
                encode(event(job_id, batches + 2, "done", JobState.DONE, batches * batch)),
                congestion_control=BLOCK)
    return batches * batch


def forge(session: zenoh.Session, keys: Keys, count: int, tag: str = "forged") -> list[str]:
    """Well-formed requests, outcomes and events for `count` job ids nobody announced."""
    rng = random.Random(2)
    ids = [f"j-{tag}{i:06d}" for i in range(count)]
    for job_id in ids:
        issued, outcomes = es_batch(job_id, 0, 1, rng)
        session.put(keys.trial_requests(job_id), encode(issued), congestion_control=BLOCK)
        session.put(keys.trial_recordings(job_id), encode(outcomes), congestion_control=BLOCK)
        session.put(keys.job_events(job_id), encode(event(job_id, 1, "started",
                                                          JobState.RUNNING)),
                    congestion_control=BLOCK)
    return ids


def settle(stand_in: StandInOrchestrator, quiet_s: float = 2.0, timeout: float = 60.0) -> None:
    """Wait until the recorder has asked nothing new for `quiet_s`."""
    deadline = time.monotonic() + timeout
    seen, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        if len(stand_in.asked) != seen:
            seen, since = len(stand_in.asked), time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return
        time.sleep(0.1)


def run(batches: int, batch: int, forged: int, rate: float, port: int) -> dict:
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys("dexlab/bench")
    job_id = "j-bench0000001"
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        router = open_router([endpoint])
        session = open_session(endpoint)
        stand_in = StandInOrchestrator(session, keys, {job_id})
        proc = start_recorder(session, endpoint, keys, data)
        try:
            time.sleep(1.0)
            idle0 = cpu_s(proc.pid)
            time.sleep(1.0)
            idle = cpu_s(proc.pid) - idle0
            cpu0, wall0 = cpu_s(proc.pid), time.monotonic()
            trials = feed(session, keys, job_id, batches, batch, rate)
            summary = wait_finished(data / "records" / f"{job_id}.mcap")
            cpu, wall = cpu_s(proc.pid) - cpu0, time.monotonic() - wall0
            rss0 = rss_mib(proc.pid)
            forge(session, keys, forged)
            settle(stand_in)
            opened = [p.name for p in (data / "records").glob("*.mcap")
                      if not p.name.startswith(job_id)]
            rss1 = rss_mib(proc.pid)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
            stand_in.close()
            session.close()
            router.close()
    channels = summary["channels"]
    return {"trials": trials, "batch": batch, "recorder_cpu_s": round(cpu, 3),
            "wall_s": round(wall, 2), "idle_cpu_s_per_s": round(idle, 3),
            "cpu_ms_per_trial": round(1000 * cpu / trials, 4),
            "recorded": {"requests": channels.get("/trials/request", 0),
                         "results": channels.get("/trials/result", 0),
                         "events": channels.get("/job/events", 0)},
            "complete": (channels.get("/trials/request") == trials
                         and channels.get("/trials/result") == trials
                         and channels.get("/job/events") == batches + 2),
            "forged_ids": forged, "forged_files_opened": len(opened),
            "forged_ids_asked": len(set(stand_in.asked) - {job_id}),
            "rss_mib_before_forged": round(rss0, 1), "rss_mib_after_forged": round(rss1, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=16, help="trials per batch")
    ap.add_argument("--forged", type=int, default=300, help="job ids nobody announced")
    ap.add_argument("--rate", type=float, default=500.0, help="batches per second")
    ap.add_argument("--port", type=int, default=7461)
    ap.add_argument("--json", action="store_true", help="one JSON object as the last line")
    args = ap.parse_args()
    out = run(args.batches, args.batch, args.forged, args.rate, args.port)
    print(f"{out['trials']} trials in batches of {out['batch']}: recorder CPU "
          f"{out['recorder_cpu_s']} s in {out['wall_s']} s = {out['cpu_ms_per_trial']} ms/trial "
          f"(idle {out['idle_cpu_s_per_s']} CPU s/s); recorded {out['recorded']}, complete: "
          f"{out['complete']}")
    print(f"{out['forged_ids']} forged job ids: {out['forged_files_opened']} files opened, "
          f"{out['forged_ids_asked']} asked about; recorder RSS {out['rss_mib_before_forged']} "
          f"-> {out['rss_mib_after_forged']} MiB")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
