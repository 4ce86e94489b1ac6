"""The scenes are composed of parts: each compiled model carries its solver part's settings, the
DMP hand its hand and object parts, and the push world its mat, finger, prism and camera."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from dexlab.reproduce.solak import SMALL
from scenes import allegro_hand, es_scene, push_world
from scenes.camera import LOOK_ALONG_Y
from scenes.solver import SolverSettings, grasp_solver
from schemas.es import EsScene
from schemas.novelty import SHAPES, PushWorld

WORLD = PushWorld(image_width=1280, image_height=960, fovy_deg=50.0, base_x_mm=10.0,
                  timestep_s=0.001)


def assert_solver(model: mujoco.MjModel, settings: SolverSettings) -> None:
    """The compiled model's options are the settings' values."""
    opt = model.opt
    assert opt.timestep == settings.timestep_s
    assert opt.integrator == settings.integrator
    assert opt.cone == settings.cone
    assert opt.impratio == settings.impratio
    assert opt.noslip_iterations == settings.noslip_iterations
    assert opt.iterations == settings.iterations


def test_solver_defaults_are_mujocos_but_the_integrator() -> None:
    bare = mujoco.MjSpec().compile().opt
    spec = mujoco.MjSpec()
    SolverSettings(timestep_s=bare.timestep).apply(spec)
    opt = spec.compile().opt
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST != bare.integrator
    for field in ("timestep", "cone", "impratio", "noslip_iterations", "iterations"):
        assert getattr(opt, field) == getattr(bare, field), field


def test_grasp_scenes_take_the_grasp_solver() -> None:
    es = es_scene.build_spec(EsScene(timestep_s=0.004)).compile()
    assert_solver(es, grasp_solver(0.004))
    hand = allegro_hand.build_hand(SMALL, timestep_s=0.001).model
    assert_solver(hand, grasp_solver(0.001))
    assert hand.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert hand.opt.impratio == 10.0 and hand.opt.noslip_iterations == 10


def test_push_world_keeps_mujocos_contact_solver() -> None:
    model = push_world.build_spec(WORLD, None).compile()
    assert_solver(model, SolverSettings(timestep_s=0.001))
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and model.opt.noslip_iterations == 0


def test_dmp_hand_part_is_four_fingers_of_four_torque_joints() -> None:
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    allegro_hand.add_hand(spec)
    model = spec.compile()
    assert model.njnt == 16 and model.nu == 16
    assert (model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE).all()
    for f in allegro_hand.FINGERS:
        for j in allegro_hand.JOINTS:
            act = model.actuator(f"{f}_{j}_motor")
            assert model.actuator_trnid[act.id, 0] == model.joint(f"{f}_{j}").id
            limit = 1.2 if f == "thumb" else 0.7
            np.testing.assert_array_equal(act.ctrlrange, [-limit, limit])
            assert act.biasprm[:3].tolist() == [0.0, 0.0, 0.0]
        assert model.site(f"{f}_tip").id >= 0
    lo, hi = model.jnt_range[model.joint("index_mcp").id]
    assert (lo, hi) == allegro_hand.JOINT_RANGES["mcp"]


def test_dmp_scene_adds_the_free_object_to_the_hand() -> None:
    hand = allegro_hand.build_hand(SMALL)
    m = hand.model
    free = m.joint("object_free")
    assert free.type == mujoco.mjtJoint.mjJNT_FREE and hand.nj == 16 and m.nu == 16
    body = m.body(hand.object_body)
    np.testing.assert_allclose(body.pos, allegro_hand.OBJECT_CENTRE_M)
    assert body.mass[0] == pytest.approx(SMALL.mass_g / 1000.0)
    np.testing.assert_allclose(m.geom("object").size, np.array(SMALL.size_mm) / 2000.0)
    assert hand.torque_limits.tolist() == [0.7] * 12 + [1.2] * 4


def test_push_world_camera_part_looks_along_y_from_its_pose() -> None:
    model = push_world.build_spec(WORLD, None).compile()
    cam = model.camera(push_world.CAMERA)
    assert cam.fovy[0] == WORLD.fovy_deg
    np.testing.assert_allclose(cam.pos, np.array(push_world.camera_position_mm(WORLD)) / 1000)
    np.testing.assert_allclose(cam.quat, LOOK_ALONG_Y)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    view = -data.cam_xmat[cam.id].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(view, [0.0, 1.0, 0.0], atol=1e-12)
    assert push_world.CameraModel.of(WORLD).position_mm == push_world.camera_position_mm(WORLD)
    assert (model.vis.global_.offwidth, model.vis.global_.offheight) == (1280, 960)
    small = push_world.build_spec(PushWorld(image_width=320, image_height=240), None).compile()
    assert (small.vis.global_.offwidth, small.vis.global_.offheight) == (640, 480)


def test_push_world_mat_and_finger_parts() -> None:
    model = push_world.build_spec(WORLD, None).compile()
    mat = model.geom("mat")
    assert mat.pos[2] + mat.size[2] == pytest.approx(0.0)
    assert model.njnt == 3 and model.nu == 3 and model.nmesh == 0
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, push_world.OBJECT_BODY) == -1
    for name in push_world.FINGER_JOINTS:
        assert model.joint(name).type == mujoco.mjtJoint.mjJNT_HINGE
        act = model.actuator(name)
        assert act.gainprm[0] == 2.0 and act.biasprm[1] == -2.0
    for led in (push_world.TIP_LED, push_world.DISTAL_LED):
        geom = model.geom(led)
        assert geom.contype[0] == 0 and geom.conaffinity[0] == 0
        assert model.mat_emission[geom.matid[0]] == 1.0
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    mujoco.mj_forward(model, data)
    tip = data.geom_xpos[model.geom("tip").id]
    assert tip[2] - WORLD.tip_radius_mm / 1000 == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_push_world_prism_part_only_with_a_shape(name: str) -> None:
    shape = SHAPES[name]
    model = push_world.build_spec(WORLD, shape).compile()
    body = model.body(push_world.OBJECT_BODY)
    assert [model.joint(j).id for j in ("obj_x", "obj_z", "obj_theta")] == [3, 4, 5]
    assert body.mass[0] == pytest.approx(push_world.shape_mass_g(shape) / 1000.0)
    assert model.geom(push_world.OBJECT_GEOM).type == mujoco.mjtGeom.mjGEOM_MESH
    assert model.nmesh == 1 and model.njnt == 6
    assert math.isclose(model.geom_friction[model.geom("object").id][0], WORLD.friction_object)
