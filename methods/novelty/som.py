"""A Kohonen self-organising map from fingertip pixels to joint angles (section 2.1).

Written by hand in numpy (the orchestrator stays pure numpy and the paper's map is this small):
the batch SOM of Kohonen. Nodes on a rows x cols lattice hold a tip pixel and a joint vector;
each sample's best-matching node is found by pixel distance, and every node moves to the
lattice-neighbourhood-weighted mean of the samples, with the neighbourhood width shrinking
geometrically from half the lattice to `sigma_end` over the epochs.
"""

from __future__ import annotations

import numpy as np

from schemas.novelty import SomMap


def train_som(px: np.ndarray, q: np.ndarray, rows: int, cols: int, epochs: int,
              rng: np.random.Generator, sigma_end: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """Node pixels (rows*cols, 2) and joint vectors (rows*cols, 3) trained on samples (px, q).

    Epoch 0 is the initialisation: each node a random sample.
    """
    px = np.asarray(px, dtype=float)
    q = np.asarray(q, dtype=float)
    pick = rng.choice(len(px), size=rows * cols, replace=len(px) < rows * cols)
    w_px, w_q = px[pick].copy(), q[pick].copy()
    grid = np.stack(np.divmod(np.arange(rows * cols), cols), axis=1).astype(float)
    grid_d2 = ((grid[:, None, :] - grid[None, :, :]) ** 2).sum(-1)
    sigma0 = max(rows, cols) / 2.0
    for e in range(epochs):
        sigma = sigma0 * (sigma_end / sigma0) ** (e / max(epochs - 1, 1))
        bmu = np.argmin(((px[:, None, :] - w_px[None, :, :]) ** 2).sum(-1), axis=1)
        h = np.exp(-grid_d2[:, bmu] / (2 * sigma * sigma))
        norm = h.sum(axis=1, keepdims=True)
        w_px = h @ px / norm
        w_q = h @ q / norm
    return w_px, w_q


def node_spacing(w_px: np.ndarray, rows: int, cols: int) -> float:
    """The median pixel distance between lattice neighbours."""
    g = w_px.reshape(rows, cols, 2)
    d = np.concatenate([np.hypot(*(g[1:] - g[:-1]).reshape(-1, 2).T),
                        np.hypot(*(g[:, 1:] - g[:, :-1]).reshape(-1, 2).T)])
    return float(np.median(d))


def som_map(w_px: np.ndarray, w_q: np.ndarray, rows: int, cols: int,
            reach_factor: float = 1.5) -> SomMap:
    """The wire form; a point beyond `reach_factor` node spacings from every node is unreachable."""
    return SomMap(rows=rows, cols=cols, px=[tuple(map(float, p)) for p in w_px],
                  q=[tuple(map(float, v)) for v in w_q],
                  reach_px=reach_factor * node_spacing(w_px, rows, cols))


def nearest_px(som: SomMap, points_px: np.ndarray) -> np.ndarray:
    """Pixels from each point (N, 2) to its nearest node: the reachability test."""
    nodes = np.asarray(som.px, dtype=float)
    pts = np.atleast_2d(np.asarray(points_px, dtype=float))
    return np.sqrt(((pts[:, None, :] - nodes[None, :, :]) ** 2).sum(-1)).min(axis=1)
