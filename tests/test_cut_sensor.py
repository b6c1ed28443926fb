"""The cut sensor (docs/harvest.md "Sensed cut"): rangefinder beams across the blade mouth of the built-in
cutter read a stem capsule placed in and out of the mouth at the ranges worked out by hand, the trigger sees
the stem only inside the blade window, the outer beams steer towards a stem beside the blades, an MJCF arm
describes its beam sites (or has none), a removed shoot no longer breaks a beam, and bad settings are named
errors."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

import sim  # noqa: F401
from harvest.controller import CutSensor
from perception.errors import ConfigError
from sim.arm import CUT_BEAM_DEPTH_M, CUT_BEAM_X_M, ArmConfig, add_arm, describe_arm

STEM_R = 0.0015  # the shoots' stem radius (TreeConfig.shoot_stem_radius_m)


def _arm_with_stem():
    """The built-in arm at its survey pose and a 3 mm stem capsule on a mocap body (moved by the test)."""
    cfg = ArmConfig()
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_arm(spec, cfg, 43.0)
    stem = spec.worldbody.add_body(name="stem", mocap=True, pos=[0, 0, -5])
    stem.add_geom(name="stem_geom", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[STEM_R, 0.02, 0], contype=0,
                  conaffinity=0)
    leaf = spec.worldbody.add_body(name="leaf", mocap=True, pos=[0, 0, -6])  # 24 x 60 x 0.6 mm, like a tea leaf
    leaf.add_geom(name="leaf_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.012, 0.03, 0.0003], contype=0,
                  conaffinity=0)
    m = spec.compile()
    d = mujoco.MjData(m)
    arm = describe_arm(cfg)
    for name, q in zip(arm.joint_names, cfg.survey_q_rad):
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = q
    mujoco.mj_forward(m, d)
    cut = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, arm.cutter_site)
    tool = d.site_xmat[cut].reshape(3, 3)  # columns: x across the mouth, y along the stem, z the approach
    adr = [m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, b)] for b in arm.beam_sites]

    def read(dx: float, dz: float, leaf: tuple[float, float] | None = None) -> np.ndarray:
        """Beam readings with the stem's axis along tool y, dx across and dz beyond the blade tips (and a leaf
        face-on to the beams, its centre at leaf = (across, beyond))."""
        d.mocap_pos[0] = d.site_xpos[cut] + dx * tool[:, 0] + dz * tool[:, 2]
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.column_stack([tool[:, 0], -tool[:, 2], tool[:, 1]]).ravel())  # capsule z = tool y
        d.mocap_quat[0] = q
        d.mocap_pos[1] = [0, 0, -6] if leaf is None else d.site_xpos[cut] + leaf[0] * tool[:, 0] + leaf[1] * tool[:, 2]
        mujoco.mju_mat2Quat(q, tool.ravel())  # the leaf's thin side along the beams
        d.mocap_quat[1] = q
        mujoco.mj_forward(m, d)
        return d.sensordata[adr].copy()

    return arm, read


def _expected(dx: float, dz: float) -> np.ndarray:
    """By hand: beam i starts CUT_BEAM_DEPTH_M behind the tips at x_i and runs along the approach; across the
    stem (a circle of radius r about (dx, depth + dz)) it meets the near surface at depth + dz - sqrt(r^2 - (dx -
    x_i)^2) when |dx - x_i| < r, else nothing (-1: there is nothing else in front of the cutter)."""
    out = []
    for x in CUT_BEAM_X_M:
        off = dx - x
        out.append(CUT_BEAM_DEPTH_M + dz - math.sqrt(STEM_R ** 2 - off ** 2) if abs(off) < STEM_R else -1.0)
    return np.array(out)


WINDOW = (-0.0045, 0.0015)  # EpisodeConfig.cut_sensor_window_m: the stem's near surface 4.5 mm in to 1.5 mm out


def _sensor(arm) -> CutSensor:
    return CutSensor(arm.beam_tip_range_m, arm.beam_across_m, WINDOW, 0.0075, 0.002, 0.025, 0.4, (-0.015, 0.02), 0.3,
                     0.02, 0.003)


def test_builtin_cutter_describes_its_beams():
    arm = describe_arm(ArmConfig())
    assert arm.beam_sites == tuple(f"cut_beam{k}" for k in range(len(CUT_BEAM_X_M)))
    np.testing.assert_allclose(arm.beam_tip_range_m, CUT_BEAM_DEPTH_M, atol=1e-12)
    np.testing.assert_allclose(arm.beam_across_m, CUT_BEAM_X_M, atol=1e-12)
    assert describe_arm(ArmConfig(cut_beam_x_m=())).beam_sites == ()  # no beams: no sensor


@pytest.mark.parametrize("dx, dz, in_mouth", [
    (0.0, 0.0, True),        # the stem's axis at the blade tips, on the middle beam
    (0.004, -0.002, True),   # 4 mm across (on the 3 mm beam), 2 mm inside the mouth
    (-0.006, 0.0025, True),  # on the outer beam, 2.5 mm beyond the tips (its surface 1 mm beyond)
    (0.0, 0.010, False),     # 1 cm in front of the tips: the beam is broken, but outside the window
    (0.0, -0.012, False),    # 1.2 cm deep in the mouth: outside the window
    (0.010, 0.0, False),     # 1 cm to the side: only the 9 mm beam sees it, which steers but does not trigger
    (0.0145, 0.0, False),    # 14.5 mm to the side: between no beams (the outermost is at 12 mm, r = 1.5 mm)
])
def test_a_stem_in_and_out_of_the_mouth(dx, dz, in_mouth):
    arm, read = _arm_with_stem()
    r = read(dx, dz)
    np.testing.assert_allclose(r, _expected(dx, dz), atol=1e-6)
    assert _sensor(arm).stem_in_mouth(r) is in_mouth


@pytest.mark.parametrize("dz, past", [
    (0.001, False),    # the axis 1 mm beyond the tips: the near surface 0.5 mm inside, outside the window's inner half
    (-0.001, True),    # the axis 1 mm inside: the surface 2.5 mm inside, past the window's middle (1.5 mm inside)
    (-0.0025, True),   # the surface 4 mm inside: still in the window (4.5 mm)
])
def test_past_the_middle_is_the_window_s_inner_half(dz, past):
    arm, read = _arm_with_stem()
    r = read(0.0, dz)
    assert _sensor(arm).stem_in_mouth(r)  # the whole window: in the mouth either way
    assert _sensor(arm).stem_in_mouth(r, past_middle=True) is past


def test_nothing_in_front_reads_minus_one_and_is_no_stem():
    arm, read = _arm_with_stem()
    r = read(0.5, 0.0)  # the stem half a metre to the side
    np.testing.assert_array_equal(r, -1.0)
    assert not _sensor(arm).stem_in_mouth(r)
    assert _sensor(arm).steer(r) is None


@pytest.mark.parametrize("dx, dz, across", [
    (0.010, 0.0, 0.009),   # beside the blades: the 9 mm beam meets it 1.12 mm before the axis
    (0.0, 0.010, 0.0),     # 1 cm before the tips, on the middle beam
    (-0.003, 0.018, -0.003),
])
def test_the_beams_steer_towards_a_stem_beside_or_before_the_blades(dx, dz, across):
    arm, read = _arm_with_stem()
    to = _sensor(arm).steer(read(dx, dz))
    # along: the near surface's distance from the tips, less the window's middle (-1.5 mm), so that the move puts
    # the stem's axis at the tips: dz - sqrt(r^2 - (dx - across)^2) + 1.5 mm
    along = dz - math.sqrt(STEM_R ** 2 - (dx - across) ** 2) - 0.5 * sum(WINDOW)
    assert to == pytest.approx((across, along), abs=1e-6)
    assert _sensor(arm).steer(read(0.0, 0.03)) is None  # 3 cm before the tips: beyond the steering band


BEAM_ARM = """<mujoco model="beamarm">
  <compiler angle="radian"/>
  <worldbody>
    <body name="base">
      <geom name="base_geom" type="cylinder" size="0.05 0.05" pos="0 0 0.05" mass="3"/>
      <body name="tool" pos="0 0 0.1">
        <joint name="j1" axis="0 0 1" range="-3 3"/>
        <geom name="blade_l" type="box" size="0.004 0.0015 0.05" pos="-0.006 0 0.09" mass="0.03"/>
        <geom name="blade_r" type="box" size="0.004 0.0015 0.05" pos="0.006 0 0.09" mass="0.03"/>
        <site name="tip" pos="0 0 0.14"/>
        <site name="cam" pos="0 -0.065 0.045" quat="0 1 0 0"/>
        <site name="cut_beam_a" pos="0 0 0.12"/>
        <site name="cut_beam_b" pos="0.003 0 0.1"/>
        {extra}
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _mjcf(tmp_path, extra=""):
    path = tmp_path / "beamarm.xml"
    path.write_text(BEAM_ARM.replace("{extra}", extra))
    return ArmConfig(mjcf_path=str(path), cutter_site="tip", camera_site="cam", survey_q_rad=(0.0,))


def test_an_mjcf_arm_names_its_beam_sites(tmp_path):
    arm = describe_arm(_mjcf(tmp_path))
    assert arm.beam_sites == ("arm/cut_beam_a", "arm/cut_beam_b")
    np.testing.assert_allclose(arm.beam_tip_range_m, [0.02, 0.04], atol=1e-12)  # 0.14 - 0.12, 0.14 - 0.10
    # another prefix: the arm has no beams, so no sensor (the servo then times the cut without one)
    assert describe_arm(dataclasses.replace(_mjcf(tmp_path), cut_beam_prefix="beam_")).beam_sites == ()


@pytest.mark.parametrize("extra, why", [
    ('<site name="cut_beam_back" pos="0 0 0.12" quat="0 1 0 0"/>', "looks towards the blade tips"),  # faces away
    ('<site name="cut_beam_side" pos="0.05 0 0.1"/>', "passes within 2 cm"),  # 5 cm beside the tips
])
def test_a_beam_that_misses_the_blade_tips_is_named(tmp_path, extra, why):
    with pytest.raises(ConfigError, match="arm.cut_beam_prefix") as err:
        describe_arm(_mjcf(tmp_path, extra))
    assert why in str(err.value)


def test_a_beam_on_another_body_that_meets_the_arm_is_named(tmp_path):
    extra = '<body name="holder" pos="0 0 0.02"><site name="cut_beam_c" pos="0.006 0 0"/></body>'
    with pytest.raises(ConfigError, match="blade_r"):  # its ray runs through the right blade, another body's geom
        describe_arm(_mjcf(tmp_path, extra))


def test_a_removed_shoot_no_longer_meets_a_ray():
    from sim.scene import Scene, SceneConfig

    scene = Scene(SceneConfig.from_toml("assets/scenes/ci.toml"))
    try:
        m, d = scene.model, scene.data
        g = int(np.flatnonzero((scene.geom_shoot == 0) & (m.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE))[0])
        centre = d.geom_xpos[g].copy()
        side = np.cross(d.geom_xmat[g].reshape(3, 3)[:, 2], [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        start = centre - 0.004 * side  # 4 mm beside the stem's axis, looking at it

        def hit() -> int:
            geom = np.array([-1], dtype=np.int32)
            mujoco.mj_ray(m, d, start, side, None, 1, -1, geom)
            return int(geom[0])

        assert hit() == g
        scene.remove_shoot(0)
        assert hit() != g
        scene.reset()
        assert hit() == g
    finally:
        scene.close()


@pytest.mark.parametrize("field, value", [
    ("cut_sensor_latency_s", -0.001), ("blade_close_s", -0.01), ("cut_sensor_wait_s", float("nan")),
    ("cut_sensor_window_m", (0.002, -0.002)), ("cut_sensor", 1), ("cut_sensor_steer_gain", 1.5),
    ("cut_sensor_trigger_m", 0.0), ("cut_sensor_steer_max_m", -0.01), ("cut_sensor_armed_m", -0.01),
])
def test_bad_cut_sensor_settings_are_named(field, value):
    from harvest.episode import EpisodeConfig

    with pytest.raises(ConfigError, match=field):
        EpisodeConfig(**{field: value})


@pytest.mark.parametrize("field, value", [("cut_beam_depth_m", 0.0), ("cut_beam_x_m", (0.0, 0.2))])
def test_bad_beam_geometry_is_named(field, value):
    with pytest.raises(ConfigError, match=field):
        ArmConfig(**{field: value})


def test_a_leaf_face_on_in_the_mouth_is_not_a_stem():
    arm, read = _arm_with_stem()
    r = read(0.5, 0.0, leaf=(0.0, 0.0))  # the stem away, a leaf face-on at the tips
    # every beam within the leaf's 12 mm half-width meets its near face, 0.3 mm before the tips
    np.testing.assert_allclose(r, CUT_BEAM_DEPTH_M - 0.0003, atol=1e-6)
    assert not _sensor(arm).stem_in_mouth(r) and _sensor(arm).steer(r) is None
    # its edge over the outer beams only (centre 2 cm across): the 9 and 12 mm beams see one 3 mm wide object,
    # which could be a stem, so it steers but does not trigger; the stem at the tips still triggers beside it
    r = read(0.0, 0.0, leaf=(0.020, 0.0))
    edge = np.where(np.arange(9) == 4, -1.0, r)  # the middle beam's reading taken out: the leaf's edge alone
    assert np.count_nonzero(r >= 0) == 3 and not _sensor(arm).stem_in_mouth(edge)
    assert _sensor(arm).steer(edge) == pytest.approx((0.009, -0.0003 + 0.0015), abs=1e-6)
    assert _sensor(arm).stem_in_mouth(r)


@pytest.mark.slow
def test_armed_beams_cut_a_stem_met_on_the_approach_path_not_only_in_the_wait():
    """Session 24: the servo's goal 12 mm beyond a still stem (CI scene, calm air), so the stem meets the blade
    window before the approach path ends. With the beams read from the wait only (cut_sensor_armed_m = 0) the
    cutter runs on past the stem and the steering brings it back, the cut coming after the path's duration;
    armed within 2 cm of the goal, the beams close the blades on the path, at the window (the stem's axis within
    a few mm of the blade tips)."""
    from harvest.episode import Episode, EpisodeConfig
    from perception.keypoints import LEAF3_NODE, PICK_INDEX
    from sim.scene import SceneConfig

    sc = SceneConfig.from_toml("assets/scenes/ci.toml").with_seed(0)
    sc = dataclasses.replace(sc, wind=dataclasses.replace(sc.wind, mean_speed_mps=0.0))
    out = {}
    for armed in (0.0, 0.02):
        ep = Episode(EpisodeConfig(scene=sc, detector="oracle", cut_sensor_armed_m=armed))
        try:
            kps = ep.scene.keypoints_world()
            plans = [ep._plan(kp[PICK_INDEX], kp[LEAF3_NODE] - kp[PICK_INDEX]) for kp in kps]
            i = next(j for j, p in enumerate(plans) if p is not None)  # the first reachable shoot
            pick, plan = kps[i][PICK_INDEX], plans[i]
            ctl, c = ep.controller, ep.config.controller
            ctl.move_joints(plan["q_pre"])
            ctl.settle()
            ctl.ignore_geoms[:] = ep.scene.geom_shoot == i
            goal = pick + 0.012 * plan["axis"]
            path_s = math.ceil(max(c.min_move_s, 1.875 * float(np.linalg.norm(goal - ctl.cutter_pos()))
                                   / c.approach_speed_m_s) * c.control_hz) / c.control_hz
            took = ctl.move_tracking(lambda remaining, g=goal: g, plan["axis"], up=plan["up"], sensor=ep.cut_sensor)
            now = ep.scene.keypoints_world()[i][PICK_INDEX]
            out[armed] = (ctl.last_cut_trigger, took, path_s, float(np.linalg.norm(ctl.cutter_pos() - now)))
        finally:
            ep.scene.close()
    (trig0, took0, path0, _), (trig1, took1, path1, err1) = out[0.0], out[0.02]
    assert trig0 == "beam" and took0 > path0  # found in the wait, after the steering brought it back
    assert trig1 == "beam" and took1 < path1  # cut on the path
    assert err1 < 0.005
