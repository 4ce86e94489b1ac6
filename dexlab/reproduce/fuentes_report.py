"""report.md of `dexlab reproduce fuentes`, and `write`, which remakes every report file from
a run's raw results (results.json) without re-learning."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dexlab.reproduce.fuentes_setup import (
    LABELS,
    LOOSE_THRESHOLD,
    METHODS,
    NEW_OBJECTS,
    NOISE,
    PAPER_TABLE2,
    PAPER_THRESHOLD,
    PROTOTYPES,
    THRESHOLD,
    THRESHOLDS,
    WEIGHTS,
    Budget,
    fmt_trials,
    generations_to,
    row_f_text,
    trials_to,
    true_f,
)
from dexlab.reproduce.fuentes_tables import (
    generalisation_md,
    learning_curves,
    optimizers_md,
    optimizers_png,
    table2,
)
from methods.es.quality import pose_errors
from schemas.es import (
    OptimizerSpec,
)


def write(out_dir: Path, raw: dict[str, Any]) -> Path:
    """table2.md, learning_curves.png, optimizers.md/.png, generalisation.md and report.md from
    a run's raw results (results.json), so the reports can be remade without re-learning."""
    budget = Budget(**{k: tuple(v) if k == "goals" else v for k, v in raw["budget"].items()})
    tables, runs, general = raw["tables"], raw["runs"], raw["generalisation"]
    table_entries = [e for t in tables for e in t["result"]["entries"]]
    row0 = tables[0]["result"]["entries"]
    (out_dir / "table2.md").write_text("\n".join(table2(row0, budget)) + "\n")
    curves = learning_curves(row0, runs, out_dir / "learning_curves.png")
    opt_lines, opt_table = optimizers_md(runs, budget)
    (out_dir / "optimizers.md").write_text("\n".join(opt_lines) + "\n")
    opt_png = optimizers_png(runs, budget, out_dir / "optimizers.png")
    (out_dir / "generalisation.md").write_text(
        "\n".join(generalisation_md(general, table_entries)) + "\n")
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
        f"errors alone (its weights, no force term) is {row_f_text()}, so its threshold was "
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
