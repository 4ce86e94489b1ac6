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

MuJoCo, scipy and the scene builders load at the first scene or DMP trial shown, not when a
process imports this module: they cost a recorder that never shows one ~0.8 s of CPU per start.
"""

from __future__ import annotations

import base64
import json
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import foxglove.messages as fm
import numpy as np

from schemas.dmp import DmpDemoResult, DmpExecResult
from schemas.es import EsTrialResult
from schemas.jobs import JobEvent, JobStatus
from schemas.novelty import NoveltyPushResult
from schemas.recording import TrialRecording
from schemas.trials import IssuedTrial, TrialOutcome
from services import foxglove_wire as wire
from services.foxglove_channels import (
    ANNOTATIONS,
    CAMERA_FRAME,
    FORCES,
    IMAGE,
    PERCEPTION,
    PROGRESS,
    PUSH,
    TIP_FORCES,
    TRANSFORMS,
    WORLD,
    Attachment,
    Message,
    Output,
    color_of,
    json_message,
    quat_of,
    timestamp_of,
    vec_of,
)

if TYPE_CHECKING:
    import mujoco

    from services.foxglove_scene import SceneModel

VIRTUAL_FRAME = "virtual_frame"
"""Solak & Jamone's virtual frame (eq. 1), in the hand frame, which DMP trials call world."""
DMP_GOAL_FRAME = "dmp_goal"
DMP_TIPS = ["index", "middle", "ring", "thumb"]
"""The spring-grasp hand's fingertips, in its force traces' order."""
DEFAULT_TIMESTEP_S = 0.002
"""Every scene's default timestep: the span of an unrecorded trial of an unknown scene."""
NEWTONS_PER_M = 50.0
"""Force arrows are 2 cm per newton."""
TRIAL_GAP_NS = 1_000_000
"""A trial starts 1 ms after the previous one ended, so no two trials share a timestamp."""
MAX_MAPPED_TRIALS = 4096
"""Trials in flight whose scene is not the job's first that a view remembers (oldest dropped:
such a trial is then shown in the first scene)."""
SCENE_CACHE = 16
"""Compiled scenes a process keeps for their geometry."""


class SceneLibrary:
    """Scenes compiled from requests, the least recently used dropped past SCENE_CACHE."""

    def __init__(self, size: int = SCENE_CACHE) -> None:
        self.size = size
        self._scenes: OrderedDict[str, SceneModel] = OrderedDict()

    def get(self, key: str, name: str, build: Callable[[], mujoco.MjSpec]) -> SceneModel:
        scene = self._scenes.get(key)
        if scene is None:
            from services.foxglove_scene import SceneModel  # MuJoCo: see the module's docstring

            spec = build()
            scene = SceneModel(key, name, spec.compile(), spec.to_xml())
            self._scenes[key] = scene
            if len(self._scenes) > self.size:
                self._scenes.popitem(last=False)
        self._scenes.move_to_end(key)
        return scene


# one trial -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Samples:
    """A recording's sample times on the job's time base (ns) and as timestamp fields."""

    times: list[int]
    stamps: list[bytes]

    @staticmethod
    def of(rec: TrialRecording, start_ns: int) -> Samples:
        times = [start_ns + round(t * 1e9) for t in rec.t]
        return Samples(times, [wire.stamp(t) for t in times])


FORCE_ARROW = wire.arrow((0.002, 0.005), (1.0, 0.3, 0.1, 1.0))
"""A fingertip force's arrow: shaft and head 2 and 5 mm thick, orange; 3/4 of its length is
the shaft."""


def force_arrows(contacts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(each contact's force in N, its arrow as `FORCE_ARROW`'s row: the contact point, the
    shortest rotation (x y z w) taking the x axis, along which an arrow primitive points, to
    the force, shaft and head lengths) of contacts (rows of point, force)."""
    force = contacts[:, 3:]
    size = np.sqrt((force * force).sum(axis=1))
    d = force / np.maximum(size, 1e-12)[:, None]
    rows = np.empty((len(contacts), 9))
    rows[:, :3] = contacts[:, :3]
    q = rows[:, 3:7]  # x y z w = 0, -dz, dy, 1 + dx
    q[:, 0] = 0.0
    q[:, 1:3] = d[:, 2:0:-1]
    q[:, 1] *= -1.0
    q[:, 3] = 1.0 + d[:, 0]
    q[q[:, 3] < 1e-9] = (0.0, 0.0, 1.0, 0.0)  # d = -x: half a turn about z
    sq = q * q
    q /= np.sqrt(sq[:, 3] + sq[:, 0] + sq[:, 1] + sq[:, 2])[:, None]  # w first, as ever
    rows[:, 7:] = np.multiply.outer(size / NEWTONS_PER_M, (0.75, 0.25))
    return size, rows


def _points(points: Sequence[Sequence[float]]) -> list[fm.Point2]:
    return [fm.Point2(x=float(u), y=float(v)) for u, v in points]


def push_annotations(result: NoveltyPushResult, t_ns: int, before: bool) -> fm.ImageAnnotations:
    """What vision saw in the before (or after) frame: the detected contour and its vertices,
    the chosen push point (before) and the fingertip LED's path (after)."""
    seen = result.before if before else result.after
    ts = timestamp_of(t_ns)
    outline = (0.1, 0.9, 0.2, 1.0) if before else (0.2, 0.6, 1.0, 1.0)
    points = []
    circles = [fm.CircleAnnotation(timestamp=ts, position=p, diameter=6, thickness=2,
                                   outline_color=color_of(outline))
               for p in _points(seen.vertices_px)]
    texts = []
    if seen.vertices_px:
        points.append(fm.PointsAnnotation(
            timestamp=ts, type=fm.PointsAnnotationType.LineLoop,
            points=_points(seen.vertices_px), outline_color=color_of(outline), thickness=2))
    if before and result.target_px is not None:
        circles.append(fm.CircleAnnotation(
            timestamp=ts, position=_points([result.target_px])[0], diameter=12, thickness=3,
            outline_color=color_of((1.0, 0.2, 0.2, 1.0))))
        texts.append(fm.TextAnnotation(
            timestamp=ts, position=_points([result.target_px])[0], text="push", font_size=14,
            text_color=color_of((1.0, 0.2, 0.2, 1.0)), background_color=color_of((0, 0, 0, 0.5))))
    if not before and result.tip_path_px:
        points.append(fm.PointsAnnotation(
            timestamp=ts, type=fm.PointsAnnotationType.LineStrip,
            points=_points(result.tip_path_px), outline_color=color_of((1.0, 0.1, 0.1, 1.0)),
            thickness=2))
        circles.append(fm.CircleAnnotation(
            timestamp=ts, position=_points(result.tip_path_px[-1:])[0], diameter=8,
            thickness=2, fill_color=color_of((1.0, 0.1, 0.1, 1.0))))
    label = result.match.key or "new shape"
    texts.append(fm.TextAnnotation(
        timestamp=ts, position=fm.Point2(x=8, y=20), font_size=16,
        text=f"{'before' if before else 'after'}: {label}"
             + ("" if before else f", {result.outcome}"),
        text_color=color_of((1, 1, 1, 1)), background_color=color_of((0, 0, 0, 0.6))))
    return fm.ImageAnnotations(circles=circles, points=points, texts=texts)


def camera(result: NoveltyPushResult, rec: TrialRecording, start_ns: int) -> list[Message]:
    """The push's camera frames as JPEG images with vision's annotations."""
    out = []
    for k, image in enumerate(rec.images):
        t_ns = start_ns + round(image.t * 1e9)
        data = base64.b64decode(image.jpeg_b64)
        out.append(Message(IMAGE.topic, t_ns, fm.CompressedImage(
            timestamp=timestamp_of(t_ns), frame_id=CAMERA_FRAME, data=data,
            format="jpeg").encode()))
        out.append(Message(ANNOTATIONS.topic, t_ns,
                           push_annotations(result, t_ns, before=k == 0).encode()))
    return out


def trials_messages(trials: Sequence[tuple[TrialOutcome, TrialRecording, int]]
                    ) -> list[list[Message]]:
    """Everything each recorded trial (its outcome, its recording, its start on the time base)
    shows: world -> body transforms at every sample, fingertip forces as arrows (2 cm per
    newton, from the contact point along the force the tip applies; none below 5 uN) and as
    plot values, the camera and plot values of its result. The samples of all the trials are
    encoded together (`services.foxglove_wire`): numpy's cost is per call, and a batch holds
    several trials."""
    recs = [rec for _, rec, _ in trials]
    poses = wire.TRANSFORM.pack(np.concatenate([r.pose_array().reshape(-1, 7) for r in recs]))
    tipped = [r.contact_array().reshape(-1, 6) for r in recs if r.tips]
    arrows, shown, forces = b"", [], []
    if tipped:
        size, rows = force_arrows(np.concatenate(tipped))
        arrows, shown = FORCE_ARROW.pack(rows), (size / NEWTONS_PER_M > 1e-7).tolist()
        forces = json.dumps(size.round(5).tolist())[1:-1].split(", ")  # each a JSON number
    out = []
    body = tip = 0
    for outcome, rec, start in trials:
        at = Samples.of(rec, start)
        msgs = [Message(TRANSFORMS.topic, t, data) for t, data in zip(
            at.times, wire.frame_transforms(WORLD, rec.bodies, at.stamps, poses, body),
            strict=True)]
        body += len(rec.t) * len(rec.bodies)
        if rec.tips:
            n = len(rec.tips)
            plot = f'{{"tips": {json.dumps(rec.tips)}, "forces_n": ['
            for t_ns, update in zip(at.times, wire.arrow_updates(
                    WORLD, [f"force/{name}" for name in rec.tips], at.stamps, arrows,
                    FORCE_ARROW, shown, tip), strict=True):
                msgs.append(Message(FORCES.topic, t_ns, update))
                msgs.append(Message(TIP_FORCES.topic, t_ns,
                                    f"{plot}{', '.join(forces[tip:tip + n])}]}}".encode()))
                tip += n
        out.append(msgs + result_messages(outcome, rec, start))
    return out


def result_messages(outcome: TrialOutcome, rec: TrialRecording, start_ns: int
                    ) -> list[Message]:
    """What a recorded trial's result shows: its camera and plot values."""
    result = outcome.result
    end_ns = start_ns + round(rec.duration_s * 1e9)
    if isinstance(result, EsTrialResult):
        return [json_message(PERCEPTION, end_ns, {
            "trial_id": outcome.trial_id, "perception": result.perception,
            "true_perception": result.true_perception, "dropped": result.dropped})]
    if isinstance(result, NoveltyPushResult):
        s, e = result.true_start, result.true_end
        push = json_message(PUSH, end_ns, {
            "trial_id": outcome.trial_id, "outcome": result.outcome, "moved": result.moved,
            "rotation_deg": result.rotation_deg,
            "shift_mm": [round(e.x_mm - s.x_mm, 3), round(e.z_mm - s.z_mm, 3)]})
        return [*camera(result, rec, start_ns), push]
    return []


def dmp_messages(result: DmpDemoResult | DmpExecResult, start_ns: int) -> list[Message]:
    """A DMP trial's virtual frame (a demonstration's whole path, an execution's start and
    final frame, and its goal as a frame of its own) and its fingertip force trace."""
    trace = result.trace
    if isinstance(result, DmpDemoResult):
        times, frames = result.times_s, result.frames
    else:
        end = max(trace.times_s or [0.0])
        times, frames = [0.0, end], [result.start_frame, result.final_frame]
    from scipy.spatial.transform import Rotation  # see the module's docstring

    from methods.dmp.pose import decode_frames

    out = []
    if frames:
        pos, rot = decode_frames(np.asarray(frames))
        quats = Rotation.from_matrix(rot).as_quat(scalar_first=True)
        for t, p, q in zip(times, pos, quats, strict=True):
            t_ns = start_ns + round(max(0.0, t) * 1e9)
            msg = fm.FrameTransforms(transforms=[fm.FrameTransform(
                timestamp=timestamp_of(t_ns), parent_frame_id=WORLD, child_frame_id=VIRTUAL_FRAME,
                translation=vec_of(p), rotation=quat_of(q))])
            out.append(Message(TRANSFORMS.topic, t_ns, msg.encode()))
    if isinstance(result, DmpExecResult):
        (gp,), (gr,) = decode_frames(np.asarray(result.goal))
        goal = fm.FrameTransforms(transforms=[fm.FrameTransform(
            timestamp=timestamp_of(start_ns), parent_frame_id=WORLD, child_frame_id=DMP_GOAL_FRAME,
            translation=vec_of(gp),
            rotation=quat_of(Rotation.from_matrix(gr).as_quat(scalar_first=True)))])
        out.append(Message(TRANSFORMS.topic, start_ns, goal.encode()))
    for t, forces in zip(trace.times_s, trace.forces_n, strict=True):
        out.append(json_message(TIP_FORCES, start_ns + round(max(0.0, t) * 1e9),
                                 {"tips": DMP_TIPS, "forces_n": forces}))
    return sorted(out, key=lambda m: m.log_time)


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
            from services.foxglove_scene import scene_source  # see the module's docstring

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
        return self.outcomes([outcome])[0]

    def outcomes(self, outcomes: Sequence[TrialOutcome]) -> list[tuple[int, list[Output]]]:
        """`outcome` of each counted trial in turn, their samples encoded together (a trial
        whose messages cannot be made shows nothing)."""
        placed: list[tuple[int, list[Output]]] = []
        recorded: list[tuple[int, TrialOutcome, TrialRecording, int]] = []
        for outcome in outcomes:
            start = self.clock_ns + TRIAL_GAP_NS
            source = self._other.pop(outcome.trial_id, None) or self._first
            result = outcome.result
            rec: TrialRecording | None = getattr(result, "recording", None)
            if rec is not None and rec.t:
                duration = rec.duration_s
            else:
                duration = (result.sim_steps if result is not None else 0) * self._timestep_s
            self.clock_ns = start + round(duration * 1e9)
            out: list[Output] = []
            try:
                if isinstance(result, DmpDemoResult | DmpExecResult):
                    out += dmp_messages(result, start)
                elif rec is not None and rec.t:
                    if source is not None:
                        out += self._scene(source, start, rec)
                    recorded.append((len(placed), outcome, rec, start))
            except Exception as exc:  # a scene that does not build, say
                self._failed(outcome, exc)
            placed.append((self.clock_ns, out))
        if recorded:
            try:
                shown = trials_messages([(o, r, s) for _, o, r, s in recorded])
            except Exception:  # a recording that does not fit: which one, when each goes alone
                shown = [self._alone(o, r, s) for _, o, r, s in recorded]
            for (k, *_), messages in zip(recorded, shown, strict=True):
                if messages is None:
                    placed[k] = (placed[k][0], [])
                else:
                    placed[k][1].extend(messages)
        return placed

    def _alone(self, outcome: TrialOutcome, rec: TrialRecording, start: int
               ) -> list[Message] | None:
        """One trial's messages (`trials_messages`), or None (counted) when they cannot be
        made."""
        try:
            return trials_messages([(outcome, rec, start)])[0]
        except Exception as exc:
            self._failed(outcome, exc)
            return None

    def _failed(self, outcome: TrialOutcome, exc: Exception) -> None:
        self.failures += 1
        self.last_failure = f"trial {outcome.trial_id[:100]!r}: {type(exc).__name__}: {exc}"

    def _scene(self, source: tuple[str, str, Callable[[], mujoco.MjSpec]], t_ns: int,
               rec: TrialRecording) -> list[Output]:
        """The scene's geometry (when it changed), its MJCF (once a file) and the goal ghost."""
        key, name, build = source
        scene = self.scenes.get(key, name, build)
        self._timestep_s = float(scene.model.opt.timestep)
        out: list[Output] = []
        if key != self._shown:
            from services.foxglove_scene import scene_messages  # see the module's docstring

            self._shown = key
            out += scene_messages(scene, t_ns, self.status.spec if self.status else None, rec)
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
        return self.clock_ns, [json_message(PROGRESS, self.clock_ns, {
            "done": p.done, "total": p.total, "unit": p.unit, "best": p.best})]

