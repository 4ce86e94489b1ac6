"""Section 3.1's insertion task in simulation: a hexagonal peg put into a hexagonal hole by an
operator pressing learned primitives.

The 8 primitives of the paper (translation +-x, +-y, +-z and rotation +-azimuth about the
vertical) are learned with the modified ES on the peg scene without the hole, two processes in
parallel. A scripted operator stands in for the paper's human teleoperator: after every move
it looks at the tracker's pose of the peg relative to the hole (the true pose plus the
tracker's noise, NoiseSpec, per look), presses the primitive that corrects the error most out
of tolerance (scaled down with combine_commands when the error is smaller than the step), and
lowers the peg (-z) once x, y and yaw are within tolerance. Moves chain on the current state
(workers.insertion.run_insertion); an episode ends inserted, dropped, or at the move limit.
"""

from __future__ import annotations

import functools
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from orchestrator.learners.es import EsPrimitiveLearner, pose_errors
from orchestrator.local import run_local
from schemas.es import (
    DEFAULT_WEIGHTS,
    EsGoal,
    EsPrimitiveJob,
    EsScene,
    FixtureSpec,
    NoiseSpec,
    ObjectSpec,
    OptimizerSpec,
)
from services.store.es_lookup import combine_commands
from workers.executors.base import StepBudgetExceeded, TrialFailed
from workers.executors.es import EsTrialExecutor
from workers.insertion import InsertionStep, run_insertion

PEG = ObjectSpec(shape="hex_prism", size_mm=(40, 40, 40), mass_g=50, name="hex peg 40x40")
"""The hexagonal piece: 40 mm across corners (34.6 mm across flats), 40 mm long."""

CLEARANCE_MM = 1.0
"""Gap per flat between peg and hole (FixtureSpec's default): the hole is 36.6 mm across flats."""

STEP_MM = 2.5
"""The x and y primitives' translation: 2.5 mm, so a scaled press (down to MIN_SCALE) can place
the peg within the 1 mm clearance."""
STEP_Z_MM = 3.0
"""The z primitives' translation: three presses lower the peg from 4 mm above the hole to the
5 mm depth that counts as inserted."""
STEP_DEG = 4.0
"""The azimuth primitives' rotation: a hexagon fits its hole up to about +-6 deg of yaw."""

PRIMITIVES: dict[str, EsGoal] = {
    "+x": EsGoal(pose=(STEP_MM, 0, 0, 0, 0, 0), name="+x"),
    "-x": EsGoal(pose=(-STEP_MM, 0, 0, 0, 0, 0), name="-x"),
    "+y": EsGoal(pose=(0, STEP_MM, 0, 0, 0, 0), name="+y"),
    "-y": EsGoal(pose=(0, -STEP_MM, 0, 0, 0, 0), name="-y"),
    "+z": EsGoal(pose=(0, 0, STEP_Z_MM, 0, 0, 0), name="+z"),
    "-z": EsGoal(pose=(0, 0, -STEP_Z_MM, 0, 0, 0), name="-z"),
    "+yaw": EsGoal(pose=(0, 0, 0, STEP_DEG, 0, 0), name="+yaw"),
    "-yaw": EsGoal(pose=(0, 0, 0, -STEP_DEG, 0, 0), name="-yaw"),
}
"""Section 3.1's 8 primitives as perceptual goals (pose change in mm and deg; forces: the grasp's)."""

AXES: dict[str, tuple[int, float]] = {"x": (0, STEP_MM), "y": (1, STEP_MM), "yaw": (3, STEP_DEG)}
"""Aligning axes: index into [dx, dy, depth, yaw] and the primitive's nominal step."""

NOISE = NoiseSpec()
"""The tracker (0.5 mm, 0.5 deg per axis) and FSR noise, for learning and for the operator."""

PAPER_SUCCESS = 0.9
"""Section 3.1: inexperienced teleoperators succeeded in 'over 90%' of the insertions."""


@dataclass(frozen=True)
class Budget:
    """How much to run: ES generations per primitive, randomised starts, moves per episode."""

    generations: int
    starts: int
    max_moves: int = 30


FULL = Budget(generations=150, starts=24)
QUICK = Budget(generations=40, starts=6, max_moves=20)

MAX_OFFSET_MM = 3.0
MAX_YAW_DEG = 6.0
"""Randomised starts: the hole's axis U(-3, 3) mm from the peg's in x and y, turned U(-6, 6) deg."""


SIGMA0 = 0.015
"""Initial mutation std and extrapolation length (rad): a 2.5 mm step takes ~0.02-0.03 rad."""
THRESHOLD = -2.0
"""Stop once the re-executed parent's f reaches -2: at the start (zero command) f is -12.5 for the
x and y steps, and the tracker's noise alone costs about -2.4 on average, so this is met only
near the goal (fuentes' -25 suits 25 mm goals, not these)."""


# --- learning the primitives ---------------------------------------------------------------
@functools.cache
def _executor() -> EsTrialExecutor:
    """One executor per process (it caches the compiled model and the grasp)."""
    return EsTrialExecutor()


def learn_primitive(name: str, generations: int, seed: int = 0) -> dict[str, Any]:
    """Learn primitive `name` of PRIMITIVES on the peg without the hole (modified ES, sec. 2.2)."""
    spec = EsPrimitiveJob(
        name=f"insertion {name}", seed=seed, scene=EsScene(object=PEG), goal=PRIMITIVES[name],
        optimizer=OptimizerSpec(sigma0=SIGMA0, lambda0=SIGMA0, threshold=THRESHOLD,
                                max_generations=generations),
        weights=list(DEFAULT_WEIGHTS), noise=NOISE, table="insertion")
    t0 = time.perf_counter()
    result = run_local(EsPrimitiveLearner(spec), _executor().run).result()
    return {"name": name, "command": result["command"], "perception": result["perception"],
            "true_perception": result["true_perception"], "f": result["f"],
            "generations": result["generations"], "trials": result["trials"],
            "reached": result["reached"], "history": result["history"],
            "wall_s": time.perf_counter() - t0}


def learn_primitives(generations: int, processes: int = 2, seed: int = 0
                     ) -> dict[str, dict[str, Any]]:
    """All 8 primitives, learned in parallel over `processes` processes."""
    with ProcessPoolExecutor(processes) as pool:
        futures = [pool.submit(learn_primitive, name, generations, seed + k)
                   for k, name in enumerate(PRIMITIVES)]
        learned = [f.result() for f in tqdm(futures, desc="primitives", unit="primitive")]
    return {r["name"]: r for r in learned}


# --- the operator ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Move:
    """One key press: a primitive, the scale it was pressed at, the command executed."""

    key: str
    scale: float
    command: list[float]


@dataclass
class Operator:
    """The scripted teleoperator: greedy on the observed error, largest (in tolerances) first.

    `primitives` maps PRIMITIVES' names to commands; a missing one the operator needs ends the
    episode with a reason. When a press of -z leaves the peg no deeper (it rests on the rim or
    jams), the operator lifts it (+z) and halves its tolerances before trying again.
    """

    primitives: Mapping[str, Sequence[float]]
    tol_mm: float = 0.4
    tol_deg: float = 2.0
    min_scale: float = 0.25
    tighten: float = field(default=1.0, init=False)

    def choose(self, seen: np.ndarray, blocked: bool) -> Move | str:
        """The next press for observed [dx, dy, depth, yaw] (mm, deg), or why there is none."""
        if blocked:
            self.tighten = max(0.25, self.tighten / 2)
            return self._press("+z", 1.0)
        tol = {"x": self.tol_mm, "y": self.tol_mm, "yaw": self.tol_deg}
        ratio = {a: abs(seen[i]) / (tol[a] * self.tighten) for a, (i, _) in AXES.items()}
        axis = max(ratio, key=ratio.__getitem__)
        if ratio[axis] <= 1.0:
            return self._press("-z", 1.0)
        i, step = AXES[axis]
        sign = "-" if seen[i] > 0 else "+"  # move against the error
        return self._press(sign + axis, float(np.clip(abs(seen[i]) / step, self.min_scale, 1.0)))

    def _press(self, key: str, scale: float) -> Move | str:
        if key not in self.primitives:
            return f"no primitive {key}"
        return Move(key, scale, combine_commands([self.primitives[key]], [scale]))


# --- episodes -------------------------------------------------------------------------------
@dataclass
class Episode:
    """One insertion attempt: its start, every look and press, and how it ended."""

    offset_mm: tuple[float, float]
    yaw_deg: float
    outcome: str
    """'inserted', 'dropped', 'move limit', 'no primitive ...', or the physics' failure."""
    moves: list[Move]
    true: list[list[float]]
    """peg_in_hole [dx, dy, depth, yaw] after the grasp and after each move."""
    seen: list[list[float]]
    """What the operator saw at each of those looks."""

    @property
    def inserted(self) -> bool:
        """Whether the peg ended at least INSERTED_MM deep and still held."""
        return self.outcome == "inserted"


def look(step: InsertionStep, noise: NoiseSpec, rng: np.random.Generator) -> np.ndarray:
    """The tracker's reading of the peg in the hole frame: [dx, dy, depth] with `pose_mm` and
    yaw with `pose_deg` of Gaussian noise (the hole is fixed, its pose known exactly)."""
    sd = np.array([noise.pose_mm, noise.pose_mm, noise.pose_mm, noise.pose_deg])
    return np.asarray(step.peg_in_hole) + rng.normal(0.0, 1.0, 4) * sd


def insert(fixture: FixtureSpec, operator: Operator, max_moves: int, seed: int,
           noise: NoiseSpec = NOISE) -> Episode:
    """Run the operator on the peg over `fixture` until inserted, dropped or `max_moves` presses.

    Every press re-executes the chain from the grasp (run_insertion is deterministic, so the
    earlier moves replay exactly) and the operator looks at the last state.
    """
    scene = EsScene(object=PEG, fixture=fixture)
    rng = np.random.default_rng(seed)
    commands: list[list[float]] = [[0.0] * 6]  # a zero press: the settled grasp, the first look
    moves: list[Move] = []
    true: list[list[float]] = []
    seen: list[list[float]] = []
    outcome = "move limit"
    blocked = False
    while True:
        try:
            steps = run_insertion(scene, commands)
        except (StepBudgetExceeded, TrialFailed) as exc:
            outcome = f"{type(exc).__name__}: {exc}"
            break
        last = steps[-1]
        view = look(last, noise, rng)
        true.append(list(last.peg_in_hole))
        seen.append(view.tolist())
        if last.dropped:
            outcome = "dropped"
            break
        if last.inserted:
            outcome = "inserted"
            break
        if len(moves) >= max_moves:
            break
        if moves and moves[-1].key == "-z":
            blocked = seen[-1][2] - seen[-2][2] < STEP_Z_MM / 3
        choice = operator.choose(view, blocked)
        blocked = False
        if isinstance(choice, str):
            outcome = choice
            break
        moves.append(choice)
        commands.append(choice.command)
    return Episode((fixture.offset_mm[0], fixture.offset_mm[1]), fixture.yaw_deg, outcome,
                   moves, true, seen)


def random_fixture(rng: np.random.Generator) -> FixtureSpec:
    """A hole offset and turned at random from the grasped peg (MAX_OFFSET_MM, MAX_YAW_DEG)."""
    dx, dy = rng.uniform(-MAX_OFFSET_MM, MAX_OFFSET_MM, 2)
    return FixtureSpec(clearance_mm=CLEARANCE_MM, offset_mm=(float(dx), float(dy)),
                       yaw_deg=float(rng.uniform(-MAX_YAW_DEG, MAX_YAW_DEG)))


def _episode(commands: dict[str, list[float]], fixture: FixtureSpec, max_moves: int,
             seed: int) -> Episode:
    """One episode with a fresh operator (picklable for the process pool)."""
    return insert(fixture, Operator(commands), max_moves, seed)


def run_episodes(commands: dict[str, list[float]], starts: int, max_moves: int,
                 processes: int = 2, seed: int = 0) -> list[Episode]:
    """`starts` seeded random starts, spread over `processes` processes."""
    rng = np.random.default_rng(seed)
    fixtures = [random_fixture(rng) for _ in range(starts)]
    with ProcessPoolExecutor(processes) as pool:
        futures = [pool.submit(_episode, commands, fx, max_moves, 1000 + k)
                   for k, fx in enumerate(fixtures)]
        return [f.result() for f in tqdm(futures, desc="insertions", unit="start")]


# --- report ---------------------------------------------------------------------------------
def _fmt(values: Sequence[float], digits: int = 2) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _plot(episodes: list[Episode], path: Path, shown: int = 8) -> Path:
    """Peg dx, dy, yaw and depth (true, in the hole frame) against the move, for a few starts."""
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    labels = ["dx (mm)", "dy (mm)", "depth (mm)", "yaw (deg)"]
    for k, e in enumerate(episodes[:shown]):
        t = np.asarray(e.true)
        style = "-" if e.inserted else ":"
        for ax, i in zip(axes, (0, 1, 2, 3), strict=True):
            ax.plot(np.arange(len(t)), t[:, i], style, marker=".", color=f"C{k % 10}",
                    label=f"start {k}: {e.outcome}" if i == 0 else None)
    for ax, label in zip(axes, labels, strict=True):
        ax.set_xlabel("move")
        ax.set_ylabel(label)
        ax.axhline(0.0, color="k", lw=0.6)
    axes[2].axhline(5.0, color="k", ls="--", lw=0.8)
    axes[0].legend(fontsize=6)
    fig.suptitle("Scripted operator with learned primitives: peg relative to the hole "
                 "(solid: inserted, dotted: failed; dashed line: inserted depth)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _markdown(learned: dict[str, dict[str, Any]], episodes: list[Episode], summary: dict,
              budget: Budget) -> str:
    lines = [
        "# Insertion task (section 3.1)", "",
        f"Peg: {PEG.name} ({PEG.mass_g:.0f} g) held by the simulated Utah/MIT-like hand; hole: "
        f"hexagonal, {CLEARANCE_MM:g} mm clearance per flat, 15 mm deep, its top 4 mm below the "
        f"peg after the grasp, offset U(-{MAX_OFFSET_MM:g}, {MAX_OFFSET_MM:g}) mm in x and y and "
        f"turned U(-{MAX_YAW_DEG:g}, {MAX_YAW_DEG:g}) deg (seeded). Inserted: the peg's bottom at "
        "least 5 mm below the hole's top.", "",
        "## The 8 primitives (modified ES, peg without the hole)", "",
        f"Steps: {STEP_MM:g} mm in x and y, {STEP_Z_MM:g} mm in z, {STEP_DEG:g} deg of azimuth. "
        f"At most {budget.generations} generations of 3 trials, stopping at f >= -5; tracker "
        "noise 0.5 mm / 0.5 deg. 'true' is the final command's noise-free pose change.", "",
        "| primitive | goal | true pose change [x, y, z, az, el, roll] | P. err (mm) | "
        "O. err (deg) | generations | reached |", "|---|---|---|---|---|---|---|"]
    for name, r in learned.items():
        goal = list(PRIMITIVES[name].pose)
        pe, oe = pose_errors(goal, r["true_perception"])
        lines.append(f"| {name} | {_fmt(goal, 1)} | {_fmt(r['true_perception'][:6])} | "
                     f"{pe:.2f} | {oe:.2f} | {r['generations']} | {r['reached']} |")
    lines += [
        "", "## The scripted operator", "",
        "After each move the operator sees the tracker's pose of the peg in the hole frame "
        "[dx, dy, depth, yaw] with the tracker's noise (0.5 mm, 0.5 deg per look; the hole's "
        "pose is known). It presses the primitive that corrects the axis most out of "
        "tolerance (0.4 mm in x and y, 2 deg in yaw), scaled by error/step (at least 0.25) via "
        "combine_commands; within tolerance it presses -z; a -z press that leaves the peg less "
        "than 1 mm deeper counts as blocked: it presses +z and halves its tolerances. It takes "
        "the hand frame for the hole's (the hole is turned only a few degrees).", "",
        "## Result", "",
        f"**Success rate {summary['successes']}/{summary['starts']} = "
        f"{summary['success_rate']:.0%}** (paper: over {PAPER_SUCCESS:.0%} by inexperienced "
        f"teleoperators). Moves per success: median {summary['moves_median']}, "
        f"range {summary['moves_range']}. Failures: "
        + (", ".join(f"{k}: {v}" for k, v in summary["failures"].items()) or "none") + ".", "",
        "| start | hole offset (mm) | hole yaw (deg) | outcome | moves | keys |",
        "|---|---|---|---|---|---|"]
    for k, e in enumerate(episodes):
        keys = " ".join(f"{m.key}" + ("" if m.scale == 1.0 else f"x{m.scale:.2f}")
                        for m in e.moves)
        lines.append(f"| {k} | {_fmt(e.offset_mm)} | {e.yaw_deg:.1f} | {e.outcome} | "
                     f"{len(e.moves)} | {keys} |")
    lines += ["", f"Wall time: learning {summary['learn_s']:.0f} s, insertions "
              f"{summary['insert_s']:.0f} s (2 processes).", ""]
    return "\n".join(lines)


def run(out_dir: Path, *, quick: bool = False) -> dict:
    """Learn the primitives, run the operator over randomised starts, write insertion.md and
    insertion.png into `out_dir`; return the summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    budget = QUICK if quick else FULL
    t0 = time.perf_counter()
    learned = learn_primitives(budget.generations)
    t1 = time.perf_counter()
    commands = {name: r["command"] for name, r in learned.items()}
    episodes = run_episodes(commands, budget.starts, budget.max_moves)
    t2 = time.perf_counter()
    wins = [e for e in episodes if e.inserted]
    counts = [len(e.moves) for e in wins]
    summary: dict[str, Any] = {
        "starts": len(episodes), "successes": len(wins),
        "success_rate": len(wins) / len(episodes), "paper_success_rate": f">{PAPER_SUCCESS}",
        "moves_median": float(np.median(counts)) if counts else None,
        "moves_range": [min(counts), max(counts)] if counts else None,
        "failures": dict(Counter(e.outcome for e in episodes if not e.inserted)),
        "primitive_errors": {n: pose_errors(PRIMITIVES[n].pose, r["true_perception"])
                             for n, r in learned.items()},
        "learn_s": t1 - t0, "insert_s": t2 - t1, "quick": quick,
    }
    summary["png"] = str(_plot(episodes, out_dir / "insertion.png"))
    md = out_dir / "insertion.md"
    md.write_text(_markdown(learned, episodes, summary, budget))
    summary["md"] = str(md)
    return summary
