"""Section 2.2's shape memory: Hu invariants and `matchShapes` (eq. 1) against known polygons.

Eq. 1 is read as OpenCV's CONTOURS_MATCH_I1, I(A, B) = sum_{i=1..7} |1/m_i^A - 1/m_i^B| with
m_i = sign(h_i) log|h_i| of the Hu invariants h: the garbled text shows a sum over i = 1..7 of a
ratio of differences, which this is (|m_B - m_A| / |m_A m_B|). Probes (FACTS.md and ours) show no
single threshold separates every pair (a pentagon's own spread reaches 0.036, octagon vs
pentagon is 0.010), so shapes must first agree on their vertex count, then the nearest by eq. 1
under the threshold is the match; otherwise the shape is new.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def hu_invariants(vertices_px: np.ndarray) -> np.ndarray:
    """The seven Hu moment invariants of a polygon's area."""
    contour = np.asarray(vertices_px, dtype=np.float32).reshape(-1, 1, 2)
    return cv2.HuMoments(cv2.moments(contour)).ravel()


def shape_distance(a_px: np.ndarray, b_px: np.ndarray) -> float:
    """Eq. 1 between two polygons: `cv2.matchShapes` with CONTOURS_MATCH_I1."""
    a = np.asarray(a_px, dtype=np.float32).reshape(-1, 1, 2)
    b = np.asarray(b_px, dtype=np.float32).reshape(-1, 1, 2)
    return float(cv2.matchShapes(a, b, cv2.CONTOURS_MATCH_I1, 0.0))


def match_shape(vertices_px: np.ndarray, memory: Sequence[tuple[str, np.ndarray]],
                threshold: float) -> tuple[str | None, float | None]:
    """The known shape (key, distance) this polygon is, or (None, nearest distance) if new.

    Only shapes with the same number of vertices compete; the nearest wins below `threshold`.
    """
    n = len(vertices_px)
    scored = [(shape_distance(vertices_px, px), key) for key, px in memory if len(px) == n]
    if not scored:
        return None, None
    dist, key = min(scored)
    return (key, dist) if dist <= threshold else (None, dist)
