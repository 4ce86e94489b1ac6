"""Which points of an outline's faces the fingertip can push, on a concave outline too.

A push starts with the tip's centre `approach_mm` off the face point along the face's outward
normal and runs straight in (workers/executors/novelty.py). On a face of the convex hull that
path is always clear. A face inside a notch (an L's inner sides, a U's slot) is pushed only where
the tip, a disc of `tip_radius_mm` in the plane, clears the rest of the outline all the way from
the start to touching the face; elsewhere, and on a notch narrower than the tip, it is blocked.
The learner asks this of the outline vision saw, so a blocked face is never chosen, and reports
the faces blocked at every point (`blocked_faces`) with the shape.
"""

from __future__ import annotations

import numpy as np

from methods.novelty.rules import outward_normals

PATH_SAMPLES = 6
"""Tip positions checked along the approach, start and touch included."""
BLOCKED_RATIOS = 9
"""Points along a face tried before it is called blocked everywhere."""


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 2) to segment ab."""
    d = b - a
    t = np.clip(((points - a) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.hypot(*(points - (a + t[:, None] * d)).T)


def approach_clear(vertices_mm: np.ndarray, face: int, ratios: np.ndarray, approach_mm: float,
                   tip_radius_mm: float) -> np.ndarray:
    """Whether the tip can come straight in along face `face`'s normal at each ratio (0 and 1:
    the face's ends) without meeting another side of the counter-clockwise outline (N, 2 mm)."""
    p = np.asarray(vertices_mm, dtype=float)
    n = len(p)
    a, b = p[face], p[(face + 1) % n]
    normal = outward_normals(p)[face]
    targets = a + np.outer(np.asarray(ratios, dtype=float), b - a)
    offsets = np.linspace(tip_radius_mm, max(approach_mm, tip_radius_mm), PATH_SAMPLES)
    centres = (targets[:, None, :] + offsets[None, :, None] * normal).reshape(-1, 2)
    clear = np.ones(len(centres), dtype=bool)
    for k in range(n):
        if k != face:
            clear &= _segment_distance(centres, p[k], p[(k + 1) % n]) >= tip_radius_mm - 1e-6
    return clear.reshape(len(targets), PATH_SAMPLES).all(axis=1)


def blocked_faces(vertices_mm: np.ndarray, approach_mm: float, tip_radius_mm: float,
                  ratio_range: tuple[float, float]) -> list[int]:
    """The faces the tip cannot come straight in on at any point within `ratio_range`."""
    ratios = np.linspace(*ratio_range, BLOCKED_RATIOS)
    return [j for j in range(len(vertices_mm))
            if not approach_clear(vertices_mm, j, ratios, approach_mm, tip_radius_mm).any()]
