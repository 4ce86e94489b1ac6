"""Section 3.1's insertion task in simulation: a hexagonal peg put into a hexagonal hole by an
operator pressing learned primitives.

The 8 primitives of the paper (translation +-x, +-y, +-z and rotation +-azimuth about the
vertical) are learned with the modified ES on the peg scene without the hole, two processes in
parallel. A scripted operator stands in for the paper's human teleoperator: after every move
it looks at the tracker's pose of the peg relative to the hole (the true pose plus the
tracker's noise, NoiseSpec, averaged over LOOKS readings), presses the primitive that corrects
the error most out of tolerance (scaled with combine_commands to a key's few-millimetre step,
less when the error is smaller), and lowers the peg (-z) once x, y and yaw are within
tolerance. Moves chain on the current state (workers.insertion.InsertionSession); an episode ends
inserted, dropped, or at the move limit.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from methods.es.lookup import combine_commands
from methods.es.quality import pose_errors
from orchestrator.learners.es import EsPrimitiveLearner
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
from workers.executors.base import StepBudgetExceeded, TrialFailed
from workers.executors.es import process_executor
from workers.insertion import InsertionSession, InsertionStep

PEG = ObjectSpec(shape="hex_prism", size_mm=(40, 40, 40), mass_g=50, name="hex peg 40x40")
"""The hexagonal piece: 40 mm across corners (34.6 mm across flats), 40 mm long."""

CLEARANCE_MM = 1.0
"""Gap per flat between peg and hole (FixtureSpec's default): the hole is 36.6 mm across flats."""

PRIMITIVE_MM = 10.0
PRIMITIVE_DEG = 10.0
"""The learned primitives: 10 mm translations and 10 deg azimuth rotations. Learned at the key's
own few-millimetre size the ES drowns in the tracker's noise: the noise of f grows as 4 w e sigma
with the error e, so at e = 2.5 mm its standard deviation (~5) is 40 % of f itself and the 1/5
rule, seeing noise-made successes, grows sigma until the walk drifts away; at 10 mm it is 10 %."""

STEP_MM = 2.5
STEP_Z_MM = 3.0
STEP_DEG = 4.0
"""One key press: the primitive scaled by combine_commands to 2.5 mm in x and y (a scaled-down
press, to MIN_SCALE of it, can place the peg within the 1 mm clearance), 3 mm in z (three
presses lower the peg from 4 mm above the hole to the 5 mm that count as inserted) and 4 deg of
azimuth (a hexagon fits this hole up to about +-6 deg of yaw)."""

PRIMITIVES: dict[str, EsGoal] = {
    "+x": EsGoal(pose=(PRIMITIVE_MM, 0, 0, 0, 0, 0), name="+x"),
    "-x": EsGoal(pose=(-PRIMITIVE_MM, 0, 0, 0, 0, 0), name="-x"),
    "+y": EsGoal(pose=(0, PRIMITIVE_MM, 0, 0, 0, 0), name="+y"),
    "-y": EsGoal(pose=(0, -PRIMITIVE_MM, 0, 0, 0, 0), name="-y"),
    "+z": EsGoal(pose=(0, 0, PRIMITIVE_MM, 0, 0, 0), name="+z"),
    "-z": EsGoal(pose=(0, 0, -PRIMITIVE_MM, 0, 0, 0), name="-z"),
    "+yaw": EsGoal(pose=(0, 0, 0, PRIMITIVE_DEG, 0, 0), name="+yaw"),
    "-yaw": EsGoal(pose=(0, 0, 0, -PRIMITIVE_DEG, 0, 0), name="-yaw"),
}
"""Section 3.1's 8 primitives as perceptual goals (pose change, mm and deg; forces: the grasp's)."""

KEY_STEPS: dict[str, float] = {"x": STEP_MM, "y": STEP_MM, "z": STEP_Z_MM, "yaw": STEP_DEG}
"""A full key press per axis, in the primitive's units."""

INSIDE_MM = 1.0
"""Deeper than this the peg's bottom is inside the hole (the operator stops aligning)."""

LOOKS = 3
"""Tracker readings the operator averages per look (a person watches the display a moment)."""

ALIGN: dict[str, int] = {"x": 0, "y": 1, "yaw": 3}
"""The axes the operator aligns, as indices into peg_in_hole's [dx, dy, depth, yaw]."""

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


FULL = Budget(generations=300, starts=60)
QUICK = Budget(generations=20, starts=3, max_moves=20)
"""As fuentes --quick learns its tables: 20 generations a primitive (a run end to end, not the
paper's figures)."""

MAX_OFFSET_MM = 3.0
MAX_YAW_DEG = 6.0
"""Randomised starts: the hole's axis U(-3, 3) mm from the peg's in x and y, turned U(-6, 6) deg."""

SIGMA0 = 0.05
"""Initial mutation std and extrapolation length (rad), OptimizerSpec's default."""
THRESHOLD = -25.0
"""The paper's precision (as in fuentes.py): about 2 mm and 4 deg of error on a 10 mm
primitive, a quarter of that on a 2.5 mm press."""


# --- learning the primitives ---------------------------------------------------------------

def learn_primitive(name: str, generations: int, seed: int = 0) -> dict[str, Any]:
    """Learn primitive `name` of PRIMITIVES on the peg without the hole (modified ES, sec. 2.2,
    with the paper's single-reading stop)."""
    spec = EsPrimitiveJob(
        name=f"insertion {name}", seed=seed, scene=EsScene(object=PEG), goal=PRIMITIVES[name],
        optimizer=OptimizerSpec(sigma0=SIGMA0, lambda0=SIGMA0, threshold=THRESHOLD,
                                stop_rule="single", max_generations=generations),
        weights=list(DEFAULT_WEIGHTS), noise=NOISE, table="insertion")
    t0 = time.perf_counter()
    result = run_local(EsPrimitiveLearner(spec), process_executor().run).result()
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


def primitive_sizes(primitives: Mapping[str, EsGoal] = PRIMITIVES) -> dict[str, float]:
    """What each primitive was learned to do along its own axis (mm or deg)."""
    return {name: float(max(np.abs(goal.pose))) for name, goal in primitives.items()}


def measured_sizes(learned: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """How far each learned primitive moved along its own axis in its final, noisy measurement
    (what the operator can know of a key), at least a quarter of its goal."""
    out = {}
    for name, r in learned.items():
        goal = np.asarray(PRIMITIVES[name].pose, dtype=float)
        axis = int(np.argmax(np.abs(goal)))
        along = float(np.sign(goal[axis]) * r["perception"][axis])
        out[name] = max(along, abs(goal[axis]) / 4)
    return out


@dataclass
class Operator:
    """The scripted teleoperator: greedy on the observed error, largest (in tolerances) first.

    `primitives` maps PRIMITIVES' names to commands, `sizes` says how far each moves (mm, deg);
    a press is the primitive scaled to the key's step (KEY_STEPS), or less when the error is
    smaller (down to `min_scale` of the step). Once the peg is past the rim (deeper than
    INSIDE_MM) it only presses -z. A missing primitive the operator needs ends the episode with
    a reason. When a press of -z leaves the peg no deeper (it rests on the rim or jams), the
    operator lifts it (+z) and halves its tolerances before trying again.
    """

    primitives: Mapping[str, Sequence[float]]
    sizes: Mapping[str, float] = field(default_factory=primitive_sizes)
    tol_mm: float = 0.4
    tol_deg: float = 2.0
    min_scale: float = 0.25
    tighten: float = field(default=1.0, init=False)

    def choose(self, seen: np.ndarray, blocked: bool) -> Move | str:
        """The next press for observed [dx, dy, depth, yaw] (mm, deg), or why there is none."""
        if blocked:
            self.tighten = max(0.25, self.tighten / 2)
            return self._press("+z", 1.0)
        if seen[2] > INSIDE_MM:  # past the rim: the hole guides the peg, push it home
            return self._press("-z", 1.0)
        tol = {"x": self.tol_mm, "y": self.tol_mm, "yaw": self.tol_deg}
        ratio = {a: abs(seen[i]) / (tol[a] * self.tighten) for a, i in ALIGN.items()}
        axis = max(ratio, key=ratio.__getitem__)
        if ratio[axis] <= 1.0:
            return self._press("-z", 1.0)
        error = float(seen[ALIGN[axis]])
        key = ("-" if error > 0 else "+") + axis  # move against the error
        return self._press(key, float(np.clip(abs(error) / KEY_STEPS[axis], self.min_scale, 1)))

    def _press(self, key: str, fraction: float) -> Move | str:
        """`fraction` of a key press of primitive `key`, as a scaled command."""
        if key not in self.primitives:
            return f"no primitive {key}"
        scale = fraction * KEY_STEPS[key[1:]] / self.sizes[key]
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


def look(step: InsertionStep, noise: NoiseSpec, rng: np.random.Generator,
         readings: int = LOOKS) -> np.ndarray:
    """What the operator sees: the mean of `readings` tracker readings of the peg in the hole
    frame, each [dx, dy, depth] with `pose_mm` and yaw with `pose_deg` of Gaussian noise (the
    hole is fixed and its pose known exactly)."""
    sd = np.array([noise.pose_mm, noise.pose_mm, noise.pose_mm, noise.pose_deg])
    noisy = rng.normal(0.0, 1.0, (readings, 4)) * sd
    return np.asarray(step.peg_in_hole) + noisy.mean(axis=0)


def insert(fixture: FixtureSpec, operator: Operator, max_moves: int, seed: int,
           noise: NoiseSpec = NOISE, readings: int = LOOKS) -> Episode:
    """Run the operator on the peg over `fixture` until inserted, dropped or `max_moves` presses.

    One `InsertionSession` carries the state from press to press; the operator looks after each.
    """
    scene = EsScene(object=PEG, fixture=fixture)
    rng = np.random.default_rng(seed)
    press: list[float] = [0.0] * 6  # a zero press: the settled grasp, the first look
    moves: list[Move] = []
    true: list[list[float]] = []
    seen: list[list[float]] = []
    outcome = "move limit"
    blocked = False
    session = InsertionSession(scene)
    while True:
        try:
            last = session.press(press)
        except (StepBudgetExceeded, TrialFailed) as exc:
            outcome = f"{type(exc).__name__}: {exc}"
            break
        view = look(last, noise, rng, readings)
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
        press = choice.command
    return Episode((fixture.offset_mm[0], fixture.offset_mm[1]), fixture.yaw_deg, outcome,
                   moves, true, seen)


def random_fixture(rng: np.random.Generator) -> FixtureSpec:
    """A hole offset and turned at random from the grasped peg (MAX_OFFSET_MM, MAX_YAW_DEG)."""
    dx, dy = rng.uniform(-MAX_OFFSET_MM, MAX_OFFSET_MM, 2)
    return FixtureSpec(clearance_mm=CLEARANCE_MM, offset_mm=(float(dx), float(dy)),
                       yaw_deg=float(rng.uniform(-MAX_YAW_DEG, MAX_YAW_DEG)))


@dataclass(frozen=True)
class Condition:
    """An operator variant run over the same starts: its tolerances, readings per look, and
    move limit (None: the budget's)."""

    tol_mm: float = 0.4
    tol_deg: float = 2.0
    readings: int = LOOKS
    max_moves: int | None = None


CONDITIONS: dict[str, Condition] = {
    "operator": Condition(),
    "single reading per look": Condition(readings=1),
    "blind lowering (no alignment)": Condition(tol_mm=math.inf, tol_deg=math.inf, max_moves=6),
}
"""The scripted operator, the same with the raw tracker noise, and a control that only lowers
(and lifts when blocked): what the learned alignment primitives add."""


def _episode(commands: dict[str, list[float]], sizes: dict[str, float], fixture: FixtureSpec,
             condition: Condition, max_moves: int, seed: int) -> Episode:
    """One episode with a fresh operator (picklable for the process pool)."""
    operator = Operator(commands, sizes, tol_mm=condition.tol_mm, tol_deg=condition.tol_deg)
    return insert(fixture, operator, max_moves, seed, readings=condition.readings)


def run_episodes(commands: dict[str, list[float]], sizes: dict[str, float], starts: int,
                 max_moves: int, conditions: Mapping[str, Condition] = CONDITIONS,
                 processes: int = 2, seed: int = 0) -> dict[str, list[Episode]]:
    """Each condition over the same `starts` seeded random starts, spread over `processes`."""
    rng = np.random.default_rng(seed)
    fixtures = [random_fixture(rng) for _ in range(starts)]
    with ProcessPoolExecutor(processes) as pool:
        futures = {name: [pool.submit(_episode, commands, sizes, fx, c,
                                      c.max_moves or max_moves, 1000 + k)
                          for k, fx in enumerate(fixtures)]
                   for name, c in conditions.items()}
        flat = [f for fs in futures.values() for f in fs]
        for _ in tqdm(as_completed(flat), total=len(flat), desc="insertions", unit="episode"):
            pass
        return {name: [f.result() for f in fs] for name, fs in futures.items()}


# --- report ---------------------------------------------------------------------------------
def outcome_stats(episodes: Sequence[Episode]) -> dict[str, Any]:
    """Successes, success rate, moves per success (median, range) and failure reasons."""
    counts = [len(e.moves) for e in episodes if e.inserted]
    return {"starts": len(episodes), "successes": len(counts),
            "success_rate": len(counts) / len(episodes) if episodes else 0.0,
            "moves_median": float(np.median(counts)) if counts else None,
            "moves_range": [min(counts), max(counts)] if counts else None,
            "failures": dict(Counter(e.outcome for e in episodes if not e.inserted))}


def _fmt(values: Sequence[float], digits: int = 2) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _plot(runs: dict[str, list[Episode]], path: Path, shown: int = 6) -> Path:
    """Peg dx, dy, depth and yaw (true, in the hole frame) against the move: the operator's
    first `shown` starts and up to two failures of the other conditions."""
    examples = [(f"start {k}", e) for k, e in enumerate(runs["operator"][:shown])]
    for name, eps in runs.items():
        if name != "operator":
            examples += [(f"start {k}, {name}", e)
                         for k, e in enumerate(eps) if not e.inserted][:2]
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.6), layout="constrained")
    labels = ["dx (mm)", "dy (mm)", "depth (mm)", "yaw (deg)"]
    for k, (label, e) in enumerate(examples):
        t = np.asarray(e.true)
        style = "-" if e.inserted else ":"
        for ax, i in zip(axes, (0, 1, 2, 3), strict=True):
            ax.plot(np.arange(len(t)), t[:, i], style, marker=".", color=f"C{k % 10}",
                    label=f"{label}: {e.outcome}" if i == 0 else None)
    for ax, label in zip(axes, labels, strict=True):
        ax.set_xlabel("move")
        ax.set_ylabel(label)
        ax.axhline(0.0, color="k", lw=0.6)
    axes[2].axhline(5.0, color="k", ls="--", lw=0.8)
    fig.legend(loc="outside lower center", ncol=4, fontsize=7)
    fig.suptitle("Scripted operator with learned primitives: peg relative to the hole "
                 "(solid: inserted, dotted: failed; dashed line: inserted depth)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _markdown(learned: dict[str, dict[str, Any]], sizes: dict[str, float],
              episodes: list[Episode], summary: dict, budget: Budget) -> str:
    lines = [
        "# Insertion task (section 3.1)", "",
        f"Peg: {PEG.name} ({PEG.mass_g:.0f} g) held by the simulated Utah/MIT-like hand; hole: "
        f"hexagonal, {CLEARANCE_MM:g} mm clearance per flat, 15 mm deep, its top 4 mm below the "
        f"peg after the grasp, offset U(-{MAX_OFFSET_MM:g}, {MAX_OFFSET_MM:g}) mm in x and y and "
        f"turned U(-{MAX_YAW_DEG:g}, {MAX_YAW_DEG:g}) deg (seeded). Inserted: the peg's bottom at "
        "least 5 mm below the hole's top.", "",
        "## The 8 primitives (modified ES, peg without the hole)", "",
        f"Learned as {PRIMITIVE_MM:g} mm translations and {PRIMITIVE_DEG:g} deg azimuth "
        f"rotations (smaller goals drown in the tracker's noise); a key press is the primitive "
        f"scaled (combine_commands) to {STEP_MM:g} mm in x and y, {STEP_Z_MM:g} mm in z and "
        f"{STEP_DEG:g} deg, using each primitive's measured travel ('measured along'). "
        f"At most {budget.generations} generations of 3 trials, stopping at f >= {THRESHOLD:g}; "
        "tracker noise 0.5 mm / 0.5 deg. 'true' is the final command's noise-free pose "
        "change.", "",
        "| primitive | goal | true pose change [x, y, z, az, el, roll] | P. err (mm) | "
        "O. err (deg) | measured along | generations | reached |",
        "|---|---|---|---|---|---|---|---|"]
    for name, r in learned.items():
        goal = list(PRIMITIVES[name].pose)
        pe, oe = pose_errors(goal, r["true_perception"])
        lines.append(f"| {name} | {_fmt(goal, 1)} | {_fmt(r['true_perception'][:6])} | "
                     f"{pe:.2f} | {oe:.2f} | {sizes[name]:.2f} | {r['generations']} | "
                     f"{r['reached']} |")
    lines += [
        "", "## The scripted operator", "",
        "After each move the operator sees the tracker's pose of the peg's bottom centre in "
        f"the hole frame [dx, dy, depth, yaw]: the mean of {LOOKS} readings, each with the "
        "tracker's noise (0.5 mm, 0.5 deg per axis); the hole's pose is known. It presses the "
        "primitive that corrects the axis most out of tolerance (0.4 mm in x and y, 2 deg in "
        "yaw), scaled to error/step of a key press (at least 0.25 of it); within tolerance, or "
        f"once the peg is more than {INSIDE_MM:g} mm deep, it presses -z; a -z press that "
        "leaves the peg less than 1 mm deeper counts as blocked: it presses +z and halves its "
        "tolerances. It takes the hand frame for the hole's (the hole is turned only a few "
        "degrees).", "",
        "## Result", "",
        f"**Success rate {summary['successes']}/{summary['starts']} = "
        f"{summary['success_rate']:.0%}** (paper: over {PAPER_SUCCESS:.0%} by inexperienced "
        f"teleoperators). Moves per success: median {summary['moves_median']}, "
        f"range {summary['moves_range']}. Failures: "
        + (", ".join(f"{k}: {v}" for k, v in summary["failures"].items()) or "none") + ".", "",
        "The same starts under the other conditions:", "",
        "| condition | successes | moves per success (median, range) | failures |",
        "|---|---|---|---|",
        *[f"| {name} | {c['successes']}/{c['starts']} | {c['moves_median']}, "
          f"{c['moves_range']} | "
          + (", ".join(f"{k}: {v}" for k, v in c["failures"].items()) or "none") + " |"
          for name, c in summary["conditions"].items()], "",
        "The operator's episodes:", "",
        "| start | hole offset (mm) | hole yaw (deg) | outcome | moves | keys |",
        "|---|---|---|---|---|---|"]
    for k, e in enumerate(episodes):
        keys = " ".join(f"{m.key}({m.scale:.2f})" for m in e.moves)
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
    sizes = measured_sizes(learned)
    runs = run_episodes(commands, sizes, budget.starts, budget.max_moves)
    t2 = time.perf_counter()
    episodes = runs["operator"]
    summary: dict[str, Any] = {
        **outcome_stats(episodes), "paper_success_rate": f">{PAPER_SUCCESS}",
        "conditions": {name: outcome_stats(eps) for name, eps in runs.items()},
        "primitive_errors": {n: pose_errors(PRIMITIVES[n].pose, r["true_perception"])
                             for n, r in learned.items()},
        "learn_s": t1 - t0, "insert_s": t2 - t1, "quick": quick,
    }
    summary["png"] = str(_plot(runs, out_dir / "insertion.png"))
    md = out_dir / "insertion.md"
    md.write_text(_markdown(learned, sizes, episodes, summary, budget))
    summary["md"] = str(md)
    return summary
