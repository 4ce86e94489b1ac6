"""The Foxglove channels a job's recording holds (topic, schema, encoding), the messages and
attachments on them, and the small protobuf builders the frames and the scenes share."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import foxglove.messages as fm

WORLD = "world"
"""The root frame: MuJoCo's world (z up, metres)."""
CAMERA_FRAME = "camera"


def timestamp_of(t_ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def quat_of(wxyz: Sequence[float]) -> fm.Quaternion:
    w, x, y, z = wxyz
    return fm.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def pose_of(pos: Sequence[float], quat_wxyz: Sequence[float]) -> fm.Pose:
    return fm.Pose(position=vec_of(pos), orientation=quat_of(quat_wxyz))


def color_of(rgba: Sequence[float]) -> fm.Color:
    r, g, b, a = (float(v) for v in rgba)
    return fm.Color(r=r, g=g, b=b, a=a)


def vec_of(v: Sequence[float]) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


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


class Message(NamedTuple):
    """One message for channel `topic` at `log_time` (ns on the job's time base); a tuple: a
    trial makes dozens."""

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


def json_message(topic: Topic, t_ns: int, doc: dict[str, Any]) -> Message:
    return Message(topic.topic, t_ns, json.dumps(doc).encode())

