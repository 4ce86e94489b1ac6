"""How fast the modified ES gets going on the simulated hand: f at generations 10, 25 and 50 and
generations to the paper-level and strict thresholds, per step-size setting (issue 14).

Each run is an `es_primitive` job of one Table 2 goal, learned in-process
(orchestrator.local.run_local over the real `es_trial` executor) for a fixed number of
generations (threshold 0, never met), with the weights and noise of `dexlab reproduce fuentes`;
runs are spread over processes. Reads each run's per-generation f of the parent (what
`dexlab reproduce fuentes` reads) and the final command's noise-free errors. Prints a Markdown
table of medians over goals x seeds (unreached runs count as over the budget). Run:
`.venv/bin/python bench/es_early_phase.py [--seeds 5] [--first-seed 0] [--generations 90]
[--variants a,b]`
"""

from __future__ import annotations

import re
import time
from typing import Any

import numpy as np

from dexlab.reproduce.es_sweep import learn_sweep, sweep_parser
from dexlab.reproduce.fuentes_setup import (
    GOALS,
    LOOSE_THRESHOLD,
    PAPER_THRESHOLD,
    THRESHOLD,
    fmt_trials,
    quantiles,
    trials_to,
)
from methods.es.quality import pose_errors
from schemas.es import OptimizerSpec

BEFORE: dict[str, Any] = {"step_schedule": "every_generation", "sigma0": 0.05, "lambda0": 0.05,
                          "c_d": 1.2, "window": 10}
"""The pre-issue-14 step settings."""

SCHEDULES = ("every_generation", "every_window")


def settings_of(name: str) -> dict[str, Any]:
    """The OptimizerSpec settings a variant's name spells. "default" is today's OptimizerSpec()
    and "precondition" it preconditioned. "before", or a step schedule first, starts from
    BEFORE (that schedule); then `wN` sets the window and "KEY VALUE" pairs set fields (c_d,
    sigma0, lambda0, alpha), lambda0 following sigma0 on BEFORE unless it is named."""
    if name in ("default", "precondition"):
        return {"precondition": True} if name == "precondition" else {}
    words = name.split()
    out: dict[str, Any] = {}
    on_before = words[0] == "before" or words[0] in SCHEDULES
    if on_before:
        head = words.pop(0)
        out = {**BEFORE, **({"step_schedule": head} if head in SCHEDULES else {})}
    if words and re.fullmatch(r"w\d+", words[0]):
        out["window"] = int(words.pop(0)[1:])
    pairs = {key: float(value) for key, value in zip(words[::2], words[1::2], strict=True)}
    if on_before and "sigma0" in pairs and "lambda0" not in pairs:
        pairs["lambda0"] = pairs["sigma0"]
    return {**out, **pairs}


VARIANTS: dict[str, dict[str, Any]] = {name: settings_of(name) for name in (
    "before",
    "every_window w10 c_d 1.2",
    "every_window w5 c_d 1.2",
    "every_window w5 c_d 1.5",
    "every_window w10 c_d 1.2 sigma0 0.1",
    "every_generation sigma0 0.1",
    "every_window w5 c_d 1.5 lambda0 0.15",
    "every_window w5 c_d 1.5 lambda0 0.3",
    "every_window w5 c_d 1.5 sigma0 0.1 lambda0 0.25",
    "every_generation lambda0 0.15",
    "every_window w3 c_d 1.5 lambda0 0.15",
    "every_window w5 c_d 2 lambda0 0.15",
    "every_window w5 c_d 1.5 sigma0 0.07 lambda0 0.15",
    "alpha 0.8",
    "alpha 0.3",
    "alpha 0.8 lambda0 0.3",
    "precondition",
    "default",
)}
"""Named OptimizerSpec settings to compare; "before" is the pre-issue-14 default, "default"
today's OptimizerSpec(). A preconditioned run's 12 probe trials count as 4 generations (f at
generation g is then its optimiser's generation g)."""

AT_GENERATIONS = (10, 25, 50)
LEVELS = (PAPER_THRESHOLD, THRESHOLD, LOOSE_THRESHOLD)


def _row(variant: str, runs: list[dict[str, Any]], generations: int) -> dict[str, Any]:
    """Medians of f at AT_GENERATIONS, generations to each level, and the final errors."""
    hist = [r["result"]["history"] for r in runs]
    f_at = {g: float(np.median([h[min(g, len(h)) - 1] for h in hist])) for g in AT_GENERATIONS}
    gens: dict[float, list[float]] = {}
    extra = [r["result"].get("condition_trials", 0) / 3 for r in runs]  # probes, in gens
    for level in LEVELS:
        t = [trials_to("modified_es", h, level) for h in hist]
        gens[level] = [float("inf") if v is None else v / 3 + x
                       for v, x in zip(t, extra, strict=True)]
    per_goal = {g.name: quantiles([v for v, r in zip(gens[PAPER_THRESHOLD], runs, strict=True)
                                    if r["goal"] == g.name])[1]
                for g in GOALS if any(r["goal"] == g.name for r in runs)}
    errors = [pose_errors(r["result"]["pose_goal"], r["result"]["true_perception"])
              for r in runs if r["result"].get("true_perception")]
    return {"variant": variant, "n": len(runs), "f_at": f_at,
            "median": {lv: quantiles(v)[1] for lv, v in gens.items()},
            "reached": {lv: sum(np.isfinite(v)) for lv, v in gens.items()},
            "per_goal": per_goal, "budget": generations,
            "pos_mm": float(np.median([e[0] for e in errors])),
            "orient_deg": float(np.median([e[1] for e in errors])),
            "wall_s": float(np.mean([r["wall_s"] for r in runs]))}


def _markdown(rows: list[dict[str, Any]]) -> list[str]:
    """One line per variant."""
    goals = list(rows[0]["per_goal"])
    lines = ["| setting | " + " | ".join(f"f at gen {g}" for g in AT_GENERATIONS) + " | "
             + " | ".join(f"gens to f>={lv:g} (reached)" for lv in LEVELS) + " | "
             + " | ".join(f"{g} to {PAPER_THRESHOLD:g}" for g in goals)
             + " | final P. err (mm) | final O. err (deg) | s/run |",
             "|---|" + "---|" * (len(AT_GENERATIONS) + len(LEVELS) + len(goals) + 3)]
    for r in rows:
        b = r["budget"]
        lines.append(
            f"| {r['variant']} | " + " | ".join(f"{r['f_at'][g]:.0f}" for g in AT_GENERATIONS)
            + " | " + " | ".join(f"{fmt_trials(r['median'][lv], b)} ({r['reached'][lv]}/"
                                 f"{r['n']})" for lv in LEVELS)
            + " | " + " | ".join(fmt_trials(r["per_goal"][g], b) for g in goals)
            + f" | {r['pos_mm']:.2f} | {r['orient_deg']:.2f} | {r['wall_s']:.1f} |")
    return lines


def main() -> None:
    """Run the chosen variants over the six goals and the seeds; print the table."""
    ap = sweep_parser(__doc__, seeds=5, generations=90)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--variants", default="before,default",
                    help=f"comma-separated names from: {', '.join(VARIANTS)}")
    args = ap.parse_args()
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"--variants: unknown {unknown}; choose from {list(VARIANTS)}")
    jobs = [(v, g, s, OptimizerSpec(**VARIANTS[v], threshold=0.0,
                                    max_generations=args.generations))
            for v in names for g in GOALS
            for s in range(args.first_seed, args.first_seed + args.seeds)]
    t0 = time.perf_counter()
    runs = learn_sweep("es early", jobs, args.workers)
    wall = time.perf_counter() - t0
    print(f"# Modified ES early phase: 6 Table 2 goals x {args.seeds} seeds "
          f"({args.first_seed}..{args.first_seed + args.seeds - 1}), "
          f"{args.generations} generations each (3 trials a generation)\n")
    print("f: the parent's f per generation (medians over runs); generations: medians, "
          "unreached runs counted as over the budget; errors: the final command's noise-free "
          "pose. Paper (Figures 6-8): a good level after about 25 generations, its threshold "
          "after 63 (+x) and 48 (-y).\n")
    print("\n".join(_markdown([_row(v, runs[v], args.generations) for v in names])))
    print(f"\n{len(jobs)} runs, {wall:.0f} s wall on {args.workers} processes")


if __name__ == "__main__":
    main()
