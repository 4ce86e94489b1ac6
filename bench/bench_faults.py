"""Fault injection (issue 6, item 6): the demo table with 2 workers, one SIGKILLed halfway.

    .venv/bin/python bench/bench_faults.py [--generations 40] [--repeats 1]

Learns the demo's table (2 prototype objects x 4 goals) twice on fresh stacks: once without
faults, once killing one of the two workers when half the baseline's trials are counted (it
is not replaced). Prints both wall times, their ratio, and the trials each counted; the seeded
learner asks the same trials either way, so the counts must agree.
"""

from __future__ import annotations

import argparse
import os
import signal
import sqlite3
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from client import Client
from dexlab.demo import GOALS, PROTOTYPES
from dexlab.stack import Stack
from schemas.es import EsTableJob, OptimizerSpec
from schemas.jobs import JobState


def demo_table(generations: int) -> EsTableJob:
    """The demo's table job (dexlab/demo.py), with a short lease so a lost trial returns fast."""
    return EsTableJob(name="demo table", objects=PROTOTYPES, goals=GOALS, table="demo",
                      optimizer=OptimizerSpec(max_generations=generations), lease_s=5.0)


def learn(spec: EsTableJob, port: int, kill_at: int | None) -> tuple[float, int, int]:
    """Wall time, trials counted and trials re-issued; kill worker-2 at `kill_at` trials."""
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{port}",
                                                   workers=2) as st, \
            Client(connect=st.endpoint) as dx:
        t0 = time.perf_counter()
        job = dx.submit(spec)
        if kill_at is not None:
            while (status := job.status()).trials_done < kill_at and not status.state.final:
                time.sleep(0.02)
            st.kill("worker-2", signal.SIGKILL)
            print(f"  killed worker-2 at {job.status().trials_done} trials, "
                  f"{time.perf_counter() - t0:.1f} s in", flush=True)
        status = job.wait(timeout=3600)
        wall = time.perf_counter() - t0
        if status.state != JobState.DONE:
            raise SystemExit(f"the table job ended {status.state}: {status.error}")
        with sqlite3.connect(st.data_dir / "orchestrator.sqlite") as db:
            reissued = db.execute("SELECT COUNT(*) FROM trials WHERE job_id=? AND attempts>1",
                                  (job.id,)).fetchone()[0]
        return wall, status.trials_done, reissued


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--port", type=int, default=7496)
    args = ap.parse_args()
    spec = demo_table(args.generations)
    ratios = []
    for r in range(args.repeats):
        base_s, base_trials, _ = learn(spec, args.port + 2 * r, None)
        print(f"[{r + 1}] no faults:          {base_s:7.1f} s, {base_trials} trials", flush=True)
        fault_s, fault_trials, reissued = learn(spec, args.port + 2 * r + 1, base_trials // 2)
        print(f"[{r + 1}] a worker killed:    {fault_s:7.1f} s, {fault_trials} trials "
              f"({reissued} re-issued)", flush=True)
        if fault_trials != base_trials:
            print(f"  note: trial counts differ ({fault_trials} vs {base_trials})")
        ratios.append(fault_s / base_s)
        print(f"[{r + 1}] ratio faulted / clean: {ratios[-1]:.2f}x", flush=True)
    print(f"median ratio over {len(ratios)} run(s): {statistics.median(ratios):.2f}x "
          "(2 workers, one killed halfway and not replaced)")


if __name__ == "__main__":
    main()
