"""CPU per counted trial of each process of the embedded stack while one real job runs.

Starts router, store, orchestrator, recorder and `--workers` workers as processes, runs one
`es_primitive` job of `--generations` generations (three trials each, never stopping early),
and prints, for each process, its CPU time (user + system, from /proc) over the job divided by
the trials counted: what the services cost a real trial, beside the worker's own time, and the
services' and the recorder's CPU as shares of the worker's. Run it with `--record none` or
`sampled` to see what the viewers' recordings add, and with several `--linger-ms` (the
recorder's, alternating `--repeats` times) to compare how it batches its writes.

    .venv/bin/python bench/bench_service_cpu.py [--generations 200] [--workers 1] [--record all]
        [--linger-ms 200 10] [--repeats 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from client import Client
from dexlab.stack import Stack
from schemas.es import EsGoal, EsPrimitiveJob, OptimizerSpec
from schemas.recording import RecordSpec

RECORDS = {"all": RecordSpec(), "sampled": RecordSpec(every_trial=False),
           "none": RecordSpec(hz=0, every_trial=False)}
"""The job's recording: every trial's start and end plus sampled trials (the default), the
sampled trials only, or nothing."""


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process, all its threads."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100.0


def measure(generations: int, workers: int, record: str, port: int,
            linger_ms: float) -> dict[str, float]:
    """CPU ms per counted trial by process name, and the job's wall ms per trial."""
    with tempfile.TemporaryDirectory() as d, Stack(
            Path(d), f"tcp/127.0.0.1:{port}", workers=workers, router_in_process=False,
            recorder_linger_ms=linger_ms) as st, \
            Client(connect=st.endpoint, prefix=st.prefix) as dx:
        warm = dx.submit(EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=2)))
        warm.wait(timeout=120)  # the learner's and executors' modules are imported by now
        before = {name: cpu_s(p.pid) for name, p in st.procs.items()}
        started = time.monotonic()
        job = dx.submit(EsPrimitiveJob(
            goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)), record=RECORDS[record],
            optimizer=OptimizerSpec(max_generations=generations, threshold=-1e-9)))
        status = job.wait(timeout=3600)
        wall = time.monotonic() - started
        time.sleep(1.5)  # the recorder finishes the job's file
        n = status.trials_done
        out = {name: (cpu_s(p.pid) - before[name]) / n * 1000 for name, p in st.procs.items()}
        return {"trials": n, "wall_ms_per_trial": wall / n * 1000, **out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=200)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--record", choices=sorted(RECORDS), nargs="+", default=["all"])
    ap.add_argument("--linger-ms", type=float, nargs="+", default=[200.0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--port", type=int, default=7760)
    args = ap.parse_args()
    for _ in range(args.repeats):
        for record in args.record:
            for linger in args.linger_ms:
                row = measure(args.generations, args.workers, record, args.port, linger)
                cols = ", ".join(f"{k} {v:.2f}" for k, v in row.items() if k != "trials")
                worker = sum(v for k, v in row.items() if k.startswith("worker"))
                services = sum(v for k, v in row.items()
                               if k in ("router", "store", "orchestrator", "recorder"))
                print(f"record {record}, linger {linger:g} ms: {row['trials']:.0f} trials; "
                      f"ms per trial: {cols}; of the worker's CPU: services "
                      f"{services / worker:.3f}, recorder {row['recorder'] / worker:.3f}",
                      flush=True)


if __name__ == "__main__":
    main()
