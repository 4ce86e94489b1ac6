"""Wire models of the Fuentes & Nelson method: scenes, ES trials, ES jobs, table entries, lookup."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from schemas.base import Finite, JobSpecBase, TrialRequestBase, TrialResultBase, Wire

DEFAULT_WEIGHTS: tuple[float, ...] = (2, 2, 2, 1, 1, 1, 10, 10, 10, 10)
"""Section 3: mm, degrees and newtons weighted 2, 1 and 10."""


class ObjectSpec(Wire):
    """A grasped prototype or test object.

    `size_mm` is the bounding box (x, y, z) in the hand frame; for a cylinder or a hexagonal
    prism the first two are its diameter (across corners for the hexagon) and z is its length.
    """

    shape: Literal["box", "cylinder", "hex_prism"] = "box"
    size_mm: tuple[Finite, Finite, Finite] = (60.0, 40.0, 40.0)
    mass_g: Finite = Field(75.0, gt=0, le=5000)
    name: str = Field("", max_length=100)

    @model_validator(mode="after")
    def _positive(self) -> ObjectSpec:
        if any(s <= 0 or s > 500 for s in self.size_mm):
            raise ValueError("size_mm: every extent must be in (0, 500] mm")
        return self


class VfMapRow(Wire):
    """One row of the virtual-to-real table: joint `joint` moves by `gain * x[3*vf + dof]`."""

    joint: str = Field(min_length=1, max_length=64)
    vf: int = Field(ge=0, le=7)
    dof: int = Field(ge=0, le=2)
    gain: Finite = 1.0


class NoiseSpec(Wire):
    """Sensor noise of a trial (section 3: a magnetic tracker and Interlink FSRs); the defaults'
    reasons are in workers/sensing/es_noise.py."""

    pose_mm: Finite = Field(0.5, ge=0, le=50)
    pose_deg: Finite = Field(0.5, ge=0, le=45)
    force_n: Finite = Field(0.05, ge=0, le=10)
    hysteresis: Finite = Field(0.1, ge=0, le=1, description="Fraction of the trial's peak force "
                               "excess the tactile sensor still reports when the load falls.")


class HandSpec(Wire):
    """A hand to build; the virtual-finger mapping is data, so another hand is another table.

    The geometry defaults are where a probe reached every Table 2 goal with < 0.1 deg of tilt
    (the figures are in the docstring of workers/scenes/utah_hand.py).
    """

    name: str = "utah_mit"
    vf_map: list[VfMapRow] | None = Field(
        None, description="Virtual-to-real table; None means the hand's own default table."
    )
    finger_spacing_mm: Finite = Field(20.0, gt=0, le=80, description="Between finger bases.")
    hand_width_mm: Finite = Field(
        160.0, gt=30, le=300, description="Thumb base to finger row, across the object."
    )
    thumb_offset_mm: Finite = Field(
        0.0, ge=-80, le=80, description="Thumb base along the finger row (0: facing the middle)."
    )
    abduction_tilt_deg: Finite = Field(
        60.0, ge=0, le=90, description="Abduction axes tilted from the opposition axis toward "
        "the finger's length (0: along the opposition axis, 90: along the finger)."
    )
    link_lengths_mm: tuple[Finite, Finite, Finite] = (50.0, 35.0, 30.0)
    tip_radius_mm: Finite = Field(8.0, gt=1, le=30)
    torsional_friction: Finite = Field(
        0.001, ge=0, le=0.05, description="Fingertip spin friction (m), MuJoCo's friction[1]."
    )
    grasp_depth_mm: Finite = Field(
        65.0, gt=20, le=250, description="Object centre (and fingertip contacts) below the palm."
    )
    squeeze_mm: Finite = Field(
        6.0, gt=0, le=30, description="Servo targets put each tip this far past first contact."
    )


class FixtureSpec(Wire):
    """A hexagonal hole for the insertion task (section 3.1), sized and placed from the peg.

    The hole fits the grasped hexagonal prism with `clearance_mm` on every flat; after the grasp
    its axis stands `offset_mm` from the peg's axis and its top `gap_mm` below the peg's bottom.
    """

    shape: Literal["hex_hole"] = "hex_hole"
    clearance_mm: Finite = Field(1.0, gt=0, le=20, description="Gap per flat, peg to hole.")
    depth_mm: Finite = Field(15.0, gt=1, le=100)
    wall_mm: Finite = Field(10.0, gt=1, le=50)
    offset_mm: tuple[Finite, Finite] = (0.0, 0.0)
    gap_mm: Finite = Field(4.0, ge=0, le=50)
    yaw_deg: Finite = Field(0.0, ge=-30, le=30, description="Hole turned about the vertical.")
    friction: Finite = Field(0.3, gt=0, le=2, description="Sliding friction of the hole's walls.")


class EsScene(Wire):
    """A hand grasping one object (the scene hash keys the workers' model and grasp caches)."""

    hand: HandSpec = HandSpec()
    object: ObjectSpec = ObjectSpec()
    timestep_s: Finite = Field(0.002, gt=0, le=0.01)
    fixture: FixtureSpec | None = Field(
        None, description="A hole to insert the object into (needs a hex_prism object)."
    )

    @model_validator(mode="after")
    def _fixture_fits(self) -> EsScene:
        if self.fixture is not None and self.object.shape != "hex_prism":
            raise ValueError("fixture: the hexagonal hole takes a hex_prism object")
        return self


class EsTrialRequest(TrialRequestBase):
    """Grasp (cached), execute virtual-finger command `x` (radians), settle, perceive."""

    kind: Literal["es_trial"] = "es_trial"
    scene: EsScene = EsScene()
    command: list[Finite] = Field(default_factory=lambda: [0.0] * 6, min_length=1, max_length=24)
    noise: NoiseSpec = NoiseSpec()


class EsTrialResult(TrialResultBase):
    """Perception `p = [x, y, z, az, el, roll, p_1..p_n]` (mm, deg, N) relative to the grasp."""

    kind: Literal["es_trial"] = "es_trial"
    perception: list[float]
    true_perception: list[float] = Field(description="The same without noise (scoring only).")
    hand_config: list[float] = Field(description="Joint angles after the grasp: the table's j.")
    grasp_forces: list[float] = Field(description="Fingertip forces measured after the grasp (N).")
    dropped: bool = False


class EsGoal(Wire):
    """A perceptual goal: a pose change (mm, deg) and fingertip forces (None: keep the grasp's)."""

    pose: tuple[Finite, Finite, Finite, Finite, Finite, Finite]
    forces: list[Finite] | None = None
    name: str = ""


class OptimizerSpec(Wire):
    """Which ask/tell optimiser learns a primitive, and its settings (section 2.2 notation)."""

    method: Literal["modified_es", "one_plus_one", "cma"] = "modified_es"
    sigma0: Finite = Field(0.05, gt=0, le=1, description="Initial mutation std (rad).")
    lambda0: Finite = Field(0.05, gt=0, le=1, description="Initial extrapolation length (rad).")
    c_d: Finite = Field(1.2, gt=1, le=3, description="Step-size change factor c_d > 1.")
    alpha: Finite = Field(0.5, gt=0, lt=1, description="Memory of the gradient estimate z.")
    window: int = Field(10, ge=1, le=1000, description="Success-rate window (footnote 2).")
    threshold: Finite = Field(-25.0, le=0, description="Stop once the parent's f reaches this.")
    max_generations: int = Field(200, ge=1, le=10_000)
    x0: list[Finite] | None = Field(None, description="Starting command; None is zeros.")


class EsPrimitiveJob(JobSpecBase):
    """Learn one primitive: one object, one goal."""

    kind: Literal["es_primitive"] = "es_primitive"
    scene: EsScene = EsScene()
    goal: EsGoal = EsGoal(pose=(25, 0, 0, 0, 0, 0))
    optimizer: OptimizerSpec = OptimizerSpec()
    weights: list[Finite] = Field(default_factory=lambda: list(DEFAULT_WEIGHTS))
    noise: NoiseSpec = NoiseSpec()
    table: str = Field("default", min_length=1, max_length=100)


class EsTableJob(JobSpecBase):
    """Learn a primitive table: every prototype object x every goal, in parallel."""

    kind: Literal["es_table"] = "es_table"
    hand: HandSpec = HandSpec()
    objects: list[ObjectSpec] = Field(default_factory=lambda: [ObjectSpec()], min_length=1,
                                      max_length=64)
    goals: list[EsGoal] = Field(default_factory=lambda: [EsGoal(pose=(25, 0, 0, 0, 0, 0))],
                                min_length=1, max_length=64)
    optimizer: OptimizerSpec = OptimizerSpec()
    weights: list[Finite] = Field(default_factory=lambda: list(DEFAULT_WEIGHTS))
    noise: NoiseSpec = NoiseSpec()
    table: str = Field("default", min_length=1, max_length=100)
    timestep_s: Finite = Field(0.002, gt=0, le=0.01)


class EsPrimitiveData(Wire):
    """One learned table entry: command x for hand configuration j and goal g."""

    kind: Literal["es"] = "es"
    table: str
    object: ObjectSpec
    hand_config: list[float]
    goal: list[float] = Field(description="The 6-D pose goal the entry was learned for.")
    command: list[float]
    final_perception: list[float]
    true_perception: list[float] = Field(
        default_factory=list, description="The final measurement without sensor noise (scoring).")
    f: float
    generations: int
    trials: int
    reached: bool


class EsNeighbour(Wire):
    """A table entry the lookup used, with its distances and interpolation weight."""

    primitive_id: str
    config_distance: float
    goal_distance: float
    weight: float


class EsLookupQuery(Wire):
    """Section 2.2's lookup: measured configuration j_m and goal g* -> command x*."""

    method: Literal["es_table"] = "es_table"
    table: str = Field("default", min_length=1, max_length=100)
    hand_config: list[Finite] = Field(min_length=1, max_length=64)
    goal: list[Finite] = Field(min_length=1, max_length=64)


class EsLookupAnswer(Wire):
    """The interpolated command and the neighbours it came from."""

    method: Literal["es_table"] = "es_table"
    command: list[float]
    neighbours: list[EsNeighbour]


class EsCombineQuery(Wire):
    """Section 2's algebra: a new manipulation x = sum_k s_k x_k of stored ES primitives."""

    method: Literal["es_combine"] = "es_combine"
    primitive_ids: list[str] = Field(min_length=1, max_length=64)
    scales: list[Finite] = Field(min_length=1, max_length=64)

    @model_validator(mode="after")
    def _one_scale_each(self) -> EsCombineQuery:
        if len(self.scales) != len(self.primitive_ids):
            raise ValueError("scales: give one scale per primitive id")
        return self


class EsCombineAnswer(Wire):
    """The combined command, and the goals the parts were learned for, scaled the same way."""

    method: Literal["es_combine"] = "es_combine"
    command: list[float]
    goal: list[float] = Field(description="sum_k s_k g_k: roughly what the command should do.")

