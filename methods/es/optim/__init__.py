"""Ask/tell optimisers for learning one primitive: the paper's modified ES and its peers.

`create` builds one from an `OptimizerSpec`; `restore` rebuilds one from its `state()`.
All minimise a loss (the ES learners pass ``-f``, eq. 1 of section 2).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from methods.es.optim.base import Optimizer, bounded_step
from methods.es.optim.cma_es import CmaES
from methods.es.optim.modified_es import ModifiedES
from methods.es.optim.one_plus_one import OnePlusOneES
from schemas.es import OptimizerSpec

OPTIMIZERS: dict[str, type[ModifiedES] | type[OnePlusOneES] | type[CmaES]] = {
    ModifiedES.method: ModifiedES,
    OnePlusOneES.method: OnePlusOneES,
    CmaES.method: CmaES,
}


def create(spec: OptimizerSpec, x0: Sequence[float], rng: np.random.Generator,
           target: float | None = None, sigma0: float | None = None,
           lambda0: float | None = None) -> Optimizer:
    """The optimiser `spec.method` names, started at x0, stopping at loss `target`; a warm
    start's `sigma0` and `lambda0` replace the spec's (clipped into STEP_BOUNDS)."""
    sigma = spec.sigma0 if sigma0 is None else bounded_step(sigma0)
    lam = spec.lambda0 if lambda0 is None else bounded_step(lambda0)
    if spec.method == ModifiedES.method:
        return ModifiedES(x0, sigma, lam, c_d=spec.c_d, alpha=spec.alpha,
                          window=spec.window, target=target,
                          max_generations=spec.max_generations, rng=rng,
                          schedule=spec.step_schedule)
    if spec.method == OnePlusOneES.method:
        return OnePlusOneES(x0, sigma, c_d=spec.c_d, window=spec.window, target=target,
                            max_generations=spec.max_generations, rng=rng)
    return CmaES(x0, sigma, target=target, max_generations=spec.max_generations, rng=rng)


def restore(state: dict[str, Any]) -> Optimizer:
    """The optimiser a `state()` dict describes (dispatch on its "method")."""
    return OPTIMIZERS[state["method"]].from_state(state)


__all__ = ["OPTIMIZERS", "CmaES", "ModifiedES", "OnePlusOneES", "Optimizer", "create",
           "restore"]
