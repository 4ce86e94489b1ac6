"""Moving the fingertip to an image point through a Kohonen map (section 2.1).

The best-matching node alone is only as good as the node spacing (docs/facts.md: 10 px on a 20x20
map); here the joint angles come from a local linear map fitted over the best node's 3x3
lattice patch, weighted by pixel distance, so the answer interpolates between nodes; it is
kept within the patch's joint range, so a folded patch cannot extrapolate wildly.
"""

from __future__ import annotations

import numpy as np

from schemas.novelty import SomMap


class SomReach:
    """A map's nodes as arrays, answering pixel -> joint angles."""

    def __init__(self, som: SomMap) -> None:
        self.rows, self.cols = som.rows, som.cols
        self.px = np.asarray(som.px, dtype=float)
        self.q = np.asarray(som.q, dtype=float)
        self.reach_px = som.reach_px

    def distance(self, target_px: np.ndarray) -> float:
        """Pixels from the target to the nearest node (beyond `reach_px`: out of reach)."""
        return float(np.min(np.hypot(*(self.px - target_px).T)))

    def reachable(self, target_px: np.ndarray) -> bool:
        """Whether the target lies within the map's workspace."""
        return self.distance(target_px) <= self.reach_px

    def joints(self, target_px: np.ndarray) -> np.ndarray:
        """Joint angles that put the tip LED at `target_px` (local affine fit around the BMU)."""
        t = np.asarray(target_px, dtype=float)
        d = np.hypot(*(self.px - t).T)
        bmu = int(np.argmin(d))
        r, c = divmod(bmu, self.cols)
        rr = np.arange(max(r - 1, 0), min(r + 2, self.rows))
        cc = np.arange(max(c - 1, 0), min(c + 2, self.cols))
        idx = (rr[:, None] * self.cols + cc[None, :]).ravel()
        spacing = max(float(np.median(d[idx])), 1.0)
        w = np.exp(-0.5 * (d[idx] / spacing) ** 2)
        a = np.column_stack([self.px[idx] - t, np.ones(len(idx))]) * w[:, None]
        coef, _, rank, _ = np.linalg.lstsq(a, self.q[idx] * w[:, None], rcond=None)
        if rank < 3:
            return self.q[bmu].copy()
        patch = self.q[idx]
        return np.clip(coef[2], patch.min(axis=0) - 0.05, patch.max(axis=0) + 0.05)
