"""Plausibility checks of a demonstration's times and poses (order, length, the rotation
axes, metres not millimetres), shared by the DMP wire models and the client's file reader."""

from __future__ import annotations

import math
from collections.abc import Sequence


def check_poses(poses: list[list[float]], field: str) -> None:
    """A ValueError naming `field` and the row of the first pose that is not 9 numbers."""
    for i, pose in enumerate(poses):
        if len(pose) != 9:
            raise ValueError(f"{field}[{i}]: a pose is 9 numbers (position, x axis, y axis)")


MAX_DEMO_S = 60.0
"""The longest demonstration a job takes (s)."""

MAX_SPAN_M = 0.3
"""No in-hand motion takes the object this far from its first pose (m): a path that does was
given in millimetres."""

MAX_SPEED_M_S = 3.0
"""No fingertip grasp moves an object this fast (m/s): a path that does is in millimetres."""

AXIS_TOLERANCE = 0.01
"""How far the rotation axes of a given pose may be from unit length and orthogonal."""

MM_HINT = "looks like millimetres; Dexlab wants metres"


def times_problem(times: Sequence[float]) -> tuple[int, str] | None:
    """The first row (from 0) whose time does not increase, or the last one of a demonstration
    longer than MAX_DEMO_S, with what is wrong; None when the times are fine."""
    for i in range(1, len(times)):
        if not times[i] > times[i - 1]:
            return i, (f"time {times[i]:g} s does not come after the previous row's "
                       f"{times[i - 1]:g} s (times must increase)")
    if times and times[-1] - times[0] > MAX_DEMO_S:
        return len(times) - 1, (f"the demonstration lasts {times[-1] - times[0]:g} s, at most "
                                f"{MAX_DEMO_S:g} s (milliseconds? Dexlab wants seconds)")
    return None


def poses_problem(poses: Sequence[Sequence[float]],
                  times: Sequence[float] | None = None) -> tuple[int, str] | None:
    """The first implausible pose (row from 0) and what is wrong with it: not 9 numbers,
    rotation axes not unit and orthogonal, or a path in millimetres (it strays more than
    MAX_SPAN_M from the first pose, or moves faster than MAX_SPEED_M_S between rows at
    `times`); None when every pose is plausible."""
    start = poses[0][:3] if poses else ()
    for i, pose in enumerate(poses):
        if len(pose) != 9:
            return i, f"{len(pose)} numbers; a pose is 9 (position, x axis, y axis)"
        ax, ay = pose[3:6], pose[6:9]
        nx, ny = math.hypot(*ax), math.hypot(*ay)
        dot = sum(a * b for a, b in zip(ax, ay, strict=True))
        if max(abs(nx - 1.0), abs(ny - 1.0), abs(dot)) > AXIS_TOLERANCE:
            return i, (f"the rotation axes are not unit length and orthogonal (|x| = {nx:.4g}, "
                       f"|y| = {ny:.4g}, x.y = {dot:.3g}): give the rotation matrix's first two "
                       f"columns")
        span = math.dist(pose[:3], start)
        if span > MAX_SPAN_M:
            return i, (f"the position is {span:.3g} m from the first pose's, more than an "
                       f"in-hand motion's {MAX_SPAN_M:g} m: {MM_HINT}")
    if times is not None and len(times) == len(poses):
        for i in range(1, len(poses)):
            dt = times[i] - times[i - 1]
            speed = math.dist(poses[i][:3], poses[i - 1][:3]) / dt if dt > 0 else 0.0
            if speed > MAX_SPEED_M_S:
                return i, (f"the position moves at {speed:.3g} m/s from the previous row, "
                           f"faster than a grasp can ({MAX_SPEED_M_S:g} m/s): {MM_HINT}")
    return None
