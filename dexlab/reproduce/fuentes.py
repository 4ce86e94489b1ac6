"""`dexlab reproduce fuentes`: Fuentes & Nelson (1998) section 3 in simulation.

Learns in-process (orchestrator.local.run_local over the real `es_trial` executor, spread over
two processes): Table 2 (the six translation goals learned with the modified ES, beside the
paper's values), learning curves like Figures 6-8, the modified ES against a (1+1)-ES and CMA-ES
in trials to threshold over seeds at equal trial budgets. The look-up of section 2.2 on objects
that were not prototypes (Figure 9's generalisation) runs through the service: the learned table
goes into an embedded stack's store and every object and goal is an `es_apply` job.

Trials to a threshold are read from each run's per-generation history of the optimiser's own
stopping value (the re-executed parent for the modified ES, the stored parent value for the
(1+1)-ES, the best sample for CMA-ES): the generation at which `stop()` would have reported
"target", since stopping earlier never changes the trials before it. So one full-budget run
per seed gives trials to every threshold and the final quality at equal budget.
"""

from __future__ import annotations

import json
import socket
import time
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from client import Client
from dexlab.reproduce import insertion
from methods.es.quality import pose_errors, quality
from orchestrator.learners.es import EsPrimitiveLearner, EsTableLearner
from orchestrator.local import run_local
from schemas.es import (
    DEFAULT_WEIGHTS,
    EsApplyJob,
    EsApplyResult,
    EsGoal,
    EsPrimitiveData,
    EsPrimitiveJob,
    EsScene,
    EsTableJob,
    NoiseSpec,
    ObjectSpec,
    OptimizerSpec,
)
from schemas.store import Primitive, Provenance
from services.stack import Stack
from workers.executors.es import process_executor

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
QUICK = Budget(goals=("+x", "-z"), table_generations=30, compare_generations=30, seeds=1)


def _learn_table(index: int, obj: ObjectSpec, goals: list[EsGoal], generations: int
                 ) -> dict[str, Any]:
    """Learn one prototype's row of table 1 with the modified ES, stopping at PAPER_THRESHOLD
    (the paper's stopping rule: the first re-executed parent at the level its rows met, one
    reading, not the confirmed stop learners default to)."""
    spec = EsTableJob(name=f"fuentes {obj.name}", seed=index, objects=[obj], goals=goals,
                      optimizer=OptimizerSpec(threshold=PAPER_THRESHOLD, stop_rule="single",
                                              max_generations=generations),
                      weights=WEIGHTS, noise=NOISE, table=TABLE_NAME)
    t0 = time.perf_counter()
    learner = run_local(EsTableLearner(spec), process_executor().run)
    return {"kind": "table", "index": index, "result": learner.result(),
            "primitives": [p.data for p in learner.take_primitives()],
            "wall_s": time.perf_counter() - t0}


def _learn_primitive(method: str, goal: EsGoal, seed: int, generations: int) -> dict[str, Any]:
    """One full-budget run of `method` on `goal` (threshold 0: never met, so never stops early)."""
    basis = method == "modified_es_basis"
    spec = EsPrimitiveJob(name=f"fuentes {method} {goal.name}", seed=seed, goal=goal,
                          optimizer=OptimizerSpec(method="modified_es" if basis else method,
                                                  precondition=basis, threshold=0.0,
                                                  max_generations=generations),
                          weights=WEIGHTS, noise=NOISE, table=TABLE_NAME)
    t0 = time.perf_counter()
    result = run_local(EsPrimitiveLearner(spec), process_executor().run).result()
    return {"kind": "compare", "method": method, "goal": goal.name, "seed": seed,
            "result": result, "wall_s": time.perf_counter() - t0}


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


def _row_f_text() -> str:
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


def _vec(values: list[float], digits: int = 2) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


# --- Table 2 and Figures 6-8 -------------------------------------------------------------------
def _table2(entries: list[dict[str, Any]], budget: Budget) -> list[str]:
    """Table 2's rows from the first prototype's entries, beside the paper's."""
    lines = ["# Table 2: goals, final perceptions and errors (modified ES)", "",
             f"Object {PROTOTYPES[0].name}, {PROTOTYPES[0].mass_g:.0f} g. Each goal learned until "
             f"the re-executed parent's f >= {PAPER_THRESHOLD:g} (the level every paper row met: "
             f"its rows' f from pose errors alone, {_row_f_text()}) or "
             f"{budget.table_generations} "
             "generations; the learned command is then executed once more and measured (the "
             "'final perception'). Errors are norms over position (mm) and orientation (deg), as "
             "the paper's; 'meas.' from the noisy perception (what the paper could measure), "
             "'true' from the simulator's noise-free pose. "
             "'-f terms' splits the true f into its position, orientation and force parts.", "",
             "| goal | final perception, measured | final perception, true | P. err meas. / true "
             "(mm) | O. err meas. / true (deg) | f true | -f terms pos / orient / force | "
             + " | ".join(f"gens to f>={t:g}" for t in THRESHOLDS)
             + " | paper: actual final position | paper P. err | paper O. err | paper f (pose) "
             "| paper gens |",
             "|---|---|---|---|---|---|---|" + "---|" * len(THRESHOLDS) + "---|---|---|---|---|"]
    row_f = paper_row_f()
    for e in entries:
        goal = e["pose_goal"]
        pm, om = pose_errors(goal, e["perception"])
        pt, ot = pose_errors(goal, e["true_perception"])
        gens = {t: trials_to("modified_es", e["history"], t) for t in THRESHOLDS}
        gtxt = {t: "not reached" if v is None else str(v // 3) for t, v in gens.items()}
        paper, ppe, poe = PAPER_TABLE2[e["goal"]]
        lines.append(
            f"| {e['goal']} {_vec(goal, 0)} | {_vec(e['perception'][:6])} | "
            f"{_vec(e['true_perception'][:6])} | {pm:.2f} / {pt:.2f} | {om:.2f} / {ot:.2f} | "
            f"{true_f(e):.1f} | {' / '.join(f'{v:.0f}' for v in f_terms(e))} | "
            + " | ".join(gtxt[t] for t in THRESHOLDS) + f" | {_vec(paper)} | "
            f"{ppe:.2f} | {poe:.2f} | {row_f[e['goal']]:.1f} | "
            f"{PAPER_GENERATIONS.get(e['goal'], '-')} |")
    return lines


def _learning_curves(entries: list[dict[str, Any]], runs: list[dict[str, Any]],
                     path: Path) -> Path:
    """f of the parent per generation for each goal (cf. Figures 6-8), the Table 2 run in bold
    over the compared modified-ES seeds."""
    n = len(entries)
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    for ax, e in zip(axes.flat, entries, strict=False):
        for r in runs:
            if r["method"] == "modified_es" and r["goal"] == e["goal"]:
                h = r["result"]["history"]
                ax.plot(np.arange(1, len(h) + 1), h, color="0.75", lw=0.7)
        h = e["history"]
        ax.plot(np.arange(1, len(h) + 1), h, color="C0", lw=1.8, label="Table 2 run")
        for t, ls in zip(THRESHOLDS, ("-.", "--", ":"), strict=True):
            ax.axhline(t, color="k", ls=ls, lw=0.8, label=f"f = {t:g}")
        ax.set_yscale("symlog", linthresh=10)
        ax.set_ylim(top=0)
        ax.set_title(f"goal {e['goal']} {_vec(e['pose_goal'][:3], 0)} mm")
        ax.set_xlabel("generation")
        ax.set_ylabel("f of the parent")
    axes.flat[0].legend(fontsize=7, loc="lower right")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Modified ES on the simulated hand (cf. Figures 6-8; grey: other seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- optimiser comparison ---------------------------------------------------------------------
def _compare_stats(runs: list[dict[str, Any]], method: str, goal: str | None,
                   threshold: float) -> dict[str, Any]:
    """Trials to `threshold` (inf when not reached) and final quality of one method's runs."""
    sel = [r for r in runs if r["method"] == method and (goal is None or r["goal"] == goal)]
    trials = [trials_to(method, r["result"]["history"], threshold) for r in sel]
    values = [float("inf") if t is None else float(t) for t in trials]
    errors = [pose_errors(r["result"]["pose_goal"], r["result"]["true_perception"])
              if r["result"].get("true_perception") else (float("nan"),) * 2 for r in sel]
    return {"n": len(sel), "reached": sum(t is not None for t in trials), "trials": values,
            "quantiles": quantiles(values) if values else (float("nan"),) * 3,
            "median_reached": float(np.median([t for t in trials if t is not None]))
            if any(t is not None for t in trials) else float("nan"),
            "verified": sum(true_f(r["result"]) >= threshold for r in sel),
            "final_pos_mm": float(np.nanmedian([e[0] for e in errors])),
            "final_orient_deg": float(np.nanmedian([e[1] for e in errors])),
            "final_f_true": float(np.median([true_f(r["result"]) for r in sel]))}


def _optimizers_md(runs: list[dict[str, Any]], budget: Budget) -> tuple[list[str], dict]:
    """The comparison tables: per threshold, goal and method, and over all goals."""
    trial_budget = 3 * budget.compare_generations
    lines = ["# Modified ES vs (1+1)-ES vs CMA-ES: trials to threshold", "",
             f"{budget.seeds} seeds per goal and method; equal trial budgets of {trial_budget} "
             f"trials ({budget.compare_generations} generations of 3 trials for the modified ES "
             f"and CMA-ES, {3 * budget.compare_generations} generations of 1 trial for the "
             "(1+1)-ES). 'Trials' counts the trials until the optimiser's own stopping value "
             "first reached the threshold: the re-executed parent's f (modified ES), the stored "
             "parent's f (1+1, never re-measured) or the best sample's f (CMA-ES). Median and "
             f"IQR count unreached runs as >{trial_budget}. 'Verified' counts the runs whose "
             "final command (after the whole budget; CMA-ES's mean) has a noise-free f at or "
             "above the threshold; the last three columns are medians of that final command's "
             "noise-free errors.", ""]
    table: dict[str, Any] = {}
    for threshold in THRESHOLDS:
        lines += [f"## Threshold f >= {threshold:g}", "",
                  "| goal | method | reached | median trials | IQR | median trials (reached) | "
                  "verified at end | final P. err (mm) | final O. err (deg) | final f true |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for goal in [*budget.goals, None]:
            for method in METHODS:
                s = _compare_stats(runs, method, goal, threshold)
                table[f"{threshold:g}/{goal or 'all'}/{method}"] = s
                q1, med, q3 = s["quantiles"]
                mr = "-" if np.isnan(s["median_reached"]) else f"{s['median_reached']:.0f}"
                lines.append(
                    f"| {goal or '**all**'} | {LABELS[method]} | {s['reached']}/{s['n']} | "
                    f"{fmt_trials(med, trial_budget)} | {fmt_trials(q1, trial_budget)}-"
                    f"{fmt_trials(q3, trial_budget)} | {mr} | {s['verified']}/{s['n']} | "
                    f"{s['final_pos_mm']:.2f} | {s['final_orient_deg']:.2f} | "
                    f"{s['final_f_true']:.1f} |")
        lines.append("")
    return lines, table


def _optimizers_png(runs: list[dict[str, Any]], budget: Budget, path: Path) -> Path:
    """Per threshold (rows) and goal (columns): the fraction of seeds that reached the threshold
    within n trials, per method (an empirical CDF: its median, spread and final reach rate)."""
    trial_budget = 3 * budget.compare_generations
    goals = budget.goals
    fig, axes = plt.subplots(len(THRESHOLDS), len(goals),
                             figsize=(3.2 * len(goals), 2.8 * len(THRESHOLDS)), squeeze=False)
    grid = np.arange(0, trial_budget + 1)
    for row, threshold in enumerate(THRESHOLDS):
        for col, goal in enumerate(goals):
            ax = axes[row, col]
            for k, method in enumerate(METHODS):
                s = _compare_stats(runs, method, goal, threshold)
                t = np.asarray(s["trials"])
                frac = [(t <= g).mean() if t.size else 0.0 for g in grid]
                ax.step(grid, frac, where="post", color=f"C{k}", label=LABELS[method])
            ax.set_ylim(-0.03, 1.03)
            ax.set_title(f"{goal}, f >= {threshold:g}", fontsize=9)
            if row == len(THRESHOLDS) - 1:
                ax.set_xlabel("trials")
            if col == 0:
                ax.set_ylabel("fraction of seeds reached")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Trials to threshold, {budget.seeds} seeds per goal, equal budgets of "
                 f"{trial_budget} trials")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- generalisation ---------------------------------------------------------------------------
def _free_endpoint() -> str:
    """A loopback endpoint on a port nothing listens on now (the generalisation's stack)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _apply_all(dx: Client, jobs: list[EsApplyJob]) -> list[EsApplyResult]:
    """Submit every es_apply job at once (the workers share them), then collect the results."""
    handles = [dx.submit(job) for job in jobs]
    out = []
    for job, handle in zip(jobs, handles, strict=True):
        status = handle.wait(timeout=300)
        if status.state != "done" or status.result is None:
            raise RuntimeError(f"es_apply for {job.scene.object.name} {job.goal.name}: "
                               f"{status.state}, {status.error}")
        out.append(EsApplyResult.model_validate(status.result))
    return out


def _generalise(primitives: list[EsPrimitiveData], goals: list[EsGoal], data_dir: Path
                ) -> list[dict[str, Any]]:
    """Section 2.2's look-up for every test object and goal, executed once (noise-free score),
    as es_apply jobs on a stack whose store holds the learned table.

    Also executes the nearest prototype's own command for the goal (an es_apply job given that
    command), to show what the interpolation between the two rows adds."""
    by_cell = {(p.object.name, tuple(p.goal)): p for p in primitives}
    objects = [*PROTOTYPES, *NEW_OBJECTS]
    created = time.time()
    table = [Primitive(id=f"fuentes.o{PROTOTYPES.index(p.object)}.g{k}", table=TABLE_NAME,
                       quality=p.f, data=p, provenance=Provenance(
                           job_id="reproduce-fuentes", job_kind="es_table", created_at=created))
             for k, p in enumerate(primitives)]

    def job(obj: ObjectSpec, goal: EsGoal, seed: int, command: list[float] | None = None
            ) -> EsApplyJob:
        return EsApplyJob(scene=EsScene(object=obj), goal=goal, table=TABLE_NAME,
                          command=command, weights=WEIGHTS, threshold=THRESHOLD, noise=NOISE,
                          seed=seed)

    with Stack(data_dir, _free_endpoint(), workers=2) as stack, \
            Client(connect=stack.endpoint, prefix=stack.prefix, timeout=30) as dx:
        dx.store.put_many(table)
        looked = _apply_all(dx, [job(obj, goal, 100 + k) for obj in objects
                                 for k, goal in enumerate(goals)])
        distances, nearest = {}, {}
        for i, obj in enumerate(objects):
            j_m = looked[i * len(goals)].hand_config  # the grasp, the same for every goal
            distances[obj.name] = {p.name: float(np.linalg.norm(np.subtract(
                j_m, by_cell[(p.name, tuple(goals[0].pose))].hand_config))) for p in PROTOTYPES}
            nearest[obj.name] = min(distances[obj.name], key=distances[obj.name].__getitem__)
        plain = _apply_all(dx, [
            job(obj, goal, 200 + k, by_cell[(nearest[obj.name], tuple(goal.pose))].command)
            for obj in objects for k, goal in enumerate(goals)])
    out = []
    cells = [(obj, goal) for obj in objects for goal in goals]
    for (obj, goal), a, own in zip(cells, looked, plain, strict=True):
        out.append({
            "object": obj.name, "prototype": obj in PROTOTYPES, "goal": goal.name,
            "pose_goal": list(goal.pose), "hold_at_zero": a.held_at_zero,
            "config_distances": distances[obj.name], "nearest": nearest[obj.name],
            "weights": {n.primitive_id: n.weight for n in a.neighbours},
            "extrapolated": a.extrapolated, "command": a.command,
            "true_perception": a.true_perception, "dropped": a.dropped,
            "errors": (a.position_error_mm, a.orientation_error_deg),
            "nearest_errors": (own.position_error_mm, own.orientation_error_deg),
            "nearest_dropped": own.dropped})
    return out


def _generalisation_md(rows: list[dict[str, Any]], table_entries: list[dict[str, Any]]
                       ) -> list[str]:
    learned = {(e["object"], e["goal"]): e for e in table_entries}
    lines = ["# Generalisation to objects that were not prototypes (section 2.2, Figure 9)", "",
             f"Table 1 learned with the modified ES for {len(PROTOTYPES)} prototypes ("
             + ", ".join(p.name for p in PROTOTYPES)
             + f") x {len(table_entries) // len(PROTOTYPES)} goals. Each test object and goal is "
             "an es_apply job on an embedded stack whose store holds the table: the workers "
             "grasp the object, its measured configuration j_m and the goal give the command by "
             "the paper's two-by-two interpolation (the store's lookup index), and the workers "
             "execute it once, scored on the noise-free pose (recordings in `stack/records/`). "
             "'extrapolated': j_m or the goal lies farther from its nearest table entry than the "
             "two entries used are apart. 'nearest prototype' executes the nearest row's own "
             "command instead (an es_apply job given that command). 'learned' is the prototype "
             "entry's own final error (from its learning).", "",
             "| object | distance of j_m to each prototype j (rad) | goal | looked-up: P. err "
             "(mm) | O. err (deg) | dropped | extrapolated | nearest prototype: P. err | O. err "
             "| learned entry P. / O. err |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dist = ", ".join(f"{v:.3f}" for v in r["config_distances"].values())
        e = learned[(r["nearest"], r["goal"])]
        lp, lo = pose_errors(e["pose_goal"], e["true_perception"])
        lines.append(f"| {r['object']}{' (prototype)' if r['prototype'] else ''} | {dist} | "
                     f"{r['goal']} | {r['errors'][0]:.2f} | {r['errors'][1]:.2f} | "
                     f"{r['dropped']} | {r['extrapolated']} | {r['nearest_errors'][0]:.2f} | "
                     f"{r['nearest_errors'][1]:.2f} | {lp:.2f} / {lo:.2f} |")
    new = [r for r in rows if not r["prototype"]]
    if new:
        lines += ["", f"New objects, median over {len(new)} object-goal pairs: looked-up "
                  f"{np.median([r['errors'][0] for r in new]):.2f} mm / "
                  f"{np.median([r['errors'][1] for r in new]):.2f} deg, nearest prototype's "
                  f"command {np.median([r['nearest_errors'][0] for r in new]):.2f} mm / "
                  f"{np.median([r['nearest_errors'][1] for r in new]):.2f} deg; "
                  f"{sum(r['dropped'] for r in new)} drops, {sum(r['extrapolated'] for r in new)} "
                  "extrapolated; every test object held under the "
                  f"zero command: {all(r['hold_at_zero'] for r in rows)}. (Doing nothing "
                  "would leave the goal itself as the error: 25 mm for x/y, 10 mm for z.)"]
    return lines


# --- the run ----------------------------------------------------------------------------------
def _run_all(budget: Budget, goals: list[EsGoal]) -> tuple[list[dict], list[dict], float]:
    """All learning runs over two processes (a tqdm bar over runs): tables first, then seeds."""
    started = time.monotonic()
    tables: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=2) as pool:
        futures: list[Future] = [pool.submit(_learn_table, i, obj, goals, budget.table_generations)
                                 for i, obj in enumerate(PROTOTYPES)]
        for seed in range(budget.seeds):
            for goal in goals:
                for method in METHODS:
                    gens = budget.compare_generations * (3 if method == "one_plus_one" else 1)
                    futures.append(pool.submit(_learn_primitive, method, goal, seed, gens))
        for fut in tqdm(as_completed(futures), total=len(futures), desc="fuentes", unit="run"):
            out = fut.result()
            (tables if out["kind"] == "table" else runs).append(out)
    tables.sort(key=lambda t: t["index"])
    return tables, runs, time.monotonic() - started


def run(out_dir: Path, *, quick: bool = False) -> Path:
    """Run the reproduction into `out_dir`: results.json (raw), then the reports `write` makes
    from it; returns report.md's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    budget = QUICK if quick else FULL
    goals = [g for g in GOALS if g.name in budget.goals]
    tables, runs, learn_s = _run_all(budget, goals)
    t0 = time.monotonic()
    general = _generalise([p for t in tables for p in t["primitives"]], goals, out_dir / "stack")
    raw = {"quick": quick, "budget": budget.__dict__, "thresholds": THRESHOLDS,
           "tables": [{k: v for k, v in t.items() if k != "primitives"} for t in tables],
           "runs": runs, "generalisation": general, "learn_s": learn_s,
           "general_s": time.monotonic() - t0}
    (out_dir / "results.json").write_text(json.dumps(raw))
    report = write(out_dir, raw)
    study = insertion.run(out_dir, quick=quick)
    with report.open("a") as f:
        f.write(f"\n## Insertion task (section 3.1)\n\nThe scripted operator inserted the "
                f"hexagonal peg in {study['successes']}/{study['starts']} randomised starts "
                f"({study['success_rate']:.0%}; the paper: over 90%), median "
                f"{study['moves_median']} moves: `insertion.md`, `insertion.png`.\n")
    return report


def write(out_dir: Path, raw: dict[str, Any]) -> Path:
    """table2.md, learning_curves.png, optimizers.md/.png, generalisation.md and report.md from
    a run's raw results (results.json), so the reports can be remade without re-learning."""
    budget = Budget(**{k: tuple(v) if k == "goals" else v for k, v in raw["budget"].items()})
    tables, runs, general = raw["tables"], raw["runs"], raw["generalisation"]
    table_entries = [e for t in tables for e in t["result"]["entries"]]
    row0 = tables[0]["result"]["entries"]
    (out_dir / "table2.md").write_text("\n".join(_table2(row0, budget)) + "\n")
    curves = _learning_curves(row0, runs, out_dir / "learning_curves.png")
    opt_lines, opt_table = _optimizers_md(runs, budget)
    (out_dir / "optimizers.md").write_text("\n".join(opt_lines) + "\n")
    opt_png = _optimizers_png(runs, budget, out_dir / "optimizers.png")
    (out_dir / "generalisation.md").write_text(
        "\n".join(_generalisation_md(general, table_entries)) + "\n")
    report = out_dir / "report.md"
    report.write_text("\n".join(_report(raw, budget, row0, opt_table, curves, opt_png)) + "\n")
    return report


def _report(raw: dict[str, Any], budget: Budget, row0: list[dict], opt: dict, curves: Path,
            opt_png: Path) -> list[str]:
    """report.md: settings, the three results in brief, and the differences from the paper."""
    spec = OptimizerSpec()
    general = raw["generalisation"]
    cpu = sum(r["wall_s"] for r in raw["runs"]) + sum(t["wall_s"] for t in raw["tables"])
    errs = [pose_errors(e["pose_goal"], e["true_perception"]) for e in row0]
    paper = [PAPER_TABLE2[e["goal"]][1:] for e in row0]
    reached = {t: sum(trials_to("modified_es", e["history"], t) is not None for e in row0)
               for t in THRESHOLDS}
    new = [r for r in general if not r["prototype"]]
    lines = [
        "# Fuentes & Nelson (1998), section 3, in Dexlab simulation", "",
        f"Quick run: {raw['quick']}. Learning {raw['learn_s']:.0f} s wall on 2 processes "
        f"({cpu:.0f} s of run time summed over runs), look-ups {raw['general_s']:.0f} s.", "",
        "## Settings", "",
        f"- Hand: the default simulated Utah/MIT-like hand (HandSpec()), two virtual fingers x 3 "
        f"dofs (6-D command, rad); object for Table 2: {PROTOTYPES[0].name}, "
        f"{PROTOTYPES[0].mass_g:.0f} g.",
        f"- Noise: {NOISE.pose_mm} mm and {NOISE.pose_deg} deg on the pose, {NOISE.force_n} N on "
        f"each fingertip force, tactile hysteresis {NOISE.hysteresis} of the peak excess.",
        f"- Weights w = {WEIGHTS} (section 3); force goals keep the grasp's forces, as the paper.",
        f"- Optimisers: sigma0 = {spec.sigma0}, lambda0 = {spec.lambda0} rad, c_d = {spec.c_d}, "
        f"alpha = {spec.alpha}, window {spec.window} (modified ES and the 1/5 rule of the "
        f"(1+1)-ES), 1/5 rule applied {spec.step_schedule.replace('_', ' ')}; CMA-ES popsize 3, "
        "sigma0 the same. Start x0 = 0.",
        f"- Thresholds: f >= {PAPER_THRESHOLD:g}, the paper's level: the paper stopped each "
        "primitive at an unstated threshold, so every Table 2 row met it; f of each row's pose "
        f"errors alone (its weights, no force term) is {_row_f_text()}, so its threshold was "
        f"-63.3 or lower. f >= {THRESHOLD:g}, a stricter level (f of Table 2's MEAN errors, "
        "2.1 mm and 3.7 deg, is -22, but three of its six rows are below -25: the square of the "
        f"mean error is not the mean of the squares; OptimizerSpec's default). "
        f"f >= {LOOSE_THRESHOLD:g}, a coarse level (about 4 mm and 7 deg).",
        f"- Budgets: Table 2 and the generalisation table stop at f >= {PAPER_THRESHOLD:g} or "
        f"{budget.table_generations} generations; the comparison gives every run "
        f"{3 * budget.compare_generations} trials, {budget.seeds} seeds (0..{budget.seeds - 1}) "
        f"per goal and method, goals {', '.join(budget.goals)}.",
        "", "## Results", "",
        f"- [Table 2](table2.md): median noise-free error {np.median([e[0] for e in errs]):.2f} "
        f"mm / {np.median([e[1] for e in errs]):.2f} deg (paper "
        f"{np.median([p[0] for p in paper]):.2f} mm / {np.median([p[1] for p in paper]):.2f} "
        "deg on the same goals); goals reached: "
        + ", ".join(f"{reached[t]}/{len(row0)} f >= {t:g}" for t in THRESHOLDS) + ".",
        "- Generations to threshold, modified ES, median over the comparison's "
        f"{budget.seeds} seeds x {len(budget.goals)} goals (unreached: "
        f">{budget.compare_generations}): "
        + "; ".join(_gens_text(raw["runs"], t, budget) for t in (PAPER_THRESHOLD, THRESHOLD))
        + " (the paper: about 50 on average, 63 for +x, 48 for -y, to its own threshold).",
        f"- Learning curves (cf. Figures 6-8): ![curves]({curves.name})",
        "- [Optimiser comparison](optimizers.md), over all goals (median trials, IQR, reached):",
    ]
    for t in THRESHOLDS:
        parts = []
        for m in METHODS:
            s = opt[f"{t:g}/all/{m}"]
            q1, med, q3 = s["quantiles"]
            b = 3 * budget.compare_generations
            parts.append(f"{LABELS[m]} {fmt_trials(med, b)} ({fmt_trials(q1, b)}-"
                         f"{fmt_trials(q3, b)}), {s['reached']}/{s['n']}")
        lines.append(f"  - f >= {t:g}: " + "; ".join(parts))
    lines.append(f"  ![optimisers]({opt_png.name})")
    if new:
        lines.append(
            f"- [Generalisation](generalisation.md): on {len(NEW_OBJECTS)} objects that were not "
            f"prototypes, the looked-up commands left a median "
            f"{np.median([r['errors'][0] for r in new]):.2f} mm / "
            f"{np.median([r['errors'][1] for r in new]):.2f} deg ({sum(r['dropped'] for r in new)}"
            f" drops of {len(new)}).")
    lines += [
        "", "## Differences from the paper", "", *_differences(raw, budget, row0, opt),
    ]
    return lines


def _gens_text(runs: list[dict[str, Any]], threshold: float, budget: Budget) -> str:
    """'f >= t: median generations (reached/n)' for the report."""
    med, reached, n = generations_to(runs, threshold)
    return (f"f >= {threshold:g}: {fmt_trials(med, budget.compare_generations)} "
            f"({reached}/{n} reached)")


def _differences(raw: dict[str, Any], budget: Budget, row0: list[dict], opt: dict
                 ) -> list[str]:
    """The discussion of how this run differs from the paper's section 3, with its numbers."""
    b = 3 * budget.compare_generations
    o_err = [pose_errors(e["pose_goal"], e["true_perception"])[1] for e in row0]
    gens = [trials_to("modified_es", e["history"], PAPER_THRESHOLD) for e in row0]
    gens_txt = ", ".join(f"{e['goal']} {'not reached' if g is None else g // 3}"
                         for e, g in zip(row0, gens, strict=True))
    med = {m: opt[f"{THRESHOLD:g}/all/{m}"] for m in METHODS}
    level = opt[f"{PAPER_THRESHOLD:g}/all/modified_es"]
    slow = max(budget.goals,
               key=lambda g: opt[f"{PAPER_THRESHOLD:g}/{g}/modified_es"]["quantiles"][1])
    one = [r["result"] for r in raw["runs"] if r["method"] == "one_plus_one"]
    stored = float(np.median([r["history"][-1] for r in one])) if one else float("nan")
    true_one = float(np.median([true_f(r) for r in one])) if one else float("nan")
    general = [r for r in raw["generalisation"] if not r["prototype"]]
    lines = [
        "- A simulated hand, not the Utah/MIT hand: geometry, compliance and contact differ, "
        "so these numbers hold for the simulated hand (its geometry: scenes/"
        f"utah_hand.py). Orientation errors of Table 2 here: {min(o_err):.2f}-{max(o_err):.2f} "
        "deg (the paper: 0.26-7.51 deg).",
        "- The paper ran each primitive until an unstated precision threshold, about 50 "
        "generations on average (63 for +x, 48 for -y); every row it reports met f >= "
        f"{PAPER_THRESHOLD:g} on its pose alone, the level Table 2 stops at here. Generations to "
        f"f >= {PAPER_THRESHOLD:g} in the Table 2 runs here: {gens_txt}; over the comparison's "
        f"seeds the modified ES needed a median {fmt_trials(level['quantiles'][1], b)} trials "
        f"({level['reached']}/{level['n']} reached within {b}); the slowest goal was {slow}. "
        f"The stricter f >= {THRESHOLD:g} is below three of the paper's six rows; the force "
        "term (10 per N^2, hysteresis included) weighs in on ours too.",
        "- The sensors are simulated: Gaussian pose noise and tactile noise with hysteresis, "
        "seeded per trial, in place of a Flock of Birds tracker and Interlink FSRs; the "
        "noise-free pose ('true') is available here, which the paper could not measure.",
        "- The paper reports one run per goal and no peer optimiser; here every goal has "
        f"{budget.seeds} seeds, two peers and the modified ES on a measured basis. CMA-ES "
        f"(popsize 3, the same trials per generation) reached f >= {THRESHOLD:g} in a median "
        f"{fmt_trials(med['cma']['quantiles'][1], b)} trials ({med['cma']['reached']}/"
        f"{med['cma']['n']}, {med['cma']['verified']} verified noise-free at the end) against "
        f"the modified ES's {fmt_trials(med['modified_es']['quantiles'][1], b)} "
        f"({med['modified_es']['reached']}/{med['modified_es']['n']}, "
        f"{med['modified_es']['verified']} verified); CMA-ES stops on its best single sample "
        "(optimistic under noise), which the 'verified' column checks. The plain (1+1)-ES, "
        f"which never re-measures its parent, reached it {med['one_plus_one']['reached']}/"
        f"{med['one_plus_one']['n']} times: its stored parent value ended at a median f = "
        f"{stored:.0f} while that parent's noise-free f was {true_one:.0f}, the lucky, "
        "over-valued parent that section 2.2's re-execution of the parent guards against.",
    ]
    if general:
        lines.append(
            "- Generalisation: the paper shows one new object qualitatively (Figure 9); here "
            f"{len(NEW_OBJECTS)} new objects x {len(budget.goals)} goals are measured: the "
            f"interpolated commands left {np.median([r['errors'][0] for r in general]):.2f} mm / "
            f"{np.median([r['errors'][1] for r in general]):.2f} deg (median), the nearest "
            "prototype's own command "
            f"{np.median([r['nearest_errors'][0] for r in general]):.2f} mm / "
            f"{np.median([r['nearest_errors'][1] for r in general]):.2f} deg.")
    return lines
