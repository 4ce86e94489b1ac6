"""Benchmarks of the novelty method (paper 002): render + vision frames per second, push trials
per second of one worker, and vision's pose error against the simulator's true pose.

Run: `.venv/bin/python bench/bench_novelty.py [--quick]`; prints one table per measure.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import math
import time

import numpy as np

from methods.novelty.sequencer import wrap
from methods.novelty.som import som_map, train_som
from methods.shapes.identity import hu_invariants, match_shape
from scenes.push_world import PARK_POSE, face_plane_y_mm
from schemas.novelty import (
    SHAPES,
    NoveltyPushRequest,
    ObjectPose,
    PushWorld,
    SomBabbleRequest,
)
from workers.executors.novelty import NoveltyPushExecutor, Scene, SomBabbleExecutor
from workers.vision.contours import find_led, find_polygon


def bench_frames(world: PushWorld, frames: int) -> tuple[float, float, float]:
    """Frames per second of render alone, vision alone, and both (one persistent renderer)."""
    scene = Scene.build(world, SHAPES["block"])
    scene.sim.reset(PARK_POSE, ObjectPose(x_mm=10, z_mm=19))
    y = face_plane_y_mm(SHAPES["block"])
    memory = [("b", find_polygon(scene.render(), scene.camera, y).px)]
    t = time.perf_counter()
    for _ in range(frames):
        img = scene.render()
    render_s = (time.perf_counter() - t) / frames
    t = time.perf_counter()
    for _ in range(frames):
        poly = find_polygon(img, scene.camera, y)
        hu_invariants(poly.px)
        match_shape(poly.px, memory, 0.05)
        find_led(img, "tip")
        find_led(img, "distal")
    vision_s = (time.perf_counter() - t) / frames
    scene.renderer.close()
    return 1 / render_s, 1 / vision_s, 1 / (render_s + vision_s)


def bench_vision_error(world: PushWorld, poses: int) -> list[tuple[str, float, float, float]]:
    """Per shape: median and max centroid error (mm), median orientation error (deg)."""
    rng = np.random.default_rng(0)
    rows = []
    for name, shape in SHAPES.items():
        scene = Scene.build(world, shape)
        n = len(shape.polygon_mm)
        pos, ang = [], []
        for _ in range(poses):
            true = ObjectPose(x_mm=rng.uniform(-70, 70), z_mm=rng.uniform(25, 70),
                              theta_deg=rng.uniform(-180, 180))
            scene.sim.reset(PARK_POSE, true)
            poly = find_polygon(scene.render(), scene.camera, face_plane_y_mm(shape))
            if poly is None or len(poly.px) != n:
                pos.append(math.inf)
                continue
            c = poly.centroid_mm
            pos.append(math.hypot(c[0] - true.x_mm, c[1] - true.z_mm))
            ang.append(abs(wrap(poly.orientation_deg - true.theta_deg, 360.0 / n)))
        scene.renderer.close()
        finite = [p for p in pos if math.isfinite(p)]
        rows.append((name, float(np.median(finite)), float(np.max(finite)),
                     float(np.median(ang)), len(finite) / len(pos)))
    return rows


def bench_trials(world: PushWorld, trials: int) -> tuple[float, float]:
    """Push trials per second of one worker (and mean simulated steps per trial)."""
    rng = np.random.default_rng(1)
    n = 800
    poses = [(float(a), float(f), float(f)) for a, f in
             zip(rng.uniform(-1.3, 1.3, n), rng.uniform(0, 1.66, n), strict=True)]
    res = SomBabbleExecutor().run(SomBabbleRequest(world=world, joints=poses))
    seen = [(t, q) for t, q in zip(res.tip_px, res.joints, strict=True) if t is not None]
    w_px, w_q = train_som(np.array([t for t, _ in seen]), np.array([q for _, q in seen]),
                          20, 20, 40, np.random.default_rng(2))
    som = som_map(w_px, w_q, 20, 20)
    ex = NoveltyPushExecutor()
    steps = 0
    t = time.perf_counter()
    for k in range(trials):
        req = NoveltyPushRequest(world=world, shape=SHAPES["block"],
                                 start=ObjectPose(x_mm=float(rng.uniform(-20, 10)), z_mm=19.5),
                                 face=2, ratio=float(rng.uniform(0.1, 0.8)), som=som, seed=k)
        steps += ex.run(req).sim_steps
    wall = time.perf_counter() - t
    return trials / wall, steps / trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    frames, poses, trials = (50, 10, 5) if args.quick else (300, 40, 20)
    print("render + vision (one persistent renderer, shadows off)")
    print("| resolution | render fps | vision fps | render+vision fps |")
    print("|---|---|---|---|")
    for w, h in ((640, 480), (320, 240)):
        r, v, both = bench_frames(PushWorld(image_width=w, image_height=h), frames)
        print(f"| {w}x{h} | {r:.0f} | {v:.0f} | {both:.0f} |")
    print("\nvision pose error against the simulator's true pose (random poses in view)")
    print("| resolution | shape | centroid median mm | centroid max mm | orientation median deg"
          " | right vertex count |")
    print("|---|---|---|---|---|---|")
    for w, h in ((640, 480), (320, 240)):
        for name, med, mx, ang, ok in bench_vision_error(PushWorld(image_width=w, image_height=h),
                                                         poses):
            print(f"| {w}x{h} | {name} | {med:.2f} | {mx:.2f} | {ang:.2f} | {ok:.0%} |")
    print("\npush trials of one worker (block, face 2, random start and ratio)")
    print("| resolution | vision period s | trials/s | sim steps/trial |")
    print("|---|---|---|---|")
    for w, h, period in ((640, 480, 0.03), (320, 240, 0.05)):
        rate, steps = bench_trials(PushWorld(image_width=w, image_height=h,
                                             vision_period_s=period), trials)
        print(f"| {w}x{h} | {period} | {rate:.2f} | {steps:.0f} |")


if __name__ == "__main__":
    main()
