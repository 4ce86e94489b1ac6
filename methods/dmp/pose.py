"""The paper's 9-number pose (position, then the rotation's first two axes; section III): its
one encoding, Gram-Schmidt and errors, for the DMP learners, the store's rollout, the DMP
worker and the recorder."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from methods.dmp.kulvicius import KulviciusDmp


def encode_frame(p: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """The 9-number pose of section III: position, then the rotation's x and y axes."""
    return np.concatenate([p, rot[:, 0], rot[:, 1]])


def orthonormalise_frames(frames: np.ndarray) -> np.ndarray:
    """Re-orthonormalise 9-number poses (T, 9): x normalised, y made orthogonal to x.

    The DMPs reproduce each axis value independently, so the axes drift apart; the third axis
    is x cross y (Gram-Schmidt on the first two).
    """
    frames = np.array(frames, dtype=float, ndmin=2)
    x = frames[:, 3:6] / np.linalg.norm(frames[:, 3:6], axis=1, keepdims=True)
    y = frames[:, 6:9] - np.sum(frames[:, 6:9] * x, axis=1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    frames[:, 3:6], frames[:, 6:9] = x, y
    return frames


def decode_frames(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (T, 3) and rotations (T, 3, 3) of 9-number poses, re-orthonormalised
    (`orthonormalise_frames`; z = x cross y)."""
    frames = orthonormalise_frames(frames)
    x, y = frames[:, 3:6], frames[:, 6:9]
    return frames[:, :3], np.stack([x, y, np.cross(x, y)], axis=2)


def rotation_error(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """The angle (rad) of the rotation between two rotation matrices."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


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
    (p_a, p_b), (r_a, r_b) = decode_frames(np.vstack([pose, goal]))
    return float(np.linalg.norm(p_a - p_b) * 100.0), rotation_error(r_a, r_b)
