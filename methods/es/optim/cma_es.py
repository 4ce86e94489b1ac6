"""pycma's CMA-ES behind the primitive-optimiser interface: the modern peer of the modified ES.

Population 3 matches the paper's three trials per generation. Under noise the recommendation
is pycma's ``xfavorite`` (the distribution mean), not the luckiest sample. Sampling draws from
our own seeded Generator (pycma's ``randn`` option), so a pickled checkpoint continues exactly.
"""

from __future__ import annotations

import base64
import io
import pickle
from collections.abc import Sequence
from typing import Any

import numpy as np

from methods.es.optim.base import STEP_BOUNDS, as_loss

POPSIZE = 3
"""Three trials per generation, the paper's budget (parent, mutant, extrapolant)."""


_STOP_NAMES = {"maxiter": "max_generations"}


class _GeneratorRandn:
    """pycma's ``randn(*shape)`` drawn from a numpy Generator (picklable with its state)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


_OLD_MODULE = "orchestrator.optim.cma_es"
"""This module's path when older checkpoints were pickled: they name `_GeneratorRandn` there."""


class _Unpickler(pickle.Unpickler):
    """Reads a checkpoint's pickle, one pickled before this module moved included."""

    def find_class(self, module: str, name: str) -> Any:
        return super().find_class(__name__ if module == _OLD_MODULE else module, name)


class CmaES:
    """``cma.CMAEvolutionStrategy`` with popsize 3; stops at ``target`` (a sample of the latest
    generation reached it: the first such generation is where pycma's ``ftarget`` on the best
    sample seen would stop) or after ``max_generations`` (``maxiter``), or on pycma's own tests.
    The target is checked here, not by pycma, so `remeasure` can clear it and the run go on.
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
                "seed": np.nan, "randn": _GeneratorRandn(gen)}
        self._es = cma.CMAEvolutionStrategy(np.asarray(x0, dtype=float), sigma0, opts)
        self.target = target
        self._target: dict[str, float] = {}
        """{"target": loss} once a generation's sample reached `target`; cleared by remeasure."""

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
        """Update mean, step size and covariance from the ranked samples; stop at `target`
        if one of them reached it."""
        values = [as_loss(v) for v in losses]
        self._es.tell(list(xs), values)
        if self.target is not None and min(values) <= self.target:
            self._target = {"target": min(values)}

    def stop(self) -> dict[str, float]:
        """``{"target": loss}`` and pycma's termination conditions, ``maxiter`` renamed
        ``max_generations`` as in the other optimisers; empty to go on."""
        return {**self._target, **{_STOP_NAMES.get(k, k): float(v) if np.isscalar(v) else 1.0
                                   for k, v in self._es.stop().items()}}

    def recommend(self) -> np.ndarray:
        """``xfavorite``: the mean, the estimate to trust under noise."""
        return np.asarray(self._es.result.xfavorite, dtype=float).copy()

    def remeasure(self, loss: float) -> None:
        """Clear an unconfirmed target stop: CMA holds no parent value (the mean it recommends
        is never evaluated, its ranking is per generation), so only the stop changes."""
        self._target = {}

    def state(self) -> dict[str, Any]:
        """The pickled pycma object (its Generator included), base64 in JSON."""
        return {"method": self.method, "target": self.target, "target_stop": self._target,
                "pickle": base64.b64encode(pickle.dumps(self._es)).decode("ascii")}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> CmaES:
        """The optimiser `state()` described (the checkpoint is our own, trusted pickle)."""
        obj = cls.__new__(cls)
        obj._es = _Unpickler(io.BytesIO(base64.b64decode(state["pickle"]))).load()
        if "target" not in state:  # a checkpoint from when pycma checked the target itself
            old, best = float(obj._es.opts["ftarget"]), obj._es.best.f
            state = {"target": old, "target_stop": {"target": float(best)}
                     if best is not None and best <= old else {}}
            obj._es.opts["ftarget"] = -np.inf
        obj.target = None if state["target"] is None or np.isinf(state["target"]) else float(
            state["target"])
        obj._target = dict(state["target_stop"])
        return obj
