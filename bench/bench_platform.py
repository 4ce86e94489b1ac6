"""Platform benchmarks (issue 2, item 11): the bus's cost per trial, 1 vs 2 workers, store lookups.

    .venv/bin/python bench/bench_platform.py [--generations 100] [--lookups 2000]

Prints medians and ratios measured in this one run (the machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bus import request
from client import Client
from orchestrator.learners.es import EsPrimitiveLearner
from orchestrator.local import run_local
from schemas.es import (
    EsGoal,
    EsLookupQuery,
    EsPrimitiveData,
    EsPrimitiveJob,
    EsTableJob,
    EsTrialRequest,
    ObjectSpec,
    OptimizerSpec,
)
from schemas.store import Primitive, Provenance, PutReply
from services.stack import Stack
from workers.executors.es import EsTrialExecutor


def in_process_trial_s(generations: int) -> float:
    """Wall time per trial of the same es_primitive job in a local loop (no bus, one process)."""
    ex = EsTrialExecutor()
    ex.run(EsTrialRequest())  # compile and grasp once, as a warm worker has
    learner = EsPrimitiveLearner.create(_primitive_job(generations), {})
    t0 = time.perf_counter()
    run_local(learner, ex.run)
    return (time.perf_counter() - t0) / learner.result()["trials"]


def _primitive_job(generations: int) -> EsPrimitiveJob:
    """The benchmark's job: +25 mm in x for exactly `generations` generations."""
    return EsPrimitiveJob(goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
                          optimizer=OptimizerSpec(max_generations=generations, threshold=-1e-9))


def bus_trial_s(workers: int, generations: int, port: int, table: bool = False
                ) -> tuple[float, int]:
    """Wall time per trial through the bus with `workers` workers: an es_primitive job (3
    trials a generation), or with `table` a 2 x 2 es_table job (12 independent trials)."""
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{port}",
                                                   workers=workers) as st, \
            Client(connect=st.endpoint) as dx:
        warm = dx.submit(EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=2)))
        warm.wait(timeout=120)
        prim = _primitive_job(generations)
        spec = (EsTableJob(objects=[ObjectSpec(), ObjectSpec(size_mm=(60, 50, 40))],
                           goals=[prim.goal, EsGoal(pose=(0, 25, 0, 0, 0, 0))],
                           optimizer=prim.optimizer) if table else prim)
        t0 = time.perf_counter()
        status = dx.submit(spec).wait(timeout=600)
        wall = time.perf_counter() - t0
        return wall / status.trials_done, status.trials_done


def lookup_latency(n: int, port: int) -> tuple[float, float, float]:
    """p50 and p99 latency (ms) and throughput (1/s) of ES table lookups from one client."""
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{port}",
                                                   workers=0) as st, \
            Client(connect=st.endpoint) as dx:
        for c in range(4):
            for g in range(6):
                prim = Primitive(
                    id=f"b.{c}.{g}", table="bench", quality=-1.0,
                    provenance=Provenance(job_id="bench", job_kind="es_table",
                                          created_at=time.time()),
                    data=EsPrimitiveData(table="bench", object=ObjectSpec(),
                                         hand_config=[0.1 * c] * 16, goal=[5.0 * g, 0, 0, 0, 0, 0],
                                         command=[0.01 * g] * 6, final_perception=[0.0] * 10,
                                         f=-1.0, generations=1, trials=3, reached=True))
                request(dx.session, dx.keys.store("put"), prim, PutReply)
        q = EsLookupQuery(table="bench", hand_config=[0.15] * 16, goal=[7.0, 0, 0, 0, 0, 0])
        times = []
        t_all = time.perf_counter()
        for _ in range(n):
            t0 = time.perf_counter()
            dx.store.lookup(q)
            times.append(time.perf_counter() - t0)
        total = time.perf_counter() - t_all
    times.sort()
    return times[len(times) // 2] * 1e3, times[int(len(times) * 0.99)] * 1e3, n / total


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--generations", type=int, default=100)
    ap.add_argument("--lookups", type=int, default=2000)
    ap.add_argument("--port", type=int, default=7490)
    args = ap.parse_args()
    local = in_process_trial_s(args.generations)
    one, n1 = bus_trial_s(1, args.generations, args.port)
    t1, m1 = bus_trial_s(1, args.generations // 2, args.port + 1, table=True)
    t2, m2 = bus_trial_s(2, args.generations // 2, args.port + 2, table=True)
    p50, p99, rate = lookup_latency(args.lookups, args.port + 3)
    print(f"es_primitive in a local loop:           {local * 1e3:7.2f} ms/trial")
    print(f"es_primitive through the bus, 1 worker: {one * 1e3:7.2f} ms/trial ({n1} trials)")
    print(f"bus cost per trial (bus / in-process):  {one / local:6.2f}x")
    print(f"es_table, 1 worker:                     {t1 * 1e3:7.2f} ms/trial ({m1} trials)")
    print(f"es_table, 2 workers:                    {t2 * 1e3:7.2f} ms/trial ({m2} trials)")
    print(f"throughput 2 workers / 1 worker:        {t1 / t2:6.2f}x")
    print(f"store ES lookup: p50 {p50:.2f} ms, p99 {p99:.2f} ms, {rate:.0f} lookups/s (1 client)")


if __name__ == "__main__":
    main()
