"""dmp_refine against plain reproduction (issue 12): e_p and e_R on Solak & Jamone's Table II
conditions, on a demonstration of our own, and on a too-stiff grasp that drops the object.

Each row and seed is one dmp_refine job run in-process (orchestrator.local.run_local) on the
real dmp_exec executor: the plain DMP on `--repetitions` seeds, `--budget` search rollouts, the
refined DMP on the same seeds. Prints a markdown table (medians over seeds) and writes the raw
results as JSON.

    .venv/bin/python bench/bench_dmp_refine.py --seeds 5 --workers 2 --out /tmp/refine.json
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from dexlab.reproduce.solak import PAPER_TABLE2, conditions
from orchestrator.learners.dmp import DmpDemonstrateLearner
from orchestrator.learners.dmp_refine import DmpRefineLearner
from orchestrator.local import run_local
from schemas.dmp import DmpDemonstrateJob, DmpRefineJob, OperatorMotion, VsfSettings
from schemas.store import Primitive, Provenance
from schemas.trials import TrialRequest, TrialResult
from workers.executors import EXECUTORS

DEMOS = {
    "translate": OperatorMotion(),
    "rotate": OperatorMotion(translation_mm=(0, 0, 0), rotation_rpy_deg=(55, 17, 56),
                             move_s=10.0, duration_s=14.0),
    "own": OperatorMotion(translation_mm=(-10.0, 8.0, 5.0), rotation_rpy_deg=(0.0, 0.0, 15.0),
                          move_s=5.0, duration_s=8.0),
}
"""Table II's two demonstrations and ours (a slide with a lift and a yaw; no test uses it)."""

TOO_STIFF = VsfSettings(stiffness=14_000.0, adaptive_gain=0.0)
"""Static springs at paper K 35: plain reproduction drops the object (the Table I failure)."""


def rows() -> list[tuple[str, str, dict[str, Any]]]:
    """(name, demonstration, dmp_refine conditions) of every row."""
    table2 = [(c.name, c.demo, c.job) for group in conditions() for c in group
              if c.name in PAPER_TABLE2]
    best = table2[0][2]
    return [*table2, ("own: slide, lift and yaw", "own", best),
            ("too stiff: static 14000 N/m", "translate", {"settings": TOO_STIFF})]


def run_trial(request: TrialRequest) -> TrialResult:
    return EXECUTORS[request.kind]().run(request)


def demonstrate(name: str) -> Primitive:
    """The DMP of one demonstration, as the store would hold it."""
    spec = DmpDemonstrateJob(name=name, motion=DEMOS[name], keep_failed=True)
    learner = run_local(DmpDemonstrateLearner.create(spec, {}), run_trial)
    (made,) = learner.take_primitives()
    return Primitive(id=f"bench-{name}", table=made.table, quality=made.quality, data=made.data,
                     provenance=Provenance(job_id=f"bench-{name}", job_kind=spec.kind,
                                           created_at=time.time()))


def refine(task: tuple[str, str, dict[str, Any], int, dict[str, Any]]) -> dict[str, Any]:
    """One row on one seed: the dmp_refine job's result and its wall time."""
    name, prim_json, conditions, seed, search = task
    prim = Primitive.model_validate_json(prim_json)
    spec = DmpRefineJob(dmp_id=prim.id, seed=seed, **conditions, **search)
    start = time.perf_counter()
    result = run_local(DmpRefineLearner.create(spec, {prim.id: prim}), run_trial).result()
    return {"row": name, "seed": seed, "wall_s": time.perf_counter() - start, **result}


def _median(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.median(known)) if known else None


def _fmt(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def table(results: list[dict[str, Any]], names: list[str]) -> list[str]:
    """Markdown rows: medians over seeds of the plain and refined errors, and their drop."""
    lines = ["| condition | seeds | plain e_p / e_R | refined e_p / e_R | e_p lower | e_R lower "
             "| kept plain / refined | rollouts |", "|---|---|---|---|---|---|---|---|"]
    for name in names:
        mine = [r for r in results if r["row"] == name and r.get("refined")]
        if not mine:
            continue
        plain = [r["plain"] for r in mine]
        refined = [r["refined"] for r in mine]
        drop_p = _median([r["e_p_lower"] for r in mine])
        drop_r = _median([r["e_r_lower"] for r in mine])
        kept = (f"{sum(p['stable'] for p in plain)}/{sum(p['rollouts'] for p in plain)} / "
                f"{sum(p['stable'] for p in refined)}/{sum(p['rollouts'] for p in refined)}")
        rollouts = int(np.median([r["search_rollouts"] + r["evaluation_rollouts"] for r in mine]))
        lines.append(
            f"| {name} | {len(mine)} | {_fmt(_median([p['e_p_cm'] for p in plain]))} / "
            f"{_fmt(_median([p['e_r_rad'] for p in plain]), 3)} | "
            f"{_fmt(_median([p['e_p_cm'] for p in refined]))} / "
            f"{_fmt(_median([p['e_r_rad'] for p in refined]), 3)} | "
            f"{_fmt(None if drop_p is None else 100 * drop_p, 0)}% | "
            f"{_fmt(None if drop_r is None else 100 * drop_r, 0)}% | {kept} | {rollouts} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--budget", type=int, default=48, help="search rollouts per job")
    ap.add_argument("--popsize", type=int, default=6)
    ap.add_argument("--repetitions", type=int, default=3)
    ap.add_argument("--optimiser", choices=("cma", "modified_es"), default="cma")
    ap.add_argument("--sigma0", type=float, default=DmpRefineJob.model_fields["sigma0"].default)
    ap.add_argument("--rows", nargs="*", help="row names (or their start) to run; all if none")
    ap.add_argument("--workers", type=int, default=1, help="processes")
    ap.add_argument("--out", type=Path, default=Path("dmp_refine.json"))
    args = ap.parse_args()
    chosen = [r for r in rows() if not args.rows or any(r[0].startswith(p) for p in args.rows)]
    started = time.time()
    prims = {demo: demonstrate(demo) for demo in {r[1] for r in chosen}}
    search = {"budget": args.budget, "popsize": args.popsize, "repetitions": args.repetitions,
              "optimiser": args.optimiser, "sigma0": args.sigma0}
    tasks = [(name, prims[demo].model_dump_json(), job, seed, search)
             for name, demo, job in chosen for seed in range(args.seeds)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(refine, tasks))
    args.out.write_text(json.dumps(results))
    for demo, prim in prims.items():
        failure = prim.data.demo_failure
        print(f"demonstration {demo}: fit {prim.data.fit_error_mm:.2f} mm"
              + (f", {failure}" if failure else ""))
    print("\n".join(table(results, [r[0] for r in chosen])))
    print(f"\n{len(tasks)} jobs, {time.time() - started:.0f} s wall, {args.workers} processes")


if __name__ == "__main__":
    main()
