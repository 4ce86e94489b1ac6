"""Shape memory (issues 10, 14): the confusion of a family of polygons seen through the camera.

    .venv/bin/python bench/bench_shapes.py [--poses 6] [--seed 0] [--matrix]

Each FAMILY shape is rendered by the novelty push world at several poses (standing on its faces
after physics settles, as the novelty executor sees it, and turned in the air) and its polygon
found by `workers.vision.contours`. Every ordered pair of renders is then decided by
`match_shape` (the first the current shape, the second the known one), for each eq. 1 measure,
by eq. 1 and the vertex count alone (the paper's rule; the first row is the rule before the
signature, I1 at 0.05) and with the outline signature.
Printed per setting: false matches (pairs of different shapes decided the same), the self-match
rate (pairs of one shape at two poses decided the same), the share of other-shape pairs that eq. 1
alone rejects at its threshold (what the measure tells by itself), and the margin: the closest
other shape's score over the farthest self-match's (the score is max(eq. 1 / threshold,
signature distance), 1 on the threshold; pairs of other vertex counts never match and are left
out), so above 1 some scaling of the thresholds separates every pair.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import math
from dataclasses import dataclass

import cv2
import numpy as np

from methods.novelty.rules import resting_pose
from methods.shapes.identity import (
    MEASURES,
    THRESHOLDS,
    Measure,
    match_shape,
)
from scenes.push_world import PARK_POSE, centred_polygon, face_plane_y_mm
from schemas.novelty import SHAPES, ObjectPose, PushWorld, ShapeSpec, regular_polygon
from workers.executors.novelty import Scene
from workers.vision.contours import EPSILON_FRACTION, find_polygon, object_mask, refine_corners

WORLD = PushWorld(image_width=320, image_height=240)
"""The modest resolution the novelty tests render at."""


def _rect(name: str, w: float, h: float) -> ShapeSpec:
    return ShapeSpec(name=name, polygon_mm=[(w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2),
                                            (-w / 2, -h / 2)])


FAMILY: dict[str, ShapeSpec] = {
    "square": _rect("square", 32, 32),
    "block": SHAPES["block"],
    "rect_2to1": _rect("rect_2to1", 22, 44),
    "rect_3to1": _rect("rect_3to1", 18, 54),
    "trapezoid_isosceles": ShapeSpec(name="trapezoid_isosceles",
                                     polygon_mm=[(17, -19), (12, 19), (-12, 19), (-17, -19)]),
    "trapezoid_right": ShapeSpec(name="trapezoid_right",
                                 polygon_mm=[(20, -16), (20, 16), (-2, 16), (-20, -16)]),
    "parallelogram": ShapeSpec(name="parallelogram",
                               polygon_mm=[(10, -17), (22, 17), (-10, 17), (-22, -17)]),
    "quad_irregular": ShapeSpec(name="quad_irregular",
                                polygon_mm=[(20, -14), (24, 18), (-12, 22), (-20, -18)]),
    "triangle": SHAPES["triangle"],
    "triangle_right": ShapeSpec(name="triangle_right", polygon_mm=[(15, -20), (15, 20),
                                                                   (-15, -20)]),
    "triangle_tall": ShapeSpec(name="triangle_tall", polygon_mm=[(14, -24), (0, 24), (-14, -24)]),
    "pentagon": SHAPES["pentagon"],
    "pentagon_irregular": ShapeSpec(name="pentagon_irregular", polygon_mm=[
        (18, -16), (22, 8), (2, 22), (-20, 10), (-14, -18)]),
    "hexagon": regular_polygon("hexagon", 6, 20.0),
    "hexagon_irregular": ShapeSpec(name="hexagon_irregular", polygon_mm=[
        (10, -18), (24, -4), (18, 16), (-4, 22), (-22, 8), (-16, -16)]),
    "octagon": SHAPES["octagon"],
}
"""Squares and rectangles 1:1 to 3:1 (the block is 1.46:1), trapezoids, a parallelogram,
triangles, regular and irregular convex pentagons, hexagons and quadrilaterals, an octagon."""


def family_poses(shape: ShapeSpec, count: int, rng: np.random.Generator
                 ) -> list[tuple[ObjectPose, bool]]:
    """`count` poses: standing on successive faces at random x (True: let physics settle it,
    as the executor does), every third one turned at random in the air instead."""
    poly = centred_polygon(shape)
    poses = []
    for i in range(count):
        if i % 3 == 2:
            poses.append((ObjectPose(x_mm=float(rng.uniform(-50, 50)),
                                     z_mm=float(rng.uniform(35, 60)),
                                     theta_deg=float(rng.uniform(-180, 180))), False))
        else:
            face = (i * 2 + int(rng.integers(len(poly)))) % len(poly)
            poses.append((ObjectPose(**resting_pose(poly, face, float(rng.uniform(-40, 40)))),
                          True))
    return poses


def render_family(count: int, seed: int = 0, world: PushWorld = WORLD
                  ) -> dict[str, list[np.ndarray]]:
    """Each FAMILY shape's polygons (px) as the camera sees them at `count` poses."""
    rng = np.random.default_rng(seed)
    seen: dict[str, list[np.ndarray]] = {}
    for name, shape in FAMILY.items():
        scene = Scene.build(world, shape)
        seen[name] = []
        for pose, settle in family_poses(shape, count, rng):
            scene.sim.reset(PARK_POSE, pose)
            if settle:
                scene.sim.settle(1.0)
            poly = find_polygon(scene.render(), scene.camera, face_plane_y_mm(shape))
            if poly is None:
                raise RuntimeError(f"{name}: no polygon seen at {pose}")
            seen[name].append(poly.px)
        scene.renderer.close()
    return seen


def corner_errors(count: int, seed: int, world: PushWorld = WORLD
                  ) -> dict[str, np.ndarray]:
    """Each corner's distance (px) from the true projected corner, for approxPolyDP's vertices
    and for the refined ones, over FAMILY shapes turned at random in view."""
    rng = np.random.default_rng(seed)
    errors: dict[str, list[float]] = {"approxPolyDP": [], "refined": []}
    for shape in FAMILY.values():
        scene = Scene.build(world, shape)
        poly = centred_polygon(shape)
        for _ in range(count):
            pose = ObjectPose(x_mm=float(rng.uniform(-50, 50)), z_mm=float(rng.uniform(30, 60)),
                              theta_deg=float(rng.uniform(-180, 180)))
            scene.sim.reset(PARK_POSE, pose)
            c, s = math.cos(math.radians(pose.theta_deg)), math.sin(math.radians(pose.theta_deg))
            true = scene.camera.project(poly @ np.array([[c, s], [-s, c]]) + [pose.x_mm, pose.z_mm],
                                        face_plane_y_mm(shape))
            contours, _ = cv2.findContours(object_mask(scene.render()), cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_NONE)
            contour = max(contours, key=cv2.contourArea)
            epsilon = EPSILON_FRACTION * cv2.arcLength(contour, True)
            approx = cv2.approxPolyDP(contour, epsilon, True)
            for kind, found in (("approxPolyDP", approx.reshape(-1, 2).astype(float)),
                                ("refined", refine_corners(contour, approx, 2.0 * epsilon))):
                gaps = np.linalg.norm(found[:, None, :] - true[None, :, :], axis=2)
                errors[kind] += list(gaps.min(axis=0))
        scene.renderer.close()
    return {kind: np.asarray(e) for kind, e in errors.items()}


@dataclass(frozen=True)
class Confusion:
    """One setting's decisions over every ordered pair of renders."""

    false_matches: int
    pairs_other: int
    eq1_rejected: int
    self_matches: int
    pairs_self: int
    closest_other: float
    farthest_self: float
    confused: dict[tuple[str, str], int]

    @property
    def self_rate(self) -> float:
        """Pairs of one shape at two poses decided the same shape."""
        return self.self_matches / max(self.pairs_self, 1)

    @property
    def margin(self) -> float:
        """The closest other shape's score over the farthest self-match's."""
        return self.closest_other / max(self.farthest_self, 1e-12)


def confusion(seen: dict[str, list[np.ndarray]], measure: Measure, signature: bool,
              threshold: float | None = None) -> Confusion:
    """Decide every ordered pair of renders with one setting."""
    limit = THRESHOLDS[measure] if threshold is None else threshold
    renders = [(name, px) for name, polys in seen.items() for px in polys]
    false = other = hits = same = rejected = 0
    closest, farthest = float("inf"), 0.0
    confused: dict[tuple[str, str], int] = {}
    for i, (name_a, a) in enumerate(renders):
        for j, (name_b, b) in enumerate(renders):
            if i == j:
                continue
            decision = match_shape(a, [(name_b, b)], limit, measure, signature)
            decided = decision.key is not None
            if name_a == name_b:
                same += 1
                hits += decided
            else:
                other += 1
                false += decided
                rejected += decision.distance > limit
                if decided:
                    confused[(name_a, name_b)] = confused.get((name_a, name_b), 0) + 1
            if len(a) != len(b):
                continue
            score = max(decision.distance / limit, decision.signature or 0.0)
            if name_a == name_b:
                farthest = max(farthest, score)
            else:
                closest = min(closest, score)
    return Confusion(false, other, rejected, hits, same, closest, farthest, confused)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=6, help="renders per shape")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=WORLD.image_width)
    parser.add_argument("--height", type=int, default=WORLD.image_height)
    parser.add_argument("--matrix", action="store_true", help="list the confused pairs")
    parser.add_argument("--corners", action="store_true",
                        help="also the corners' error against the true projected corners")
    args = parser.parse_args()
    world = WORLD.model_copy(update={"image_width": args.width, "image_height": args.height})
    if args.corners:
        for kind, e in corner_errors(args.poses, args.seed, world).items():
            print(f"corners, {kind}: median {np.median(e):.2f} px, 90th percentile "
                  f"{np.quantile(e, 0.9):.2f} px, worst {e.max():.2f} px ({len(e)} corners)")
    seen = render_family(args.poses, args.seed, world)
    print(f"{len(FAMILY)} shapes x {args.poses} poses at {args.width}x{args.height}")
    print(f"{'measure':8} {'threshold':>9} {'signature':>9} {'false matches':>14} "
          f"{'self-match':>11} {'eq.1 rejects':>12} {'closest other':>13} "
          f"{'farthest self':>13} {'margin':>7}")
    settings = [("i1", 0.05, False)] + [(m, THRESHOLDS[m], sig) for m in MEASURES
                                         for sig in (False, True)]
    for measure, threshold, signature in settings:
        c = confusion(seen, measure, signature, threshold)
        print(f"{measure:8} {threshold:9.3g} {'yes' if signature else 'no':>9} "
              f"{c.false_matches:>6} / {c.pairs_other:<5} {c.self_rate:10.1%} "
              f"{c.eq1_rejected / c.pairs_other:12.1%} "
              f"{c.closest_other:13.3f} {c.farthest_self:13.3f} {c.margin:7.2f}")
        if args.matrix and c.confused:
            for (a, b), k in sorted(c.confused.items(), key=lambda kv: -kv[1]):
                print(f"    {a} -> {b}: {k}")

if __name__ == "__main__":
    main()
