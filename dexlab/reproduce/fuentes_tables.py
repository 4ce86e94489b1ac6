"""The files of `dexlab reproduce fuentes` beside its report: Table 2, the learning curves
(Figures 6-8), the optimiser comparison and the generalisation table (Figure 9)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dexlab.reproduce.fuentes_setup import (
    LABELS,
    METHODS,
    PAPER_GENERATIONS,
    PAPER_TABLE2,
    PAPER_THRESHOLD,
    PROTOTYPES,
    THRESHOLDS,
    Budget,
    f_terms,
    fmt_trials,
    paper_row_f,
    quantiles,
    row_f_text,
    trials_to,
    true_f,
)
from methods.es.quality import pose_errors


def _vec(values: list[float], digits: int = 2) -> str:
    """Numbers as a bracketed list with `digits` decimals, for the tables."""
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


# --- Table 2 and Figures 6-8 -------------------------------------------------------------------
def table2(entries: list[dict[str, Any]], budget: Budget) -> list[str]:
    """Table 2's rows from the first prototype's entries, beside the paper's."""
    lines = ["# Table 2: goals, final perceptions and errors (modified ES)", "",
             f"Object {PROTOTYPES[0].name}, {PROTOTYPES[0].mass_g:.0f} g. Each goal learned until "
             f"the re-executed parent's f >= {PAPER_THRESHOLD:g} (the level every paper row met: "
             f"its rows' f from pose errors alone, {row_f_text()}) or "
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


def learning_curves(entries: list[dict[str, Any]], runs: list[dict[str, Any]],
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


def optimizers_md(runs: list[dict[str, Any]], budget: Budget) -> tuple[list[str], dict]:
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


def optimizers_png(runs: list[dict[str, Any]], budget: Budget, path: Path) -> Path:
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



def generalisation_md(rows: list[dict[str, Any]], table_entries: list[dict[str, Any]]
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
