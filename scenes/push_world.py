"""The paper's "essentially 2 dimensional workspace" (section 3, Figure 5), built with MjSpec.

A black mat along the bottom of the vertical x-z plane; a 3-DOF finger of parallel hinges
hanging from above that just touches the mat when fully extended; LEDs (emissive markers) at
the distal joint and the fingertip; one prism whose cross-section is the shape's polygon (a
concave one built of convex parts, one mesh geom each), on slide-x / slide-z / hinge joints so
it slides, lifts and tips within the plane; and a fixed camera ~20 cm away and ~7 cm above the
mat looking along +y. Lengths in the specs are mm; MuJoCo works in metres.

`build_spec` composes the parts: solver settings (`scenes.solver`, MuJoCo's contact
defaults), render settings and the camera (`scenes.camera`), the mat (`add_mat`), the
finger (`add_finger`) and the prism (`add_prism`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from scenes.camera import add_camera, set_render
from scenes.convex_parts import convex_parts
from scenes.solver import SolverSettings
from schemas.novelty import ObjectPose, PushWorld, ShapeSpec
from schemas.polygons import signed_area

CAMERA = "webcam"
OBJECT_BODY = "object"
OBJECT_GEOM = "object"
FINGER_JOINTS = ("knuckle", "middle", "distal")
TIP_LED = "tip_led"
DISTAL_LED = "distal_led"
LED_RADIUS_MM = 3.0
LINK_RADIUS_MM = 5.0
PARK_POSE = (math.pi / 2, 0.0, 0.0)
"""Finger joints that hold it level at the base height, clear of anything on the mat."""

COLORS = {"white": [1.0, 1.0, 1.0, 1.0], "yellow": [1.0, 0.9, 0.2, 1.0]}
FINGER_RGBA = [0.12, 0.12, 0.12, 1.0]
TIP_LED_RGBA = [1.0, 0.1, 0.1, 1.0]
DISTAL_LED_RGBA = [0.1, 0.3, 1.0, 1.0]
HEADLIGHT = (0.35, 0.6, 0.0)
"""Headlight ambient, diffuse and specular intensities (grey light, no specular highlights)."""

# Collision bits: the mat (1) meets objects and finger, objects (1) meet all, the finger (2)
# meets objects and mat but not itself; markers meet nothing.
_MAT = dict(contype=1, conaffinity=3)
_OBJ = dict(contype=1, conaffinity=3)
_FINGER = dict(contype=2, conaffinity=1)
_MARKER = dict(contype=0, conaffinity=0)


def base_height_mm(world: PushWorld) -> float:
    """The finger's base above the mat: the fully extended tip just touches it (section 3)."""
    return sum(world.link_mm) + world.tip_radius_mm


def centred_polygon(shape: ShapeSpec) -> np.ndarray:
    """The shape's polygon (N, 2 mm) moved so its area centroid is the origin."""
    p = np.asarray(shape.polygon_mm, dtype=float)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    area = cross.sum() / 2.0
    cx = ((p[:, 0] + q[:, 0]) * cross).sum() / (6.0 * area)
    cz = ((p[:, 1] + q[:, 1]) * cross).sum() / (6.0 * area)
    return p - [cx, cz]


def shape_mass_g(shape: ShapeSpec) -> float:
    """The prism's mass from its cross-section area, depth and density."""
    p = centred_polygon(shape)
    q = np.roll(p, -1, axis=0)
    area_mm2 = abs((p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]).sum()) / 2.0
    return area_mm2 * shape.depth_mm * shape.density_g_cm3 / 1000.0


def camera_position_mm(world: PushWorld) -> tuple[float, float, float]:
    """The webcam's position: in front of the finger's base, `camera_distance_mm` toward -y."""
    return (world.base_x_mm, -world.camera_distance_mm, world.camera_height_mm)


def build_spec(world: PushWorld, shape: ShapeSpec | None) -> mujoco.MjSpec:
    """The workspace as an MjSpec; `shape` None leaves the mat empty (motor babbling)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    SolverSettings(timestep_s=world.timestep_s).apply(spec)
    set_render(spec, world.image_width, world.image_height, HEADLIGHT)
    add_mat(spec, world)
    add_camera(spec, CAMERA, [v * 1e-3 for v in camera_position_mm(world)], world.fovy_deg)
    add_finger(spec, world)
    if shape is not None:
        add_prism(spec, world, shape)
    return spec


def add_mat(spec: mujoco.MjSpec, world: PushWorld) -> None:
    """The fixture: a black box whose top face (z = 0) is the mat the finger and prism meet."""
    mm = 1e-3
    spec.worldbody.add_geom(
        name="mat", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, -5 * mm],
        size=[world.mat_half_length_mm * mm, 45 * mm, 5 * mm], rgba=[0.02, 0.02, 0.02, 1],
        friction=[world.friction_mat, 0.005, 0.0001], **_MAT)


def add_finger(spec: mujoco.MjSpec, world: PushWorld) -> None:
    """Three links on hinges about -y (counter-clockwise as seen), position servos, LEDs."""
    mm = 1e-3
    parent = spec.worldbody.add_body(
        name="finger_base", pos=[world.base_x_mm * mm, 0, base_height_mm(world) * mm])
    lengths = world.link_mm
    for name, rgba in ((TIP_LED, TIP_LED_RGBA), (DISTAL_LED, DISTAL_LED_RGBA)):
        spec.add_material(name=name, rgba=rgba, emission=1.0, specular=0.0)
    finger_geom = dict(rgba=FINGER_RGBA, friction=[world.friction_finger, 0.005, 0.0001],
                       priority=1, **_FINGER)
    for i, (name, length) in enumerate(zip(FINGER_JOINTS, lengths, strict=True)):
        body = parent.add_body(name=f"link_{name}", pos=[0, 0, -lengths[i - 1] * mm] if i else
                               [0, 0, 0], gravcomp=1.0)
        rng = [-1.75, 1.75] if i == 0 else [-2.1, 2.1]
        body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0],
                       range=rng, limited=mujoco.mjtLimited.mjLIMITED_TRUE, armature=1e-4,
                       damping=[0.002, 0, 0])
        body.add_geom(name=f"link_{name}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                      fromto=[0, 0, 0, 0, 0, -length * mm], size=[LINK_RADIUS_MM * mm, 0, 0],
                      density=1000, **finger_geom)
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=2.0, dampratio=1.0)
        act.ctrlrange = rng
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        if name == "distal":
            body.add_geom(name="tip", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                          pos=[0, 0, -length * mm], size=[world.tip_radius_mm * mm, 0, 0],
                          density=1000, **finger_geom)
            body.add_geom(name=DISTAL_LED, type=mujoco.mjtGeom.mjGEOM_SPHERE,
                          pos=[0, -(LINK_RADIUS_MM + 0.5) * mm, 0],
                          size=[LED_RADIUS_MM * mm, 0, 0], material=DISTAL_LED, mass=1e-6,
                          **_MARKER)
            body.add_geom(name=TIP_LED, type=mujoco.mjtGeom.mjGEOM_SPHERE,
                          pos=[0, -(world.tip_radius_mm - 1.0) * mm, -length * mm],
                          size=[LED_RADIUS_MM * mm, 0, 0], material=TIP_LED, mass=1e-6,
                          **_MARKER)
        parent = body


def add_prism(spec: mujoco.MjSpec, world: PushWorld, shape: ShapeSpec) -> None:
    """The object on slide-x, slide-z and hinge (-y) joints: one convex prism mesh geom per
    convex part of the polygon (`object` the first, `object_1`... the others), each with its
    share of the mass by area, so the body has the whole prism's mass and inertia."""
    mm = 1e-3
    poly = centred_polygon(shape)
    half = shape.depth_mm / 2 * mm
    points = [(float(x), float(z)) for x, z in poly]
    parts = convex_parts(points)
    areas = [signed_area([points[i] for i in part]) for part in parts]
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=[0, 0, 0])
    body.add_joint(name="obj_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    body.add_joint(name="obj_z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    body.add_joint(name="obj_theta", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0])
    mass_kg = shape_mass_g(shape) / 1000.0
    for k, (part, area) in enumerate(zip(parts, areas, strict=True)):
        name = object_geom_name(k)
        mesh = spec.add_mesh(name=f"prism_{k}")
        mesh.uservert = [v for y in (-half, half) for i in part
                         for v in (points[i][0] * mm, y, points[i][1] * mm)]
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name,
                      mass=mass_kg * area / sum(areas), rgba=COLORS[shape.color],
                      friction=[world.friction_object, 0.005, 0.0001], **_OBJ)


def object_geom_name(part: int) -> str:
    """The name of the object's geom for convex part `part`."""
    return OBJECT_GEOM if part == 0 else f"{OBJECT_GEOM}_{part}"


@dataclass(frozen=True)
class CameraModel:
    """The webcam's pinhole model (its calibration): plane points in mm <-> pixels.

    Pixel (u, v) is the centre of column u, row v, as OpenCV indexes them.
    """

    width: int
    height: int
    f_px: float
    position_mm: tuple[float, float, float]

    @classmethod
    def of(cls, world: PushWorld) -> CameraModel:
        """The calibration that the world's camera has (fovy is MuJoCo's vertical field)."""
        f = world.image_height / 2.0 / math.tan(math.radians(world.fovy_deg) / 2.0)
        return cls(world.image_width, world.image_height, f, camera_position_mm(world))

    def project(self, xz_mm: np.ndarray, plane_y_mm: float) -> np.ndarray:
        """Pixels (N, 2) of plane points (N, 2: x, z mm) lying at depth y = plane_y_mm."""
        xz = np.atleast_2d(np.asarray(xz_mm, dtype=float))
        cx, cy, cz = self.position_mm
        d = plane_y_mm - cy
        u = self.width / 2.0 + self.f_px * (xz[:, 0] - cx) / d - 0.5
        v = self.height / 2.0 - self.f_px * (xz[:, 1] - cz) / d - 0.5
        return np.stack([u, v], axis=1)

    def back_project(self, uv: np.ndarray, plane_y_mm: float) -> np.ndarray:
        """Plane points (N, 2: x, z mm) at depth y = plane_y_mm seen at pixels (N, 2)."""
        p = np.atleast_2d(np.asarray(uv, dtype=float))
        cx, cy, cz = self.position_mm
        d = plane_y_mm - cy
        x = cx + (p[:, 0] + 0.5 - self.width / 2.0) * d / self.f_px
        z = cz - (p[:, 1] + 0.5 - self.height / 2.0) * d / self.f_px
        return np.stack([x, z], axis=1)

    def mm_per_px(self, plane_y_mm: float) -> float:
        """The image scale at depth y = plane_y_mm."""
        return (plane_y_mm - self.position_mm[1]) / self.f_px


def tip_plane_y_mm(world: PushWorld) -> float:
    """Depth of the fingertip LED's centre (it sits on the camera side of the tip sphere)."""
    return -(world.tip_radius_mm - 1.0)


def face_plane_y_mm(shape: ShapeSpec) -> float:
    """Depth of the object's camera-facing face, whose outline vision sees."""
    return -shape.depth_mm / 2.0


class PushWorldSim:
    """A compiled workspace with named addresses: poses in, poses out, joints commanded."""

    def __init__(self, world: PushWorld, shape: ShapeSpec | None) -> None:
        self.world = world
        self.shape = shape
        self.model = build_spec(world, shape).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.finger_qadr = np.array([m.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self.finger_dadr = np.array([m.joint(j).dofadr[0] for j in FINGER_JOINTS])
        self.tip_led = m.geom(TIP_LED).id
        self.distal_led = m.geom(DISTAL_LED).id
        self.finger_geoms = {m.geom(f"link_{j}").id for j in FINGER_JOINTS} | {m.geom("tip").id}
        self.has_object = shape is not None
        if self.has_object:
            self.obj_qadr = m.joint("obj_x").qposadr[0]
            self.obj_dadr = m.joint("obj_x").dofadr[0]
            self.obj_geoms = set(np.flatnonzero(m.geom_bodyid == m.body(OBJECT_BODY).id)
                                 .tolist())

    def reset(self, joints: tuple[float, float, float], pose: ObjectPose | None) -> None:
        """Put the finger at `joints` (servos holding them) and the object at `pose`, at rest."""
        mujoco.mj_resetData(self.model, self.data)
        self.set_finger(joints)
        if pose is not None and self.has_object:
            a = self.obj_qadr
            self.data.qpos[a:a + 3] = [pose.x_mm / 1000, pose.z_mm / 1000,
                                       math.radians(pose.theta_deg)]
        mujoco.mj_forward(self.model, self.data)

    def set_finger(self, joints: tuple[float, float, float]) -> None:
        """Teleport the finger to `joints` at rest and command the servos to hold them."""
        self.data.qpos[self.finger_qadr] = joints
        self.data.qvel[self.finger_dadr] = 0.0
        self.data.ctrl[:3] = joints

    def object_pose(self) -> ObjectPose:
        """The simulator's true object pose (for chaining and for scoring vision only)."""
        x, z, th = self.data.qpos[self.obj_qadr:self.obj_qadr + 3]
        return ObjectPose(x_mm=float(x * 1000), z_mm=float(z * 1000),
                          theta_deg=float(math.degrees(th)))

    def object_speed(self) -> float:
        """The object's speed (mm/s, with rad/s times 20 mm for rotation)."""
        v = self.data.qvel[self.obj_dadr:self.obj_dadr + 3]
        return float(math.hypot(v[0], v[1]) * 1000 + abs(v[2]) * 20)

    def finger_touches_object(self) -> bool:
        """Whether any finger geom is in contact with (or inside) the object."""
        d = self.data
        for c in d.contact[:d.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if pair & self.obj_geoms and pair & self.finger_geoms and c.dist < 0.0005:
                return True
        return False

    def led_world_mm(self, geom_id: int) -> tuple[float, float, float]:
        """An LED's true position (mm), for scoring vision only."""
        return tuple(float(v) * 1000 for v in self.data.geom_xpos[geom_id])

    def settle(self, max_s: float, still_mm_s: float = 1.0) -> int:
        """Step until the object is still for 0.1 s or `max_s` passes; returns the steps taken."""
        dt = self.model.opt.timestep
        still_needed = max(1, int(0.1 / dt))
        still = steps = 0
        while steps * dt < max_s and still < still_needed:
            mujoco.mj_step(self.model, self.data)
            steps += 1
            still = still + 1 if self.object_speed() < still_mm_s else 0
        return steps
