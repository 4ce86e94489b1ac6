"""The orchestrator's job driver alone: its CPU per counted ES trial, free of the bus.

    .venv/bin/python bench/bench_driver.py [--kind es_primitive|es_table] [--jobs 32]
        [--batch 64] [--trials 6000] [--repeats 3] [--profile]

A real `JobDriver` with its SQLite file, scheduler and publisher (a zenoh session of its own
that reaches nobody) runs real ES learners; this thread stands in for the workers: it leases
up to `--batch` trials, answers each with a made-up perception that never reaches the threshold
(the jobs never end) and hands the batch to the driver as the result subscriber does. The CPU
this process spends per counted trial is the driver's: tell, ask, checkpoint, trial rows,
commit and the publications. Decoding results and serving leases over the bus are left out
(`dexlab bench dispatch --kind` measures the whole orchestrator).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import tempfile
import time
import uuid
import zlib
from pathlib import Path

from bus import open_session
from dexlab.bench_es import _made_up, _specs
from orchestrator.driver import DriverConfig, JobDriver
from orchestrator.jobdb import JobDB
from orchestrator.learners import LEARNERS
from orchestrator.scheduler import Scheduler
from schemas.keys import Keys
from schemas.trials import TrialOutcome


def run(kind: str, warm: str, jobs: int, batch: int, trials: int,
        profile: cProfile.Profile | None = None) -> tuple[float, int]:
    """(ms of CPU per counted trial, trials counted) of one run on a fresh SQLite file."""
    session = open_session(None, mode="peer", overrides={"scouting/multicast/enabled": False})
    with tempfile.TemporaryDirectory() as d:
        db, sched = JobDB(Path(d) / "jobs.sqlite"), Scheduler()
        driver = JobDriver(session, Keys(f"bench{uuid.uuid4().hex[:6]}"), db, sched,
                           lambda: None, DriverConfig())
        specs = _specs(kind, warm)
        if kind == "es_primitive":
            specs = specs * (jobs // len(specs)) + specs[:jobs % len(specs)]
        for spec in specs:
            driver.submit(uuid.uuid4().hex, spec, LEARNERS[spec.kind].create(spec, {}))
        counted, t0 = 0, time.process_time()
        if profile is not None:
            profile.enable()
        while counted < trials:
            grants = sched.lease("stand-in", {"es_trial"}, batch, time.time())
            if not grants:
                raise RuntimeError("the jobs asked for nothing more")
            driver._process([TrialOutcome(job_id=g.job_id, trial_id=g.trial_id,
                                          worker_id="stand-in", attempt=g.attempt,
                                          result=_made_up(zlib.crc32(g.trial_id.encode())))
                             for g in grants])
            counted += len(grants)
        if profile is not None:
            profile.disable()
        cpu = time.process_time() - t0
        db.close()
    session.close()
    return cpu * 1e3 / counted, counted


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", choices=["es_primitive", "es_table"], default="es_primitive")
    ap.add_argument("--warm", default="default", help="es_table's warm start: default|off")
    ap.add_argument("--jobs", type=int, default=32, help="es_primitive jobs at once")
    ap.add_argument("--batch", type=int, default=64, help="trials a lease (and a commit)")
    ap.add_argument("--trials", type=int, default=6000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    figures = [run(args.kind, args.warm, args.jobs, args.batch, args.trials)
               for _ in range(args.repeats)]
    for ms, n in figures:
        print(f"{args.kind} (warm {args.warm}): {ms:.3f} ms of CPU per counted trial ({n})")
    print(f"median {statistics.median(ms for ms, _ in figures):.3f} ms")
    if args.profile:
        prof = cProfile.Profile()
        run(args.kind, args.warm, args.jobs, args.batch, args.trials, prof)
        pstats.Stats(prof).sort_stats("cumulative").print_stats(40)


if __name__ == "__main__":
    main()
