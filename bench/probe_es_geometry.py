"""Probe hand geometries for how well the paper's Table 2 goals can be reached (orientation floor).

For each hand (HandSpec fields as JSON), noise-free CMA-ES (pycma) minimises the paper's f
(weights 2/1/10, forces held at the grasp's) for each goal and prints the best trial's position
and orientation errors. A drop scores by what the tracker sees (the fallen object), as in a run.

Usage: .venv/bin/python bench/probe_es_geometry.py --goals x \
           --hand '{"abduction_tilt_deg": 0}' --hand '{"abduction_tilt_deg": 60}'
"""

from __future__ import annotations

import argparse
import json

import cma
import numpy as np

from schemas.es import DEFAULT_WEIGHTS, EsScene, EsTrialRequest, HandSpec, NoiseSpec, ObjectSpec
from workers.executors.es import EsTrialExecutor

TABLE2 = [(25, 0, 0, 0, 0, 0), (-25, 0, 0, 0, 0, 0), (0, 25, 0, 0, 0, 0), (0, -25, 0, 0, 0, 0),
          (0, 0, 10, 0, 0, 0), (0, 0, -10, 0, 0, 0)]
"""The six goals of the paper's Table 2 (mm, deg)."""
QUIET = NoiseSpec(pose_mm=0, pose_deg=0, force_n=0, hysteresis=0)


def best_errors(ex: EsTrialExecutor, scene: EsScene, goal: np.ndarray, iters: int,
                sigma0: float) -> tuple[float, float, float, bool]:
    """CMA-ES on one goal; (f, position error mm, orientation error deg, dropped) of the best."""
    w = np.array(DEFAULT_WEIGHTS)

    def trial(x: np.ndarray) -> tuple[float, np.ndarray, bool]:
        r = ex.run(EsTrialRequest(scene=scene, command=list(x), noise=QUIET))
        p = np.array(r.true_perception)
        f = float(np.sum(w * (np.concatenate([goal, r.grasp_forces]) - p) ** 2))
        return f, p, r.dropped

    es = cma.CMAEvolutionStrategy(np.zeros(6), sigma0, {"seed": 1, "verbose": -9,
                                                         "maxiter": iters})
    while not es.stop():
        xs = es.ask()
        es.tell(xs, [trial(np.asarray(x))[0] for x in xs])
    f, p, dropped = trial(np.asarray(es.result.xbest))
    return f, float(np.linalg.norm(p[:3] - goal[:3])), float(np.linalg.norm(p[3:6])), dropped


def main() -> None:
    """One line per hand and goal."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--hand", action="append", default=None, help="HandSpec fields as JSON")
    ap.add_argument("--object", default="{}", help="ObjectSpec fields as JSON")
    ap.add_argument("--iters", type=int, default=60)
    ap.add_argument("--sigma0", type=float, default=0.1)
    ap.add_argument("--goals", choices=("x", "all"), default="all", help="x goals or all six")
    args = ap.parse_args()
    ex = EsTrialExecutor()
    print("hand | goal  f  pos_err_mm  orient_err_deg  dropped")
    for text in args.hand or ["{}"]:
        scene = EsScene(hand=HandSpec(**json.loads(text)),
                        object=ObjectSpec(**json.loads(args.object)))
        for goal in TABLE2[: 2 if args.goals == "x" else 6]:
            f, pe, oe, drop = best_errors(ex, scene, np.array(goal, dtype=float), args.iters,
                                          args.sigma0)
            print(f"{text} | {goal[:3]} {f:8.2f} {pe:6.2f} {oe:6.2f} {drop}", flush=True)


if __name__ == "__main__":
    main()
