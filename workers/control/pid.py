"""Joint-space PID: the manipulation signal u_m of Solak & Jamone (section III)."""

from __future__ import annotations

import numpy as np


class JointPid:
    """PID on joint angles with the derivative on the measured velocity and a clamped integral.

    The clamp matters: an unclamped integral winds up against the springs' torques and fights
    the grasp (docs/facts.md).
    """

    def __init__(self, kp: np.ndarray, ki: np.ndarray, kd: np.ndarray,
                 integral_limit: np.ndarray) -> None:
        self.kp, self.ki, self.kd = np.asarray(kp), np.asarray(ki), np.asarray(kd)
        self.limit = np.asarray(integral_limit)
        self.integral = np.zeros_like(self.kp, dtype=float)

    def __call__(self, q: np.ndarray, qd: np.ndarray, q_ref: np.ndarray, dt: float) -> np.ndarray:
        """Torques u_m for reference `q_ref` given the measured angles and velocities."""
        err = q_ref - q
        self.integral = np.clip(self.integral + err * dt, -self.limit, self.limit)
        return self.kp * err + self.ki * self.integral - self.kd * qd
