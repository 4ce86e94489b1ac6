"""Bus messages of one job -> Foxglove messages with Foxglove's well-known schemas, on one
simulated time base; the recorder writes them to MCAP and `dexlab watch` streams them.

The time base is the job's simulated time: its trials laid end to end in the order they are
counted (arrival), each spanning its recording or `sim_steps` timesteps. What a trial recorded
(`schemas.recording`) becomes `foxglove.FrameTransforms` (world -> every body), fingertip force
arrows and plot values; the scene's geometry (a `foxglove.SceneUpdate` of every MuJoCo geom,
locked to its body's frame) and its MJCF are rebuilt from the trial's request with the scene
builders of `scenes`, so no worker sends them; a push's camera frames become
`foxglove.CompressedImage` with `foxglove.ImageAnnotations` (contour, vertices, push point,
fingertip LED). Protobuf messages come from foxglove-sdk's schema classes.
"""

from __future__ import annotations

import base64
import json
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import foxglove.messages as fm
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from methods.dmp.pose import decode_frames
from scenes import es_scene, push_world
from scenes.objects import OBJECT_BODY
from schemas.dmp import DmpDemoResult, DmpExecResult
from schemas.es import EsTrialRequest, EsTrialResult
from schemas.jobs import JobEvent, JobStatus
from schemas.novelty import NoveltyPushRequest, NoveltyPushResult
from schemas.recording import TrialRecording
from schemas.trials import IssuedTrial, TrialOutcome, TrialRequest

WORLD = "world"
"""The root frame: MuJoCo's world (z up, metres)."""
CAMERA_FRAME = "camera"
VIRTUAL_FRAME = "virtual_frame"
"""Solak & Jamone's virtual frame (eq. 1), in the hand frame, which DMP trials call world."""
DMP_GOAL_FRAME = "dmp_goal"
DMP_TIPS = ["index", "middle", "ring", "thumb"]
"""The spring-grasp hand's fingertips, in its force traces' order."""
DEFAULT_TIMESTEP_S = 0.002
"""Every scene's default timestep: the span of an unrecorded trial of an unknown scene."""
NEWTONS_PER_M = 50.0
"""Force arrows are 2 cm per newton."""
GHOST_RGBA = (0.2, 0.9, 0.3, 0.35)
"""The goal pose's ghost: translucent green."""
TRIAL_GAP_NS = 1_000_000
"""A trial starts 1 ms after the previous one ended, so no two trials share a timestamp."""
MAX_MAPPED_TRIALS = 4096
"""Trials in flight whose scene is not the job's first that a view remembers (oldest dropped:
such a trial is then shown in the first scene)."""
SCENE_CACHE = 16
"""Compiled scenes a process keeps for their geometry."""


def _ns(t_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _quat(wxyz: Sequence[float]) -> fm.Quaternion:
    w, x, y, z = wxyz
    return fm.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _pose(pos: Sequence[float], quat_wxyz: Sequence[float]) -> fm.Pose:
    return fm.Pose(position=_vec(pos), orientation=_quat(quat_wxyz))


def _color(rgba: Sequence[float]) -> fm.Color:
    r, g, b, a = (float(v) for v in rgba)
    return fm.Color(r=r, g=g, b=b, a=a)


def _vec(v: Sequence[float]) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


# channels --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Topic:
    """A channel: its topic, schema (name, encoding, bytes) and message encoding."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema: bytes
    encoding: str


def _proto(topic: str, cls: Any) -> Topic:
    s = cls.get_schema()
    return Topic(topic, s.name, s.encoding, bytes(s.data), "protobuf")


def _json(topic: str, name: str, properties: dict[str, Any]) -> Topic:
    schema = {"title": name, "type": "object", "properties": properties}
    return Topic(topic, name, "jsonschema", json.dumps(schema).encode(), "json")


_NUMBERS = {"type": "array", "items": {"type": "number"}}
TRANSFORMS = _proto("/world/transforms", fm.FrameTransforms)
GEOMETRY = _proto("/world/scene", fm.SceneUpdate)
GOAL = _proto("/world/goal", fm.SceneUpdate)
FORCES = _proto("/world/tip_forces", fm.SceneUpdate)
IMAGE = _proto("/camera/image", fm.CompressedImage)
ANNOTATIONS = _proto("/camera/annotations", fm.ImageAnnotations)
PROGRESS = _json("/plot/progress", "dexlab.Progress", {
    "done": {"type": "integer"}, "total": {"type": "integer"}, "unit": {"type": "string"},
    "best": {"type": "number"}})
PERCEPTION = _json("/plot/perception", "dexlab.Perception", {
    "trial_id": {"type": "string"}, "perception": _NUMBERS, "true_perception": _NUMBERS,
    "dropped": {"type": "boolean"}})
TIP_FORCES = _json("/plot/tip_forces", "dexlab.TipForces", {
    "tips": {"type": "array", "items": {"type": "string"}}, "forces_n": _NUMBERS})
PUSH = _json("/plot/push", "dexlab.Push", {
    "trial_id": {"type": "string"}, "outcome": {"type": "string"}, "moved": {"type": "boolean"},
    "rotation_deg": {"type": "number"}, "shift_mm": _NUMBERS})
TOPICS: dict[str, Topic] = {t.topic: t for t in (
    TRANSFORMS, GEOMETRY, GOAL, FORCES, IMAGE, ANNOTATIONS, PROGRESS, PERCEPTION, TIP_FORCES,
    PUSH)}
"""Every Foxglove channel a job's recording may hold (foxglove/dexlab-layout.json shows them)."""


@dataclass(frozen=True)
class Message:
    """One message for channel `topic` at `log_time` (ns on the job's time base)."""

    topic: str
    log_time: int
    data: bytes


@dataclass(frozen=True)
class Attachment:
    """A file that belongs with the recording (the scene's MJCF)."""

    name: str
    media_type: str
    log_time: int
    data: bytes


Output = Message | Attachment


def _json_message(topic: Topic, t_ns: int, doc: dict[str, Any]) -> Message:
    return Message(topic.topic, t_ns, json.dumps(doc).encode())


# scenes ----------------------------------------------------------------------------------
def _geom_primitives(model: mujoco.MjModel, g: int, rgba: Sequence[float] | None = None,
                     place: tuple[np.ndarray, Rotation] | None = None) -> dict[str, list[Any]]:
    """Foxglove primitives of geom `g`, posed in its body's frame (or, given the body's
    `place` in the world, in the world frame), by the SceneEntity field they belong in."""
    pos, rot = model.geom_pos[g].copy(), Rotation.from_quat(model.geom_quat[g], scalar_first=True)
    if place is not None:
        pos, rot = place[0] + place[1].apply(pos), place[1] * rot
    size = model.geom_size[g]
    color = _color(rgba if rgba is not None else (
        model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]))
    pose = _pose(pos, rot.as_quat(scalar_first=True))
    kind = mujoco.mjtGeom(model.geom_type[g])
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_BOX:
        return {"cubes": [fm.CubePrimitive(pose=pose, size=_vec(2 * size), color=color)]}
    if kind in (G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID):
        d = 2 * (size if kind == G.mjGEOM_ELLIPSOID else np.repeat(size[0], 3))
        return {"spheres": [fm.SpherePrimitive(pose=pose, size=_vec(d), color=color)]}
    if kind in (G.mjGEOM_CYLINDER, G.mjGEOM_CAPSULE):  # both along their z
        d, half = 2 * float(size[0]), float(size[1])
        out: dict[str, list[Any]] = {"cylinders": [fm.CylinderPrimitive(
            pose=pose, size=fm.Vector3(x=d, y=d, z=2 * half), bottom_scale=1, top_scale=1,
            color=color)]}
        if kind == G.mjGEOM_CAPSULE:  # and two end spheres
            axis = rot.apply([0.0, 0.0, half])
            out["spheres"] = [fm.SpherePrimitive(pose=_pose(pos + s * axis, [1, 0, 0, 0]),
                                                 size=fm.Vector3(x=d, y=d, z=d), color=color)
                              for s in (-1, 1)]
        return out
    if kind == G.mjGEOM_PLANE:
        extent = [2 * s if s > 0 else 1.0 for s in size[:2]]
        return {"cubes": [fm.CubePrimitive(pose=pose, size=fm.Vector3(
            x=extent[0], y=extent[1], z=0.0005), color=color)]}
    if kind == G.mjGEOM_MESH:
        mesh = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        return {"triangles": [fm.TriangleListPrimitive(
            pose=pose, points=[fm.Point3(x=float(x), y=float(y), z=float(z))
                               for x, y, z in model.mesh_vert[v0:v0 + nv]],
            indices=[int(i) for i in model.mesh_face[f0:f0 + nf].ravel()], color=color)]}
    return {}


@dataclass
class SceneModel:
    """A scene rebuilt from a trial request: its bodies' geometry as Foxglove entities and its
    MJCF (attached to the recording)."""

    key: str
    name: str
    model: mujoco.MjModel
    mjcf: str

    def body_name(self, b: int) -> str:
        return WORLD if b == 0 else self.model.body(b).name

    def entities(self, t_ns: int) -> list[fm.SceneEntity]:
        """One entity per body with geoms, locked to the body's frame."""
        m = self.model
        parts: dict[int, dict[str, list[Any]]] = {}
        for g in range(m.ngeom):
            if m.geom_rgba[g][3] == 0:
                continue
            for kind, prims in _geom_primitives(m, g).items():
                parts.setdefault(int(m.geom_bodyid[g]), {}).setdefault(kind, []).extend(prims)
        return [fm.SceneEntity(timestamp=_ns(t_ns), frame_id=self.body_name(b),
                               id=self.body_name(b), frame_locked=True, **kinds)
                for b, kinds in sorted(parts.items())]

    def ghost(self, t_ns: int, body: str, pos: np.ndarray, quat_wxyz: np.ndarray
              ) -> fm.SceneEntity:
        """Body `body`'s geometry, translucent, with the body at (pos, quat) in the world."""
        m = self.model
        place = (pos, Rotation.from_quat(quat_wxyz, scalar_first=True))
        kinds: dict[str, list[Any]] = {}
        for g in np.flatnonzero(m.geom_bodyid == m.body(body).id):
            for kind, prims in _geom_primitives(m, int(g), GHOST_RGBA, place).items():
                kinds.setdefault(kind, []).extend(prims)
        return fm.SceneEntity(timestamp=_ns(t_ns), frame_id=WORLD, id=f"goal/{body}", **kinds)


def scene_source(request: TrialRequest) -> tuple[str, str, Callable[[], mujoco.MjSpec]] | None:
    """(key, name, builder) of the MjSpec a request's trial runs in; None for trials with no
    scene to show (babbling, null trials, DMP trials)."""
    if isinstance(request, EsTrialRequest):
        scene = request.scene
        return scene.model_dump_json(), "es_scene", lambda: es_scene.build_spec(scene)
    if isinstance(request, NoveltyPushRequest):
        world, shape = request.world, request.shape
        key = json.dumps([world.model_dump(mode="json"), shape.model_dump(mode="json")])
        return key, f"push_world-{shape.name}", lambda: push_world.build_spec(world, shape)
    return None


class SceneLibrary:
    """Scenes compiled from requests, the least recently used dropped past SCENE_CACHE."""

    def __init__(self, size: int = SCENE_CACHE) -> None:
        self.size = size
        self._scenes: OrderedDict[str, SceneModel] = OrderedDict()

    def get(self, key: str, name: str, build: Callable[[], mujoco.MjSpec]) -> SceneModel:
        scene = self._scenes.get(key)
        if scene is None:
            spec = build()
            scene = SceneModel(key, name, spec.compile(), spec.to_xml())
            self._scenes[key] = scene
            if len(self._scenes) > self.size:
                self._scenes.popitem(last=False)
        self._scenes.move_to_end(key)
        return scene


# one trial -------------------------------------------------------------------------------
def transforms(rec: TrialRecording, start_ns: int) -> list[Message]:
    """World -> body transforms at every sample of a recording."""
    out = []
    for t, poses in zip(rec.t, rec.pose_array().tolist(), strict=True):
        t_ns = start_ns + round(t * 1e9)
        ts = _ns(t_ns)
        msg = fm.FrameTransforms(transforms=[fm.FrameTransform(
            timestamp=ts, parent_frame_id=WORLD, child_frame_id=name,
            translation=fm.Vector3(x=x, y=y, z=z), rotation=fm.Quaternion(w=w, x=qx, y=qy, z=qz))
            for name, (x, y, z, w, qx, qy, qz) in zip(rec.bodies, poses, strict=True)])
        out.append(Message(TRANSFORMS.topic, t_ns, msg.encode()))
    return out


def _x_to(d: np.ndarray) -> np.ndarray:
    """The shortest rotations (quaternions w x y z, one per row) taking the x axis to the unit
    vectors `d` (one per row): an arrow primitive points along its pose's x."""
    q = np.column_stack([1.0 + d[:, 0], np.zeros(len(d)), -d[:, 2], d[:, 1]])
    opposite = q[:, 0] < 1e-9
    q[opposite] = [0.0, 0.0, 0.0, 1.0]  # d = -x: half a turn about z
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def tip_forces(rec: TrialRecording, start_ns: int) -> list[Message]:
    """Fingertip forces as arrows (2 cm per newton, from the contact point along the force
    the tip applies) and as plot values, at every sample (the geometry of all samples in one
    numpy pass: per sample it cost more than the messages)."""
    out = []
    color = _color((1.0, 0.3, 0.1, 1.0))
    contacts = rec.contact_array()
    n_samples, n_tips = contacts.shape[:2]
    flat = contacts.reshape(-1, 6)
    size = np.linalg.norm(flat[:, 3:], axis=1)
    quats = _x_to(flat[:, 3:] / np.maximum(size, 1e-12)[:, None]).reshape(n_samples, n_tips, 4)
    lengths = (size / NEWTONS_PER_M).reshape(n_samples, n_tips)
    sizes = size.round(5).reshape(n_samples, n_tips).tolist()
    points = contacts[:, :, :3].tolist()
    for t, point, quat, length, forces in zip(rec.t, points, quats.tolist(), lengths.tolist(),
                                              sizes, strict=True):
        t_ns = start_ns + round(t * 1e9)
        ts = _ns(t_ns)
        entities = [fm.SceneEntity(timestamp=ts, frame_id=WORLD, id=f"force/{name}", arrows=[
            fm.ArrowPrimitive(pose=_pose(c, q), shaft_length=0.75 * n, shaft_diameter=0.002,
                              head_length=0.25 * n, head_diameter=0.005, color=color)]
            if n > 1e-7 else [])
            for name, c, q, n in zip(rec.tips, point, quat, length, strict=True)]
        out.append(Message(FORCES.topic, t_ns, fm.SceneUpdate(entities=entities).encode()))
        out.append(_json_message(TIP_FORCES, t_ns, {"tips": rec.tips, "forces_n": forces}))
    return out


def _points(points: Sequence[Sequence[float]]) -> list[fm.Point2]:
    return [fm.Point2(x=float(u), y=float(v)) for u, v in points]


def push_annotations(result: NoveltyPushResult, t_ns: int, before: bool) -> fm.ImageAnnotations:
    """What vision saw in the before (or after) frame: the detected contour and its vertices,
    the chosen push point (before) and the fingertip LED's path (after)."""
    seen = result.before if before else result.after
    ts = _ns(t_ns)
    outline = (0.1, 0.9, 0.2, 1.0) if before else (0.2, 0.6, 1.0, 1.0)
    points = []
    circles = [fm.CircleAnnotation(timestamp=ts, position=p, diameter=6, thickness=2,
                                   outline_color=_color(outline))
               for p in _points(seen.vertices_px)]
    texts = []
    if seen.vertices_px:
        points.append(fm.PointsAnnotation(
            timestamp=ts, type=fm.PointsAnnotationType.LineLoop,
            points=_points(seen.vertices_px), outline_color=_color(outline), thickness=2))
    if before and result.target_px is not None:
        circles.append(fm.CircleAnnotation(
            timestamp=ts, position=_points([result.target_px])[0], diameter=12, thickness=3,
            outline_color=_color((1.0, 0.2, 0.2, 1.0))))
        texts.append(fm.TextAnnotation(
            timestamp=ts, position=_points([result.target_px])[0], text="push", font_size=14,
            text_color=_color((1.0, 0.2, 0.2, 1.0)), background_color=_color((0, 0, 0, 0.5))))
    if not before and result.tip_path_px:
        points.append(fm.PointsAnnotation(
            timestamp=ts, type=fm.PointsAnnotationType.LineStrip,
            points=_points(result.tip_path_px), outline_color=_color((1.0, 0.1, 0.1, 1.0)),
            thickness=2))
        circles.append(fm.CircleAnnotation(
            timestamp=ts, position=_points(result.tip_path_px[-1:])[0], diameter=8,
            thickness=2, fill_color=_color((1.0, 0.1, 0.1, 1.0))))
    label = result.match.key or "new shape"
    texts.append(fm.TextAnnotation(
        timestamp=ts, position=fm.Point2(x=8, y=20), font_size=16,
        text=f"{'before' if before else 'after'}: {label}"
             + ("" if before else f", {result.outcome}"),
        text_color=_color((1, 1, 1, 1)), background_color=_color((0, 0, 0, 0.6))))
    return fm.ImageAnnotations(circles=circles, points=points, texts=texts)


def camera(result: NoveltyPushResult, rec: TrialRecording, start_ns: int) -> list[Message]:
    """The push's camera frames as JPEG images with vision's annotations."""
    out = []
    for k, image in enumerate(rec.images):
        t_ns = start_ns + round(image.t * 1e9)
        data = base64.b64decode(image.jpeg_b64)
        out.append(Message(IMAGE.topic, t_ns, fm.CompressedImage(
            timestamp=_ns(t_ns), frame_id=CAMERA_FRAME, data=data, format="jpeg").encode()))
        out.append(Message(ANNOTATIONS.topic, t_ns,
                           push_annotations(result, t_ns, before=k == 0).encode()))
    return out


def trial_messages(outcome: TrialOutcome, rec: TrialRecording, start_ns: int) -> list[Message]:
    """Everything one recorded trial shows: frames, forces, camera and plot values."""
    out = transforms(rec, start_ns)
    if rec.tips:
        out += tip_forces(rec, start_ns)
    result = outcome.result
    end_ns = start_ns + round(rec.duration_s * 1e9)
    if isinstance(result, EsTrialResult):
        out.append(_json_message(PERCEPTION, end_ns, {
            "trial_id": outcome.trial_id, "perception": result.perception,
            "true_perception": result.true_perception, "dropped": result.dropped}))
    elif isinstance(result, NoveltyPushResult):
        out += camera(result, rec, start_ns)
        s, e = result.true_start, result.true_end
        out.append(_json_message(PUSH, end_ns, {
            "trial_id": outcome.trial_id, "outcome": result.outcome, "moved": result.moved,
            "rotation_deg": result.rotation_deg,
            "shift_mm": [round(e.x_mm - s.x_mm, 3), round(e.z_mm - s.z_mm, 3)]}))
    return out


def dmp_messages(result: DmpDemoResult | DmpExecResult, start_ns: int) -> list[Message]:
    """A DMP trial's virtual frame (a demonstration's whole path, an execution's start and
    final frame, and its goal as a frame of its own) and its fingertip force trace."""
    trace = result.trace
    if isinstance(result, DmpDemoResult):
        times, frames = result.times_s, result.frames
    else:
        end = max(trace.times_s or [0.0])
        times, frames = [0.0, end], [result.start_frame, result.final_frame]
    out = []
    if frames:
        pos, rot = decode_frames(np.asarray(frames))
        quats = Rotation.from_matrix(rot).as_quat(scalar_first=True)
        for t, p, q in zip(times, pos, quats, strict=True):
            t_ns = start_ns + round(max(0.0, t) * 1e9)
            msg = fm.FrameTransforms(transforms=[fm.FrameTransform(
                timestamp=_ns(t_ns), parent_frame_id=WORLD, child_frame_id=VIRTUAL_FRAME,
                translation=_vec(p), rotation=_quat(q))])
            out.append(Message(TRANSFORMS.topic, t_ns, msg.encode()))
    if isinstance(result, DmpExecResult):
        (gp,), (gr,) = decode_frames(np.asarray(result.goal))
        goal = fm.FrameTransforms(transforms=[fm.FrameTransform(
            timestamp=_ns(start_ns), parent_frame_id=WORLD, child_frame_id=DMP_GOAL_FRAME,
            translation=_vec(gp),
            rotation=_quat(Rotation.from_matrix(gr).as_quat(scalar_first=True)))])
        out.append(Message(TRANSFORMS.topic, start_ns, goal.encode()))
    for t, forces in zip(trace.times_s, trace.forces_n, strict=True):
        out.append(_json_message(TIP_FORCES, start_ns + round(max(0.0, t) * 1e9),
                                 {"tips": DMP_TIPS, "forces_n": forces}))
    return sorted(out, key=lambda m: m.log_time)


def _es_goal(spec: dict[str, Any] | None) -> list[float] | None:
    """The pose goal of a one-goal ES job's spec (es_primitive, es_apply), else None."""
    if not spec or spec.get("kind") not in ("es_primitive", "es_apply"):
        return None
    pose = (spec.get("goal") or {}).get("pose")
    return [float(v) for v in pose] if pose and len(pose) == 6 else None


def goal_pose(grasp_pos: np.ndarray, grasp_quat: np.ndarray, goal: Sequence[float]
              ) -> tuple[np.ndarray, np.ndarray]:
    """The object pose a pose goal asks for: the inverse of workers.sensing.es_noise's
    pose_change (mm, then Z-Y'-X'' angles in degrees of R R0^T) from the grasp pose."""
    r0 = Rotation.from_quat(grasp_quat, scalar_first=True)
    r = Rotation.from_euler("ZYX", goal[3:6], degrees=True) * r0
    return grasp_pos + np.asarray(goal[:3]) / 1000.0, r.as_quat(scalar_first=True)


# one job ---------------------------------------------------------------------------------
def job_metadata(status: JobStatus) -> dict[str, str]:
    """The job's id, kind, name, seed and spec, as MCAP metadata strings."""
    spec = status.spec or {}
    return {"job_id": status.job_id, "kind": status.kind, "name": status.name,
            "seed": str(spec.get("seed", "")), "spec": json.dumps(spec)}


def outcome_metadata(event: JobEvent) -> dict[str, str]:
    """A job's final event as MCAP metadata strings."""
    return {"state": event.state.value, "type": event.type, "message": event.message,
            "progress": event.progress.model_dump_json()}


@dataclass
class JobView:
    """One job's conversion state: its clock, the scenes its trials run in, its goal."""

    job_id: str
    scenes: SceneLibrary
    status: JobStatus | None = None
    clock_ns: int = 0
    """The job's simulated time so far (ns): where the last trial ended."""
    _first: tuple[str, str, Callable[[], mujoco.MjSpec]] | None = None
    _other: OrderedDict[str, tuple[str, str, Callable[[], mujoco.MjSpec]]] = field(
        default_factory=OrderedDict)
    """Trials in flight whose scene is not the first one, and theirs."""
    _shown: str | None = None
    """The scene whose geometry was published last (since `restart`)."""
    _attached: set[str] = field(default_factory=set)
    _timestep_s: float = DEFAULT_TIMESTEP_S
    failures: int = 0
    """Trials whose Foxglove messages could not be made (their JSON record is kept)."""
    last_failure: str = ""

    def restart(self) -> None:
        """A new file begins: its geometry and MJCF are published again."""
        self._shown = None
        self._attached = set()

    def requests(self, trials: Sequence[IssuedTrial]) -> None:
        """Note the scene of each recorded trial (its result shows in it)."""
        for trial in trials:
            if getattr(trial.request, "record", None) is None:
                continue
            source = scene_source(trial.request)
            if source is None:
                continue
            if self._first is None:
                self._first = source
            elif source[0] != self._first[0]:
                self._other[trial.trial_id] = source
                if len(self._other) > MAX_MAPPED_TRIALS:
                    self._other.popitem(last=False)

    def outcome(self, outcome: TrialOutcome) -> tuple[int, list[Output]]:
        """Lay one counted trial after the previous: (its end on the time base, what it shows)."""
        start = self.clock_ns + TRIAL_GAP_NS
        source = self._other.pop(outcome.trial_id, None) or self._first
        result = outcome.result
        rec: TrialRecording | None = getattr(result, "recording", None)
        if rec is not None and rec.t:
            duration = rec.duration_s
        else:
            duration = (result.sim_steps if result is not None else 0) * self._timestep_s
        self.clock_ns = start + round(duration * 1e9)
        try:
            if isinstance(result, DmpDemoResult | DmpExecResult):
                return self.clock_ns, dmp_messages(result, start)
            if rec is None or not rec.t:
                return self.clock_ns, []
            out: list[Output] = []
            if source is not None:
                out += self._scene(source, start, rec)
            return self.clock_ns, out + trial_messages(outcome, rec, start)
        except Exception as exc:  # a scene that does not build, a recording that does not fit
            self.failures += 1
            self.last_failure = f"trial {outcome.trial_id[:100]!r}: {type(exc).__name__}: {exc}"
            return self.clock_ns, []

    def _scene(self, source: tuple[str, str, Callable[[], mujoco.MjSpec]], t_ns: int,
               rec: TrialRecording) -> list[Output]:
        """The scene's geometry (when it changed), its MJCF (once a file) and the goal ghost."""
        key, name, build = source
        scene = self.scenes.get(key, name, build)
        self._timestep_s = float(scene.model.opt.timestep)
        out: list[Output] = []
        if key != self._shown:
            self._shown = key
            update = fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(
                timestamp=_ns(t_ns), type=fm.SceneEntityDeletionType.All)],
                entities=scene.entities(t_ns))
            out.append(Message(GEOMETRY.topic, t_ns, update.encode()))
            goal = _es_goal(self.status.spec if self.status else None)
            if goal is not None and OBJECT_BODY in rec.bodies:
                grasp = rec.pose_array()[0, rec.bodies.index(OBJECT_BODY)]
                pos, quat = goal_pose(grasp[:3], grasp[3:], goal)
                out.append(Message(GOAL.topic, t_ns, fm.SceneUpdate(
                    entities=[scene.ghost(t_ns, OBJECT_BODY, pos, quat)]).encode()))
        if key not in self._attached:
            self._attached.add(key)
            out.append(Attachment(f"{name}-{len(self._attached)}.xml", "application/xml", t_ns,
                                  scene.mjcf.encode()))
        return out

    def event(self, event: JobEvent) -> tuple[int, list[Output]]:
        """(the event's time on the base: now, the progress plot value if it has a best f)."""
        p = event.progress
        if p.best is None:
            return self.clock_ns, []
        return self.clock_ns, [_json_message(PROGRESS, self.clock_ns, {
            "done": p.done, "total": p.total, "unit": p.unit, "best": p.best})]
