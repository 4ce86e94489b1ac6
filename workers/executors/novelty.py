"""Executors of the novelty method: motor babbling for the SOM and one vision-guided push.

Each executor keeps one compiled world and one persistent `mujoco.Renderer` (shadows off) per
scene; everything the trial decides comes from the rendered image (`workers.vision`), the
simulator's true poses only travel back for chaining and scoring. The process must set
MUJOCO_GL=egl before mujoco is first imported (the worker entry point and tests do).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from methods.shapes.identity import hu_invariants, match_shape
from scenes.push_world import (
    CAMERA,
    PARK_POSE,
    CameraModel,
    PushWorldSim,
    face_plane_y_mm,
    tip_plane_y_mm,
)
from schemas.novelty import (
    NoveltyPushRequest,
    NoveltyPushResult,
    ObjectPose,
    Observation,
    PushOutcome,
    PushWorld,
    ShapeMatch,
    ShapeSpec,
    SomBabbleRequest,
    SomBabbleResult,
)
from schemas.recording import RecordRequest, TrialRecording
from workers.control.som_reach import SomReach
from workers.executors.base import StepBudgetExceeded, TrialFailed
from workers.model_cache import ModelCache, model_key
from workers.tape import Tape
from workers.vision.contours import (
    Polygon,
    find_led,
    find_polygon,
    rotation_between,
)

MOVED_MM = 3.0
MOVED_DEG = 5.0
"""Vision noise is under 1 mm and 1.5 deg; beyond these the object has moved."""
STILL_MM = 0.3
STILL_DEG = 0.5
STILL_S = 0.25
"""An object that moved is stopped once frames differ by less than this for STILL_S."""
REACHED_S = 0.3
"""The command sits on its goal this long with no movement: target reached, nothing moved."""
TURNED_DEG = 60.0
"""A face turned this far from where it faced has been pushed over: the finger can no longer
step toward its point from the side it came, so the push ends (the object then settles)."""
CONTROL_S = 0.005
"""The SOM is asked for new joint angles every 5 ms."""
MAX_SCENES = 8
TIP_GEOM = "tip"
"""The fingertip whose contacts a recording keeps."""


@dataclass
class Scene:
    """A compiled world, its renderer and camera calibration."""

    sim: PushWorldSim
    renderer: mujoco.Renderer
    camera: CameraModel
    steps: int = 0
    tape: Tape | None = None
    """Records the trial for viewers when its request asks."""

    @classmethod
    def build(cls, world: PushWorld, shape: ShapeSpec | None) -> Scene:
        """Compile the world and open its one renderer (shadows off: 7 ms instead of 50)."""
        sim = PushWorldSim(world, shape)
        renderer = mujoco.Renderer(sim.model, world.image_height, world.image_width)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        return cls(sim, renderer, CameraModel.of(world))

    def render(self) -> np.ndarray:
        """The webcam image (H, W, 3 RGB)."""
        self.renderer.update_scene(self.sim.data, camera=CAMERA)
        return self.renderer.render()

    def step(self, n: int, budget: int) -> None:
        """Advance physics `n` steps within the request's step budget."""
        if self.steps + n > budget:
            raise StepBudgetExceeded(f"the trial needed more than {budget} mj_step calls")
        for _ in range(n):
            mujoco.mj_step(self.sim.model, self.sim.data)
        self.steps += n
        if self.tape is not None and self.tape.due(self.time_s):
            self.tape.sample(self.sim.data, self.time_s)

    @property
    def time_s(self) -> float:
        """Simulated time since the trial began."""
        return self.steps * self.sim.model.opt.timestep

    def start_tape(self, record: RecordRequest | None) -> None:
        """Start recording the trial (its first sample now), or record nothing (None)."""
        self.tape = None
        if record is not None:
            m = self.sim.model
            self.tape = Tape(m, {TIP_GEOM: m.geom(TIP_GEOM).id}, record)
            self.tape.sample(self.sim.data, self.time_s)

    def look(self) -> np.ndarray:
        """The webcam image, sampled and kept on the tape when the trial records."""
        image = self.render()
        if self.tape is not None:
            self.tape.sample(self.sim.data, self.time_s)
            self.tape.image(self.time_s, image)
        return image

    def recording(self) -> TrialRecording | None:
        """The tape so far with a last sample (and frame) now; None when nothing records."""
        if self.tape is None:
            return None
        if self.tape.images:
            self.tape.image(self.time_s, self.render())
        return self.tape.finish(self.sim.data, self.time_s)


def scene_cache() -> ModelCache[Scene]:
    """Scenes by what they are built from (world and shape); a dropped one's renderer closes."""
    return ModelCache(MAX_SCENES, close=lambda scene: scene.renderer.close())


def cached_scene(cache: ModelCache[Scene], world: PushWorld, shape: ShapeSpec | None) -> Scene:
    """The scene for (world, shape), built on first use, its step count reset for a trial."""
    scene = cache.get(model_key(world, shape), lambda: Scene.build(world, shape))
    scene.steps = 0
    return scene


def observation(poly: Polygon | None) -> Observation:
    """The wire form of what vision saw (empty when nothing was found)."""
    if poly is None:
        return Observation()
    c = poly.centroid_mm
    return Observation(
        vertices_px=[tuple(map(float, p)) for p in poly.px],
        vertices_mm=[tuple(map(float, p)) for p in poly.mm],
        pose=ObjectPose(x_mm=float(c[0]), z_mm=float(c[1]), theta_deg=poly.orientation_deg),
        hu=[float(h) for h in hu_invariants(poly.px)], touches_border=poly.touches_border)


def face_geometry(mm: np.ndarray, face: int, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """The point at `ratio` along face `face` (vertex face to face+1), and its outward normal."""
    a, b = mm[face], mm[(face + 1) % len(mm)]
    d = b - a
    normal = np.array([d[1], -d[0]]) / max(float(np.hypot(*d)), 1e-9)
    return a + ratio * d, normal


def rotate(v: np.ndarray, deg: float) -> np.ndarray:
    """A plane vector turned counter-clockwise by `deg`."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


class SomBabbleExecutor:
    """Hold joint poses (or the SOM's poses for target pixels) and find the tip LED in the image.

    With no contact during babbling the position servos (with gravity compensation) hold the
    command exactly, so each pose is set directly and rendered, with no settling steps.
    """

    kind: ClassVar[str] = "som_babble"

    def __init__(self) -> None:
        self.cache = scene_cache()

    def run(self, request: SomBabbleRequest) -> SomBabbleResult:
        """The LED pixels seen for each pose of the request."""
        t0 = time.perf_counter()
        scene = cached_scene(self.cache, request.world, None)
        sim, cam = scene.sim, scene.camera
        if request.targets_px:
            reach = SomReach(request.som)
            poses = [reach.joints(np.asarray(t)) for t in request.targets_px]
        else:
            poses = [np.asarray(j) for j in request.joints]
        lo, hi = sim.model.jnt_range[:3].T
        held, tips, distals, truth = [], [], [], []
        y_led = tip_plane_y_mm(request.world)
        for q in poses:
            q = np.clip(q, lo, hi)
            sim.reset(tuple(q), None)
            img = scene.render()
            held.append(tuple(float(v) for v in q))
            tips.append(find_led(img, "tip"))
            distals.append(find_led(img, "distal"))
            x, _, z = sim.led_world_mm(sim.tip_led)
            truth.append(tuple(float(v) for v in cam.project([(x, z)], y_led)[0]))
        return SomBabbleResult(joints=held, tip_px=tips, distal_px=distals, true_tip_px=truth,
                               mm_per_px=cam.mm_per_px(y_led),
                               wall_s=time.perf_counter() - t0)

    def example_request(self) -> SomBabbleRequest:
        """Two poses at 320x240."""
        return SomBabbleRequest(world=PushWorld(image_width=320, image_height=240),
                                joints=[(0.0, 0.3, 0.3), (-0.4, 0.5, 0.5)])


@dataclass
class _Track:
    """Vision's running estimate of the object during a push."""

    start: Polygon
    last: Polygon
    rotation_deg: float = 0.0
    moved: bool = False
    still_s: float = 0.0
    lost: bool = False

    def update(self, poly: Polygon | None, dt: float) -> None:
        """Fold in one frame: rotation frame to frame, movement since the start, stillness."""
        if poly is None or poly.touches_border:
            self.lost = self.moved = True
            return
        rot = rotation_between(self.last.mm, poly.mm)
        if rot is None:
            return
        shift = float(np.hypot(*(poly.centroid_mm - self.last.centroid_mm)))
        self.rotation_deg += rot
        self.last = poly
        if self.displacement_mm() > MOVED_MM or abs(self.rotation_deg) > MOVED_DEG:
            self.moved = True
        self.still_s = self.still_s + dt if shift < STILL_MM and abs(rot) < STILL_DEG else 0.0

    def displacement_mm(self) -> float:
        """How far the centroid has moved since the start."""
        return float(np.hypot(*(self.last.centroid_mm - self.start.centroid_mm)))


class NoveltyPushExecutor:
    """One trial of Figure 4: place, look, then step the tip toward a face point until the object
    stops, the target is out of reach, or it is reached with no movement; settle and look again.

    The face point rides on the object as vision tracks it (centroid and frame-to-frame
    rotation); the command runs toward the point plus `penetration_mm` into the face at
    `push_speed_mm_s`, and the SOM turns each commanded image point into joint angles.
    """

    kind: ClassVar[str] = "novelty_push"

    def __init__(self) -> None:
        self.cache = scene_cache()

    def run(self, request: NoveltyPushRequest) -> NoveltyPushResult:
        """Settle the start pose, look, match the shape, and push if a face is given."""
        t0 = time.perf_counter()
        world, shape = request.world, request.shape
        scene = cached_scene(self.cache, world, shape)
        sim, cam = scene.sim, scene.camera
        y_face = face_plane_y_mm(shape)
        sim.reset(PARK_POSE, request.start)
        scene.start_tape(request.record)
        scene.steps += sim.settle(1.0)
        if scene.steps > request.step_budget:
            raise StepBudgetExceeded(f"settling the start pose took {scene.steps} mj_step calls, "
                                     f"over the step budget {request.step_budget}")
        true_start = sim.object_pose()
        before = find_polygon(scene.look(), cam, y_face)
        match = ShapeMatch()
        if before is not None:
            memory = [(k.key, np.asarray(k.vertices_px)) for k in request.known_shapes]
            found = match_shape(before.px, memory, request.match_threshold,
                                request.match_measure, request.match_signature)
            match = ShapeMatch(key=found.key, distance=found.distance, nearest=found.nearest,
                               signature_distance=found.signature)

        def result(outcome: PushOutcome, after: Polygon | None, track: _Track | None = None,
                   target: np.ndarray | None = None,
                   path: list[tuple[float, float]] | None = None) -> NoveltyPushResult:
            return NoveltyPushResult(
                before=observation(before), after=observation(after), match=match,
                outcome=outcome, moved=bool(track and track.moved),
                rotation_deg=track.rotation_deg if track else 0.0,
                target_px=None if target is None else (float(target[0]), float(target[1])),
                tip_path_px=path or [], true_start=true_start, true_end=sim.object_pose(),
                recording=scene.recording(), sim_steps=scene.steps,
                wall_s=time.perf_counter() - t0)

        if request.face is None:
            return result("observed", before)
        if before is None:
            return result("lost", None)
        if request.face >= len(before.mm):
            raise TrialFailed(f"face {request.face} asked of a {len(before.mm)}-gon")
        return self._push(request, scene, before, result)

    def _push(self, request: NoveltyPushRequest, scene: Scene, before: Polygon,
              result: Callable[..., NoveltyPushResult]) -> NoveltyPushResult:
        world = request.world
        sim, cam = scene.sim, scene.camera
        y_face, y_tip = face_plane_y_mm(request.shape), tip_plane_y_mm(world)
        reach = SomReach(request.som)
        target0, normal0 = face_geometry(before.mm, request.face, request.ratio)
        offset0 = target0 - before.centroid_mm
        target_px = cam.project([target0], y_tip)[0]
        track = _Track(start=before, last=before)
        command = target0 + normal0 * world.approach_mm
        start_px = cam.project([command], y_tip)[0]
        if not reach.reachable(start_px):
            return result("unreachable", before, track, target_px)
        sim.set_finger(tuple(reach.joints(start_px)))
        mujoco.mj_forward(sim.model, sim.data)
        if sim.finger_touches_object():
            return result("unreachable", before, track, target_px)

        dt = sim.model.opt.timestep
        n_ctrl = max(1, round(CONTROL_S / dt))
        n_vis = max(n_ctrl, round(world.vision_period_s / dt / n_ctrl) * n_ctrl)
        frame_s = n_vis * dt
        step_mm = world.push_speed_mm_s * n_ctrl * dt
        path: list[tuple[float, float]] = []
        reached_s = 0.0
        outcome: PushOutcome | None = None
        goal = target0 - normal0 * world.penetration_mm
        for tick in range(1, int(world.max_push_s / (n_ctrl * dt)) + 1):
            delta = goal - command
            dist = float(np.hypot(*delta))
            command = goal if dist <= step_mm else command + delta * (step_mm / dist)
            command_px = cam.project([command], y_tip)[0]
            if not reach.reachable(command_px):
                outcome = "unreachable"
                break
            sim.data.ctrl[:3] = reach.joints(command_px)
            scene.step(n_ctrl, request.step_budget)
            if (tick * n_ctrl) % n_vis:
                continue
            img = scene.render()
            led = find_led(img, "tip")
            if led is not None:
                path.append((float(led[0]), float(led[1])))
            track.update(find_polygon(img, cam, y_face), frame_s)
            if track.lost:
                outcome = "lost"
                break
            turned = track.rotation_deg
            target = track.last.centroid_mm + rotate(offset0, turned)
            goal = target - rotate(normal0, turned) * world.penetration_mm
            if track.moved and (track.still_s >= STILL_S or abs(turned) >= TURNED_DEG or (
                    request.stop_after_mm and track.displacement_mm() >= request.stop_after_mm)):
                outcome = "stopped"
                break
            reached_s = reached_s + frame_s if dist <= step_mm else 0.0
            if not track.moved and reached_s >= REACHED_S:
                outcome = "no_movement"
                break
        if outcome is None:
            outcome = "stopped" if track.moved else "no_movement"
        after = self._retract_and_look(request, scene, track)
        if after is None or after.touches_border:
            outcome = "lost"
            track.moved = True
        return result(outcome, after, track, target_px, path)

    @staticmethod
    def _retract_and_look(request: NoveltyPushRequest, scene: Scene,
                          track: _Track) -> Polygon | None:
        """Park the finger, track the object while it settles, and take the final look."""
        sim, cam = scene.sim, scene.camera
        y_face = face_plane_y_mm(request.shape)
        sim.set_finger(PARK_POSE)
        mujoco.mj_forward(sim.model, sim.data)
        dt = sim.model.opt.timestep
        n_vis = max(1, round(request.world.vision_period_s / dt))
        for _ in range(int(1.5 / (n_vis * dt))):
            scene.step(n_vis, request.step_budget)
            if track.lost:
                break
            track.update(find_polygon(scene.render(), cam, y_face), n_vis * dt)
            if sim.object_speed() < 1.0:
                break
        if track.lost:
            return find_polygon(scene.render(), cam, y_face)
        return track.last

    def example_request(self) -> NoveltyPushRequest:
        """An observation of the block at 320x240."""
        return NoveltyPushRequest(world=PushWorld(image_width=320, image_height=240))
