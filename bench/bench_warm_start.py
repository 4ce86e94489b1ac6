"""Warm-started ES (issue 12): a 3 objects x N goals table cold against warm, and an
`es_primitive` for an object that was not a prototype, cold against started from the table.

In-process: each job is driven by orchestrator.local.run_local over the real `es_trial`
executor, one seed per task over `--workers` processes. Per seed: the table learned cold
(warm_start off), the same table with warm_start "neighbours", then each goal learned on the
new object cold and with warm_start "table" from the warm table just learned. Every job stops
at f >= -25 (OptimizerSpec's default) or `--generations`; the primitives' generations to -65,
the level every Table 2 row met (issue 14), are read from their per-generation f.
"Trials per entry" counts every trial the job ran (grasp and probe trials included) over its
entries; errors are those of the final command's noise-free pose. Run:
`.venv/bin/python bench/bench_warm_start.py [--seeds 10] [--goals +x,-x,+y,-y,+z,-z]
[--generations 200] [--method modified_es|cma] [--objects mixed|boxes] [--workers 2]
[--out FILE.json]`; `--report FILE.json` prints a saved run's tables, `--demo` compares
`dexlab demo`'s 2 x 4 table cold and warm.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from dexlab import demo
from dexlab.reproduce.fuentes_setup import GOALS, NOISE, PAPER_THRESHOLD, WEIGHTS
from methods.es.quality import pose_errors, quality
from orchestrator.learners.es import EsPrimitiveLearner, EsTableLearner
from orchestrator.local import run_local
from schemas.es import (
    EsGoal,
    EsPrimitiveJob,
    EsScene,
    EsTableJob,
    ObjectSpec,
    OptimizerSpec,
    WarmStart,
)
from schemas.store import Primitive, Provenance
from workers.executors.es import process_executor

BOX_40 = ObjectSpec(shape="box", size_mm=(60, 40, 40), mass_g=75, name="box 60x40x40")
BOX_45 = ObjectSpec(shape="box", size_mm=(60, 45, 40), mass_g=83, name="box 60x45x40")
BOX_50 = ObjectSpec(shape="box", size_mm=(60, 50, 40), mass_g=90, name="box 60x50x40")
CYLINDER = ObjectSpec(shape="cylinder", size_mm=(45, 45, 60), mass_g=80, name="cylinder d45x60")

OBJECT_SETS: dict[str, tuple[list[ObjectSpec], ObjectSpec]] = {
    "mixed": ([BOX_40, BOX_50, CYLINDER], BOX_45),
    "boxes": ([BOX_40, BOX_45, BOX_50],
              ObjectSpec(shape="box", size_mm=(60, 47, 40), mass_g=86, name="box 60x47x40")),
}
"""The table's prototypes and the object that is not one (its es_primitive starts from the
table's lookup): dexlab reproduce fuentes's two boxes and cylinder with its 45 mm box, or three
boxes 5 mm apart across the grip with a 47 mm one."""

TABLE = "warm-bench"
THRESHOLD = -25.0


def _entry_row(e: dict[str, Any]) -> dict[str, Any]:
    """What the tables read of one learned entry (or primitive)."""
    pos, ori = pose_errors(e["pose_goal"], e["true_perception"]) if e.get(
        "true_perception") else (float("inf"), float("inf"))
    f_true = (quality(np.asarray(e["goal_vector"]), np.asarray(e["true_perception"]),
                      np.asarray(WEIGHTS, dtype=float)) if e.get("true_perception")
              else float("-inf"))
    warm = e.get("warm_start") or {}
    loose = np.flatnonzero(np.asarray(e.get("history", []), dtype=float) >= PAPER_THRESHOLD)
    return {"key": e["key"], "goal": e["pose_goal"], "trials": e["trials"],
            "gens_to_paper": int(loose[0]) + 1 if loose.size else None,
            "generations": e["generations"], "reached": e["reached"], "f": e["f"],
            "target": "target" in (e.get("stop") or {}),
            "f_true": f_true, "pos_mm": pos, "ori_deg": ori, "source": warm.get("source"),
            "sigma0": warm.get("sigma0")}


def _table(seed: int, objects: list[ObjectSpec], goals: list[EsGoal],
           optimizer: OptimizerSpec, mode: str) -> tuple[dict[str, Any], list[Primitive]]:
    spec = EsTableJob(seed=seed, objects=objects, goals=goals, optimizer=optimizer,
                      weights=WEIGHTS, noise=NOISE, table=TABLE,
                      warm_start=WarmStart(mode=mode))  # type: ignore[arg-type]
    t0 = time.perf_counter()
    learner = run_local(EsTableLearner(spec), process_executor().run)
    result = learner.result()
    stored = [Primitive(id=f"seed{seed}.{p.key}", table=TABLE, quality=p.quality,
                        provenance=Provenance(job_id=f"seed{seed}", job_kind="es_table",
                                              created_at=float(k)), data=p.data)
              for k, p in enumerate(learner.take_primitives())]
    return {"mode": mode, "trials": result["trials"], "entries": [
        _entry_row(e) for e in result["entries"]], "wall_s": time.perf_counter() - t0}, stored


def _primitive(seed: int, obj: ObjectSpec, goal: EsGoal, optimizer: OptimizerSpec,
               table: list[Primitive] | None) -> dict[str, Any]:
    warm = WarmStart() if table is None else WarmStart(mode="table", table=TABLE)
    spec = EsPrimitiveJob(seed=seed, scene=EsScene(object=obj), goal=goal,
                          optimizer=optimizer, weights=WEIGHTS, noise=NOISE, table=TABLE,
                          warm_start=warm)
    learner = EsPrimitiveLearner.create(spec, {p.id: p for p in table or []})
    return {"mode": "off" if table is None else "table", "goal_name": goal.name,
            **_entry_row(run_local(learner, process_executor().run).result())}


def one_seed(seed: int, objects: str, goal_names: list[str], generations: int, method: str
             ) -> dict[str, Any]:
    """The cold and warm tables and the new object's primitives of one seed."""
    prototypes, new = OBJECT_SETS[objects]
    goals = [g for g in GOALS if g.name in goal_names]
    optimizer = OptimizerSpec(method=method, threshold=THRESHOLD,  # type: ignore[arg-type]
                              max_generations=generations)
    cold, _ = _table(seed, prototypes, goals, optimizer, "off")
    warm, stored = _table(seed, prototypes, goals, optimizer, "neighbours")
    prims = [_primitive(1000 + seed, new, g, optimizer, table)
             for g in goals for table in (None, stored)]
    return {"seed": seed, "tables": [cold, warm], "primitives": prims}


def _q(values: list[float]) -> str:
    """Median (IQR) by the empirical CDF: a run out of budget is never averaged."""
    q = np.quantile(np.asarray(values, dtype=float), [0.25, 0.5, 0.75], method="inverted_cdf")
    return f"{q[1]:.0f} ({q[0]:.0f}-{q[2]:.0f})"


def _m(values: list[float], digits: int = 2) -> str:
    return f"{float(np.median(values)):.{digits}f}"


def report(runs: list[dict[str, Any]], objects: str, generations: int) -> str:
    """The Markdown tables of docs/benchmarks-history.md's section "Warm-started ES (issue 12)"
    from the per-seed runs."""
    prototypes, new = OBJECT_SETS[objects]
    n_goals = len(runs[0]["tables"][0]["entries"]) // len(prototypes)
    lines = [f"| table ({len(prototypes)} objects x {n_goals} goals) | trials per entry, mean "
             "| per entry: median (IQR) | stopped at the threshold | final f >= -25 "
             "| final pos. err (mm) | final ori. err (deg) | f (noise-free) |",
             "|---|---|---|---|---|---|---|---|"]
    means = []
    for k, mode in enumerate(("cold", "warm (neighbours)")):
        tables = [r["tables"][k] for r in runs]
        entries = [e for t in tables for e in t["entries"]]
        means.append(float(np.mean([t["trials"] / len(t["entries"]) for t in tables])))
        lines.append(f"| {mode} | {means[-1]:.0f} | {_q([e['trials'] for e in entries])} | "
                     f"{sum(e['target'] for e in entries)}/{len(entries)} | "
                     f"{sum(e['reached'] for e in entries)}/{len(entries)} | "
                     f"{_m([e['pos_mm'] for e in entries])} | "
                     f"{_m([e['ori_deg'] for e in entries])} | "
                     f"{_m([e['f_true'] for e in entries], 1)} |")
    lines += ["", f"Cold / warm trials per entry: **{means[0] / means[1]:.2f}x**.", "",
              "| row | cold: mean trials | warm: mean trials | warm entries started | ratio |",
              "|---|---|---|---|---|"]
    for i, obj in enumerate(prototypes):
        cold, warm = ([e for r in runs for e in r["tables"][k]["entries"]
                       if e["key"].startswith(f"o{i}-")] for k in (0, 1))
        sources = {s: sum(e["source"] == s for e in warm) for s in
                   ("cold", "same_goal", "combination")}
        started = ", ".join(f"{n} {s}" for s, n in sources.items() if n)
        c, w = np.mean([e["trials"] for e in cold]), np.mean([e["trials"] for e in warm])
        lines.append(f"| {obj.name} | {c:.0f} | {w:.0f} | {started} | {c / w:.2f}x |")
    pairs = [(c["trials"], w["trials"]) for r in runs
             for c, w in zip(r["tables"][0]["entries"], r["tables"][1]["entries"], strict=True)
             if c["target"] and w["target"]]
    paired = np.mean(pairs, axis=0)
    warm_only = [e for r in runs for e in r["tables"][1]["entries"] if e["source"] != "cold"]
    lines += ["", f"Entries that stopped at the threshold both cold and warm ({len(pairs)} "
              f"pairs, same seed and cell): mean {paired[0]:.0f} trials cold, {paired[1]:.0f} "
              f"warm (**{paired[0] / paired[1]:.2f}x**). Warm-started entries: median "
              f"{_q([e['trials'] for e in warm_only])} trials, "
              f"{_q([e['generations'] for e in warm_only])} generations.", "",
              f"| es_primitive on {new.name} | generations to f >= {THRESHOLD:g}: "
              f"median (IQR) | to f >= {PAPER_THRESHOLD:g} | trials: median | final f >= -25 "
              "| final pos. err (mm) | final ori. err (deg) |", "|---|---|---|---|---|---|---|"]
    for mode, label in (("off", "cold"), ("table", "started from the warm table's lookup")):
        prims = [p for r in runs for p in r["primitives"] if p["mode"] == mode]
        gens = [p["generations"] if p["target"] else float("inf") for p in prims]
        paper = [float("inf") if p["gens_to_paper"] is None else p["gens_to_paper"]
                 for p in prims]
        lines.append(f"| {label} | {_q(gens)} | {_q(paper)} | "
                     f"{_m([p['trials'] for p in prims], 0)} | "
                     f"{sum(p['reached'] for p in prims)}/{len(prims)} | "
                     f"{_m([p['pos_mm'] for p in prims])} | {_m([p['ori_deg'] for p in prims])} |")
    lines += ["", f"(A run whose optimiser did not reach f >= {THRESHOLD:g} within "
              f"{generations} generations counts as infinite in the generations column; "
              "'final f' is the stored, unselected final measurement.)"]
    return "\n".join(lines)


def demo_table() -> None:
    """Trials and generations of `dexlab demo`'s table, learned cold and warm in-process."""
    for mode in ("off", "neighbours"):
        spec = EsTableJob(name="demo table", objects=demo.PROTOTYPES, goals=demo.GOALS,
                          table="demo", optimizer=OptimizerSpec(max_generations=300),
                          warm_start=WarmStart(mode=mode))  # type: ignore[arg-type]
        result = run_local(EsTableLearner(spec), process_executor().run).result()
        print(f"{mode}: {result['trials']} trials, generations "
              f"{[e['generations'] for e in result['entries']]}")


def main() -> None:
    """Run the seeds over the workers, print the tables, write the raw runs as JSON."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--goals", default=",".join(g.name for g in GOALS),
                    help="Table 2's goal names, comma-separated")
    ap.add_argument("--generations", type=int, default=200)
    ap.add_argument("--method", choices=("modified_es", "cma"), default="modified_es")
    ap.add_argument("--objects", choices=sorted(OBJECT_SETS), default="mixed")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("runs/bench_warm_start.json"))
    ap.add_argument("--report", type=Path, help="print the tables of a saved --out file")
    ap.add_argument("--demo", action="store_true",
                    help="only `dexlab demo`'s 2 x 4 table, cold and warm (seed 0)")
    args = ap.parse_args()
    if args.demo:
        demo_table()
        return
    if args.report is not None:
        saved = json.loads(args.report.read_text())
        print(report(saved["runs"], saved["args"]["objects"], int(saved["args"]["generations"])))
        return
    names = args.goals.split(",")
    unknown = set(names) - {g.name for g in GOALS}
    if unknown:
        ap.error(f"--goals: unknown {sorted(unknown)}; Table 2's are {[g.name for g in GOALS]}")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(one_seed, s, args.objects, names, args.generations, args.method)
                   for s in range(args.seeds)]
        runs = []
        for future in as_completed(futures):
            run = future.result()
            runs.append(run)
            cold, warm = run["tables"]
            print(f"seed {run['seed']} ({len(runs)}/{args.seeds}) at "
                  f"{time.perf_counter() - t0:.0f} s: table trials cold {cold['trials']}, "
                  f"warm {warm['trials']}", file=sys.stderr, flush=True)
    runs.sort(key=lambda r: r["seed"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                    "runs": runs}, indent=1))
    prototypes, new = OBJECT_SETS[args.objects]
    print(f"{args.seeds} seeds, objects {args.objects} ({', '.join(o.name for o in prototypes)}"
          f"; new: {new.name}), goals {names}, {args.method}, <= {args.generations} "
          f"generations, {time.perf_counter() - t0:.0f} s wall; raw runs in {args.out}\n")
    print(report(runs, args.objects, args.generations))


if __name__ == "__main__":
    main()
