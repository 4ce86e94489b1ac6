"""Fuentes & Nelson (1998) section 3 as `dexlab reproduce fuentes` sets it up: the paper's goals
and published values, the thresholds, objects, noise and budgets, and the measures read from a
run's per-generation history."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from methods.es.quality import quality
from schemas.es import (
    DEFAULT_WEIGHTS,
    EsGoal,
    NoiseSpec,
    ObjectSpec,
)

GOALS = [EsGoal(pose=(25, 0, 0, 0, 0, 0), name="+x"), EsGoal(pose=(-25, 0, 0, 0, 0, 0), name="-x"),
         EsGoal(pose=(0, 25, 0, 0, 0, 0), name="+y"), EsGoal(pose=(0, -25, 0, 0, 0, 0), name="-y"),
         EsGoal(pose=(0, 0, 10, 0, 0, 0), name="+z"), EsGoal(pose=(0, 0, -10, 0, 0, 0), name="-z")]
"""Table 2's goals [x, y, z, alpha, beta, gamma] (mm, deg); forces: keep the grasp's."""

PAPER_TABLE2: dict[str, tuple[tuple[float, ...], float, float]] = {
    "+x": ((24.9, 0.11, -1.21, 0.24, -1.54, -0.07), 1.21, 1.56),
    "-x": ((-26.6, -3.41, 1.87, -2.60, 0.88, 1.19), 4.20, 3.44),
    "+y": ((-1.76, 24.5, 0.99, -6.63, 0.02, 0.15), 2.08, 6.64),
    "-y": ((-0.99, -26.3, 0.11, 0.24, -0.09, 0.07), 1.60, 0.26),
    "+z": ((-1.54, -0.88, 9.78, 0.73, 2.88, 0.33), 1.79, 2.99),
    "-z": ((0.11, -1.65, -9.01, -0.53, -7.45, 0.33), 1.93, 7.51),
}
"""Table 2: actual final position, P. error (mm), O. error (deg) on the Utah/MIT hand."""

PAPER_GENERATIONS = {"+x": "63", "-y": "48"}
"""Generations to the paper's threshold (Figures 6 and 7; about 50 on average, section 3)."""

THRESHOLD = -25.0
"""The strict level (OptimizerSpec's default): 2.1 mm and 3.7 deg, Table 2's MEAN errors, give
f = -(2 x 2.1^2 + 3.7^2) = -22; but f of the mean error is not the mean of the rows' f (the
square of a mean is not the mean of the squares), and three of Table 2's six rows are below it
(`paper_row_f`): a level stricter than the paper's results."""

PAPER_THRESHOLD = -65.0
"""The level every Table 2 row met: f of each row's pose errors alone with the paper's weights
is -5.4 to -63.3 (`paper_row_f`), so the paper's unstated stopping threshold was at or below
-63.3; -65 allows for that and is what Table 2 stops at here."""


def paper_row_f() -> dict[str, float]:
    """f of each Table 2 row from its goal and actual final pose alone (eq. 1, weights 2 per
    mm^2 and 1 per deg^2; the paper gives no forces)."""
    w = np.asarray(DEFAULT_WEIGHTS[:6], dtype=float)
    return {g.name: -float(np.sum(w * (np.subtract(g.pose, PAPER_TABLE2[g.name][0])) ** 2))
            for g in GOALS}


LOOSE_THRESHOLD = -100.0
"""A coarse level (e.g. 4 mm and 7 deg, or 2 mm, 8 deg and 1 N of force error): how fast each
optimiser gets near, and a level to compare on should a hand not reach the paper's."""

THRESHOLDS = (PAPER_THRESHOLD, THRESHOLD, LOOSE_THRESHOLD)

METHODS = ("modified_es", "modified_es_basis", "one_plus_one", "cma")
LABELS = {"modified_es": "modified ES", "modified_es_basis": "modified ES on a measured basis",
          "one_plus_one": "(1+1)-ES", "cma": "CMA-ES"}
TRIALS_PER_GENERATION = {"modified_es": 3, "modified_es_basis": 3, "one_plus_one": 1, "cma": 3}
"""Parent, mutant and extrapolant; one mutant (plus x0 in the first generation); popsize 3."""
PROBE_TRIALS = {"modified_es_basis": 12}
"""Trials before the first generation: the measured basis's probes (OptimizerSpec.precondition,
beyond the paper: orchestrator/learners/es_condition.py)."""

PROTOTYPES = [ObjectSpec(shape="box", size_mm=(60, 40, 40), mass_g=75, name="box 60x40x40"),
              ObjectSpec(shape="box", size_mm=(60, 50, 40), mass_g=90, name="box 60x50x40")]
"""Table 1's rows; the first is the paper's Table 2 object (and the default scene's box). The
hand pinches across y, so the boxes differ in width: that is what changes the grasp's j."""

NEW_OBJECTS = [ObjectSpec(shape="box", size_mm=(60, 45, 40), mass_g=83, name="box 60x45x40"),
               ObjectSpec(shape="cylinder", size_mm=(45, 45, 60), mass_g=80,
                          name="cylinder d45x60"),
               ObjectSpec(shape="hex_prism", size_mm=(50, 50, 60), mass_g=80,
                          name="hex prism 50x60")]
"""Objects that were not prototypes (each held by the grasp alone; checked with a zero command)."""

NOISE = NoiseSpec()
WEIGHTS = list(DEFAULT_WEIGHTS)
TABLE_NAME = "fuentes"


@dataclass(frozen=True)
class Budget:
    """How much to run: which goals, generations per table entry and per compared run, seeds."""

    goals: tuple[str, ...]
    table_generations: int
    compare_generations: int
    seeds: int


FULL = Budget(goals=tuple(g.name for g in GOALS), table_generations=300,
              compare_generations=200, seeds=10)
QUICK = Budget(goals=("+x", "-z"), table_generations=20, compare_generations=20, seeds=1)


def trials_to(method: str, history: list[float], threshold: float) -> int | None:
    """Trials until the optimiser's own stopping value first reached `threshold` (None: never)."""
    hits = np.flatnonzero(np.asarray(history, dtype=float) >= threshold)
    if hits.size == 0:
        return None
    generations = int(hits[0]) + 1
    return (TRIALS_PER_GENERATION[method] * generations + (method == "one_plus_one")
            + PROBE_TRIALS.get(method, 0))


def true_f(result: dict[str, Any]) -> float:
    """f of the final command's noise-free perception (drops penalised as in the learner)."""
    if not result.get("true_perception"):
        return float("-inf")
    return quality(np.asarray(result["goal_vector"]), np.asarray(result["true_perception"]),
                   np.asarray(WEIGHTS, dtype=float)) - (1e6 if result.get("dropped") else 0.0)


def f_terms(result: dict[str, Any]) -> tuple[float, float, float]:
    """The position, orientation and force parts of -f for the final noise-free perception:
    which error keeps a goal from its threshold."""
    d2 = np.asarray(WEIGHTS) * (np.asarray(result["goal_vector"])
                                - np.asarray(result["true_perception"])) ** 2
    return float(d2[:3].sum()), float(d2[3:6].sum()), float(d2[6:].sum())


def row_f_text() -> str:
    """The paper's rows' pose-only f, as text for the reports."""
    return ", ".join(f"{g} {v:.1f}" for g, v in paper_row_f().items())


def generations_to(runs: list[dict[str, Any]], threshold: float) -> tuple[float, int, int]:
    """Median generations of the modified-ES runs to `threshold` (unreached: inf), reached, n."""
    sel = [r["result"]["history"] for r in runs if r["method"] == "modified_es"]
    gens = [trials_to("modified_es", h, threshold) for h in sel]
    values = [float("inf") if g is None else g / 3 for g in gens]
    med = quantiles(values)[1] if values else float("nan")
    return med, sum(g is not None for g in gens), len(sel)


def quantiles(values: list[float]) -> tuple[float, float, float]:
    """25th, 50th and 75th percentiles by the empirical CDF (no interpolation, so a run that
    never reached the threshold, counted as infinite, is never averaged with a finite one)."""
    q = np.quantile(np.asarray(values, dtype=float), [0.25, 0.5, 0.75], method="inverted_cdf")
    return float(q[0]), float(q[1]), float(q[2])


def fmt_trials(v: float, budget: int) -> str:
    """A count of trials or generations, or `>budget` for a run that never got there."""
    return f">{budget}" if not np.isfinite(v) else f"{v:.0f}"
