"""Section 3.1's insertion task: the scripted operator's choices and whole episodes in MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

from dexlab.reproduce.insertion import KEY_STEPS, PRIMITIVES, Operator, insert
from schemas.es import FixtureSpec, NoiseSpec

QUIET = NoiseSpec(pose_mm=0, pose_deg=0, force_n=0, hysteresis=0)

UNIT = {name: np.eye(8)[k].tolist() for k, name in enumerate(PRIMITIVES)}
"""Stand-in commands for the choice tests: key k is the k-th unit vector."""

HAND_MADE = {"+x": [0.03, 0, 0, 0.03, 0, 0], "-x": [-0.03, 0, 0, -0.03, 0, 0],
             "+z": [0, 0, 0.05, 0, 0, 0.05], "-z": [0, 0, -0.05, 0, 0, -0.05]}
"""Both virtual fingers abducting (x) or straightening their distal joints (z)."""
HAND_MADE_SIZES = {"+x": 2.9, "-x": 2.9, "+z": 4.7, "-z": 4.4}
"""What they move the 40 mm hex peg from the grasp (mm, measured noise-free)."""


def test_operator_corrects_the_largest_error_first_and_scales_down_near_the_goal() -> None:
    op = Operator(UNIT, tol_mm=0.4, tol_deg=2.0)
    move = op.choose(np.array([0.3, -2.0, -4.0, 1.0]), blocked=False)
    assert move.key == "+y", "dy is 5 tolerances out, dx and yaw under one"
    assert move.scale == pytest.approx(0.8 * KEY_STEPS["y"] / 10.0), "2 mm of a 2.5 mm press"
    assert move.command == pytest.approx((move.scale * np.eye(8)[2]).tolist())
    assert op.choose(np.array([0.0, 0.0, -4.0, -9.0]), blocked=False).key == "+yaw"
    aligned = op.choose(np.array([0.1, -0.2, -4.0, 0.5]), blocked=False)
    assert aligned.key == "-z" and aligned.scale == pytest.approx(KEY_STEPS["z"] / 10.0)
    inside = op.choose(np.array([0.9, 0.0, 2.0, 3.0]), blocked=False)
    assert inside.key == "-z", "past the rim the hole guides the peg"


def test_a_blocked_peg_is_lifted_and_the_tolerance_tightened() -> None:
    op = Operator(UNIT, tol_mm=0.4)
    assert op.choose(np.array([0.3, 0.0, -0.2, 0.0]), blocked=False).key == "-z"
    assert op.choose(np.array([0.3, 0.0, -0.2, 0.0]), blocked=True).key == "+z"
    again = op.choose(np.array([0.3, 0.0, -3.0, 0.0]), blocked=False)
    assert again.key == "-x", "0.3 mm is now out of the halved 0.2 mm tolerance"
    assert again.scale == pytest.approx(op.min_scale * KEY_STEPS["x"] / 10.0)


def test_hand_made_primitives_insert_an_offset_peg_in_a_few_moves() -> None:
    op = Operator(HAND_MADE, HAND_MADE_SIZES, tol_mm=1.0)
    episode = insert(FixtureSpec(offset_mm=(2.5, 0.0)), op, max_moves=10, seed=0, noise=QUIET)
    assert episode.outcome == "inserted", episode
    keys = [m.key for m in episode.moves]
    assert keys[0] == "+x", "the hole is 2.5 mm along +x of the peg"
    assert keys[-1] == "-z" and len(keys) <= 6
    start, end = episode.true[0], episode.true[-1]
    assert start[0] == pytest.approx(-2.5, abs=0.3) and abs(end[0]) < 1.0
    assert end[2] >= 5.0 and start[2] < 0.0


def test_an_operator_without_the_primitive_it_needs_fails_with_a_reason() -> None:
    lowering_only = Operator({"-z": HAND_MADE["-z"]}, {"-z": 4.4})
    episode = insert(FixtureSpec(offset_mm=(2.5, 0.0)), lowering_only, max_moves=10, seed=0)
    assert episode.outcome == "no primitive +x" and not episode.inserted
    assert episode.moves == [] and len(episode.true) == 1, "it fails before pressing anything"
    nothing = insert(FixtureSpec(), Operator({}, tol_mm=1.0), max_moves=10, seed=0, noise=QUIET)
    assert nothing.outcome == "no primitive -z" and not nothing.inserted, "aligned: it lowers"
