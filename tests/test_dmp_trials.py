"""The Solak & Jamone trial executors and learners on real MuJoCo physics (short motions).

A small end-to-end spec that runs in well under 30 s through `orchestrator.local.run_local`
(or the bus): `DmpDemonstrateJob(motion=OperatorMotion(translation_mm=(-5, 0, 0), move_s=0.5,
duration_s=0.8))`, then `DmpReproduceJob(dmp_id=<its primitive>, repetitions=1,
goal_offset_mm=(-3, 0, 0))`.
"""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.learners.dmp import DmpDemonstrateLearner, DmpReproduceLearner
from orchestrator.local import run_local
from schemas.dmp import (
    DmpDemonstrateJob,
    DmpDemoRequest,
    DmpExecResult,
    DmpReproduceJob,
    OperatorMotion,
)
from schemas.store import Primitive, Provenance
from schemas.trials import TRIAL_REQUEST, TRIAL_RESULT
from workers.executors import EXECUTORS, StepBudgetExceeded

SHORT = OperatorMotion(translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8)


def _run_trial(request):
    return EXECUTORS[request.kind]().run(request)


@pytest.fixture(scope="module")
def demo():
    return EXECUTORS["dmp_demo"]().run(DmpDemoRequest(motion=SHORT, seed=4))


def test_demo_trial_records_the_operator_motion(demo):
    times = np.asarray(demo.times_s)
    frames = np.asarray(demo.frames)
    assert demo.stable and demo.intact
    assert frames.shape == (len(times), 9)
    np.testing.assert_allclose(np.diff(times), 1 / 30, atol=0.003)
    assert times[0] == 0.0 and times[-1] == SHORT.duration_s  # the motion, not the hold
    moved = (frames[-1, :3] - frames[0, :3]) * 1000
    assert moved[0] == pytest.approx(-5.0, abs=1.5)
    assert np.abs(moved[1:]).max() < 1.0
    np.testing.assert_allclose(np.linalg.norm(frames[:, 3:6], axis=1), 1.0, atol=1e-6)
    assert TRIAL_RESULT.validate_json(demo.model_dump_json()) == demo
    assert len(demo.model_dump_json()) < 1 << 20


def test_exec_trial_of_a_short_translation_keeps_the_object_and_is_deterministic():
    ex = EXECUTORS["dmp_exec"]()
    request = TRIAL_REQUEST.validate_json(ex.example_request().model_dump_json())
    first = ex.run(request)
    again = ex.run(request)
    assert isinstance(first, DmpExecResult)
    assert first.stable and first.intact
    assert first.e_p_cm < 0.3 and first.e_r_rad < 0.1
    assert abs(first.object_displacement_mm[0] + 5.0) < 1.5
    assert first.model_dump(exclude={"wall_s"}) == again.model_dump(exclude={"wall_s"})
    other = ex.run(request.model_copy(update={"seed": 9}))
    assert other.start_frame != first.start_frame  # the seed moves the contacts


def test_step_budget_is_enforced():
    ex = EXECUTORS["dmp_exec"]()
    with pytest.raises(StepBudgetExceeded):
        ex.run(ex.example_request().model_copy(update={"step_budget": 100}))


def test_learners_demonstrate_then_reproduce_locally():
    spec = DmpDemonstrateJob(motion=SHORT, seed=1)
    learner = run_local(DmpDemonstrateLearner.create(spec, {}), _run_trial)
    (made,) = learner.take_primitives()
    assert learner.take_primitives() == []
    assert made.data.kind == "dmp" and made.data.fit_error_mm < 1.0
    prim = Primitive(id="demo", data=made.data, provenance=Provenance(
        job_id="j1", job_kind=spec.kind, created_at=0.0))
    repro = DmpReproduceJob(dmp_id="demo", repetitions=1, goal_offset_mm=(-3.0, 0.0, 0.0))
    assert DmpReproduceLearner.required_primitives(repro) == ["demo"]
    result = run_local(DmpReproduceLearner.create(repro, {"demo": prim}), _run_trial).result()
    assert result["stable"] == 1 and result["intact"] == 1
    assert result["e_p_cm"] < 0.5  # the paper: 0.36-0.59 cm
    goal = np.asarray(result["goal"])
    np.testing.assert_allclose(goal[:3], np.asarray(made.data.y0[:3]) + np.array([-0.003, 0, 0]))


def test_a_given_trajectory_moves_the_grasp_as_it_moves_from_its_first_pose(demo):
    # A user's file in its own frame: rotated 90 deg about z, moving 5 mm along its own -y,
    # which is the hand's -x: the grasp must move like the scripted -5 mm x demonstration.
    times = np.linspace(0.0, 0.8, 41)
    s = np.clip(times / 0.5, 0, 1)
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    poses = np.zeros((len(times), 9))
    poses[:, 0] = 0.3 - 0.005 * blend
    poses[:, 3:6] = [0.0, 1.0, 0.0]
    poses[:, 6:9] = [-1.0, 0.0, 0.0]
    given = OperatorMotion(times_s=times.tolist(), poses=poses.tolist())
    result = EXECUTORS["dmp_demo"]().run(DmpDemoRequest(motion=given, seed=4))
    frames, scripted = np.asarray(result.frames), np.asarray(demo.frames)
    np.testing.assert_allclose(frames[-1, :3] - frames[0, :3],
                               scripted[-1, :3] - scripted[0, :3], atol=5e-4)
    np.testing.assert_allclose(frames[-1, 3:], scripted[-1, 3:], atol=0.02)
