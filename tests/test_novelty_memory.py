"""The novelty method's shape memory across jobs and its boredom rule (paper 002, sections
2.2-2.4): a second job recognises a stored shape on its first look and extends it instead of
exploring it anew; an object is not bored while a face it can reach was never pushed, and the
faces left unpushed say which rule excused them. The learner tests run real MuJoCo in the local
loop; the last one runs two jobs through the bus and a real store."""

from __future__ import annotations

import json

import numpy as np
import pytest

from client import Client
from methods.novelty.memory import known_entries
from methods.novelty.rules import INITIAL_FACE_NOVELTY, looks_down, outward_normals
from methods.shapes.stored import push_primitive_ids
from orchestrator.learners.base import MemoryLearner, NewPrimitive
from orchestrator.learners.novelty import NoveltyExploreLearner
from orchestrator.learners.novelty_reach import face_reachability
from orchestrator.learners.novelty_shapes import primitive_tails
from orchestrator.local import run_local
from schemas.jobs import JobState
from schemas.novelty import (
    NoveltyExploreJob,
    Observation,
    PushPrimitiveData,
    PushPrimitivesQuery,
    PushWorld,
    ShapeData,
)
from schemas.store import Primitive, Provenance
from workers.executors.novelty import NoveltyPushExecutor

WORLD = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)
EXPLORE = dict(world=WORLD, max_trials=40)


@pytest.fixture(scope="module")
def som(som_14x14: Primitive) -> Primitive:
    return som_14x14


def _stored(job_id: str, new: list[NewPrimitive]) -> dict[str, Primitive]:
    """What the driver stores of a job's primitives: at `{job}.{key}`, or at the id given."""
    prov = Provenance(job_id=job_id, job_kind="novelty_explore", created_at=0.0)
    return {(p.id or f"{job_id}.{p.key}"): Primitive(id=p.id or f"{job_id}.{p.key}",
                                                     table=p.table, provenance=prov, data=p.data)
            for p in new}


@pytest.fixture(scope="module")
def first(som):
    """A first job on the block, from an empty memory: (learner, the store after it)."""
    spec = NoveltyExploreJob(som_id=som.id, seed=3, **EXPLORE)
    learner = run_local(NoveltyExploreLearner.create(spec, {som.id: som}),
                        NoveltyPushExecutor().run)
    return learner, {som.id: som, **_stored("j1", learner.take_primitives())}


def test_a_known_shape_is_recognised_and_extended_not_explored_again(som, first):
    learner1, store = first
    spec = NoveltyExploreJob(som_id=som.id, seed=4, **EXPLORE)
    assert NoveltyExploreLearner.memory_tables(spec) == [("shape", "default"),
                                                         ("push_primitive", "default")]
    learner2 = run_local(NoveltyExploreLearner.create(spec, store), NoveltyPushExecutor().run)
    (obj,) = learner2.result()["objects"]
    assert obj["known"] and obj["shape"] == "j1.shape-0" and obj["reason"] == "bored"
    pushes1, pushes2 = learner1.result()["pushes"], learner2.result()["pushes"]
    assert pushes1 >= 5 and pushes2 <= 0.2 * pushes1
    new = learner2.take_primitives()
    shapes = [p for p in new if isinstance(p.data, ShapeData)]
    assert [(p.id, p.key) for p in shapes] == [("j1.shape-0", "j1.shape-0")]  # in place
    after = _stored("j2", new)
    shape1, shape2 = store["j1.shape-0"].data, after["j1.shape-0"].data
    assert shape2.trials == shape1.trials + pushes2
    assert set(shape2.pushed_faces) >= set(shape1.pushed_faces)
    ids = push_primitive_ids("j1.shape-0", shape2)
    assert ids[:len(shape1.primitive_keys)] == push_primitive_ids("j1.shape-0", shape1)
    assert set(ids) == {p.id for p in new if isinstance(p.data, PushPrimitiveData)}
    learned1 = [store[i].data for i in push_primitive_ids("j1.shape-0", shape1)
                if not store[i].data.mirrored]
    learned2 = [after[i].data for i in ids if not after[i].data.mirrored]
    for a, b in zip(learned1, learned2, strict=False):  # what was known is kept, in its order
        assert (b.face, b.displacement) == (a.face, a.displacement)
        assert b.target_points[:len(a.target_points)] == a.target_points


def test_memory_fresh_explores_the_known_block_as_a_new_shape(som, first):
    _, store = first
    spec = NoveltyExploreJob(som_id=som.id, seed=3, memory="fresh", **EXPLORE)
    assert NoveltyExploreLearner.memory_tables(spec) == []
    learner = NoveltyExploreLearner.create(spec, store)
    assert learner.s["shapes"] == []
    (look,) = learner.ask()
    assert look.request.known_shapes == []


def test_the_memory_starts_from_every_stored_shape_with_its_learned_primitives(som, first):
    _, store = first
    (entry,) = known_entries("default", store)
    shape = store["j1.shape-0"].data
    assert (entry["key"], entry["stored_id"], entry["met"]) == ("j1.shape-0", "j1.shape-0", False)
    assert entry["face_novelty"] == shape.face_novelty and entry["pushed"] == shape.pushed_faces
    learned = [store[i].data for i in push_primitive_ids("j1.shape-0", shape)
               if not store[i].data.mirrored]
    assert [p["target_points"] for p in entry["primitives"]] == [
        p.target_points for p in learned]  # eq. 3's count goes on from them
    assert all(len(p["shifts_mm"]) == len(p["target_points"]) for p in entry["primitives"])
    assert known_entries("other", store) == []
    # a shape stored before pushed faces were kept: those with a primitive or a moved novelty
    old = store["j1.shape-0"].model_copy(update={"data": shape.model_copy(update={
        "pushed_faces": None, "unpushed_faces": None})})
    (inferred,) = known_entries("default", {**store, "j1.shape-0": old})
    moved = {j for j, f in enumerate(shape.face_novelty) if f != INITIAL_FACE_NOVELTY}
    assert set(inferred["pushed"]) == moved | {p.face for p in learned}


def test_a_table_of_more_shapes_than_a_push_carries_is_refused_naming_memory(som, first):
    _, store = first
    shape = store["j1.shape-0"]
    many = {f"j{i}.shape-0": shape.model_copy(update={"id": f"j{i}.shape-0"})
            for i in range(256)}
    spec = NoveltyExploreJob(som_id=som.id, **EXPLORE)
    with pytest.raises(ValueError, match=r"^memory: table 'default' holds 256 shapes"):
        NoveltyExploreLearner.create(spec, {som.id: som, **many})
    assert isinstance(NoveltyExploreLearner, MemoryLearner)


def test_every_face_left_unpushed_names_the_rule_that_excused_it(first):
    learner, store = first
    (shape,) = learner.result()["shapes"]
    assert not shape["known"] and shape["unpushed_faces"]
    reasons = {u["face"]: u["reason"] for u in shape["unpushed_faces"]}
    assert set(reasons) == set(range(4)) - set(shape["pushed_faces"])
    entry = learner.s["shapes"][0]
    assert "mirror_twin" in reasons.values()  # the block's left/right pair (section 4)
    for face, why in reasons.items():
        assert why in {"mirror_twin", "on_the_mat", "out_of_reach"}  # bored: none "ended"
        if why == "mirror_twin":
            assert entry["twins"][face] in shape["pushed_faces"]
    stored = store["j1.shape-0"].data
    assert [u.model_dump() for u in stored.unpushed_faces] == shape["unpushed_faces"]


def _looked(som, **kw) -> tuple[NoveltyExploreLearner, Observation]:
    """A learner that has looked at its block once, and what it saw."""
    spec = NoveltyExploreJob(som_id=som.id, seed=5, **{**EXPLORE, **kw})
    learner = NoveltyExploreLearner.create(spec, {som.id: som})
    (look,) = learner.ask()
    learner.tell(look.key, NoveltyPushExecutor().run(look.request))
    return learner, Observation(**learner.s["obs"])


def test_eq2_under_the_threshold_does_not_bore_while_a_reachable_face_is_untried(som):
    learner, obs = _looked(som, symmetry=False)
    entry = learner.s["shapes"][0]
    reach = face_reachability(obs, som.data, WORLD)
    reachable = [j for j, r in enumerate(reach) if r]
    assert len(reachable) >= 2
    untried = reachable[-1]
    # every other face pushed and boring: eq. 2 is (0.5 + 0 ...) / 4 < 0.3, bored by eq. 2
    entry["face_novelty"] = [INITIAL_FACE_NOVELTY if j == untried else 0.0 for j in range(4)]
    entry["pushed"] = [j for j in range(4) if j != untried]
    (ask,) = learner.ask()
    assert ask.request.face == untried  # pushed first, not left at 0.5
    entry["pushed"].append(untried)  # tried (as its evaluation does) and the push forgotten
    learner.s["pending"] = None
    assert learner.ask() == [] and learner.done  # now bored: nothing left it can try
    (obj,) = learner.result()["objects"]
    assert obj["reason"] == "bored" and entry["unpushed"] == []


def test_faces_the_finger_cannot_push_are_excused_by_their_rule(som):
    learner, obs = _looked(som, symmetry=False)
    entry = learner.s["shapes"][0]
    normals = outward_normals(np.asarray(obs.vertices_mm))
    reach = face_reachability(obs, som.data, WORLD)
    left = [j for j in range(4) if not reach[j]]
    assert left  # the bottom face at least: it lies on the mat
    entry["face_novelty"] = [INITIAL_FACE_NOVELTY if j in left else 0.0 for j in range(4)]
    entry["pushed"] = [j for j in range(4) if j not in left]
    assert learner.ask() == [] and learner.done
    expected = [{"face": j, "reason": "on_the_mat" if looks_down(normals[j]) else "out_of_reach"}
                for j in left]
    assert entry["unpushed"] == expected
    assert any(u["reason"] == "on_the_mat" for u in expected)


def test_stored_primitive_ids_follow_the_shape_and_mirror_tails_stay_put():
    entry = {"twins": [2, 1, 0, 3], "pushed": [0, 1],
             "primitives": [{"face": 0}, {"face": 1}, {"face": 0}]}
    assert primitive_tails(entry) == [".p0", ".p1", ".p2", ".m0", ".m2"]
    grown = {**entry, "primitives": [*entry["primitives"], {"face": 1}]}
    assert primitive_tails(grown) == [".p0", ".p1", ".p2", ".p3", ".m0", ".m2"]
    shape = ShapeData(key="j1.shape-0", vertices_px=[(0, 0), (4, 0), (4, 2)], hu=[0.1] * 7,
                      face_novelty=[0.5] * 3, object_novelty=0.5, trials=0, bored=False,
                      primitive_keys=["j1.shape-0.p0", "j1.shape-0.m0"])
    assert push_primitive_ids("j1.shape-0", shape) == ["j1.shape-0.p0", "j1.shape-0.m0"]
    first = shape.model_copy(update={"key": "shape-0", "primitive_keys": ["shape-0.p0"]})
    assert push_primitive_ids("j1.shape-0", first) == ["j1.shape-0.p0"]


@pytest.mark.slow(15)
def test_a_second_job_through_the_bus_extends_the_stored_shape(stack_factory, som):
    st = stack_factory(workers=1)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        dx.store.put_many([som])
        job1 = dx.submit(NoveltyExploreJob(som_id=som.id, seed=3, **EXPLORE))
        status1 = job1.wait(timeout=180)
        assert status1.state == JobState.DONE, status1.error
        (shape1,) = dx.store.list(kind="shape")
        job2 = dx.submit(NoveltyExploreJob(som_id=som.id, seed=4, **EXPLORE))
        status2 = job2.wait(timeout=180)
        assert status2.state == JobState.DONE, status2.error
        pushes1, pushes2 = status1.result["pushes"], status2.result["pushes"]
        assert pushes1 >= 5 and pushes2 <= 0.2 * pushes1
        (obj,) = status2.result["objects"]
        assert obj["known"] and obj["shape"] == shape1.id
        (shape2,) = dx.store.list(kind="shape")  # one shape, not two: updated in place
        assert shape2.id == shape1.id and shape2.provenance.job_id == job2.id
        assert shape2.data.trials == shape1.data.trials + pushes2
        prims = dx.store.lookup(PushPrimitivesQuery(shape_id=shape2.id))
        assert len(prims.primitives) == len(shape2.data.primitive_keys) >= 2
        assert json.loads(json.dumps(status2.result))["shapes"][0]["known"] is True
