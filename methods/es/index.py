"""One ES table's lookup index: per row (object) its mean configuration, per cell (row, goal)
its best entry, as numpy arrays, so a lookup scans the rows and one pair of rows' goals only.

`PrimitiveDB` builds it from SQLite on the table's first lookup and keeps it current on every
put and delete under its write lock, so a restarted store rebuilds it from the file. It answers
as `lookup.interpolate` does over the same entries in the store's list order (created_at,
id): the same row means (summed in that order), the same best cell (highest f, the first on
ties), the same neighbours at equal distances (the first row or goal in that order wins),
hence the same `Reach`. Each hand the table's entries were learned on has its own rows
(`_HandIndex`); a lookup reads one of them (lookup.py's `choose_hand`).

The row scan is numpy, not scipy's cKDTree: 16-D rows of 1,000 objects scan in ~50 us (a tree
query: ~20 us, both far under a bus round trip), a tree must be rebuilt after writes (45 ms at
100,000 rows), and its own distance arithmetic could order near-equal rows unlike
`interpolate`. The scan grows with the objects, not the entries: ~6 ms at 100,000 objects.
"""

from __future__ import annotations

import sys
import threading
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from methods.es.lookup import (
    Cell,
    Reach,
    blend,
    check_dimensions,
    choose_hand,
    hand_key,
    no_entries,
    pair_weights,
    reach,
)
from schemas.es import EsPrimitiveData, HandSpec
from schemas.es_lookup import EsLookupAnswer
from schemas.store import Primitive

Goal = tuple[float, ...]
Order = tuple[float, str]
"""(created_at, id): where an entry comes in the store's list order."""


@dataclass(frozen=True, slots=True)
class _Entry:
    """What the index keeps of one ES primitive."""

    id: str
    order: Order
    hand: str
    """`lookup.hand_key` of the hand it was learned on."""
    row: str
    hand_config: np.ndarray
    goal: Goal
    command: np.ndarray
    f: float


def _entry(primitive: Primitive) -> _Entry:
    data = primitive.data
    if not isinstance(data, EsPrimitiveData):
        raise TypeError(f"primitive {primitive.id!r} is a {primitive.kind!r}, not an 'es'")
    row = sys.intern(data.object.model_dump_json())  # one string per object, not per entry
    return _Entry(primitive.id, (primitive.provenance.created_at, primitive.id),
                  sys.intern(hand_key(data.hand)), row,
                  np.asarray(data.hand_config, dtype=float), tuple(data.goal),
                  np.asarray(data.command, dtype=float), data.f)


class _Row:
    """One prototype object's entries, and what a lookup reads of them (see `refresh`)."""

    def __init__(self) -> None:
        self.entries: dict[str, _Entry] = {}
        self.slot = -1
        self.first: Order = (0.0, "")
        self.mean = np.empty(0)
        self.best: dict[Goal, _Entry] = {}
        self.goal_keys: list[Goal] = []
        self.goal_first: list[Order] = []
        self.goals = np.empty((0, 0))

    def refresh(self) -> None:
        """Recompute from the entries in list order, as `interpolate` reads them: the row's
        first order and mean configuration, and per goal its first order and best entry."""
        ordered = sorted(self.entries.values(), key=lambda e: e.order)
        self.first = ordered[0].order
        self.mean = np.mean([e.hand_config for e in ordered], axis=0)
        best: dict[Goal, _Entry] = {}
        first: list[Order] = []
        for e in ordered:
            held = best.get(e.goal)
            if held is None:
                first.append(e.order)
                best[e.goal] = e
            elif e.f > held.f:
                best[e.goal] = e
        self.best, self.goal_keys, self.goal_first = best, list(best), first
        self.goals = np.asarray(self.goal_keys)


def _ties(distances: np.ndarray, k: int) -> np.ndarray:
    """Indices of the `k` smallest distances and of every other one equal to the k-th."""
    if distances.size <= k:
        return np.arange(distances.size)
    return np.flatnonzero(distances <= np.partition(distances, k - 1)[k - 1])


class EsTableIndex:
    """The lookup index of one ES table, one `_HandIndex` per hand its entries were learned on
    (lookup.py: a query reads its own hand's, or carries another's); every method is safe
    from any thread."""

    def __init__(self, table: str, primitives: Iterable[Primitive] = ()) -> None:
        self.table = table
        self._lock = threading.Lock()
        self._hands: dict[str, _HandIndex] = {}
        self._hand_of: dict[str, str] = {}
        """The hand key of each entry, by primitive id."""
        for p in primitives:
            self._put(_entry(p))

    def __len__(self) -> int:
        return len(self._hand_of)

    def put(self, primitive: Primitive) -> None:
        """Add an ES primitive of this table, or replace the entry of the same id."""
        entry = _entry(primitive)
        with self._lock:
            self._discard(entry.id)
            self._put(entry)

    def discard(self, primitive_id: str) -> None:
        """Forget an entry (deleted, or moved to another table); unknown ids are ignored."""
        with self._lock:
            self._discard(primitive_id)

    def lookup(self, hand_config: Sequence[float], goal: Sequence[float],
               hand: HandSpec | None = None) -> EsLookupAnswer:
        """Section 2.2's x* for configuration j_m and goal g* measured on `hand` (None: the
        table's only hand), or the command carried from the table's other hand; raises
        `LookupFailed` as `interpolate` does (and NOT_FOUND naming `table` when it is empty)."""
        with self._lock:
            if not self._hand_of:
                raise no_entries(self.table)
            key, carried = choose_hand(self.table, self._hands, hand)
            if carried:
                cells, where = self._hands[key].carry(goal)
                return blend(cells, where, carried_from=HandSpec.model_validate_json(key))
            cells, where = self._hands[key].lookup(hand_config, goal)
        return blend(cells, where)

    def _put(self, entry: _Entry) -> None:
        self._hand_of[entry.id] = entry.hand
        self._hands.setdefault(entry.hand, _HandIndex()).put(entry)

    def _discard(self, primitive_id: str) -> None:
        key = self._hand_of.pop(primitive_id, None)
        if key is None:
            return
        hand = self._hands[key]
        hand.discard(primitive_id)
        if not hand.entries:
            del self._hands[key]


class _HandIndex:
    """The entries of one hand in a table: rows, their mean configurations and best cells."""

    def __init__(self) -> None:
        self.entries: dict[str, _Entry] = {}
        self._rows: dict[str, _Row] = {}
        self._lengths: tuple[Counter[int], Counter[int], Counter[int]] = (
            Counter(), Counter(), Counter())
        """How many entries have each hand_config, command and goal length."""
        self._stale: set[_Row] = set()
        self._order: list[_Row] = []
        self._matrix = np.empty((0, 0))
        self._reshaped = True

    def lookup(self, hand_config: Sequence[float], goal: Sequence[float]
               ) -> tuple[list[Cell], Reach]:
        """The cells and reach of section 2.2's lookup among this hand's entries."""
        check_dimensions(*self._lengths, hand_config, goal)
        self._refresh(len(hand_config))
        return self._block(np.asarray(hand_config, dtype=float), np.asarray(goal, dtype=float))

    def carry(self, goal: Sequence[float]) -> tuple[list[Cell], Reach]:
        """The cells and reach of `lookup.carry` over this hand's entries: the two goals
        nearest g* (first seen first on ties), each goal's weight shared by the rows holding it."""
        check_dimensions(*self._lengths, None, goal)
        (j_dim,) = self._lengths[0]
        self._refresh(j_dim)
        first: dict[Goal, Order] = {}
        for row in self._order:
            for key, order in zip(row.goal_keys, row.goal_first, strict=True):
                if key not in first or order < first[key]:
                    first[key] = order
        goals = sorted(first, key=first.__getitem__)
        goal_d = np.linalg.norm(np.asarray(goals) - np.asarray(goal, dtype=float), axis=1)
        near = np.argsort(goal_d, kind="stable")[:2]
        rows = sorted(self._order, key=lambda r: r.first)
        cells: list[Cell] = []
        for gi, gw in zip(near, pair_weights(goal_d[near]), strict=True):
            holders = [r.best[goals[gi]] for r in rows if goals[gi] in r.best]
            cells += [Cell(e.id, e.command, 0.0, float(goal_d[gi]), float(gw) / len(holders))
                      for e in holders]
        return cells, reach(np.zeros((1, 1)), np.zeros(1), np.asarray(goals)[near], goal_d[near])

    def put(self, entry: _Entry) -> None:
        """Add an entry (its id not held)."""
        self.entries[entry.id] = entry
        self._count(entry, 1)
        row = self._rows.get(entry.row)
        if row is None:
            row = self._rows[entry.row] = _Row()
            self._reshaped = True
        row.entries[entry.id] = entry
        self._stale.add(row)

    def discard(self, primitive_id: str) -> None:
        """Forget an entry; unknown ids are ignored."""
        entry = self.entries.pop(primitive_id, None)
        if entry is None:
            return
        self._count(entry, -1)
        row = self._rows[entry.row]
        del row.entries[primitive_id]
        if row.entries:
            self._stale.add(row)
        else:
            del self._rows[entry.row]
            self._stale.discard(row)
            self._reshaped = True

    def _count(self, entry: _Entry, step: int) -> None:
        lengths = (len(entry.hand_config), len(entry.command), len(entry.goal))
        for counter, n in zip(self._lengths, lengths, strict=True):
            counter[n] += step
            if not counter[n]:
                del counter[n]

    def _refresh(self, j_dim: int) -> None:
        """Recompute the rows written since the last lookup, and their lines of the row matrix
        (all of it when rows came or went, or the table's configurations changed length)."""
        for row in self._stale:
            row.refresh()
        if self._reshaped or self._matrix.shape[1] != j_dim:
            self._order = list(self._rows.values())
            for slot, row in enumerate(self._order):
                row.slot = slot
            self._matrix = np.array([row.mean for row in self._order])
            self._reshaped = False
        else:
            for row in self._stale:
                self._matrix[row.slot] = row.mean
        self._stale.clear()

    def _block(self, j: np.ndarray, g: np.ndarray) -> tuple[list[Cell], Reach]:
        """The present cells of the 2 x 2 block around (j, g), with their distances and
        unnormalised weights, in `interpolate`'s order; and the query's reach."""
        row_d = np.linalg.norm(self._matrix - j, axis=1)
        near = sorted(_ties(row_d, 2).tolist(),
                      key=lambda i: (row_d[i], self._order[i].first))[:2]
        rows = [self._order[i] for i in near]
        pool = np.concatenate([np.linalg.norm(r.goals - g, axis=1) for r in rows])
        n_first = len(rows[0].goal_keys)
        candidates = []
        for k in _ties(pool, 3).tolist():  # a goal is in both rows at most: 3 hold 2 goals
            row, i = (rows[0], k) if k < n_first else (rows[1], k - n_first)
            candidates.append((pool[k], row.goal_first[i], row.goal_keys[i]))
        candidates.sort(key=lambda c: (c[0], c[1]))
        goals: list[tuple[Goal, float]] = []
        for dg, _, goal in candidates:
            if len(goals) < 2 and all(goal != seen for seen, _ in goals):
                goals.append((goal, dg))
        goal_w = pair_weights(np.array([dg for _, dg in goals]))
        cells = []
        for ri, rw in zip(near, pair_weights(row_d[near]), strict=True):
            for (goal, dg), gw in zip(goals, goal_w, strict=True):
                e = self._order[ri].best.get(goal)
                if e is not None:
                    cells.append(Cell(e.id, e.command, float(row_d[ri]), float(dg),
                                      float(rw * gw)))
        where = reach(self._matrix[near], row_d[near], np.asarray([goal for goal, _ in goals]),
                      np.array([dg for _, dg in goals]))
        return cells, where
