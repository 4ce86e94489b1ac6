"""Eq. 3's C, "the number of times a similar movement has occurred", counted per object or per
primitive (paper 002, section 2.3): where the two readings part, and which of them the paper's
own Tables 1 and 3 fit."""

from __future__ import annotations

import numpy as np
import pytest

from methods.novelty.rules import (
    INITIAL_FACE_NOVELTY,
    PushPrimitive,
    object_novelty,
    record_movement,
    similar_movements,
    update_face_novelty,
)
from schemas.novelty import NoveltyExploreJob

ORIGIN = {"x_mm": 0.0, "z_mm": 19.0, "theta_deg": 0.0}
SLIDE = np.array([1.0, 0.0, 0.0])
TIP = np.array([0.6, 0.0, -0.8])  # m = 0.6 with the slide: another primitive (eq. 12)


def _move(prims: list[PushPrimitive], q: np.ndarray, face: int, per: str):
    return record_movement(prims, q, face, 0.5, ORIGIN, (30.0, 0.0), 0.0, per=per)


@pytest.mark.parametrize("per", ["primitive", "object"])
def test_the_count_is_the_shapes_similar_movements_or_the_primitives(per):
    prims: list[PushPrimitive] = []
    assert _move(prims, SLIDE, 2, per) == ("new_primitive", 0, 0)
    assert _move(prims, SLIDE, 2, per) == ("similar", 0, 1)
    assert _move(prims, SLIDE, 2, per) == ("similar", 0, 2)
    assert _move(prims, TIP, 2, per) == ("new_primitive", 1, 0)
    evaluation, index, c = _move(prims, TIP, 2, per)  # the tip seen a second time
    assert (evaluation, index) == ("similar", 1)
    # per primitive: the tip's one earlier point; per object: the slide's two repeats as well
    assert c == {"primitive": 1, "object": 3}[per]
    assert similar_movements(prims, 1, per) == c
    assert similar_movements(prims, 0, "primitive") == 2
    f = update_face_novelty(0.5, evaluation, c)
    assert f == pytest.approx({"primitive": 0.5 - 0.01 + 0.05, "object": 0.5 - 0.09 + 0.05}[per])


def test_a_similar_movement_on_another_face_counts_for_the_object():
    prims: list[PushPrimitive] = []
    for q, face in [(SLIDE, 2), (SLIDE, 2), (SLIDE, 1)]:
        _move(prims, q, face, "object")
    assert _move(prims, SLIDE, 1, "object") == ("similar", 1, 2)
    assert similar_movements(prims, 1, "primitive") == 1


TABLE3_ORDER = [0] * 6 + [1] * 3 + [2] + [1] * 2 + [3] * 2
"""Table 3's 14 target points (primitives 0-2 on face 2, primitive 3 on face 1) in an order the
paper's run could have taken: each push on a face not yet boring (< 0.1)."""
TABLE1_NOVELTY = [0.5, 0.0, 0.0, 0.5]
DIRECTION = {0: TIP, 1: SLIDE, 2: np.array([0.0, 0.6, -0.8]), 3: SLIDE}
FACE = {0: 2, 1: 2, 2: 2, 3: 1}


def _replay(per: str) -> tuple[list[float], list[float]]:
    """Face novelty after Table 3's pushes, and eq. 2 over the block's four faces after each."""
    prims: list[PushPrimitive] = []
    f = [INITIAL_FACE_NOVELTY] * 4
    novelty = []
    for k in TABLE3_ORDER:
        face = FACE[k]
        assert f[face] >= 0.1  # the face is not boring yet
        evaluation, index, c = _move(prims, DIRECTION[k], face, per)
        assert index == k
        f[face] = update_face_novelty(f[face], evaluation, c)
        novelty.append(object_novelty(f))
    return f, novelty


def test_table3_counted_per_object_ends_as_table1_and_per_primitive_cannot():
    f, novelty = _replay("object")
    assert f == pytest.approx(TABLE1_NOVELTY, abs=0.05)
    assert f[1] == pytest.approx(0.05)  # its repeat came 10th: 1.0 - 0.01 * 10**2 + 0.05
    boredom = NoveltyExploreJob(som_id="s").object_boredom
    assert novelty[-1] < boredom <= min(novelty[:-1])  # bored at the 14th trial, not before
    f, novelty = _replay("primitive")
    # face 1: a new primitive (0.5 + 0.5) and one repeat (C = 1, +0.04), in any order: 1.0
    assert f[1] == 1.0 and f[2] > 0.1 and novelty[-1] > boredom


def test_the_default_counts_per_object():
    assert NoveltyExploreJob(som_id="s").similar_count == "object"
    with pytest.raises(ValueError, match="similar_count"):
        NoveltyExploreJob(som_id="s", similar_count="face")
