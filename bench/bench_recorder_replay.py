"""The recorder's CPU per real ES trial, free of the bus: capture one job's messages, replay them.

    .venv/bin/python bench/bench_recorder_replay.py [--generations 200] [--repeats 5] [--profile]

Runs one `es_primitive` job on a stack (one worker, default recording) while this process
subscribes to the three keys the recorder reads, then feeds the captured samples, in their
order, to an in-process `Recorder` (the job marked as confirmed, its status given) `--repeats`
times, each into a fresh data directory. Prints the process CPU per trial of each replay and
their median; `--profile` prints the cumulative profile of one more replay. The same capture
replays the same way, so a change to the recorder or the Foxglove conversion can be compared
on one machine in one run. It also prints how long one captured result batch takes to decode
whole (the recorder's copy) and without its recordings (the orchestrator's).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import tempfile
import time
import timeit
from pathlib import Path
from typing import Any

import zenoh

from client import Client
from dexlab.stack import Stack
from schemas.codec import decode, encode
from schemas.es import EsGoal, EsPrimitiveJob, OptimizerSpec
from schemas.jobs import JobStatus
from schemas.keys import Keys
from schemas.trials import TrialOutcomes
from services.recorder import Recorder
from workers.runtime import without_recording

Sample = tuple[str, str, bytes, int]


def capture(generations: int, port: int) -> tuple[str, JobStatus, int, list[Sample]]:
    """(job id, final status, trials, samples as the recorder's callbacks queue them)."""
    samples: list[Sample] = []
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{port}",
                                                   workers=1) as st, \
            Client(connect=st.endpoint, prefix=st.prefix) as dx:
        k = st.keys

        def keep(channel: str) -> Any:
            return lambda s: samples.append((channel, str(s.key_expr), s.payload.to_bytes(),
                                             time.time_ns()))

        subs = [dx.session.declare_subscriber(key, keep(channel)) for channel, key in (
            ("request", k.all_trial_requests), ("result", k.all_trial_recordings),
            ("event", k.all_job_events))]
        time.sleep(0.5)
        job = dx.submit(EsPrimitiveJob(goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
                                       optimizer=OptimizerSpec(max_generations=generations,
                                                               threshold=-1e-9)))
        status = job.wait(timeout=600)
        time.sleep(0.5)
        for s in subs:
            s.undeclare()
        return job.id, job.status(), status.trials_done, samples


def replay(session: zenoh.Session, job_id: str, status: JobStatus, samples: list[Sample],
           profile: cProfile.Profile | None = None) -> float:
    """Process CPU seconds one in-process recorder spends writing `samples`."""
    with tempfile.TemporaryDirectory() as d:
        rec = Recorder(session, Path(d), Keys())  # never started: this thread writes
        rec.confirm(job_id, status)
        t0 = time.process_time()
        if profile is not None:
            profile.enable()
        for sample in samples:
            rec.ingest(*sample)
        if profile is not None:
            profile.disable()
        cpu = time.process_time() - t0
        rec.finish()
        return cpu


def decode_times(samples: list[Sample]) -> tuple[float, float, int, int]:
    """Median decode time (s) and size of the captured result batches, whole (what the
    recorder reads) and without their recordings (what the orchestrator reads)."""
    whole, counted, sizes, counted_sizes = [], [], [], []
    for _channel, _key, payload, _t in (s for s in samples if s[0] == "result"):
        batch = decode(TrialOutcomes, payload)
        small = encode(TrialOutcomes(job_id=batch.job_id,
                                     outcomes=[without_recording(o) for o in batch.outcomes]))
        for body, times, size in ((payload, whole, sizes), (small, counted, counted_sizes)):
            size.append(len(body))
            times.append(min(timeit.repeat(lambda b=body: decode(TrialOutcomes, b),
                                           number=20, repeat=3)) / 20)
    return (statistics.median(whole), statistics.median(counted),
            int(statistics.median(sizes)), int(statistics.median(counted_sizes)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--port", type=int, default=7880)
    args = ap.parse_args()
    job_id, status, trials, samples = capture(args.generations, args.port)
    counts = {c: sum(s[0] == c for s in samples) for c in ("request", "result", "event")}
    print(f"captured {len(samples)} samples of {trials} trials: {counts}")
    whole, counted, size, counted_size = decode_times(samples)
    print(f"a result batch decodes in {whole * 1e6:.0f} us whole ({size} bytes, the "
          f"recorder's) and {counted * 1e6:.0f} us without its recordings ({counted_size} "
          "bytes, the orchestrator's)")
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:  # the replayed recorder's verifier is never asked
        per_trial = [replay(session, job_id, status, samples) / trials * 1e3
                     for _ in range(args.repeats)]
        print("recorder CPU per trial, each replay: "
              + " ".join(f"{v:.3f}" for v in per_trial) + " ms")
        print(f"median {statistics.median(per_trial):.3f} ms per trial")
        if args.profile:
            prof = cProfile.Profile()
            replay(session, job_id, status, samples, prof)
            pstats.Stats(prof).sort_stats("cumulative").print_stats(30)


if __name__ == "__main__":
    main()
