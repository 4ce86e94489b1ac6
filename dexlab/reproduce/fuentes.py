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
"target" (`fuentes_setup.trials_to`), since stopping earlier never changes the trials before it.
So one full-budget run per seed gives trials to every threshold and the final quality at equal
budget. The settings are in fuentes_setup.py, the report files in fuentes_report.py and
fuentes_tables.py.
"""

from __future__ import annotations

import json
import socket
import time
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from client import Client
from dexlab.reproduce import insertion
from dexlab.reproduce.fuentes_report import write
from dexlab.reproduce.fuentes_setup import (
    FULL,
    GOALS,
    METHODS,
    NEW_OBJECTS,
    NOISE,
    PAPER_THRESHOLD,
    PROTOTYPES,
    QUICK,
    TABLE_NAME,
    THRESHOLD,
    THRESHOLDS,
    WEIGHTS,
    Budget,
)
from dexlab.stack import Stack
from orchestrator.learners.es import EsPrimitiveLearner, EsTableLearner
from orchestrator.local import run_local
from schemas.es import (
    EsApplyJob,
    EsGoal,
    EsPrimitiveData,
    EsPrimitiveJob,
    EsScene,
    EsTableJob,
    ObjectSpec,
    OptimizerSpec,
)
from schemas.es_lookup import EsApplyResult
from schemas.store import Primitive, Provenance
from workers.executors.es import process_executor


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


def learn_primitive(name: str, goal: EsGoal, seed: int, optimizer: OptimizerSpec
                    ) -> dict[str, Any]:
    """One `es_primitive` job of `goal` learned by `optimizer` with the reproduction's weights,
    noise and table, in this process over the real `es_trial` executor: the goal's name, the
    seed, the learner's result and the wall seconds it took."""
    spec = EsPrimitiveJob(name=name, seed=seed, goal=goal, optimizer=optimizer,
                          weights=WEIGHTS, noise=NOISE, table=TABLE_NAME)
    t0 = time.perf_counter()
    result = run_local(EsPrimitiveLearner(spec), process_executor().run).result()
    return {"goal": goal.name, "seed": seed, "result": result, "wall_s": time.perf_counter() - t0}


def _learn_primitive(method: str, goal: EsGoal, seed: int, generations: int) -> dict[str, Any]:
    """One full-budget run of `method` on `goal` (threshold 0: never met, so never stops early)."""
    basis = method == "modified_es_basis"
    optimizer = OptimizerSpec(method="modified_es" if basis else method, precondition=basis,
                              threshold=0.0, max_generations=generations)
    return {"kind": "compare", "method": method,
            **learn_primitive(f"fuentes {method} {goal.name}", goal, seed, optimizer)}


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

    with Stack(data_dir, _free_endpoint(), workers=2, services_in_process=True) as stack, \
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
