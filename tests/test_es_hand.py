"""The Utah/MIT-like hand, its grasp, the virtual-finger table, the es_trial executor, insertion."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from pydantic import ValidationError

from scenes.utah_hand import default_vf_map, joint_names, tip_names, vf_matrix
from schemas.es import EsScene, EsTrialRequest, FixtureSpec, HandSpec, NoiseSpec, ObjectSpec
from schemas.trials import TRIAL_RESULT
from workers.executors import EXECUTORS, StepBudgetExceeded, TrialFailed
from workers.executors.es import EsTrialExecutor, move
from workers.grasp import STATE, grasp
from workers.insertion import run_insertion
from workers.sensing.es_noise import fsr_reading, perceive

QUIET = NoiseSpec(pose_mm=0, pose_deg=0, force_n=0, hysteresis=0)
SHAPES = [
    ObjectSpec(),
    ObjectSpec(shape="cylinder", size_mm=(50, 50, 40), mass_g=60),
    ObjectSpec(shape="hex_prism", size_mm=(50, 50, 40), mass_g=60),
]


@pytest.fixture(scope="module")
def executor() -> EsTrialExecutor:
    return EsTrialExecutor()


def restored(scene: EsScene) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A fresh MjData at the scene's post-grasp state, with contacts computed."""
    g = grasp(scene)
    d = mujoco.MjData(g.es.model)
    mujoco.mj_setState(g.es.model, d, g.state, STATE)
    mujoco.mj_forward(g.es.model, d)
    return g.es.model, d


def object_contact_geoms(m: mujoco.MjModel, d: mujoco.MjData) -> set[str]:
    """Names of the geoms touching the object."""
    obj = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
    names = set()
    for c in d.contact[: d.ncon]:
        g1, g2 = int(c.geom[0]), int(c.geom[1])
        if obj in (g1, g2):
            names.add(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g2 if g1 == obj else g1))
    return names


@pytest.mark.parametrize("obj", SHAPES, ids=lambda o: o.shape)
def test_grasp_is_fingertip_only_and_holds_5_s(obj: ObjectSpec) -> None:
    scene = EsScene(object=obj)
    m, d = restored(scene)
    assert object_contact_geoms(m, d) == set(tip_names())
    g = grasp(scene)
    assert (g.forces > 0.3).all()
    start = d.qpos[g.es.object_qpos:g.es.object_qpos + 3].copy()
    mujoco.mj_step(m, d, round(5.0 / m.opt.timestep))
    drift_mm = np.linalg.norm(d.qpos[g.es.object_qpos:g.es.object_qpos + 3] - start) * 1000
    assert drift_mm < 0.5, "the object must not sag more than 0.5 mm in 5 s under gravity"
    assert object_contact_geoms(m, d) == set(tip_names())


def test_hand_config_puts_the_tips_on_the_object() -> None:
    scene = EsScene()
    m, d = restored(scene)
    g = grasp(scene)
    assert m.nu == 16 and len(g.hand_config) == 16
    np.testing.assert_array_equal(d.qpos[g.es.joint_qpos], g.hand_config)
    tips = d.geom_xpos[g.es.tip_geoms]
    np.testing.assert_allclose(tips[:, 2], g.object_pos[2], atol=0.005)
    half = scene.object.size_mm[1] / 2000 + scene.hand.tip_radius_mm / 1000
    np.testing.assert_allclose(np.abs(tips[:, 1] - g.object_pos[1]), half, atol=0.003)
    q = g.hand_config.reshape(4, 4)
    np.testing.assert_allclose(q[:, 2], q[:, 3], atol=0.05)


def test_default_table_couples_fingers_and_last_two_joints() -> None:
    names = joint_names()
    m = vf_matrix(default_vf_map(), names)
    assert m.shape == (16, 6)
    row = {n: m[i] for i, n in enumerate(names)}
    for j in ("abd", "mcp", "pip", "dip"):
        assert np.array_equal(row[f"index_{j}"], row[f"middle_{j}"])
        assert np.array_equal(row[f"index_{j}"], row[f"ring_{j}"])
        assert not np.array_equal(row[f"index_{j}"], row[f"thumb_{j}"])
    for f in ("thumb", "index", "middle", "ring"):
        assert np.array_equal(row[f"{f}_pip"], row[f"{f}_dip"])
    x = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    dq = (m @ x).reshape(4, 4)
    np.testing.assert_array_equal(dq[0], [0.1, 0.2, 0.3, 0.3])
    np.testing.assert_array_equal(dq[3], [0.4, 0.5, 0.6, 0.6])


def test_table_rows_drive_the_mapping() -> None:
    names = joint_names()
    rows = default_vf_map()
    ring_abd = next(i for i, r in enumerate(rows) if r.joint == "ring_abd")
    rows[ring_abd] = rows[ring_abd].model_copy(update={"gain": -2.0})
    m = vf_matrix(rows, names)
    x = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
    dq = dict(zip(names, m @ x, strict=True))
    assert dq["index_abd"] == pytest.approx(0.1) and dq["ring_abd"] == pytest.approx(-0.2)
    with pytest.raises(ValueError, match="unknown joint"):
        vf_matrix([rows[0].model_copy(update={"joint": "pinky_abd"})], names)


def test_a_changed_table_changes_the_trial(executor: EsTrialExecutor) -> None:
    rows = default_vf_map()
    swapped = [r.model_copy(update={"gain": -r.gain}) if r.joint == "thumb_abd" else r
               for r in rows]
    x = [0.15, 0, 0, 0.15, 0, 0]
    base = executor.run(EsTrialRequest(command=x, noise=QUIET))
    other = executor.run(EsTrialRequest(scene=EsScene(hand=HandSpec(vf_map=swapped)),
                                        command=x, noise=QUIET))
    assert base.true_perception[0] > 5.0
    assert abs(other.true_perception[0]) < base.true_perception[0] / 2


def test_zero_command_perceives_the_grasp(executor: EsTrialExecutor) -> None:
    r = executor.run(EsTrialRequest(noise=QUIET))
    p = np.array(r.true_perception)
    assert len(p) == 10 and not r.dropped
    assert np.abs(p[:6]).max() < 0.05
    np.testing.assert_allclose(p[6:], r.grasp_forces, atol=0.02)
    np.testing.assert_allclose(r.perception, r.true_perception)


@pytest.mark.parametrize(("command", "axis", "sign"), [
    ([0.15, 0, 0, 0.15, 0, 0], 0, 1),    # both virtual fingers abduct: +x
    ([-0.15, 0, 0, -0.15, 0, 0], 0, -1),
    ([0, 0.06, 0, 0, -0.06, 0], 1, 1),   # thumb closes, fingers open: toward the fingers (+y)
    ([0, -0.06, 0, 0, 0.06, 0], 1, -1),
])
def test_commands_move_the_object_their_way(executor: EsTrialExecutor, command: list[float],
                                            axis: int, sign: int) -> None:
    r = executor.run(EsTrialRequest(command=command, noise=QUIET))
    p = np.array(r.true_perception)
    assert not r.dropped
    assert sign * p[axis] > 3.0, p[:3]
    assert abs(p[axis]) > 2 * np.abs(np.delete(p[:3], axis)).max()


def test_same_request_is_bit_identical(executor: EsTrialExecutor) -> None:
    req = EsTrialRequest(command=[0.05, -0.02, 0.03, 0.04, 0.01, -0.02], seed=7)
    a, b = executor.run(req), EsTrialExecutor().run(req)
    assert a.model_dump(exclude={"wall_s"}) == b.model_dump(exclude={"wall_s"})


def test_seeds_change_the_noise_not_the_physics(executor: EsTrialExecutor) -> None:
    cmd = [0.05, 0, 0, 0.05, 0, 0]
    a = executor.run(EsTrialRequest(command=cmd, seed=1))
    b = executor.run(EsTrialRequest(command=cmd, seed=2))
    assert a.true_perception == b.true_perception
    assert a.perception != b.perception


def test_noise_statistics_follow_the_spec() -> None:
    rng = np.random.default_rng(0)
    spec = NoiseSpec(pose_mm=1.0, pose_deg=0.5, force_n=0.1, hysteresis=0.0)
    zero, f = np.zeros(6), np.full(4, 2.0)
    p = np.array([perceive(zero, f, f, spec, rng) for _ in range(2000)])
    np.testing.assert_allclose(p[:, :3].std(axis=0), 1.0, rtol=0.1)
    np.testing.assert_allclose(p[:, 3:6].std(axis=0), 0.5, rtol=0.1)
    np.testing.assert_allclose(p[:, 6:].std(axis=0), 0.1, rtol=0.1)
    np.testing.assert_allclose(p[:, 6:].mean(axis=0), 2.0, atol=0.02)


def test_fsr_lags_on_unloading_only() -> None:
    f = np.array([1.0, 3.0])
    np.testing.assert_allclose(fsr_reading(f, np.array([3.0, 3.0]), 0.1), [1.2, 3.0])
    np.testing.assert_allclose(fsr_reading(f, np.array([0.5, 1.0]), 0.1), f)


def test_hysteresis_shows_in_a_trial_that_unloads_a_finger(executor: EsTrialExecutor) -> None:
    cmd = [0.15, 0, 0, 0.15, 0, 0]
    noise = NoiseSpec(pose_mm=0, pose_deg=0, force_n=0, hysteresis=0.5)
    r = executor.run(EsTrialRequest(command=cmd, noise=noise))
    true_f = np.array(r.true_perception[6:])
    read_f = np.array(r.perception[6:])
    unloaded = true_f < np.array(r.grasp_forces) - 0.1
    assert unloaded.any()
    assert (read_f[unloaded] > true_f[unloaded] + 0.05).all()
    assert (read_f >= true_f - 1e-12).all()


def test_schema_refuses_nan_commands() -> None:
    with pytest.raises(ValidationError):
        EsTrialRequest(command=[math.nan, 0, 0, 0, 0, 0])


def test_step_budget_and_wrong_length(executor: EsTrialExecutor) -> None:
    with pytest.raises(StepBudgetExceeded):
        executor.run(EsTrialRequest(step_budget=10))
    with pytest.raises(TrialFailed, match="expects 6"):
        executor.run(EsTrialRequest(command=[0.0] * 5))


def test_unstable_physics_fails_the_trial() -> None:
    g = grasp(EsScene())
    d = mujoco.MjData(g.es.model)
    mujoco.mj_setState(g.es.model, d, g.state, STATE)
    d.qvel[g.es.object_dof] = math.inf
    with pytest.raises(TrialFailed, match="unstable"):
        move(g.es, d, g.ctrl, 10_000, g.object_pos, g.forces)


def test_a_drop_is_a_result_not_an_error(executor: EsTrialExecutor) -> None:
    r = executor.run(EsTrialRequest(command=[0, -0.4, -0.3, 0, -0.4, -0.3], noise=QUIET))
    assert r.dropped
    assert r.true_perception[2] < -20.0, "the object fell"


def test_registered_executor_runs_its_example() -> None:
    ex = EXECUTORS["es_trial"]()
    result = ex.run(ex.example_request())
    assert TRIAL_RESULT.validate_python(result.model_dump()).kind == "es_trial"
    assert result.sim_steps > 0 and not result.dropped


@pytest.mark.parametrize("obj", SHAPES[1:], ids=lambda o: o.shape)
def test_other_shapes_move_too(executor: EsTrialExecutor, obj: ObjectSpec) -> None:
    r = executor.run(EsTrialRequest(scene=EsScene(object=obj), command=[0.15, 0, 0, 0.15, 0, 0],
                                    noise=QUIET))
    assert not r.dropped and r.true_perception[0] > 5.0


PEG = ObjectSpec(shape="hex_prism", size_mm=(40, 40, 40), mass_g=50, name="peg")
DOWN = [0, 0, -0.08, 0, 0, -0.08]  # both virtual fingers straighten their distal joints: -z


def test_chained_commands_insert_an_aligned_peg() -> None:
    steps = run_insertion(EsScene(object=PEG, fixture=FixtureSpec()), [[0.0] * 6, DOWN, DOWN])
    depth = [s.peg_in_hole[2] for s in steps]
    assert depth[0] == pytest.approx(-4.0, abs=0.3), "starts gap_mm above the hole"
    assert depth[0] < depth[1] < depth[2], "commands chain: each one goes deeper"
    assert [s.inserted for s in steps] == [False, False, True]
    assert not any(s.dropped for s in steps)


@pytest.mark.parametrize("fixture", [FixtureSpec(offset_mm=(0, 3)), FixtureSpec(yaw_deg=10)],
                         ids=["offset_3mm", "yaw_10deg"])
def test_a_misaligned_hole_blocks_the_peg(fixture: FixtureSpec) -> None:
    steps = run_insertion(EsScene(object=PEG, fixture=fixture), [DOWN, DOWN])
    assert not any(s.inserted for s in steps)
    assert max(s.peg_in_hole[2] for s in steps) < 1.0, "the peg rests on the hole's rim"


def test_fixture_needs_a_hex_peg_and_insertion_a_fixture() -> None:
    with pytest.raises(ValidationError, match="hex_prism"):
        EsScene(fixture=FixtureSpec())
    with pytest.raises(ValueError, match="fixture"):
        run_insertion(EsScene(object=PEG), [DOWN])
