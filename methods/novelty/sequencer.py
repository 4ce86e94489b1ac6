"""Beyond the paper (section 5): chain a shape's learned push primitives to bring an object to a
goal position and orientation, by means-ends analysis one push at a time.

Pure planning over primitives: given vision's current errors (goal minus current: x in mm,
rotation in deg modulo the shape's symmetry) the sequencer picks the primitive whose remembered
effect leaves the smallest weighted error, and how far to push it. A primitive that barely
turns the object is a translation and may be cut short (section 2.4: "only a partial primitive
action may be necessary"); one that turns it is applied whole. Faces the finger failed to
reach are skipped for the rest of the step's choices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.novelty import PushPrimitiveData

TRANSLATION_DEG = 10.0
"""A primitive that turns the object less than this on average is a translation."""


@dataclass(frozen=True)
class PlannedPush:
    """One push to run: which primitive, on which face, where, and how far at most."""

    primitive: int
    face: int
    ratio: float
    stop_after_mm: float | None
    predicted_x_err_mm: float
    predicted_rot_err_deg: float


def wrap(angle_deg: float, period_deg: float) -> float:
    """An angle wrapped into (-period/2, period/2]."""
    return float(-((-angle_deg + period_deg / 2.0) % period_deg) + period_deg / 2.0)


def plan_push(primitives: list[PushPrimitiveData], x_err_mm: float, rot_err_deg: float,
              period_deg: float, *, height_mm: float | None = None, height_tol_mm: float = 3.0,
              mm_per_deg: float = 0.5, min_push_mm: float = 1.0,
              skip: frozenset[int] = frozenset()) -> PlannedPush | None:
    """The push that best reduces |x error| + mm_per_deg |rotation error|, or None if none helps.

    `x_err_mm` and `rot_err_deg` are goal minus current; the rotation error is compared modulo
    `period_deg` (the shape's symmetry: 180 for a block, 360/n for a regular n-gon). Given the
    object's centroid height, only primitives learned at that height (eq. 10's O_k: the same
    resting face, so a tip learned on a standing block is not tried on a lying one) compete.
    A turning primitive is stopped after 1.5 times its remembered move, so a push that slides
    instead of tipping cannot run away.
    """
    now = abs(x_err_mm) + mm_per_deg * abs(wrap(rot_err_deg, period_deg))
    best: PlannedPush | None = None
    best_cost = now
    for i, p in enumerate(primitives):
        if i in skip or (height_mm is not None
                         and abs(p.origin.z_mm - height_mm) > height_tol_mm):
            continue
        shift = p.shift_mm[0]
        stop = max(1.5 * abs(shift), 10.0)
        if abs(p.rotation_deg) < TRANSLATION_DEG:
            if shift * x_err_mm <= 0 or abs(x_err_mm) < min_push_mm:
                continue
            stop = abs(x_err_mm)
            shift = float(np.sign(shift)) * min(abs(shift), abs(x_err_mm))
        x_left = x_err_mm - shift
        rot_left = wrap(rot_err_deg - p.rotation_deg, period_deg)
        cost = abs(x_left) + mm_per_deg * abs(rot_left)
        if cost < best_cost - 1e-9:
            best_cost = cost
            best = PlannedPush(primitive=i, face=p.face,
                               ratio=float(np.median(p.target_points)), stop_after_mm=stop,
                               predicted_x_err_mm=float(x_left),
                               predicted_rot_err_deg=float(rot_left))
    return best
