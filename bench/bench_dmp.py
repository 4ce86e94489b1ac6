"""Our Kulvicius DMP against movement_primitives' DMP (Ijspeert 2013) on the same demonstrations.

Demonstrations: the paper's translation and rotation recorded in simulation (virtual frames at
30 Hz, 9-D) and a synthetic minimum-jerk + bump trajectory. For each: the position error of
reproducing the demonstration (max over time, mm), the final error for a new goal (-1 cm in x,
mm), and fit + rollout time (median of repeats, ms); ratios ours / theirs.

    .venv/bin/python bench/bench_dmp.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from movement_primitives.dmp import DMP

from methods.dmp import KulviciusDmp
from schemas.dmp import DmpDemoRequest, OperatorMotion
from workers.executors.dmp import DmpDemoExecutor

N_BASIS = 12


def _demos() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    ex = DmpDemoExecutor()
    out = {}
    for name, motion in (
        ("translate", OperatorMotion()),
        ("rotate", OperatorMotion(translation_mm=(0, 0, 0), rotation_rpy_deg=(55, 17, 56),
                                  move_s=10.0, duration_s=14.0)),
    ):
        res = ex.run(DmpDemoRequest(motion=motion))
        out[name] = (np.asarray(res.times_s), np.asarray(res.frames))
    t = np.linspace(0.0, 10.0, 301)
    s = np.clip(t / 8.0, 0, 1)
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    out["synthetic"] = (t, np.column_stack([0.02 - 0.0237 * mj, 0.004 * np.sin(np.pi * mj),
                                            -0.1 + 0.002 * mj]))
    return out


def _ours(t: np.ndarray, y: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dmp = KulviciusDmp.fit(t, y, N_BASIS)
    return dmp.rollout(n_samples=len(t))[1], dmp.rollout(goal=goal, n_samples=len(t))[1]


def _theirs(t: np.ndarray, y: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t0 = t - t[0]
    dt = float(np.median(np.diff(t0)))
    dmp = DMP(n_dims=y.shape[1], execution_time=float(t0[-1]), dt=dt, n_weights_per_dim=N_BASIS)
    dmp.imitate(t0, y)
    dmp.configure(start_y=y[0], goal_y=y[-1])
    _, same = dmp.open_loop()
    dmp.configure(start_y=y[0], goal_y=goal)
    _, moved = dmp.open_loop()
    return same[: len(t)], moved[: len(t)]


def _measure(fn, t, y, goal, repeats) -> tuple[float, float, float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        same, moved = fn(t, y, goal)
        times.append(time.perf_counter() - start)
    n = min(len(same), len(y))
    err = float(np.linalg.norm(same[:n, :3] - y[:n, :3], axis=1).max() * 1000)
    goal_err = float(np.linalg.norm(moved[-1, :3] - goal[:3]) * 1000)
    return err, goal_err, float(np.median(times) * 1000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    print(f"{'demo':<10} {'who':<8} {'repro max (mm)':>15} {'goal -1cm (mm)':>15} "
          f"{'fit+rollout (ms)':>17}")
    ratios = []
    for name, (t, y) in _demos().items():
        goal = y[-1].copy()
        goal[0] = y[0, 0] - 0.01
        ours = _measure(_ours, t, y, goal, args.repeats)
        theirs = _measure(_theirs, t, y, goal, args.repeats)
        for who, row in (("ours", ours), ("mp", theirs)):
            print(f"{name:<10} {who:<8} {row[0]:>15.3f} {row[1]:>15.3f} {row[2]:>17.2f}")
        ratios.append([o / m for o, m in zip(ours, theirs, strict=True)])
    med = np.median(np.asarray(ratios), axis=0)
    print(f"median ratio ours/mp: reproduction error {med[0]:.2f}, goal error {med[1]:.2f}, "
          f"time {med[2]:.2f}")


if __name__ == "__main__":
    main()
