"""The novelty rules of paper 002 (sections 2.3-2.4): each outcome of Figure 3, eq. 2 and
boredom, eq. 12 merging, face choice; the explore learner's local loop until bored; the store
lookups of shapes and push primitives; the primitive sequencer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from methods.errors import LookupFailed
from methods.novelty.rules import (
    INITIAL_FACE_NOVELTY,
    PushPrimitive,
    bored_of_object,
    choose_face,
    mirror_primitive,
    mirror_twins,
    normalised_displacement,
    object_novelty,
    outward_normals,
    record_movement,
    resting_pose,
    update_face_novelty,
)
from methods.novelty.sequencer import plan_push, wrap
from orchestrator.learners.base import NewPrimitive
from orchestrator.learners.novelty import NoveltyExploreLearner
from orchestrator.learners.novelty_shapes import twins_skipped
from orchestrator.local import run_local
from schemas.novelty import (
    SHAPES,
    NoveltyExploreJob,
    ObjectPose,
    PushPrimitiveData,
    PushPrimitivesQuery,
    PushWorld,
    ShapeData,
    ShapeMatchQuery,
)
from schemas.store import Primitive, Provenance
from services.store.db import PrimitiveDB
from services.store.lookups import LOOKUPS
from workers.executors.novelty import NoveltyPushExecutor


# -- Figure 3 and eq. 3 ----------------------------------------------------------------------
def test_new_primitive_adds_half():
    assert update_face_novelty(0.5, "new_primitive") == pytest.approx(1.0)
    assert update_face_novelty(0.8, "new_primitive") == 1.0  # novelty stays in [0, 1]


def test_similar_movement_follows_eq3_with_squared_count():
    a, b = 0.01, 0.05
    assert update_face_novelty(0.5, "similar", 1, a, b) == pytest.approx(0.54)
    assert update_face_novelty(0.5, "similar", 2, a, b) == pytest.approx(0.51)
    assert update_face_novelty(0.5, "similar", 3, a, b) == pytest.approx(0.46)
    assert update_face_novelty(0.5, "similar", 6, a, b) == pytest.approx(0.19)
    assert update_face_novelty(0.5, "similar", 3, 0.02, 0.0) == pytest.approx(0.32)


def test_no_movement_subtracts_a_fifth_and_unreachable_a_tenth():
    assert update_face_novelty(0.5, "no_movement") == pytest.approx(0.3)
    assert update_face_novelty(0.5, "unreachable") == pytest.approx(0.4)
    assert update_face_novelty(0.05, "no_movement") == 0.0


def test_object_novelty_is_the_mean_face_novelty_and_boredom_its_threshold():
    table1 = [0.5, 0.0, 0.0, 0.5]  # the paper's final face novelty of the block
    assert object_novelty(table1) == pytest.approx(0.25)
    assert bored_of_object(table1, 0.3) and not bored_of_object([0.5] * 4, 0.3)


# -- eq. 9 and eq. 12 ------------------------------------------------------------------------
def test_displacement_is_unit_and_tipping_differs_from_sliding():
    slide = normalised_displacement((40.0, 0.2), 0.5, 64.0)
    tip = normalised_displacement((35.0, -6.0), -90.0, 64.0)
    assert np.linalg.norm(slide) == pytest.approx(1) and np.linalg.norm(tip) == pytest.approx(1)
    assert slide[0] > 0.99 and tip[2] < -0.5
    assert float(slide @ tip) < 0.85


def test_merging_needs_a_similar_direction_and_the_same_face():
    prims: list[PushPrimitive] = []
    origin = ObjectPose().model_dump()
    q = np.array([1.0, 0.0, 0.0])
    assert record_movement(prims, q, 2, 0.7, origin, (40, 0), 0)[0] == "new_primitive"
    near = np.array([0.9, 0.3, 0.0]) / np.linalg.norm([0.9, 0.3, 0.0])  # m = 0.949
    assert record_movement(prims, near, 2, 0.6, origin, (38, 9), 0) == ("similar", 0, 1)
    assert prims[0].target_points == [0.7, 0.6]
    assert record_movement(prims, q, 1, 0.5, origin, (40, 0), 0)[0] == "new_primitive"
    far = np.array([0.8, 0.6, 0.0])  # m = 0.8 < 0.85 with the first
    assert record_movement(prims, far, 2, 0.4, origin, (30, 20), 0)[:2] == ("new_primitive", 2)
    assert record_movement(prims, q, 2, 0.3, origin, (40, 0), 0) == ("similar", 0, 2)
    assert len(prims) == 3 and prims[0].target_points == [0.7, 0.6, 0.3]


def test_face_choice_takes_the_most_novel_reachable_face_that_is_not_boring():
    rng = np.random.default_rng(0)
    f = [0.9, 0.6, 0.05, 1.0]
    assert choose_face(f, [True, True, True, False], 0.1, rng) == 0
    assert choose_face(f, [False, True, True, False], 0.1, rng) == 1
    assert choose_face(f, [False, False, True, False], 0.1, rng) is None
    picks = {choose_face([0.5] * 4, [True] * 4, 0.1, rng) for _ in range(50)}
    assert picks == {0, 1, 2, 3}


def test_resting_pose_puts_the_chosen_face_on_the_mat():
    poly = np.asarray(SHAPES["pentagon"].polygon_mm)
    for face in range(5):
        pose = resting_pose(poly, face, 3.0)
        th = np.radians(pose["theta_deg"])
        rot = poly @ np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
        assert outward_normals(rot)[face] == pytest.approx([0, -1], abs=1e-9)
        assert (rot[:, 1] + pose["z_mm"]).min() == pytest.approx(0.5)


# -- the sequencer (section 5) ---------------------------------------------------------------
def _prim(face, shift, rot, points=(0.5,), z=19.0) -> PushPrimitiveData:
    return PushPrimitiveData(shape_key="s", face=face, displacement=(1, 0, 0),
                             target_points=list(points), origin=ObjectPose(z_mm=z),
                             shift_mm=shift, rotation_deg=rot)


def test_sequencer_cuts_a_slide_short_and_tips_when_the_orientation_is_wrong():
    prims = [_prim(2, (60, 0), 0, (0.7, 0.8), z=13.0), _prim(0, (-55, 0), 0),
             _prim(2, (35, -6), -90)]
    step = plan_push(prims, 20.0, 0.0, 180.0)
    assert (step.primitive, step.stop_after_mm, step.ratio) == (0, 20.0, 0.75)
    assert plan_push(prims, -12.0, 0.0, 180.0).primitive == 1
    step = plan_push(prims, 40.0, 90.0, 180.0)
    assert step.primitive == 2 and step.stop_after_mm == pytest.approx(52.5)
    assert plan_push(prims, 40.0, 90.0, 180.0, height_mm=13.0).primitive == 0
    assert plan_push(prims, 0.2, 0.0, 180.0) is None
    assert plan_push(prims, 20.0, 0.0, 180.0, skip=frozenset({0})) is None
    assert wrap(170, 180) == pytest.approx(-10)


# -- the explore learner, the store lookups --------------------------------------------------
WORLD = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)


@pytest.fixture(scope="module")
def som_primitive(som_14x14: Primitive) -> Primitive:
    return som_14x14


SMALL_EXPLORE = dict(world=WORLD, max_trials=40, seed=3)
"""The small spec that runs one novelty_explore job in a local loop in ~10-20 s (2 cores)."""


@pytest.fixture(scope="module")
def explored(som_primitive):
    spec = NoveltyExploreJob(som_id="j0.som", **SMALL_EXPLORE)
    learner = NoveltyExploreLearner.create(spec, {"j0.som": som_primitive})
    push = NoveltyPushExecutor()
    return spec, run_local(learner, push.run)


def test_explore_runs_until_bored_and_emits_shape_and_primitives(explored):
    spec, learner = explored
    (obj,) = learner.result()["objects"]
    assert obj["reason"] == "bored" and 0 < obj["pushes"] < spec.max_trials
    log = learner.s["log"]
    assert log[-1]["object_novelty"] < spec.object_boredom
    for i, r in enumerate(log[1:], start=1):  # under eq. 2's threshold only untried faces
        if log[i - 1]["object_novelty"] < spec.object_boredom:
            assert r["face"] not in {x["face"] for x in log[:i]}
    assert {r["evaluation"] for r in log} >= {"new_primitive", "similar"}
    for r in log:  # every logged change is Figure 3's, with eq. 3's C counted per object
        c = _similar_count(log, r, spec.similar_count)
        assert r["similar_count"] == c
        expected = update_face_novelty(r["novelty_before"], r["evaluation"], c, spec.a, spec.b)
        assert r["novelty_after"] == pytest.approx(expected)
    assert spec.similar_count == "object" and learner.result()["similar_count"] == "object"
    prims = learner.take_primitives()
    kinds = [p.data.kind for p in prims]
    assert kinds.count("shape") == 1 and kinds.count("push_primitive") >= 2
    state = json.loads(json.dumps(learner.state()))
    assert NoveltyExploreLearner.from_state(spec, state).done


def test_only_one_face_of_a_mirror_pair_is_explored_and_its_twin_gets_the_mirror(explored):
    """Section 4: "only faces 1 and 2 were explored due to the object symmetry"."""
    _, learner = explored
    (entry,) = learner.s["shapes"]
    assert entry["twins"] == [2, 1, 0, 3]  # right and left faces pair up; top and bottom alone
    pushed = set(entry["pushed"])
    assert not {0, 2} <= pushed
    (skipped,) = twins_skipped(entry)
    assert entry["face_novelty"][skipped] == INITIAL_FACE_NOVELTY  # left alone, as in Table 1
    explored_face = entry["twins"][skipped]
    learned = [p for p in entry["primitives"] if p["face"] == explored_face]
    stored = [p.data for p in _emit_again(learner) if isinstance(p.data, PushPrimitiveData)]
    mirrors = [p for p in stored if p.mirrored]
    assert len(mirrors) == len(learned) >= 1 and {p.face for p in mirrors} == {skipped}
    for m, p in zip(mirrors, learned, strict=True):
        x, y, a = p["displacement"]
        assert m.displacement == pytest.approx((-x, y, -a))
        assert m.target_points == pytest.approx([1 - t for t in p["target_points"]])


def test_mirror_twins_and_mirrored_primitives():
    block = np.array([[20, 0], [20, 38], [-20, 38], [-20, 0]], float)  # ccw from bottom-right
    assert mirror_twins(block) == [2, 1, 0, 3]
    noise = np.array([[1.0, 0.5], [0, 0], [-0.5, 0], [0, 1.0]])  # vision's vertices are off
    assert mirror_twins(block + noise) == [2, 1, 0, 3]
    assert mirror_twins(np.array([[30, 0], [10, 30], [-20, 0]], float)) == [0, 1, 2]
    p = PushPrimitive(face=2, displacement=[0.8, -0.3, -0.5], target_points=[0.2, 0.4],
                      origin={"x_mm": -10.0, "z_mm": 19.5, "theta_deg": 0.0},
                      shifts_mm=[[12.0, -3.0]], rotations_deg=[-90.0])
    m = mirror_primitive(p, 0)
    assert (m.face, m.displacement, m.mirrored) == (0, [-0.8, -0.3, 0.5], True)
    assert m.target_points == pytest.approx([0.8, 0.6])
    assert m.shifts_mm == [[-12.0, -3.0]] and m.rotations_deg == [90.0]
    no_twins = {"face_novelty": [0.5] * 4, "twins": [0, 1, 2, 3], "pushed": [0, 2]}
    assert twins_skipped(no_twins) == set()  # symmetry off, or an asymmetric shape
    assert twins_skipped({**no_twins, "twins": [2, 1, 0, 3], "pushed": [2]}) == {0}


def _similar_count(log, r, per: str) -> int:
    """Eq. 3's C from the log alone: similar movements of the shape (or of the primitive) so
    far, this one included."""
    if r["evaluation"] != "similar":
        return 0
    earlier = [x for x in log if x["push"] <= r["push"] and x["shape"] == r["shape"]
               and (per == "object" or x["primitive"] == r["primitive"])]
    return sum(1 for x in earlier if x["evaluation"] == "similar")


def test_store_lookups_find_the_shape_and_its_primitives(explored, tmp_path):
    _, learner = explored
    db = PrimitiveDB(tmp_path / "store.db")
    prov = Provenance(job_id="j1", job_kind="novelty_explore", created_at=0.0)
    new: list[NewPrimitive] = learner.take_primitives() or _emit_again(learner)
    for p in new:
        db.put(Primitive(id=f"j1.{p.key}", provenance=prov, data=p.data))
    shape = next(p for p in new if isinstance(p.data, ShapeData))
    verts = shape.data.vertices_px
    hit = LOOKUPS["shape_match"](ShapeMatchQuery(vertices_px=verts), db)
    assert hit.shape_id == f"j1.{shape.key}" and hit.distance == pytest.approx(0, abs=1e-9)
    tri = [(0, 0), (40, 0), (20, 30)]
    assert LOOKUPS["shape_match"](ShapeMatchQuery(vertices_px=tri), db).shape_id is None
    by_hu = LOOKUPS["shape_match"](ShapeMatchQuery(hu=shape.data.hu), db)
    assert by_hu.shape_id == f"j1.{shape.key}"
    ans = LOOKUPS["push_primitives"](PushPrimitivesQuery(shape_id=f"j1.{shape.key}"), db)
    assert len(ans.primitives) == len(shape.data.primitive_keys) >= 2
    with pytest.raises(LookupFailed):
        LOOKUPS["push_primitives"](PushPrimitivesQuery(shape_id="j1.nothing"), db)
    db.close()


def _emit_again(learner) -> list[NewPrimitive]:
    learner.s["emitted"] = False
    return learner.take_primitives()


def test_learner_applies_figure3_and_replaces_an_object_pushed_out(som_primitive):
    spec = NoveltyExploreJob(som_id="j0.som", **SMALL_EXPLORE)
    learner = NoveltyExploreLearner.create(spec, {"j0.som": som_primitive})
    push = NoveltyPushExecutor()
    (look,) = learner.ask()
    seen = push.run(look.request)
    learner.tell(look.key, seen)
    nov = learner.s["shapes"][0]["face_novelty"]

    def told(outcome: str, moved: bool, after) -> tuple[float, float]:
        (ask,) = learner.ask()
        face = ask.request.face
        before = nov[face]
        result = seen.model_copy(update={"outcome": outcome, "moved": moved, "after": after})
        learner.tell(ask.key, result)
        return before, nov[face]

    before, after = told("no_movement", False, seen.before)
    assert after == pytest.approx(max(0.0, before - 0.2))
    before, after = told("unreachable", False, seen.before)
    assert after == pytest.approx(max(0.0, before - 0.1))
    moved_after = seen.before.model_copy(update={
        "pose": seen.before.pose.model_copy(update={"x_mm": seen.before.pose.x_mm + 30})})
    before, after = told("stopped", True, moved_after)
    assert after == pytest.approx(min(1.0, before + 0.5))  # a new primitive
    assert learner.s["obs"] is not None  # still in the workspace: chained, no new look
    gone = seen.before.model_copy(update={"vertices_px": [], "vertices_mm": [], "pose": None})
    told("lost", True, gone)
    (ask,) = learner.ask()
    assert ask.request.face is None  # put back at a random pose and looked at again
    assert ask.request.start != seen.true_end


def test_pushes_that_moved_nothing_are_reported_apart_and_still_bring_boredom(som_primitive):
    spec = NoveltyExploreJob(som_id="j0.som", **SMALL_EXPLORE)
    learner = NoveltyExploreLearner.create(spec, {"j0.som": som_primitive})
    (look,) = learner.ask()
    seen = NoveltyPushExecutor().run(look.request)
    learner.tell(look.key, seen)
    moved_after = seen.before.model_copy(update={
        "pose": seen.before.pose.model_copy(update={"x_mm": seen.before.pose.x_mm + 30})})
    for outcome, moved, after in [("no_movement", False, seen.before),
                                  ("stopped", True, moved_after),
                                  ("unreachable", False, moved_after)]:
        (ask,) = learner.ask()
        learner.tell(ask.key, seen.model_copy(update={"outcome": outcome, "moved": moved,
                                                      "after": after}))
    result = learner.result()
    assert (result["pushes"], result["pushes_moved"], result["pushes_still"]) == (3, 1, 2)
    assert "pushes: 1 moved it, 2 moved nothing" in learner.progress().message
    log = learner.s["log"]
    assert [r["evaluation"] for r in log] == ["no_movement", "new_primitive", "unreachable"]
    assert all(r["novelty_after"] < r["novelty_before"] for r in log if not r["moved"])
    assert learner.s["shapes"][0]["trials"] == 3  # a still push is a trial toward boredom


def test_finished_objects_report_their_pushes_apart(explored):
    _, learner = explored
    result = learner.result()
    (obj,) = result["objects"]
    log = learner.s["log"]
    moved = sum(1 for r in log if r["moved"])
    assert (obj["pushes"], obj["pushes_moved"], obj["pushes_still"]) == (
        len(log), moved, len(log) - moved)
    assert result["pushes"] == obj["pushes"] and result["pushes_moved"] == moved
    points = sum(len(p["target_points"]) for p in learner.s["shapes"][0]["primitives"])
    assert points <= moved  # every target point is a push that moved the block


def test_a_resumed_run_keeps_the_eq3_count_it_started_with(explored):
    spec, learner = explored
    state = json.loads(json.dumps(learner.state()))
    assert NoveltyExploreLearner.from_state(spec, state).s["similar_count"] == "object"
    del state["similar_count"]  # checkpointed before the setting: it counted per primitive
    resumed = NoveltyExploreLearner.from_state(spec, state)
    assert resumed.s["similar_count"] == "primitive"
    assert resumed.result()["similar_count"] == "primitive"
