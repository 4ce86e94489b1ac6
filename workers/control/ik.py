"""Damped-least-squares inverse kinematics for fingertip position targets (MuJoCo Jacobians).

All fingers are solved at once, batched over fingers; a path is solved on a few waypoints, each
warm-started from the previous one, and interpolated (docs/facts.md: per-waypoint IK dominated).
"""

from __future__ import annotations

import mujoco
import numpy as np


class TipIk:
    """DLS IK for the tip sites of several fingers of `ndof` joints each, on a scratch MjData.

    Each step solves dq = J^T (J J^T + lambda^2 I)^-1 e per finger and adds a null-space pull
    toward a nominal posture (without it the fingers settle in a hook at a joint limit).
    """

    def __init__(self, model: mujoco.MjModel, tip_sites: np.ndarray, qpos_adr: np.ndarray,
                 dof_adr: np.ndarray, damping: float = 0.01, null_gain: float = 0.1) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.sites = np.asarray(tip_sites)
        self.qpos_adr = np.asarray(qpos_adr)
        self.dof_adr = np.asarray(dof_adr).reshape(len(self.sites), -1)
        jnt = [int(np.nonzero(model.jnt_qposadr == a)[0][0]) for a in self.qpos_adr]
        self.lo, self.hi = model.jnt_range[jnt, 0], model.jnt_range[jnt, 1]
        self.damping = damping
        self.null_gain = null_gain
        self._jac = np.zeros((3, model.nv))

    def tips_and_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip positions (n, 3) and per-finger Jacobians (n, 3, ndof) at joint angles `q`."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        n, ndof = self.dof_adr.shape
        jac = np.empty((n, 3, ndof))
        for i, site in enumerate(self.sites):
            mujoco.mj_jacSite(self.model, self.data, self._jac, None, int(site))
            jac[i] = self._jac[:, self.dof_adr[i]]
        return self.data.site_xpos[self.sites].copy(), jac

    def solve(self, targets: np.ndarray, q0: np.ndarray, q_nominal: np.ndarray,
              iterations: int = 30, tol: float = 1e-5) -> np.ndarray:
        """Joint angles (flat, finger-major) that put every tip at `targets` (n, 3)."""
        q = np.array(q0, dtype=float)
        n, ndof = self.dof_adr.shape
        eye3, eyed = np.eye(3), np.eye(ndof)
        for _ in range(iterations):
            tips, jac = self.tips_and_jacobians(q)
            err = targets - tips
            if np.abs(err).max() < tol:
                break
            jt = jac.transpose(0, 2, 1)
            inv = np.linalg.inv(jac @ jt + self.damping**2 * eye3)
            pinv = jt @ inv
            dq = np.einsum("fij,fj->fi", pinv, err)
            null = eyed - pinv @ jac
            pull = self.null_gain * (q_nominal - q).reshape(n, ndof)
            dq += np.einsum("fij,fj->fi", null, pull)
            q = np.clip(q + dq.ravel(), self.lo, self.hi)
        return q

    def solve_path(self, targets: np.ndarray, q0: np.ndarray, q_nominal: np.ndarray,
                   iterations: int = 8) -> np.ndarray:
        """Joint angles (W, n*ndof) along a path of tip targets (W, n, 3), warm-started."""
        out = np.empty((len(targets), len(q0)))
        q = np.asarray(q0, dtype=float)
        for w, target in enumerate(targets):
            q = self.solve(target, q, q_nominal, iterations=iterations)
            out[w] = q
        return out
