"""How ill-conditioned the modified ES's problem is at the start, and what that costs.

Finite differences of the noise-free perception at the post-grasp pose give the Jacobian J of
p(x) (10 x 6); the Hessian of section 2's f there is H = 2 J^T W J. Its condition number says
how much an isotropic mutation (section 2.2) must shrink to suit the steepest direction while
it crawls along the flattest. The script then learns one goal with the modified ES for
`--seeds` seeds twice: on the plain command, and on u with x = M u, M = H^-1/2 scaled to keep
the flattest direction (a start-point preconditioner, not part of the paper's method), and
prints the generations each run needed to reach the threshold (issue 14: with `--threshold -65`,
the paper-level one, and `--goal +y` etc., a Table 2 goal by its name).
Usage: .venv/bin/python bench/es_conditioning.py [--goal 25,0,0,0,0,0 | +y] [--seeds 5]
[--threshold -25] [--generations 300]
"""

from __future__ import annotations

import argparse

import numpy as np

from dexlab.reproduce.fuentes_setup import GOALS, NOISE, PROTOTYPES, THRESHOLD, WEIGHTS, trials_to
from orchestrator.learners.es import EsPrimitiveLearner
from orchestrator.local import run_local
from schemas.es import EsGoal, EsPrimitiveJob, EsScene, EsTrialRequest, NoiseSpec, OptimizerSpec
from workers.executors.es import EsTrialExecutor

QUIET = NoiseSpec(pose_mm=0, pose_deg=0, force_n=0, hysteresis=0)
ROWS = ["x", "y", "z", "az", "el", "roll", "F1", "F2", "F3", "F4"]


def jacobian(ex: EsTrialExecutor, scene: EsScene, h: float = 0.02) -> np.ndarray:
    """dp/dx at x = 0 by central differences (mm, deg, N per rad), noise-free."""
    def p(x: np.ndarray) -> np.ndarray:
        req = EsTrialRequest(scene=scene, command=x.tolist(), noise=QUIET, seed=0)
        return np.asarray(ex.run(req).true_perception)
    eye = np.eye(6) * h
    return np.stack([(p(e) - p(-e)) / (2 * h) for e in eye], axis=1)


def generations(ex: EsTrialExecutor, goal: EsGoal, seed: int, m: np.ndarray | None,
                budget: int, threshold: float = THRESHOLD) -> int | None:
    """Generations to f >= `threshold` of one modified-ES run, on x = m u when m is given."""
    spec = EsPrimitiveJob(seed=seed, goal=goal, weights=WEIGHTS, noise=NOISE,
                          scene=EsScene(object=PROTOTYPES[0]),
                          optimizer=OptimizerSpec(threshold=threshold, max_generations=budget))

    def run(req: EsTrialRequest):
        if m is not None:
            req = req.model_copy(update={"command": (m @ np.asarray(req.command)).tolist()})
        return ex.run(req)

    trials = trials_to("modified_es", run_local(EsPrimitiveLearner(spec), run).result()["history"],
                       threshold)
    return None if trials is None else trials // 3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal", default="25,0,0,0,0,0",
                    help="x,y,z,az,el,roll (mm, deg), or a Table 2 goal's name (+x ... -z)")
    ap.add_argument("--threshold", type=float, default=THRESHOLD)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--generations", type=int, default=300)
    args = ap.parse_args()
    ex = EsTrialExecutor()
    jac = jacobian(ex, EsScene(object=PROTOTYPES[0]))
    np.set_printoptions(precision=1, suppress=True, linewidth=120)
    print("dp/dx at the post-grasp pose (rows x y z az el roll F1-F4; columns VF1 then VF2 dofs):")
    for name, row in zip(ROWS, jac, strict=True):
        print(f"  {name:4s} {row}")
    hess = 2 * jac.T @ np.diag(WEIGHTS) @ jac
    ev, vec = np.linalg.eigh(hess)
    print(f"Hessian of f: eigenvalues {ev}, condition number {ev[-1] / ev[0]:.0f}")
    m = vec @ np.diag(np.sqrt(ev[0] / ev)) @ vec.T
    named = {g.name: g for g in GOALS}
    goal = named.get(args.goal) or EsGoal(pose=tuple(float(v) for v in args.goal.split(",")))
    for label, mat in (("plain command", None), ("preconditioned", m)):
        gens = [generations(ex, goal, s, mat, args.generations, args.threshold)
                for s in range(args.seeds)]
        reached = sorted(g for g in gens if g is not None)
        median = np.median([g if g is not None else np.inf for g in gens])
        print(f"{label}: generations to f >= {args.threshold:g} per seed {gens}; median "
              f"{median:.0f}, {len(reached)}/{len(gens)} reached", flush=True)


if __name__ == "__main__":
    main()
