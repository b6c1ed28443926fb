"""Issue 11 item 6: the approach path that arrives along the approach axis, and the simulated-time budget."""

import numpy as np
import pytest

from harvest.controller import approach_point, min_jerk
from harvest.timing import StageTimer, budget_per_cycle


def test_approach_point_starts_at_p0_ends_at_the_goal_and_arrives_along_the_axis():
    p0 = np.array([0.10, 0.02, -0.01])  # 2 cm and -1 cm across the axis, 10 cm before the goal along it
    goal = np.array([0.0, 0.0, 0.0])
    axis = np.array([-1.0, 0.0, 0.0])
    assert np.allclose(approach_point(p0, goal, axis, 0.0), p0)
    assert np.allclose(approach_point(p0, goal, axis, 1.0), goal)
    # goal - (1 - m) d axis + (1 - m)^2 e with d = 0.10 and e = (0, 0.02, -0.01), by hand at m = 0.5:
    assert np.allclose(approach_point(p0, goal, axis, 0.5), [0.05, 0.005, -0.0025])
    # the end tangent is along the axis: the lateral offset shrinks quadratically, the axial one linearly
    eps = 1e-4
    tangent = approach_point(p0, goal, axis, 1.0) - approach_point(p0, goal, axis, 1.0 - eps)
    assert np.allclose(tangent / np.linalg.norm(tangent), axis, atol=1e-3)


def test_approach_point_on_the_axis_is_a_straight_line():
    goal = np.array([0.3, -0.2, 1.5])
    axis = np.array([0.6, 0.0, 0.8])
    p0 = goal - 0.12 * axis
    for m in np.linspace(0, 1, 7):
        assert np.allclose(approach_point(p0, goal, axis, m), p0 + m * (goal - p0))
    back = goal - 0.03 * axis  # a retreat: from the goal back along the axis
    assert np.allclose(approach_point(goal, back, axis, min_jerk(0.5)), goal + 0.5 * (back - goal))


def test_stage_timer_on_a_simulated_clock_charges_the_innermost_stage():
    t = [0.0]
    timer = StageTimer(clock=lambda: t[0])
    assert timer.current is None
    with timer.stage("observe:transfer"):
        t[0] += 0.4
        with timer.stage("observe:settle"):
            t[0] += 0.1
            assert timer.current == "observe:settle"  # the innermost open stage
        t[0] += 0.05
        assert timer.current == "observe:transfer"
    assert timer.current is None
    with timer.stage("approach:linear"):
        t[0] += 0.3
    assert timer.seconds["observe:transfer"] == pytest.approx(0.45)
    assert timer.seconds["observe:settle"] == pytest.approx(0.1)
    assert timer.wall_s() == pytest.approx(0.85)
    per = budget_per_cycle(dict(timer.seconds), 2)
    assert list(per) == ["observe:transfer", "approach:linear", "observe:settle"]
    assert per["approach:linear"] == pytest.approx(0.15)
    assert budget_per_cycle({"a": 1.0}, 0) == {}


def test_episode_refuses_an_unknown_observation_pose_naming_the_flag(tmp_path, capsys):
    from harvest.cli import main

    assert main(["episode", "--observe", "halfway", "--detector", "oracle", "--out", str(tmp_path)]) == 2
    assert "--observe" in capsys.readouterr().err


def test_leaf_obstacles_add_leaf_capsules_to_the_ik_model_only_when_asked():
    import dataclasses
    from pathlib import Path

    from harvest.episode import Episode, EpisodeConfig
    from sim.scene import SceneConfig

    scene = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    base = EpisodeConfig(scene=scene, detector="oracle", obstacle_radius_m=1.0)
    ep = Episode(base)
    try:
        pick = ep.scene.keypoints_world()[0, -1]
        wood = ep.obstacles_near(pick)
        ep.config = dataclasses.replace(base, leaf_obstacles=True)
        with_leaves = ep.obstacles_near(pick)
    finally:
        ep.scene.close()
    assert len(with_leaves) > len(wood) > 0
    wood_ends = {tuple(np.round(c.p0, 9)) for c in wood}
    leaves = [c for c in with_leaves if tuple(np.round(c.p0, 9)) not in wood_ends]
    assert len(leaves) == len(with_leaves) - len(wood)
    # a leaf capsule is no thicker than half a leaf's width (<= 0.45 * 0.088 m) and no longer than a leaf
    assert all(0 < c.radius_m <= 0.045 and np.linalg.norm(c.p1 - c.p0) <= 0.2 for c in leaves)


def test_the_exclusion_round_a_point_leaves_out_only_the_capsules_that_pass_that_close():
    """obstacles_near leaves out what passes within obstacle_exclusion_m of its point (the pick point the blades must
    reach); the transfer's check asks with its own exclusion (transfer_exclusion_m), 0 leaving nothing out. The
    capsules left out are exactly those whose segment passes within 3 cm of the point (point-segment distance by
    hand: the projection clamped to the segment)."""
    from pathlib import Path

    from harvest.episode import Episode, EpisodeConfig
    from sim.scene import SceneConfig

    scene = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    ep = Episode(EpisodeConfig(scene=scene, detector="oracle", obstacle_radius_m=0.3))
    try:
        p = ep.scene.keypoints_world()[0, 4] + np.array([0.01, 0.0, 0.0])  # beside a stem node, among its leaves
        default = ep.obstacles_near(p, leaves=True)
        every = ep.obstacles_near(p, leaves=True, exclusion_m=0.0)
    finally:
        ep.scene.close()

    def dist(c) -> float:
        d = c.p1 - c.p0
        t = np.clip(np.dot(p - c.p0, d) / max(float(np.dot(d, d)), 1e-18), 0.0, 1.0)
        return float(np.linalg.norm(p - (c.p0 + t * d)))

    kept = {tuple(np.round(c.p0, 9)) for c in default}
    left_out = [c for c in every if tuple(np.round(c.p0, 9)) not in kept]
    assert left_out and len(every) == len(default) + len(left_out)
    assert all(dist(c) <= 0.03 + 1e-9 for c in left_out)
    assert all(dist(c) > 0.03 for c in default)


def test_the_cutter_reaches_its_goal_before_the_cut_with_the_joint_feedback():
    """Issue 11: the approach re-orients the cutter from the survey estimate's pre-cut pose to the fused stem's
    axis, and at the cut the PD servos (kv / kp = 0.2 s) still lagged that path by 3-7 mm after the 0.1 s settle;
    the outer loop on the measured joints (joint_feedback_gain) brings the cutter within cut_ready_m of its goal
    inside the settle. joint_feedback_gain = 0 (the setpoint is the command, as before) stays available."""
    import dataclasses
    from pathlib import Path

    from harvest.controller import ControllerConfig
    from harvest.episode import Episode, EpisodeConfig
    from sim.keypoints import PICK_INDEX
    from sim.scene import SceneConfig

    ci = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    scene = dataclasses.replace(ci, wind=dataclasses.replace(ci.wind, mean_speed_mps=0.0))  # no sway: the arm only
    default = ControllerConfig()
    errors = {}
    # (feedback gain, command speed limit): the lag the feedback removes shows on the IK's raw commands (without
    # the limit, whose smoother commands lag less: 1.4-1.7 mm without feedback); the default has both
    settings = {(0.0, False): "no feedback", (default.joint_feedback_gain, False): "feedback",
                (default.joint_feedback_gain, default.command_speed_limit): "default"}
    for gain, limit in settings:
        # the approach axis from the base alone (approach_turns_deg): this test is about the servos' lag on the
        # re-orienting approach, not about which approach the planner picks among the leaves
        cfg = EpisodeConfig(scene=scene, detector="oracle", approach_turns_deg=(0.0,),
                            controller=dataclasses.replace(default, joint_feedback_gain=gain,
                                                           command_speed_limit=limit))
        ep = Episode(cfg)
        try:
            errors[gain, limit] = []
            for kp in ep.scene.keypoints_world():
                pick = kp[PICK_INDEX]
                survey = ep._plan(pick, None)
                if survey is None:
                    continue
                # the fused point's plan on the survey plan's approach turn, as the episode re-plans
                fused = ep._plan(pick, kp[PICK_INDEX - 1] - pick, standoff=False, first_turn_deg=survey["turn_deg"])
                if fused is None:
                    continue
                ep.controller.move_joints(survey["q_pre"])  # the episode's observation pose
                ep.controller.settle()
                ep.controller.hold(0.1)  # N frames
                ep.controller.move_linear(pick, fused["axis"], up=fused["up"])
                assert ep.controller.settle(at_m=pick) <= cfg.controller.cut_settle_max_s + 1.01 / cfg.controller.control_hz
                errors[gain, limit].append(float(np.linalg.norm(ep.controller.cutter_pos() - pick)))
                ep.controller.move_linear(pick - cfg.retreat_m * fused["axis"], fused["axis"], up=fused["up"])
        finally:
            ep.scene.close()
    print({settings[k]: np.round(np.array(e) * 1000, 2) for k, e in errors.items()})
    assert len(errors[0.0, False]) >= 3
    assert max(errors[default.joint_feedback_gain, False]) <= default.cut_ready_m
    assert max(errors[default.joint_feedback_gain, default.command_speed_limit]) <= default.cut_ready_m
    assert max(errors[0.0, False]) > 2 * default.cut_ready_m  # the lag the feedback removes
