"""A plain (1+1)-ES with Rechenberg's 1/5 rule: the baseline section 2.1 describes.

Unlike the modified ES the parent is evaluated once and its value kept, so under noise a lucky,
over-valued parent tends to stay (Arnold & Beyer 2002); this is the peer that shows why the
paper re-executes the parent.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from methods.es.optim.base import ParentES, as_loss, bounded_step, rng_from_state, rng_state
from methods.es.optim.modified_es import SUCCESS_RATE


class OnePlusOneES(ParentES):
    """(1+1)-ES: mutate x' = x + r(0, sigma), keep the better; sigma by the windowed 1/5 rule.

    The first generation evaluates the start x0 together with the first mutant (two
    candidates); every later one asks for one mutant only.
    """

    method = "one_plus_one"

    def __init__(self, x0: Sequence[float], sigma0: float, *, c_d: float = 1.2, window: int = 10,
                 target: float | None = None, max_generations: int = 80,
                 rng: np.random.Generator | int = 0) -> None:
        if sigma0 <= 0 or c_d <= 1 or window < 1:
            raise ValueError("need sigma0 > 0, c_d > 1, window >= 1")
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.x = np.array(x0, dtype=float)
        self.sigma = float(sigma0)
        self.c_d = float(c_d)
        self.window = int(window)
        self.target = target
        self.max_generations = int(max_generations)
        self.parent_loss: float | None = None
        self.successes: list[bool] = []
        self._generation = 0
        self._stop: dict[str, float] = {}

    @property
    def best_loss(self) -> float:
        """The parent's loss as measured when it was selected (never re-measured)."""
        return float("inf") if self.parent_loss is None else self.parent_loss

    def ask(self) -> list[np.ndarray]:
        """[x + r(0, sigma)], preceded by x itself in the first generation."""
        mutant = self.x + self._rng.normal(0.0, self.sigma, self.x.size)
        return [mutant] if self.parent_loss is not None else [self.x.copy(), mutant]

    def tell(self, xs: list[np.ndarray], losses: list[float]) -> None:
        """Keep the mutant if it beats the stored parent value; adapt sigma by the 1/5 rule."""
        if len(xs) != len(losses) or len(xs) != (1 if self.parent_loss is not None else 2):
            raise ValueError("tell needs exactly the candidates ask returned")
        values = [as_loss(v) for v in losses]
        if self.parent_loss is None:
            self.parent_loss = values[0]
        success = values[-1] < self.parent_loss
        if success:
            self.x = np.asarray(xs[-1], dtype=float).copy()
            self.parent_loss = values[-1]
        self.successes.append(bool(success))
        del self.successes[:-self.window]
        rate = sum(self.successes) / len(self.successes)
        self.sigma = bounded_step(self.sigma * self.c_d if rate > SUCCESS_RATE
                                  else self.sigma / self.c_d)
        self._generation += 1
        if self.target is not None and self.parent_loss <= self.target:
            self._stop = {"target": self.parent_loss}
        elif self._generation >= self.max_generations:
            self._stop = {"max_generations": float(self._generation)}



    def state(self) -> dict[str, Any]:
        """Parent, step size, success window, counters and RNG, as JSON."""
        return {
            "method": self.method, "x": self.x.tolist(), "sigma": self.sigma, "c_d": self.c_d,
            "window": self.window, "target": self.target,
            "max_generations": self.max_generations, "generation": self._generation,
            "parent_loss": (None if self.parent_loss is None or np.isinf(self.parent_loss)
                            else self.parent_loss),
            "evaluated": self.parent_loss is not None,
            "successes": list(self.successes), "stop": dict(self._stop),
            "rng": rng_state(self._rng),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> OnePlusOneES:
        """The optimiser `state()` described; it continues as if never interrupted."""
        es = cls(state["x"], state["sigma"], c_d=state["c_d"], window=state["window"],
                 target=state["target"], max_generations=state["max_generations"],
                 rng=rng_from_state(state["rng"]))
        es._generation = state["generation"]
        if state["evaluated"]:
            loss = state["parent_loss"]
            es.parent_loss = float("inf") if loss is None else float(loss)
        es.successes = list(state["successes"])
        es._stop = dict(state["stop"])
        return es
