"""The Kulvicius DMP (eqs. 4-8): fit, reproduction, new start/goal/duration, pose helpers, store."""

from __future__ import annotations

import json

import numpy as np
import pytest

from client.demonstrations import load_trajectory, write_mcap
from methods.dmp import KulviciusDmp, dmp_of, goal_pose, orthonormalise_frames, pose_rollout
from methods.dmp.kulvicius import gating, kernels
from methods.errors import LookupFailed
from orchestrator.learners.dmp import DmpReproduceLearner
from schemas.dmp import DmpGrasp, DmpPrimitiveData, DmpReproduceJob, DmpRolloutQuery
from schemas.es import EsPrimitiveData, ObjectSpec
from schemas.store import Primitive, Provenance
from services.store.dmp_rollout import lookup_dmp_rollout
from services.store.lookups import LOOKUPS

TOL_FRACTION = 0.01
"""Reproductions land within 1% of the demonstration's range (stated tolerance)."""


def _demo() -> tuple[np.ndarray, np.ndarray]:
    """A smooth 3-D demonstration: minimum-jerk x, a bump in y, a slow drift in z (m)."""
    t = np.linspace(0.0, 10.0, 301)
    s = np.clip(t / 8.0, 0, 1)
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = np.column_stack([0.02 - 0.0237 * mj, 0.004 * np.sin(np.pi * mj), -0.1 + 0.002 * mj])
    return t, y


@pytest.fixture(scope="module")
def fitted() -> tuple[np.ndarray, np.ndarray, KulviciusDmp]:
    t, y = _demo()
    return t, y, KulviciusDmp.fit(t, y, n_basis=12)


def test_reproduces_its_demonstration(fitted):
    t, y, dmp = fitted
    times, out = dmp.rollout(n_samples=len(t))
    np.testing.assert_allclose(times, t - t[0])
    span = np.ptp(y, axis=0).max()
    assert np.abs(out - y).max() < TOL_FRACTION * span


def test_new_goal_and_start_land_where_asked(fitted):
    _, y, dmp = fitted
    new_goal = y[-1] + np.array([0.0137, -0.002, 0.001])
    _, out = dmp.rollout(goal=new_goal)
    np.testing.assert_allclose(out[-1], new_goal, atol=1e-4)
    new_start = y[0] + np.array([-0.02, 0.0, 0.003])
    _, out = dmp.rollout(y0=new_start, goal=y[0])
    np.testing.assert_allclose(out[0], new_start, atol=1e-12)
    np.testing.assert_allclose(out[-1], y[0], atol=1e-4)


def test_duration_change_keeps_the_shape_in_time(fitted):
    _, y, dmp = fitted
    times, out = dmp.rollout(tau=5.0, n_samples=151)
    assert times[-1] == pytest.approx(5.0)
    span = np.ptp(y, axis=0).max()
    assert np.abs(out - y[::2]).max() < TOL_FRACTION * span


def test_the_gating_really_gates():
    # docs/facts.md: the paper's rate left the gating at exactly 1; ours falls to 1% at the end.
    assert gating(np.array([0.0]))[0] > 0.999
    assert gating(np.array([1.0]))[0] == pytest.approx(0.01, rel=1e-6)
    psi = kernels(np.linspace(0, 1, 5), 5)
    mid = kernels(np.array([0.125]), 5)[0]
    assert mid[0] == pytest.approx(0.56) and mid[1] == pytest.approx(0.56)
    assert np.allclose(np.diag(psi), 1.0)


def test_start_response_reanchors_a_rollout_exactly(fitted):
    _, y, dmp = fitted
    _, base = dmp.rollout()
    shift = np.array([0.004, -0.003, 0.002])
    _, moved = dmp.rollout(y0=y[0] + shift)
    response = dmp.start_response()
    np.testing.assert_allclose(base + response[:, None] * shift, moved, atol=1e-12)
    assert response[0] == 1.0 and abs(response[-1]) < 0.01


def test_orthonormalise_and_goal_pose():
    raw = np.array([[0, 0, 0, 2.0, 0.1, 0, 0.3, 1.5, 0.0]])
    out = orthonormalise_frames(raw)[0]
    x, y = out[3:6], out[6:9]
    assert np.linalg.norm(x) == pytest.approx(1) and np.linalg.norm(y) == pytest.approx(1)
    assert x @ y == pytest.approx(0, abs=1e-12)
    start = np.array([0.01, 0, -0.1, 1, 0, 0, 0, 1, 0])
    goal = goal_pose(start, np.array([0.0, 0.0, 0.01]), np.array([0.0, 0.0, 90.0]))
    np.testing.assert_allclose(goal, [0.01, 0, -0.09, 0, 1, 0, -1, 0, 0], atol=1e-12)


def _primitive(dmp: KulviciusDmp, t: np.ndarray, y: np.ndarray, pid: str = "d1") -> Primitive:
    data = DmpPrimitiveData(n_basis=dmp.n_basis, slopes=dmp.slopes.tolist(),
                            offsets=dmp.offsets.tolist(), y0=dmp.y0.tolist(),
                            goal=dmp.goal.tolist(), tau_s=dmp.tau, demo_times_s=t.tolist(),
                            demo_frames=y.tolist(), grasp=DmpGrasp(), fit_error_mm=0.1)
    return Primitive(id=pid, data=data, provenance=Provenance(
        job_id="j", job_kind="dmp_demonstrate", created_at=0.0))


class _Reader:
    def __init__(self, prims: list[Primitive]) -> None:
        self.prims = {p.id: p for p in prims}

    def get(self, primitive_id: str) -> Primitive | None:
        return self.prims.get(primitive_id)

    def list(self, kind=None, table=None, job_id=None, limit=100_000) -> list[Primitive]:
        return list(self.prims.values())


def _pose_demo() -> tuple[np.ndarray, np.ndarray]:
    t, y = _demo()
    angle = np.linspace(0, 0.5, len(t))
    x_axis = np.column_stack([np.cos(angle), np.sin(angle), 0 * angle])
    y_axis = np.column_stack([-np.sin(angle), np.cos(angle), 0 * angle])
    return t, np.column_stack([y, x_axis, y_axis])


def test_store_rollout_lookup_and_its_failures():
    t, frames = _pose_demo()
    dmp = KulviciusDmp.fit(t, frames, 12)
    es = Primitive(id="es1", provenance=Provenance(job_id="j", job_kind="es", created_at=0),
                   data=EsPrimitiveData(table="t", object=ObjectSpec(), hand_config=[0.0],
                                        goal=[0.0], command=[0.0], final_perception=[0.0],
                                        f=0.0, generations=1, trials=1, reached=True))
    reader = _Reader([_primitive(dmp, t, frames), es])
    goal = frames[-1].copy()
    goal[:3] += [0.01, 0, 0]
    answer = LOOKUPS["dmp_rollout"](DmpRolloutQuery(primitive_id="d1", goal=goal.tolist(),
                                                    duration_s=4.0, n_samples=81), reader)
    out = np.asarray(answer.frames)
    assert answer.times_s[-1] == pytest.approx(4.0) and out.shape == (81, 9)
    np.testing.assert_allclose(out[-1, :3], goal[:3], atol=2e-4)
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:6], axis=1), 1.0)
    np.testing.assert_allclose(np.sum(out[:, 3:6] * out[:, 6:9], axis=1), 0.0, atol=1e-12)
    for query, code in ((DmpRolloutQuery(primitive_id="nope"), "not_found"),
                        (DmpRolloutQuery(primitive_id="es1"), "invalid")):
        with pytest.raises(LookupFailed) as err:
            lookup_dmp_rollout(query, reader)
        assert err.value.error.code == code
    bad = _primitive(KulviciusDmp.fit(t, frames[:, :3], 8), t, frames[:, :3], "d3")
    with pytest.raises(LookupFailed, match="dimensions"):
        lookup_dmp_rollout(DmpRolloutQuery(primitive_id="d3", goal=goal.tolist()),
                           _Reader([bad]))


def test_reproduce_learner_state_round_trips():
    t, frames = _pose_demo()
    prim = _primitive(KulviciusDmp.fit(t, frames, 12), t, frames)
    spec = DmpReproduceJob(dmp_id="d1", repetitions=2, goal_offset_mm=(-10, 0, 0))
    learner = DmpReproduceLearner.create(spec, {"d1": prim})
    first = learner.ask()
    assert [a.key for a in first] == ["rep0-1", "rep1-1"]
    learner.tell("rep0-1", None, "TrialFailed: boom")
    state = json.loads(json.dumps(learner.state()))
    again = DmpReproduceLearner.from_state(spec, state)
    retry = again.ask()
    assert [a.key for a in retry] == ["rep0-2"]
    assert retry[0].request.seed != first[0].request.seed
    goal = np.asarray(retry[0].request.goal)
    np.testing.assert_allclose(goal[:3], frames[0, :3] + [-0.01, 0, 0])
    assert dmp_of(prim.data).tau == pytest.approx(10.0)
    assert pose_rollout(dmp_of(prim.data), frames[0], goal, 10.0, 11)[1].shape == (11, 9)


@pytest.mark.parametrize("suffix", [".mcap", ".csv", ".npy"])
def test_trajectory_files_round_trip(tmp_path, suffix):
    t, frames = _pose_demo()
    path = tmp_path / f"demo{suffix}"
    if suffix == ".mcap":
        write_mcap(path, t, frames)
    elif suffix == ".csv":
        np.savetxt(path, np.column_stack([t + 5.0, frames]), delimiter=",")
    else:
        np.save(path, np.column_stack([t, frames]))
    times, poses = load_trajectory(path)
    np.testing.assert_allclose(times, t, atol=1e-9)
    np.testing.assert_allclose(poses, frames, atol=1e-9)


def test_rotation_vector_rows_are_accepted(tmp_path):
    path = tmp_path / "rv.csv"
    np.savetxt(path, np.array([[0, 0, 0, 0, 0, 0, 0], [1, 0.01, 0, 0, 0, 0, np.pi / 2]]),
               delimiter=",")
    _, poses = load_trajectory(path)
    np.testing.assert_allclose(poses[1], [0.01, 0, 0, 0, 1, 0, -1, 0, 0], atol=1e-12)
