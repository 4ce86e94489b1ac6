"""Concave novelty objects (issue 25, item 5): any simple polygon is a shape, split into convex
parts for MuJoCo with the whole prism's mass and inertia, seen by the camera as its outline (not
its hull), pushed only where the fingertip can come in, and explored through the real bus; a
self-intersecting outline is refused at submit naming `polygon_mm`."""

from __future__ import annotations

import json
import math

import cv2
import mujoco
import numpy as np
import pytest
from pydantic import ValidationError

from client import Client, DexlabError
from methods.novelty.faces import approach_clear, blocked_faces
from methods.novelty.rules import resting_pose
from methods.shapes.identity import match_shape, outline_signature
from orchestrator.learners.som_calibrate import SomCalibrateLearner
from orchestrator.local import run_local
from scenes import push_world
from scenes.convex_parts import convex_parts, is_convex, triangulate
from schemas.errors import Error, ErrorCode
from schemas.jobs import JobState
from schemas.novelty import (
    NoveltyExploreJob,
    NoveltyPushRequest,
    ObjectPose,
    PushPrimitivesQuery,
    PushWorld,
    ShapeSpec,
    SomCalibrateJob,
)
from schemas.polygons import orient, polygon_problem, signed_area
from schemas.store import Primitive, Provenance
from workers.executors.novelty import NoveltyPushExecutor, SomBabbleExecutor

L_MM = [(0.0, 0.0), (40.0, 0.0), (40.0, 12.0), (14.0, 12.0), (14.0, 36.0), (0.0, 36.0)]
U_MM = [(0.0, 0.0), (40.0, 0.0), (40.0, 30.0), (30.0, 30.0), (30.0, 10.0), (10.0, 10.0),
        (10.0, 30.0), (0.0, 30.0)]
COMB_MM = [(0.0, 0.0), (50.0, 0.0), (50.0, 30.0), (42.0, 30.0), (42.0, 10.0), (34.0, 10.0),
           (34.0, 30.0), (26.0, 30.0), (26.0, 10.0), (18.0, 10.0), (18.0, 30.0), (10.0, 30.0),
           (10.0, 10.0), (0.0, 10.0)]
"""Three teeth (8 mm wide) with 8 mm slots between them: narrower than the 12 mm fingertip."""
SQUARE_MM = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]
BOW_TIE_MM = [(0.0, 0.0), (30.0, 30.0), (30.0, 0.0), (0.0, 30.0)]
L_SHAPE = ShapeSpec(name="L", polygon_mm=L_MM)


def hull_area(points: list[tuple[float, float]]) -> float:
    """The area of the points' convex hull."""
    return float(cv2.contourArea(cv2.convexHull(np.asarray(points, dtype=np.float32))))


# -- the wire contract --------------------------------------------------------------------
@pytest.mark.parametrize("polygon", [L_MM, U_MM, COMB_MM, SQUARE_MM])
def test_simple_polygons_convex_or_not_are_shapes(polygon):
    assert ShapeSpec(name="s", polygon_mm=polygon).polygon_mm == polygon


@pytest.mark.parametrize(("polygon", "problem"), [
    (BOW_TIE_MM, "sides 0 and 2 cross or touch; give a simple polygon (no self-intersections)"),
    (L_MM[::-1], "the vertices run clockwise; list them counter-clockwise (x right, z up)"),
    ([(0, 0), (20, 0), (20, 20), (0, 0), (0, 20)],
     "vertices 0 and 3 are the same point; give each corner once"),
    ([(0, 0), (10, 0), (20, 0), (20, 20)],
     "vertex 1 lies on the straight line through its neighbours; drop it (a side is one face)"),
    ([(0, 0), (30, 0), (30, 30), (20, 30), (15, 0), (0, 30)],  # a corner on the bottom side
     "sides 0 and 3 cross or touch; give a simple polygon (no self-intersections)"),
])
def test_outlines_that_are_not_simple_and_counter_clockwise_say_why(polygon, problem):
    assert polygon_problem(polygon) == problem
    with pytest.raises(ValidationError) as err:
        NoveltyExploreJob(som_id="s", objects=[{"polygon_mm": polygon}])
    error = Error.from_validation(err.value, NoveltyExploreJob)
    assert error.field == "objects.0.polygon_mm"
    assert error.message == f"objects.0.polygon_mm: {problem}"


# -- the convex decomposition -------------------------------------------------------------
@pytest.mark.parametrize(("polygon", "pieces"), [(L_MM, 2), (U_MM, 3), (COMB_MM, 4),
                                                 (SQUARE_MM, 1)])
def test_convex_parts_tile_the_polygon(polygon, pieces):
    triangles = triangulate(polygon)
    assert len(triangles) == len(polygon) - 2
    assert sum(signed_area([polygon[i] for i in t]) for t in triangles) == pytest.approx(
        signed_area(polygon))
    parts = convex_parts(polygon)
    assert len(parts) == pieces
    assert sum(signed_area([polygon[i] for i in p]) for p in parts) == pytest.approx(
        signed_area(polygon))
    for part in parts:
        pts = [polygon[i] for i in part]
        assert is_convex(pts) and signed_area(pts) > 0
    assert set().union(*map(set, parts)) == set(range(len(polygon)))


def test_a_convex_polygon_stays_one_part_and_a_triangle_is_itself():
    hexagon = [(20 * math.cos(k * math.pi / 3), 20 * math.sin(k * math.pi / 3)) for k in range(6)]
    assert convex_parts(hexagon) == [list(range(6))]
    assert triangulate([(0, 0), (10, 0), (0, 10)]) == [(0, 1, 2)]


def test_random_star_polygons_split_into_convex_parts_that_keep_the_area():
    """Random radii at sorted angles: simple, mostly concave outlines of 5-24 corners."""
    rng = np.random.default_rng(7)
    tried = 0
    for _ in range(60):
        n = int(rng.integers(5, 25))
        angles = np.sort(rng.uniform(0, 2 * math.pi, n))
        radii = rng.uniform(5, 40, n)
        polygon = [(float(r * math.cos(t)), float(r * math.sin(t)))
                   for r, t in zip(radii, angles, strict=True)]
        if polygon_problem(polygon) is not None:
            continue
        tried += 1
        assert not is_convex(polygon)
        parts = convex_parts(polygon)
        assert len(parts) <= len(polygon) - 2
        assert sum(signed_area([polygon[i] for i in p]) for p in parts) == pytest.approx(
            signed_area(polygon))
        assert all(is_convex([polygon[i] for i in p], 1e-6) for p in parts)
    assert tried >= 50  # (58 of the 60 draws are simple)


def test_ear_clipping_never_cuts_across_a_reflex_vertex():
    """An arrowhead: vertex 0 is convex, but its triangle (3, 0, 1) holds the reflex vertex 2,
    so it is no ear; vertex 1 is."""
    arrow = [(0.0, 0.0), (20.0, -20.0), (10.0, 0.0), (20.0, 20.0)]
    assert polygon_problem(arrow) is None and orient(arrow[3], arrow[0], arrow[1]) > 0
    assert triangulate(arrow) == [(0, 1, 2), (0, 2, 3)]
    assert convex_parts(arrow) == [[0, 1, 2], [0, 2, 3]]  # the reflex vertex 2 stays a corner


# -- the MuJoCo object ----------------------------------------------------------------------
def polar_moment_mm4(points: list[tuple[float, float]]) -> float:
    """The polygon's second moment of area about its centroid, Ixx + Izz (mm^4)."""
    p = np.asarray(points, dtype=float)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    a = cross.sum() / 2
    cx = ((p[:, 0] + q[:, 0]) * cross).sum() / (6 * a)
    cz = ((p[:, 1] + q[:, 1]) * cross).sum() / (6 * a)
    ixx = ((p[:, 1] ** 2 + p[:, 1] * q[:, 1] + q[:, 1] ** 2) * cross).sum() / 12 - a * cz ** 2
    izz = ((p[:, 0] ** 2 + p[:, 0] * q[:, 0] + q[:, 0] ** 2) * cross).sum() / 12 - a * cx ** 2
    return float(ixx + izz)


@pytest.mark.parametrize("polygon", [L_MM, U_MM, SQUARE_MM])
def test_the_object_is_one_geom_per_part_with_the_whole_mass_and_inertia(polygon):
    shape = ShapeSpec(name="s", polygon_mm=polygon, density_g_cm3=0.8)
    model = push_world.build_spec(PushWorld(), shape).compile()
    body = model.body(push_world.OBJECT_BODY)
    geoms = np.flatnonzero(model.geom_bodyid == body.id)
    parts = len(convex_parts(polygon))
    assert [model.geom(g).name for g in geoms] == [push_world.object_geom_name(k)
                                                   for k in range(parts)]
    assert model.geom(push_world.OBJECT_GEOM).id == geoms[0] and model.nmesh == parts
    area_mm2 = abs(signed_area(polygon))
    mass_kg = area_mm2 * shape.depth_mm * shape.density_g_cm3 / 1e6
    assert body.mass[0] == pytest.approx(mass_kg) == push_world.shape_mass_g(shape) / 1000
    assert np.allclose(body.ipos, 0.0, atol=1e-9)  # the centroid: the pose's origin
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, body.iquat)
    rot = rot.reshape(3, 3)
    inertia = rot @ np.diag(body.inertia) @ rot.T
    density = shape.density_g_cm3 * 1000.0  # kg/m^3
    i_hinge = density * shape.depth_mm * 1e-3 * polar_moment_mm4(polygon) * 1e-12
    assert inertia[1, 1] == pytest.approx(i_hinge, rel=1e-6)


def test_the_camera_sees_the_l_not_its_hull():
    world = PushWorld()
    executor = NoveltyPushExecutor()
    seen = []
    for face in (0, 5):
        start = ObjectPose(**resting_pose(push_world.centred_polygon(L_SHAPE), face, 0.0))
        result = executor.run(NoveltyPushRequest(world=world, shape=L_SHAPE, start=start,
                                                 record=None))
        assert abs(result.true_start.theta_deg - {0: 0.0, 5: 90.0}[face]) < 1  # resting on it
        outline = result.before.vertices_mm
        assert len(outline) == 6
        area = signed_area(outline)
        assert area == pytest.approx(signed_area(L_MM), rel=0.05)  # the L's 816 mm^2
        assert area < 0.8 * hull_area(L_MM)  # its hull's 1128 mm^2
        angles, _ = outline_signature(np.asarray(result.before.vertices_px))
        assert sorted(np.round(angles / 90).astype(int).tolist()) == [1, 1, 1, 1, 1, 3]
        seen.append(np.asarray(result.before.vertices_px))
    # the L standing and the L on its side are one shape; a fatter L is another
    assert match_shape(seen[1], [("L", seen[0])]).key == "L"
    fat = ShapeSpec(name="fat_L", polygon_mm=[(0, 0), (40, 0), (40, 24), (26, 24), (26, 36),
                                              (0, 36)])
    other = executor.run(NoveltyPushRequest(world=world, shape=fat, start=ObjectPose(z_mm=20),
                                            record=None)).before.vertices_px
    assert len(other) == 6 and match_shape(np.asarray(other), [("L", seen[0])]).key is None


# -- which faces the fingertip can push ----------------------------------------------------
def test_notch_faces_are_pushed_only_where_the_tip_fits():
    world = PushWorld()
    r, approach = world.tip_radius_mm, world.approach_mm
    mid = np.array([0.5])
    # the L's notch (26 x 24 mm) fits the 12 mm tip: every face clear at its middle
    assert [bool(approach_clear(np.asarray(L_MM), j, mid, approach, r)[0])
            for j in range(6)] == [True] * 6
    # ... but not low on the inner wall (face 3 rises from the notch's floor at z 12 to 36 mm):
    # the 6 mm tip clears the floor from z 18 mm, a quarter of the way up
    wall = np.array([0.02, 0.2, 0.3, 0.5, 0.98])
    assert approach_clear(np.asarray(L_MM), 3, wall, approach, r).tolist() == [
        False, False, True, True, True]
    # the comb's two 8 mm slots are too narrow: their walls and floors are blocked everywhere;
    # the step left of the last tooth (faces 11, 12) is open
    assert blocked_faces(np.asarray(COMB_MM), approach, r, (0.05, 0.95)) == [3, 4, 5, 7, 8, 9]
    assert blocked_faces(np.asarray(L_MM), approach, r, (0.05, 0.95)) == []


# -- through the real bus ---------------------------------------------------------------
WORLD = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)


@pytest.fixture(scope="module")
def som_primitive() -> Primitive:
    """A small SOM calibrated in this process (both curl signs)."""
    spec = SomCalibrateJob(world=WORLD, samples=500, batch=250, rows=12, cols=12, epochs=20,
                           test_points=0)
    (prim,) = run_local(SomCalibrateLearner(spec), SomBabbleExecutor().run).take_primitives()
    return Primitive(id="som-l", table="default", provenance=Provenance(
        job_id="j-som", job_kind="som_calibrate", created_at=0.0), data=prim.data)


def test_an_l_is_explored_through_the_bus_and_stored_with_its_primitives(stack_factory,
                                                                         som_primitive):
    st = stack_factory(workers=1)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        dx.store.put_many([som_primitive])
        job = dx.submit(NoveltyExploreJob(som_id=som_primitive.id, world=WORLD,
                                          objects=[L_SHAPE], max_trials=6, seed=1))
        status = job.wait(timeout=240)
        assert status.state == JobState.DONE, status.error
        (obj,) = status.result["objects"]
        assert obj["name"] == "L" and obj["reason"] in ("bored", "max_trials")
        assert obj["pushes_moved"] >= 1
        (summary,) = status.result["shapes"]
        assert summary["blocked_faces"] == []  # the L's notch fits the fingertip
        (shape,) = dx.store.list(kind="shape", job_id=job.id)
        assert shape.data.name == "L" and len(shape.data.vertices_px) == 6
        assert signed_area([(u, -v) for u, v in shape.data.vertices_px]) < 0.8 * hull_area(
            [(u, -v) for u, v in shape.data.vertices_px])  # stored as the L, not its hull
        pushes = dx.store.lookup(PushPrimitivesQuery(shape_id=shape.id))
        assert pushes.primitives and len(pushes.primitive_ids) == summary["primitives"] >= 1


def test_a_bow_tie_is_refused_at_submit_naming_polygon_mm(stack_factory):
    st = stack_factory(workers=0)
    spec = {"kind": "novelty_explore", "som_id": "som-l",
            "objects": [{"name": "bow_tie", "polygon_mm": BOW_TIE_MM}]}
    problem = "sides 0 and 2 cross or touch; give a simple polygon (no self-intersections)"
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        with pytest.raises(DexlabError) as err:
            dx.send_raw(dx.keys.submit, json.dumps(spec).encode())  # the orchestrator's Error
        assert err.value.code == ErrorCode.INVALID
        assert err.value.error.field == "novelty_explore.objects.0.polygon_mm"
        line = f"novelty_explore.objects.0.polygon_mm: {problem}"
        assert err.value.error.message == line and "\n" not in line
        with pytest.raises(DexlabError) as err:
            dx.submit(spec)  # the client's own check says the same, before sending
        assert err.value.error.message == line
        assert dx.jobs() == []
