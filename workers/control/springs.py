"""The Virtual Springs Framework of Solak & Jamone (2019): object frame, grasp forces, stiffness.

Fingertips are ordered index, ..., thumb: eq. (1) takes `p_1` as the index and `p_n` as the
thumb and merges the fingers between them into `p_m`.
"""

from __future__ import annotations

import numpy as np


def virtual_frame(tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1): object position p_o (mean of the tips) and orientation R_o = [r_x, r_y, r_z].

    r_x = (p_n - p_1)/|.|, r_z = ((p_m - p_1) x r_x)/|.|, r_y = r_z x r_x, where p_m is the mean
    of the fingers other than the index and the thumb. `tips` is (n, 3) with n >= 3.
    """
    p_o = tips.mean(axis=0)
    p_1, p_n = tips[0], tips[-1]
    p_m = tips[1:-1].mean(axis=0)
    r_x = (p_n - p_1) / np.linalg.norm(p_n - p_1)
    r_z = np.cross(p_m - p_1, r_x)
    r_z /= np.linalg.norm(r_z)
    r_y = np.cross(r_z, r_x)
    return p_o, np.column_stack([r_x, r_y, r_z])


def rest_lengths(tips: np.ndarray, p_o: np.ndarray, l_k: float = 0.9) -> np.ndarray:
    """Section III-A.2: rest lengths set at activation, L_i = l_k |p_o - p_i|."""
    return l_k * np.linalg.norm(p_o - tips, axis=1)


def spring_forces(tips: np.ndarray, p_o: np.ndarray, stiffness: np.ndarray,
                  rest: np.ndarray) -> np.ndarray:
    """Eq. (2): f_gi = K_gi (|dp_i| - L_i) dp_i/|dp_i| with dp_i = p_o - p_i; shape (n, 3)."""
    dp = p_o - tips
    dist = np.linalg.norm(dp, axis=1)
    return (stiffness * (dist - rest) / dist)[:, None] * dp


def grasp_torques(jacobians: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Eq. (3): u_g = sum_i J_i^T f_gi, with `jacobians` (n, 3, nv) and `forces` (n, 3)."""
    return np.einsum("ijk,ij->k", jacobians, forces)


def balanced_force_targets(tips: np.ndarray, p_o: np.ndarray, reference_stiffness: float,
                           l_k: float = 0.9) -> np.ndarray:
    """Per-finger force setpoints (N) that the grasp's own force balance can meet.

    Each is the squeezing part of the finger's eq. (2) force at activation with one common
    stiffness: K (1 - l_k) |dp_i . a|, with a the opposition axis (thumb to the other tips'
    mean). As p_o is the tips' mean, these parts cancel along a, so the thumb's target is the
    sum of the fingers' and all can be met at once (one common target cannot; docs/facts.md).
    """
    axis = tips[:-1].mean(axis=0) - tips[-1]
    axis /= np.linalg.norm(axis)
    return reference_stiffness * (1.0 - l_k) * np.abs((p_o - tips) @ axis)


class AdaptiveStiffness:
    """Section III-A.3: one P controller per spring on its fingertip's force magnitude.

    K_i += K_k (t_mean / t_i) (t_i - |F_i|), clamped to [0, k_max]. `gain` is K_k in (N/m) per
    N per nominal control period (0 is static stiffness): the authors' law stepped at every
    1 kHz force reading, so a period that runs long or short moves K in proportion to the
    readings it spanned. Each finger's gain is scaled by t_mean / t_i so that
    forces off their setpoints by the same fraction move every stiffness alike: the springs stay
    balanced. With one gain for all, the thumb (three times the fingers' force) softens three
    times faster than the fingers, they push it away, and the object is lost.
    """

    def __init__(self, initial: np.ndarray, targets: np.ndarray, gain: float,
                 k_max: float) -> None:
        self.stiffness = np.array(initial, dtype=float)
        self.targets = np.asarray(targets, dtype=float)
        self.gain = gain
        self.k_max = k_max
        self._gains = gain * self.targets.mean() / self.targets

    def update(self, force_magnitudes: np.ndarray, ramp: float = 1.0,
               periods: float = 1.0) -> np.ndarray:
        """One stiffness update from the measured force magnitudes; returns the new K.

        `ramp` (0-1) scales the setpoints while the springs are being activated, so that the
        force the rest-length ramp has not built yet is not mistaken for a lost contact.
        `periods` is the time since the last update in nominal control periods.
        """
        if self.gain:
            self.stiffness += periods * self._gains * (ramp * self.targets - force_magnitudes)
            np.clip(self.stiffness, 0.0, self.k_max, out=self.stiffness)
        return self.stiffness
