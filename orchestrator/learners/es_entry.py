"""One entry of an ES table (an object, a goal): its optimiser, trials and stopping phases.

An entry learns its command with its own optimiser (section 2.2's modified ES by default) on the
loss ``-f(g, p(x))`` of section 2's metric. When the optimiser reaches the threshold, the entry
(`stop_rule` "confirmed", the default) measures its recommended command `confirmations` more
times with fresh seeds: if every one of those readings meets the threshold, their mean f is the
entry's stored f, else the optimiser is told that mean (`remeasure`) and searches on, so one
lucky noisy reading no longer ends an entry that is not good. Every reading, not their mean, and
each command once: a search hovering at the threshold crosses it again and again, and a mean, or
a retest of the same command, would pass a command there about half the time (BENCHMARKS.md,
"Confirmed ES stops"). On any other stop (and under the paper's "single" rule) the recommended
command is executed once more to measure the entry's final perception without selection bias;
the entry is then emitted as a primitive.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic_core import to_json

from methods.es.optim import restore as restore_optimizer
from methods.es.optim.base import Optimizer, rng_from_state, rng_state
from methods.es.quality import DROP_PENALTY, POSE_DIM, fit_force_weights, quality
from orchestrator.learners.base import Ask, NewPrimitive
from orchestrator.learners.es_condition import basis, probe_commands
from schemas.es import (
    EsGoal,
    EsPrimitiveData,
    EsScene,
    EsTrialRequest,
    EsTrialResult,
    NoiseSpec,
    OptimizerSpec,
    WarmStartRecord,
)
from schemas.recording import RecordRequest, RecordSpec

VERIFY_ATTEMPTS = 3
"""Fresh-seed retries of the final measurement before an entry is emitted without it."""


def _reading(result: EsTrialResult, f: float) -> dict[str, Any]:
    """One measurement of an entry's recommended command, as its checkpoint keeps it."""
    return {"f": f, "perception": list(result.perception),
            "true_perception": list(result.true_perception), "dropped": bool(result.dropped)}



STEP_BUDGET: int = EsTrialRequest.model_fields["step_budget"].default
"""The step budget an ES request carries (the driver caps it by the job's)."""


def _request_json(seed: int, command: list[float], fixed: tuple[str, str, str, str],
                  sampled: bool) -> str:
    """An `EsTrialRequest`'s JSON as `model_dump_json` writes it, from the entry's fixed parts
    (scene, noise, the two records) and the trial's seed and command: a fifth of a dump's
    cost, and a generation asks three. The learner contract checks the two agree."""
    scene, noise, record_sampled, record_ends = fixed
    return (f'{{"seed":{seed},"step_budget":{STEP_BUDGET},"kind":"es_trial","scene":{scene},'
            f'"command":{to_json(command).decode()},"noise":{noise},'
            f'"record":{record_sampled if sampled else record_ends}}}')


class TableEntry:
    """One table cell: an object, a goal, the optimiser learning its command, its trials."""

    def __init__(self, key: str, scene: EsScene, goal: EsGoal, optimizer: Optimizer | None,
                 rng: np.random.Generator, threshold: float, stop_rule: str, confirmations: int,
                 opt_seed: list[int] | None = None) -> None:
        self.key = key
        self.scene = scene
        self._scene_body: str | None = None
        self.goal = goal
        self.opt = optimizer
        """None while the entry waits for its warm start (`begin` gives it one)."""
        self.rng = rng
        self.threshold = threshold
        self.stop_rule = stop_rule
        self.confirmations = confirmations
        self.phase = "search" if optimizer is not None else "wait"
        # wait -> [probe -> probed ->] search [-> confirm -> search ...] -> (confirm | verify)
        # -> done
        self.opt_seed = opt_seed
        """The entropy and spawn key of the optimiser's SeedSequence, for a waiting entry to
        begin with the Generator it would have had cold (a seed entry learns as it would)."""
        self.deps: list[int] = []
        self.warm: dict[str, Any] | None = None
        """Its `WarmStartRecord` as JSON (None with warm starts off)."""
        self.probe_x0: list[float] | None = None
        self.probe_f: float | None = None
        self.probe_attempts = 0
        self.candidates: list[list[float]] = []
        """The commands of the trials in flight."""
        self.points: list[list[float]] = []
        """The optimiser's own points behind `candidates` (u where a basis maps u to x)."""
        self.origin: list[float] | None = None
        """x0 of a preconditioned entry (es_condition): x = origin + basis u."""
        self.basis: list[list[float]] | None = None
        self.probes: list[list[float] | None] = []
        """The perceptions of es_condition's probe trials, by probe (None: failed, dropped)."""
        self.slots: dict[str, int] = {}
        self.losses: list[float | None] = []
        self.goal_vector: list[float] | None = None
        self.hand_config: list[float] | None = None
        self.history: list[float] = []
        self.trials = 0
        self.verify_attempts = 0
        self.readings: list[dict[str, Any] | None] = []
        """The current confirmation's readings (f, perception, true perception, dropped), by
        re-measurement, so their mean does not depend on the order results arrive (None:
        not in yet, or failed and asked again)."""
        self.confirm_asked = 0
        self.confirm_misses = 0
        """Failed trials of the current confirmation (re-asked up to VERIFY_ATTEMPTS)."""
        self.confirm_failures = 0
        """Confirmations with a reading below the threshold (the search went on after each,
        unless the budget was spent)."""
        self.confirm_trials = 0
        self.rejected: dict[str, Any] | None = None
        """The optimiser point a confirmation last rejected and its mean loss."""
        self.final: dict[str, Any] | None = None
        self.emitted = False
        self.failure: str | None = None
        """Why this entry ended without a primitive (its optimiser broke down), if it did."""
        self._logged = 0  # history values already handed to a checkpoint's log

    # asking ------------------------------------------------------------------------------
    def condition(self, x0: list[float]) -> None:
        """Measure a command basis at x0 before the optimiser (in u, from 0) starts."""
        self.origin, self.phase = [float(v) for v in x0], "condition"

    def command(self, point: np.ndarray) -> np.ndarray:
        """The command of an optimiser point: itself, or origin + basis u."""
        if self.origin is None or self.basis is None:
            return np.asarray(point, dtype=float)
        return np.asarray(self.origin) + np.asarray(self.basis) @ np.asarray(point, dtype=float)

    def ask(self, noise: NoiseSpec, record: RecordSpec) -> list[Ask]:
        """This entry's next trials: a generation's candidates, a confirmation's re-measurements
        or the final measurement; the first candidate (the modified ES's re-executed parent) and
        the first re-measurement record full streams for viewers, the others their start and
        end (`record`). They form one group: the entry waits on all of them."""
        if self.phase in ("wait", "probed", "done") or self.slots:
            return []
        if self.phase == "confirm":
            assert self.opt is not None
            missing = [j for j, r in enumerate(self.readings) if r is None]
            points = [self.opt.recommend()] * len(missing)
            names = [f"{self.key}-confirm{self.confirm_asked + k + 1}"
                     for k in range(len(missing))]
            self.confirm_asked += len(missing)
        elif self.phase == "probe":
            assert self.probe_x0 is not None
            points = [np.asarray(self.probe_x0, dtype=float)]
            self.probe_attempts += 1
            names = [f"{self.key}-probe{self.probe_attempts}"]
        elif self.phase == "condition":
            assert self.origin is not None
            points = [np.asarray(x) for x in probe_commands(self.origin)]
            self.probes = [None] * len(points)
            names = [f"{self.key}-cond{k}" for k in range(len(points))]
        elif self.phase == "search":
            assert self.opt is not None
            points = self.opt.ask()
            names = [f"{self.key}-gen{self.opt.generation}-{k}" for k in range(len(points))]
        else:
            assert self.opt is not None
            points = [self.opt.recommend()]
            self.verify_attempts += 1
            names = [f"{self.key}-final{self.verify_attempts}"]
        mapped = self.phase in ("search", "verify", "confirm")
        xs = [self.command(u) if mapped else u for u in points]
        if not all(np.isfinite(x).all() for x in xs):
            raise FloatingPointError("the optimiser asked for a non-finite command")
        self.points = [np.asarray(u, dtype=float).tolist() for u in points]
        self.candidates = [np.asarray(x, dtype=float).tolist() for x in xs]
        self.losses = [None] * len(xs)
        self.slots = ({name: j for name, j in zip(names, missing, strict=True)}
                      if self.phase == "confirm" else {name: k for k, name in enumerate(names)})
        sampled = RecordRequest.model_construct(hz=record.hz, images=False)
        ends = RecordRequest.model_construct(hz=0.0, images=False) if record.every_trial else None
        fixed = (self._scene_json(), noise.model_dump_json(), sampled.model_dump_json(),
                 "null" if ends is None else ends.model_dump_json())
        asks = []
        for k, (name, x) in enumerate(zip(names, self.candidates, strict=True)):
            seed = int(self.rng.integers(0, 2**32))
            request = EsTrialRequest.model_construct(  # its parts are valid models already
                scene=self.scene, command=x, noise=noise, seed=seed,
                record=sampled if k == 0 else ends)
            asks.append(Ask(name, request, group=self.key,  # one batch of an entry at a time
                            body=_request_json(seed, x, fixed, sampled=k == 0)))
        return asks

    def _scene_json(self) -> str:
        """The scene's JSON, made once: every trial of the entry carries it."""
        if self._scene_body is None:
            self._scene_body = self.scene.model_dump_json()
        return self._scene_body

    # telling -----------------------------------------------------------------------------
    def tell(self, key: str, result: EsTrialResult | None, weights: np.ndarray) -> None:
        """Record one outcome of this entry's trial `key` (unknown keys are ignored)."""
        slot = self.slots.pop(key, None)
        if slot is None:
            return
        self.trials += 1
        f = None if result is None else self._quality(result, weights)
        if self.phase == "probe":
            if f is not None or self.probe_attempts >= VERIFY_ATTEMPTS:
                self.probe_f, self.phase = f, "probed"
            return
        if self.phase == "verify":
            self._finish_verify(result, f)
            return
        if self.phase == "confirm":
            self._confirm_reading(slot, result, f)
            return
        if self.phase == "condition":
            self.probes[slot] = (None if result is None or result.dropped
                                 else list(result.perception))
            if not self.slots:
                self._measure_basis(weights)
            return
        assert self.opt is not None
        self.losses[slot] = float("inf") if f is None else -f
        if not self.slots:
            xs = [np.asarray(u) for u in self.points]
            self.opt.tell(xs, [float("inf") if v is None else v for v in self.losses])
            best = self.opt.best_loss
            self.history.append(-best if np.isfinite(best) else -DROP_PENALTY)
            stop = self.opt.stop()
            if "target" in stop and self.stop_rule == "confirmed":
                if not self._rejected_again():
                    self.phase, self.confirm_misses = "confirm", 0
                    self.readings = [None] * self.confirmations
                    return
                stop = self.opt.stop()  # the budget alone, now
            if stop:
                self.phase = "verify"

    def _rejected_again(self) -> bool:
        """A target stop on the very command a confirmation rejected is no stop: the optimiser
        is told the rejected mean again and searches on. Each command is confirmed once, so one
        the modified ES keeps re-executing near the threshold is not re-tested until a lucky
        round passes it."""
        assert self.opt is not None
        if self.rejected is None or self.rejected["point"] != self.opt.recommend().tolist():
            return False
        self.opt.remeasure(self.rejected["loss"])
        return True

    def _measure_basis(self, weights: np.ndarray) -> None:
        """Start the search on the basis the probes measured (none if one of them failed or
        dropped the object: the plain command then, x = origin + u)."""
        ok = all(p is not None for p in self.probes)
        m = basis(self.probes, weights) if ok else np.eye(len(self.origin or []))
        self.basis, self.phase = m.tolist(), "search"

    def _quality(self, result: EsTrialResult, weights: np.ndarray) -> float:
        """f of one result (force goals default to the grasp's forces); drops penalised."""
        if self.goal_vector is None:
            forces = self.goal.forces if self.goal.forces is not None else result.grasp_forces
            self.goal_vector = [*map(float, self.goal.pose), *map(float, forces)]
            self.hand_config = [float(v) for v in result.hand_config]
        goal = np.asarray(self.goal_vector)
        p = np.asarray(result.perception, dtype=float)
        weights = fit_force_weights(weights, goal.size)
        if p.shape != goal.shape or weights.shape != goal.shape:
            raise ValueError(
                f"entry {self.key}: perception has {p.size} values, the goal {goal.size} "
                f"({POSE_DIM} pose + {goal.size - POSE_DIM} forces) and weights "
                f"{weights.size}; give `weights` (and `goal.forces`) one value per element "
                "of the perception")
        return quality(goal, p, weights) - (DROP_PENALTY if result.dropped else 0.0)

    def abandon(self, reason: str) -> None:
        """End this entry alone, with no primitive: the job's other entries go on."""
        self.failure, self.phase, self.slots = reason, "done", {}

    def probe(self, x0: list[float], warm: dict[str, Any]) -> None:
        """Measure the warm start x0 once before the optimiser starts (es_warm's step size)."""
        self.probe_x0, self.warm, self.phase = x0, warm, "probe"

    def begin(self, optimizer: Optimizer, warm: dict[str, Any]) -> None:
        """Start searching with `optimizer`, whose start `warm` (a WarmStartRecord) records."""
        self.opt, self.warm, self.phase = optimizer, warm, "search"

    @property
    def generation(self) -> int:
        """Generations told so far (0 before the optimiser starts)."""
        return 0 if self.opt is None else self.opt.generation

    def _finish_verify(self, result: EsTrialResult | None, f: float | None) -> None:
        """End on the one final measurement (a failed one is retried with a fresh seed)."""
        assert self.opt is not None
        if result is None and self.verify_attempts < VERIFY_ATTEMPTS:
            return  # ask() measures again with a fresh seed
        stop = self.opt.stop()
        reason = "target, one reading" if "target" in stop else ", ".join(stop)
        self._finish([] if result is None or f is None else [_reading(result, f)], reason)

    def _confirm_reading(self, slot: int, result: EsTrialResult | None, f: float | None
                         ) -> None:
        """Keep re-measurement `slot`'s reading; once all are in, stop if every one meets the
        threshold (their mean f is stored), else tell the optimiser that mean and search on (or
        end unreached if the budget is spent). Failed trials are re-asked, VERIFY_ATTEMPTS of
        them at most; past that the readings in decide."""
        assert self.opt is not None
        self.confirm_trials += 1
        if result is None or f is None:
            self.confirm_misses += 1
        else:
            self.readings[slot] = _reading(result, f)
        if self.slots or (None in self.readings and self.confirm_misses < VERIFY_ATTEMPTS):
            return  # ask() measures the missing readings with fresh seeds
        readings = [r for r in self.readings if r is not None]
        if not readings:  # as a final measurement that failed: the optimiser's value
            self._finish([], "target, its confirmation trials failed")
            return
        if all(r["f"] >= self.threshold for r in readings):
            self._finish(readings, "target confirmed")
            return
        self.confirm_failures += 1
        loss = -float(np.mean([r["f"] for r in readings]))
        self.rejected = {"point": self.opt.recommend().tolist(), "loss": loss}
        self.opt.remeasure(loss)
        if stop := self.opt.stop():
            self._finish(readings, "target not confirmed; " + ", ".join(stop))
        else:
            self.phase, self.readings = "search", []

    def _finish(self, readings: list[dict[str, Any]], reason: str) -> None:
        """The entry's final measurement: the mean f, perception and noise-free perception of
        its readings (one final measurement, or a confirmation's); with none (every attempt
        failed) the optimiser's own value and no perception."""
        assert self.opt is not None
        best = self.opt.best_loss
        fallback = -best if np.isfinite(best) else -DROP_PENALTY

        def mean(field: str) -> list[float]:
            return np.mean([r[field] for r in readings], axis=0).tolist() if readings else []

        self.final = {
            "command": self.command(self.opt.recommend()).tolist(),
            "f": float(np.mean([r["f"] for r in readings])) if readings else fallback,
            "f_readings": [r["f"] for r in readings],
            "perception": mean("perception"), "true_perception": mean("true_perception"),
            "dropped": any(r["dropped"] for r in readings),
            "stop": self.opt.stop(), "stop_reason": reason,
        }
        self.phase, self.readings = "done", []

    # reporting ---------------------------------------------------------------------------
    @property
    def reached(self) -> bool:
        """The stored f (the final, unselected measurement, or the confirmed mean) meets the
        threshold. The optimiser stopping at "target" is not enough: its parent's f is the best
        of noisy samples."""
        return self.final is not None and self.final["f"] >= self.threshold

    def primitive(self, table: str) -> NewPrimitive | None:
        """The finished entry as a table primitive (None if no trial ever returned a result, or
        the entry was abandoned)."""
        if self.final is None or self.hand_config is None or self.failure is not None:
            return None
        data = EsPrimitiveData(
            table=table, object=self.scene.object, hand_config=self.hand_config,
            goal=[float(v) for v in self.goal.pose], command=self.final["command"],
            final_perception=self.final["perception"],
            true_perception=self.final["true_perception"], f=self.final["f"],
            generations=self.generation, trials=self.trials, reached=self.reached,
            warm_start=None if self.warm is None else WarmStartRecord.model_validate(self.warm),
            hand=self.scene.hand)
        return NewPrimitive(key=self.key, table=table, quality=self.final["f"], data=data)

    def summary(self, with_history: bool) -> dict[str, Any]:
        """A JSON-able account of the entry for `result()`."""
        out: dict[str, Any] = {
            "key": self.key, "object": self.scene.object.name, "goal": self.goal.name,
            "pose_goal": list(self.goal.pose), "goal_vector": self.goal_vector,
            "generations": self.generation,
            "trials": self.trials, "reached": self.reached, "hand_config": self.hand_config,
            "warm_start": self.warm, "failure": self.failure,
            "condition_trials": 0 if self.origin is None else len(self.probes),
            "stop_rule": self.stop_rule, "confirm_failures": self.confirm_failures,
            "confirm_trials": self.confirm_trials,
            **({} if self.final is None else {k: v for k, v in self.final.items()}),
        }
        if with_history:
            out["history"] = list(self.history)
        return out

    # checkpoints -------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Everything of the entry but its fixed scene and goal, as JSON."""
        return {**self.part(), "log": self.history}

    def log_tail(self, full: bool) -> list[float]:
        """History values not yet handed to a checkpoint (all of them when `full`)."""
        tail = self.history if full else self.history[self._logged:]
        self._logged = len(self.history)
        return list(tail)

    def part(self) -> dict[str, Any]:
        """The entry's state without its history: a checkpoint part of constant size (the
        optimiser's points only where a basis makes them differ from the commands)."""
        part = {
            "opt": None if self.opt is None else self.opt.state(), "rng": rng_state(self.rng),
            "phase": self.phase, "opt_seed": self.opt_seed, "deps": self.deps, "warm": self.warm,
            "probe_x0": self.probe_x0, "probe_f": self.probe_f,
            "probe_attempts": self.probe_attempts,
            "candidates": self.candidates, "slots": self.slots,
            "origin": self.origin, "basis": self.basis, "probes": self.probes,
            "losses": [None if v is None else (v if np.isfinite(v) else "inf")
                       for v in self.losses],
            "goal_vector": self.goal_vector, "hand_config": self.hand_config,
            "trials": self.trials,
            "verify_attempts": self.verify_attempts, "readings": self.readings,
            "confirm_asked": self.confirm_asked, "confirm_misses": self.confirm_misses,
            "confirm_failures": self.confirm_failures, "confirm_trials": self.confirm_trials,
            "rejected": self.rejected, "final": self.final,
            "emitted": self.emitted, "failure": self.failure,
        }
        if self.points != self.candidates:
            part["points"] = self.points
        return part

    @classmethod
    def from_state(cls, key: str, scene: EsScene, goal: EsGoal, spec: OptimizerSpec,
                   state: dict[str, Any]) -> TableEntry:
        """The entry `state()` described, or a checkpoint part with its history as its log
        (a part from before confirmed stops has no confirmation yet)."""
        opt = None if state["opt"] is None else restore_optimizer(state["opt"])
        entry = cls(key, scene, goal, opt, rng_from_state(state["rng"]), spec.threshold,
                    spec.stop_rule, spec.confirmations, state.get("opt_seed"))
        entry.phase = state["phase"]
        entry.deps = list(state.get("deps", []))
        entry.warm = state.get("warm")
        entry.probe_x0 = state.get("probe_x0")
        entry.probe_f = state.get("probe_f")
        entry.probe_attempts = state.get("probe_attempts", 0)
        entry.candidates = state["candidates"]
        entry.points = state.get("points", entry.candidates)
        entry.origin = state.get("origin")
        entry.basis = state.get("basis")
        entry.probes = list(state.get("probes", []))
        entry.slots = dict(state["slots"])
        entry.losses = [None if v is None else float(v) for v in state["losses"]]
        entry.goal_vector = state["goal_vector"]
        entry.hand_config = state["hand_config"]
        entry.history = list(state.get("log", []))
        entry._logged = len(entry.history)
        entry.trials = state["trials"]
        entry.verify_attempts = state["verify_attempts"]
        entry.readings = list(state.get("readings", []))
        entry.confirm_asked = state.get("confirm_asked", 0)
        entry.confirm_misses = state.get("confirm_misses", 0)
        entry.confirm_failures = state.get("confirm_failures", 0)
        entry.confirm_trials = state.get("confirm_trials", 0)
        entry.rejected = state.get("rejected")
        entry.final = state["final"]
        entry.emitted = state["emitted"]
        entry.failure = state.get("failure")
        return entry
