"""Wire models of the ES table's look-ups: a store query for a command by goal and grasp
(section 2.2's interpolation), the combination of primitives, their answers, and the result of
an `es_apply` job that carries a looked-up command to a new object."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from schemas.base import Finite, Wire
from schemas.es import HandSpec, ObjectSpec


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
    hand: HandSpec | None = Field(
        None, description="The hand hand_config was measured on and the command is for; None: "
        "the table's own (only) hand. A table with no entries of this hand carries the command "
        "of its other hand (methods/es/lookup.py says how).")


class EsLookupAnswer(Wire):
    """The interpolated command, the neighbours it came from, and whether the query lay outside
    the table (methods/es/lookup.py `reach` says how that is decided)."""

    method: Literal["es_table"] = "es_table"
    command: list[float]
    neighbours: list[EsNeighbour]
    extrapolated: bool = Field(False, description=(
        "The measured configuration or the goal is farther from the nearest table entry than "
        "the two entries the lookup interpolates between are from each other: an extrapolated "
        "command, not to be trusted like an interpolated one."))
    nearest_config_distance: float = Field(
        0.0, description="|j_m - j_p| (rad): the configuration to its nearest row.")
    config_spacing: float = Field(
        0.0, description="|j_p - j_q| (rad) of the two rows used (0 with one row).")
    nearest_goal_distance: float = Field(
        0.0, description="|g* - g_r| (mm and deg): the goal to its nearest table goal.")
    goal_spacing: float = Field(
        0.0, description="|g_r - g_s| (mm and deg) of the two goals used (0 with one goal).")
    carried_from: HandSpec | None = Field(
        None, description="The hand the entries were learned on, when it is not the query's: "
        "the command was carried over by goal alone (configuration distances are then 0).")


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



class EsApplyResult(Wire):
    """What an `es_apply` job did: the command, where it came from, and the pose it reached.

    Errors are `pose_errors` of the goal against the noise-free pose (`true_perception`) and
    against the measured one; f is section 2's metric of the measured perception (forces
    against the grasp's), with the learner's drop penalty.
    """

    object: ObjectSpec
    goal: list[float] = Field(description="The 6-D pose goal g* (mm, deg).")
    table: str
    hand_config: list[float] = Field(description="j_m: joint angles after the grasp (rad).")
    command: list[float] = Field(description="The virtual-finger command executed (rad).")
    lookup: EsLookupAnswer | None = Field(
        description="The table lookup that gave `command`; None when the job gave it.")
    held_at_zero: bool | None = Field(description="The grasp alone (a zero command) held the "
                                      "object; None when no grasp trial was needed.")
    perception: list[float] = Field(description="Measured final pose change and forces.")
    true_perception: list[float] = Field(description="The same without sensor noise.")
    position_error_mm: float
    orientation_error_deg: float
    measured_position_error_mm: float
    measured_orientation_error_deg: float
    f: float
    reached: bool = Field(description="f >= the job's threshold.")
    dropped: bool
    trials: int = Field(description="Trials counted, failed attempts included.")
    stored: bool = Field(description="The outcome was stored as a primitive of `table`.")

    @property
    def extrapolated(self) -> bool:
        """The command was looked up for a configuration or goal outside the table."""
        return self.lookup is not None and self.lookup.extrapolated

    @property
    def neighbours(self) -> list[EsNeighbour]:
        """The table entries the command was interpolated from (none for a given command)."""
        return [] if self.lookup is None else self.lookup.neighbours

    @property
    def carried_from(self) -> HandSpec | None:
        """The hand the looked-up command was learned on when it is not the scene's hand."""
        return None if self.lookup is None else self.lookup.carried_from
