"""Section 2.2's shape memory, the one home of shape identity: the worker's novelty executor and
the store's `shape_match` lookup both decide here whether an outline is a known shape.

Eq. 1 is the paper's measure: Hu invariants h compared as m_i = sign(h_i) log10|h_i|, skipping an
invariant under 1e-5 in either shape, as `cv2.matchShapes` does. The measure is a setting:
`i1`, `i2`, `i3` are OpenCV's CONTOURS_MATCH_I1..I3 (I3 is max_i |m_A - m_B| / |m_A|), and
`paper` is eq. 1 as printed, sum_i |m_A - m_B| / |m_A| (A the current shape, B the stored one),
which OpenCV lacks. Eq. 1 alone cannot tell shapes apart whose moments nearly agree: a rectangle's
and a regular polygon's higher invariants fall under the 1e-5 cut, so only h1 (and h2) are
compared, and a trapezoid or a parallelogram lands at 0.002-0.04 (I1) from the block
(bench/bench_shapes.py). So a match also needs the same vertex count and the outline's
signature (interior angles and sides over the perimeter, at the best cyclic alignment) within
ANGLE_TOL_DEG and SIDE_TOL; a mirror image is not aligned, since in the planar world an object
only turns, and its mirror image is another object whose faces come in the other order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import get_args

import cv2
import numpy as np

from schemas.novelty import DEFAULT_SHAPE_MEASURE as DEFAULT_MEASURE
from schemas.novelty import ShapeMeasure as Measure

MEASURES: tuple[Measure, ...] = get_args(Measure)
THRESHOLDS: dict[Measure, float] = {"i1": 0.1, "i2": 0.5, "i3": 0.1, "paper": 0.15}
"""Eq. 1 at most this is the same shape by the moments: the next round number over the largest
distance between two renders of one shape (16 shapes x 9 poses, 2 seeds, 320x240 and 640x480:
i1 0.094, i2 0.48, i3 0.083, paper 0.118; BENCHMARKS.md)."""
HU_EPS = 1e-5
"""cv2.matchShapes skips an invariant whose magnitude is under this in either shape."""
ANGLE_TOL_DEG = 5.0
SIDE_TOL = 0.02
"""Outlines agree when every interior angle is within ANGLE_TOL_DEG and every side within
SIDE_TOL of the perimeter of its counterpart (bench/bench_shapes.py's renders: one shape's
differ by at most 2.5 deg and 0.011; the closest two shapes by 0.033 in a side, the block and
the 2:1 rectangle, or 9 deg in an angle, the regular and irregular pentagons)."""

_CV_METHOD = {"i1": cv2.CONTOURS_MATCH_I1, "i2": cv2.CONTOURS_MATCH_I2,
              "i3": cv2.CONTOURS_MATCH_I3}


def _contour(vertices_px: np.ndarray) -> np.ndarray:
    return np.asarray(vertices_px, dtype=np.float32).reshape(-1, 1, 2)


def hu_invariants(vertices_px: np.ndarray) -> np.ndarray:
    """The seven Hu moment invariants of a polygon's area."""
    return cv2.HuMoments(cv2.moments(_contour(vertices_px))).ravel()


def hu_distance(hu_a: Sequence[float] | np.ndarray, hu_b: Sequence[float] | np.ndarray,
                measure: Measure = DEFAULT_MEASURE) -> float:
    """Eq. 1 between given Hu invariants (A the current shape): equal to cv2.matchShapes for
    `i1`-`i3`; `paper` is the printed sum of relative differences."""
    a = np.asarray(hu_a, dtype=float)
    b = np.asarray(hu_b, dtype=float)
    keep = (np.abs(a) > HU_EPS) & (np.abs(b) > HU_EPS)
    if not keep.any():
        return 0.0
    ma = np.sign(a[keep]) * np.log10(np.abs(a[keep]))
    mb = np.sign(b[keep]) * np.log10(np.abs(b[keep]))
    if measure == "i1":
        return float(np.abs(1.0 / ma - 1.0 / mb).sum())
    if measure == "i2":
        return float(np.abs(ma - mb).sum())
    relative = np.abs(ma - mb) / np.abs(ma)
    return float(relative.max() if measure == "i3" else relative.sum())


def shape_distance(a_px: np.ndarray, b_px: np.ndarray, measure: Measure = DEFAULT_MEASURE
                   ) -> float:
    """Eq. 1 between two polygons (A the current shape): `cv2.matchShapes` for `i1`-`i3`."""
    if measure == "paper":
        return hu_distance(hu_invariants(a_px), hu_invariants(b_px), "paper")
    return float(cv2.matchShapes(_contour(a_px), _contour(b_px), _CV_METHOD[measure], 0.0))


def outline_signature(vertices_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interior angle at each vertex (deg) and each side from it over the perimeter.

    Turns are signed by the polygon's orientation, so a dent (a reflex vertex) reads over 180.
    """
    p = np.asarray(vertices_px, dtype=float).reshape(-1, 2)
    n = len(p)
    e = p[(np.arange(n) + 1) % n] - p
    prev = e[np.arange(n) - 1]
    turn = np.degrees(np.arctan2(prev[:, 0] * e[:, 1] - prev[:, 1] * e[:, 0],
                                 (prev * e).sum(axis=1)))
    if (p[:, 0] * (p[:, 1] + e[:, 1]) - (p[:, 0] + e[:, 0]) * p[:, 1]).sum() < 0:
        turn = -turn
    sides = np.hypot(e[:, 0], e[:, 1])
    return 180.0 - turn, sides / max(float(sides.sum()), 1e-12)


def signature_distance(a_px: np.ndarray, b_px: np.ndarray) -> float | None:
    """How far two outlines' signatures are apart at their best cyclic alignment, in units of
    the tolerances (<= 1: they agree); None when the vertex counts differ."""
    return _signature_gap(outline_signature(a_px), outline_signature(b_px))


def _signature_gap(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]
                   ) -> float | None:
    """`signature_distance` on signatures already taken: every cyclic shift of A against B."""
    angles_a, sides_a = a
    angles_b, sides_b = b
    n = len(angles_a)
    if n != len(angles_b):
        return None
    shifts = (np.arange(n)[None, :] - np.arange(n)[:, None]) % n
    gap = np.maximum(np.abs(angles_a[shifts] - angles_b).max(axis=1) / ANGLE_TOL_DEG,
                     np.abs(sides_a[shifts] - sides_b).max(axis=1) / SIDE_TOL)
    return float(gap.min())


@dataclass(frozen=True)
class ShapeDecision:
    """The nearest known shape and whether the outline is it (`key` None: a new shape).

    `distance` is eq. 1 to the nearest and `signature` its signature distance (None when the
    vertex counts differ or no outline was compared); both are filled whenever the memory is
    not empty.
    """

    key: str | None
    nearest: str | None
    distance: float | None
    signature: float | None


def match_shape(vertices_px: np.ndarray, memory: Sequence[tuple[str, np.ndarray]],
                threshold: float | None = None, measure: Measure = DEFAULT_MEASURE,
                signature: bool = True) -> ShapeDecision:
    """Which known outline (key, vertices px) this polygon is.

    A match needs the same vertex count, eq. 1 at most `threshold` (None: the measure's
    THRESHOLDS entry) and, with `signature`, the signatures agreeing. The nearest is the known
    shape of the same vertex count with the least max(eq. 1 / threshold, signature distance),
    or failing any of that count, the least eq. 1.
    """
    limit = THRESHOLDS[measure] if threshold is None else threshold
    n = len(vertices_px)
    outline = outline_signature(vertices_px)
    ranked: list[tuple[bool, float, str, float, float | None]] = []
    for key, known in memory:
        dist = shape_distance(vertices_px, known, measure)
        sig = _signature_gap(outline, outline_signature(known)) if signature else None
        score = max(_over(dist, limit), sig or 0.0)
        ranked.append((len(known) != n, score, key, dist, sig))
    if not ranked:
        return ShapeDecision(None, None, None, None)
    other_count, score, key, dist, sig = min(ranked, key=lambda r: r[:3])
    same = not other_count and score <= 1.0
    return ShapeDecision(key if same else None, key, dist, sig)


def match_hu(hu: Sequence[float] | np.ndarray, memory: Sequence[tuple[str, np.ndarray]],
             threshold: float | None = None, measure: Measure = DEFAULT_MEASURE
             ) -> ShapeDecision:
    """Which known shape (key, Hu invariants) these invariants are: eq. 1 alone, the paper's
    rule, since without an outline there is no vertex count or signature to compare."""
    limit = THRESHOLDS[measure] if threshold is None else threshold
    ranked = sorted((hu_distance(hu, known, measure), key) for key, known in memory)
    if not ranked:
        return ShapeDecision(None, None, None, None)
    dist, key = ranked[0]
    return ShapeDecision(key if dist <= limit else None, key, dist, None)


def _over(distance: float, threshold: float) -> float:
    """Eq. 1 in units of its threshold (a zero threshold admits only a zero distance)."""
    if threshold > 0:
        return distance / threshold
    return 0.0 if distance == 0 else float("inf")
