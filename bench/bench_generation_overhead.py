"""Where the bus's cost per ES trial goes: the trial itself, or the round trip between generations.

    .venv/bin/python bench/bench_generation_overhead.py [--generations 60]

Runs the same `es_primitive` job (+25 mm in x) in a local loop and through a stack with one
worker, and reads back from the job's recording the executor's own wall time of every trial
(`wall_s`, set by the worker). If the worker's trials take as long as the local loop's, the
difference is the round trip between generations (results to the orchestrator, tell and ask,
new leases back), not the physics.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from mcap.reader import make_reader

from client import Client
from dexlab.stack import Stack
from orchestrator.learners.es import EsPrimitiveLearner
from orchestrator.local import run_local
from schemas.es import EsGoal, EsPrimitiveJob, EsTrialRequest, OptimizerSpec
from schemas.trials import TrialRequest, TrialResult
from workers.executors.es import EsTrialExecutor


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--port", type=int, default=7791)
    args = ap.parse_args()
    job = EsPrimitiveJob(goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
                         optimizer=OptimizerSpec(max_generations=args.generations,
                                                 threshold=-1e-9))
    ex = EsTrialExecutor()
    ex.run(EsTrialRequest())  # compile and grasp once, as a warm worker has
    walls: list[float] = []

    def timed(req: TrialRequest) -> TrialResult:
        t0 = time.perf_counter()
        result = ex.run(req)
        walls.append(time.perf_counter() - t0)
        return result

    learner = EsPrimitiveLearner.create(job, {})
    t0 = time.perf_counter()
    run_local(learner, timed)
    local = (time.perf_counter() - t0) / learner.result()["trials"]
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{args.port}",
                                                   workers=1) as st, \
            Client(connect=st.endpoint) as dx:
        dx.submit(EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=2))).wait(timeout=120)
        t0 = time.perf_counter()
        status = dx.submit(job).wait(timeout=600)
        bus = (time.perf_counter() - t0) / status.trials_done
        time.sleep(2.0)  # the recorder finishes the file after the final event
        worker_walls = []
        for path in sorted((Path(d) / "records").glob(f"{status.job_id}*.mcap")):
            with path.open("rb") as f:
                for _, _, message in make_reader(f).iter_messages(topics=["/trials/result"]):
                    worker_walls.append(json.loads(message.data)["result"]["wall_s"])
    per_gen = 3 * (bus - statistics.median(worker_walls))
    print(f"local loop: {local * 1e3:.2f} ms/trial, executor median "
          f"{statistics.median(walls) * 1e3:.2f} ms")
    print(f"through the bus: {bus * 1e3:.2f} ms/trial, the worker's executor median "
          f"{statistics.median(worker_walls) * 1e3:.2f} ms ({len(worker_walls)} results)")
    print(f"bus / local: {bus / local:.2f}x; about {per_gen * 1e3:.1f} ms a generation outside "
          "the worker's trials")


if __name__ == "__main__":
    main()
