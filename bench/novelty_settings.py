"""Sensitivity of paper 002's boredom to eq. 3's a, b and the face boredom threshold.

Calibrates one SOM with the full reproduction's settings (`dexlab.reproduce.novelty`), then
explores the rectangular block with `novelty_explore` for every setting of a small grid and 3
seeds, 2 processes, and prints a Markdown table: median pushes until bored, median primitives,
and how many runs found both a tip (mean rotation over 45 deg, as in the reproduction) and a
slide. The paper: 4 primitives in 14 trials. Defaults are not changed; each setting is a spec.

Run: `.venv/bin/python bench/novelty_settings.py [--seeds 0 1 2] [--workers 2] [--only N ...]`
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from dexlab.reproduce.novelty import (
    PAPER_PRIMITIVES,
    PAPER_TRIALS,
    Runner,
    calibrate,
    settings,
)
from orchestrator.learners.novelty import NoveltyExploreLearner
from orchestrator.local import run_local
from schemas.novelty import SHAPES, NoveltyExploreJob
from schemas.store import Primitive
from workers.executors.novelty import NoveltyPushExecutor

MAX_TRIALS = 60
"""Pushes per object at most, as in the reproduction's `explore`."""
TIP_DEG = 45.0
"""A primitive whose mean rotation exceeds this tips the block (the reproduction's split)."""


@dataclass(frozen=True)
class Setting:
    """One point of the grid: eq. 3's a and b and the face boredom threshold."""

    a: float
    b: float
    face_boredom: float = 0.1

    def label(self) -> str:
        """How the setting reads in the table."""
        return f"a={self.a:g}, b={self.b:g}, face_boredom={self.face_boredom:g}"


GRID = [
    *(Setting(a, b) for b in (0.05, 0.0, -0.05) for a in (0.01, 0.03, 0.05, 0.1)),
    *(Setting(a, b, 0.3) for a, b in ((0.01, 0.05), (0.03, 0.05), (0.05, 0.0), (0.1, 0.0))),
]
"""The default (0.01, 0.05) first; a faster-growing penalty, less, no or a negative bonus, then a
higher face boredom: 16 settings, about 8 minutes wall with 3 seeds on 2 processes."""


@dataclass(frozen=True)
class Outcome:
    """One block run: pushes, primitives split into tips and slides, why it ended, its time."""

    pushes: int
    primitives: int
    tips: int
    reason: str
    seconds: float


def explore_block(setting: Setting, seed: int, som: Primitive) -> Outcome:
    """One novelty_explore job on the block alone, in this process, with the setting's spec."""
    started = time.monotonic()
    spec = NoveltyExploreJob(som_id=som.id, world=som.data.world, objects=[SHAPES["block"]],
                             seed=seed, max_trials=MAX_TRIALS, a=setting.a, b=setting.b,
                             face_boredom=setting.face_boredom)
    learner = run_local(NoveltyExploreLearner.create(spec, {som.id: som}),
                        NoveltyPushExecutor().run)
    (obj,) = learner.result()["objects"]
    prims = learner.s["shapes"][0]["primitives"] if learner.s["shapes"] else []
    tips = sum(1 for p in prims if abs(np.mean(p["rotations_deg"])) > TIP_DEG)
    return Outcome(obj["pushes"], len(prims), tips, obj["reason"], time.monotonic() - started)


def table(runs: dict[Setting, list[Outcome]]) -> list[str]:
    """The Markdown table, one row per setting, closest to the paper marked."""
    lines = ["| setting | median pushes until bored | median primitives | runs with a tip and a "
             "slide | per seed (pushes/primitives/tips) | ends |", "|---|---|---|---|---|---|"]
    for s, outs in runs.items():
        both = sum(1 for o in outs if o.tips >= 1 and o.primitives - o.tips >= 1)
        seeds = ", ".join(f"{o.pushes}/{o.primitives}/{o.tips}" for o in outs)
        ends = ", ".join(sorted({o.reason for o in outs}))
        lines.append(f"| {s.label()} | {np.median([o.pushes for o in outs]):.0f} | "
                     f"{np.median([o.primitives for o in outs]):.0f} | {both}/{len(outs)} | "
                     f"{seeds} | {ends} |")
    return lines


def closest(runs: dict[Setting, list[Outcome]]) -> Setting:
    """The setting nearest the paper: relative error in pushes plus in primitives, medians."""
    def err(outs: list[Outcome]) -> float:
        p = float(np.median([o.pushes for o in outs]))
        k = float(np.median([o.primitives for o in outs]))
        return abs(p - PAPER_TRIALS) / PAPER_TRIALS + abs(k - PAPER_PRIMITIVES) / PAPER_PRIMITIVES
    return min(runs, key=lambda s: err(runs[s]))


def main() -> None:
    """Calibrate once, run the grid on a process pool, print the table and the wall time."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", type=int, nargs="+", help="indices into GRID (default: all)")
    args = ap.parse_args()
    grid = [GRID[i] for i in args.only] if args.only else GRID
    started = time.monotonic()
    cfg = settings(quick=False)
    with tqdm(desc="SOM babbling", unit="trial") as bar:
        som, _ = calibrate(cfg, Runner(bar))
    print(f"SOM: {som.data.error_px_median:.2f} px median error "
          f"({time.monotonic() - started:.0f} s)", flush=True)
    runs: dict[Setting, list[Outcome | None]] = {s: [None] * len(args.seeds) for s in grid}
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
        futures = {pool.submit(explore_block, s, seed, som): (s, i)
                   for s in grid for i, seed in enumerate(args.seeds)}
        for fut in tqdm(as_completed(futures), total=len(futures), desc="block runs"):
            s, i = futures[fut]
            runs[s][i] = out = fut.result()
            tqdm.write(f"{s.label()} seed {args.seeds[i]}: {out.pushes} pushes, "
                       f"{out.primitives} primitives ({out.tips} tips), {out.reason}, "
                       f"{out.seconds:.0f} s")
    done = {s: [o for o in outs if o is not None] for s, outs in runs.items()}
    print()
    print(f"Rectangular block, seeds {args.seeds}, camera {cfg.world.image_width}x"
          f"{cfg.world.image_height}, max {MAX_TRIALS} pushes; paper: {PAPER_PRIMITIVES} "
          f"primitives in {PAPER_TRIALS} trials.")
    print()
    print("\n".join(table(done)))
    print()
    print(f"Closest to the paper: {closest(done).label()}.")
    print(f"Wall time: {time.monotonic() - started:.0f} s.")


if __name__ == "__main__":
    main()
