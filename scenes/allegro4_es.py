"""A position-controlled four-fingered Allegro-like hand for the ES method, built with MjSpec.

The second hand of the registry (scenes/hands.py), to carry primitives learned on the
Utah/MIT-like hand to a hand of another shape. Same frame as that hand (palm at z = 0, fingers
hanging -z, index, middle and ring in a row along x at y = +W/2, the thumb opposed at y = -W/2)
and the same parts (scenes/hand_parts.py), but:
- the Allegro's long fingers (links 54/38/40 mm to the tip centre, as scenes/
  allegro_hand.py), which pinch the object nearly straight and deep (110 mm below the palm)
  instead of in a wide hook at 65 mm; the thumb stands 120 mm from the finger row (the
  Allegro's own 90 mm leaves the fingers too little travel outward for Table 2's y goals:
  their MCPs would have to bend back past the Allegro's -34 deg);
- the fingers abduct about the opposition axis itself (the Allegro's axes; no 60 deg tilt);
- the thumb's first hinge turns about the palm normal (a rotation that swings the tip along the
  finger row), not an abduction: `thumb_rot`, then MCP, PIP, DIP;
- the Allegro's travel (its joint ranges, rad converted to deg) and stiffer servos for the
  longer levers.
The finger pitch is 24 mm, not the Allegro's 35-45 mm: the 60 mm box the ES goals are learned
on must fit under three tips (scenes/allegro_hand.py grasps a longer prism).
"""

from __future__ import annotations

import math

import mujoco

from scenes.hand_parts import FingerFrame, add_finger, add_palm, add_servos
from schemas.es import HandSpec, VfMapRow

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring")
"""Thumb first, as on every ES hand: it is virtual finger 1 and the first tactile reading."""

FINGER_JOINTS: tuple[str, ...] = ("abd", "mcp", "pip", "dip")
THUMB_JOINTS: tuple[str, ...] = ("rot", "mcp", "pip", "dip")
"""The thumb's first hinge is a rotation about the palm normal; the fingers' an abduction."""

JOINT_RANGES_DEG: dict[str, tuple[float, float]] = {
    "abd": (-26.9, 26.9),
    "rot": (-40.0, 40.0),
    "mcp": (-34.4, 92.2),
    "pip": (-28.6, 98.0),
    "dip": (-28.6, 92.8),
}
"""scenes/allegro_hand.py's travel (rad) in degrees; the thumb turns +-40 deg."""

KP_FINGER = 3.0
KP_THUMB = 9.0
"""Servo stiffness (N m/rad): 1.5 times the Utah-like hand's, for fingers 132 mm long against
115 mm; the thumb again three times a finger (it balances three)."""

FIRST_GAIN: dict[str, float] = {"thumb": 2.47, "finger": 0.72}
"""Joint radians per radian of virtual-finger dof 0: the thumb's rotation (its tip is only
~32 mm from the axis) and the fingers' abduction (their tips hang ~110 mm below it)."""

FLEX_GAINS: dict[str, tuple[float, float]] = {"mcp": (0.15, -1.01), "pip": (0.63, 1.54),
                                              "dip": (0.63, 1.54)}
"""Joint radians per radian of virtual-finger dofs 1 and 2 (the MCP and the last two flexions
on the Utah/MIT-like hand): near-straight long fingers need the MCP and PIP/DIP mixed to move
the tip the way the hook grasp's joints do."""


def joint_names() -> list[str]:
    """The 16 joint names, finger-major (thumb first), proximal joint first."""
    return [f"{f}_{j}" for f in FINGERS
            for j in (THUMB_JOINTS if f == "thumb" else FINGER_JOINTS)]


def ranges_deg() -> dict[str, tuple[float, float]]:
    """Each joint's range (deg), by joint name."""
    return {name: JOINT_RANGES_DEG[name.split("_")[1]] for name in joint_names()}


def default_vf_map() -> list[VfMapRow]:
    """The virtual-finger table that gives a command the Utah/MIT-like hand's meaning: thumb =
    VF1, index+middle+ring = VF2 (identical deltas, PIP = DIP); dof 0 drives the hinge that
    moves the tip along the finger row (the thumb's rotation, the fingers' abduction), dofs 1
    and 2 the flexions mixed by `FLEX_GAINS`. The gains make each virtual parameter move the
    virtual fingertip as the Utah/MIT-like hand's does: J_a M_a = J_u M_u per virtual finger at
    the default box's grasp (J: the tip's Jacobian; `python -m bench.bench_second_hand
    --calibrate` solves it, exactly, and both virtual fingers get the same flexion mix to 0.01).
    On its 12 probes (x, y and z both ways, 0.05-0.25 rad) the box then translates 0.85-1.04
    times as far as on the other hand, its weighted pose change within 2 deg of the other's
    for y and z and 13-17 deg for x (here the box also yaws 2.5-5.6 deg: the thumb swings
    while the fingers' tips spin on it)."""
    rows = []
    for name in joint_names():
        finger, joint = name.split("_")
        vf = 0 if finger == "thumb" else 1
        if joint in ("rot", "abd"):
            rows.append(VfMapRow(joint=name, vf=vf, dof=0,
                                 gain=FIRST_GAIN["thumb" if vf == 0 else "finger"]))
        else:
            rows += [VfMapRow(joint=name, vf=vf, dof=dof, gain=gain)
                     for dof, gain in zip((1, 2), FLEX_GAINS[joint], strict=True)]
    return rows


def finger_frames(hand: HandSpec) -> dict[str, FingerFrame]:
    """Base positions and hinge axes: the thumb turns about -z (its tip, inward of its base,
    then moves toward +x), the fingers abduct about the opposition axis tilted by the spec."""
    w, s = hand.hand_width_mm / 2000.0, hand.finger_spacing_mm / 1000.0
    t = math.radians(hand.abduction_tilt_deg)
    c, sn = math.cos(t), math.sin(t)
    frames = {"thumb": FingerFrame((hand.thumb_offset_mm / 1000.0, -w, 0.0), (1, 0, 0),
                                   (0, 0, -1))}
    for name, x in (("index", s), ("middle", 0.0), ("ring", -s)):
        frames[name] = FingerFrame((x, w, 0.0), (-1, 0, 0), (0, -c, sn))
    return frames


def build_hand(spec: mujoco.MjSpec, hand: HandSpec, *, contact: dict) -> None:
    """Add palm, four fingers and 16 position servos to `spec` (ranges in degrees)."""
    spec.compiler.degree = True
    palm = add_palm(spec, 0.07, hand.hand_width_mm / 2000.0 + 0.01)
    for name, frame in finger_frames(hand).items():
        add_finger(spec, palm, name, frame, hand, contact,
                   first="rot" if name == "thumb" else "abd")
    add_servos(spec, joint_names(), ranges_deg(),
               {n: KP_THUMB if n.startswith("thumb") else KP_FINGER for n in joint_names()})
