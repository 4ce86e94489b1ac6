"""The shape memory on a family of 16 polygons seen through the novelty world's camera (issues 10,
14): no two shapes taken for one, a shape recognised at its other poses, in the worker's
executor and in the store's `shape_match` lookup on a real stack."""

from __future__ import annotations

import numpy as np
import pytest

from bench.bench_shapes import FAMILY, WORLD, confusion, render_family
from client import Client, DexlabError
from methods.shapes.identity import MEASURES, hu_invariants, match_shape
from schemas.novelty import (
    KnownShape,
    NoveltyPushRequest,
    ObjectPose,
    ShapeData,
    ShapeMatchQuery,
)
from schemas.store import Primitive, Provenance
from workers.executors.novelty import NoveltyPushExecutor

POSES = 6


@pytest.fixture(scope="module")
def seen() -> dict[str, list[np.ndarray]]:
    """Every family shape's polygon (px) at POSES poses, rendered once for the module."""
    return render_family(POSES, seed=0)


def test_the_family_is_seen_with_its_vertex_counts(seen):
    assert len(FAMILY) >= 12
    for name, polys in seen.items():
        assert [len(p) for p in polys] == [len(FAMILY[name].polygon_mm)] * POSES, name


@pytest.mark.parametrize("measure", MEASURES)
def test_no_shape_is_taken_for_another_and_each_is_recognised_at_other_poses(seen, measure):
    result = confusion(seen, measure, signature=True)
    assert result.false_matches == 0, result.confused
    assert result.self_rate >= 0.95


def test_eq1_and_vertex_count_alone_confuse_the_family(seen):
    """The rule before the signature (I1 at 0.05): the parallelogram and the right trapezoid
    pass for the block, the irregular pentagon for the regular one."""
    confused = confusion(seen, "i1", signature=False, threshold=0.05).confused
    assert {("parallelogram", "block"), ("trapezoid_right", "block"),
            ("pentagon_irregular", "pentagon")} <= set(confused)


def test_a_memory_of_the_family_names_each_render_or_the_nearest(seen):
    memory = [(name, polys[0]) for name, polys in seen.items()]
    hits = total = 0
    for name, polys in seen.items():
        for px in polys[1:]:
            decision = match_shape(px, memory)
            assert decision.key in (name, None), (name, decision)
            hits += decision.key == name
            total += 1
    assert hits / total >= 0.95
    # Without its own shape in the memory, a render is new but still has a nearest of its count.
    for name, polys in seen.items():
        others = [(k, px) for k, px in memory if k != name]
        decision = match_shape(polys[1], others)
        assert decision.key is None and decision.nearest is not None, name
        assert decision.distance is not None
        same_count = [k for k, px in others if len(px) == len(polys[1])]
        if same_count:
            assert decision.nearest in same_count, (name, decision)


def test_the_executor_tells_the_parallelogram_from_the_block(seen):
    """One observation trial: the paper's rule takes the parallelogram for the block; the
    default decision calls it new and still names the block as the nearest."""
    executor = NoveltyPushExecutor()
    known = [KnownShape(key="block", vertices_px=[tuple(v) for v in seen["block"][0]])]
    request = NoveltyPushRequest(world=WORLD, shape=FAMILY["parallelogram"],
                                 start=ObjectPose(x_mm=5, z_mm=30, theta_deg=20),
                                 known_shapes=known)
    match = executor.run(request).match
    assert match.key is None and match.nearest == "block"
    assert match.signature_distance > 1 and match.distance is not None
    paper_rule = request.model_copy(update={"match_measure": "i1", "match_threshold": 0.05,
                                            "match_signature": False})
    assert executor.run(paper_rule).match.key == "block"
    block = request.model_copy(update={"shape": FAMILY["block"]})
    assert executor.run(block).match.key == "block"


def _shape(pid: str, px: np.ndarray) -> Primitive:
    verts = [(float(u), float(v)) for u, v in px]
    return Primitive(id=pid, table="shapes", provenance=Provenance(
        job_id="j-shapes", job_kind="novelty_explore", created_at=0.0), data=ShapeData(
        key=pid, vertices_px=verts, hu=[float(h) for h in hu_invariants(px)],
        face_novelty=[1.0] * len(verts), object_novelty=1.0, primitive_keys=[], trials=0,
        bored=False))


def test_store_shape_match_through_the_bus(stack_factory, seen):
    st = stack_factory(workers=0)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        dx.store.put_many([_shape("block", seen["block"][0]),
                           _shape("pentagon", seen["pentagon"][0])])

        def ask(px: np.ndarray, **kw: object):
            return dx.store.lookup(ShapeMatchQuery(
                vertices_px=[(float(u), float(v)) for u, v in px], table="shapes", **kw))

        assert ask(seen["block"][3]).shape_id == "block"
        trapezoid = seen["trapezoid_right"][0]
        # As reported: I1 at 0.05 on the vertex count alone takes the trapezoid for the block.
        old = ask(trapezoid, measure="i1", threshold=0.05, signature=False)
        assert old.shape_id == "block" and old.distance < 0.05
        new = ask(trapezoid)
        assert new.shape_id is None and new.nearest_id == "block"
        assert new.distance is not None and new.signature_distance > 1
        # Another vertex count: new, with the nearest stored shape and its eq. 1 distance.
        hexagon = ask(seen["hexagon"][0])
        assert hexagon.shape_id is None and hexagon.nearest_id in ("block", "pentagon")
        assert hexagon.distance is not None and hexagon.signature_distance is None
        by_hu = dx.store.lookup(ShapeMatchQuery(hu=list(hu_invariants(seen["pentagon"][2])),
                                                table="shapes"))
        assert by_hu.shape_id == "pentagon" and by_hu.signature_distance is None
        with pytest.raises(DexlabError) as err:
            dx.store.lookup({"method": "shape_match", "vertices_px": [[0, 0], [9, 0], [0, 9]],
                             "measure": "i4"})
        assert "measure" in str(err.value)
