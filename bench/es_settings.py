"""Sensitivity of the modified ES (section 2.2) to its settings, on three of Table 2's goals.

Sweeps sigma0 = lambda0, c_d and the success-rate window (plus two untied sigma0/lambda0 pairs)
with everything else at the defaults of `dexlab reproduce fuentes` (weights, noise, the default
hand and 60x40x40 mm box); each run is an `es_primitive` job on the real `es_trial` executor,
stopping at f >= -25 or the generation budget, spread over processes. Prints a Markdown table:
median generations to f >= -25 (unreached runs count as over the budget), reach rate and the
median noise-free final errors. Run (about 15 minutes on 2 cores):
`.venv/bin/python bench/es_settings.py [--seeds 3] [--generations 300] [--workers 2]`
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np

from dexlab.reproduce.es_sweep import learn_sweep, sweep_parser
from dexlab.reproduce.fuentes_setup import (
    GOALS,
    PAPER_GENERATIONS,
    THRESHOLD,
    fmt_trials,
    quantiles,
    trials_to,
    true_f,
)
from methods.es.quality import pose_errors
from schemas.es import OptimizerSpec

SWEEP_GOALS = ("+x", "+y", "-z")
"""Three of Table 2's goals: +25 mm x, +25 mm y, -10 mm z."""

STEPS = (0.02, 0.05, 0.1)
C_DS = (1.1, 1.2, 1.5)
WINDOWS = (5, 10)
UNTIED = ((0.02, 0.1), (0.1, 0.02))
"""(sigma0, lambda0) pairs that are not equal, at the default c_d and window."""

Setting = tuple[float, float, float, int]
"""sigma0, lambda0 (rad), c_d, window."""


def settings() -> list[Setting]:
    """The grid: sigma0 = lambda0 x c_d x window, then the untied step pairs."""
    spec = OptimizerSpec()
    grid = [(s, s, c, w) for s, c, w in itertools.product(STEPS, C_DS, WINDOWS)]
    return grid + [(s, lam, spec.c_d, spec.window) for s, lam in UNTIED]


def _optimizer(setting: Setting, generations: int) -> OptimizerSpec:
    """The modified ES of `setting`, stopping at THRESHOLD or after `generations`."""
    sigma0, lambda0, c_d, window = setting
    return OptimizerSpec(sigma0=sigma0, lambda0=lambda0, c_d=c_d, window=window,
                         threshold=THRESHOLD, max_generations=generations)


def _row(setting: Setting, runs: list[dict[str, Any]], generations: int) -> dict[str, Any]:
    """Median generations to THRESHOLD, reach rate and median final errors of one setting."""
    trials = [trials_to("modified_es", r["result"]["history"], THRESHOLD) for r in runs]
    gens = [float("inf") if t is None else t / 3 for t in trials]
    errors = [pose_errors(r["result"]["pose_goal"], r["result"]["true_perception"])
              if r["result"].get("true_perception") else (float("nan"),) * 2 for r in runs]
    per_goal = {g: quantiles([v for v, r in zip(gens, runs, strict=True) if r["goal"] == g])[1]
                for g in SWEEP_GOALS if any(r["goal"] == g for r in runs)}
    return {"setting": setting, "n": len(runs), "reached": sum(t is not None for t in trials),
            "median": quantiles(gens)[1], "iqr": quantiles(gens)[::2], "per_goal": per_goal,
            "verified": sum(true_f(r["result"]) >= THRESHOLD for r in runs),
            "pos_mm": float(np.nanmedian([e[0] for e in errors])),
            "orient_deg": float(np.nanmedian([e[1] for e in errors])),
            "wall_s": float(np.mean([r["wall_s"] for r in runs])), "budget": generations}


def _markdown(rows: list[dict[str, Any]]) -> list[str]:
    """The table, sorted by median generations then reach rate; the default setting marked."""
    spec = OptimizerSpec()
    default = (spec.sigma0, spec.lambda0, spec.c_d, spec.window)
    lines = ["| sigma0 | lambda0 | c_d | window | median gens to f>=-25 | IQR | "
             + " | ".join(f"median {g}" for g in SWEEP_GOALS)
             + " | reached | verified | median pos err (mm) | median orient err (deg) | s/run |",
             "|---|---|---|---|---|---|" + "---|" * len(SWEEP_GOALS) + "---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["median"], -r["reached"], r["iqr"][1])):
        s, lam, c, w = r["setting"]
        b = r["budget"]
        mark = " (default)" if r["setting"] == default else ""
        lines.append(
            f"| {s:g}{mark} | {lam:g} | {c:g} | {w} | {fmt_trials(r['median'], b)} | "
            f"{fmt_trials(r['iqr'][0], b)}-{fmt_trials(r['iqr'][1], b)} | "
            + " | ".join(fmt_trials(r["per_goal"].get(g, float("nan")), b)
                         for g in SWEEP_GOALS)
            + f" | {r['reached']}/{r['n']} | {r['verified']}/{r['n']} | {r['pos_mm']:.2f} | "
            f"{r['orient_deg']:.2f} | {r['wall_s']:.1f} |")
    return lines


def main() -> None:
    """Run the grid over the goals and seeds on a process pool and print the table."""
    args = sweep_parser(__doc__, seeds=3, generations=300).parse_args()
    grid = settings()
    goals = [g for name in SWEEP_GOALS for g in GOALS if g.name == name]
    jobs = [(s, g, seed, _optimizer(s, args.generations))
            for s in grid for g in goals for seed in range(args.seeds)]
    t0 = time.perf_counter()
    runs = learn_sweep("es settings", jobs, args.workers)
    wall = time.perf_counter() - t0
    rows = [_row(s, runs[s], args.generations) for s in grid]
    print(f"# Modified ES settings: goals {', '.join(SWEEP_GOALS)}, {args.seeds} seeds each, "
          f"stop at f >= {THRESHOLD:g} or {args.generations} generations (3 trials each); "
          f"alpha {OptimizerSpec().alpha}; paper: about 50 generations "
          f"({', '.join(f'{g} {n}' for g, n in PAPER_GENERATIONS.items())})\n")
    print("'verified': final command's noise-free f >= -25; errors: noise-free, final command; "
          "medians count unreached runs as over the budget.\n")
    print("\n".join(_markdown(rows)))
    print(f"\n{len(jobs)} runs, {wall:.0f} s wall on {args.workers} processes "
          f"({sum(r['wall_s'] for v in runs.values() for r in v):.0f} s summed over runs)")


if __name__ == "__main__":
    main()
