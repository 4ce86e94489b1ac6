"""Kulvicius et al. (2012) dynamic movement primitives, as Solak & Jamone (2019) use them.

One DMP per dimension, all sharing the phase, the gating and the kernels (eqs. 4-8), with the
delayed goal system of DMPBBO's ``KULVICIUS_2012_JOINING`` the paper ran (docs/facts.md). In the
spring-damper form with mass 1 and duration ``tau`` (s), for each dimension

.. math::

    \\tau \\dot y_g = \\alpha_g (g - y_g), \\quad y_g(0) = y_0

    \\tau^2 \\ddot y = \\alpha_z (\\beta_z (y_g - y) - \\tau \\dot y) + x(s) f(s)     (4)

    f(s) = \\frac{\\sum_i \\psi_i(s) (a_i s + b_i)}{\\sum_i \\psi_i(s)}, \\quad s = t/\\tau  (5)

    x(s) = 1 / (1 + \\exp(r (s - c)))                                                (7)

    \\psi_i(s) = \\exp(-(s - c_i)^2 / (2 \\sigma^2))                                   (8)

Eq. (7) is the closed form of the paper's sigmoidal phase: its ``alpha_x/dt`` is ``r/tau`` here
and the inflection ``tau T`` is ``c tau``. The paper's runs used a rate for which the gating
was 1 (docs/facts.md); here ``r`` defaults to the rate at which x falls to 1% at s = 1, so the
gating really hands the motion to the point attractor. The local linear models ``a_i s + b_i``
are fitted by locally weighted regression (DMPBBO's LWR). The forcing term is not scaled by
``g - y0`` (Kulvicius' choice, which keeps the demonstrated shape in absolute units).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

ALPHA_Z = 20.0
BETA_Z = ALPHA_Z / 4.0
ALPHA_G = 15.0
GATE_CENTRE = 0.9
GATE_RATE = float(np.log(99.0) / (1.0 - GATE_CENTRE))
"""The gating x(s) of eq. (7) falls to 0.01 at s = 1."""
KERNEL_OVERLAP = 0.56
"""Neighbouring kernels of eq. (8) intersect at this height (DMPBBO's default)."""


def gating(s: np.ndarray, rate: float = GATE_RATE, centre: float = GATE_CENTRE) -> np.ndarray:
    """Eq. (7): the sigmoidal phase x(s), 1 at the start and about 0 at the end."""
    return 1.0 / (1.0 + np.exp(rate * (np.asarray(s) - centre)))


def kernels(s: np.ndarray, n_basis: int) -> np.ndarray:
    """Eq. (8): Gaussian kernels psi_i(s) on centres evenly spread over [0, 1]; (len(s), N)."""
    centres = np.linspace(0.0, 1.0, n_basis)
    width = (centres[1] - centres[0]) if n_basis > 1 else 1.0
    sigma2 = (width / 2.0) ** 2 / (-2.0 * np.log(KERNEL_OVERLAP))
    return np.exp(-((np.asarray(s)[:, None] - centres[None, :]) ** 2) / (2.0 * sigma2))


@dataclass
class KulviciusDmp:
    """A fitted multi-dimensional DMP: local linear models ``slopes``/``offsets`` (D, N).

    ``y0``, ``goal`` and ``tau`` are those of the demonstration; `rollout` takes new ones.
    """

    slopes: np.ndarray
    offsets: np.ndarray
    y0: np.ndarray
    goal: np.ndarray
    tau: float

    @property
    def n_basis(self) -> int:
        """Kernels per dimension (eq. 8)."""
        return self.slopes.shape[1]

    @classmethod
    def fit(cls, times: np.ndarray, demo: np.ndarray, n_basis: int = 12,
            ridge: float = 1e-9) -> KulviciusDmp:
        """Learn from one demonstration by locally weighted regression.

        The target of eq. (4) is F = tau^2 y'' - alpha_z (beta_z (y_g - y) - tau y'), and each
        kernel's line minimises sum_t psi_i(s_t) (F_t - x(s_t)(a_i s_t + b_i))^2, which fits
        the gated forcing term without dividing by a gating that vanishes at the end.

        Parameters
        ----------
        times : array, shape (T,)
            Sample times (s), increasing; tau is their span.
        demo : array, shape (T, D) or (T,)
            The demonstrated positions, one DMP per column.
        n_basis : int
            Kernels per dimension (eq. 8).
        ridge : float
            Regularisation of each kernel's 2x2 normal equations.

        Returns
        -------
        KulviciusDmp
            With y0 and goal the demonstration's first and last samples.
        """
        times = np.asarray(times, dtype=float)
        demo = np.atleast_2d(np.asarray(demo, dtype=float).T).T
        tau = float(times[-1] - times[0])
        t = times - times[0]
        yd = np.gradient(demo, t, axis=0, edge_order=2)
        ydd = np.gradient(yd, t, axis=0, edge_order=2)
        y0, goal = demo[0], demo[-1]
        yg = goal + (y0 - goal) * np.exp(-ALPHA_G * t / tau)[:, None]
        target = tau**2 * ydd - ALPHA_Z * (BETA_Z * (yg - demo) - tau * yd)
        s = t / tau
        v = gating(s)
        psi = kernels(s, n_basis)
        # Weighted least squares per kernel on the design [v s, v]: 2x2 normal equations.
        x1, x2 = v * s, v
        a11 = psi.T @ (x1 * x1) + ridge
        a12 = psi.T @ (x1 * x2)
        a22 = psi.T @ (x2 * x2) + ridge
        r1 = psi.T @ (x1[:, None] * target)
        r2 = psi.T @ (x2[:, None] * target)
        det = a11 * a22 - a12**2
        slopes = ((a22[:, None] * r1 - a12[:, None] * r2) / det[:, None]).T
        offsets = ((a11[:, None] * r2 - a12[:, None] * r1) / det[:, None]).T
        return cls(slopes=slopes, offsets=offsets, y0=y0.copy(), goal=goal.copy(), tau=tau)

    def forcing(self, s: np.ndarray) -> np.ndarray:
        """The gated forcing term x(s) f(s) of eqs. (5) and (7); shape (len(s), D)."""
        s = np.asarray(s, dtype=float)
        psi = kernels(s, self.n_basis)
        lines = s[:, None, None] * self.slopes.T[None] + self.offsets.T[None]
        f = np.einsum("tn,tnd->td", psi, lines) / psi.sum(axis=1, keepdims=True)
        return gating(s)[:, None] * f

    def rollout(self, y0: np.ndarray | None = None, goal: np.ndarray | None = None,
                tau: float | None = None, n_samples: int = 301,
                substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Integrate eq. (4) from a start to a goal over a duration.

        The point attractor is linear and the forcing term depends on time only, so each step
        is the exact zero-order-hold update of (y, y') under the input at the step's middle.

        Parameters
        ----------
        y0, goal : array, shape (D,), optional
            New start and goal; None keeps the demonstration's.
        tau : float, optional
            New duration (s); None keeps the demonstration's.
        n_samples : int
            Output samples, evenly spaced over [0, tau].
        substeps : int
            Integration steps per output sample.

        Returns
        -------
        times : array, shape (n_samples,)
        positions : array, shape (n_samples, D)
        """
        y0 = self.y0 if y0 is None else np.asarray(y0, dtype=float)
        goal = self.goal if goal is None else np.asarray(goal, dtype=float)
        tau = self.tau if tau is None else float(tau)
        n = (n_samples - 1) * substeps
        h = tau / n
        k, d = ALPHA_Z * BETA_Z, ALPHA_Z
        a = np.array([[0.0, 1.0], [-k / tau**2, -d / tau]])
        big = expm(np.block([[a, np.array([[0.0], [1.0]])], [np.zeros((1, 3))]]) * h)
        phi, gamma = big[:2, :2], big[:2, 2]
        s_mid = (np.arange(n) + 0.5) / n
        yg_mid = goal + (y0 - goal) * np.exp(-ALPHA_G * s_mid)[:, None]
        u = (k * yg_mid + self.forcing(s_mid)) / tau**2
        state = np.vstack([y0, np.zeros_like(y0)])
        out = np.empty((n_samples, len(y0)))
        out[0] = y0
        for i in range(n):
            state = phi @ state + gamma[:, None] * u[i]
            if (i + 1) % substeps == 0:
                out[(i + 1) // substeps] = state[0]
        return np.linspace(0.0, tau, n_samples), out

    def start_response(self, n_samples: int = 301, tau: float | None = None) -> np.ndarray:
        """How the rollout moves per unit change of y0 (the same for every dimension).

        The system is affine in y0, so a rollout from y0' is rollout(y0) + A(t)(y0' - y0):
        a worker that observes the real start can re-anchor a rollout without the DMP.
        """
        zero = KulviciusDmp(np.zeros((1, self.n_basis)), np.zeros((1, self.n_basis)),
                            np.zeros(1), np.zeros(1), self.tau)
        return zero.rollout(np.ones(1), np.zeros(1), tau, n_samples=n_samples)[1][:, 0]
