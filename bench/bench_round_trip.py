"""What a generation's round trip costs on the bus, step by step, and what the recorder's linger
does to it.

    .venv/bin/python bench/bench_round_trip.py [--generations 150] [--repeats 3]
        [--linger-ms 200 10] [--anatomy]

For each repeat and each recorder linger (`dexlab recorder --linger-ms`), starts a stack of
processes with one worker and tracing on (`bus.trace`: every process marks the steps of each
round trip on one clock), runs one `es_primitive` job (three trials a generation, then results
to the orchestrator, tell and ask, new leases back) after a warm-up job, and prints the
worker's wait from putting a generation's results to having its next leases queued. The
settings alternate within each repeat on one machine, so drift between runs (1.5x within
minutes here) falls on both. `--anatomy` also prints the median of each step, from the put to
the next trial's start.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from itertools import pairwise
from pathlib import Path

from bus import trace
from client import Client
from dexlab.stack import Stack
from schemas.es import EsGoal, EsPrimitiveJob, OptimizerSpec

STEPS = ["worker.put", "worker.sent", "orchestrator.results", "orchestrator.decoded",
         "orchestrator.driver", "orchestrator.told", "orchestrator.asked", "orchestrator.leased",
         "worker.leases", "worker.queued", "worker.start"]
"""The marks of one round trip, in the order they happen."""


def traced_job(generations: int, linger_ms: float, port: int) -> list[tuple[int, str]]:
    """Every mark of one job's run (after a warm-up job that compiles the scene)."""
    with tempfile.TemporaryDirectory() as marks:
        os.environ["DEXLAB_TRACE_DIR"] = marks  # the stack's processes inherit it
        try:
            with tempfile.TemporaryDirectory() as d, Stack(
                    Path(d), f"tcp/127.0.0.1:{port}", workers=1, router_in_process=False,
                    recorder_linger_ms=linger_ms) as st, \
                    Client(connect=st.endpoint, prefix=st.prefix) as dx:
                for gens in (2, generations):
                    started = time.time_ns()
                    job = dx.submit(EsPrimitiveJob(
                        goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
                        optimizer=OptimizerSpec(max_generations=gens, threshold=-1e-9)))
                    deadline = time.monotonic() + 600
                    while not job.status().state.final and time.monotonic() < deadline:
                        time.sleep(0.25)  # polled: nothing here competes with the stack
        finally:
            del os.environ["DEXLAB_TRACE_DIR"]
        return [(t, point) for t, point in trace.read(marks) if t >= started]


def waits(marks: list[tuple[int, str]]) -> list[float]:
    """Seconds from each last put of results to the next leases queued."""
    out, put = [], None
    for t, point in marks:
        if point == "worker.put":
            put = t
        elif point == "worker.queued" and put is not None:
            out.append((t - put) / 1e9)
            put = None
    return out


def steps(marks: list[tuple[int, str]]) -> dict[str, list[float]]:
    """Seconds between consecutive STEPS for each round trip whose every step was marked in
    order (from a put to the next trial's start)."""
    out: dict[str, list[float]] = {f"{a} -> {b}": [] for a, b in pairwise(STEPS)}
    chain: list[int] = []
    for t, point in marks:
        if point == STEPS[0]:
            chain = [t]
        elif chain and len(chain) < len(STEPS) and point == STEPS[len(chain)]:
            chain.append(t)
            if len(chain) == len(STEPS):
                for (a, b), (ta, tb) in zip(pairwise(STEPS), pairwise(chain), strict=True):
                    out[f"{a} -> {b}"].append((tb - ta) / 1e9)
                chain = []
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--linger-ms", type=float, nargs="+", default=[200.0, 10.0])
    ap.add_argument("--port", type=int, default=7870)
    ap.add_argument("--anatomy", action="store_true", help="print each step's median too")
    args = ap.parse_args()
    p50: dict[float, list[float]] = {v: [] for v in args.linger_ms}
    p90: dict[float, list[float]] = {v: [] for v in args.linger_ms}
    found: dict[float, dict[str, list[float]]] = {v: {} for v in args.linger_ms}
    for r in range(args.repeats):
        for k, linger in enumerate(args.linger_ms):
            marks = traced_job(args.generations, linger,
                               args.port + r * len(args.linger_ms) + k)
            w = sorted(waits(marks))
            p50[linger].append(statistics.median(w) * 1e3)
            p90[linger].append(w[int(0.9 * (len(w) - 1))] * 1e3)
            for step, times in steps(marks).items():
                found[linger].setdefault(step, []).extend(times)
            print(f"repeat {r + 1}, linger {linger:g} ms: {len(w)} round trips, "
                  f"p50 {p50[linger][-1]:.2f} ms, p90 {p90[linger][-1]:.2f} ms", flush=True)
    for linger in args.linger_ms:
        print(f"recorder linger {linger:g} ms: round trip p50 "
              f"{statistics.median(p50[linger]):.2f} ms, p90 {statistics.median(p90[linger]):.2f}"
              f" ms (medians over {args.repeats} repeats)")
        if args.anatomy:
            parts = found[linger]
            total = [sum(s) for s in zip(*parts.values(), strict=True)]
            print(f"  {len(total)} round trips traced in every step; median of each step:")
            for step, times in parts.items():
                print(f"    {step:44s} {statistics.median(times) * 1e3:6.3f} ms")
            print(f"    {'put -> next trial starts':44s} {statistics.median(total) * 1e3:6.3f} ms")


if __name__ == "__main__":
    main()
