"""Wire models of the novelty method (paper 002): the side-view pushing world, its trials, jobs,
learned shapes and push primitives, and their store lookups.

Conventions: the workspace is the vertical x-z plane (x right, z up, millimetres), seen by a
camera looking along +y; angles are counter-clockwise as the camera sees them. Image points are
pixels (u right, v down) as OpenCV and the paper's Table 1 give them.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from schemas.base import Finite, JobSpecBase, TrialRequestBase, TrialResultBase, Wire
from schemas.polygons import polygon_problem
from schemas.recording import RecordRequest, TrialRecording

Point = tuple[Finite, Finite]

ShapeMeasure = Literal["i1", "i2", "i3", "paper"]
"""Eq. 1's form: OpenCV's CONTOURS_MATCH_I1..I3, or `paper`, the printed sum of relative
differences (methods/shapes/identity.py)."""
DEFAULT_SHAPE_MEASURE: ShapeMeasure = "i3"
"""The measure that kept every same-shape pair and rejected the most other shapes by itself on
the camera-rendered family (bench/bench_shapes.py, BENCHMARKS.md)."""
_MEASURE_DOC = ("Eq. 1's form: i1, i2, i3 (OpenCV's matchShapes I1..I3) or paper (eq. 1 as "
                "printed: the sum of I3's relative differences).")
_THRESHOLD_DOC = ("Eq. 1 at most this (and the same vertex count and outline signature) is the "
                  "same shape; None: the measure's measured threshold (i1 0.1, i2 0.5, i3 0.1, "
                  "paper 0.15).")
POLYGON_DOC = ("Corners (x, z mm), counter-clockwise (a clockwise list is refused, not "
               "reversed): any simple polygon, convex or not (an L, a U), 5-150 mm across; no "
               "crossing or touching sides, no repeated points, no corner on a straight side.")
SimilarCount = Literal["primitive", "object"]
"""Whose movements eq. 3's C ("the number of times a similar movement has occurred") counts:
`object`, every movement like a known primitive of the shape so far; `primitive`, those like
the one primitive the movement merged into (methods/novelty/rules.py argues the reading)."""
DEFAULT_SIMILAR_COUNT: SimilarCount = "object"
MemoryMode = Literal["store", "fresh"]
"""Where a novelty job's shape memory starts: the shapes stored in its table, or empty."""
_MEMORY_DOC = ("store: start from the shapes earlier jobs stored in `table`, with their push "
               "primitives and novelty: a known object is recognised on its first look, only "
               "what it lacks is explored (faces never pushed where the finger reaches them, "
               "or more if a push finds something new), and its stored shape is updated in "
               "place; fresh: an empty memory, every object explored anew and stored as a new "
               "shape.")
UnpushedReason = Literal["mirror_twin", "blocked", "on_the_mat", "boring", "out_of_reach",
                         "ended"]
"""Why a face was never pushed when its object's exploration ended (UnpushedFace)."""
_UNPUSHED_DOC = (
    "The rule that let the object end with this face never pushed: mirror_twin, its mirror "
    "twin was explored and lends it its primitives mirrored (section 4's symmetry); blocked, "
    "a concave outline's notch hides it from the tip; on_the_mat, it lay on the mat (its "
    "outward normal points down) in the last view, so the finger cannot push it (Table 1's "
    "bottom face); boring, its novelty was under face_boredom before it was tried; "
    "out_of_reach, the finger could not approach it in the last view (section 4: faces in "
    "unreachable positions are ignored); ended, the object's exploration ended otherwise "
    "(max_trials, failed trials, no reachable face) before its turn.")
_SIMILAR_COUNT_DOC = ("Eq. 3's C: object counts every similar movement seen on the shape (the "
                      "reading Tables 1 and 3 fit), primitive only those like the primitive "
                      "merged into.")
_SIGNATURE_DOC = ("Also require the outlines' interior angles (within 5 deg) and sides (within "
                  "2% of the perimeter) to agree; False: eq. 1 and the vertex count alone, the "
                  "paper's rule, which compares moments only and so takes outlines of near-equal "
                  "moments for one shape, as the paper says it does, not a bug: a trapezoid, a "
                  "kite (eq. 1 I3 0.02-0.06 from the block as the camera sees them, under 0.1) "
                  "or the rhombus whose diagonals are the block's sides (identical invariants) "
                  "is the block, on the first look or any later one.")


class ShapeSpec(Wire):
    """A prism whose cross-section in the plane is a simple polygon, convex or not (x, z mm).

    The builder re-centres the polygon on its area centroid, so a pose is the centroid's; a
    concave outline (an L, a U) is built of convex parts (scenes/convex_parts.py).
    """

    name: str = Field("block", min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")
    polygon_mm: list[Point] = Field(
        default_factory=lambda: [(13.0, -19.0), (13.0, 19.0), (-13.0, 19.0), (-13.0, -19.0)],
        min_length=3, max_length=24, description=POLYGON_DOC)
    depth_mm: Finite = Field(30.0, ge=5, le=200, description="Extent along the view axis.")
    density_g_cm3: Finite = Field(0.6, gt=0, le=20, description="0.6: the probe's 18 g block.")
    color: Literal["white", "yellow"] = "white"

    @field_validator("polygon_mm")
    @classmethod
    def _simple_ccw(cls, pts: list[Point]) -> list[Point]:
        problem = polygon_problem(pts)
        if problem is not None:
            raise PydanticCustomError("polygon", problem)
        xs = [p[0] for p in pts]
        zs = [p[1] for p in pts]
        if max(max(xs) - min(xs), max(zs) - min(zs)) > 150 or min(
                max(xs) - min(xs), max(zs) - min(zs)) < 5:
            raise PydanticCustomError("polygon", "the shape must be 5-150 mm across")
        return pts


def regular_polygon(name: str, sides: int, radius_mm: float, **kw: object) -> ShapeSpec:
    """A regular polygon standing on a face (a flat side at the bottom)."""
    start = -math.pi / 2 - math.pi / sides
    pts = [(radius_mm * math.cos(start + 2 * math.pi * k / sides),
            radius_mm * math.sin(start + 2 * math.pi * k / sides)) for k in range(sides)]
    return ShapeSpec(name=name, polygon_mm=pts, **kw)


SHAPES: dict[str, ShapeSpec] = {
    "block": ShapeSpec(),
    "triangle": regular_polygon("triangle", 3, 23.0, color="yellow"),
    "octagon": regular_polygon("octagon", 8, 19.0),
    "pentagon": regular_polygon("pentagon", 5, 20.0, color="yellow"),
}
"""Figure 2's shapes: a 26x38 mm block, a triangle, a cylinder as an octagon, a pentagon."""


class PushWorld(Wire):
    """The finger, mat, camera and physics of the side-view workspace (section 3, Figure 5)."""

    link_mm: tuple[Finite, Finite, Finite] = Field(
        (75.0, 60.0, 40.0), description="Proximal to distal link lengths.")
    tip_radius_mm: Finite = Field(6.0, gt=1, le=20)
    base_x_mm: Finite = 0.0
    image_width: int = Field(640, ge=160, le=1280)
    image_height: int = Field(480, ge=120, le=960)
    fovy_deg: Finite = Field(45.0, gt=10, lt=120)
    camera_distance_mm: Finite = Field(200.0, gt=50, le=1000, description="Paper: about 20 cm.")
    camera_height_mm: Finite = Field(70.0, gt=0, le=300, description="Paper: about 7 cm.")
    mat_half_length_mm: Finite = Field(130.0, gt=20, le=1000)
    friction_mat: Finite = Field(0.7, gt=0, le=3)
    friction_object: Finite = Field(0.7, gt=0, le=3)
    friction_finger: Finite = Field(0.2, gt=0, le=3)
    timestep_s: Finite = Field(0.002, gt=0, le=0.005)
    push_speed_mm_s: Finite = Field(50.0, gt=1, le=500, description="Probe: fast pushes tip.")
    vision_period_s: Finite = Field(0.03, gt=0, le=0.5, description="Camera frame interval.")
    penetration_mm: Finite = Field(8.0, ge=0, le=50, description="How far past the face point the "
                                   "finger is commanded, so the servo presses on the face.")
    approach_mm: Finite = Field(8.0, ge=0, le=100, description="Start this far off the face.")
    max_push_s: Finite = Field(4.0, gt=0, le=60)


class ObjectPose(Wire):
    """The object's planar pose: its centroid (x, z mm) and orientation (deg, counter-clockwise)."""

    x_mm: Finite = 0.0
    z_mm: Finite = 19.0
    theta_deg: Finite = 0.0


class SomMap(Wire):
    """A Kohonen map on a rows x cols lattice; each node pairs a tip pixel with joint angles."""

    curl: Literal[1, -1] = Field(1, description="The flexion sign it was babbled with: 1 curls "
                                 "the tip toward +x (for pushes to the right), -1 toward -x.")
    rows: int = Field(ge=2, le=64)
    cols: int = Field(ge=2, le=64)
    px: list[Point] = Field(min_length=4, max_length=4096)
    q: list[tuple[Finite, Finite, Finite]] = Field(min_length=4, max_length=4096)
    reach_px: Finite = Field(gt=0, description="A point farther than this from every node is "
                             "outside the finger's workspace.")

    @model_validator(mode="after")
    def _sizes(self) -> SomMap:
        if not len(self.px) == len(self.q) == self.rows * self.cols:
            raise ValueError("px and q must each hold rows * cols nodes")
        return self


MAX_KNOWN_SHAPES = 256
"""Known shapes one push request carries at most (a job's stored ones and its own)."""


class KnownShape(Wire):
    """A shape of the memory, as its polygon in the image, for matchShapes."""

    key: str = Field(min_length=1, max_length=200, description="A stored shape's id, or the "
                     "job's key for a shape it met first.")
    vertices_px: list[Point] = Field(min_length=3, max_length=64)


class Observation(Wire):
    """What vision saw of the object in one frame (section 2.2); empty `vertices_px`: not found."""

    vertices_px: list[tuple[float, float]] = Field(
        default_factory=list, description="Counter-clockwise on screen, from the bottom-right.")
    vertices_mm: list[tuple[float, float]] = Field(default_factory=list)
    pose: ObjectPose | None = None
    hu: list[float] = Field(default_factory=list, description="The seven Hu invariants.")
    touches_border: bool = False

    @property
    def found(self) -> bool:
        """Whether vision found the object in the frame."""
        return bool(self.vertices_px)


class ShapeMatch(Wire):
    """The known shape this outline is (key None: a new shape) and the nearest one, filled
    whenever the memory holds a shape, of another vertex count too."""

    key: str | None = None
    distance: float | None = Field(None, description="Eq. 1 to the nearest known shape.")
    nearest: str | None = Field(None, description="The nearest known shape's key.")
    signature_distance: float | None = Field(
        None, description="The nearest's outline signature distance in units of its "
        "tolerances (<= 1 agrees); None for another vertex count or no signature asked.")


class SomBabbleRequest(TrialRequestBase):
    """Motor babbling: hold each joint pose (rad) and look for the fingertip LED (section 2.1).

    Given `targets_px` and `som` instead, the poses come from the map (its positioning test).
    """

    kind: Literal["som_babble"] = "som_babble"
    world: PushWorld = PushWorld()
    joints: list[tuple[Finite, Finite, Finite]] = Field(default_factory=list, max_length=4000)
    targets_px: list[Point] = Field(default_factory=list, max_length=4000)
    som: SomMap | None = None

    @model_validator(mode="after")
    def _one_of(self) -> SomBabbleRequest:
        if bool(self.joints) == bool(self.targets_px):
            raise ValueError("give joint poses or target pixels, not both or neither")
        if self.targets_px and self.som is None:
            raise ValueError("som: target pixels need the map that reaches them")
        return self


class SomBabbleResult(TrialResultBase):
    """The LEDs seen for each pose (None: not seen) and, for scoring, the true tip pixel."""

    kind: Literal["som_babble"] = "som_babble"
    joints: list[tuple[float, float, float]] = Field(description="The poses held.")
    tip_px: list[tuple[float, float] | None]
    distal_px: list[tuple[float, float] | None]
    true_tip_px: list[tuple[float, float]]
    mm_per_px: float = Field(description="Image scale in the finger's plane.")


PUSH_RECORD_HZ = 20.0
"""A push's recording rate: a 3 s push is 60 samples of the finger and object."""

PushOutcome = Literal["observed", "stopped", "unreachable", "no_movement", "lost"]


class NoveltyPushRequest(TrialRequestBase):
    """Place the object, look, and push face `face` at `ratio` through the SOM (section 2.4).

    `face` None only observes. Workers hold no state: the start pose, the map and the shape
    memory travel with every request.
    """

    kind: Literal["novelty_push"] = "novelty_push"
    world: PushWorld = PushWorld()
    shape: ShapeSpec = ShapeSpec()
    start: ObjectPose = ObjectPose()
    face: int | None = Field(None, ge=0, le=63)
    ratio: Finite = Field(0.5, ge=0, le=1, description="0 and 1: the face's end points.")
    som: SomMap | None = None
    known_shapes: list[KnownShape] = Field(default_factory=list, max_length=MAX_KNOWN_SHAPES)
    match_threshold: Finite | None = Field(None, ge=0, le=100, description=_THRESHOLD_DOC)
    match_measure: ShapeMeasure = Field(DEFAULT_SHAPE_MEASURE, description=_MEASURE_DOC)
    match_signature: bool = Field(True, description=_SIGNATURE_DOC)
    stop_after_mm: Finite | None = Field(None, gt=0, le=500, description="End the push once "
                                         "the object has moved this far (a partial primitive).")
    record: RecordRequest | None = Field(
        default_factory=lambda: RecordRequest(hz=PUSH_RECORD_HZ, images=True),
        description="Record the finger, the object and the camera's before and after frames "
        "for viewers (every push by default); None records nothing.")

    @model_validator(mode="after")
    def _needs_som(self) -> NoveltyPushRequest:
        if self.face is not None and self.som is None:
            raise ValueError("som: a push needs the SOM to move the fingertip")
        return self


class NoveltyPushResult(TrialResultBase):
    """What vision saw before and after, the outcome (Figure 3), and the true poses for chaining."""

    kind: Literal["novelty_push"] = "novelty_push"
    before: Observation
    after: Observation
    match: ShapeMatch = ShapeMatch()
    outcome: PushOutcome
    moved: bool = False
    rotation_deg: float = Field(0.0, description="Rotation tracked frame to frame by vision.")
    target_px: tuple[float, float] | None = None
    tip_path_px: list[tuple[float, float]] = Field(default_factory=list)
    true_start: ObjectPose
    true_end: ObjectPose
    recording: TrialRecording | None = Field(None, description="What `record` asked for.")


class SomCalibrateJob(JobSpecBase):
    """Babble, train the Kohonen map, measure its positioning error, store it (section 2.1)."""

    kind: Literal["som_calibrate"] = "som_calibrate"
    world: PushWorld = PushWorld()
    samples: int = Field(600, ge=20, le=20_000, description="Random joint poses to babble.")
    batch: int = Field(150, ge=1, le=4000, description="Poses per trial.")
    rows: int = Field(20, ge=2, le=64, description="Rows of the map's lattice.")
    cols: int = Field(20, ge=2, le=64, description="Columns of the map's lattice.")
    epochs: int = Field(40, ge=0, le=10_000, description="Training passes over the samples.")
    test_points: int = Field(100, ge=0, le=4000, description="Babbled points held out to "
                             "measure the positioning error.")
    base_range_deg: tuple[Finite, Finite] = Field(
        (-75.0, 75.0), description="Range the knuckle (base) joint is babbled over.")
    flex_deg: Finite = Field(95.0, gt=0, le=120, description="Middle and distal joints flex "
                             "together, by up to this much either way (see the learner).")
    table: str = Field("default", min_length=1, max_length=100)


class NoveltyExploreJob(JobSpecBase):
    """Explore each object by pushing its faces until bored (sections 2.3-2.4).

    Objects are presented one after another ("wait for new object"); the shape memory persists
    across them and, with `memory` "store", across jobs (a known shape is extended, not
    explored anew).
    """

    kind: Literal["novelty_explore"] = "novelty_explore"
    som_id: str = Field(min_length=1, max_length=200, description="The stored SOM primitive.")
    world: PushWorld = PushWorld()
    objects: list[ShapeSpec] = Field(default_factory=lambda: [ShapeSpec()], min_length=1,
                                     max_length=32)
    a: Finite = Field(0.01, ge=0, le=1, description="Eq. 3's a.")
    b: Finite = Field(0.05, ge=-1, le=1, description="Eq. 3's b.")
    similar_count: SimilarCount = Field(DEFAULT_SIMILAR_COUNT, description=_SIMILAR_COUNT_DOC)
    face_boredom: Finite = Field(0.1, ge=0, le=1, description="A face below this is boring.")
    object_boredom: Finite = Field(0.3, ge=0, le=1, description="Bored when eq. 2 falls below.")
    merge_dot: Finite = Field(0.85, ge=-1, le=1, description="Eq. 12's threshold.")
    match_threshold: Finite | None = Field(None, ge=0, le=100, description=_THRESHOLD_DOC)
    match_measure: ShapeMeasure = Field(DEFAULT_SHAPE_MEASURE, description=_MEASURE_DOC)
    match_signature: bool = Field(True, description=_SIGNATURE_DOC)
    max_trials: int = Field(60, ge=1, le=10_000, description="Pushes per object at most.")
    symmetry: bool = Field(True, description="Explore one face of each mirror pair (section 4: "
                           "'only faces 1 and 2 were explored due to the object symmetry') and "
                           "give its primitives, mirrored, to the twin.")
    start_x_range_mm: tuple[Finite, Finite] = Field(
        (-35.0, 35.0), description="Range of x an object is placed at, drawn per placement.")
    ratio_range: tuple[Finite, Finite] = Field(
        (0.05, 0.95), description="Range of push points along a face (0 and 1: its ends).")
    table: str = Field("default", min_length=1, max_length=100)
    memory: MemoryMode = Field("store", description=_MEMORY_DOC)


class UnpushedFace(Wire):
    """A face its object's exploration ended without pushing, and the rule that allowed it."""

    face: int = Field(ge=0, le=63)
    reason: UnpushedReason = Field(description=_UNPUSHED_DOC)


class SomData(Wire):
    """A trained kinematic map with its measured positioning error."""

    kind: Literal["som"] = "som"
    world: PushWorld
    maps: list[SomMap] = Field(min_length=1, max_length=2, description="One per curl sign.")
    samples_seen: int
    error_px_median: float | None = None
    error_px_p90: float | None = None
    error_mm_median: float | None = None
    nearest_sample_px_median: float | None = Field(
        None, description="Baseline: the nearest babbled sample's pose, no map.")

    def map_for(self, curl: int) -> SomMap:
        """The map babbled with this curl sign (the first map if there is only one)."""
        return next((m for m in self.maps if m.curl == curl), self.maps[0])


class ShapeData(Wire):
    """A shape of the memory (eqs. 4-6, 11): vertices, face and object novelty, its primitives."""

    kind: Literal["shape"] = "shape"
    key: str
    name: str = Field("", description="The object the learner met it as (for people only).")
    vertices_px: list[tuple[float, float]]
    hu: list[float]
    face_novelty: list[float]
    object_novelty: float
    primitive_keys: list[str] = Field(description="Its push primitives' keys: each is stored "
                                      "at the shape's id with the key's tail after the shape's "
                                      "key (`.p0`, `.m2`; methods/shapes/stored.py).")
    trials: int
    bored: bool
    pushed_faces: list[int] | None = Field(None, description="The faces pushed at least once "
                                           "(None: stored before Dexlab kept them).")
    unpushed_faces: list[UnpushedFace] | None = Field(
        None, description="The faces never pushed when its last exploration ended, each with "
        "the rule that allowed it (None: stored before Dexlab kept them).")


class PushPrimitiveData(Wire):
    """A push primitive (eqs. 7-10): displacement Q, target points T, face index B, origin O."""

    kind: Literal["push_primitive"] = "push_primitive"
    shape_key: str
    face: int
    displacement: tuple[float, float, float] = Field(
        description="[x, y, a]: the centroid's move over the object's size and the rotation "
                    "over 180 deg, normalised to unit length.")
    target_points: list[float]
    origin: ObjectPose
    shift_mm: tuple[float, float] = Field(description="The median centroid move seen (x, z).")
    rotation_deg: float = Field(description="The median rotation seen.")
    mirrored: bool = Field(False, description="Derived from the twin face's primitive by the "
                           "shape's mirror symmetry; never pushed on this face.")


class ShapeMatchQuery(Wire):
    """Which stored shape is this? Give the polygon (pixels) or its seven Hu invariants."""

    method: Literal["shape_match"] = "shape_match"
    vertices_px: list[Point] | None = Field(None, min_length=3, max_length=256)
    hu: list[Finite] | None = Field(None, min_length=7, max_length=7, description=(
        "Without an outline there is no vertex count or signature: eq. 1 alone decides."))
    threshold: Finite | None = Field(None, ge=0, le=100, description=_THRESHOLD_DOC)
    measure: ShapeMeasure = Field(DEFAULT_SHAPE_MEASURE, description=_MEASURE_DOC)
    signature: bool = Field(True, description=_SIGNATURE_DOC)
    table: str | None = None

    @model_validator(mode="after")
    def _one_of(self) -> ShapeMatchQuery:
        if (self.vertices_px is None) == (self.hu is None):
            raise ValueError("give exactly one of vertices_px and hu")
        return self


class ShapeMatchAnswer(Wire):
    """The stored shape the query is (None: a new shape) and the nearest stored shape, filled
    whenever the table holds a shape, of another vertex count too."""

    method: Literal["shape_match"] = "shape_match"
    shape_id: str | None
    distance: float | None = Field(description="Eq. 1 to the nearest stored shape.")
    nearest_id: str | None = None
    signature_distance: float | None = Field(
        None, description="The nearest's outline signature distance in units of its "
        "tolerances (<= 1 agrees); None for another vertex count, a query by Hu invariants, "
        "or no signature asked.")


class PushPrimitivesQuery(Wire):
    """The push primitives learned for a stored shape."""

    method: Literal["push_primitives"] = "push_primitives"
    shape_id: str = Field(min_length=1, max_length=200)


class PushPrimitivesAnswer(Wire):
    method: Literal["push_primitives"] = "push_primitives"
    shape_id: str
    primitive_ids: list[str]
    primitives: list[PushPrimitiveData]
