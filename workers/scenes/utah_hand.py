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
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import root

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


def vf_table(hand: HandSpec) -> list[VfMapRow]:
    """The hand's virtual-to-real table: the spec's own, or the default one."""
    return list(hand.vf_map) if hand.vf_map is not None else default_vf_map()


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


@dataclass(frozen=True)
class FingerFrame:
    """Where one finger stands and how its hinges point (hand frame, metres)."""

    base: tuple[float, float, float]
    flex_axis: tuple[float, float, float]
    abd_axis: tuple[float, float, float]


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


def flexion_ik(hand: HandSpec, inward: float, depth: float,
               guess: tuple[float, float] = (-0.2, 0.8)) -> tuple[float, float]:
    """MCP and PIP = DIP angles (rad) that put a finger's tip centre `inward` (toward the
    object) and `depth` below its base, in the flexion plane (m); the guess picks the
    knuckle-out branch. Raises ValueError if out of reach or outside the joint ranges."""
    l1, l2, l3 = (v / 1000.0 for v in hand.link_lengths_mm)

    def residual(q: np.ndarray) -> np.ndarray:
        a, b = q
        return np.array([l1 * math.sin(a) + l2 * math.sin(a + b) + l3 * math.sin(a + 2 * b)
                         - inward,
                         l1 * math.cos(a) + l2 * math.cos(a + b) + l3 * math.cos(a + 2 * b)
                         - depth])

    sol = root(residual, x0=guess, method="hybr", tol=1e-12)
    mcp, pipdip = (float(v) for v in sol.x)
    lo = np.radians([JOINT_RANGES_DEG["mcp"][0], max(JOINT_RANGES_DEG["pip"][0],
                                                     JOINT_RANGES_DEG["dip"][0])])
    hi = np.radians([JOINT_RANGES_DEG["mcp"][1], min(JOINT_RANGES_DEG["pip"][1],
                                                     JOINT_RANGES_DEG["dip"][1])])
    ok = np.abs(residual(sol.x)).max() < 1e-6 and (lo <= sol.x).all() and (sol.x <= hi).all()
    if not ok:
        raise ValueError(f"a fingertip cannot reach {1000 * inward:.1f} mm inward at "
                         f"{1000 * depth:.1f} mm depth")
    return mcp, pipdip


def build_hand(spec: mujoco.MjSpec, hand: HandSpec, *, contact: dict) -> None:
    """Add palm, four fingers and 16 position servos to `spec` (ranges in degrees).

    `contact` holds the geom contact settings (friction, condim, solref, solimp) for the tips;
    hand geoms use contype 2 / conaffinity 0, so they never collide with each other.
    """
    if hand.name != "utah_mit":
        raise ValueError(f"unknown hand {hand.name!r}; this builder makes 'utah_mit'")
    spec.compiler.degree = True
    l1, l2, l3 = (v / 1000.0 for v in hand.link_lengths_mm)
    tip_r = hand.tip_radius_mm / 1000.0
    link_r = min(0.6 * tip_r, 0.007)
    w = hand.hand_width_mm / 2000.0
    palm = spec.worldbody.add_body(name="palm")
    palm.add_geom(name="palm", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.06, w + 0.01, 0.008],
                  pos=[0, 0, 0.012], contype=2, conaffinity=0, rgba=[0.5, 0.5, 0.55, 1])
    for name, frame in finger_frames(hand).items():
        body = palm.add_body(name=f"{name}_proximal", pos=list(frame.base), gravcomp=1.0)
        body.add_joint(name=f"{name}_abd", type=mujoco.mjtJoint.mjJNT_HINGE,
                       axis=list(frame.abd_axis))
        body.add_joint(name=f"{name}_mcp", type=mujoco.mjtJoint.mjJNT_HINGE,
                       axis=list(frame.flex_axis))
        body.add_geom(name=f"{name}_link1", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                      fromto=[0, 0, 0, 0, 0, -l1], size=[link_r, 0, 0], contype=2,
                      conaffinity=0, mass=0.03, rgba=[0.3, 0.3, 0.35, 1])
        mid = body.add_body(name=f"{name}_middle", pos=[0, 0, -l1], gravcomp=1.0)
        mid.add_joint(name=f"{name}_pip", type=mujoco.mjtJoint.mjJNT_HINGE,
                      axis=list(frame.flex_axis))
        mid.add_geom(name=f"{name}_link2", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                     fromto=[0, 0, 0, 0, 0, -l2], size=[link_r, 0, 0], contype=2,
                     conaffinity=0, mass=0.02, rgba=[0.3, 0.3, 0.35, 1])
        dist = mid.add_body(name=f"{name}_distal", pos=[0, 0, -l2], gravcomp=1.0)
        dist.add_joint(name=f"{name}_dip", type=mujoco.mjtJoint.mjJNT_HINGE,
                       axis=list(frame.flex_axis))
        dist.add_geom(name=f"{name}_link3", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                      fromto=[0, 0, 0, 0, 0, -(l3 - tip_r)], size=[link_r, 0, 0], contype=2,
                      conaffinity=0, mass=0.015, rgba=[0.3, 0.3, 0.35, 1])
        dist.add_geom(name=f"{name}_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[0, 0, -l3],
                      size=[tip_r, 0, 0], contype=2, conaffinity=0, mass=0.005,
                      rgba=[0.8, 0.6, 0.4, 1], **contact)
        dist.add_site(name=f"{name}_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[0, 0, -l3],
                      size=[1.25 * tip_r, 0, 0], group=4)
        spec.add_sensor(name=f"{name}_touch", type=mujoco.mjtSensor.mjSENS_TOUCH,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{name}_tip")
    for jname in joint_names():
        joint = spec.joint(jname)
        joint.range = list(JOINT_RANGES_DEG[jname.split("_")[1]])
        joint.damping = [0.02, 0, 0]
        joint.armature = 5e-4
        act = spec.add_actuator(name=jname, target=jname,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        kp = KP_THUMB if jname.startswith("thumb") else KP_FINGER
        act.set_to_position(kp=kp, dampratio=1.0, inheritrange=True)
