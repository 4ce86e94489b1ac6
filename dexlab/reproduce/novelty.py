"""`dexlab reproduce novelty`: paper 002's experiment in simulation, in this process.

Calibrates the SOM (section 2.1), explores the rectangular block until bored and writes Tables
1-3 beside the paper's (4 primitives in 14 trials), explores the other Figure 2 shapes in the
same run (one shape memory), explores the block over seeds with eq. 3's C counted per primitive
and per object (all pushes and those that moved the block, beside the paper's 14 trials), scores
vision against the simulator's true poses, draws the camera view with the detected contour and
the push, and evaluates the primitive sequencer (section 5).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import matplotlib
import mujoco

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from methods.novelty.rules import outward_normals, resting_pose
from methods.novelty.sequencer import plan_push, wrap
from orchestrator.learners.novelty import NoveltyExploreLearner
from orchestrator.learners.novelty_reach import curl_for
from orchestrator.learners.novelty_shapes import push_primitive_data, twins_skipped, with_mirrors
from orchestrator.learners.som_calibrate import SomCalibrateLearner
from orchestrator.local import run_local
from scenes.push_world import PARK_POSE, centred_polygon
from schemas.novelty import (
    DEFAULT_SIMILAR_COUNT,
    SHAPES,
    NoveltyExploreJob,
    NoveltyPushRequest,
    NoveltyPushResult,
    ObjectPose,
    PushPrimitiveData,
    PushWorld,
    ShapeSpec,
    SimilarCount,
    SomCalibrateJob,
    SomData,
)
from schemas.store import Primitive, Provenance
from schemas.trials import TrialRequest, TrialResult
from workers.control.som_reach import SomReach
from workers.executors.novelty import NoveltyPushExecutor, Scene, SomBabbleExecutor
from workers.vision.contours import rotation_between

PAPER_TRIALS = 14
PAPER_PRIMITIVES = 4
PAPER_TABLE1 = [(304, 463, 0.5), (300, 340, 0.0), (218, 341, 0.0), (226, 462, 0.5)]
PAPER_TABLE2 = [(0, 2, 0.769, -0.342, -0.541), (1, 2, 0.999, -0.034, -0.017),
                (2, 2, 0.644, 0.080, -0.761), (3, 1, 0.999, -0.028, -0.019)]
GOAL_TOL_MM = 5.0
GOAL_TOL_DEG = 10.0
MAX_SEQUENCE_PUSHES = 6
READINGS: tuple[SimilarCount, ...] = ("primitive", "object")
"""Eq. 3's C per primitive (the code's first reading) and per object (the default)."""


@dataclass
class Settings:
    """How big the reproduction is (quick: about a minute; full: a few minutes on 2 cores)."""

    world: PushWorld
    som_samples: int
    som_grid: int
    shapes: list[str]
    block_seeds: list[int]
    sequencer_starts: int


def settings(quick: bool) -> Settings:
    """Quick runs at 320x240 with one block seed; the full run at the paper's 640x480 with the
    block explored from seeds 0-9 under each reading of eq. 3."""
    if quick:
        return Settings(PushWorld(image_width=320, image_height=240, vision_period_s=0.05),
                        700, 14, ["block", "triangle"], [0], 5)
    return Settings(PushWorld(), 1400, 20, ["block", "triangle", "octagon", "pentagon"],
                    list(range(10)), 20)


@dataclass
class Runner:
    """The executors in-process, with a progress bar and a record of every push result."""

    bar: tqdm
    babble: SomBabbleExecutor = field(default_factory=SomBabbleExecutor)
    push: NoveltyPushExecutor = field(default_factory=NoveltyPushExecutor)
    results: list[tuple[TrialRequest, TrialResult]] = field(default_factory=list)

    def __call__(self, request: TrialRequest) -> TrialResult:
        ex = self.babble if request.kind == "som_babble" else self.push
        result = ex.run(request)
        if isinstance(result, NoveltyPushResult):
            self.results.append((request, result))
        self.bar.update(1)
        return result


def run(out_dir: pathlib.Path, *, quick: bool = False) -> pathlib.Path:
    """Run the reproduction; write tables (markdown) and images (PNG); return the report."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = settings(quick)
    started = time.monotonic()
    lines = ["# Paper 002 reproduced: novelty-based push primitives", "",
             f"Mode: {'quick' if quick else 'full'}; camera {cfg.world.image_width}x"
             f"{cfg.world.image_height}. Command: `dexlab reproduce novelty"
             f"{' --quick' if quick else ''}`.", ""]
    with tqdm(desc="novelty trials", unit="trial") as bar:
        runner = Runner(bar)
        som_prim, som_lines = calibrate(cfg, runner)
        lines += som_lines
        plot_workspace(som_prim.data, out_dir / "novelty_workspace.png")
        explore_lines, block_prims, explore_results = explore_all(cfg, som_prim, runner,
                                                                  out_dir)
        lines += explore_lines
        lines += vision_error(explore_results)
        lines += sequencer_eval(cfg, som_prim.data, block_prims, runner)
    lines += ["", f"Wall time: {time.monotonic() - started:.0f} s."]
    report = out_dir / "novelty_report.md"
    report.write_text("\n".join(lines) + "\n")
    return report


def calibrate(cfg: Settings, runner: Runner) -> tuple[Primitive, list[str]]:
    """Motor babbling and the Kohonen map, with its positioning error."""
    spec = SomCalibrateJob(world=cfg.world, samples=cfg.som_samples, batch=200,
                           rows=cfg.som_grid, cols=cfg.som_grid, epochs=40, test_points=100)
    learner = run_local(SomCalibrateLearner(spec), runner)
    (prim,) = learner.take_primitives()
    data: SomData = prim.data
    lines = ["## Kinematics: the Kohonen map (section 2.1)", "",
             f"{spec.samples} random poses babbled, {data.samples_seen} with the tip LED in view;"
             f" two {spec.rows}x{spec.cols} maps (one per curl direction), held-out targets:", "",
             "| positioning error | median px | p90 px | median mm |", "|---|---|---|---|",
             f"| SOM, interpolated between nodes | {data.error_px_median:.2f} | "
             f"{data.error_px_p90:.2f} | {data.error_mm_median:.2f} |",
             f"| nearest babbled sample (no map) | {data.nearest_sample_px_median:.2f} | | |",
             "", "Reachable workspace (the map's nodes, cf. Figure 8): `novelty_workspace.png`.",
             ""]
    primitive = Primitive(id="reproduce.som", data=data, provenance=Provenance(
        job_id="reproduce", job_kind="som_calibrate", created_at=time.time()))
    return primitive, lines


def explore(cfg: Settings, som: Primitive, runner: Runner, shapes: list[ShapeSpec],
            seed: int, per: SimilarCount = DEFAULT_SIMILAR_COUNT) -> NoveltyExploreLearner:
    """One novelty_explore job, objects presented one after another."""
    spec = NoveltyExploreJob(som_id=som.id, world=cfg.world, objects=shapes, seed=seed,
                             max_trials=60, similar_count=per)
    return run_local(NoveltyExploreLearner.create(spec, {som.id: som}), runner)


def explore_all(cfg: Settings, som: Primitive, runner: Runner, out_dir: pathlib.Path):
    """Tables 1-3 for the block, trials until bored per shape, the block per seed under both
    readings of eq. 3, images."""
    first = len(runner.results)
    learner = explore(cfg, som, runner, [SHAPES[s] for s in cfg.shapes], cfg.block_seeds[0])
    results = runner.results[first:]
    lines: list[str] = []
    entries = learner.s["shapes"]
    lines += tables(entries[0], learner)
    lines += ["## Every shape in the same run (one shape memory, section 2.2)", "",
              "| object | matched shape | vertices | pushes until bored (moved it / moved "
              "nothing) | primitives | final face novelty | ends |",
              "|---|---|---|---|---|---|---|"]
    for obj in learner.result()["objects"]:
        e = next((x for x in entries if x["key"] == obj["shape"]), None)
        nov = ", ".join(f"{v:.2f}" for v in e["face_novelty"]) if e else ""
        lines.append(f"| {obj['name']} | {obj['shape']} | {len(e['vertices_px']) if e else ''}"
                     f" | {obj['pushes']} ({obj['pushes_moved']} / {obj['pushes_still']}) | "
                     f"{len(e['primitives']) if e else ''} | {nov} | {obj['reason']} |")
    lines += ["", f"The memory holds {len(entries)} shapes for {len(cfg.shapes)} objects "
              "(a polygon caught mid-fall can add one).", ""]
    runs = {(per, seed): learner if (per, seed) == (DEFAULT_SIMILAR_COUNT, cfg.block_seeds[0])
            else explore(cfg, som, runner, [SHAPES["block"]], seed, per)
            for per in READINGS for seed in cfg.block_seeds}
    lines += block_seeds_table(cfg.block_seeds, runs)
    library: list[PushPrimitiveData] = [
        push_primitive_data(lr.s["shapes"][0]["key"], p)
        for (per, _), lr in runs.items() if per == DEFAULT_SIMILAR_COUNT
        for p in with_mirrors(lr.s["shapes"][0])]
    lines += draw_pushes(cfg, results, learner, out_dir)
    plot_novelty(learner, out_dir / "novelty_face_novelty.png")
    return lines, library, results


def block_seeds_table(seeds: list[int], runs: dict[tuple[str, int], NoveltyExploreLearner]
                      ) -> list[str]:
    """The block per seed with eq. 3 counted per primitive and per object: all pushes, those
    that moved the block (the paper's trials, each a target point of Table 3) and those that
    moved nothing, and primitives, with medians beside the paper's 14 trials / 4 primitives."""
    lines = ["## The block over seeds: eq. 3's C per primitive and per object", "",
             "C, \"the number of times a similar movement has occurred\", counted over the "
             "primitive the movement merged into or over the whole object (the default; "
             "methods/novelty/rules.py gives the reasons). Pushes: all of them; moved: "
             "those that moved the block (the paper's trials: Table 3 lists a target point for "
             "each of its 14); still: those that moved nothing, which Figure 3 still counts "
             "toward boredom (-0.2 reached, -0.1 out of reach). Primitives: learned (tips: "
             "turned over 45 deg).", "",
             "| seed | " + " | ".join(f"per {per}: {c}" for per in READINGS
                                     for c in ("pushes", "moved", "still", "primitives (tips)"))
             + " |", "|---" * (1 + 4 * len(READINGS)) + "|"]
    rows: dict[str, list[list[int]]] = {per: [] for per in READINGS}
    unbored = []
    for seed in seeds:
        cells = []
        for per in READINGS:
            lr = runs[(per, seed)]
            obj = lr.result()["objects"][0]
            prims = lr.s["shapes"][0]["primitives"]
            tips = sum(1 for p in prims if abs(np.mean(p["rotations_deg"])) > 45)
            rows[per].append([obj["pushes"], obj["pushes_moved"], obj["pushes_still"],
                              len(prims)])
            cells += [str(obj["pushes"]), str(obj["pushes_moved"]), str(obj["pushes_still"]),
                      f"{len(prims)} ({tips})"]
            if obj["reason"] != "bored":
                unbored.append(f"seed {seed} per {per}: {obj['reason']}")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    med = {per: np.median(np.array(rows[per]), axis=0) for per in READINGS}
    lines.append("| **median** | " + " | ".join(
        f"**{v:g}**" for per in READINGS for v in med[per]) + " |")
    lines.append("| paper | " + " | ".join(
        v for _ in READINGS for v in (str(PAPER_TRIALS), str(PAPER_TRIALS), "0",
                                      str(PAPER_PRIMITIVES))) + " |")
    lines += ["", "Medians over seeds " + ", ".join(map(str, seeds)) + ": " + "; ".join(
        f"per {per} {med[per][0]:g} pushes, {med[per][1]:g} that moved the block, "
        f"{med[per][3]:g} primitives" for per in READINGS)
        + f" (paper: {PAPER_TRIALS} trials, {PAPER_PRIMITIVES} primitives). The paper's 0 "
        "pushes that moved nothing is inferred: its 14 trials are Table 3's 14 points.",
        "", f"Not ended bored: {', '.join(unbored) or 'none'}.", ""]
    return lines


def _twins_text(entry: dict[str, Any]) -> str:
    """Which faces symmetry skipped, and whose twins they are."""
    return ", ".join(f"face {j} (twin of {entry['twins'][j]})"
                     for j in sorted(twins_skipped(entry))) or "none"


def tables(block: dict[str, Any], learner: NoveltyExploreLearner) -> list[str]:
    """The paper's Tables 1-3 for the block, ours beside the paper's."""
    obj = learner.result()["objects"][0]
    lines = ["## The rectangular block (section 4)", "",
             f"Pushes until bored: **{obj['pushes']}** ({obj['reason']}; eq. 3's C per "
             f"{learner.s['similar_count']}): **{obj['pushes_moved']}** moved the block, "
             f"{obj['pushes_still']} moved nothing; primitives: "
             f"**{len(block['primitives'])}**. Paper: {PAPER_TRIALS} trials, {PAPER_PRIMITIVES}"
             " primitives.", "",
             "### Table 1: vertices (camera pixels) and final face novelty", "",
             "Face j runs from vertex j to vertex j+1 (0 bottom-right, counter-clockwise). "
             f"Left alone as the mirror twin of an explored face: {_twins_text(block)} (the "
             "paper: \"only faces 1 and 2 were explored due to the object symmetry\").", "",
             "| vertex / face | X | Y | face novelty | paper X | paper Y | paper novelty |",
             "|---|---|---|---|---|---|---|"]
    for j, ((x, y), f) in enumerate(zip(block["vertices_px"], block["face_novelty"],
                                        strict=True)):
        px, py, pf = PAPER_TABLE1[j] if j < len(PAPER_TABLE1) else ("", "", "")
        lines.append(f"| {j} | {x:.0f} | {y:.0f} | {f:.2f} | {px} | {py} | {pf} |")
    lines += ["", "### Table 2: primitives (normalised displacement Q = [x, y, a], eq. 9)", "",
              "y is up; a is the rotation (counter-clockwise) over 180 deg.", "",
              "| primitive | face | x | y | a | pushes merged | median move mm | median turn deg |",
              "|---|---|---|---|---|---|---|---|"]
    for i, p in enumerate(block["primitives"]):
        q = p["displacement"]
        shift = np.median(p["shifts_mm"], axis=0)
        lines.append(f"| {i} | {p['face']} | {q[0]:.3f} | {q[1]:.3f} | {q[2]:.3f} | "
                     f"{len(p['target_points'])} | ({shift[0]:.1f}, {shift[1]:.1f}) | "
                     f"{np.median(p['rotations_deg']):.1f} |")
    lines += ["", "Paper's Table 2:", "", "| primitive | face | x | y | a |",
              "|---|---|---|---|---|"]
    lines += [f"| {i} | {f} | {x} | {y} | {a} |" for i, f, x, y, a in PAPER_TABLE2]
    lines += ["", "### Table 3: target points (ratio along the face) per primitive", "",
              "| primitive | target points |", "|---|---|"]
    for i, p in enumerate(block["primitives"]):
        lines.append(f"| {i} | {', '.join(f'{t:.3f}' for t in p['target_points'])} |")
    lines += ["", "### Every push", "",
              "| push | face | ratio | outcome | evaluation | primitive | face novelty | "
              "object novelty |", "|---|---|---|---|---|---|---|---|"]
    for r in learner.s["log"]:
        if r["shape"] != block["key"] or r["object"] != 0:
            continue
        lines.append(f"| {r['push']} | {r['face']} | {r['ratio']:.2f} | {r['outcome']} | "
                     f"{r['evaluation']} | {'' if r['primitive'] is None else r['primitive']} |"
                     f" {r['novelty_before']:.2f} -> {r['novelty_after']:.2f} | "
                     f"{r['object_novelty']:.2f} |")
    return [*lines, ""]


def vision_error(results: list[tuple[TrialRequest, TrialResult]]) -> list[str]:
    """Vision's pose against the simulator's true pose, over every push's start."""
    pos, ang = [], []
    for req, res in results:
        if not res.before.found or res.before.touches_border:
            continue
        n = len(res.before.vertices_px)
        true = res.true_start
        if len(req.shape.polygon_mm) != n:
            continue
        pos.append(math.hypot(res.before.pose.x_mm - true.x_mm, res.before.pose.z_mm - true.z_mm))
        period = 360.0 / n
        ang.append(abs(wrap(res.before.pose.theta_deg - true.theta_deg, period)))
    if not pos:
        return []
    return ["## Vision against the simulator's true pose", "",
            f"Over {len(pos)} observed start poses: position error median {np.median(pos):.2f} mm"
            f" (max {np.max(pos):.2f}), orientation error median {np.median(ang):.2f} deg "
            f"(max {np.max(ang):.2f}, modulo the polygon's {360}/n symmetry).", ""]


def draw_pushes(cfg: Settings, results, learner: NoveltyExploreLearner,
                out_dir: pathlib.Path) -> list[str]:
    """Camera views of the first push that made each primitive: the start with the finger at
    its first step, the end pose faded in; contour before (green), target (red), tip LED path
    (yellow), contour after (blue)."""
    lines = ["## Camera views", ""]
    made = [(i, r) for i, r in enumerate(learner.s["log"]) if r["evaluation"] == "new_primitive"]
    pushes = [(req, res) for req, res in results if req.face is not None]
    for i, rec in made[:8]:
        req, res = pushes[i]
        scene = Scene.build(cfg.world, req.shape)
        scene.sim.reset(PARK_POSE, res.true_end)
        end = scene.render()[:, :, ::-1].copy()
        scene.sim.reset(PARK_POSE, req.start)
        scene.sim.settle(1.0)
        if res.tip_path_px:
            scene.sim.set_finger(tuple(SomReach(req.som).joints(np.asarray(res.tip_path_px[0]))))
            mujoco.mj_forward(scene.sim.model, scene.sim.data)
        img = cv2.addWeighted(scene.render()[:, :, ::-1], 1.0, end, 0.4, 0.0)
        scene.renderer.close()
        poly = np.asarray(res.before.vertices_px, dtype=np.int32)
        cv2.polylines(img, [poly], True, (0, 255, 0), 1)
        if res.after.found:
            cv2.polylines(img, [np.asarray(res.after.vertices_px, dtype=np.int32)], True,
                          (255, 128, 0), 1)
        if len(res.tip_path_px) > 1:
            cv2.polylines(img, [np.asarray(res.tip_path_px, dtype=np.int32)], False,
                          (0, 255, 255), 1)
        if res.target_px:
            cv2.circle(img, tuple(int(v) for v in res.target_px), 4, (0, 0, 255), -1)
        name = f"novelty_push{rec['push']}_{rec['shape']}_p{rec['primitive']}.png"
        cv2.imwrite(str(out_dir / name), img)
        lines.append(f"- `{name}`: {req.shape.name}, face {rec['face']} at {rec['ratio']:.2f},"
                     f" {res.outcome}, turned {res.rotation_deg:.0f} deg")
    lines += ["", "Face novelty over the pushes: `novelty_face_novelty.png`.", ""]
    return lines


def plot_workspace(som: SomData, path: pathlib.Path) -> None:
    """Figure 8's reachable workspace: the map nodes in camera coordinates."""
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for m, c in zip(som.maps, ("tab:red", "tab:blue"), strict=False):
        px = np.asarray(m.px)
        ax.scatter(px[:, 0], px[:, 1], s=6, c=c, label=f"curl {m.curl:+d}")
    ax.set_xlim(0, som.world.image_width)
    ax.set_ylim(som.world.image_height, 0)
    ax.set_xlabel("X (px)")
    ax.set_ylabel("Y (px)")
    ax.legend()
    ax.set_title("Fingertip positions of the SOM nodes")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_novelty(learner: NoveltyExploreLearner, path: pathlib.Path) -> None:
    """Face novelty after each push, per object."""
    fig, ax = plt.subplots(figsize=(7, 4))
    log = learner.s["log"]
    ax.plot([r["push"] for r in log], [r["object_novelty"] for r in log], "k-",
            label="object novelty (eq. 2)")
    ax.scatter([r["push"] for r in log], [r["novelty_after"] for r in log],
               c=[r["face"] for r in log], cmap="tab10", s=12, label="pushed face's novelty")
    ax.axhline(learner.spec.object_boredom, ls="--", c="grey", label="object boredom")
    ax.set_xlabel("push")
    ax.set_ylabel("novelty")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def sequencer_eval(cfg: Settings, som: SomData, prims, runner: Runner) -> list[str]:
    """Chain the block's primitives (from every block run) to random goals from random starts
    (section 5)."""
    shape = SHAPES["block"]
    poly = centred_polygon(shape)
    rng = np.random.default_rng(123)
    wins, pushes_used, rows = 0, [], []
    for k in range(cfg.sequencer_starts):
        start = resting_pose(poly, int(rng.integers(4)), float(rng.uniform(-30, 30)))
        goal = resting_pose(poly, int(rng.integers(4)), float(rng.uniform(-30, 30)))
        ok, used, end = sequence(cfg.world, shape, som, prims, start, goal, runner,
                                 seed=k)
        wins += ok
        pushes_used.append(used)
        rows.append(f"| {k} | ({start['x_mm']:.0f}, {start['theta_deg']:.0f}) | "
                    f"({goal['x_mm']:.0f}, {goal['theta_deg']:.0f}) | ({end.x_mm:.1f}, "
                    f"{end.theta_deg:.0f}) | {used} | {'yes' if ok else 'no'} |")
    rate = wins / max(cfg.sequencer_starts, 1)
    return ["## Beyond the paper: sequencing the block's primitives (section 5)", "",
            f"Goal reached (true pose within {GOAL_TOL_MM} mm and {GOAL_TOL_DEG} deg, modulo "
            f"180) in **{wins}/{cfg.sequencer_starts} = {rate:.0%}** of random starts, at most "
            f"{MAX_SEQUENCE_PUSHES} pushes; median {np.median(pushes_used):.0f} pushes; "
            f"library of {len(prims)} primitives from the block runs above (eq. 3 per "
            f"{DEFAULT_SIMILAR_COUNT}).", "",
            "| start | start (x mm, deg) | goal (x mm, deg) | end (true) | pushes | reached |",
            "|---|---|---|---|---|---|", *rows, ""]


def sequence(world: PushWorld, shape: ShapeSpec, som: SomData, prims, start: dict, goal: dict,
             run_trial: Callable[[TrialRequest], TrialResult], seed: int
             ) -> tuple[bool, int, ObjectPose]:
    """Look, plan one push, push, until the goal is met, nothing helps, or pushes run out."""
    goal_poly = centred_polygon(shape) @ _rot(goal["theta_deg"]).T
    pose = ObjectPose(**start)
    used = 0
    skip: set[int] = set()
    while used < MAX_SEQUENCE_PUSHES:
        look = run_trial(NoveltyPushRequest(world=world, shape=shape, start=pose, seed=seed))
        pose = look.true_start
        obs = look.before
        if not obs.found or obs.touches_border:
            break
        x_err = goal["x_mm"] - obs.pose.x_mm
        rot = rotation_between(np.asarray(obs.vertices_mm), goal_poly)
        rot_err = 0.0 if rot is None else rot
        step = plan_push(prims, x_err, rot_err, 180.0, height_mm=obs.pose.z_mm,
                         skip=frozenset(skip))
        if step is None or step.face >= len(obs.vertices_mm):
            break
        normal = outward_normals(np.asarray(obs.vertices_mm))[step.face]
        res = run_trial(NoveltyPushRequest(
            world=world, shape=shape, start=pose, face=step.face, ratio=step.ratio,
            som=som.map_for(curl_for(normal)), stop_after_mm=step.stop_after_mm, seed=seed))
        used += 1
        pose = res.true_end
        skip = set() if res.moved else skip | {step.primitive}
    return _reached(pose, goal), used, pose


def _reached(pose: ObjectPose, goal: dict) -> bool:
    return (abs(pose.x_mm - goal["x_mm"]) <= GOAL_TOL_MM
            and abs(wrap(pose.theta_deg - goal["theta_deg"], 180.0)) <= GOAL_TOL_DEG)


def _rot(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s], [s, c]])
