"""The transport's floor under the bus cost: a bare zenoh round trip against an ES generation.

    .venv/bin/python bench/bench_bus_floor.py [--rounds 300] [--repeats 3] [--json]

Every `es_primitive` generation on the bus waits for one round trip (its results to the
orchestrator, the next leases back) that the local loop does not. This measures that round trip
with no Dexlab code in it: a process puts a result-sized message, an echo process answers with a
lease-reply-sized one, `--rounds` times with a generation's pause between, through the embedded
router in this process (the shape `dexlab up` runs: two hops each way) and with the echo
listening itself (one hop each way: a worker connected straight to its orchestrator). In the
same run it times a local loop's generation (three real `es_trial`s, learner included), and
prints the floor the transport alone puts under the bus cost: 1 + round trip / generation. The
two topologies alternate `--repeats` times, so drift on a shared machine falls on both.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import threading
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import zenoh

from bus import make_config
from orchestrator.learners.es import EsPrimitiveLearner
from orchestrator.local import run_local
from schemas.es import EsGoal, EsPrimitiveJob, EsTrialRequest, OptimizerSpec
from services.router import open_router
from workers.executors.es import process_executor

PING, PONG = "floor/ping", "floor/pong"


def echo(mode: str, endpoint: str, reply_bytes: int) -> None:
    """Answer every ping with a pong of `reply_bytes`: as a client of a router at `endpoint`,
    or (mode "router") listening there itself."""
    config = (make_config("router", listen=[endpoint]) if mode == "router"
              else make_config("client", connect=[endpoint]))
    session = zenoh.open(config)
    body = b"r" * reply_bytes
    publisher = session.declare_publisher(PONG)
    session.declare_subscriber(PING, lambda _sample: publisher.put(body))
    threading.Event().wait()


def round_trips(endpoint: str, rounds: int, ping_bytes: int, gap_s: float,
                out: mp.Queue) -> None:
    """Seconds from each put to its pong, after the first 20 (links warming up), to `out`."""
    session = zenoh.open(make_config("client", connect=[endpoint]))
    answered = threading.Event()
    session.declare_subscriber(PONG, lambda _sample: answered.set())
    publisher = session.declare_publisher(PING)
    body = b"p" * ping_bytes
    deadline = time.monotonic() + 20
    while not answered.is_set() and time.monotonic() < deadline:  # until the echo is there
        publisher.put(body)
        answered.wait(0.2)
    times = []
    for _ in range(rounds + 20):
        answered.clear()
        t0 = time.perf_counter()
        publisher.put(body)
        if not answered.wait(2.0):
            raise RuntimeError("the echo stopped answering")
        times.append(time.perf_counter() - t0)
        time.sleep(gap_s)
    session.close()
    out.put(times[20:])


def generation_s(generations: int) -> float:
    """Wall time of one generation (three trials, tell and ask) in a local loop."""
    ex = process_executor()
    ex.run(EsTrialRequest())
    learner = EsPrimitiveLearner.create(EsPrimitiveJob(
        goal=EsGoal(pose=(25, 0, 0, 0, 0, 0)),
        optimizer=OptimizerSpec(max_generations=generations, threshold=-1e-9)), {})
    t0 = time.perf_counter()
    run_local(learner, ex.run)
    return (time.perf_counter() - t0) / generations


def measure(topology: str, port: int, args: argparse.Namespace, gap_s: float) -> float:
    """Median round trip (s) through `topology`: "router" (a router between) or "direct"."""
    endpoint = f"tcp/127.0.0.1:{port}"
    ctx = mp.get_context("spawn")  # a forked zenoh session does not work
    router = open_router([endpoint]) if topology == "router" else None
    proc = ctx.Process(target=echo, args=("client" if router else "router", endpoint,
                                          args.reply_bytes), daemon=True)
    proc.start()
    out: mp.Queue = ctx.Queue()
    pinger = ctx.Process(target=round_trips, args=(endpoint, args.rounds, args.ping_bytes,
                                                   gap_s, out), daemon=True)
    try:
        if router is None:
            time.sleep(1.5)  # the echo must listen before the pinger connects
        pinger.start()
        return statistics.median(out.get(timeout=120 + args.rounds * (gap_s + 0.01)))
    finally:
        for p in (pinger, proc):
            p.terminate()
            p.join(5)
        if router is not None:
            router.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--ping-bytes", type=int, default=2200, help="a 3-trial result batch")
    ap.add_argument("--reply-bytes", type=int, default=3000, help="a 3-lease reply")
    ap.add_argument("--port", type=int, default=7890)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    gen = generation_s(args.generations)
    print(f"local loop: {gen * 1e3:.2f} ms a generation of three trials", flush=True)
    rtt: dict[str, list[float]] = {"router": [], "direct": []}
    port = args.port
    for r in range(args.repeats):
        for topology in rtt:
            rtt[topology].append(measure(topology, port, args, gap_s=gen))
            port += 1
            print(f"repeat {r + 1}, {topology}: round trip p50 {rtt[topology][-1] * 1e3:.3f} ms",
                  flush=True)
    out: dict[str, float] = {"generation_ms": gen * 1e3}
    for topology, values in rtt.items():
        med = statistics.median(values)
        out[f"{topology}_round_trip_ms"] = med * 1e3
        out[f"{topology}_floor"] = 1 + med / gen
        print(f"{topology}: round trip {med * 1e3:.3f} ms (median of {len(values)} medians); "
              f"the bus cost cannot fall below {1 + med / gen:.3f}x", flush=True)
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
