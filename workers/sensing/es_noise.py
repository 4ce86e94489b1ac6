"""Perception of an ES trial (section 2: p = [x, y, z, azimuth, elevation, roll, p_1..p_n])
and the sensor noise of the paper's rig (section 3: a Flock of Birds tracker, Interlink FSRs).

Default noise (NoiseSpec), with reasons:
- pose 0.5 mm and 0.5 deg per axis (Gaussian, independent per trial): Ascension's Flock of Birds
  is specified at 1.8 mm / 0.5 deg RMS static *accuracy* but 0.5 mm / 0.1 deg *resolution*; a
  fixed accuracy bias cancels in a pose relative to the grasp, so what varies between trials is
  nearer the resolution for position and the accuracy for orientation.
- tactile 0.05 N Gaussian plus hysteresis 0.1: Interlink's FSR guide gives a force
  repeatability of a few percent of the reading and a hysteresis of about +10 % between rising
  and falling load; with fingertip forces of 1.5-4.5 N a few percent is 0.05-0.2 N. The peak
  is the trial's own (its start is the grasp force): the paper waited between moves for the
  FSRs to recover, which restoring the grasp state for every trial stands for.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from schemas.es import NoiseSpec


def pose_change(pos0: np.ndarray, quat0: np.ndarray, pos: np.ndarray,
                quat: np.ndarray) -> np.ndarray:
    """Object pose relative to the grasp, in the hand frame: [dx, dy, dz] (mm) and the
    azimuth, elevation, roll (deg) of R R0^T as Z-Y'-X'' Euler angles (the tracker's convention)."""
    r0 = Rotation.from_quat(quat0, scalar_first=True)
    r = Rotation.from_quat(quat, scalar_first=True)
    angles = (r * r0.inv()).as_euler("ZYX", degrees=True)
    return np.concatenate([(np.asarray(pos) - pos0) * 1000.0, angles])


def fsr_reading(force: np.ndarray, peak: np.ndarray, hysteresis: float) -> np.ndarray:
    """An FSR's noise-free reading: on unloading it lags, reporting `f + h (peak - f)`."""
    return force + hysteresis * (np.maximum(peak, force) - force)


def perceive(true_pose: np.ndarray, force: np.ndarray, peak: np.ndarray, noise: NoiseSpec,
             rng: np.random.Generator) -> np.ndarray:
    """The noisy perception: tracker noise on the pose, FSR hysteresis and noise on the forces
    (an FSR never reads below zero)."""
    pose = true_pose + rng.normal(0.0, 1.0, 6) * np.repeat([noise.pose_mm, noise.pose_deg], 3)
    tactile = fsr_reading(force, peak, noise.hysteresis)
    tactile = np.maximum(tactile + rng.normal(0.0, noise.force_n, force.shape), 0.0)
    return np.concatenate([pose, tactile])
