"""What the orchestrator's per-trial checkpoint costs as an `es_table` grows: whole or parted.

Every counted trial rewrites the learner's checkpoint in the trial's SQLite transaction. The
whole-state write (the only one before `PartedLearner`) serialises every table entry; the
parted write serialises the one entry that trial changed. For tables of N entries this drives
an `EsTableLearner` to `--generations` generations per entry (each entry's f history is most of
its state), then times `--trials` tells' checkpoint writes to a real SQLite file (WAL), once
per mode. Results come from a STAND-IN for the hand (a linear map from command to perception
plus seeded noise, no MuJoCo): what is measured is the orchestrator's bookkeeping, which does
not depend on the physics.
Usage: .venv/bin/python bench/bench_checkpoint.py [--entries 8 64 512] [--generations 150]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrator.jobdb import JobDB
from orchestrator.learners.base import Ask
from orchestrator.learners.es import EsTableLearner
from schemas.es import EsGoal, EsTableJob, EsTrialRequest, EsTrialResult, ObjectSpec, OptimizerSpec

GAIN = np.eye(6) * 100 + np.random.default_rng(7).normal(0, 10, (6, 6))
"""The stand-in hand's mm and degrees per radian of command."""


def stand_in_hand(req: EsTrialRequest) -> EsTrialResult:
    """STAND-IN for the physics: p = A x plus seeded noise, forces constant."""
    rng = np.random.default_rng(req.seed)
    true = np.r_[GAIN @ np.asarray(req.command), [4.0, 1.3, 1.3, 1.3]]
    return EsTrialResult(perception=(true + rng.normal(0, 0.5, 10)).tolist(),
                         true_perception=true.tolist(), hand_config=[0.2] * 16,
                         grasp_forces=[4.0, 1.3, 1.3, 1.3])


def table(entries: int, generations: int) -> EsTableJob:
    """A table of `entries` cells (objects x up to 8 goals) that never reaches its threshold."""
    n_goals = min(entries, 8)
    goals = [EsGoal(pose=(25 * np.cos(k), 25 * np.sin(k), 0, 0, 0, 0), name=f"g{k}")
             for k in range(n_goals)]
    objects = [ObjectSpec(size_mm=(60, 40 + 0.01 * i, 40), name=f"box{i}")
               for i in range(entries // n_goals)]
    return EsTableJob(objects=objects, goals=goals, table="bench",
                      optimizer=OptimizerSpec(threshold=0.0, max_generations=generations + 1000))


def drive(job: EsTableJob, generations: int) -> tuple[EsTableLearner, list[Ask]]:
    """The learner after `generations` generations of every entry, and its next asks."""
    learner = EsTableLearner.create(job, {})
    pending = learner.ask()
    for _ in range(generations):
        for a in pending:
            learner.tell(a.key, stand_in_hand(a.request))
        pending = learner.ask()
    return learner, pending


def time_checkpoints(learner: EsTableLearner, pending: list[Ask], trials: int, parted: bool,
                     db: JobDB) -> tuple[float, float]:
    """(median ms, mean KB of JSON) of the checkpoint write after each of `trials` tells; the
    file first holds the whole checkpoint so far, logs included, as the driver's first write
    leaves it."""
    head, parts, logs = learner.checkpoint(full=True)
    with db.transaction() as c:
        db.put_parts(c, "job", parts)
        db.append_logs(c, "job", logs, full=True)
        db.update_job(c, "job", checkpoint=head)
    times, sizes = [], []
    while len(times) < trials:
        for a in pending:
            learner.tell(a.key, stand_in_hand(a.request))
            t0 = time.perf_counter()
            with db.transaction() as c:
                if parted:
                    head, parts, logs = learner.checkpoint(full=False)
                    db.put_parts(c, "job", parts)
                    db.append_logs(c, "job", logs, full=False)
                    db.update_job(c, "job", checkpoint=head)
                else:
                    state = learner.state()
                    db.update_job(c, "job", checkpoint=state)
            times.append(time.perf_counter() - t0)
            sizes.append(len(json.dumps([head, parts, logs] if parted else state)))
        pending = learner.ask()
    return 1e3 * float(np.median(times)), float(np.mean(sizes)) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--entries", type=int, nargs="+", default=[8, 64, 512])
    ap.add_argument("--generations", type=int, default=150)
    ap.add_argument("--trials", type=int, default=300)
    args = ap.parse_args()
    print(f"checkpoint write per trial after {args.generations} generations per entry, "
          f"median of {args.trials} trials")
    print("| entries | whole state: ms / KB | parted: ms / KB | whole / parted |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.entries:
            job = table(n, args.generations)
            out = []
            for parted in (False, True):
                db = JobDB(Path(tmp) / f"bench-{n}-{parted}.sqlite")
                with db.transaction() as c:
                    db.insert_job(c, "job", "es_table", "bench", {}, "running")
                learner, pending = drive(job, args.generations)
                out.append(time_checkpoints(learner, pending, args.trials, parted, db))
                db.close()
            (whole_ms, whole_kb), (part_ms, part_kb) = out
            print(f"| {n} | {whole_ms:.3f} / {whole_kb:.1f} | {part_ms:.3f} / {part_kb:.1f} | "
                  f"{whole_ms / part_ms:.0f}x |", flush=True)


if __name__ == "__main__":
    main()
