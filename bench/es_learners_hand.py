"""The ES learners on the simulated hand: modified ES vs (1+1)-ES vs CMA-ES, one primitive each.

Each run is an `es_primitive` job driven by the local loop on the real `es_trial` executor; the
final command is scored on its noise-free perception. Run:
`.venv/bin/python bench/es_learners_hand.py [--seeds 5] [--generations 80] [--goal 25 0 0]`.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from orchestrator.learners.es import EsPrimitiveLearner
from orchestrator.local import run_local
from schemas.es import EsGoal, EsPrimitiveJob, OptimizerSpec
from workers.executors.es import EsTrialExecutor

METHODS = ("modified_es", "one_plus_one", "cma")


def main() -> None:
    """Print per method: runs that met the threshold, median generations, errors and f."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--generations", type=int, default=80)
    ap.add_argument("--goal", type=float, nargs=3, default=(25.0, 0.0, 0.0), metavar="MM")
    args = ap.parse_args()
    goal = np.asarray(args.goal)
    executor = EsTrialExecutor()
    print(f"goal {goal.tolist()} mm, defaults otherwise (sigma0 = lambda0 = 0.05 rad, c_d 1.2, "
          f"alpha 0.5, window 10, threshold f >= -25), {args.generations} generations max "
          f"(x3 for the one-trial (1+1)-ES: equal trial budgets), "
          f"{args.seeds} seeds")
    print(f"{'method':>13} {'reached':>8} {'gens':>5} {'trials':>6} {'pos mm':>7} {'ori deg':>8} "
          f"{'f true':>8} {'f@gen25':>8} {'s/run':>6}")
    for method in METHODS:
        rows = []
        for seed in tqdm(range(args.seeds), desc=method, leave=False):
            # the (1+1)-ES runs one trial a generation: give it the same trial budget
            gens = args.generations * (3 if method == "one_plus_one" else 1)
            job = EsPrimitiveJob(seed=seed, goal=EsGoal(pose=(*goal, 0, 0, 0)),
                                 optimizer=OptimizerSpec(method=method, max_generations=gens))
            t0 = time.perf_counter()
            r = run_local(EsPrimitiveLearner.create(job, {}), executor.run).result()
            wall = time.perf_counter() - t0
            true = np.asarray(r["true_perception"])
            weights = np.asarray(job.weights)
            f_true = -float(np.sum(weights * (np.asarray(r["goal_vector"]) - true) ** 2))
            history = r["history"]
            rows.append((r["reached"], r["generations"], r["trials"],
                         float(np.linalg.norm(true[:3] - goal)), float(np.linalg.norm(true[3:6])),
                         f_true, history[min(24, len(history) - 1)], wall))
        a = np.array(rows, dtype=float)
        med = np.median(a, axis=0)
        print(f"{method:>13} {int(a[:, 0].sum()):>4}/{args.seeds:<3} {med[1]:>5.0f} {med[2]:>6.0f} "
              f"{med[3]:>7.2f} {med[4]:>8.2f} {med[5]:>8.1f} {med[6]:>8.0f} {med[7]:>6.1f}")
    print("(medians over seeds; pos/ori: noise-free error of the final command)")


if __name__ == "__main__":
    main()
