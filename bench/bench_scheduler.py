"""What one lease call costs the scheduler as the number of active jobs grows.

    .venv/bin/python bench/bench_scheduler.py [--jobs 10 100 1000 10000] [--calls 2000]

Fills an in-process `Scheduler` with `--jobs` jobs of one group of 3 `es_trial` trials each
(an ES entry's generation), then times, per call: a worker of another kind asking for 8
trials and its fair share (it finds nothing), and a worker leasing 8 `es_trial` trials (two
groups, then the next does not fit). Before the ranks were kept (docs/architecture.md,
item 12), both scanned every active job.
"""

from __future__ import annotations

import argparse
import time

from orchestrator.scheduler import Scheduler


def filled(jobs: int) -> Scheduler:
    s = Scheduler()
    for j in range(jobs):
        s.add_job(f"j{j}", 60.0)
        s.add(f"j{j}", [(f"t{k}", "es_trial", "{}") for k in range(3)],
              groups={f"t{k}": "g" for k in range(3)})
    return s


def per_call_us(jobs: int, calls: int) -> tuple[float, float]:
    """(us per call finding nothing, us per call leasing 8), on fresh schedulers."""
    s = filled(jobs)
    t0 = time.perf_counter()
    for _ in range(calls):
        s.fair_share("w", {"novelty_push"}, 2)
        s.lease("w", {"novelty_push"}, 8, 0.0, workers=2)
    nothing = (time.perf_counter() - t0) / calls * 1e6
    s = filled(jobs)
    n = min(calls, jobs // 2)  # each call takes two jobs' groups
    t0 = time.perf_counter()
    for _ in range(n):
        s.lease("w", {"es_trial"}, 8, 0.0, workers=2)
    return nothing, (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--calls", type=int, default=2000)
    args = ap.parse_args()
    print("| active jobs | lease finding nothing | lease of 8 |")
    print("|---|---|---|")
    for jobs in args.jobs:
        nothing, eight = per_call_us(jobs, args.calls)
        print(f"| {jobs} | {nothing:.1f} us | {eight:.1f} us |", flush=True)


if __name__ == "__main__":
    main()
