"""sim.ik: 50 random reachable cutter poses within 1 mm; unreachable targets are reported, not raised."""

import numpy as np
import pytest

import sim  # noqa: F401
from sim.arm import CAMERA_SITE, ArmConfig
from sim.ik import ArmIK, Capsule, approach_axis


@pytest.fixture(scope="module")
def ik():
    return ArmIK(ArmConfig())


def test_fifty_random_reachable_cutter_poses_converge_within_1mm(ik):
    rng = np.random.default_rng(7)
    base = np.array(ArmConfig().base_pos_m)
    shoulder = base + [0, 0, 0.16]
    done = 0
    while done < 50:
        p = np.array([rng.uniform(0.55, 1.1), rng.uniform(-0.45, 0.45), rng.uniform(1.4, 2.2)])
        if np.linalg.norm(p - shoulder) > 0.9:  # well inside the reach of a horizontal approach
            continue
        axis = approach_axis(p, base)
        yaw = rng.uniform(-0.4, 0.4)
        c, s = np.cos(yaw), np.sin(yaw)
        axis = np.array([c * axis[0] - s * axis[1], s * axis[0] + c * axis[1], axis[2]])
        res = ik.solve(p, axis)
        assert res.converged, res.reason
        got, got_axis = ik.site_pose(res.q)
        assert np.linalg.norm(got - p) < 1e-3
        assert np.degrees(np.arccos(np.clip(got_axis @ axis, -1, 1))) < 0.6
        done += 1


def test_stem_roll_and_camera_site(ik):
    p = np.array([0.8, 0.1, 1.8])
    res = ik.solve(p, np.array([-1.0, 0, 0]), up=np.array([0, 0, -1.0]))
    assert res.converged
    cam = ik.solve(p + [0.35, 0, 0], np.array([-1.0, 0, 0]), site=CAMERA_SITE, up=np.array([0, 0, 1.0]))
    assert cam.converged and cam.position_error_m < 1e-3


def test_unreachable_target_is_reported_not_raised(ik):
    res = ik.solve(np.array([-0.6, 0.0, 1.8]), np.array([-1.0, 0, 0]))
    assert not res.converged and not res.reachable
    assert res.position_error_m > 0.1 and "not reached" in res.reason
    bad = ik.solve(np.array([np.nan, 0, 1]), np.array([1.0, 0, 0]))
    assert not bad.converged and bad.reason


def test_collision_avoidance_keeps_clearance():
    arm = ArmConfig()
    ik = ArmIK(arm)
    p = np.array([0.85, 0.0, 1.75])
    free = ik.solve(p, np.array([-1.0, 0, 0]))
    pos, _ = ik.site_pose(free.q)
    # A branch across the free solution's forearm, 8 cm behind the cutter tip.
    ik.configuration.update(free.q)
    mid = ik.configuration.data.xpos[ik.model.body("link5").id]
    ik.set_obstacles([Capsule(mid + [0, -0.3, 0.05], mid + [0, 0.3, 0.05], 0.01)])
    assert ik.clearance_m(free.q) < 0.06
    res = ik.solve(p, np.array([-1.0, 0, 0]), q0=ik.nominal_q)
    if res.converged:
        assert ik.clearance_m(res.q) > 0.0


def _approach_from(ik: ArmIK, q0: np.ndarray, d_m: float) -> np.ndarray:
    """The controller's continuous approach by hand: IK iterations from q0 along the straight line d_m further
    along the cutter's axis (3 per tick, 40 ticks), then 40 more ticks at the goal."""
    p, R = ik.site_frame(q0)
    q = q0.copy()
    for s in [*np.linspace(0.0, 1.0, 40), *[1.0] * 40]:
        q = ik.iterate(q, p + s * d_m * R[:, 2], R[:, 2], iterations=3, up=R[:, 1])
    return q


def test_without_restarts_the_cut_pose_is_the_one_the_continuous_approach_reaches(ik):
    """Session 24: a pre-cut pose with the elbow folded against its limit, the cut 6 cm further along the axis.
    A restart finds that pose on another branch (the base and shoulder swung round), which the approach from the
    pre-cut pose never gets to: `restarts=False` answers not reached, about as far off as the approach ends. A
    cut 4 cm back on the same branch converges without restarts to the joints the approach ends at."""
    q0 = np.array([2.0781, -1.2644, 3.1406, 2.2056, 0.2986, 0.1255])
    p, R = ik.site_frame(q0)
    ahead = p + 0.06 * R[:, 2]
    free = ik.solve(ahead, R[:, 2], q0=q0, up=R[:, 1], rng=np.random.default_rng(0))
    assert free.converged and free.restarts >= 1
    assert np.max(np.abs(np.angle(np.exp(1j * (free.q - q0))))) > 1.0  # another branch
    stay = ik.solve(ahead, R[:, 2], q0=q0, up=R[:, 1], restarts=False)
    assert not stay.converged and stay.restarts == 0
    reached = ik.site_frame(_approach_from(ik, q0, 0.06))[0]
    assert np.linalg.norm(reached - ahead) > 0.05  # the approach stops about 6 cm short, at the elbow's limit
    assert stay.position_error_m == pytest.approx(np.linalg.norm(reached - ahead), abs=0.002)
    back = ik.solve(p - 0.04 * R[:, 2], R[:, 2], q0=q0, up=R[:, 1], restarts=False)
    assert back.converged and back.restarts == 0
    q_end = _approach_from(ik, q0, -0.04)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back.q - q_end))), 0.0, atol=0.02)
