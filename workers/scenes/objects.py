"""Grasped objects from an ObjectSpec (box, cylinder, hexagonal prism) on a free joint."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from schemas.es import ObjectSpec

OBJECT_BODY = "object"
OBJECT_GEOM = "object"
OBJECT_JOINT = "object_free"

OBJECT_CONTYPE = 1
OBJECT_CONAFFINITY = 3
"""Bit 1 meets fixtures, bit 2 meets the hand's geoms (which have contype 2, conaffinity 0)."""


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
