"""What a generation's round trip costs on the bus, and what the recorder's linger does to it.

    .venv/bin/python bench/bench_round_trip.py [--generations 150] [--repeats 3]
        [--linger-ms 10 0]
    .venv/bin/python bench/bench_round_trip.py --anatomy [--generations 150]

For each repeat and each recorder linger (`dexlab recorder --linger-ms`), starts a stack with no
worker process, runs a worker in this process, and times, for every generation of one
`es_primitive` job (three trials, then results to the orchestrator, tell and ask, new leases
back), the worker's wait from putting its last result to receiving its next leases. The
settings alternate within each repeat on one machine, so drift between runs (1.5x within
minutes here) falls on both. The job's end is polled, not subscribed to, so nothing else in
this process competes with the worker.

`--anatomy` runs one stack with tracing on (`bus.trace`: every process of the run marks the
steps of each round trip on one clock) and prints the median time of each step, from the
worker's put to its next trial's start.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from itertools import pairwise
from pathlib import Path

from bus import open_service_session, trace
from client import Client
from schemas.es import EsGoal, EsPrimitiveJob, OptimizerSpec
from schemas.trials import Lease, TrialOutcome
from services.stack import Stack
from workers.runtime import Worker


class _Arrivals(deque):
    """The worker's lease queue, noting when leases arrive at an empty queue."""

    def __init__(self, on_arrival: Callable[[], None]) -> None:
        super().__init__()
        self._on_arrival = on_arrival

    def extend(self, leases: Iterable[Lease]) -> None:
        if not self:
            self._on_arrival()
        super().extend(leases)


class TimedWorker(Worker):
    """A worker that notes each wait from a put that left its queue empty to the next leases."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self.waits: list[float] = []
        self._put_at: float | None = None
        self._queue = _Arrivals(self._arrived)

    def _arrived(self) -> None:
        if self._put_at is not None:
            self.waits.append(time.perf_counter() - self._put_at)
            self._put_at = None

    def _put(self, outcomes: list[TrialOutcome]) -> None:
        super()._put(outcomes)
        with self._cond:
            if not self._queue:
                self._put_at = time.perf_counter()


def round_trips(generations: int, linger_ms: float, port: int) -> list[float]:
    """The worker's waits (s) between generations of one job, with the recorder's linger."""
    with tempfile.TemporaryDirectory() as d, Stack(
            Path(d), f"tcp/127.0.0.1:{port}", workers=0, router_in_process=False,
            recorder_args=["--linger-ms", str(linger_ms)]) as st, \
            Client(connect=st.endpoint, prefix=st.prefix) as dx:
        session = open_service_session([st.endpoint], None)
        worker = TimedWorker(session, st.keys, ["es_trial"])
        stop = threading.Event()
        thread = threading.Thread(target=worker.run, args=(stop,), daemon=True)
        thread.start()
        try:
            for gens in (2, generations):  # the first job compiles the scene and warms up
                worker.waits.clear()
                job = dx.submit(EsPrimitiveJob(
                    goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
                    optimizer=OptimizerSpec(max_generations=gens, threshold=-1e-9)))
                deadline = time.monotonic() + 600
                while not job.status().state.final and time.monotonic() < deadline:
                    time.sleep(0.25)
            return list(worker.waits)
        finally:
            stop.set()
            thread.join(timeout=5)
            worker.close()
            session.close()


STEPS = ["worker.put", "worker.sent", "orchestrator.results", "orchestrator.decoded",
         "orchestrator.driver", "orchestrator.told", "orchestrator.asked", "orchestrator.leased",
         "worker.leases", "worker.queued", "worker.start"]
"""The marks of one round trip, in the order they happen."""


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
                for k, (a, b) in enumerate(pairwise(STEPS)):
                    out[f"{a} -> {b}"].append((chain[k + 1] - chain[k]) / 1e9)
                chain = []
    return out


def anatomy(generations: int, port: int) -> dict[str, list[float]]:
    """The steps of every round trip of one job, traced in the stack's processes and here."""
    with tempfile.TemporaryDirectory() as marks:
        os.environ["DEXLAB_TRACE_DIR"] = marks  # the stack's processes inherit it
        trace.enable(marks)
        try:
            round_trips(generations, 10.0, port)
        finally:
            del os.environ["DEXLAB_TRACE_DIR"]
        return steps(trace.read(marks))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--linger-ms", type=float, nargs="+", default=[10.0, 0.0])
    ap.add_argument("--port", type=int, default=7870)
    ap.add_argument("--anatomy", action="store_true",
                    help="trace the steps of each round trip instead")
    args = ap.parse_args()
    if args.anatomy:
        found = anatomy(args.generations, args.port)
        total = [sum(parts) for parts in zip(*found.values(), strict=True)]
        print(f"{len(total)} round trips traced, median step times:")
        for step, times in found.items():
            print(f"  {step:44s} {statistics.median(times) * 1e3:6.3f} ms")
        print(f"  {'put -> next trial starts':44s} {statistics.median(total) * 1e3:6.3f} ms")
        return
    p50: dict[float, list[float]] = {v: [] for v in args.linger_ms}
    p90: dict[float, list[float]] = {v: [] for v in args.linger_ms}
    for r in range(args.repeats):
        for k, linger in enumerate(args.linger_ms):
            waits = sorted(round_trips(args.generations, linger,
                                       args.port + r * len(args.linger_ms) + k))
            p50[linger].append(statistics.median(waits) * 1e3)
            p90[linger].append(waits[int(0.9 * (len(waits) - 1))] * 1e3)
            print(f"repeat {r + 1}, linger {linger:g} ms: {len(waits)} round trips, "
                  f"p50 {p50[linger][-1]:.2f} ms, p90 {p90[linger][-1]:.2f} ms", flush=True)
    for linger in args.linger_ms:
        print(f"recorder linger {linger:g} ms: round trip p50 "
              f"{statistics.median(p50[linger]):.2f} ms, p90 {statistics.median(p90[linger]):.2f}"
              f" ms (medians over {args.repeats} repeats)")


if __name__ == "__main__":
    main()
