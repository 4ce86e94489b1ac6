"""Evaluations to a threshold on a noisy 6-D quadratic: modified ES vs (1+1)-ES vs CMA vs random.

The loss is |x - x* + e|^2 with e ~ N(0, s^2 I), the squared error of a noisy perception, as in
the paper's metric; "reached" means the optimiser's recommendation (the parent; CMA's mean) has a
TRUE loss under the threshold. Run: `.venv/bin/python bench/es_optimizers.py [--seeds 20]`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from methods.es.optim import CmaES, ModifiedES, OnePlusOneES, Optimizer

DIM = 6


def run(opt: Optimizer, x_star: np.ndarray, noise: float, threshold: float, budget: int,
        rng: np.random.Generator) -> int | None:
    """Evaluations until the recommendation's true loss <= threshold, None within budget."""
    evals = 0
    while evals < budget and not opt.stop():
        xs = opt.ask()
        opt.tell(xs, [float(np.sum((x - x_star + noise * rng.standard_normal(DIM)) ** 2))
                      for x in xs])
        evals += len(xs)
        if np.sum((opt.recommend() - x_star) ** 2) <= threshold:
            return evals
    return None


def random_search(x_star: np.ndarray, noise: float, threshold: float, budget: int,
                  rng: np.random.Generator) -> int | None:
    """Uniform samples in [-1.5, 1.5]^6; the recommendation is the best-measured so far."""
    best, best_true = np.inf, np.inf
    for k in range(1, budget + 1):
        x = rng.uniform(-1.5, 1.5, DIM)
        measured = float(np.sum((x - x_star + noise * rng.standard_normal(DIM)) ** 2))
        if measured < best:
            best, best_true = measured, float(np.sum((x - x_star) ** 2))
        if best_true <= threshold:
            return k
    return None


METHODS: dict[str, Callable[[int], Optimizer]] = {
    "modified_es": lambda s: ModifiedES(np.zeros(DIM), 0.1, 0.1, max_generations=10**6, rng=s),
    "one_plus_one": lambda s: OnePlusOneES(np.zeros(DIM), 0.1, max_generations=10**6, rng=s),
    "cma": lambda s: CmaES(np.zeros(DIM), 0.1, max_generations=10**6, rng=s),
}


def main() -> None:
    """Print, per noise level and method, the median evaluations to threshold and the reach rate."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--budget", type=int, default=1500)
    ap.add_argument("--threshold", type=float, default=0.01)
    args = ap.parse_args()
    print(f"6-D noisy quadratic, start 0, x* ~ U(-1, 1)^6, sigma0 = lambda0 = 0.1, threshold "
          f"{args.threshold}, budget {args.budget} evaluations, {args.seeds} seeds")
    print(f"{'noise s':>8} {'method':>13} {'reached':>8} {'median evals':>13} "
          f"{'(reached runs)':>15}")
    for noise in (0.0, 0.013, 0.03):
        for name in [*METHODS, "random"]:
            evals = []
            for seed in range(args.seeds):
                x_star = np.random.default_rng(1000 + seed).uniform(-1, 1, DIM)
                rng = np.random.default_rng(seed + 77)
                if name == "random":
                    evals.append(random_search(x_star, noise, args.threshold, args.budget, rng))
                else:
                    evals.append(run(METHODS[name](seed), x_star, noise, args.threshold,
                                     args.budget, rng))
            reached = [e for e in evals if e is not None]
            # unreached runs count as "more than the budget" in the median
            med = np.median([e if e is not None else np.inf for e in evals])
            med_txt = f"{med:.0f}" if np.isfinite(med) else f">{args.budget}"
            print(f"{noise:>8} {name:>13} {len(reached):>4}/{args.seeds:<3} {med_txt:>13} "
                  f"{np.median(reached) if reached else float('nan'):>15.0f}")


if __name__ == "__main__":
    main()
