"""Learners of Solak & Jamone's method: learn a DMP from one demonstration, reproduce it.

Trial seeds come from `SeedSequence([job seed, repetition, attempt])`, so the outcome does not
depend on the order in which workers return results and no generator state needs saving. A
trial that fails (an executor error, not a dropped object) is asked again with the next
attempt's seed, up to MAX_ATTEMPTS times. A demonstration that lost its grasp (the object
dropped or a fingertip let go) fails its job: a DMP of it would teach the drop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from methods.dmp import (
    KulviciusDmp,
    dmp_of,
    goal_pose,
    orthonormalise_frames,
    pose_error,
    pose_rollout,
)
from orchestrator.learners.base import Ask, NewPrimitive, SpecLearner, expect_spec
from schemas.dmp import (
    DmpConditions,
    DmpDemonstrateJob,
    DmpDemoRequest,
    DmpDemoResult,
    DmpExecRequest,
    DmpExecResult,
    DmpPrimitiveData,
    DmpReproduceJob,
)
from schemas.jobs import JobSpec, Progress
from schemas.motion_checks import MAX_DEMO_S
from schemas.store import Primitive
from schemas.trials import TrialResult

MAX_ATTEMPTS = 3

MIN_FIT_SAMPLES = 3
"""The fewest recorded frames a DMP is fitted to (the fit differentiates twice)."""

FIT_CHECK_SAMPLES = 4
"""Rollout samples per recorded interval when a fitted DMP is compared with its demonstration
(read at the demonstration's own times: the recording need not be evenly spaced)."""

TIPS = ("index", "middle", "ring", "thumb")
"""The fingertips in the order the demonstration results list them."""


def trial_seed(job_seed: int, repetition: int, attempt: int) -> int:
    """A 32-bit trial seed, independent of the order of results."""
    return int(np.random.SeedSequence([job_seed, repetition, attempt]).generate_state(1)[0])


def lost_grasp(demo: DmpDemoResult) -> str | None:
    """How a demonstration lost its grasp (the object dropped, or a fingertip lost contact for
    longer than the executor allows), or None when it kept it."""
    if not demo.stable:
        return (f"the demonstration lost its grasp: the object dropped "
                f"{demo.times_s[-1]:.2f} s into the motion")
    if not demo.intact:
        if not demo.lost_contact_s:
            return "the demonstration lost its grasp: a fingertip lost contact"
        lost, tip = max(zip(demo.lost_contact_s, TIPS, strict=False))
        return (f"the demonstration lost its grasp: the {tip} fingertip lost contact for "
                f"{lost:.2f} s")
    return None


def fit_primitive(spec: DmpDemonstrateJob, demo: DmpDemoResult,
                  failure: str | None = None) -> DmpPrimitiveData:
    """Fit one Kulvicius DMP per pose dimension (eqs. 4-8, LWR) to the recorded frames;
    `failure` marks the DMP of a demonstration that lost its grasp (kept on request)."""
    times, frames = np.asarray(demo.times_s), np.asarray(demo.frames)
    dmp = KulviciusDmp.fit(times, frames, n_basis=spec.n_basis)
    t_again, again = dmp.rollout(n_samples=FIT_CHECK_SAMPLES * (len(times) - 1) + 1)
    at_demo = np.column_stack([np.interp(times - times[0], t_again, again[:, j])
                               for j in range(3)])
    err_mm = float(np.linalg.norm(at_demo - frames[:, :3], axis=1).max() * 1000.0)
    return DmpPrimitiveData(n_basis=spec.n_basis, slopes=dmp.slopes.tolist(),
                            offsets=dmp.offsets.tolist(), y0=dmp.y0.tolist(),
                            goal=dmp.goal.tolist(), tau_s=dmp.tau, demo_times_s=demo.times_s,
                            demo_frames=demo.frames, grasp=spec.grasp, fit_error_mm=err_mm,
                            demo_failure=failure)


class DmpDemonstrateLearner(SpecLearner):
    """Asks one dmp_demo trial, fits the DMP and emits it (with its demonstration); a
    demonstration that lost its grasp ends the job failed (`failure`), its DMP stored marked
    failed only with the spec's keep_failed."""

    job = DmpDemonstrateJob

    def __init__(self, spec: DmpDemonstrateJob, state: dict[str, Any] | None = None) -> None:
        self.spec = spec
        st = state or {}
        self.attempts: int = st.get("attempts", 0)
        self.pending: bool = st.get("pending", False)
        self.failure: str | None = st.get("failure")
        self.data: DmpPrimitiveData | None = (DmpPrimitiveData.model_validate(st["data"])
                                              if st.get("data") else None)
        self.emitted: bool = st.get("emitted", False)
        self.demo_stable: bool | None = st.get("demo_stable")
        self.task_goal: list[float] | None = st.get("task_goal")

    def ask(self) -> list[Ask]:
        if self.done or self.pending:
            return []
        self.pending = True
        self.attempts += 1
        spec = self.spec
        request = DmpDemoRequest(seed=trial_seed(spec.seed, 0, self.attempts), grasp=spec.grasp,
                                 settings=spec.settings, motion=spec.motion,
                                 record_hz=spec.record_hz)
        return [Ask(key=f"demo-{self.attempts}", request=request)]

    def tell(self, key: str, result: TrialResult | None, error: str | None = None) -> None:
        if key != f"demo-{self.attempts}" or not self.pending:
            return
        self.pending = False
        if not isinstance(result, DmpDemoResult):
            if self.attempts >= MAX_ATTEMPTS:
                self.failure = f"the demonstration failed {self.attempts} times: {error}"
            return
        lost = lost_grasp(result)
        self.demo_stable = lost is None
        self.task_goal = result.task_goal
        if lost is None:
            self.data = fit_primitive(self.spec, result)
        elif self.spec.keep_failed and len(result.times_s) < MIN_FIT_SAMPLES:
            self.failure = f"{lost}; too few frames to fit a DMP, nothing stored"
        elif self.spec.keep_failed:
            self.failure = f"{lost}; its DMP is stored marked failed (keep_failed)"
            self.data = fit_primitive(self.spec, result, lost)
        else:
            self.failure = f"{lost}; nothing stored (keep_failed would store it marked failed)"

    @property
    def done(self) -> bool:
        return self.data is not None or self.failure is not None

    def progress(self) -> Progress:
        return Progress(done=int(self.done), total=1, unit="demonstrations",
                        best=None if self.data is None else -self.data.fit_error_mm,
                        message=self.failure or (task_text(self._task()) if self.done else ""))

    def _task(self) -> dict[str, Any]:
        """The demonstration's error to its task's goal (where the operator's motion meant
        the virtual frame to end), and the goal its DMP aims at (its last recorded frame)."""
        e_p = e_r = None
        if self.data is not None and self.task_goal is not None and self.demo_stable:
            e_p, e_r = pose_error(np.asarray(self.data.demo_frames[-1]),
                                  np.asarray(self.task_goal))
        return {"e_p_cm": e_p, "e_r_rad": e_r, "goal": self.task_goal,
                "aim": None if self.data is None else self.data.goal,
                "start": None if self.data is None else self.data.y0}

    def take_primitives(self) -> list[NewPrimitive]:
        if self.data is None or self.emitted:
            return []
        self.emitted = True
        return [NewPrimitive(key="dmp", table=self.spec.table,
                             quality=-self.data.fit_error_mm, data=self.data)]

    def result(self) -> dict[str, Any]:
        head = {"demo_kept_grasp": self.demo_stable, "stored": self.data is not None,
                "failure": self.failure, **self._task()}
        if self.data is None:
            return head
        return {**head, "fit_error_mm": self.data.fit_error_mm,
                "samples": len(self.data.demo_times_s), "duration_s": self.data.tau_s}

    def state(self) -> dict[str, Any]:
        return {"attempts": self.attempts, "pending": self.pending, "failure": self.failure,
                "data": None if self.data is None else self.data.model_dump(mode="json"),
                "emitted": self.emitted, "demo_stable": self.demo_stable,
                "task_goal": self.task_goal}


def task_text(task: dict[str, Any]) -> str:
    """A DMP job's task error in a line, as `dexlab jobs` and the dashboard show it."""
    if task["e_p_cm"] is None:
        return "task error: none measured (no run kept the object)"
    return f"task error: e_p {task['e_p_cm']:.3f} cm, e_R {task['e_r_rad']:.3f} rad"


def task_report(rows: list[dict[str, Any]], planned_start: list[float], goal: list[float],
                aim: list[float] | None) -> dict[str, Any]:
    """What every reproduction result reports of its runs (`rows`, each with its e_p_cm,
    e_r_rad, stable and observed start_frame): the mean errors to the task's `goal` over the
    runs that kept the object, the goal the DMP aimed at when it is not the task's (`aim`),
    and the mean observed start (the settled grasp's) beside the planned one."""
    kept = [r for r in rows if r["stable"]]
    report: dict[str, Any] = {
        "e_p_cm": float(np.mean([r["e_p_cm"] for r in kept])) if kept else None,
        "e_r_rad": float(np.mean([r["e_r_rad"] for r in kept])) if kept else None,
        "goal": goal, "aim": aim, "start": None, "planned_start": planned_start,
        "start_shift_mm": None}
    starts = [r["start_frame"] for r in rows if "start_frame" in r]  # older checkpoints' lack it
    if starts:
        start = orthonormalise_frames(np.mean(starts, axis=0))[0]
        shift = (start[:3] - np.asarray(planned_start[:3])) * 1000.0
        report.update(start=start.tolist(), start_shift_mm=shift.tolist())
    return report


def planned_start(spec: DmpConditions, data: DmpPrimitiveData) -> np.ndarray:
    """The reproduction's planned start: the demonstration's moved by start_offset_mm."""
    start = np.asarray(data.y0, dtype=float).copy()
    start[:3] += np.asarray(spec.start_offset_mm) / 1000.0
    return start


def duration_of(spec: DmpConditions, data: DmpPrimitiveData) -> float:
    """The reproduction's duration (s): duration_s, else the demonstration's (tau_s) times
    duration_scale."""
    if spec.duration_s is not None:
        return spec.duration_s
    duration = data.tau_s * (spec.duration_scale or 1.0)
    if duration > MAX_DEMO_S:
        raise ValueError(f"duration_scale: {spec.duration_scale:g} x the demonstration's "
                         f"{data.tau_s:.3g} s is {duration:.3g} s, at most {MAX_DEMO_S:g} s")
    return duration


def goals(spec: DmpConditions, data: DmpPrimitiveData) -> tuple[np.ndarray, np.ndarray]:
    """The goal the reproduced DMP aims at and the task's goal its errors are measured
    against. Both start as the stored ones (a refined DMP aims at its corrected goal, its task
    is the refinement's planned goal); goal_offset_mm sets both positions, goal_shift_mm moves
    both, goal_rotation_rpy_deg sets both rotations."""
    aim = np.asarray(data.goal, dtype=float).copy()
    task = np.asarray(data.goal if data.refinement is None else data.refinement.planned_goal,
                      dtype=float).copy()
    if spec.goal_offset_mm is not None:
        aim[:3] = task[:3] = np.asarray(data.y0[:3]) + np.asarray(spec.goal_offset_mm) / 1000.0
    if spec.goal_shift_mm is not None:
        shift = np.asarray(spec.goal_shift_mm) / 1000.0
        aim[:3] += shift
        task[:3] += shift
    if spec.goal_rotation_rpy_deg is not None:
        turned = goal_pose(planned_start(spec, data), np.zeros(3),
                           np.asarray(spec.goal_rotation_rpy_deg))
        aim[3:] = task[3:] = turned[3:]
    return aim, task


def reproduction_plan(spec: DmpReproduceJob, data: DmpPrimitiveData) -> dict[str, Any]:
    """The reproduced trajectory for the job's start, goal and duration (section III), and
    the goal its errors are measured against: the task's (`goals`)."""
    aim, task = goals(spec, data)
    times, frames, response = pose_rollout(dmp_of(data), planned_start(spec, data), aim,
                                           duration_of(spec, data), spec.n_samples)
    return {"times_s": times.tolist(), "trajectory": frames.tolist(),
            "start_response": response.tolist(), "goal": task.tolist()}


def aim_of(spec: DmpConditions, data: DmpPrimitiveData) -> list[float] | None:
    """The goal the reproduced DMP aims at where it is not the task's (a refined DMP's
    corrected goal); None where it aims at the task's goal."""
    aim, task = goals(spec, data)
    return None if np.allclose(aim, task, rtol=0.0, atol=1e-12) else aim.tolist()


class DmpReproduceLearner(SpecLearner):
    """Asks one dmp_exec trial per repetition of a stored DMP's reproduction; reports them."""

    job = DmpReproduceJob
    needs = "dmp_id"

    def __init__(self, spec: DmpReproduceJob, plan: dict[str, Any],
                 state: dict[str, Any] | None = None, aim: list[float] | None = None) -> None:
        self.spec = spec
        self.plan = plan
        st = state or {}
        self.aim: list[float] | None = st.get("aim", aim)
        self.attempts: list[int] = st.get("attempts", [0] * spec.repetitions)
        self.pending: list[bool] = st.get("pending", [False] * spec.repetitions)
        self.results: list[dict[str, Any] | None] = st.get("results",
                                                           [None] * spec.repetitions)
        self.errors: list[str | None] = st.get("errors", [None] * spec.repetitions)

    def _request(self, rep: int) -> DmpExecRequest:
        spec = self.spec
        placed = tuple(a + b for a, b in zip(spec.grasp.object_offset_mm, spec.start_offset_mm,
                                             strict=True))
        return DmpExecRequest(seed=trial_seed(spec.seed, rep, self.attempts[rep]),
                              grasp=spec.grasp.model_copy(update={"object_offset_mm": placed}),
                              settings=spec.settings, goal_frame=spec.goal_frame, **self.plan)

    def ask(self) -> list[Ask]:
        asks = []
        for rep in range(self.spec.repetitions):
            if self._open(rep) and not self.pending[rep]:
                self.attempts[rep] += 1
                self.pending[rep] = True
                asks.append(Ask(key=f"rep{rep}-{self.attempts[rep]}", request=self._request(rep)))
        return asks

    def _open(self, rep: int) -> bool:
        return self.results[rep] is None and self.errors[rep] is None

    def tell(self, key: str, result: TrialResult | None, error: str | None = None) -> None:
        rep_s, attempt_s = key.removeprefix("rep").split("-")
        rep, attempt = int(rep_s), int(attempt_s)
        if attempt != self.attempts[rep] or not self.pending[rep]:
            return
        self.pending[rep] = False
        if isinstance(result, DmpExecResult):
            self.results[rep] = result.model_dump(mode="json")
        elif self.attempts[rep] >= MAX_ATTEMPTS:
            self.errors[rep] = error or "no result"

    @property
    def done(self) -> bool:
        return not any(self._open(rep) for rep in range(self.spec.repetitions))

    def progress(self) -> Progress:
        finished = sum(not self._open(rep) for rep in range(self.spec.repetitions))
        return Progress(done=finished, total=self.spec.repetitions, unit="repetitions",
                        message=task_text(self._task()) if self.done else "")

    def _task(self) -> dict[str, Any]:
        return task_report([r for r in self.results if r is not None],
                           self.plan["trajectory"][0], self.plan["goal"], self.aim)

    def take_primitives(self) -> list[NewPrimitive]:
        return []

    def result(self) -> dict[str, Any]:
        rows = [r for r in self.results if r is not None]
        return {
            "dmp_id": self.spec.dmp_id, "repetitions": self.spec.repetitions,
            "stable": sum(r["stable"] for r in rows), "intact": sum(r["intact"] for r in rows),
            **self._task(), "duration_s": self.plan["times_s"][-1],
            "failed": sum(e is not None for e in self.errors), "trials": self.results,
        }

    def state(self) -> dict[str, Any]:
        return {"plan": self.plan, "attempts": self.attempts, "pending": self.pending,
                "results": self.results, "errors": self.errors, "aim": self.aim}

    @classmethod
    def create(cls, spec: JobSpec, primitives: dict[str, Primitive]) -> DmpReproduceLearner:
        spec, prim = cls.needed(spec, primitives, DmpPrimitiveData, "DMP primitive")
        return cls(spec, reproduction_plan(spec, prim.data), aim=aim_of(spec, prim.data))

    @classmethod
    def from_state(cls, spec: JobSpec, state: dict[str, Any]) -> DmpReproduceLearner:
        return cls(expect_spec(spec, DmpReproduceJob, cls), state["plan"], state)
