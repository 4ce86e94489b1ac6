"""Section 2.2's object finding on the camera image only: threshold, contours, polygon, pose, LEDs.

No simulator state is read here; the camera's calibration (`CameraModel`) turns pixels into
plane millimetres, as a calibrated webcam would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from scenes.push_world import CameraModel

GREY_THRESHOLD = 180
"""Keeps the lit camera-facing face of a white or yellow prism; its dimmer top and sides, the
black mat and background, the dark finger and the LEDs all fall below (docs/facts.md)."""

EPSILON_FRACTION = 0.03
"""approxPolyDP's tolerance as a fraction of the contour's perimeter (docs/facts.md: 3-4%)."""

MIN_AREA_PX = 60.0
CORNER_TRIM = 0.2
"""Each side's line is fitted to its contour points less this fraction at either end, where the
outline rounds off into the corner."""


@dataclass(frozen=True)
class Polygon:
    """An object outline: vertices in pixels and in plane mm, counter-clockwise as seen."""

    px: np.ndarray
    mm: np.ndarray
    touches_border: bool

    @property
    def centroid_mm(self) -> np.ndarray:
        """The outline's area centroid (plane mm)."""
        return polygon_centroid(self.mm)

    @property
    def orientation_deg(self) -> float:
        """The outline's orientation modulo 360/n deg."""
        return polygon_orientation_deg(self.mm)


def object_mask(rgb: np.ndarray, threshold: int = GREY_THRESHOLD) -> np.ndarray:
    """The binary mask of bright (object) pixels."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return cv2.threshold(grey, threshold, 255, cv2.THRESH_BINARY)[1]


def canonical_order(px: np.ndarray) -> np.ndarray:
    """Vertices counter-clockwise on screen, starting at the bottom-right one (max u + v).

    With this order the paper's Table 1 block reads: 0 bottom-right, 1 top-right, 2 top-left,
    3 bottom-left, so face j (vertex j to j+1) 2 is the left side, 1 the top, 3 the bottom.
    """
    p = np.asarray(px, dtype=float).reshape(-1, 2)
    flipped = p * [1.0, -1.0]
    q = np.roll(flipped, -1, axis=0)
    if (flipped[:, 0] * q[:, 1] - q[:, 0] * flipped[:, 1]).sum() < 0:
        p = p[::-1]
    start = int(np.argmax(p[:, 0] + p[:, 1]))
    return np.roll(p, -start, axis=0)


def find_polygon(rgb: np.ndarray, camera: CameraModel, plane_y_mm: float,
                 threshold: int = GREY_THRESHOLD) -> Polygon | None:
    """The largest bright blob's polygon (approxPolyDP at 3% of the perimeter, corners refined
    to where its sides' fitted lines meet), or None."""
    mask = object_mask(rgb, threshold)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    contour = max(contours, key=cv2.contourArea)
    if cv2.contourArea(contour) < MIN_AREA_PX:
        return None
    epsilon = EPSILON_FRACTION * cv2.arcLength(contour, True)
    approx = cv2.approxPolyDP(contour, epsilon, True)
    if len(approx) < 3:
        return None
    px = canonical_order(refine_corners(contour, approx, 2.0 * epsilon))
    x, y, w, h = cv2.boundingRect(contour)
    border = x <= 0 or y <= 0 or x + w >= rgb.shape[1] or y + h >= rgb.shape[0]
    return Polygon(px=px, mm=camera.back_project(px, plane_y_mm), touches_border=bool(border))


def refine_corners(contour: np.ndarray, approx: np.ndarray, max_shift_px: float) -> np.ndarray:
    """approxPolyDP's vertices (N, 2 px) moved to where the lines fitted to adjacent sides meet.

    approxPolyDP keeps contour points up to its tolerance off the true corner (on a 30 px side of
    a hexagon, 8 deg of angle); the intersection of fitted lines is sub-pixel. A vertex stays
    where it was when its sides are near parallel or the meeting point is over `max_shift_px`
    away (a dent, a blob that is no polygon).
    """
    c = contour.reshape(-1, 2).astype(float)
    v = approx.reshape(-1, 2).astype(float)
    n = len(v)
    at = [int(np.argmin(np.hypot(*(c - p).T))) for p in v]
    lines = []
    for i in range(n):
        start, end = at[i], at[(i + 1) % n]
        side = c[start:end + 1] if end >= start else np.concatenate([c[start:], c[:end + 1]])
        cut = int(CORNER_TRIM * len(side))
        core = side[cut:len(side) - cut] if len(side) - 2 * cut >= 2 else side
        if len(core) < 2:
            core = np.stack([v[i], v[(i + 1) % n]])
        dx, dy, x0, y0 = cv2.fitLine(core.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        lines.append((np.array([x0, y0]), np.array([dx, dy])))
    out = v.copy()
    for i in range(n):
        (p0, d0), (p1, d1) = lines[i - 1], lines[i]
        m = np.array([d0, -d1]).T
        if abs(np.linalg.det(m)) < 0.05:
            continue
        t = np.linalg.solve(m, p1 - p0)
        corner = p0 + t[0] * d0
        if np.hypot(*(corner - v[i])) <= max_shift_px:
            out[i] = corner
    return out


def polygon_centroid(xz: np.ndarray) -> np.ndarray:
    """The area centroid of a polygon (N, 2)."""
    p = np.asarray(xz, dtype=float)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    area = cross.sum() / 2.0
    if abs(area) < 1e-9:
        return p.mean(axis=0)
    return np.array([((p[:, 0] + q[:, 0]) * cross).sum(), ((p[:, 1] + q[:, 1]) * cross).sum()]
                    ) / (6.0 * area)


def polygon_orientation_deg(xz: np.ndarray) -> float:
    """Orientation of an n-gon modulo 360/n deg: the length-weighted n-fold mean edge angle.

    Zero when a side lies flat (any shape of SHAPES standing on its first face); for a block
    this is its tilt modulo 90 deg.
    """
    p = np.asarray(xz, dtype=float)
    e = np.roll(p, -1, axis=0) - p
    n = len(p)
    ang = np.arctan2(e[:, 1], e[:, 0]) * n
    w = np.hypot(e[:, 0], e[:, 1])
    return math.degrees(math.atan2((w * np.sin(ang)).sum(), (w * np.cos(ang)).sum()) / n)


def rotation_between(prev_xz: np.ndarray, cur_xz: np.ndarray) -> float | None:
    """The rotation (deg, counter-clockwise) taking one outline to the next frame's.

    Each cyclic vertex correspondence gets its best 2-D Procrustes angle; the one with the least
    residual wins, and among near-equal residuals (symmetric shapes) the smallest rotation. None
    when the vertex counts differ.
    """
    a = np.asarray(prev_xz, dtype=float)
    b = np.asarray(cur_xz, dtype=float)
    if len(a) != len(b):
        return None
    a = a - polygon_centroid(a)
    b = b - polygon_centroid(b)
    best: list[tuple[float, float]] = []
    for k in range(len(a)):
        bk = np.roll(b, -k, axis=0)
        cross = (a[:, 0] * bk[:, 1] - a[:, 1] * bk[:, 0]).sum()
        dot = (a * bk).sum()
        th = math.atan2(cross, dot)
        c, s = math.cos(th), math.sin(th)
        rot = a @ np.array([[c, s], [-s, c]])
        best.append((float(((rot - bk) ** 2).sum()), th))
    floor = min(r for r, _ in best)
    scale = (a ** 2).sum()
    near = [th for r, th in best if r <= floor + 0.02 * scale]
    return math.degrees(min(near, key=abs))


LED_RANGES = {"tip": ((150, 0, 0), (255, 110, 110)), "distal": ((0, 0, 150), (110, 255, 255))}
"""RGB boxes of the red fingertip LED and the blue distal-joint LED."""


def find_led(rgb: np.ndarray, which: str) -> tuple[float, float] | None:
    """The centre (u, v) of the "tip" or "distal" LED, or None if unseen."""
    lo, hi = LED_RANGES[which]
    m = cv2.moments(cv2.inRange(rgb, lo, hi), binaryImage=True)
    if m["m00"] < 4:
        return None
    return (m["m10"] / m["m00"], m["m01"] / m["m00"])
