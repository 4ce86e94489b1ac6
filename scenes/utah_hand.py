"""A Utah/MIT-like four-fingered hand built with MjSpec, and its virtual-finger table (section 3).

The palm is at z = 0 with the fingers hanging down (-z). Index, middle and ring stand in a row
along x at y = +W/2; the thumb, permanently opposed to them, stands at y = -W/2. Each finger has
an abduction hinge and three coplanar flexion hinges (positive flexion closes toward the object,
positive abduction moves the tip toward +x), capsule links with a sphere tip, gravity
compensation, and a position servo per joint (16 actuators). A touch sensor on each tip reads
its normal contact force, as the paper's FSRs did: MuJoCo computes it in C inside mj_step, so a
trial can track every step's peak (the FSR hysteresis) for free, where summing mj_contactForce
in Python cost more than the step itself (22 us vs 17 us).

Geometry (bench/probe_es_geometry.py: noise-free CMA-ES, ~600 trials per goal, the paper's f
with weights 2/1/10 and the grasp's forces as force goal, 60x40x40 mm 75 g box):
- A prototype-like hand (bases 110 mm apart, links 45/30/25 mm, abduction axes along the
  opposition axis, tip torsional friction 0.005 m) floors the x goals at 3.4 deg (7.4 deg with
  the tips at 70 mm depth), stops the y goals 8 mm short and z = -10 mm 7.8 mm short.
- The x floor: abducting about the opposition axis spins each tip about its contact normal and
  torsional friction drags the object into a pitch about the thumb-finger line, the one
  rotation fingertip positions do not control. Floor vs torsional friction (160 mm hand):
  0.005 -> 12.3 deg, 0.002 -> 1.9 deg, 0.001 -> 0.27 deg; tilting the abduction axes 60 deg
  toward the finger (less spin per mm of travel) -> 0.06 deg. 0.001 m is the Hertzian soft-
  finger value for an 8 mm rubber tip under ~2 N (contact radius ~1.7 mm, torsion ~0.6 mu a).
- Reach: y = +-25 mm needs one tip to reach 25 mm further in while the other retreats 25 mm at
  the same depth: bases 160 mm apart, links 50/35/30 mm and the object 65 mm below the palm
  (a hook grasp: MCP about -2 deg, PIP = DIP about 50 deg) put every Table 2 goal in reach.
- With these defaults all six goals of Table 2 were reached to <= 0.11 mm and <= 0.07 deg.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from scenes.hand_parts import FingerFrame, add_finger, add_palm, add_servos
from schemas.es import HandSpec, VfMapRow

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring")
"""Thumb first: it is virtual finger 1 (index 0); the others form virtual finger 2."""

JOINTS: tuple[str, ...] = ("abd", "mcp", "pip", "dip")
"""Abduction, then the three coplanar flexion joints, proximal to distal."""

JOINT_RANGES_DEG: dict[str, tuple[float, float]] = {
    "abd": (-35.0, 35.0),
    "mcp": (-30.0, 95.0),
    "pip": (-15.0, 110.0),
    "dip": (-15.0, 95.0),
}
"""Roughly the Utah/MIT hand's travel, widened a little below zero so deltas can open a grasp."""

KP_FINGER = 2.0
KP_THUMB = 6.0
"""Servo stiffness (N m/rad): the thumb balances three fingers, so it is three times stiffer."""

def joint_names() -> list[str]:
    """The 16 joint names in the hand's canonical order (finger-major, then JOINTS)."""
    return [f"{f}_{j}" for f in FINGERS for j in JOINTS]


def tip_names() -> list[str]:
    """Fingertip geom names, in FINGERS order (the order of the tactile readings p_1..p_4)."""
    return [f"{f}_tip" for f in FINGERS]


def default_vf_map() -> list[VfMapRow]:
    """Section 3's table: thumb = VF1, index+middle+ring = VF2 with identical deltas; the last
    two flexion joints of each finger move together (dof 2), so a command has 6 numbers."""
    dof = {"abd": 0, "mcp": 1, "pip": 2, "dip": 2}
    return [
        VfMapRow(joint=f"{f}_{j}", vf=0 if f == "thumb" else 1, dof=dof[j], gain=1.0)
        for f in FINGERS
        for j in JOINTS
    ]


def command_size(rows: list[VfMapRow]) -> int:
    """Length of the command x a table expects: 3 numbers per virtual finger it uses."""
    return 3 * (max(r.vf for r in rows) + 1)


def vf_matrix(rows: list[VfMapRow], joints: list[str]) -> np.ndarray:
    """The linear map from command x to joint deltas, `dq = M @ x`, built from the table rows.

    Generic over the table: a row adds `gain` at (joint, 3*vf + dof); joints not named stay put.
    """
    index = {name: i for i, name in enumerate(joints)}
    m = np.zeros((len(joints), command_size(rows)))
    for r in rows:
        if r.joint not in index:
            raise ValueError(f"virtual-finger table names unknown joint {r.joint!r}")
        m[index[r.joint], 3 * r.vf + r.dof] += r.gain
    return m


def finger_frames(hand: HandSpec) -> dict[str, FingerFrame]:
    """Base positions and hinge axes of the four fingers for a hand spec."""
    w, s = hand.hand_width_mm / 2000.0, hand.finger_spacing_mm / 1000.0
    t = math.radians(hand.abduction_tilt_deg)
    c, sn = math.cos(t), math.sin(t)
    frames = {
        "thumb": FingerFrame((hand.thumb_offset_mm / 1000.0, -w, 0.0), (1, 0, 0), (0, -c, -sn)),
    }
    for name, x in (("index", s), ("middle", 0.0), ("ring", -s)):
        frames[name] = FingerFrame((x, w, 0.0), (-1, 0, 0), (0, -c, sn))
    return frames


def ranges_deg() -> dict[str, tuple[float, float]]:
    """Each joint's range (deg), by joint name."""
    return {name: JOINT_RANGES_DEG[name.split("_")[1]] for name in joint_names()}


def build_hand(spec: mujoco.MjSpec, hand: HandSpec, *, contact: dict) -> None:
    """Add palm, four fingers and 16 position servos to `spec` (ranges in degrees).

    `contact` holds the geom contact settings (friction, condim, solref, solimp) for the tips.
    """
    spec.compiler.degree = True
    palm = add_palm(spec, 0.06, hand.hand_width_mm / 2000.0 + 0.01)
    for name, frame in finger_frames(hand).items():
        add_finger(spec, palm, name, frame, hand, contact)
    add_servos(spec, joint_names(), ranges_deg(),
               {n: KP_THUMB if n.startswith("thumb") else KP_FINGER for n in joint_names()})
