"""A low-dimensional correction of a DMP's reproduction, the search space of dmp_refine.

DMPBBO's idea: rather than refit a DMP, search a few numbers on the hand itself. A search
vector x holds, each in the search units of a `DmpCorrectionSpec`:

- a goal shift along the hand frame's x, y, z (mm), and a goal turn (roll, pitch, yaw about
  the hand frame's axes, deg), applied to the planned goal as `goal_pose` applies a new goal;
- for each position dimension, the weights of k bumps over its kernels (mm). Bump j is a
  Gaussian over the kernel centres peaking at phase j BUMP_SPAN / (k + 1); adding
  alpha_z beta_z times a bump of height w (m) to the offsets b_i of eq. (5) moves the
  equilibrium of eq. (4), y = y_g + x(s) f(s) / (alpha_z beta_z), near that phase by w. The
  point attractor smooths and delays it (the path moves by 0.5-0.8 w, about 0.1 of the phase
  later), and the bumps end early enough that under 0.07 w of it is left at the goal: they
  reshape the path, the goal shift moves its end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from methods.dmp.kulvicius import ALPHA_Z, BETA_Z, KulviciusDmp
from methods.dmp.pose import goal_pose
from schemas.dmp import DmpCorrectionSpec

POSITION_DIMS = 3
"""The pose's first three numbers are its position: bumps are added to those DMPs only (the
six rotation-axis DMPs are not independent; the goal turn corrects the orientation)."""

BUMP_SPAN = 0.6
"""The bumps peak evenly over (0, BUMP_SPAN) of the phase: later ones would still be moving the
path when it reaches the goal (the attractor lags the forcing term)."""


@dataclass(frozen=True)
class Correction:
    """A search vector in physical units: goal shift (m), goal turn (deg), bump weights (m)."""

    goal_offset_m: np.ndarray
    goal_rotation_deg: np.ndarray
    weights_m: np.ndarray
    """(3, k): bump j's weight for x, y and z."""


def correction_size(spec: DmpCorrectionSpec) -> int:
    """How many numbers the search vector holds."""
    return (3 * (spec.goal_position_mm > 0) + 3 * (spec.goal_rotation_deg > 0)
            + POSITION_DIMS * spec.kernel_weights)


def decode(x: np.ndarray, spec: DmpCorrectionSpec) -> Correction:
    """The correction a search vector (of `correction_size` numbers) describes."""
    x = np.asarray(x, dtype=float)
    if x.shape != (correction_size(spec),):
        raise ValueError(f"a correction has {correction_size(spec)} numbers, not {x.shape}")
    at = 0
    offset, turn = np.zeros(3), np.zeros(3)
    if spec.goal_position_mm > 0:
        offset, at = x[at:at + 3] * spec.goal_position_mm / 1000.0, at + 3
    if spec.goal_rotation_deg > 0:
        turn, at = x[at:at + 3] * spec.goal_rotation_deg, at + 3
    weights = x[at:].reshape(POSITION_DIMS, spec.kernel_weights) * spec.weight_mm / 1000.0
    return Correction(goal_offset_m=offset, goal_rotation_deg=turn, weights_m=weights)


def bumps(n_basis: int, k: int) -> np.ndarray:
    """(k, n_basis): k Gaussian bumps of height 1 over the kernel centres of eq. (8), evenly
    spread over (0, BUMP_SPAN) of the phase, each as wide as half their spacing."""
    centres = np.linspace(0.0, 1.0, n_basis)
    peaks = BUMP_SPAN * np.arange(1, k + 1) / (k + 1)
    width = BUMP_SPAN / (k + 1) / 2.0
    return np.exp(-((centres[None, :] - peaks[:, None]) ** 2) / (2.0 * width**2))


def corrected(dmp: KulviciusDmp, goal: np.ndarray,
              correction: Correction) -> tuple[KulviciusDmp, np.ndarray]:
    """The DMP with the bumps added to its position offsets, and the goal shifted and turned."""
    offsets = dmp.offsets.copy()
    k = correction.weights_m.shape[1]
    if k:
        offsets[:POSITION_DIMS] += (ALPHA_Z * BETA_Z) * correction.weights_m @ bumps(
            dmp.n_basis, k)
    goal = np.asarray(goal, dtype=float)
    new_goal = goal_pose(goal, correction.goal_offset_m, correction.goal_rotation_deg)
    return (KulviciusDmp(slopes=dmp.slopes.copy(), offsets=offsets, y0=dmp.y0.copy(),
                         goal=new_goal, tau=dmp.tau), new_goal)
