"""The parts every ES hand is composed of on MjSpec: a palm, fingers (a first hinge, three
coplanar flexion hinges, capsule links, a sphere tip with a touch sensor) and position servos;
and the planar flexion IK a grasp uses to put a tip on the object.

A hand module (scenes/utah_hand.py, scenes/allegro4_es.py) says where each
finger stands and how its hinges point (`FingerFrame`), its joint ranges and servo gains; these
parts build it. Hand geoms use contype 2 / conaffinity 0, so they never collide with each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.optimize import root

from schemas.es import HandSpec

FLEXION: tuple[str, ...] = ("mcp", "pip", "dip")
"""The three coplanar flexion joints of every finger, proximal to distal."""


@dataclass(frozen=True)
class FingerFrame:
    """Where one finger stands and how its hinges point (hand frame, metres).

    `abd_axis` is the first hinge's axis (an abduction, or a thumb's rotation about the palm
    normal): positive turns move the tip toward +x. Positive flexion closes toward the object.
    """

    base: tuple[float, float, float]
    flex_axis: tuple[float, float, float]
    abd_axis: tuple[float, float, float]


def add_palm(spec: mujoco.MjSpec, half_x: float, half_y: float) -> mujoco.MjsBody:
    """The palm: a thin box above the finger bases (z = 0), half extents in metres."""
    palm = spec.worldbody.add_body(name="palm")
    palm.add_geom(name="palm", type=mujoco.mjtGeom.mjGEOM_BOX, size=[half_x, half_y, 0.008],
                  pos=[0, 0, 0.012], contype=2, conaffinity=0, rgba=[0.5, 0.5, 0.55, 1])
    return palm


def add_finger(spec: mujoco.MjSpec, palm: mujoco.MjsBody, name: str, frame: FingerFrame,
               hand: HandSpec, contact: dict, first: str = "abd") -> None:
    """One finger hanging from `frame.base` along -z: hinges `{name}_{first}` and the three
    flexions, links of `hand.link_lengths_mm`, a sphere tip (geom and site `{name}_tip`, with the
    `contact` settings) and its touch sensor `{name}_touch` (the tip's normal force)."""
    l1, l2, l3 = (v / 1000.0 for v in hand.link_lengths_mm)
    tip_r = hand.tip_radius_mm / 1000.0
    link_r = min(0.6 * tip_r, 0.007)
    links = ((l1, 0.03), (l2, 0.02), (l3 - tip_r, 0.015))  # the distal link ends at the tip
    body, pos = palm, list(frame.base)
    for k, (segment, joint, (length, mass)) in enumerate(
            zip(("proximal", "middle", "distal"), FLEXION, links, strict=True), start=1):
        body = body.add_body(name=f"{name}_{segment}", pos=pos, gravcomp=1.0)
        if k == 1:
            body.add_joint(name=f"{name}_{first}", type=mujoco.mjtJoint.mjJNT_HINGE,
                           axis=list(frame.abd_axis))
        body.add_joint(name=f"{name}_{joint}", type=mujoco.mjtJoint.mjJNT_HINGE,
                       axis=list(frame.flex_axis))
        body.add_geom(name=f"{name}_link{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                      fromto=[0, 0, 0, 0, 0, -length], size=[link_r, 0, 0], contype=2,
                      conaffinity=0, mass=mass, rgba=[0.3, 0.3, 0.35, 1])
        pos = [0, 0, -length]
    body.add_geom(name=f"{name}_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[0, 0, -l3],
                  size=[tip_r, 0, 0], contype=2, conaffinity=0, mass=0.005,
                  rgba=[0.8, 0.6, 0.4, 1], **contact)
    body.add_site(name=f"{name}_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[0, 0, -l3],
                  size=[1.25 * tip_r, 0, 0], group=4)
    spec.add_sensor(name=f"{name}_touch", type=mujoco.mjtSensor.mjSENS_TOUCH,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{name}_tip")


def add_servos(spec: mujoco.MjSpec, joints: list[str], ranges_deg: dict[str, tuple[float, float]],
               kp: dict[str, float]) -> None:
    """Range, damping and armature of each joint, and a position servo named after it whose
    control range is the joint's (the spec's compiler must take degrees)."""
    for jname in joints:
        joint = spec.joint(jname)
        joint.range = list(ranges_deg[jname])
        joint.damping = [0.02, 0, 0]
        joint.armature = 5e-4
        act = spec.add_actuator(name=jname, target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp[jname], dampratio=1.0, inheritrange=True)


def flexion_ik(hand: HandSpec, inward: float, depth: float,
               ranges_deg: dict[str, tuple[float, float]],
               guess: tuple[float, float] = (-0.2, 0.8)) -> tuple[float, float]:
    """MCP and PIP = DIP angles (rad) that put a finger's tip centre `inward` (toward the
    object) and `depth` below its base, in the flexion plane (m); the guess picks the
    knuckle-out branch. `ranges_deg` holds the "mcp", "pip" and "dip" ranges. Raises
    ValueError if out of reach or outside the joint ranges."""
    l1, l2, l3 = (v / 1000.0 for v in hand.link_lengths_mm)

    def residual(q: np.ndarray) -> np.ndarray:
        a, b = q
        return np.array([l1 * math.sin(a) + l2 * math.sin(a + b) + l3 * math.sin(a + 2 * b)
                         - inward,
                         l1 * math.cos(a) + l2 * math.cos(a + b) + l3 * math.cos(a + 2 * b)
                         - depth])

    sol = root(residual, x0=guess, method="hybr", tol=1e-12)
    mcp, pipdip = (float(v) for v in sol.x)
    lo = np.radians([ranges_deg["mcp"][0], max(ranges_deg["pip"][0], ranges_deg["dip"][0])])
    hi = np.radians([ranges_deg["mcp"][1], min(ranges_deg["pip"][1], ranges_deg["dip"][1])])
    ok = np.abs(residual(sol.x)).max() < 1e-6 and (lo <= sol.x).all() and (sol.x <= hi).all()
    if not ok:
        raise ValueError(f"a fingertip cannot reach {1000 * inward:.1f} mm inward at "
                         f"{1000 * depth:.1f} mm depth")
    return mcp, pipdip
