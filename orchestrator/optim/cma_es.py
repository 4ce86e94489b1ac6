"""pycma's CMA-ES behind the primitive-optimiser interface: the modern peer of the modified ES.

Population 3 matches the paper's three trials per generation. Under noise the recommendation
is pycma's ``xfavorite`` (the distribution mean), not the luckiest sample. Sampling draws from
our own seeded Generator (pycma's ``randn`` option), so a pickled checkpoint continues exactly.
"""

from __future__ import annotations

import base64
import pickle
from collections.abc import Sequence
from typing import Any

import numpy as np

from orchestrator.optim.base import STEP_BOUNDS, as_loss

POPSIZE = 3
"""Three trials per generation, the paper's budget (parent, mutant, extrapolant)."""


_STOP_NAMES = {"ftarget": "target", "maxiter": "max_generations"}


class _GeneratorRandn:
    """pycma's ``randn(*shape)`` drawn from a numpy Generator (picklable with its state)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


class CmaES:
    """``cma.CMAEvolutionStrategy`` with popsize 3; stops at ``target`` (pycma's ``ftarget``,
    on the best sample seen) or after ``max_generations`` (``maxiter``), or on pycma's own tests.
    """

    method = "cma"

    def __init__(self, x0: Sequence[float], sigma0: float, *, target: float | None = None,
                 max_generations: int = 80, popsize: int = POPSIZE,
                 rng: np.random.Generator | int = 0) -> None:
        import cma  # here, not at the top: pycma pulls in scipy.stats and matplotlib (0.7 s of
        # CPU), which every orchestrator start would pay for a learner few jobs use

        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        opts = {"popsize": popsize, "maxiter": max_generations, "verbose": -9,
                "maxstd": STEP_BOUNDS[1], "minstd": STEP_BOUNDS[0],
                "seed": np.nan, "randn": _GeneratorRandn(gen),
                "ftarget": -np.inf if target is None else target}
        self._es = cma.CMAEvolutionStrategy(np.asarray(x0, dtype=float), sigma0, opts)

    @property
    def generation(self) -> int:
        """Generations told so far (pycma's ``countiter``)."""
        return int(self._es.countiter)

    @property
    def best_loss(self) -> float:
        """The best sample's loss so far (the mean itself is never evaluated)."""
        best = self._es.best.f
        return float("inf") if best is None else as_loss(best)

    def ask(self) -> list[np.ndarray]:
        """``popsize`` samples from N(m, sigma^2 C)."""
        return [np.asarray(x, dtype=float) for x in self._es.ask()]

    def tell(self, xs: list[np.ndarray], losses: list[float]) -> None:
        """Update mean, step size and covariance from the ranked samples."""
        self._es.tell(list(xs), [as_loss(v) for v in losses])

    def stop(self) -> dict[str, float]:
        """pycma's termination conditions, ``ftarget`` and ``maxiter`` renamed ``target`` and
        ``max_generations`` as in the other optimisers; empty to go on."""
        return {_STOP_NAMES.get(k, k): float(v) if np.isscalar(v) else 1.0
                for k, v in self._es.stop().items()}

    def recommend(self) -> np.ndarray:
        """``xfavorite``: the mean, the estimate to trust under noise."""
        return np.asarray(self._es.result.xfavorite, dtype=float).copy()

    def state(self) -> dict[str, Any]:
        """The pickled pycma object (its Generator included), base64 in JSON."""
        return {"method": self.method,
                "pickle": base64.b64encode(pickle.dumps(self._es)).decode("ascii")}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> CmaES:
        """The optimiser `state()` described (the checkpoint is our own, trusted pickle)."""
        obj = cls.__new__(cls)
        obj._es = pickle.loads(base64.b64decode(state["pickle"]))
        return obj
