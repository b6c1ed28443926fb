"""Transfers that keep clear of the canopy (harvest.transfer, issue 11's zero contacts before the cut): the joint-space
line when it is clear, else a path that backs the cutter out along its axis; checked against hand-placed capsules."""

import numpy as np
import pytest

from harvest.episode_config import EpisodeConfig
from harvest.transfer import SAMPLES_PER_SEGMENT, backed_out, clear_transfer, path_span_rad
from perception.errors import ConfigError
from sim.arm import ArmConfig
from sim.ik import ArmIK, Capsule, ClearanceModel


@pytest.fixture(scope="module")
def arm_ik():
    arm = ArmConfig()
    return arm, ArmIK(arm)


def _two_poses(ik: ArmIK) -> tuple[np.ndarray, np.ndarray]:
    """Two cutter poses 0.3 m apart sideways, 0.5 m in front of the arm's base, both pointing away from it (-x)."""
    base = np.asarray(ArmConfig().base_pos_m, float)
    axis = np.array([-1.0, 0.0, 0.0])
    a = ik.solve(base + [-0.5, -0.15, 0.1], axis, q0=ik.nominal_q)
    b = ik.solve(base + [-0.5, 0.15, 0.1], axis, q0=a.q)
    assert a.converged and b.converged
    return a.q, b.q


def test_path_span_is_the_sum_of_each_segments_largest_joint_change():
    q0 = np.zeros(6)
    wp = [np.array([0.1, -0.3, 0, 0, 0, 0]), np.array([0.2, 0.1, 0, 0, 0, 0.05])]
    assert path_span_rad(q0, wp) == pytest.approx(0.3 + 0.4)  # by hand: |-0.3| then |0.1 - (-0.3)|
    assert path_span_rad(q0, wp[:1]) == pytest.approx(0.3)


def test_a_backed_out_pose_moves_the_cutter_back_along_its_own_axis(arm_ik):
    _, ik = arm_ik
    q, _ = _two_poses(ik)
    p, axis = ik.site_pose(q)
    qb = backed_out(ik, q, 0.06)
    assert qb is not None
    pb, axis_b = ik.site_pose(qb)
    np.testing.assert_allclose(pb, p - 0.06 * axis, atol=1e-3)
    assert float(axis_b @ axis) > np.cos(np.radians(2.0))


def test_a_clear_line_is_kept(arm_ik):
    arm, ik = arm_ik
    qa, qb = _two_poses(ik)
    path = clear_transfer(ik, ClearanceModel(arm, [], 0.02), qa, qb, (0.06, 0.12), 0.04)
    assert path.backoff_m == (0.0, 0.0) and len(path.waypoints) == 1
    np.testing.assert_array_equal(path.waypoints[0], qb)
    assert path.intrusion_m == 0.0


def test_a_leaf_across_the_line_is_passed_behind(arm_ik):
    """A leaf capsule where the cutter is halfway along the joint-space line: the line runs the blades along it,
    so the transfer backs out; the path it returns keeps the summed intrusion within the bound, ends at the goal,
    and every clear option it passed over has at least its joint span."""
    arm, ik = arm_ik
    qa, qb = _two_poses(ik)
    mid, axis = ik.site_pose(0.5 * (qa + qb))
    c = mid + 0.008 * axis  # just in front of the blade tips, 12 cm long along the way they sweep
    leaf = Capsule(c - np.array([0.0, 0.06, 0.0]), c + np.array([0.0, 0.06, 0.0]), 0.006)
    clear = ClearanceModel(arm, [leaf], 0.02)
    line = clear.path_intrusion_m([qa, qb], SAMPLES_PER_SEGMENT)
    assert line > 0.04  # the blades meet the leaf on the line
    path = clear_transfer(ik, clear, qa, qb, (0.06, 0.12), 0.04)
    assert path.backoff_m != (0.0, 0.0)
    assert path.intrusion_m <= 0.04
    assert path.intrusion_m == pytest.approx(clear.path_intrusion_m([qa, *path.waypoints], SAMPLES_PER_SEGMENT))
    np.testing.assert_array_equal(path.waypoints[-1], qb)
    assert path.span_rad > path_span_rad(qa, [qb])  # going round costs joint travel
    # the smallest span among the clear options, enumerated here by hand: (start, goal) backed out by d
    spans = []
    for d in (0.06, 0.12):
        a, b = backed_out(ik, qa, d), backed_out(ik, qb, d)
        for via in ((a,), (b,), (a, b)):
            wp = [*via, qb]
            if clear.path_intrusion_m([qa, *wp], SAMPLES_PER_SEGMENT) <= 0.04:
                spans.append(path_span_rad(qa, wp))
    assert path.span_rad == pytest.approx(min(spans))


def test_nothing_clearer_keeps_the_line(arm_ik):
    """Inside a capsule 2 m thick around the whole arm every configuration is deep in it, so every path intrudes and
    a path with more segments (8 samples each) intrudes more: the joint-space line comes back, since the transfer
    never takes a path that intrudes more than the line."""
    arm, ik = arm_ik
    qa, qb = _two_poses(ik)
    base = np.asarray(arm.base_pos_m, float)
    clear = ClearanceModel(arm, [Capsule(base - [0, 0, 0.5], base + [0, 0, 1.5], 2.0)], 0.02)
    path = clear_transfer(ik, clear, qa, qb, (0.06, 0.12), 0.04)
    assert path.intrusion_m > 0.04
    assert path.backoff_m == (0.0, 0.0) and len(path.waypoints) == 1


def test_bad_transfer_settings_name_the_field():
    with pytest.raises(ConfigError, match="transfer_clearance_m"):
        EpisodeConfig(transfer_clearance_m=-0.01)
    with pytest.raises(ConfigError, match="transfer_backoffs_m"):
        EpisodeConfig(transfer_backoffs_m=())
