"""Grasped objects from an ObjectSpec (box, cylinder, hexagonal prism) on a free joint."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from schemas.es import FixtureSpec, ObjectSpec

OBJECT_BODY = "object"
OBJECT_GEOM = "object"
OBJECT_JOINT = "object_free"

FIXTURE_BODY = "fixture"

OBJECT_CONTYPE = 1
OBJECT_CONAFFINITY = 3
"""Bit 1 meets fixtures, bit 2 meets the hand's geoms (which have contype 2, conaffinity 0)."""
FIXTURE_CONTYPE = 1
FIXTURE_CONAFFINITY = 3
"""The fixture meets the object and the hand (a finger can hit its top), not itself."""
FIXTURE_SOLREF = [0.004, 1.0]
FIXTURE_SOLIMP = [0.95, 0.99, 0.0005, 0.5, 2.0]
"""Stiff walls (time constant two 2 ms steps): with the grasp's softer contact a pushed peg
sank 1.6 mm into a wall and could pass a hole it does not fit."""


def hexagon_vertices(across_corners: float, length: float) -> np.ndarray:
    """The 12 corners of a hexagonal prism along z, corners on +-x, flats facing +-y."""
    r = across_corners / 2.0
    ring = [(r * math.cos(a), r * math.sin(a)) for a in np.arange(6) * math.pi / 3]
    return np.array([(x, y, z) for z in (-length / 2, length / 2) for x, y in ring])


def object_half_width(obj: ObjectSpec) -> float:
    """Half of the object's extent across the grasp (y), in metres: where the tips touch."""
    if obj.shape == "hex_prism":
        return obj.size_mm[0] / 2000.0 * math.cos(math.pi / 6)
    if obj.shape == "cylinder":
        return obj.size_mm[0] / 2000.0
    return obj.size_mm[1] / 2000.0


def add_object(spec: mujoco.MjSpec, obj: ObjectSpec, pos: list[float], *, contact: dict) -> None:
    """Add the object as a free body at `pos` (metres); its mass is the spec's, spread uniformly.

    The hexagonal prism is a 12-vertex mesh (MuJoCo collides with its convex hull, exact here).
    """
    sx, sy, sz = (v / 1000.0 for v in obj.size_mm)
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=pos)
    body.add_freejoint(name=OBJECT_JOINT)
    common = dict(name=OBJECT_GEOM, mass=obj.mass_g / 1000.0, contype=OBJECT_CONTYPE,
                  conaffinity=OBJECT_CONAFFINITY, rgba=[0.2, 0.5, 0.8, 1], **contact)
    if obj.shape == "box":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx / 2, sy / 2, sz / 2], **common)
    elif obj.shape == "cylinder":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[sx / 2, sz / 2, 0], **common)
    else:
        mesh = spec.add_mesh(name=f"{OBJECT_GEOM}_hex")
        mesh.uservert = hexagon_vertices(sx, sz).ravel().tolist()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, **common)


def add_hex_hole(spec: mujoco.MjSpec, fixture: FixtureSpec, peg: ObjectSpec,
                 contact: dict) -> None:
    """Add a blind hexagonal hole that fits `peg` as a mocap body (placed after the grasp).

    Six walls (boxes whose inner faces are the hole's flats, meeting at the outer corners) and
    a floor; the body origin is the centre of the hole's top. The walls' friction and contact
    stiffness win over the peg's (priority 1).
    """
    apothem = object_half_width(peg) + fixture.clearance_mm / 1000.0
    t, depth = fixture.wall_mm / 1000.0, fixture.depth_mm / 1000.0
    body = spec.worldbody.add_body(name=FIXTURE_BODY, mocap=True, pos=[0, 0, -1.0])
    walls = dict(contype=FIXTURE_CONTYPE, conaffinity=FIXTURE_CONAFFINITY, priority=1,
                 condim=contact["condim"], solref=FIXTURE_SOLREF, solimp=FIXTURE_SOLIMP,
                 friction=[fixture.friction, contact["friction"][1], contact["friction"][2]],
                 rgba=[0.6, 0.45, 0.3, 1], type=mujoco.mjtGeom.mjGEOM_BOX)
    half_side = (apothem + t) * math.tan(math.pi / 6)
    for k in range(6):
        phi = math.pi / 6 + k * math.pi / 3
        r = apothem + t / 2
        body.add_geom(name=f"fixture_wall{k}", size=[t / 2, half_side, depth / 2],
                      pos=[r * math.cos(phi), r * math.sin(phi), -depth / 2],
                      quat=[math.cos(phi / 2), 0, 0, math.sin(phi / 2)], **walls)
    body.add_geom(name="fixture_floor", size=[apothem + t, apothem + t, t / 2],
                  pos=[0, 0, -depth - t / 2], **walls)


def place_fixture(model: mujoco.MjModel, data: mujoco.MjData, fixture: FixtureSpec,
                  peg: ObjectSpec, peg_pos: np.ndarray) -> None:
    """Put the hole `offset_mm` from the peg's axis, its top `gap_mm` below the peg's bottom."""
    mocap = model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, FIXTURE_BODY)]
    dx, dy = (v / 1000.0 for v in fixture.offset_mm)
    drop = peg.size_mm[2] / 2000.0 + fixture.gap_mm / 1000.0
    data.mocap_pos[mocap] = peg_pos + np.array([dx, dy, -drop])
    half = math.radians(fixture.yaw_deg) / 2
    data.mocap_quat[mocap] = [math.cos(half), 0, 0, math.sin(half)]
