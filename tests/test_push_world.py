"""The side-view pushing world (paper 002, section 3): the finger just touches the mat, a high
push tips the block, a low push slides it, and a push is deterministic."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from methods.novelty.som import som_map, train_som
from scenes.push_world import PushWorldSim, base_height_mm
from schemas.novelty import (
    SHAPES,
    NoveltyPushRequest,
    ObjectPose,
    PushWorld,
    SomBabbleRequest,
    SomMap,
)
from workers.executors.novelty import NoveltyPushExecutor, SomBabbleExecutor

WORLD = PushWorld(image_width=320, image_height=240)


@pytest.fixture(scope="module")
def som_right():
    """A map for pushes to the right (curl +1), babbled and trained here."""
    rng = np.random.default_rng(0)
    n = 500
    poses = [(float(a), float(f), float(f)) for a, f in
             zip(rng.uniform(-1.3, 1.3, n), rng.uniform(0, 1.66, n), strict=True)]
    res = SomBabbleExecutor().run(SomBabbleRequest(world=WORLD, joints=poses))
    seen = [(t, q) for t, q in zip(res.tip_px, res.joints, strict=True) if t is not None]
    w_px, w_q = train_som(np.array([t for t, _ in seen]), np.array([q for _, q in seen]),
                          16, 16, 30, np.random.default_rng(1))
    return som_map(w_px, w_q, 16, 16)


def test_fully_extended_finger_just_touches_the_mat():
    sim = PushWorldSim(WORLD, None)
    sim.reset((0.0, 0.0, 0.0), None)
    tip_bottom = sim.data.geom_xpos[sim.model.geom("tip").id][2] * 1000 - WORLD.tip_radius_mm
    assert abs(tip_bottom) < 0.1
    assert base_height_mm(WORLD) == pytest.approx(sum(WORLD.link_mm) + WORLD.tip_radius_mm)
    sim.reset((0.0, 0.6, 0.6), None)
    mujoco.mj_forward(sim.model, sim.data)
    assert sim.data.geom_xpos[sim.model.geom("tip").id][2] * 1000 > 20


def push(som, ratio: float, x: float = -15.0):
    req = NoveltyPushRequest(world=WORLD, shape=SHAPES["block"],
                             start=ObjectPose(x_mm=x, z_mm=19.5, theta_deg=0), face=2,
                             ratio=ratio, som=som)
    return NoveltyPushExecutor().run(req)


def test_high_push_tips_the_block_over(som_right):
    r = push(som_right, 0.2)  # face 2 runs top-left -> bottom-left: 0.2 is high on the face
    assert r.moved and abs(r.rotation_deg + 90) < 5
    assert abs(r.true_end.theta_deg + 90) < 5 and r.true_end.x_mm > r.true_start.x_mm
    assert r.after.pose.z_mm < r.before.pose.z_mm - 3  # lying, its centroid is lower


def test_low_push_slides_the_block(som_right):
    r = push(som_right, 0.7, x=-5.0)  # 11 mm up the face: below w / (2 mu) = 19 mm
    assert r.moved and abs(r.rotation_deg) < 5 and abs(r.true_end.theta_deg) < 5
    assert r.true_end.x_mm - r.true_start.x_mm > 20
    assert r.after.pose.x_mm - r.before.pose.x_mm == pytest.approx(
        r.true_end.x_mm - r.true_start.x_mm, abs=1.5)


def test_push_out_of_reach_moves_nothing():
    # A map whose only nodes sit far from the block: the start point is out of reach.
    far = SomMap(rows=2, cols=2, px=[(5, 5), (6, 5), (5, 6), (6, 6)],
                 q=[(0, 0, 0)] * 4, reach_px=3)
    req = NoveltyPushRequest(world=WORLD, shape=SHAPES["block"], start=ObjectPose(), face=2,
                             ratio=0.5, som=far)
    r = NoveltyPushExecutor().run(req)
    assert r.outcome == "unreachable" and not r.moved


def test_push_is_deterministic(som_right):
    a, b = push(som_right, 0.3, x=-5.0), push(som_right, 0.3, x=-5.0)
    assert a.model_dump(exclude={"wall_s"}) == b.model_dump(exclude={"wall_s"})
    assert math.isfinite(a.true_end.x_mm)


def test_push_on_a_block_too_heavy_to_move_reaches_the_target_with_no_movement(som_right):
    heavy = SHAPES["block"].model_copy(update={"density_g_cm3": 20.0})
    req = NoveltyPushRequest(world=WORLD, shape=heavy, start=ObjectPose(x_mm=-5, z_mm=19.5),
                             face=2, ratio=0.7, som=som_right)
    r = NoveltyPushExecutor().run(req)
    assert r.outcome == "no_movement" and not r.moved
    assert abs(r.true_end.x_mm - r.true_start.x_mm) < 1.0
