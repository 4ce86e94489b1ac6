"""DMP results against the task's goal, and the goals, durations and starts a user can say
(issue 25, items 2 and 3), on the real spring-grasp hand (short motions).

Every DMP result reports e_p_cm and e_R (e_r_rad) to its task's `goal`, the goal its DMP aims
at where that is another (`aim`), and the observed start beside the planned one.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from methods.dmp import pose_error
from orchestrator.learners.dmp import DmpDemonstrateLearner, DmpReproduceLearner
from orchestrator.learners.dmp_refine import DmpRefineLearner
from orchestrator.local import run_local
from schemas.codec import WireError, decode
from schemas.dmp import (
    DmpDemonstrateJob,
    DmpPrimitiveData,
    DmpRefineJob,
    DmpReproduceJob,
    OperatorMotion,
    VsfSettings,
)
from schemas.jobs import JOB_SPEC
from schemas.store import Primitive, Provenance
from schemas.trials import TrialRequest, TrialResult
from workers.executors import EXECUTORS

SHORT = OperatorMotion(translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8)
STATIC = VsfSettings()
"""The demonstration's own settings: static 400 N/m springs."""


def run_trial(request: TrialRequest) -> TrialResult:
    return EXECUTORS[request.kind]().run(request)


def stored(data: DmpPrimitiveData, pid: str) -> Primitive:
    return Primitive(id=pid, table="dmp", quality=-data.fit_error_mm, data=data,
                     provenance=Provenance(job_id="local", job_kind="dmp_demonstrate",
                                           created_at=time.time()))


@pytest.fixture(scope="module")
def demonstrated() -> tuple[DmpDemonstrateLearner, Primitive]:
    """A short demonstration's learner (for its result) and its DMP as the store holds it."""
    learner = run_local(DmpDemonstrateLearner.create(DmpDemonstrateJob(motion=SHORT, seed=2),
                                                     {}), run_trial)
    (made,) = learner.take_primitives()
    return learner, stored(made.data, "short-dmp")


@pytest.fixture(scope="module")
def refined(demonstrated: tuple[DmpDemonstrateLearner, Primitive]) -> tuple[dict, Primitive]:
    """A refinement of the short DMP for a goal 3 mm further along -x: its result and DMP."""
    _, dmp = demonstrated
    spec = DmpRefineJob(dmp_id=dmp.id, seed=0, goal_offset_mm=(-8.0, 0.0, 0.0), repetitions=1,
                        popsize=4, budget=4)
    learner = run_local(DmpRefineLearner.create(spec, {dmp.id: dmp}), run_trial)
    (made,) = learner.take_primitives()
    return learner.result(), stored(made.data, "refined-dmp")


def test_a_demonstration_reports_its_error_to_where_the_operator_meant_it_to_end(
        demonstrated: tuple[DmpDemonstrateLearner, Primitive]) -> None:
    learner, dmp = demonstrated
    result = learner.result()
    data = dmp.data
    task = np.asarray(data.y0, dtype=float)
    task[:3] += np.array([-0.005, 0.0, 0.0])  # the operator's 5 mm along -x, no turn
    assert result["goal"] == pytest.approx(task.tolist(), abs=1e-6)
    assert result["aim"] == data.goal and result["start"] == data.y0
    end = np.asarray(data.demo_frames[-1])
    assert result["e_p_cm"] == pytest.approx(np.linalg.norm(end[:3] - task[:3]) * 100, abs=1e-4)
    assert result["e_p_cm"] < 0.2 and result["e_r_rad"] < 0.05
    assert learner.progress().message == (f"task error: e_p {result['e_p_cm']:.3f} cm, "
                                          f"e_R {result['e_r_rad']:.3f} rad")


def test_a_refined_dmps_error_is_the_objects_distance_to_the_task_goal(
        refined: tuple[dict, Primitive]) -> None:
    result, dmp = refined
    record = dmp.data.refinement
    assert result["goal"] == pytest.approx(list(record.planned_goal))
    assert result["aim"] == pytest.approx(dmp.data.goal) and result["aim"] != result["goal"]
    assert result["e_p_cm"] == result["refined"]["e_p_cm"]
    assert result["e_r_rad"] == result["refined"]["e_r_rad"]
    again = run_local(DmpReproduceLearner.create(DmpReproduceJob(dmp_id=dmp.id, repetitions=2,
                                                                 seed=5), {dmp.id: dmp}),
                      run_trial)
    repro = again.result()
    assert repro["goal"] == pytest.approx(list(record.planned_goal))
    assert repro["aim"] == pytest.approx(dmp.data.goal)
    goal_p = np.asarray(record.planned_goal[:3])
    kept = [t for t in repro["trials"] if t["stable"]]
    assert len(kept) == 2
    measured = np.mean([np.linalg.norm(np.asarray(t["final_frame"][:3]) - goal_p) * 100
                        for t in kept])
    assert repro["e_p_cm"] == pytest.approx(measured, abs=0.05)
    turned = np.mean([pose_error(np.asarray(t["final_frame"]), np.asarray(record.planned_goal))[1]
                      for t in kept])
    assert repro["e_r_rad"] == pytest.approx(turned, abs=1e-3)
    assert again.progress().message.startswith(f"task error: e_p {repro['e_p_cm']:.3f} cm")


def test_a_file_of_any_length_is_stored_with_its_own_duration() -> None:
    """The recording spans the operator's motion exactly (the hold after it is not recorded),
    so tau is the file's duration, not one on the 30 Hz grid plus the hold."""
    times = np.linspace(0.0, 0.93, 29)
    poses = np.zeros((len(times), 9))
    poses[:, 2] = 0.004 * np.clip(times / 0.6, 0.0, 1.0) ** 2
    poses[:, 3], poses[:, 7] = 1.0, 1.0
    spec = DmpDemonstrateJob(motion=OperatorMotion(times_s=times.tolist(),
                                                   poses=poses.tolist()))
    learner = run_local(DmpDemonstrateLearner.create(spec, {}), run_trial)
    (made,) = learner.take_primitives()
    assert made.data.tau_s == pytest.approx(0.93, abs=1e-9)
    assert made.data.demo_times_s[0] == 0.0 and made.data.demo_times_s[-1] == 0.93
    assert learner.result()["duration_s"] == made.data.tau_s
    assert made.data.fit_error_mm < 1.0


def test_goal_shift_moves_the_demonstrated_goal_and_duration_scale_the_time(
        demonstrated: tuple[DmpDemonstrateLearner, Primitive]) -> None:
    _, dmp = demonstrated
    spec = DmpReproduceJob(dmp_id=dmp.id, repetitions=1, seed=3, goal_shift_mm=(0.0, 0.0, -2.0),
                           duration_scale=1.5)
    result = run_local(DmpReproduceLearner.create(spec, {dmp.id: dmp}), run_trial).result()
    want = np.asarray(dmp.data.goal)
    want[2] -= 0.002
    assert result["goal"] == pytest.approx(want.tolist(), abs=1e-12)
    assert result["aim"] is None
    assert result["duration_s"] == pytest.approx(1.5 * dmp.data.tau_s)
    assert result["stable"] == 1 and result["e_p_cm"] < 0.5


def test_a_shifted_refined_dmp_keeps_its_correction(refined: tuple[dict, Primitive]) -> None:
    _, dmp = refined
    learner = DmpReproduceLearner.create(
        DmpReproduceJob(dmp_id=dmp.id, goal_shift_mm=(1.0, 2.0, 3.0)), {dmp.id: dmp})
    shift = np.array([0.001, 0.002, 0.003])
    goal, aim = learner.plan["goal"], learner.aim
    assert goal[:3] == pytest.approx(np.asarray(dmp.data.refinement.planned_goal[:3]) + shift)
    assert aim[:3] == pytest.approx(np.asarray(dmp.data.goal[:3]) + shift)
    assert learner.plan["trajectory"][-1][:3] == pytest.approx(aim[:3], abs=2e-4)


def test_absolute_and_relative_goals_or_durations_are_not_both_given(
        demonstrated: tuple[DmpDemonstrateLearner, Primitive]) -> None:
    both = [({"kind": "dmp_reproduce", "goal_offset_mm": [1, 0, 0], "goal_shift_mm": [0, 0, 1]},
             "dmp_reproduce.goal_shift_mm", "give goal_offset_mm"),
            ({"kind": "dmp_refine", "duration_s": 2, "duration_scale": 2},
             "dmp_refine.duration_scale", "give duration_s")]
    for doc, field, message in both:
        with pytest.raises(WireError) as err:
            decode(JOB_SPEC, json.dumps({**doc, "dmp_id": "x"}).encode())
        assert err.value.error.field == field and message in err.value.error.message
    _, dmp = demonstrated
    long = stored(dmp.data.model_copy(update={"tau_s": 7.0}), "long")
    for kind in (DmpReproduceJob, DmpRefineJob):
        learner_cls = DmpReproduceLearner if kind is DmpReproduceJob else DmpRefineLearner
        with pytest.raises(ValueError, match=r"duration_scale: 10 x the demonstration's 7 s "
                                             r"is 70 s, at most 60 s"):
            learner_cls.create(kind(dmp_id="long", duration_scale=10.0), {"long": long})


def test_the_result_reports_where_the_adaptive_grasp_settled_the_start(
        demonstrated: tuple[DmpDemonstrateLearner, Primitive]) -> None:
    """Placed as in the demonstration, the object starts where the demonstration's did with
    its static springs, and some millimetres along +x with the default adaptive ones."""
    _, dmp = demonstrated
    shifts = {}
    for name, settings in (("static", STATIC), ("adaptive", None)):
        extra = {} if settings is None else {"settings": settings}
        spec = DmpReproduceJob(dmp_id=dmp.id, repetitions=1, seed=1, **extra)
        result = run_local(DmpReproduceLearner.create(spec, {dmp.id: dmp}), run_trial).result()
        (trial,) = result["trials"]
        assert result["planned_start"] == pytest.approx(dmp.data.y0, abs=1e-6)
        assert result["start"][:3] == pytest.approx(trial["start_frame"][:3], abs=1e-9)
        shift = np.asarray(result["start_shift_mm"])
        np.testing.assert_allclose(
            shift, (np.asarray(trial["start_frame"][:3]) - dmp.data.y0[:3]) * 1000, atol=1e-6)
        shifts[name] = shift
    assert np.linalg.norm(shifts["static"]) < 1.0  # the contacts' jitter only
    assert shifts["adaptive"][0] > 5.0 and np.abs(shifts["adaptive"][1:]).max() < 1.5
