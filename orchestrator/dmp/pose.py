"""The paper's 9-number pose (position, then the rotation's first two axes; section III)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from orchestrator.dmp.kulvicius import KulviciusDmp


def orthonormalise_frames(frames: np.ndarray) -> np.ndarray:
    """Re-orthonormalise reproduced poses (T, 9): x normalised, y made orthogonal to x.

    The DMPs reproduce each axis value independently, so the axes drift apart; the third axis
    is x cross y (Gram-Schmidt on the first two).
    """
    frames = np.array(frames, dtype=float, ndmin=2)
    x = frames[:, 3:6] / np.linalg.norm(frames[:, 3:6], axis=1, keepdims=True)
    y = frames[:, 6:9] - np.sum(frames[:, 6:9] * x, axis=1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    frames[:, 3:6], frames[:, 6:9] = x, y
    return frames


def goal_pose(start: np.ndarray, offset_m: np.ndarray, rpy_deg: np.ndarray) -> np.ndarray:
    """The pose `offset_m` from `start`'s position, turned by roll-pitch-yaw `rpy_deg` (about
    the hand frame's x, y, z) from `start`'s orientation."""
    rot = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    axes = rot @ np.column_stack([start[3:6], start[6:9]])
    return np.concatenate([start[:3] + offset_m, axes[:, 0], axes[:, 1]])


def pose_rollout(dmp: KulviciusDmp, start: np.ndarray, goal: np.ndarray, duration: float,
                 n_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reproduce a pose DMP: times, re-orthonormalised poses (n, 9) and the start response."""
    times, frames = dmp.rollout(start, goal, duration, n_samples=n_samples)
    return times, orthonormalise_frames(frames), dmp.start_response(n_samples, duration)


def pose_error(pose: np.ndarray, goal: np.ndarray) -> tuple[float, float]:
    """e_p (cm) and e_R (rad) of a 9-number pose against a goal pose (the papers' Table I/II
    errors): the positions' distance and the angle of the rotation between them."""
    (a, b) = orthonormalise_frames(np.vstack([pose, goal]))
    rot_a = np.column_stack([a[3:6], a[6:9], np.cross(a[3:6], a[6:9])])
    rot_b = np.column_stack([b[3:6], b[6:9], np.cross(b[3:6], b[6:9])])
    cos = (np.trace(rot_b.T @ rot_a) - 1.0) / 2.0
    return (float(np.linalg.norm(a[:3] - b[:3]) * 100.0),
            float(np.arccos(np.clip(cos, -1.0, 1.0))))
