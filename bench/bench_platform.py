"""Platform benchmarks (issue 2, item 11): the bus's cost per trial, 1 vs 2 workers, store lookups.

    .venv/bin/python bench/bench_platform.py [--generations 100] [--repeats 5] [--lookups 2000]
        [--only bus scale lookup] [--warm off neighbours]

Prints medians and ratios measured in this one run (the machines are shared and noisy, and
their speed drifts by 1.5x within minutes here): each comparison runs its two sides in
alternating pairs on one warm stack, and the ratio quoted is the median of the pairs' ratios.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bus import request
from client import Client
from dexlab.stack import Stack
from orchestrator.learners.es import EsPrimitiveLearner
from orchestrator.local import run_local
from schemas.es import (
    EsGoal,
    EsPrimitiveData,
    EsPrimitiveJob,
    EsTableJob,
    EsTrialRequest,
    ObjectSpec,
    OptimizerSpec,
    WarmStart,
)
from schemas.es_lookup import EsLookupQuery
from schemas.store import Primitive, Provenance, PutReply
from workers.executors.es import process_executor


def in_process_trial_s(generations: int) -> float:
    """Wall time per trial of the same es_primitive job in a local loop (no bus, one process),
    on the process's executor (compiled and grasped once, as a warm worker's is)."""
    ex = process_executor()
    ex.run(EsTrialRequest())
    learner = EsPrimitiveLearner.create(_primitive_job(generations), {})
    t0 = time.perf_counter()
    run_local(learner, ex.run)
    return (time.perf_counter() - t0) / learner.result()["trials"]


def _primitive_job(generations: int) -> EsPrimitiveJob:
    """The benchmark's job: +25 mm in x for exactly `generations` generations."""
    return EsPrimitiveJob(goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
                          optimizer=OptimizerSpec(max_generations=generations, threshold=-1e-9))


def _table_job(generations: int, warm: str) -> EsTableJob:
    """2 objects x 2 goals of `generations` generations. Warm starts `off`: 4 independent
    entries, 12 trials a round (the job issue 9's 2-worker target was set on). `neighbours`
    (es_table's default since warm starts came): the second object's entries wait for the
    first's, so only 2 entries run at a time, each a chain of 3-trial generations."""
    prim = _primitive_job(generations)
    return EsTableJob(objects=[ObjectSpec(), ObjectSpec(size_mm=(60, 50, 40))],
                      goals=[prim.goal, EsGoal(pose=(0, 25, 0, 0, 0, 0))],
                      optimizer=prim.optimizer, warm_start=WarmStart(mode=warm))


def _wall_per_trial(dx: Client, spec: EsPrimitiveJob | EsTableJob) -> tuple[float, int]:
    t0 = time.perf_counter()
    status = dx.submit(spec).wait(timeout=600)
    return (time.perf_counter() - t0) / status.trials_done, status.trials_done


@contextmanager
def _warm_stack(port: int) -> Iterator[tuple[Stack, Client]]:
    """A stack with one worker and a client, after a 2-generation job compiled the scene."""
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{port}",
                                                   workers=1) as st, \
            Client(connect=st.endpoint) as dx:
        dx.submit(EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=2))).wait(timeout=120)
        yield st, dx


def bus_cost(generations: int, repeats: int, port: int) -> list[tuple[float, float]]:
    """(local, bus) wall time per trial of the es_primitive job, `repeats` pairs run
    alternately on one warm stack with one worker (the stack idles during the local runs)."""
    pairs = []
    with _warm_stack(port) as (_, dx):
        for _ in range(repeats):
            local = in_process_trial_s(generations)
            pairs.append((local, _wall_per_trial(dx, _primitive_job(generations))[0]))
    return pairs


def scaling(generations: int, repeats: int, port: int,
            warm: str) -> list[tuple[float, float]]:
    """(1 worker, 2 workers) wall time per trial of the 2 x 2 es_table job, `repeats` pairs
    run alternately on one stack: a second worker is started for each 2-worker run and
    stopped after it."""
    pairs = []
    with _warm_stack(port) as (st, dx):
        for _ in range(repeats):
            one = _wall_per_trial(dx, _table_job(generations, warm))[0]
            st.start_worker("worker-2")
            st.wait_ready(workers=2)
            dx.submit(EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=2))).wait(
                timeout=120)  # both workers have compiled the scene
            two = _wall_per_trial(dx, _table_job(generations, warm))[0]
            st.kill("worker-2", signal.SIGTERM)
            del st.procs["worker-2"]
            pairs.append((one, two))
    return pairs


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


def _compare(pairs: list[tuple[float, float]], labels: tuple[str, str, str, str],
             ratio: Callable[[float, float], float]) -> None:
    """Print one comparison: each side's median time per trial, each pair's ratio, and the
    median of those ratios (the figure to quote)."""
    first, second = (statistics.median(side) for side in zip(*pairs, strict=True))
    ratios = [ratio(a, b) for a, b in pairs]
    print(f"{labels[0]:40s}{first * 1e3:7.2f} ms/trial (median)")
    print(f"{labels[1]:40s}{second * 1e3:7.2f} ms/trial (median)")
    print(f"{labels[2]:40s}" + " ".join(f"{r:.2f}" for r in ratios))
    print(f"{labels[3]:40s}{statistics.median(ratios):6.2f}x (median of pairs)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--generations", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5,
                    help="alternating pairs per comparison; medians and ratios over them")
    ap.add_argument("--lookups", type=int, default=2000)
    ap.add_argument("--port", type=int, default=7490)
    ap.add_argument("--only", choices=["bus", "scale", "lookup"], nargs="+",
                    default=["bus", "scale", "lookup"], help="run only these comparisons")
    ap.add_argument("--warm", choices=["off", "neighbours"], nargs="+",
                    default=["off", "neighbours"],
                    help="the table job's warm starts: off (4 entries at once) or neighbours "
                    "(2 at once); one scaling comparison each")
    args = ap.parse_args()
    if "bus" in args.only:
        _compare(bus_cost(args.generations, args.repeats, args.port), (
            "es_primitive in a local loop:", "es_primitive through the bus, 1 worker:",
            "bus / local, each pair:", "bus cost per trial (bus / in-process):"),
            lambda local, bus: bus / local)
    for warm in args.warm if "scale" in args.only else []:
        _compare(scaling(args.generations // 2, args.repeats, args.port + 1, warm), (
            f"es_table (warm {warm}), 1 worker:", f"es_table (warm {warm}), 2 workers:",
            "1 worker / 2 workers, each pair:", "throughput 2 workers / 1 worker:"),
            lambda one, two: one / two)
    if "lookup" in args.only:
        p50, p99, rate = lookup_latency(args.lookups, args.port + 3)
        print(f"store ES lookup: p50 {p50:.2f} ms, p99 {p99:.2f} ms, {rate:.0f} lookups/s "
              "(1 client)")


if __name__ == "__main__":
    main()
