"""The novelty rules of sections 2.3-2.4, pure: face novelty (Figure 3, eq. 3), object novelty
(eq. 2), boredom, the normalised displacement (eq. 9) and primitive merging (eq. 12).

Garbled equations, as rebuilt from the prose:
- eq. 2: N = (1/m) sum_{j=1..m} F_j, the mean face novelty of the object's m faces.
- eq. 3: F <- F - a C^2 + b, C the times a similar movement has occurred (a = 0.01, b = 0.05).
  The glyphs read "F_j = F_{j-1} - a C% + b" where "%" stands for "2" elsewhere in the text
  (eq. 6's F_2), and Figure 3 prints "-0.01 C% + 0.05": a squared count. So a movement seen again
  is still mildly interesting the first two times (+0.04, +0.01) and boring fast afterwards.
  C is "the number of times a similar movement has occurred". Read per object (the default,
  `similar_movements`): every movement of this shape like one of its known primitives so far,
  this one included, whichever primitive it resembled (sum_k |T_k| - 1, eq. 7-8). The text
  names no primitive: "a similar movement" is Figure 3's outcome, as "a new primitive" is, and
  eq. 3 updates the face novelty that the shape holds beside its primitive list (eq. 4-6). And
  only this reading fits the paper's results. Its 14 trials are Table 3's 14 target points, so
  each one moved the block; face 1 made one new primitive and one similar movement (primitive
  3, two points). Per primitive that face ends at 0.5 + 0.5 (capped at 1) + 0.04 = 1.0 in any
  order, where Table 1 says 0; per object, its similar movement after face 2's nine has C = 10
  and leaves 1.0 - 1.0 + 0.05 = 0.05, bored (tests/test_novelty_count.py replays Table 3).
  Per primitive (C = that primitive's earlier target points) is the reading the code had first.
- eq. 9: Q = [x', y', a'] normalised to unit length, with x', y' the centroid's move divided by
  the object's size (half its perimeter) and a' the rotation over 180 deg (clipped to [-1, 1]):
  Table 2's rows are unit vectors mixing a position part and an orientation part, which only
  balance if the position part is scaled to the object. The scale is our choice: with half the
  perimeter a tipped 26x38 mm block gives Q near (0.73, -0.13, -0.67), close to Table 2's
  primitive 0 (0.769, -0.342, -0.541), and unlike a slide (dot product 0.73 < 0.85).
- eq. 12: m = P_k.Q . Q; merge into the most similar primitive of the same face if m > 0.85.
Symmetry (section 4: "only faces 1 and 2 were explored due to the object symmetry"): faces are
numbered by where they are in the image, and a face's mirror twin across the vertical line
through the centroid (the block's left and right faces) is left alone once the other has been
pushed; eq. 2 then averages the explored faces, and each primitive is mirrored onto the skipped
twin for the store. Our reading; the paper does not say how it used the symmetry.
Figure 3's order: a new primitive +0.5; a movement like a known primitive, eq. 3; no movement,
then "outside workspace?": the target was out of the finger's reach -0.1, else (reached, nothing
moved) -0.2. A push that moved the object before running out of reach counts as a movement (the
exception in section 2.3). Novelty stays in [0, 1]. A push that moved nothing is still a trial
of Figure 3, which evaluates every action: its -0.2 or -0.1 brings boredom nearer. It leaves no
target point, so it is not one of the paper's counted trials (Table 3: one point per trial); the
learner reports it apart (`pushes_still` beside `pushes_moved`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from schemas.novelty import DEFAULT_SIMILAR_COUNT, SimilarCount

Evaluation = Literal["new_primitive", "similar", "no_movement", "unreachable"]

INITIAL_FACE_NOVELTY = 0.5
NEW_PRIMITIVE_BONUS = 0.5
NO_MOVEMENT_PENALTY = 0.2
UNREACHABLE_PENALTY = 0.1


def update_face_novelty(f: float, evaluation: Evaluation, similar_count: int = 0,
                        a: float = 0.01, b: float = 0.05) -> float:
    """Figure 3: the face novelty after one evaluated push (eq. 3 for a similar movement)."""
    if evaluation == "new_primitive":
        f = f + NEW_PRIMITIVE_BONUS
    elif evaluation == "similar":
        f = f - a * similar_count ** 2 + b
    elif evaluation == "no_movement":
        f = f - NO_MOVEMENT_PENALTY
    else:
        f = f - UNREACHABLE_PENALTY
    return float(min(1.0, max(0.0, f)))


def object_novelty(face_novelty: list[float]) -> float:
    """Eq. 2: the mean novelty of the object's faces."""
    return float(np.mean(face_novelty)) if face_novelty else 0.0


def bored_of_object(face_novelty: list[float], threshold: float) -> bool:
    """Eq. 2 below the threshold (the learner also waits until no face it can reach is left
    untried: `NoveltyExploreLearner._bored_of`)."""
    return object_novelty(face_novelty) < threshold


def bored_of_face(f: float, threshold: float) -> bool:
    """Boredom with a face: its novelty below the threshold."""
    return f < threshold


def normalised_displacement(shift_mm: tuple[float, float], rotation_deg: float,
                            size_mm: float) -> np.ndarray:
    """Eq. 9's Q: [dx / size, dz / size, rotation / 180] scaled to unit length."""
    a = max(-1.0, min(1.0, rotation_deg / 180.0))
    v = np.array([shift_mm[0] / size_mm, shift_mm[1] / size_mm, a])
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


@dataclass
class PushPrimitive:
    """Eq. 8's P_k = {Q_k, T_k, O_k, B_k}, plus the moves seen (for partial pushes later)."""

    face: int
    displacement: list[float]
    target_points: list[float]
    origin: dict[str, float]
    shifts_mm: list[list[float]] = field(default_factory=list)
    rotations_deg: list[float] = field(default_factory=list)
    mirrored: bool = False
    """Derived from the twin face's primitive by mirror symmetry (`mirror_primitive`)."""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able copy (for the learner's checkpoint)."""
        return asdict(self)


def merge(primitives: list[PushPrimitive], q: np.ndarray, face: int,
          dot_threshold: float = 0.85) -> int | None:
    """Eq. 12: the index of the same-face primitive most like Q with m > threshold, or None."""
    best, best_m = None, dot_threshold
    for i, p in enumerate(primitives):
        if p.face != face:
            continue
        m = float(np.dot(p.displacement, q))
        if m > best_m:
            best, best_m = i, m
    return best


def similar_movements(primitives: list[PushPrimitive], index: int,
                      per: SimilarCount = DEFAULT_SIMILAR_COUNT) -> int:
    """Eq. 3's C once a movement has merged into primitive `index`, that movement included:
    the similar movements of the whole shape (`object`) or of that primitive (`primitive`)."""
    if per == "primitive":
        return len(primitives[index].target_points) - 1
    return sum(len(p.target_points) - 1 for p in primitives)


def record_movement(primitives: list[PushPrimitive], q: np.ndarray, face: int, ratio: float,
                    origin: dict[str, float], shift_mm: tuple[float, float],
                    rotation_deg: float, dot_threshold: float = 0.85,
                    per: SimilarCount = DEFAULT_SIMILAR_COUNT) -> tuple[Evaluation, int, int]:
    """Section 2.4: add the target point to a similar primitive or start a new one.

    Returns the evaluation, the primitive's index and C (eq. 3, counted `per` object or
    primitive; 0 for a new primitive).
    """
    i = merge(primitives, q, face, dot_threshold)
    if i is None:
        primitives.append(PushPrimitive(face=face, displacement=[float(v) for v in q],
                                        target_points=[ratio], origin=dict(origin),
                                        shifts_mm=[list(shift_mm)], rotations_deg=[rotation_deg]))
        return "new_primitive", len(primitives) - 1, 0
    p = primitives[i]
    p.target_points.append(ratio)
    p.shifts_mm.append(list(shift_mm))
    p.rotations_deg.append(rotation_deg)
    return "similar", i, similar_movements(primitives, i, per)


def choose_face(face_novelty: list[float], reachable: list[bool], face_threshold: float,
                rng: np.random.Generator) -> int | None:
    """The most novel reachable face that is not boring (ties at random), or None."""
    options = [j for j, f in enumerate(face_novelty)
               if reachable[j] and not bored_of_face(f, face_threshold)]
    if not options:
        return None
    top = max(face_novelty[j] for j in options)
    best = [j for j in options if face_novelty[j] >= top - 1e-12]
    return int(best[int(rng.integers(len(best)))])


def mirror_twins(vertices: np.ndarray, tol_mm: float = 2.5) -> list[int]:
    """Each face's mirror image across the vertical line through the centroid (section 4: "only
    faces 1 and 2 were explored due to the object symmetry"): `twins[j]` is the face that
    pushing face j from the other side mirrors, `j` itself for a face the mirror maps onto
    itself, and every face its own twin when the polygon (N, 2; x right, z up) is not
    left-right symmetric within `tol_mm`."""
    p = np.asarray(vertices, dtype=float)
    n = len(p)
    mirrored = p * [-1.0, 1.0] + [2.0 * polygon_centroid(p)[0], 0.0]
    twins = []
    for j in range(n):
        a, b = mirrored[j], mirrored[(j + 1) % n]
        for k in range(n):
            c, d = p[k], p[(k + 1) % n]
            if max(np.hypot(*(a - d)), np.hypot(*(b - c))) <= tol_mm:
                twins.append(k)
                break
        else:
            return list(range(n))
    return twins


def mirror_primitive(p: PushPrimitive, face: int) -> PushPrimitive:
    """A primitive learned on one face, mirrored onto its twin `face`: the move's x and the
    rotation change sign, and a point at ratio t along the face lies at 1 - t on the twin (the
    mirror reverses the faces' counter-clockwise direction). The origin's orientation flips;
    its x stays, as the mirror axis is the object's, not the workspace's (the sequencer reads
    only the origin's height)."""
    x, y, a = p.displacement
    return PushPrimitive(face=face, displacement=[-x, y, -a],
                         target_points=[1.0 - t for t in p.target_points],
                         origin={**p.origin, "theta_deg": -p.origin.get("theta_deg", 0.0)},
                         shifts_mm=[[-dx, dz] for dx, dz in p.shifts_mm],
                         rotations_deg=[-r for r in p.rotations_deg], mirrored=True)


def outward_normals(vertices: np.ndarray) -> np.ndarray:
    """Unit outward normals (x right, z up) of a counter-clockwise polygon's faces."""
    p = np.asarray(vertices, dtype=float)
    d = np.roll(p, -1, axis=0) - p
    n = np.stack([d[:, 1], -d[:, 0]], axis=1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def looks_down(normal: np.ndarray) -> bool:
    """Whether a face with this outward normal lies on the mat (the finger cannot push it)."""
    return bool(normal[1] < -0.7)


def half_perimeter(vertices: np.ndarray) -> float:
    """Half a polygon's perimeter: the object size that scales eq. 9's displacement."""
    p = np.asarray(vertices, dtype=float)
    return float(np.hypot(*(np.roll(p, -1, axis=0) - p).T).sum()) / 2.0


def polygon_centroid(vertices: np.ndarray) -> np.ndarray:
    """The area centroid of a polygon (N, 2)."""
    p = np.asarray(vertices, dtype=float)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    a = cross.sum() / 2.0
    return np.array([((p[:, 0] + q[:, 0]) * cross).sum(),
                     ((p[:, 1] + q[:, 1]) * cross).sum()]) / (6.0 * a)


def resting_pose(polygon_mm: np.ndarray, face: int, x_mm: float) -> dict[str, float]:
    """A pose that sets the centred polygon on the mat on face `face` at x (placing an object).

    The object is lowered to 0.5 mm above the mat; the worker lets it settle.
    """
    n = outward_normals(polygon_mm)[face]
    theta = -math.pi / 2 - math.atan2(n[1], n[0])
    c, s = math.cos(theta), math.sin(theta)
    z = polygon_mm[:, 0] * s + polygon_mm[:, 1] * c
    return {"x_mm": float(x_mm), "z_mm": float(-z.min() + 0.5),
            "theta_deg": float(math.degrees(math.atan2(s, c)))}
