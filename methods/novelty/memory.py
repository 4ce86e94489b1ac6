"""A novelty job's shape memory from the store (section 2.2's shape array, kept across jobs):
the shapes earlier jobs stored in the job's table, as the learner's entries.

Pure: the orchestrator lists the table's shapes and push primitives at submission and hands
them over (`MemoryLearner`). Each stored shape becomes an entry keyed by its store id, with its
face novelty, the faces pushed so far and its learned (not mirrored) primitives, so a job that
meets it again goes on where the last one stopped: eq. 3's count included.
"""

from __future__ import annotations

from typing import Any

from methods.novelty.rules import INITIAL_FACE_NOVELTY, PushPrimitive
from methods.shapes.stored import push_primitive_ids
from schemas.novelty import PushPrimitiveData, ShapeData
from schemas.store import Primitive


def stored_primitive(data: PushPrimitiveData) -> PushPrimitive:
    """A stored push primitive as the learner holds one. The store keeps only the median move
    (eqs. 7-10 keep no per-push moves), so it stands for the move of each of its target
    points: a later push merged into it weighs as one among them."""
    n = len(data.target_points)
    return PushPrimitive(face=data.face, displacement=[float(v) for v in data.displacement],
                         target_points=list(data.target_points),
                         origin=data.origin.model_dump(),
                         shifts_mm=[list(data.shift_mm) for _ in range(n)],
                         rotations_deg=[data.rotation_deg] * n)


def known_entries(table: str, primitives: dict[str, Primitive]) -> list[dict[str, Any]]:
    """The learner's entries for the shapes of `table` among `primitives` (by id), in id order.

    A shape stored before its pushed faces were kept counts as pushed every face with a
    learned primitive or a novelty moved off its initial 0.5. Its mirror twins and faces hidden
    from the tip are worked out from the first view of it in this job (`met` False until then),
    with this job's `symmetry`. A shape whose outline cannot be matched (under three vertices,
    not seven invariants, a novelty per face missing) is passed over.
    """
    out = []
    for p in sorted(primitives.values(), key=lambda p: p.id):
        d = p.data
        if (p.table != table or not isinstance(d, ShapeData) or len(d.vertices_px) < 3
                or len(d.hu) != 7 or len(d.face_novelty) != len(d.vertices_px)):
            continue
        learned = [stored_primitive(q.data) for i in push_primitive_ids(p.id, d)
                   if (q := primitives.get(i)) is not None
                   and isinstance(q.data, PushPrimitiveData) and not q.data.mirrored
                   and q.data.face < len(d.face_novelty)]
        pushed = (d.pushed_faces if d.pushed_faces is not None else
                  sorted({q.face for q in learned} | {j for j, f in enumerate(d.face_novelty)
                                                      if f != INITIAL_FACE_NOVELTY}))
        out.append({"key": p.id, "stored_id": p.id, "met": False, "name": d.name,
                    "vertices_px": [list(v) for v in d.vertices_px], "hu": list(d.hu),
                    "face_novelty": list(d.face_novelty), "twins": None, "blocked": [],
                    "pushed": list(pushed), "primitives": [q.to_dict() for q in learned],
                    "trials": d.trials, "bored": d.bored,
                    "unpushed": None if d.unpushed_faces is None else
                    [u.model_dump() for u in d.unpushed_faces]})
    return out
