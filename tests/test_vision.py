"""Vision of the novelty scene (paper 002, section 2.2) on rendered images only: polygons, poses,
LEDs and the Hu-moment shape memory; the simulator's true poses only score it."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from methods.shapes.identity import (
    MEASURES,
    hu_distance,
    hu_invariants,
    match_shape,
    outline_signature,
    shape_distance,
)
from scenes.push_world import PARK_POSE, face_plane_y_mm, tip_plane_y_mm
from schemas.novelty import SHAPES, ObjectPose, PushWorld
from workers.executors.novelty import Scene
from workers.vision.contours import find_led, find_polygon, rotation_between

WORLD = PushWorld(image_width=320, image_height=240)
POSE_TOL_MM = 1.0
POSE_TOL_DEG = 2.0
"""Stated tolerance of the pose from the image (probe: < 0.6 mm and < 1.5 deg at 320x240)."""


@pytest.fixture(scope="module")
def scenes() -> dict[str, Scene]:
    return {name: Scene.build(WORLD, SHAPES[name]) for name in ("block", "triangle", "pentagon")}


def look(scene: Scene, pose: ObjectPose):
    """Place the object (in the air: no physics is stepped) and find its polygon."""
    scene.sim.reset(PARK_POSE, pose)
    return find_polygon(scene.render(), scene.camera, face_plane_y_mm(scene.sim.shape))


def test_rendered_block_is_a_four_vertex_polygon_in_table1_order(scenes):
    poly = look(scenes["block"], ObjectPose(x_mm=10, z_mm=19, theta_deg=0))
    assert poly is not None and len(poly.px) == 4
    u, v = poly.px[:, 0], poly.px[:, 1]
    # Table 1's order: 0 bottom-right, 1 top-right, 2 top-left, 3 bottom-left (v grows down).
    assert u[0] > u[2] and u[1] > u[3] and v[0] > v[1] and v[3] > v[2]


@pytest.mark.parametrize("name", ["block", "triangle", "pentagon"])
def test_pose_from_image_is_within_tolerance_of_true_pose(scenes, name):
    rng = np.random.default_rng(3)
    n = len(SHAPES[name].polygon_mm)
    period = 360.0 / n
    for _ in range(6):
        true = ObjectPose(x_mm=rng.uniform(-60, 60), z_mm=rng.uniform(25, 60),
                          theta_deg=rng.uniform(-180, 180))
        poly = look(scenes[name], true)
        assert poly is not None and len(poly.px) == n
        err_mm = np.hypot(*(poly.centroid_mm - [true.x_mm, true.z_mm]))
        err_deg = (poly.orientation_deg - true.theta_deg + period / 2) % period - period / 2
        assert err_mm < POSE_TOL_MM, (true, poly.centroid_mm)
        assert abs(err_deg) < POSE_TOL_DEG, (true, poly.orientation_deg)


def test_rotation_between_frames_tracks_the_true_turn(scenes):
    a = look(scenes["block"], ObjectPose(x_mm=0, z_mm=40, theta_deg=10))
    b = look(scenes["block"], ObjectPose(x_mm=5, z_mm=38, theta_deg=-25))
    assert rotation_between(a.mm, b.mm) == pytest.approx(-35, abs=2.0)


def test_triangle_is_told_from_block_and_block_recognised_in_new_pose(scenes):
    block = look(scenes["block"], ObjectPose(x_mm=0, z_mm=19, theta_deg=0))
    block2 = look(scenes["block"], ObjectPose(x_mm=-40, z_mm=50, theta_deg=63))
    tri = look(scenes["triangle"], ObjectPose(x_mm=20, z_mm=30, theta_deg=17))
    memory = [("shape-0", block.px)]
    assert match_shape(block2.px, memory).key == "shape-0"
    new = match_shape(tri.px, memory)
    # Another vertex count is a new shape, but the block is still named as the nearest.
    assert new.key is None and new.nearest == "shape-0"
    assert new.distance == pytest.approx(shape_distance(tri.px, block.px)) and new.signature is None
    # Eq. 1 alone separates these two: the block's own spread is far below the triangle's.
    assert shape_distance(block.px, block2.px, "i1") < 0.02 < 0.05 < shape_distance(
        tri.px, block.px, "i1")


def test_corners_are_refined_to_the_true_angles(scenes):
    """Sub-pixel corners: a pentagon's interior angles read 108 deg at any turn."""
    rng = np.random.default_rng(5)
    for _ in range(4):
        poly = look(scenes["pentagon"], ObjectPose(x_mm=rng.uniform(-50, 50), z_mm=40,
                                                   theta_deg=rng.uniform(-180, 180)))
        angles, sides = outline_signature(poly.px)
        assert np.abs(angles - 108.0).max() < 2.5, angles
        assert np.abs(sides - 0.2).max() < 0.01, sides


@pytest.mark.parametrize("measure", [m for m in MEASURES if m != "paper"])
def test_hu_distance_on_invariants_equals_matchshapes(scenes, measure):
    a = look(scenes["pentagon"], ObjectPose(x_mm=0, z_mm=30, theta_deg=5))
    b = look(scenes["block"], ObjectPose(x_mm=0, z_mm=30, theta_deg=40))
    method = {"i1": cv2.CONTOURS_MATCH_I1, "i2": cv2.CONTOURS_MATCH_I2,
              "i3": cv2.CONTOURS_MATCH_I3}[measure]
    expected = cv2.matchShapes(a.px.astype(np.float32).reshape(-1, 1, 2),
                               b.px.astype(np.float32).reshape(-1, 1, 2), method, 0.0)
    assert hu_distance(hu_invariants(a.px), hu_invariants(b.px), measure) == pytest.approx(
        expected, rel=1e-6)


def test_paper_measure_is_eq1_as_printed():
    """Eq. 1 as printed: the sum over the invariants OpenCV keeps of |m_A - m_B| / |m_A|, where
    I3 takes their max; A is the current shape, so the measure is not symmetric."""
    hu_a = np.array([0.2, 0.01, 1e-3, 1e-4, 1e-9, 2e-5, -3e-4])
    hu_b = np.array([0.25, 0.02, 2e-3, 1e-4, 1e-8, 1e-6, 3e-4])
    m_a = np.sign(hu_a) * np.log10(np.abs(hu_a))
    m_b = np.sign(hu_b) * np.log10(np.abs(hu_b))
    kept = [0, 1, 2, 3, 6]  # h5 and h6 are under 1e-5 in one of the two shapes
    terms = np.abs(m_a[kept] - m_b[kept]) / np.abs(m_a[kept])
    assert hu_distance(hu_a, hu_b, "paper") == pytest.approx(terms.sum())
    assert hu_distance(hu_a, hu_b, "i3") == pytest.approx(terms.max())
    assert hu_distance(hu_b, hu_a, "paper") != pytest.approx(terms.sum())


def test_tip_led_is_found_where_the_fingertip_is(scenes):
    scene = scenes["block"]
    scene.sim.reset((-0.5, 0.6, 0.6), ObjectPose(x_mm=60, z_mm=19))
    led = find_led(scene.render(), "tip")
    x, _, z = scene.sim.led_world_mm(scene.sim.tip_led)
    true = scene.camera.project([(x, z)], tip_plane_y_mm(WORLD))[0]
    assert led is not None and math.dist(led, true) < 1.0
