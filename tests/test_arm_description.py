"""The robot as data (issue 12): the built-in UR5e read back as an ArmDescription, and a 7-DOF arm written
here as MJCF, attached into the CI scene with MjSpec.attach, that the IK, controller and episode drive to
reach and cut."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sim  # noqa: F401
from harvest.cli import main

ARM7 = """<mujoco model="arm7">
  <compiler angle="radian"/>
  <default>
    <joint armature="0.1" damping="2" limited="true"/>
    <geom type="capsule" rgba="0.8 0.5 0.3 1"/>
  </default>
  <worldbody>
    <body name="base">
      <geom name="base_geom" type="cylinder" size="0.07 0.05" pos="0 0 0.05" mass="3"/>
      <body name="l1" pos="0 0 0.1">
        <joint name="j1" axis="0 0 1" range="-3.1 3.1"/>
        <geom name="l1_geom" fromto="0 0 0 0 0 0.1" size="0.05" mass="2"/>
        <body name="l2" pos="0 0 0.1">
          <joint name="j2" axis="0 1 0" range="-2.0 2.0"/>
          <geom name="l2_geom" fromto="0 0 0 0 0 0.22" size="0.045" mass="2"/>
          <body name="l3" pos="0 0 0.22">
            <joint name="j3" axis="0 0 1" range="-3.1 3.1"/>
            <geom name="l3_geom" fromto="0 0 0 0 0 0.22" size="0.04" mass="1.5"/>
            <body name="l4" pos="0 0 0.22">
              <joint name="j4" axis="0 1 0" range="-2.6 2.6"/>
              <geom name="l4_geom" fromto="0 0 0 0 0 0.2" size="0.035" mass="1.2"/>
              <body name="l5" pos="0 0 0.2">
                <joint name="j5" axis="0 0 1" range="-3.1 3.1"/>
                <geom name="l5_geom" fromto="0 0 0 0 0 0.18" size="0.03" mass="0.8"/>
                <body name="l6" pos="0 0 0.18">
                  <joint name="j6" axis="0 1 0" range="-2.0 2.0"/>
                  <geom name="l6_geom" fromto="0 0 0 0 0 0.06" size="0.03" mass="0.5"/>
                  <body name="tool" pos="0 0 0.06">
                    <joint name="j7" axis="0 0 1" range="-3.1 3.1"/>
                    <geom name="tool_body" type="cylinder" size="0.025 0.02" pos="0 0 0.02" mass="0.25"/>
                    <geom name="blade_l" type="box" size="0.004 0.0015 0.05" pos="-0.006 0 0.09" mass="0.03"/>
                    <geom name="blade_r" type="box" size="0.004 0.0015 0.05" pos="0.006 0 0.09" mass="0.03"/>
                    <geom name="cam_case" type="box" size="0.045 0.0125 0.0125" pos="0 -0.065 0.031" mass="0.072"/>
                    <site name="tip" pos="0 0 0.14" size="0.003"/>
                    <site name="cam" pos="0 -0.065 0.045" quat="0 1 0 0" size="0.003"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="their_motor" joint="j1"/>
  </actuator>
</mujoco>
"""


@pytest.fixture(scope="module")
def arm7(tmp_path_factory):
    path = tmp_path_factory.mktemp("arm") / "arm7.xml"
    path.write_text(ARM7)
    return path


def _cfg(path):
    from sim.arm import ArmConfig

    return ArmConfig(mjcf_path=str(path), cutter_site="tip", camera_site="cam", survey_q_rad=(0.0,) * 7)


def test_the_builtin_ur5e_described_as_data():
    from sim.arm import CAMERA_SITE, CUTTER_SITE, JOINT_LIMIT_RAD, JOINT_NAMES, ArmConfig, describe_arm

    d = describe_arm(ArmConfig())
    assert d.joint_names == JOINT_NAMES and (d.cutter_site, d.camera_site) == (CUTTER_SITE, CAMERA_SITE)
    np.testing.assert_allclose(np.array(d.joint_range_rad)[:, 1], JOINT_LIMIT_RAD)
    assert d.chain_bodies == ("arm_base", "link1", "link2", "link3", "link4", "link5", "link6", "flange")
    assert "pedestal_col" not in d.moving_geoms and "arm_base_geom" not in d.moving_geoms
    assert {"cutter_bladel", "cutter_blader", "d435i_case", "link1_housing"} <= set(d.moving_geoms)


def test_a_7dof_mjcf_arm_is_attached_described_and_solved(arm7):
    import dataclasses

    import mujoco

    from sim.arm import describe_arm
    from sim.ik import ArmIK
    from sim.scene import Scene, SceneConfig

    cfg = _cfg(arm7)
    d = describe_arm(cfg)
    assert d.dof == 7 and d.joint_names == tuple(f"arm/j{k}" for k in range(1, 8))
    assert (d.cutter_site, d.camera_site) == ("arm/tip", "arm/cam") and d.chain_bodies[-1] == "arm/tool"
    scene = Scene(dataclasses.replace(SceneConfig.from_toml("assets/scenes/ci.toml"), arm=cfg))
    try:
        m = scene.model
        assert [m.actuator(i).name for i in scene.arm_actuators] == [f"act_arm/j{k}" for k in range(1, 8)]
        assert m.nu == 7  # servos for the arm's joints only, none on the tree's hinges (the UR5e scene has 6)
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "arm/their_motor") == -1  # replaced by servos
        # the IK puts the cutter at a point 0.6 m in front of the base, pointing at the tree
        ik = ArmIK(cfg)
        goal = np.asarray(cfg.base_pos_m) + np.array([-0.6, 0.05, 0.25])
        res = ik.solve(goal, np.array([-1.0, 0.0, 0.0]))
        assert res.converged and res.q.shape == (7,)
        p, axis = ik.site_pose(res.q, "arm/tip")
        assert np.linalg.norm(p - goal) < 2e-3 and axis @ np.array([-1.0, 0.0, 0.0]) > 0.99
        # the same joint angles in the scene put the scene's cutter site where the IK model says
        scene.set_arm_q(res.q)
        np.testing.assert_allclose(scene.data.site_xpos[scene.cutter_site], p, atol=1e-9)
    finally:
        scene.close()


@pytest.mark.slow
def test_a_7dof_arm_reaches_and_cuts_on_the_ci_scene(arm7, tmp_path):
    argv = ["episode", "--config", "assets/scenes/ci.toml", "--detector", "oracle", "--wind-speed", "0",
            "--targets", "2", "--arm", str(arm7), "--cutter-site", "tip", "--camera-site", "cam", "--no-rrd",
            "--out", str(tmp_path / "ep")]
    assert main(argv) == 0
    report = json.loads((tmp_path / "ep" / "report.json").read_text())
    assert report["config"]["scene"]["arm"]["mjcf_path"] == str(arm7)
    cuts = [t for t in report["targets"] if t["cut"]["success"]]
    assert len(cuts) >= 1 and report["metrics"]["harvest_success_rate"] > 0


@pytest.mark.parametrize("extra, needle", [
    (["--arm", "/no/such/arm.xml"], "--arm"),
    (["--cutter-site", "tip"], "needs --arm"),
    (["--arm", "ARM7", "--cutter-site", "nope", "--camera-site", "cam"], "arm.cutter_site"),
])
def test_bad_arm_flags_are_named(arm7, extra, needle, tmp_path, capsys):
    extra = [str(arm7) if x == "ARM7" else x for x in extra]
    code = main(["episode", "--config", "assets/scenes/ci.toml", "--detector", "oracle", "--targets", "1",
                 "--no-rrd", "--out", str(tmp_path / "ep"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and "Traceback" not in err, err
