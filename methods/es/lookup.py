"""Section 2.2's look-up phase over a learned ES table, and section 2's primitive algebra.

Rows of table 1 are prototype objects (keyed by the hand configuration j after the grasp),
columns are perceptual goals g. For a measured configuration j_m and a goal g*, the two nearest
rows j_p, j_q and the two nearest goals g_r, g_s give

    x* = sum_{i in {p,q}} sum_{j in {r,s}} a_i b_j x_{i,j},
    a_p = |j_q - j_m| / (|j_p - j_m| + |j_q - j_m|),  b_r = |g_s - g*| / (|g_r - g*| + |g_s - g*|)

(and a_q, b_s symmetrically). This is the paper's formula read as written: its weight of
(i, j) multiplies the cell of the OTHER row and goal, so each neighbour weighs by the other's
distance — linear interpolation, exact at the table's own entries.

The store answers "es_table" from `index.EsTableIndex` (arrays kept per table, so a lookup
costs the same at 24 and 100,000 entries); `interpolate` below is the brute-force statement of
the same lookup over a list of entries, which that index is tested against, and both end in
`blend`. Every answer says whether the query lay outside the table (`reach`): the formula's
weights are always a convex combination, so a far query still gets a command, and only this
flag tells it from an interpolated one.

Hands. Each entry records the hand it was learned on (`EsPrimitiveData.hand`; none: the default
HandSpec()), and a query names the hand its j_m was measured on and its command is for. The
paper's lookup runs over that hand's own entries. A table that has none carries the command of
its (one) other hand, and what is carried is the virtual-finger command itself: every
registered hand's default table gives each of its six numbers the same object motion
(scenes/hands.py), so x is executed as stored, through the target hand's own vf matrix.
The hand configuration is not carried: j is the angles of one hand's joints after its grasp,
and another hand's j_m measures its own kinematics and posture (different links, joints and
depth), not the object in the source hand's coordinates. Mapping it across (each hand's forward
kinematics to the virtual fingertips' aperture) would put both hands' MuJoCo models in the
store and the orchestrator, which by design run none, for a gain only multi-object tables
see. So a carried lookup is by goal alone (`carry`): section 2.2's two nearest goals and their
linear weights, every row (prototype) weighing equally in each goal: the command for the
table's mean prototype. The target's j_m still matters: an outcome stored with it makes the
first row of the target hand's own table, which later lookups for that hand answer from.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import NamedTuple

import numpy as np

from methods.errors import LookupFailed
from schemas.errors import ErrorCode
from schemas.es import EsPrimitiveData, HandSpec
from schemas.es_lookup import EsLookupAnswer, EsNeighbour


def combine_commands(commands: Sequence[Sequence[float]], scales: Sequence[float]) -> list[float]:
    """x = sum_k s_k x_k: "new manipulations can be obtained by scaling and adding or
    subtracting the primitives" (section 2); the lookup's interpolation is one such sum."""
    if len(commands) != len(scales) or not commands:
        raise ValueError("give one scale per command, and at least one command")
    stacked = np.asarray(commands, dtype=float)
    if stacked.ndim != 2:
        raise ValueError("every command must have the same length")
    return (np.asarray(scales, dtype=float) @ stacked).tolist()


class Cell(NamedTuple):
    """One table entry of the 2 x 2 block: its command, distances and unnormalised weight."""

    primitive_id: str
    command: Sequence[float]
    config_distance: float
    goal_distance: float
    weight: float


REACH_TOLERANCE = 1e-6
"""Rounding slack of `Reach.extrapolated` (rad, and mm/deg): a query on an entry is inside."""


class Reach(NamedTuple):
    """How far the query is from the table: its distance to the nearest row (goal) and the
    distance between the two rows (goals) the lookup interpolates between (0 with one)."""

    config_distance: float
    config_spacing: float
    goal_distance: float
    goal_spacing: float

    @property
    def extrapolated(self) -> bool:
        """The query is farther from its nearest row, or goal, than the two it is interpolated
        from are from each other (plus `REACH_TOLERANCE`): it lies outside the table's own
        spacing there, not between its entries. With one row (goal) only that row (goal)
        itself is inside, since one entry cannot be interpolated."""
        return (self.config_distance > self.config_spacing + REACH_TOLERANCE
                or self.goal_distance > self.goal_spacing + REACH_TOLERANCE)


def reach(rows: np.ndarray, row_distances: np.ndarray, goals: np.ndarray,
          goal_distances: np.ndarray) -> Reach:
    """The `Reach` of a query from the one or two rows (configurations) and goals the lookup
    chose, nearest first, and their distances to the query."""
    def spacing(points: np.ndarray) -> float:
        return float(np.linalg.norm(points[0] - points[1])) if len(points) > 1 else 0.0

    return Reach(float(row_distances[0]), spacing(rows), float(goal_distances[0]),
                 spacing(goals))


def no_entries(table: str) -> LookupFailed:
    """The failure of a lookup in a table that has no ES primitives."""
    return LookupFailed(f"table {table!r} has no ES primitives; learn it with an es_table job",
                        field="table", code=ErrorCode.NOT_FOUND)


def hand_key(hand: HandSpec | None) -> str:
    """A hand's identity in a table: its canonical JSON (no hand: the default HandSpec())."""
    return (hand or HandSpec()).model_dump_json()


def choose_hand(table: str, keys: Collection[str], hand: HandSpec | None) -> tuple[str, bool]:
    """Whose entries (a `hand_key` among `keys`, the table's hands) answer a query for `hand`,
    and whether the command is carried from another hand; `LookupFailed` naming `hand` when
    the choice is ambiguous (None with several hands, or several other hands to carry from)."""
    def names(some: Collection[str]) -> str:
        return ", ".join(sorted(HandSpec.model_validate_json(k).name for k in some))

    if hand is None:
        if len(keys) > 1:
            raise LookupFailed(f"table {table!r} holds entries of {len(keys)} hands "
                               f"({names(keys)}); name the hand the command is for",
                               field="hand")
        return next(iter(keys)), False
    key = hand_key(hand)
    if key in keys:
        return key, False
    if len(keys) > 1:
        raise LookupFailed(f"table {table!r} holds no entries of this {hand.name} hand and "
                           f"entries of {len(keys)} others ({names(keys)}); carry from a table "
                           "of one hand", field="hand")
    return next(iter(keys)), True


def check_dimensions(j_dims: Collection[int], x_dims: Collection[int], g_dims: Collection[int],
                     hand_config: Sequence[float] | None, goal: Sequence[float]) -> None:
    """Raise `LookupFailed` naming the field when the hand's entries mix lengths (`table`) or the
    query's lengths do not fit them (`hand_config`, unless None: a carried lookup; `goal`)."""
    if len(j_dims) > 1 or len(x_dims) > 1 or len(g_dims) > 1:
        raise LookupFailed(f"the table mixes entries of hand_config lengths {sorted(j_dims)}, "
                           f"command lengths {sorted(x_dims)} and goal lengths "
                           f"{sorted(g_dims)}; keep one hand per table", field="table")
    (j_dim,), (g_dim,) = j_dims, g_dims
    if hand_config is not None and len(hand_config) != j_dim:
        raise LookupFailed(f"hand_config has {len(hand_config)} joint angles; this table's "
                           f"configurations have {j_dim}", field="hand_config")
    if len(goal) != g_dim:
        raise LookupFailed(f"goal has {len(goal)} values; this table's goals are the {g_dim}-D "
                           "pose change (x, y, z mm, azimuth, elevation, roll deg)", field="goal")


def pair_weights(distances: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights of one or two neighbours: each gets the other's distance
    over the sum (one neighbour: weight 1; two at distance 0: half each)."""
    if distances.size == 1:
        return np.ones(1)
    total = float(distances.sum())
    if total == 0.0:
        return np.full(2, 0.5)
    return distances[::-1] / total


def interpolate(entries: Sequence[tuple[str, EsPrimitiveData]], hand_config: Sequence[float],
                goal: Sequence[float], hand: HandSpec | None = None,
                table: str = "the table") -> EsLookupAnswer:
    """x* for configuration j_m = `hand_config` and goal g* = `goal` from (id, entry) pairs,
    over the entries of `hand` (`choose_hand`; `carry` when they are another hand's).

    A table with one configuration (or one goal) degenerates to one neighbour on that axis.
    Duplicate cells (the same object and goal learned twice) keep the entry of highest f.
    Missing cells (a goal learned for one of the two rows but not the other) are left out and
    the remaining weights renormalised to sum to 1; if every remaining weight is 0 (g* and j_m
    sit exactly on the missing cell) the present cells of the 2 x 2 block share equally.
    Raises `LookupFailed` naming the field when the query's dimensions do not fit the table.
    """
    if not entries:
        raise LookupFailed("the table has no ES primitives; learn it with an es_table job",
                           field="table", code=ErrorCode.NOT_FOUND)
    key, carried = choose_hand(table, {hand_key(e.hand) for _, e in entries}, hand)
    entries = [(pid, e) for pid, e in entries if hand_key(e.hand) == key]
    check_dimensions({len(e.hand_config) for _, e in entries},
                     {len(e.command) for _, e in entries}, {len(e.goal) for _, e in entries},
                     None if carried else hand_config, goal)

    rows: dict[str, list[np.ndarray]] = {}
    cells: dict[tuple[str, tuple[float, ...]], tuple[str, EsPrimitiveData]] = {}
    for pid, e in entries:
        row = e.object.model_dump_json()
        rows.setdefault(row, []).append(np.asarray(e.hand_config, dtype=float))
        cell = (row, tuple(e.goal))
        if cell not in cells or e.f > cells[cell][1].f:
            cells[cell] = (pid, e)
    if carried:
        return carry(cells, list(rows), goal, HandSpec.model_validate_json(key))
    row_keys = list(rows)
    row_j = np.array([np.mean(rows[r], axis=0) for r in row_keys])
    row_d = np.linalg.norm(row_j - np.asarray(hand_config, dtype=float), axis=1)
    near_rows = np.argsort(row_d, kind="stable")[:2]
    row_w = pair_weights(row_d[near_rows])

    chosen_rows = [row_keys[i] for i in near_rows]
    goals = list(dict.fromkeys(g for (r, g) in cells if r in chosen_rows))
    goal_d = np.linalg.norm(np.asarray(goals) - np.asarray(goal, dtype=float), axis=1)
    near_goals = np.argsort(goal_d, kind="stable")[:2]
    goal_w = pair_weights(goal_d[near_goals])

    used: list[Cell] = []
    for ri, rw in zip(near_rows, row_w, strict=True):
        for gi, gw in zip(near_goals, goal_w, strict=True):
            cell = (row_keys[ri], goals[gi])
            if cell in cells:
                pid, e = cells[cell]
                used.append(Cell(pid, e.command, float(row_d[ri]), float(goal_d[gi]),
                                 float(rw * gw)))
    return blend(used, reach(row_j[near_rows], row_d[near_rows],
                             np.asarray(goals)[near_goals], goal_d[near_goals]))


def carry(cells: dict[tuple[str, tuple[float, ...]], tuple[str, EsPrimitiveData]],
          rows: Sequence[str], goal: Sequence[float], source: HandSpec) -> EsLookupAnswer:
    """The carried lookup (module docstring): the two goals nearest g* among all the source
    hand's best cells (in first-seen order on ties), each goal's linear weight shared equally
    by the rows that hold it; the reach is the goals' (no configuration is compared)."""
    goals = list(dict.fromkeys(g for (_, g) in cells))
    goal_d = np.linalg.norm(np.asarray(goals) - np.asarray(goal, dtype=float), axis=1)
    near = np.argsort(goal_d, kind="stable")[:2]
    used: list[Cell] = []
    for gi, gw in zip(near, pair_weights(goal_d[near]), strict=True):
        holders = [cells[(r, goals[gi])] for r in rows if (r, goals[gi]) in cells]
        used += [Cell(pid, e.command, 0.0, float(goal_d[gi]), float(gw) / len(holders))
                 for pid, e in holders]
    where = reach(np.zeros((1, 1)), np.zeros(1), np.asarray(goals)[near], goal_d[near])
    return blend(used, where, carried_from=source)


def blend(used: Sequence[Cell], where: Reach,
          carried_from: HandSpec | None = None) -> EsLookupAnswer:
    """x* from the present cells of the 2 x 2 block: weights renormalised to sum to 1, or shared
    equally when every one is 0 (the query sits on a missing cell); with the query's reach and,
    for a carried command, the hand it was learned on."""
    weights = np.array([u.weight for u in used])
    weights = weights / weights.sum() if weights.sum() > 0 else np.full(len(used), 1 / len(used))
    command = combine_commands([u.command for u in used], weights.tolist())
    neighbours = [EsNeighbour(primitive_id=u.primitive_id, config_distance=u.config_distance,
                              goal_distance=u.goal_distance, weight=float(w))
                  for u, w in zip(used, weights, strict=True)]
    return EsLookupAnswer(command=command, neighbours=neighbours,
                          extrapolated=where.extrapolated,
                          nearest_config_distance=where.config_distance,
                          config_spacing=where.config_spacing,
                          nearest_goal_distance=where.goal_distance,
                          goal_spacing=where.goal_spacing, carried_from=carried_from)
