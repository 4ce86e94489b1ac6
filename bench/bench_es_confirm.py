"""Confirmed ES stops against the paper's single-reading stop (issue 25, item 1).

In-process: each `es_table` job (dexlab reproduce fuentes's two prototype boxes x two goals,
+x and -y, the default noise, weights, threshold -25 and 200-generation budget, warm starts
off so every entry learns alone) is driven by orchestrator.local.run_local over the real
`es_trial` executor, one (rule, seed) per task over `--workers` processes, every rule on the
same seeds. Each entry's stored command is then executed `--remeasure` more times with fresh
seeds: it is "reached again" when the mean f of those readings meets the threshold. Reported
per rule: entries reported reached, the share of them reached again, the median trials per
entry (every trial of the entry: generations, confirmations, final measurement) and its ratio
to the single rule's, and the median noise-free position error of the stored command. Run:
`.venv/bin/python bench/bench_es_confirm.py [--seeds 8] [--rules single,confirmed:2,...]
[--remeasure 3] [--workers 2]` (a rule is "single" or "confirmed:CONFIRMATIONS").
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

from dexlab.reproduce.fuentes_setup import GOALS, NOISE, PROTOTYPES, THRESHOLD, WEIGHTS
from methods.es.quality import DROP_PENALTY, pose_errors, quality
from orchestrator.learners.es import EsTableLearner
from orchestrator.local import run_local
from schemas.es import EsScene, EsTableJob, EsTrialRequest, OptimizerSpec, WarmStart
from workers.executors.es import process_executor

TABLE_GOALS = [g for g in GOALS if g.name in ("+x", "-y")]
"""Two of Table 2's goals: one per axis of the pinch plane."""


def _rule(text: str) -> dict[str, Any]:
    """"single" or "confirmed:K" as OptimizerSpec fields."""
    name, _, k = text.partition(":")
    return {"stop_rule": name} | ({"confirmations": int(k)} if k else {})


def run_one(rule: str, seed: int, remeasure: int) -> dict[str, Any]:
    """Learn the table under `rule` with `seed`, then re-measure every stored command."""
    spec = EsTableJob(name=f"confirm {rule} {seed}", seed=seed, objects=PROTOTYPES,
                      goals=TABLE_GOALS, noise=NOISE, weights=WEIGHTS, warm_start=WarmStart(),
                      optimizer=OptimizerSpec(threshold=THRESHOLD, **_rule(rule)))
    run = process_executor().run
    t0 = time.perf_counter()
    learner = run_local(EsTableLearner(spec), run)
    wall = time.perf_counter() - t0
    seeds = np.random.SeedSequence([seed, 25]).generate_state(remeasure * len(learner.entries))
    entries = []
    for i, (e, s) in enumerate(zip(learner.result()["entries"], learner.entries, strict=True)):
        scene = EsScene(hand=spec.hand, object=s.scene.object, timestep_s=spec.timestep_s)
        again = []
        for k in range(remeasure):
            r = run(EsTrialRequest(scene=scene, command=e["command"], noise=spec.noise,
                                   seed=int(seeds[i * remeasure + k])))
            again.append(quality(np.asarray(e["goal_vector"]), np.asarray(r.perception),
                                 np.asarray(WEIGHTS, dtype=float))
                         - (DROP_PENALTY if r.dropped else 0.0))
        entries.append({"key": e["key"], "reached": e["reached"], "f": e["f"],
                        "trials": e["trials"], "stop_reason": e.get("stop_reason", "failed"),
                        "confirm_failures": e["confirm_failures"],
                        "again_f": float(np.mean(again)),
                        "position_mm": pose_errors(e["pose_goal"], e["true_perception"])[0]
                        if e["true_perception"] else float("nan")})
    return {"rule": rule, "seed": seed, "entries": entries, "wall_s": wall}


def report(runs: list[dict[str, Any]], rules: list[str]) -> str:
    """The Markdown table of the rules, single first (the trials ratio's reference)."""
    rows = {rule: [e for r in runs if r["rule"] == rule for e in r["entries"]] for rule in rules}
    base = float(np.median([e["trials"] for e in rows["single"]])) if "single" in rows else None
    lines = ["| rule | entries | reported reached | reached again | median trials / entry "
             "| x single | mean trials / entry | median position error (mm) | "
             "failed confirmations |", "|---|---|---|---|---|---|---|---|---|"]
    for rule, es in rows.items():
        reached = [e for e in es if e["reached"]]
        again = sum(e["again_f"] >= THRESHOLD for e in reached)
        med = float(np.median([e["trials"] for e in es]))
        ratio = "-" if base is None else f"{med / base:.2f}"
        lines.append(
            f"| {rule} | {len(es)} | {len(reached)} | {again}/{len(reached)} "
            f"({100 * again / max(len(reached), 1):.0f}%) | {med:.0f} | {ratio} | "
            f"{np.mean([e['trials'] for e in es]):.0f} | "
            f"{np.nanmedian([e['position_mm'] for e in es]):.2f} | "
            f"{sum(e['confirm_failures'] for e in es)} |")
    return "\n".join(lines)


def main() -> None:
    """Run every rule on every seed over the workers and print the table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--rules", default="single,confirmed:2,confirmed:3")
    ap.add_argument("--remeasure", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    rules = args.rules.split(",")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run_one, rule, seed, args.remeasure)
                   for seed in range(args.seeds) for rule in rules]
        runs = [f.result() for f in as_completed(futures)]
    print(report(runs, rules))
    stops: dict[str, dict[str, int]] = {}
    for r in runs:
        for e in r["entries"]:
            by = stops.setdefault(r["rule"], {})
            by[e["stop_reason"]] = by.get(e["stop_reason"], 0) + 1
    for rule in rules:
        print(f"{rule}: stop reasons {stops[rule]}")
    print(f"{len(runs)} jobs in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
