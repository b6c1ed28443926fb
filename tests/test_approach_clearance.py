"""The leaf-aware approach (issue 11, zero arm-tree contacts before the cut): sim.ik.ClearanceModel measures how
close the arm comes to static capsules and boxes, and the episode's planner turns the approach axis about the stem
to a turn whose approach keeps clear of them."""

import math

import numpy as np
import pytest

from sim.arm import ArmConfig
from sim.ik import (
    ArmIK,
    Box,
    Capsule,
    ClearanceModel,
    joint_path,
    obstacle_distance_m,
    segment_point_distance,
    swept_box,
)
from sim.rotations import axis_rotation


def test_axis_rotation_turns_a_vector_about_an_axis_by_the_right_hand_rule():
    np.testing.assert_allclose(axis_rotation(np.array([0, 0, 2.0]), math.pi / 2) @ np.array([1.0, 0, 0]), [0, 1, 0],
                               atol=1e-12)
    v = axis_rotation(np.array([0, 0, 1.0]), math.radians(40)) @ np.array([1.0, 0, 1.0])
    np.testing.assert_allclose(v, [math.cos(math.radians(40)), math.sin(math.radians(40)), 1.0], atol=1e-12)


def test_clearance_is_the_distance_from_the_blade_tips_to_a_capsule_in_front_of_them():
    """A capsule 5 cm (then 2 cm) in front of the cutter site, along tool y: the nearest arm geom is a blade's
    front face, whose inner edge lies 2 mm off the tool axis (blades at x = +-6 mm, 4 mm half-width), so the
    clearance is sqrt(0.002^2 + d^2) - r."""
    arm = ArmConfig()
    ik = ArmIK(arm)
    q = ik.nominal_q
    p, R = ik.site_frame(q)
    r = 0.005
    for d in (0.05, 0.02):
        c = p + d * R[:, 2]
        leaf = Capsule(c - 0.01 * R[:, 1], c + 0.01 * R[:, 1], r)
        expected = math.hypot(0.002, d) - r
        assert ClearanceModel(arm, [leaf], 0.1).clearance_m(q) == pytest.approx(expected, abs=3e-4)
        tight = ClearanceModel(arm, [leaf], 0.03)
        assert tight.clearance_m(q) == pytest.approx(min(0.03, expected), abs=3e-4)
        assert tight.intrusion_m([q, q]) == pytest.approx(2 * max(0.0, 0.03 - expected), abs=6e-4)
    assert ClearanceModel(arm, [], 0.03).clearance_m(q) == 0.03
    with pytest.raises(ValueError, match="margin_m"):
        ClearanceModel(arm, [], 0.0)


def test_joint_path_ends_at_the_goal_and_is_evenly_spaced():
    path = joint_path(np.zeros(6), np.ones(6), 4)
    np.testing.assert_allclose(np.array(path)[:, 0], [0.25, 0.5, 0.75, 1.0])


def test_the_planner_turns_the_approach_away_from_a_leaf_in_its_way():
    """A 2 mm leaf capsule across the base's approach line, 8 cm before a reachable pick point of the CI scene: the
    axis from the base (turn 0) passes it with the blades, so the planner takes another turn; by hand, a turn of
    40 deg puts the blade tips' line 8 sin 40 = 5.1 cm from the leaf at its nearest, 3.9 cm once the blades' outer
    edges (1 cm off the axis) and the leaf's radius are taken off, more than a 3 cm margin (asked for here with no
    intrusion allowed; the defaults are 1 cm and 2 cm summed)."""
    import dataclasses
    from pathlib import Path

    from harvest.episode import Episode, EpisodeConfig
    from sim.keypoints import PICK_INDEX
    from sim.scene import SceneConfig

    scene = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    cfg = EpisodeConfig(scene=scene, detector="oracle", approach_turns_deg=(0.0, 20.0, -20.0, 40.0, -40.0),
                        approach_clearance_m=0.03, approach_max_intrusion_m=0.0,
                        approach_turn_extra_rad=10.0)  # any transfer span
    ep = Episode(cfg)
    try:
        ep.obstacles_near = lambda p, leaves=None: []  # nothing in the IK's way
        ep.approach_obstacles = lambda p: []  # nothing else in the approach's: the leaf alone decides
        kp = ep.scene.keypoints_world()
        pick = next(k[PICK_INDEX] for k in kp if ep._plan(k[PICK_INDEX], None) is not None)
        straight = ep._plan(pick, None)
        assert straight["turn_deg"] == 0.0 and straight["intrusion_m"] == 0.0  # clear: the axis from the base
        a0 = straight["axis"]
        across = np.cross(a0, [0.0, 0.0, 1.0])
        across /= np.linalg.norm(across)
        c = pick - 0.08 * a0
        leaf = Capsule(c - 0.004 * across, c + 0.004 * across, 0.002)
        ep.approach_obstacles = lambda p: [leaf]
        clear = ClearanceModel(cfg.scene.arm, [leaf], cfg.approach_clearance_m)
        q = [straight["q_pre"], straight["q_cut"]]
        assert clear.intrusion_m([x for a, b in zip(q[:-1], q[1:]) for x in joint_path(a, b, 6)]) > 0
        plan = ep._plan(pick, None)
        # with a limit of 0.3 rad (the default until session 21), no turn whose transfer turns a joint more than
        # that beyond turn 0's is taken
        ep.config = dataclasses.replace(cfg, approach_turn_extra_rad=0.3)
        limited = ep._plan(pick, None)
    finally:
        ep.scene.close()
    assert plan is not None and plan["turn_deg"] != 0.0 and plan["intrusion_m"] == 0.0
    span = lambda p: float(np.max(np.abs(p["q_pre"] - ep.controller.q_cmd)))  # noqa: E731
    assert limited is not None and span(limited) <= span(straight) + ep.config.approach_turn_extra_rad
    assert span(plan) > span(straight) + ep.config.approach_turn_extra_rad  # so the limit refused +-40 here
    assert abs(plan["turn_deg"]) == 40.0  # +-20 deg: 8 sin 20 = 2.7 cm, less the blades and leaf, is inside 3 cm
    # by hand: the blade tips' line from the pre-cut point to the pick point keeps > 3 cm + 1 cm + 2 mm from the leaf
    axis = plan["axis"]
    s = np.linspace(0.0, cfg.precut_offset_m, 121)
    line = pick - s[:, None] * axis
    assert np.min(np.linalg.norm(line - c, axis=1)) > cfg.approach_clearance_m + 0.012
    # turned about the vertical (no stem direction yet): the same tilt, the horizontal bearing 40 deg round
    assert axis[2] == pytest.approx(a0[2], abs=1e-12)
    h, h0 = axis[:2] / np.linalg.norm(axis[:2]), a0[:2] / np.linalg.norm(a0[:2])
    assert math.degrees(math.acos(float(np.clip(h @ h0, -1, 1)))) == pytest.approx(40.0, abs=1e-6)


@pytest.mark.parametrize("order", ["cutter", "base"])
def test_the_next_target_is_the_reachable_candidate_nearest_the_cutter_or_the_base(order):
    """Two candidates by hand: A 10 cm from the cutter and 60 cm from the base, B 30 cm from both: `cutter` takes
    A first, `base` takes B; an unreachable nearer candidate is skipped (and counted)."""
    from pathlib import Path

    from harvest.episode import Episode, EpisodeConfig
    from harvest.survey import Candidate
    from sim.keypoints import PICK_INDEX
    from sim.scene import SceneConfig

    scene = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    ep = Episode(EpisodeConfig(scene=scene, detector="oracle", target_order=order))
    try:
        cutter, base = ep.controller.cutter_pos(), ep.base

        def cand(p):
            kp = np.full((8, 3), np.nan)
            kp[PICK_INDEX] = p
            return Candidate(kp, score=0.9, pick_conf=0.9)

        # A: on the far side of the cutter from the base; B: 30 cm from the base, 30 cm from the cutter
        u = (cutter - base) / np.linalg.norm(cutter - base)
        a = cand(cutter + 0.1 * u)
        r = float(np.linalg.norm(cutter - base))
        w = np.cross(u, [0.0, 0.0, 1.0])
        w /= np.linalg.norm(w)
        x = r / 2  # the point 30 cm from both lies on the bisecting plane, r/2 along u
        b = cand(base + x * u + math.sqrt(0.3 ** 2 - x ** 2) * w)
        assert np.linalg.norm(b.pick_world - base) == pytest.approx(0.3)
        assert np.linalg.norm(b.pick_world - cutter) == pytest.approx(0.3)
        assert np.linalg.norm(a.pick_world - cutter) == pytest.approx(0.1)
        planned = []
        ep._plan = lambda p, stem, **k: planned.append(p.copy()) or {"turn_deg": 0.0}
        cands = [b, a]
        chosen, _ = ep.select(cands)
        assert chosen is (a if order == "cutter" else b)
        assert len(cands) == 1 and len(planned) == 1
        # the first choice unreachable: the other one is taken and the miss counted
        ep._plan = lambda p, stem, **k: None if np.allclose(p, chosen.pick_world) else {"turn_deg": 0.0}
        ep.unreachable = before = 0  # set by the episode per station
        cands = [b, a]
        second, _ = ep.select(cands)
        assert second is (b if order == "cutter" else a) and ep.unreachable == before + 1 and cands == []
    finally:
        ep.scene.close()


def test_clearance_to_a_box_face_on_in_front_of_the_blades_is_its_distance_less_half_its_thickness():
    """A thin box (a leaf's bounding box) d in front of the cutter site, square to the tool axis and wider than the
    blades: the blades' front faces lie in the site's plane, so the clearance is d - h (h its half-thickness)."""
    arm = ArmConfig()
    ik = ArmIK(arm)
    q = ik.nominal_q
    p, R = ik.site_frame(q)
    for d, h in ((0.05, 0.001), (0.02, 0.003)):
        box = Box(p + d * R[:, 2], R, np.array([0.02, 0.02, h]))
        assert ClearanceModel(arm, [box], 0.1).clearance_m(q) == pytest.approx(d - h, abs=3e-4)
        assert ClearanceModel(arm, [box], 0.01).intrusion_m([q]) == pytest.approx(max(0.0, 0.01 - (d - h)), abs=3e-4)


def test_obstacle_distance_is_the_distance_to_the_surface_by_hand():
    box = Box(np.zeros(3), np.eye(3), np.array([1.0, 2.0, 3.0]))
    assert obstacle_distance_m(box, [3.0, 0.0, 0.0]) == pytest.approx(2.0)
    assert obstacle_distance_m(box, [2.0, 3.0, 0.0]) == pytest.approx(math.sqrt(2.0))
    assert obstacle_distance_m(box, [0.0, 0.0, 0.0]) == pytest.approx(-1.0)  # inside: to the nearest face
    turned = Box(np.array([1.0, 0, 0]), axis_rotation(np.array([0, 0, 1.0]), math.pi / 2), np.array([1.0, 2.0, 3.0]))
    assert obstacle_distance_m(turned, [1.0, 3.0, 0.0]) == pytest.approx(2.0)  # its 1 m half-size now along y
    cap = Capsule(np.zeros(3), np.array([1.0, 0, 0]), 0.1)
    assert obstacle_distance_m(cap, [0.5, 1.0, 0.0]) == pytest.approx(0.9)
    assert obstacle_distance_m(cap, [2.0, 0.0, 0.0]) == pytest.approx(0.9)
    assert obstacle_distance_m(cap, [0.5, 0.05, 0.0]) == 0.0


def test_the_approach_is_checked_against_every_leaf_as_a_box_but_those_of_the_shoot_being_cut():
    """approach_obstacles(pick) of a CI-scene shoot: no geom of that shoot (its leaves go with the cut), every other
    leaf within obstacle_radius_m of the pick point as its bounding box (the mesh's box in the geom's frame), the
    stems and wood as capsules, but none that passes within obstacle_exclusion_m of the pick point (the carrying
    twig: the blades must reach the stem beside it)."""
    from pathlib import Path

    import mujoco

    from harvest.episode import Episode, EpisodeConfig
    from sim.keypoints import PICK_INDEX
    from sim.scene import SceneConfig

    scene = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    ep = Episode(EpisodeConfig(scene=scene, detector="oracle", obstacle_radius_m=0.15))
    try:
        sc = ep.scene
        m, d = sc.model, sc.data
        pick = sc.keypoints_world()[0, PICK_INDEX]
        got = ep.approach_obstacles(pick)
        boxes = {tuple(np.round(o.centre, 9)) for o in got if isinstance(o, Box)}
        expected_in, expected_out = set(), set()
        near_wood = []
        for g in sc.tree_geom_ids:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE and sc.geom_shoot[g] < 0:
                axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
                if segment_point_distance(d.geom_xpos[g] - axis, d.geom_xpos[g] + axis, pick) <= 0.03:
                    near_wood.append(g)
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
                continue
            R = d.geom_xmat[g].reshape(3, 3)
            centre = d.geom_xpos[g] + R @ m.geom_aabb[g, :3]
            local = np.abs(R.T @ (pick - centre)) - m.geom_aabb[g, 3:]
            dist = np.linalg.norm(np.maximum(local, 0)) + min(local.max(), 0)
            key = tuple(np.round(centre, 9))
            if sc.geom_shoot[g] == 0:
                expected_out.add(key)
            elif dist < 0.15:
                expected_in.add(key)
    finally:
        ep.scene.close()
    assert expected_out and expected_in
    assert boxes == expected_in and not boxes & expected_out
    capsules = [o for o in got if isinstance(o, Capsule)]
    assert capsules and all(segment_point_distance(c.p0, c.p1, pick) > 0.03 for c in capsules)
    assert near_wood  # the carrying twig passes that close, and is left out


def test_a_retry_whose_turn_is_unreachable_now_tries_the_base_axis():
    """After a sensed cut that saw no stem, the retry re-plans on the turn the arm stands on and, if that is out of
    reach from where it backed off, on the base's axis (turn 0), as the first re-plan does; only if neither is
    reachable is the target given up."""
    import types
    from pathlib import Path

    from harvest.episode import Episode, EpisodeConfig
    from harvest.survey import Candidate
    from sim.keypoints import PICK_INDEX
    from sim.scene import SceneConfig

    scene = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    ep = Episode(EpisodeConfig(scene=scene, detector="oracle"))
    try:
        kp = np.zeros((8, 3))
        cand = Candidate(kp, score=0.9, pick_conf=0.9)
        loc = types.SimpleNamespace(keypoints_world=kp.copy())
        asked = []
        ep._retreat = lambda pick, plan: None
        ep.attempt = lambda c, plan, retries, since: ("attempted", plan["turn_deg"], retries)
        ep._plan = lambda p, stem, first_turn_deg=None, **k: (asked.append(first_turn_deg) or
                                                             (None if first_turn_deg == 20.0 else
                                                              {"turn_deg": first_turn_deg}))
        got = ep._retry(cand, loc, kp[PICK_INDEX], {"turn_deg": 20.0}, 1, (0.0, 0, 0, 0), lambda note: note)
        assert got == ("attempted", 0.0, 0) and asked == [20.0, 0.0]
        asked.clear()
        ep._plan = lambda p, stem, first_turn_deg=None, **k: asked.append(first_turn_deg)  # nothing reachable
        got = ep._retry(cand, loc, kp[PICK_INDEX], {"turn_deg": 20.0}, 1, (0.0, 0, 0, 0), lambda note: note)
        assert got.startswith("no stem in the cutter's mouth") and asked == [20.0, 0.0]
        asked.clear()
        ep._plan = lambda p, stem, first_turn_deg=None, **k: asked.append(first_turn_deg) or {"turn_deg": 0.0}
        ep._retry(cand, loc, kp[PICK_INDEX], {"turn_deg": 0.0}, 1, (0.0, 0, 0, 0), lambda note: note)
        assert asked == [0.0]  # on the base's axis already: asked once
    finally:
        ep.scene.close()


def test_a_swept_box_encloses_the_box_at_both_ends_of_the_sweep_by_hand():
    """Axis-aligned 2 x 4 x 6 cm box swept 10 cm along +x: centre 5 cm on, half-sizes (6, 2, 3) cm; the same box
    turned 90 deg about z swept along +x grows along its own y (now world x) instead; every corner of the box at
    both ends of the sweep lies inside (or on) the swept one."""
    box = Box(np.zeros(3), np.eye(3), np.array([0.01, 0.02, 0.03]))
    s = swept_box(box, np.array([2.0, 0.0, 0.0]), 0.1)  # the direction need not be unit
    np.testing.assert_allclose(s.centre, [0.05, 0, 0], atol=1e-12)
    np.testing.assert_allclose(s.half_m, [0.06, 0.02, 0.03], atol=1e-12)
    R = axis_rotation(np.array([0, 0, 1.0]), math.pi / 2)
    turned = swept_box(Box(np.zeros(3), R, box.half_m), np.array([1.0, 0, 0]), 0.1)
    np.testing.assert_allclose(turned.half_m, [0.01, 0.07, 0.03], atol=1e-12)
    for b, sw in ((box, s), (Box(np.zeros(3), R, box.half_m), turned)):
        for end in (0.0, 0.1):
            for sign in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T:
                corner = b.centre + np.array([end, 0, 0]) + b.rot @ (sign * b.half_m)
                local = sw.rot.T @ (corner - sw.centre)
                assert np.all(np.abs(local) <= sw.half_m + 1e-12)
