"""dmp_refine: black-box search over a DMP correction on the real spring-grasp hand (issue 12).

A short demonstration is recorded once per module (the real dmp_demo executor); the refinement
runs in-process on the real dmp_exec executor, and once through the bus on a real stack.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from client import Client, DexlabError
from methods.dmp import dmp_of
from methods.dmp.correction import bumps, corrected, correction_size, decode
from methods.dmp.pose import decode_frames
from orchestrator.learners.dmp import DmpDemonstrateLearner, DmpReproduceLearner
from orchestrator.learners.dmp_refine import DmpRefineLearner
from orchestrator.local import run_local
from schemas.dmp import (
    DmpCorrectionSpec,
    DmpDemonstrateJob,
    DmpPrimitiveData,
    DmpRefineJob,
    DmpReproduceJob,
    OperatorMotion,
)
from schemas.errors import ErrorCode
from schemas.jobs import JobState
from schemas.store import Primitive, Provenance
from schemas.trials import TrialRequest, TrialResult
from workers.executors import EXECUTORS

SHORT = OperatorMotion(translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8)


def run_trial(request: TrialRequest) -> TrialResult:
    return EXECUTORS[request.kind]().run(request)


@pytest.fixture(scope="module")
def short_dmp() -> Primitive:
    """The DMP of a short demonstration, as the store would hold it."""
    spec = DmpDemonstrateJob(motion=SHORT)
    (made,) = run_local(DmpDemonstrateLearner.create(spec, {}), run_trial).take_primitives()
    return Primitive(id="short-dmp", table="dmp", quality=made.quality, data=made.data,
                     provenance=Provenance(job_id="local", job_kind=spec.kind,
                                           created_at=time.time()))


def test_the_correction_moves_the_goal_and_bends_the_path_but_not_its_end(
        short_dmp: Primitive) -> None:
    spec = DmpCorrectionSpec(goal_position_mm=2.0, goal_rotation_deg=3.0, kernel_weights=2,
                             weight_mm=1.0)
    assert correction_size(spec) == 12
    dmp = dmp_of(short_dmp.data)
    x = np.zeros(12)
    x[0], x[5] = 1.5, 1.0  # 3 mm along x, 3 deg of yaw
    same, goal = corrected(dmp, dmp.goal, decode(x, spec))
    assert goal[:3] - dmp.goal[:3] == pytest.approx([0.003, 0.0, 0.0], abs=1e-12)
    (r_new,), (r_old,) = decode_frames(goal)[1], decode_frames(dmp.goal)[1]
    turn = Rotation.from_euler("z", 3.0, degrees=True).as_matrix()  # about the hand's z
    np.testing.assert_allclose(r_new @ r_old.T, turn, atol=1e-6)
    np.testing.assert_array_equal(same.offsets, dmp.offsets)
    x[:] = 0.0
    x[9] = 1.0  # the second bump of y (the weights are x, y, z rows of 2): 1 mm
    bent, goal = corrected(dmp, dmp.goal, decode(x, spec))
    np.testing.assert_array_equal(goal, dmp.goal)
    _, path = dmp.rollout(n_samples=201)
    _, moved = bent.rollout(n_samples=201)
    shift = moved[:, 1] - path[:, 1]
    peak = np.linspace(0.0, 1.0, 201)[np.argmax(shift)]
    assert 0.5 < shift.max() * 1000.0 < 0.8 and peak == pytest.approx(0.5, abs=0.1)
    assert abs(shift[-1]) < 0.07e-3  # the bump is over before the goal
    assert np.abs(moved[:, [0, 2]] - path[:, [0, 2]]).max() < 1e-12
    assert bumps(12, 2).max() == pytest.approx(1.0, abs=0.05)


def test_generation_0_is_the_plain_reproduction(short_dmp: Primitive) -> None:
    conditions = {"seed": 7, "repetitions": 2, "start_offset_mm": (1.0, 0.0, 0.0),
                  "goal_rotation_rpy_deg": (0.0, 0.0, 5.0), "duration_s": 1.0}
    refine = DmpRefineLearner.create(DmpRefineJob(dmp_id=short_dmp.id, **conditions),
                                     {short_dmp.id: short_dmp})
    plain = DmpReproduceLearner.create(DmpReproduceJob(dmp_id=short_dmp.id, **conditions),
                                       {short_dmp.id: short_dmp})
    asks = refine.ask()
    assert [a.request for a in asks] == [a.request for a in plain.ask()]
    assert {a.group for a in asks} == {"batch"}  # one group: the learner waits on all of it


def test_a_refinement_lowers_the_cost_on_a_fixed_seed(short_dmp: Primitive) -> None:
    spec = DmpRefineJob(dmp_id=short_dmp.id, seed=0, goal_offset_mm=(-3.0, 0.0, 0.0),
                        repetitions=1, popsize=4, budget=8)
    learner = run_local(DmpRefineLearner.create(spec, {short_dmp.id: short_dmp}), run_trial)
    result = learner.result()
    assert result["failure"] is None and result["search_rollouts"] == 8
    plain, refined = result["plain"]["cost"], result["refined"]["cost"]
    curve = result["cost_curve"]
    assert len(curve) == 3 and curve[0] == pytest.approx(plain)
    assert min(curve[1:]) < plain and refined < plain and result["improved"]
    (made,) = learner.take_primitives()
    assert isinstance(made.data, DmpPrimitiveData) and made.quality == pytest.approx(-refined)
    record = made.data.refinement
    assert record is not None and record.parent_id == short_dmp.id
    assert record.rollout_costs == result["rollout_costs"] and len(record.rollout_costs) == 8
    assert record.refined_cost == pytest.approx(refined)
    # the stored DMP ends at its corrected goal; the errors were measured against the planned
    assert not np.allclose(made.data.goal, record.planned_goal)
    assert learner.take_primitives() == []


def test_a_refinement_spec_names_what_is_wrong() -> None:
    with pytest.raises(ValidationError, match="budget"):
        DmpRefineJob(dmp_id="d", popsize=6, budget=4)
    with pytest.raises(ValidationError, match="nothing to search"):
        DmpCorrectionSpec(goal_position_mm=0, goal_rotation_deg=0, kernel_weights=0)
    with pytest.raises(ValueError, match="dmp_id"):
        DmpRefineLearner.create(DmpRefineJob(dmp_id="d"), {})


def test_dmp_refine_through_the_bus(stack_factory):
    st = stack_factory(workers=2)
    with Client(connect=st.endpoint, prefix=st.prefix, timeout=10) as dx:
        demo = dx.submit(DmpDemonstrateJob(motion=SHORT, table="dmp")).wait(timeout=120)
        assert demo.state == JobState.DONE, demo.error
        (parent,) = dx.store.list(kind="dmp")
        job = dx.submit(DmpRefineJob(dmp_id=parent.id, repetitions=1, popsize=3, budget=3,
                                     goal_offset_mm=(-3.0, 0.0, 0.0)))
        status = job.wait(timeout=120)
        assert status.state == JobState.DONE, status.error
        result = status.result
        assert len(result["cost_curve"]) == 2 and result["search_rollouts"] == 3
        assert result["plain"]["e_p_cm"] is not None and result["refined"]["e_p_cm"] is not None
        (refined,) = [p for p in dx.store.list(kind="dmp") if p.id != parent.id]
        assert refined.table == "dmp" and refined.provenance.job_kind == "dmp_refine"
        assert refined.provenance.settings["dmp_id"] == parent.id
        assert refined.data.refinement.parent_id == parent.id
        assert refined.data.refinement.cost_curve == result["cost_curve"]
        with pytest.raises(DexlabError) as err:
            dx.submit(DmpRefineJob(dmp_id="no-such-dmp"))
        assert err.value.code == ErrorCode.NOT_FOUND and "no-such-dmp" in str(err.value)


def test_a_refined_dmp_is_scored_against_the_task_goal_and_reports_its_aim(
        short_dmp: Primitive) -> None:
    """Reproduced as stored, a refined DMP aims at its corrected goal but its errors are the
    object frame's distance to the task's (the refinement's planned) goal."""
    spec = DmpRefineJob(dmp_id=short_dmp.id, seed=0, goal_offset_mm=(-3.0, 0.0, 0.0),
                        repetitions=1, popsize=4, budget=4)
    (made,) = run_local(DmpRefineLearner.create(spec, {short_dmp.id: short_dmp}),
                        run_trial).take_primitives()
    refined = Primitive(id="refined-dmp", table="dmp", quality=made.quality, data=made.data,
                        provenance=short_dmp.provenance)
    record = made.data.refinement
    again = DmpReproduceJob(dmp_id=refined.id, repetitions=2, seed=1)
    result = run_local(DmpReproduceLearner.create(again, {refined.id: refined}),
                       run_trial).result()
    assert result["goal"] == pytest.approx(list(record.planned_goal))
    assert result["aim"] == pytest.approx(list(made.data.goal))
    assert result["aim"] != pytest.approx(result["goal"])
    task_p = decode_frames(np.asarray(record.planned_goal))[0][0]
    for trial in result["trials"]:
        (p_end,), _ = decode_frames(np.asarray(trial["final_frame"]))
        assert trial["e_p_cm"] == pytest.approx(np.linalg.norm(p_end - task_p) * 100, abs=0.05)
    plain = DmpReproduceLearner.create(DmpReproduceJob(dmp_id=short_dmp.id),
                                       {short_dmp.id: short_dmp})
    assert plain.result()["aim"] is None  # a DMP that was not refined aims at its task's goal
