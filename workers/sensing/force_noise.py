"""A noise model for 3-axis fingertip force sensors (simulated contact forces are noise-free)."""

from __future__ import annotations

import numpy as np


class ForceSensorNoise:
    """Each reading = true force + a per-trial bias + white noise, all per axis (N).

    OptoForce-like sensors drift between mountings (the bias) and read with sample noise; the
    generator is seeded by the trial so a trial is reproducible.
    """

    def __init__(self, sigma_n: float, bias_n: float, rng: np.random.Generator,
                 shape: tuple[int, int] = (4, 3)) -> None:
        self.sigma = sigma_n
        self.rng = rng
        self.bias = rng.normal(0.0, bias_n, shape) if bias_n > 0 else np.zeros(shape)

    def read(self, true_forces: np.ndarray) -> np.ndarray:
        """A noisy reading of `true_forces` (same shape as the bias)."""
        noise = self.rng.normal(0.0, self.sigma, true_forces.shape) if self.sigma > 0 else 0.0
        return true_forces + self.bias + noise
