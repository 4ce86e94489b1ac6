"""The modified evolution strategy of Fuentes & Nelson, section 2.2 (mutation + extrapolation).

The parent is the tuple u = <x, sigma, lambda, z>. Each generation asks for three commands, run
together: the parent x itself (re-executed, so a lucky over-valued parent is measured again
under noise), the mutant x_m = x + r(0, sigma) and the extrapolant x_e = x + lambda z/|z|.
The best of the three becomes the next parent; sigma and lambda follow the 1/5 success rule
with success rates over a fixed window of past generations (footnote 2), kept within
STEP_BOUNDS; z, the running
estimate of the descent direction, is updated with memory alpha whenever the parent moves.

`schedule` says when the rule acts: "every_generation" (section 2.2's equations read literally,
sigma^{i+1} from every generation's windowed rate) or "every_window" (once per `window`
generations on that window's rate, as Rechenberg and Schwefel apply it, so one noisy run of
failures cannot shrink a step by c_d^window in a row).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from methods.es.optim.base import ParentES, as_loss, bounded_step, rng_from_state, rng_state

SUCCESS_RATE = 0.2
"""Rechenberg's 1/5: grow a step length when more than this fraction of tries succeeded."""

SCHEDULES = ("every_generation", "every_window")
"""When the 1/5 rule changes sigma and lambda (the module docstring says how)."""


def _length(v: np.ndarray) -> float:
    """|v|: what `np.linalg.norm` computes for a vector (the root of v . v), bit for bit,
    without its dispatch (on 6 values, most of `tell`'s time)."""
    return math.sqrt(v @ v)


class ModifiedES(ParentES):
    """Section 2.2's (1+2)-ES with parent re-execution; minimises the loss ``-f`` (eq. 1).

    Stops once the re-executed parent's loss reaches ``target`` (its command has then been
    measured good twice: when it was selected and when it was re-executed) or after
    ``max_generations`` generations. If the parent's re-execution failed (``inf``), its last
    measured loss stands in, so a failure does not hand the selection to any finite candidate.
    """

    method = "modified_es"

    def __init__(self, x0: Sequence[float], sigma0: float, lambda0: float, *, c_d: float = 1.2,
                 alpha: float = 0.5, window: int = 10, target: float | None = None,
                 max_generations: int = 80, z0: Sequence[float] | None = None,
                 rng: np.random.Generator | int = 0,
                 schedule: str = "every_generation") -> None:
        if sigma0 <= 0 or lambda0 <= 0 or c_d <= 1 or not 0 < alpha < 1 or window < 1:
            raise ValueError("need sigma0 > 0, lambda0 > 0, c_d > 1, 0 < alpha < 1, window >= 1")
        if schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, not {schedule!r}")
        self.schedule = schedule
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.x = np.array(x0, dtype=float)
        self.sigma = float(sigma0)
        self.lam = float(lambda0)
        # "In the absence of prior information, these values can be initialized randomly."
        self.z = (np.array(z0, dtype=float) if z0 is not None
                  else self._rng.standard_normal(self.x.size))
        if self.z.shape != self.x.shape or not _length(self.z) > 0:
            raise ValueError("z0 must be a non-zero vector of x0's length")
        self.c_d = float(c_d)
        self.alpha = float(alpha)
        self.window = int(window)
        self.target = target
        self.max_generations = int(max_generations)
        self.parent_loss = float("inf")
        self.mutation_successes: list[bool] = []
        self.extrapolation_successes: list[bool] = []
        self._generation = 0
        self._stop: dict[str, float] = {}

    @property
    def best_loss(self) -> float:
        """The parent's loss as last measured (``inf`` before the first generation)."""
        return self.parent_loss

    def ask(self) -> list[np.ndarray]:
        """[x^i, x_m^i = x^i + r(0, sigma^i), x_e^i = x^i + lambda^i z^i/|z^i|] (section 2.2)."""
        x_m = self.x + self._rng.normal(0.0, self.sigma, self.x.size)
        x_e = self.x + self.lam * self.z / _length(self.z)
        return [self.x.copy(), x_m, x_e]

    def tell(self, xs: list[np.ndarray], losses: list[float]) -> None:
        """Select the best of parent, mutant, extrapolant; adapt sigma, lambda, z (section 2.2)."""
        if len(xs) != 3 or len(losses) != 3:
            raise ValueError("tell needs the parent, mutant and extrapolant that ask returned")
        values = [as_loss(v) for v in losses]
        if np.isinf(values[0]):  # the re-execution failed: keep the parent's last measurement
            values[0] = self.parent_loss
        self._generation += 1
        self.parent_loss = values[0]
        if self.target is not None and values[0] <= self.target:
            self._stop = {"target": values[0]}
            return
        self._record(self.mutation_successes, values[1] < values[0])
        self._record(self.extrapolation_successes, values[2] < values[0])
        best = min(range(3), key=values.__getitem__)  # ties keep the parent (index 0)
        x_next = np.asarray(xs[best], dtype=float)
        step = x_next - self.x
        if _length(step) > 0:  # x^{i+1} != x^i: fold the move into z
            z_next = (self.alpha * self.z / _length(self.z)
                      + (1 - self.alpha) * step / _length(step))
            if _length(z_next) > 0:
                self.z = z_next
        self.x = x_next.copy()
        self.parent_loss = values[best]
        if self.schedule == "every_generation" or self._generation % self.window == 0:
            self.sigma = self._one_fifth(self.sigma, self.mutation_successes)
            self.lam = self._one_fifth(self.lam, self.extrapolation_successes)
        if self._generation >= self.max_generations:
            self._stop = {"max_generations": float(self._generation)}



    def _record(self, history: list[bool], success: bool) -> None:
        history.append(bool(success))
        del history[:-self.window]

    def _one_fifth(self, step: float, history: list[bool]) -> float:
        """step * c_d if the windowed success rate p exceeds 1/5, else step / c_d (within
        STEP_BOUNDS)."""
        rate = sum(history) / len(history)
        return bounded_step(step * self.c_d if rate > SUCCESS_RATE else step / self.c_d)

    def state(self) -> dict[str, Any]:
        """Parent tuple, success windows, counters and RNG, as JSON."""
        return {
            "method": self.method,
            "x": self.x.tolist(), "sigma": self.sigma, "lambda": self.lam, "z": self.z.tolist(),
            "c_d": self.c_d, "alpha": self.alpha, "window": self.window,
            "schedule": self.schedule, "target": self.target,
            "max_generations": self.max_generations, "generation": self._generation,
            "parent_loss": None if np.isinf(self.parent_loss) else self.parent_loss,
            "mutation_successes": list(self.mutation_successes),
            "extrapolation_successes": list(self.extrapolation_successes),
            "stop": dict(self._stop), "rng": rng_state(self._rng),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> ModifiedES:
        """The optimiser `state()` described; it continues as if never interrupted."""
        es = cls(state["x"], state["sigma"], state["lambda"], c_d=state["c_d"],
                 alpha=state["alpha"], window=state["window"], target=state["target"],
                 max_generations=state["max_generations"], z0=state["z"],
                 rng=rng_from_state(state["rng"]),
                 schedule=state.get("schedule", "every_generation"))
        es._generation = state["generation"]
        es.parent_loss = (float("inf") if state["parent_loss"] is None
                          else float(state["parent_loss"]))
        es.mutation_successes = list(state["mutation_successes"])
        es.extrapolation_successes = list(state["extrapolation_successes"])
        es._stop = dict(state["stop"])
        return es
