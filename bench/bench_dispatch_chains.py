"""How close chained groups of trials run to their ideal time: the dispatch's latency, free of CPU.

    .venv/bin/python bench/bench_dispatch_chains.py [--trials 600] [--sleep-ms 10] [--repeats 3]
        [--configs 1x1x3 1x2x3 2x2x3 2x4x3 4x4x3 4x2x6]

A config WxCxG runs W null workers on a null job of C chains of G-trial groups (`NullJob.group`):
each chain asks its next group only when its last one is all told, as an ES entry does its
generations. Every trial sleeps `--sleep-ms` and uses no CPU, so the workers never compete with
the services and what is measured is the dispatch: the round trip between a chain's groups,
results held for a batch, leases split among workers. Prints, per config, the job's wall time
over its ideal (trials x sleep / the W workers, or / C x G when fewer trials can be in flight)
for each repeat, and their median.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from client import Client
from dexlab.stack import Stack
from schemas.null import NullJob


def over_ideal(workers: int, chains: int, size: int, trials: int, sleep_s: float,
               repeats: int, port: int) -> list[float]:
    """Wall time over ideal of `repeats` grouped null jobs on one stack of `workers` workers."""
    out = []
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), f"tcp/127.0.0.1:{port}",
                                                   workers=0) as st, \
            Client(connect=st.endpoint, prefix=st.prefix) as dx:
        for i in range(workers):
            st.start_worker(f"worker-{i + 1}", kinds=["null"])
        st.wait_ready(workers=workers)

        def job(n: int) -> NullJob:
            return NullJob(trials=n, width=chains * size, group=size, sleep_s=sleep_s)

        dx.submit(job(10 * size)).wait(timeout=120)  # every worker has run trials
        ideal = trials * sleep_s / min(workers, chains * size)
        for _ in range(repeats):
            t0 = time.perf_counter()
            status = dx.submit(job(trials)).wait(timeout=600)
            assert status.state == "done", status.error
            out.append((time.perf_counter() - t0) / ideal)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=600)
    ap.add_argument("--sleep-ms", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--configs", nargs="+",
                    default=["1x1x3", "1x2x3", "2x2x3", "2x4x3", "4x4x3", "4x2x6"],
                    help="WORKERSxCHAINSxGROUP")
    ap.add_argument("--port", type=int, default=7520)
    args = ap.parse_args()
    print(f"grouped null jobs of {args.trials} trials of {args.sleep_ms:g} ms: "
          "wall time over ideal (1.00 = no dispatch cost)")
    for k, cfg in enumerate(args.configs):
        workers, chains, size = (int(x) for x in cfg.split("x"))
        ratios = over_ideal(workers, chains, size, args.trials, args.sleep_ms / 1e3,
                            args.repeats, args.port + k)
        print(f"{workers} workers, {chains} chains of {size}:  "
              + " ".join(f"{r:.2f}" for r in ratios)
              + f"   median {statistics.median(ratios):.2f}", flush=True)


if __name__ == "__main__":
    main()
