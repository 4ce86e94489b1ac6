"""The ask/tell contract every primitive optimiser meets (pycma's shape), and RNG checkpoints.

All optimisers here MINIMISE, like pycma: the ES learners pass the loss ``-f`` of the paper's
quality metric (eq. 1, ``f <= 0`` grows with quality), so the paper's selection "argmin" over
``-f`` is the best of the candidates. A failed candidate is told as ``+inf``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Optimizer(Protocol):
    """Ask for candidates, tell their losses, stop; ``state()`` round-trips through JSON."""

    def ask(self) -> list[np.ndarray]:
        """The candidates of the next generation (evaluate them together, in parallel)."""
        ...

    def tell(self, xs: list[np.ndarray], losses: list[float]) -> None:
        """The losses of the candidates ``ask`` returned, in the same order (``inf``: failed)."""
        ...

    def stop(self) -> dict[str, float]:
        """Why the run should end (empty while it should go on), like pycma's ``stop()``."""
        ...

    def recommend(self) -> np.ndarray:
        """The command to report now: the parent, or CMA's mean under noise."""
        ...

    def remeasure(self, loss: float) -> None:
        """The recommendation's loss as measured again after a "target" stop that could not be
        confirmed: it replaces the value a parent holds, the target stop is cleared and the
        search goes on (or stops at once on its budget)."""
        ...

    @property
    def generation(self) -> int:
        """Generations told so far."""
        ...

    @property
    def best_loss(self) -> float:
        """The loss the optimiser currently believes its recommendation has (``inf``: none)."""
        ...

    def state(self) -> dict[str, Any]:
        """Everything needed to resume, RNG included; JSON-able."""
        ...


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A JSON-safe copy of a Generator's state (large integers as strings for any JSON reader)."""
    return _stringify(rng.bit_generator.state)


def rng_from_state(state: dict[str, Any]) -> np.random.Generator:
    """The Generator that `rng_state` described, continuing exactly where it stopped."""
    raw = _unstringify(state)
    bit_gen = getattr(np.random, raw["bit_generator"])()
    bit_gen.state = raw
    return np.random.Generator(bit_gen)


def _stringify(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _stringify(v) for k, v in obj.items()}
    if isinstance(obj, bool):
        return obj
    if isinstance(obj, int):
        return {"int": str(obj)}
    return obj


def _unstringify(obj: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"int"}:
            return int(obj["int"])
        return {k: _unstringify(v) for k, v in obj.items()}
    return obj


STEP_BOUNDS = (1e-6, 1.0)
"""The range (rad) every step length stays in: below a micro-radian no joint moves measurably,
above a radian a step throws the fingers across their range (and the wire's sigma0 <= 1). Under
pure noise the 1/5 rule grows a step by c_d a generation without end; bounded, the learner can
run for ever and never asks for a non-finite command."""


def bounded_step(step: float) -> float:
    """`step` clipped into STEP_BOUNDS."""
    return min(max(step, STEP_BOUNDS[0]), STEP_BOUNDS[1])


def as_loss(value: float) -> float:
    """A told loss as a float, NaN and failures mapped to ``+inf`` (never selected)."""
    v = float(value)
    return v if np.isfinite(v) else float("inf")


class ParentES:
    """What the parent-keeping strategies share (section 2.2's modified ES and the (1+1)-ES):
    one parent x with its loss, a generation count against a budget, and the stop reached."""

    x: np.ndarray
    parent_loss: float | None
    max_generations: int
    _generation: int
    _stop: dict[str, float]

    @property
    def generation(self) -> int:
        """Generations told so far."""
        return self._generation

    def stop(self) -> dict[str, float]:
        """``{"target": loss}`` or ``{"max_generations": g}`` once done, else empty."""
        return dict(self._stop)

    def recommend(self) -> np.ndarray:
        """The parent x (the paper's answer)."""
        return self.x.copy()

    def remeasure(self, loss: float) -> None:
        """The parent's loss measured again (an unconfirmed target) replaces the lucky value it
        was kept on, so a mutant has to beat the re-measurement; the target stop is cleared,
        the budget still holds."""
        self.parent_loss = as_loss(loss)
        self._stop = ({"max_generations": float(self._generation)}
                      if self._generation >= self.max_generations else {})
