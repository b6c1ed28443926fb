"""The arm: UR5e DH kinematics, limits, position servos holding a pose under gravity."""

import numpy as np
import pytest

from sim.arm import JOINT_LIMIT_RAD, JOINT_NAMES, UR5E_MASS_KG, dh_forward


def test_mujoco_fk_matches_dh_product(default_scene, rng):
    scene = default_scene
    scene.reset()
    m, d = scene.model, scene.data
    flange = m.body("flange").id
    base = m.body("arm_base").id
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        scene.set_arm_q(q)
        T_base = np.eye(4)
        T_base[:3, :3] = d.xmat[base].reshape(3, 3)
        T_base[:3, 3] = d.xpos[base]
        T = T_base @ dh_forward(q)
        np.testing.assert_allclose(d.xpos[flange], T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(d.xmat[flange].reshape(3, 3), T[:3, :3], atol=1e-9)


def test_limits_masses_and_camera_axis(default_scene):
    m = default_scene.model
    for name, lim in zip(JOINT_NAMES, JOINT_LIMIT_RAD):
        assert m.jnt_range[m.joint(name).id] == pytest.approx([-lim, lim])
    masses = [m.body_subtreemass[m.body(f"link{k}").id] - m.body_subtreemass[m.body(f"link{k + 1}").id]
              for k in range(1, 6)]
    assert masses == pytest.approx(UR5E_MASS_KG[:5], rel=0.01)
    d = default_scene.data
    default_scene.reset()
    cam_z = -d.cam_xmat[default_scene.cam_id].reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
    tool_z = d.xmat[m.body("flange").id].reshape(3, 3)[:, 2]
    assert np.dot(cam_z, tool_z) == pytest.approx(1.0)


def test_servos_hold_the_survey_pose_against_gravity(default_scene):
    scene = default_scene
    scene.reset()
    q0 = scene.data.qpos[scene.arm_qadr].copy()
    scene.advance(1.0)
    err = np.abs(scene.data.qpos[scene.arm_qadr] - q0)
    assert err.max() < 1e-3


def test_servos_track_a_new_target(default_scene):
    scene = default_scene
    scene.reset()
    q1 = scene.data.qpos[scene.arm_qadr] + np.array([0.2, -0.1, 0.15, 0.2, -0.2, 0.3])
    scene.data.ctrl[scene.arm_actuators] = q1
    scene.advance(2.0)
    assert np.abs(scene.data.qpos[scene.arm_qadr] - q1).max() < 2e-3
