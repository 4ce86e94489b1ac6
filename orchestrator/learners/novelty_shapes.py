"""Per-shape bookkeeping of novelty exploration: faces explored, eq. 2, pushes, store forms."""

from __future__ import annotations

from typing import Any

import numpy as np

from methods.novelty.rules import PushPrimitive, mirror_primitive, object_novelty
from schemas.novelty import ObjectPose, PushPrimitiveData, ShapeData, UnpushedFace


def push_counts(log: list[dict[str, Any]], obj: int | None = None) -> dict[str, int]:
    """The pushes logged (of object `obj`, or all): all of them, those that moved the object
    (the paper's trials, Table 3's target points) and those that moved nothing (still trials of
    Figure 3, which lower the face's novelty toward boredom)."""
    rows = [r for r in log if obj is None or r["object"] == obj]
    moved = sum(1 for r in rows if r["moved"])
    return {"pushes": len(rows), "pushes_moved": moved, "pushes_still": len(rows) - moved}


def twins_skipped(entry: dict[str, Any]) -> set[int]:
    """Faces left alone because their mirror twin is the one being explored (section 4)."""
    pushed = set(entry["pushed"])
    return {j for j, k in enumerate(entry["twins"]) if k != j and k in pushed and j not in pushed}


def explorable_novelty(entry: dict[str, Any]) -> list[float]:
    """The novelty of the faces the learner explores: all but the skipped mirror twins and the
    faces a concave outline's notch hides from the tip at every point (`blocked`)."""
    skipped = twins_skipped(entry) | set(entry.get("blocked", []))
    return [f for j, f in enumerate(entry["face_novelty"]) if j not in skipped]


def explored_novelty(entry: dict[str, Any]) -> float:
    """Eq. 2 over the explored faces: with symmetry, a twin left at 0.5 does not keep the
    object interesting (an octagon explores 5 of its 8 faces)."""
    return object_novelty(explorable_novelty(entry))


def met_shapes(s: dict[str, Any]) -> list[dict[str, Any]]:
    """The shapes of the memory this run has seen (those it only knew from the store are not
    rewritten)."""
    return [e for e in s["shapes"] if e["met"]]


def primitive_tails(entry: dict[str, Any]) -> list[str]:
    """The key tails of `with_mirrors(entry)`, in its order: `.p{i}` for the i-th learned
    primitive, `.m{i}` for its mirror image, so a tail stays the same as the shape grows."""
    skipped = twins_skipped(entry)
    learned = entry["primitives"]
    return ([f".p{i}" for i in range(len(learned))]
            + [f".m{i}" for i, p in enumerate(learned) if entry["twins"][p["face"]] in skipped])


def with_mirrors(entry: dict[str, Any]) -> list[dict[str, Any]]:
    """A shape's learned primitives, then each one mirrored onto its twin face where the twin
    was skipped (the store and the sequencer get both directions of every push)."""
    learned = [PushPrimitive(**p) for p in entry["primitives"]]
    twins, skipped = entry["twins"], twins_skipped(entry)
    mirrored = [mirror_primitive(p, twins[p.face]) for p in learned if twins[p.face] in skipped]
    return [p.to_dict() for p in learned + mirrored]


def shape_data(entry: dict[str, Any], primitive_keys: list[str]) -> ShapeData:
    """The store form of a shape of the memory."""
    return ShapeData(key=entry["key"], name=entry["name"],
                     vertices_px=[tuple(v) for v in entry["vertices_px"]], hu=entry["hu"],
                     face_novelty=entry["face_novelty"],
                     object_novelty=explored_novelty(entry),
                     primitive_keys=primitive_keys, trials=entry["trials"], bored=entry["bored"],
                     pushed_faces=sorted(entry["pushed"]),
                     unpushed_faces=None if entry["unpushed"] is None else
                     [UnpushedFace(**u) for u in entry["unpushed"]])


def push_primitive_data(shape_key: str, p: dict[str, Any]) -> PushPrimitiveData:
    """The store form of a push primitive, with the median move it made (robust to the odd
    push merged into it that also tipped the object)."""
    shift = np.median(np.asarray(p["shifts_mm"], dtype=float), axis=0)
    return PushPrimitiveData(shape_key=shape_key, face=p["face"],
                             displacement=tuple(p["displacement"]),
                             target_points=p["target_points"], origin=ObjectPose(**p["origin"]),
                             shift_mm=(float(shift[0]), float(shift[1])),
                             rotation_deg=float(np.median(p["rotations_deg"])),
                             mirrored=bool(p.get("mirrored", False)))
