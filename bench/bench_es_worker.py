"""Throughput of one es_trial executor against raw mj_step on the same model.

Prints trials per second (random commands of up to 0.1 rad from the cached grasp), the mean
steps per trial, raw mj_step steps per second from the post-grasp state, and the ratio of the
executor's effective step rate to the raw one (1.0: no overhead beyond mj_step), each repeat's
raw rate measured just before and after its trials. Medians over repeats.
Usage: .venv/bin/python bench/bench_es_worker.py [--trials 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from schemas.es import EsScene, EsTrialRequest
from workers.executors.es import EsTrialExecutor
from workers.grasp import STATE, grasp


def trial_rate(ex: EsTrialExecutor, scene: EsScene, n: int, seed: int) -> tuple[float, float]:
    """(trials per second, mean mj_step calls per trial) over n random commands."""
    rng = np.random.default_rng(seed)
    reqs = [EsTrialRequest(scene=scene, command=rng.uniform(-0.1, 0.1, 6).tolist(), seed=i)
            for i in range(n)]
    t0 = time.perf_counter()
    steps = sum(ex.run(r).sim_steps for r in reqs)
    return n / (time.perf_counter() - t0), steps / n


def raw_rate(scene: EsScene, n_steps: int) -> float:
    """mj_step calls per second from the post-grasp state, one call per step, constant ctrl."""
    g = grasp(scene)
    d = mujoco.MjData(g.es.model)
    mujoco.mj_setState(g.es.model, d, g.state, STATE)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(g.es.model, d)
    return n_steps / (time.perf_counter() - t0)


def main() -> None:
    """Run the repeats and print medians."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    scene = EsScene()
    ex = EsTrialExecutor()
    t0 = time.perf_counter()
    ex.run(EsTrialRequest(scene=scene))
    print(f"first trial (compile + grasp + trial): {1000 * (time.perf_counter() - t0):.1f} ms")
    rates, steps, raws, ratios = [], [], [], []
    for k in range(args.repeats):
        before = raw_rate(scene, 3000)
        r, s = trial_rate(ex, scene, args.trials, k)
        raw = 0.5 * (before + raw_rate(scene, 3000))  # bracket the trials: the CPU is shared
        rates.append(r)
        steps.append(s)
        raws.append(raw)
        ratios.append(r * s / raw)
        print(f"repeat {k}: {r:.1f} trials/s, {s:.0f} steps/trial, raw {raw:.0f} steps/s, "
              f"ratio {ratios[-1]:.2f}")
    rate, step = np.median(rates), np.median(steps)
    print(f"executor: {rate:.1f} trials/s ({1000 / rate:.2f} ms/trial, {step:.0f} steps/trial)")
    print(f"raw mj_step: {np.median(raws):.0f} steps/s")
    print(f"effective step rate / raw (median of repeats): {np.median(ratios):.2f}")

if __name__ == "__main__":
    main()
