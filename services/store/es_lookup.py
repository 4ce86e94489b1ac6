"""Section 2.2's look-up phase over a learned ES table, and section 2's primitive algebra.

Rows of table 1 are prototype objects (keyed by the hand configuration j after the grasp),
columns are perceptual goals g. For a measured configuration j_m and a goal g*, the two nearest
rows j_p, j_q and the two nearest goals g_r, g_s give

    x* = sum_{i in {p,q}} sum_{j in {r,s}} a_i b_j x_{i,j},
    a_p = |j_q - j_m| / (|j_p - j_m| + |j_q - j_m|),  b_r = |g_s - g*| / (|g_r - g*| + |g_s - g*|)

(and a_q, b_s symmetrically). This is the paper's formula read as written: its weight of
(i, j) multiplies the cell of the OTHER row and goal, so each neighbour weighs by the other's
distance — linear interpolation, exact at the table's own entries.

Tables hold at most 64 x 64 entries, so a numpy scan of the distances is cheaper than building
a KD-tree (scipy) for each query; none is used.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from schemas.errors import ErrorCode
from schemas.es import (
    EsCombineAnswer,
    EsCombineQuery,
    EsLookupAnswer,
    EsLookupQuery,
    EsNeighbour,
    EsPrimitiveData,
)

if TYPE_CHECKING:
    from services.store.lookups import LookupFailed, PrimitiveReader

def combine_commands(commands: Sequence[Sequence[float]], scales: Sequence[float]) -> list[float]:
    """x = sum_k s_k x_k: "new manipulations can be obtained by scaling and adding or
    subtracting the primitives" (section 2); the lookup's interpolation is one such sum."""
    if len(commands) != len(scales) or not commands:
        raise ValueError("give one scale per command, and at least one command")
    stacked = np.asarray(commands, dtype=float)
    if stacked.ndim != 2:
        raise ValueError("every command must have the same length")
    return (np.asarray(scales, dtype=float) @ stacked).tolist()


def _failed(message: str, field: str, code: ErrorCode = ErrorCode.INVALID) -> LookupFailed:
    """The store's `LookupFailed` (imported on use: lookups.py imports this module)."""
    from services.store.lookups import LookupFailed

    return LookupFailed(message, field=field, code=code)


def _pair_weights(distances: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights of one or two neighbours: each gets the other's distance
    over the sum (one neighbour: weight 1; two at distance 0: half each)."""
    if distances.size == 1:
        return np.ones(1)
    total = float(distances.sum())
    if total == 0.0:
        return np.full(2, 0.5)
    return distances[::-1] / total


def interpolate(entries: Sequence[tuple[str, EsPrimitiveData]], hand_config: Sequence[float],
                goal: Sequence[float]) -> EsLookupAnswer:
    """x* for configuration j_m = `hand_config` and goal g* = `goal` from (id, entry) pairs.

    A table with one configuration (or one goal) degenerates to one neighbour on that axis.
    Duplicate cells (the same object and goal learned twice) keep the entry of highest f.
    Missing cells (a goal learned for one of the two rows but not the other) are left out and
    the remaining weights renormalised to sum to 1; if every remaining weight is 0 (g* and j_m
    sit exactly on the missing cell) the present cells of the 2 x 2 block share equally.
    Raises `LookupFailed` naming the field when the query's dimensions do not fit the table.
    """
    if not entries:
        raise _failed("the table has no ES primitives; learn it with an es_table job",
                      field="table", code=ErrorCode.NOT_FOUND)
    j_dims = {len(e.hand_config) for _, e in entries}
    x_dims = {len(e.command) for _, e in entries}
    g_dims = {len(e.goal) for _, e in entries}
    if len(j_dims) > 1 or len(x_dims) > 1 or len(g_dims) > 1:
        raise _failed(f"the table mixes entries of hand_config lengths {sorted(j_dims)}, "
                      f"command lengths {sorted(x_dims)} and goal lengths "
                      f"{sorted(g_dims)}; keep one hand per table", field="table")
    (j_dim,), (g_dim,) = j_dims, g_dims
    if len(hand_config) != j_dim:
        raise _failed(f"hand_config has {len(hand_config)} joint angles; this table's "
                      f"configurations have {j_dim}", field="hand_config")
    if len(goal) != g_dim:
        raise _failed(f"goal has {len(goal)} values; this table's goals are the {g_dim}-D "
                      "pose change (x, y, z mm, azimuth, elevation, roll deg)", field="goal")

    rows: dict[str, list[np.ndarray]] = {}
    cells: dict[tuple[str, tuple[float, ...]], tuple[str, EsPrimitiveData]] = {}
    for pid, e in entries:
        row = e.object.model_dump_json()
        rows.setdefault(row, []).append(np.asarray(e.hand_config, dtype=float))
        cell = (row, tuple(e.goal))
        if cell not in cells or e.f > cells[cell][1].f:
            cells[cell] = (pid, e)
    row_keys = list(rows)
    row_j = np.array([np.mean(rows[r], axis=0) for r in row_keys])
    row_d = np.linalg.norm(row_j - np.asarray(hand_config, dtype=float), axis=1)
    near_rows = np.argsort(row_d, kind="stable")[:2]
    row_w = _pair_weights(row_d[near_rows])

    chosen_rows = [row_keys[i] for i in near_rows]
    goals = list(dict.fromkeys(g for (r, g) in cells if r in chosen_rows))
    goal_d = np.linalg.norm(np.asarray(goals) - np.asarray(goal, dtype=float), axis=1)
    near_goals = np.argsort(goal_d, kind="stable")[:2]
    goal_w = _pair_weights(goal_d[near_goals])

    used: list[tuple[str, EsPrimitiveData, float, float, float]] = []
    for ri, rw in zip(near_rows, row_w, strict=True):
        for gi, gw in zip(near_goals, goal_w, strict=True):
            cell = (row_keys[ri], goals[gi])
            if cell in cells:
                pid, e = cells[cell]
                used.append((pid, e, float(row_d[ri]), float(goal_d[gi]), float(rw * gw)))
    weights = np.array([u[4] for u in used])
    weights = weights / weights.sum() if weights.sum() > 0 else np.full(len(used), 1 / len(used))
    command = combine_commands([u[1].command for u in used], weights.tolist())
    neighbours = [EsNeighbour(primitive_id=pid, config_distance=dj, goal_distance=dg,
                              weight=float(w))
                  for (pid, _, dj, dg, _), w in zip(used, weights, strict=True)]
    return EsLookupAnswer(command=command, neighbours=neighbours)


def lookup_es_table(query: EsLookupQuery, reader: PrimitiveReader) -> EsLookupAnswer:
    """The store's "es_table" lookup: interpolate the query's table (section 2.2)."""
    entries = [(p.id, p.data) for p in reader.list(kind="es", table=query.table)
               if isinstance(p.data, EsPrimitiveData)]
    if not entries:
        raise _failed(f"table {query.table!r} has no ES primitives; learn it with an "
                      "es_table job", field="table", code=ErrorCode.NOT_FOUND)
    return interpolate(entries, query.hand_config, query.goal)


def lookup_es_combine(query: EsCombineQuery, reader: PrimitiveReader) -> EsCombineAnswer:
    """The store's "es_combine" lookup: scale and add stored primitives (section 2)."""
    parts = []
    for k, primitive_id in enumerate(query.primitive_ids):
        found = reader.get(primitive_id)
        if found is None or not isinstance(found.data, EsPrimitiveData):
            raise _failed(f"no ES primitive {primitive_id!r} in the store",
                          field=f"primitive_ids.{k}", code=ErrorCode.NOT_FOUND)
        parts.append(found.data)
    try:
        command = combine_commands([p.command for p in parts], query.scales)
        goal = combine_commands([p.goal for p in parts], query.scales)
    except ValueError as exc:
        raise _failed(f"the primitives do not combine: {exc}", field="primitive_ids") from None
    return EsCombineAnswer(command=command, goal=goal)

