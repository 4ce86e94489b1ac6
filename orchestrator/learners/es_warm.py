"""Warm starts of ES entries: where an entry's x0 comes from, and how large its first steps are.

Fuentes & Nelson learn every table entry from scratch ("in the absence of prior information,
these values can be initialized randomly", section 2.2); a table's entries are related, so an
entry can start from what the job already knows. Sources, in the order they are tried:

1. **same goal, nearest objects**: finished entries of the same goal on other objects,
   interpolated over the two rows nearest the object's measured hand configuration j_m with
   section 2.2's weights (one row: its command);
2. **combination**: a non-negative combination sum_k s_k x_k of the same object's finished
   entries whose goals make up this one (section 2's "scaling and adding" of primitives;
   only when the scales leave <= COMBINE_RESIDUAL of the goal unexplained). Negative scales
   are not used: on the simulated hand -x(+25 mm) started -x(-25 mm) at f = -500 against the
   grasp's -1,300 and took longer than a cold start (the hand is not symmetric);
3. **a stored table's lookup** (mode `table`): the store's two-by-two interpolation
   (methods.es.index) for j_m and the goal.

The schedule (mode `neighbours`): a grasp trial per object measures j; the object nearest the
others (the medoid of the j's) is the seed row; its entries learn cold, all in parallel,
except goals that are combinations of its other goals, which wait for those. Every other
object's entry waits for the same goal on the seed row. Waiting pays: measured on the hand, an
entry started from the same goal on a neighbouring object reaches the threshold in a few
generations instead of 100-200 (BENCHMARKS.md), so each waiting entry costs a small fraction
of a cold one's trials, and the table takes about one cold plus one warm entry's time. Starting
all rows cold would need ~1.5 cold entries' worth of trials per extra object instead.

Step size: the start is measured once (a probe trial). If the perception were linear in x,
|x0 - x*| / |0 - x*| = sqrt(f(x0) / f(0)) (f is a weighted squared error, f(0) the grasp's),
so the expected remaining distance is D = sqrt(f(x0) / f(0)) |x0| and sigma0 = sigma_scale * D,
within STEP_BOUNDS; lambda0 keeps the optimizer's lambda0 / sigma0 (a whole step's length
against a per-element std). A start no better than the grasp (f(x0) <= f(0)) starts
cold instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import nnls

from methods.errors import LookupFailed
from methods.es.index import EsTableIndex
from methods.es.lookup import pair_weights
from methods.es.optim.base import bounded_step
from schemas.es import EsPrimitiveData
from schemas.store import Primitive

COMBINE_RESIDUAL = 0.2
"""A goal is a combination of others when the best non-negative scales leave at most this
fraction of its norm (mm and deg, as the lookup measures goals) unexplained."""


@dataclass(frozen=True)
class Known:
    """A finished entry of the job, as a warm start reads it."""

    key: str
    obj: int
    hand_config: Sequence[float] | None
    goal: tuple[float, ...]
    command: Sequence[float]


@dataclass(frozen=True)
class Start:
    """Where an entry starts: x0 = sum_k weights[k] x (neighbours[k]'s command)."""

    source: str
    x0: list[float]
    neighbours: list[str] = field(default_factory=list)
    weights: list[float] = field(default_factory=list)
    reason: str = ""


def combination(goal: Sequence[float], goals: Sequence[Sequence[float]]
                ) -> tuple[np.ndarray, float]:
    """Non-negative scales s minimising |sum_k s_k g_k - g|, and the residual over |g| (1 for
    the zero goal or no goals: nothing is explained)."""
    g = np.asarray(goal, dtype=float)
    norm = float(np.linalg.norm(g))
    if not goals or norm == 0.0:
        return np.zeros(len(goals)), 1.0
    scales, residual = nnls(np.asarray(goals, dtype=float).T, g)
    return scales, float(residual) / norm


def seed_object(configs: Sequence[Sequence[float] | None]) -> int:
    """The object whose grasp configuration is nearest the others' (sum of distances; the
    first on ties); objects whose grasp failed are never the seed unless all failed."""
    known = [(i, np.asarray(c, dtype=float)) for i, c in enumerate(configs) if c is not None]
    if not known:
        return 0
    return min(known, key=lambda ic: (sum(float(np.linalg.norm(ic[1] - c)) for _, c in known),
                                      ic[0]))[0]


def plan(configs: Sequence[Sequence[float] | None], goals: Sequence[Sequence[float]]
         ) -> list[list[int]]:
    """What each entry (index object * len(goals) + goal) waits for: nothing for the seed row's
    independent goals, the goals it is a combination of for the seed row's others (goals taken
    largest first), the same goal on the seed row for every other object."""
    n = len(goals)
    seed = seed_object(configs)
    deps: list[list[int]] = [[] for _ in range(len(configs) * n)]
    basis: list[int] = []
    for j in sorted(range(n), key=lambda j: (-float(np.linalg.norm(goals[j])), j)):
        scales, left = combination(goals[j], [goals[b] for b in basis])
        if left <= COMBINE_RESIDUAL:
            deps[seed * n + j] = [seed * n + b for b, s in zip(basis, scales, strict=True)
                                  if s > 0]
        else:
            basis.append(j)
    for i in range(len(configs)):
        if i != seed:
            for j in range(n):
                deps[i * n + j] = [seed * n + j]
    return deps


def neighbour_start(goal: Sequence[float], obj: int, hand_config: Sequence[float] | None,
                    known: Sequence[Known]) -> Start | None:
    """The start from the job's finished entries: the same goal on the nearest objects, else a
    combination of the object's own; None when neither exists."""
    g = tuple(float(v) for v in goal)
    same = [k for k in known if k.goal == g and k.obj != obj]
    if same:
        if hand_config is None or any(k.hand_config is None for k in same):
            near, weights = same[:1], np.ones(1)
        else:
            j = np.asarray(hand_config, dtype=float)
            d = np.array([np.linalg.norm(np.asarray(k.hand_config) - j) for k in same])
            order = np.argsort(d, kind="stable")[:2]
            near, weights = [same[i] for i in order], pair_weights(d[order])
        return _start("same_goal", near, weights, f"goal {list(g)} learned on "
                      f"{len(near)} nearest object(s)")
    own = [k for k in known if k.obj == obj]
    scales, left = combination(g, [k.goal for k in own])
    if own and left <= COMBINE_RESIDUAL:
        used = [(k, s) for k, s in zip(own, scales, strict=True) if s > 0]
        return _start("combination", [k for k, _ in used], np.array([s for _, s in used]),
                      f"combination of the object's goals ({left:.0%} of the goal left)")
    return None


def _start(source: str, near: Sequence[Known], weights: np.ndarray, reason: str) -> Start:
    x0 = np.asarray(weights, dtype=float) @ np.asarray([k.command for k in near], dtype=float)
    return Start(source, x0.tolist(), [k.key for k in near], [float(w) for w in weights],
                 reason)


def table_entries(primitives: Sequence[Primitive], table: str) -> list[Primitive]:
    """The ES primitives of `table`, without their provenance settings (a whole job spec each,
    which the lookup never reads and a checkpoint need not carry); ValueError if none."""
    entries = [p.model_copy(update={"provenance": p.provenance.model_copy(update={"settings": {}})})
               for p in primitives
               if p.table == table and isinstance(p.data, EsPrimitiveData)]
    if not entries:
        raise ValueError(f"warm_start.table: {table!r} holds no ES primitives; learn it with "
                         "an es_table job")
    return entries


def table_start(index: EsTableIndex, hand_config: Sequence[float], goal: Sequence[float],
                dim: int) -> Start | str:
    """The stored table's section 2.2 lookup for j_m and the goal, or why it cannot be used."""
    try:
        answer = index.lookup(hand_config, list(goal))
    except LookupFailed as exc:
        return f"lookup in table {index.table!r}: {exc}"
    if len(answer.command) != dim:
        return (f"table {index.table!r} holds {len(answer.command)}-number commands; this "
                f"hand's virtual-finger table takes {dim}")
    where = " (extrapolated)" if answer.extrapolated else ""
    return Start("table", list(answer.command), [n.primitive_id for n in answer.neighbours],
                 [n.weight for n in answer.neighbours],
                 f"looked up in table {index.table!r}{where}")


def expected_distance(x0: Sequence[float], probe_f: float, reference_f: float) -> float | None:
    """D = sqrt(f(x0) / f(0)) |x0|, the distance left to x* if p were linear in x; None when x0
    is no better than the grasp (or the goal is the grasp itself, f(0) = 0)."""
    if not reference_f < 0 or probe_f <= reference_f:
        return None
    return float(np.sqrt(probe_f / reference_f) * np.linalg.norm(x0))


def warm_step(distance: float, sigma_scale: float) -> float:
    """sigma0 = sigma_scale * D, within STEP_BOUNDS."""
    return bounded_step(sigma_scale * distance)
