"""The size of a job's MCAP recording per 1,000 ES trials, with the default recording settings.

    .venv/bin/python bench/bench_recording_size.py [--generations 100] [--hz 25] [--ends-only]
        [--rounds 7]

Runs one `es_primitive` job (modified ES, threshold 0 so it runs every generation: 3 trials a
generation and the final measurement) through an embedded stack with two workers, then divides
the size of the job's MCAP files by its trials, and prints each channel's share (its messages'
uncompressed bytes) to show where the size goes. `--hz` and `--ends-only` (no start and end for
the trials that are not sampled) set the job's `record` options. Then the executor's CPU time
per trial (median of `--rounds` rounds of 100 commands, interleaved) with nothing recorded, the
start and end only, and a full stream at `--hz`, with each result's size on the bus and the
CPU time to validate it (the orchestrator's share).
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from mcap.reader import make_reader

from client import Client
from dexlab.stack import Stack
from schemas.codec import decode, encode
from schemas.es import EsPrimitiveJob, EsTrialRequest, OptimizerSpec
from schemas.jobs import JobState
from schemas.recording import RecordRequest, RecordSpec
from schemas.trials import TrialOutcome, TrialOutcomes
from services.recorder_files import summarize_job
from services.segments import segments
from workers.executors.es import EsTrialExecutor


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def channel_bytes(paths: list[Path]) -> dict[str, int]:
    """Uncompressed message bytes per topic over a job's segment files."""
    out: dict[str, int] = {}
    for path in paths:
        with path.open("rb") as f:
            for _s, channel, message in make_reader(f).iter_messages():
                out[channel.topic] = out.get(channel.topic, 0) + len(message.data)
    return out


def executor_cost(hz: float, rounds: int) -> dict[str, tuple[float, int, float]]:
    """By what an es_trial records: the executor's median CPU ms per trial (the same 100
    commands each time), and its result's bytes on the bus and CPU us to validate it (what the
    orchestrator pays per trial, in batches of 32)."""
    rng = np.random.default_rng(0)
    plain = [EsTrialRequest(command=rng.uniform(-0.1, 0.1, 6).tolist(), seed=i)
             for i in range(100)]
    kinds = {"nothing": None, "start and end": RecordRequest(), f"{hz:g} Hz": RecordRequest(hz=hz)}
    requests = {k: [r.model_copy(update={"record": v}) for r in plain] for k, v in kinds.items()}
    ex = EsTrialExecutor()
    ex.run(plain[0])
    times: dict[str, list[float]] = {k: [] for k in kinds}
    for _ in range(rounds):
        for kind, reqs in requests.items():
            t0 = time.process_time()
            for r in reqs:
                ex.run(r)
            times[kind].append((time.process_time() - t0) / len(reqs) * 1e3)
    out = {}
    for kind, reqs in requests.items():
        batch = encode(TrialOutcomes(job_id="j", outcomes=[
            TrialOutcome(job_id="j", trial_id=f"t{i}", worker_id="w", result=ex.run(r))
            for i, r in enumerate(reqs[:32])]))
        t0 = time.process_time()
        for _ in range(20):
            decode(TrialOutcomes, batch)
        decode_us = (time.process_time() - t0) / 20 / 32 * 1e6
        out[kind] = (statistics.median(times[kind]), len(batch) // 32, decode_us)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--generations", type=int, default=100)
    ap.add_argument("--hz", type=float, default=RecordSpec().hz)
    ap.add_argument("--ends-only", action="store_true",
                    help="record only the sampled trials (record.every_trial = false)")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    spec = EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=args.generations,
                                                  threshold=0.0),
                          record=RecordSpec(hz=args.hz, every_trial=not args.ends_only))
    with tempfile.TemporaryDirectory() as tmp:
        st = Stack(data_dir=Path(tmp) / "data", endpoint=f"tcp/127.0.0.1:{free_port()}",
                   workers=2, prefix="dexlab/size").start()
        try:
            with Client(connect=st.endpoint, prefix=st.prefix, timeout=30) as dx:
                status = dx.submit(spec).wait(timeout=600)
            if status.state != JobState.DONE:
                raise SystemExit(f"the job ended {status.state}: {status.error}")
            records = st.data_dir / "records"
            st.stop()  # the recorder finishes every file
            paths = segments(status.job_id, records)
            summary = summarize_job(paths)
            size = sum(p.stat().st_size for p in paths)
            per_topic = channel_bytes(paths)
        finally:
            st.stop()
    trials = status.trials_done
    print(f"es_primitive, {args.generations} generations, record hz {args.hz:g}, "
          f"every trial's start and end: {not args.ends_only}")
    print(f"trials {trials}, messages {summary['messages']}, files {len(paths)}, "
          f"MCAP {size / 1e6:.2f} MB")
    print(f"per 1,000 trials: {size / trials * 1000 / 1e6:.2f} MB")
    raw = sum(per_topic.values())
    for topic, n in sorted(per_topic.items(), key=lambda kv: -kv[1]):
        print(f"  {topic:22s} {n / 1e6:7.2f} MB uncompressed ({100 * n / raw:4.1f}%), "
              f"{summary['channels'][topic]} messages")
    print("es_trial by what it records: executor CPU (median), result on the bus, validating it")
    for kind, (ms, size, us) in executor_cost(args.hz, args.rounds).items():
        print(f"  {kind:14s} {ms:.2f} ms, {size} bytes, {us:.0f} us")


if __name__ == "__main__":
    main()
