"""perception.pipeline: surface clusters, the stem radius on the view ray, 3-D plausibility, the Kalman fusion,
a mixed stem/background window, and one fused point for the episode's and the sweep's callers."""

import dataclasses

import numpy as np
import pytest

from perception.deproject import Intrinsics, deproject, project
from perception.detector import Detection
from perception.pipeline import (
    DEFAULT_STEM_KEYPOINTS,
    DEFAULT_STEM_PAIRS,
    CameraModel,
    LocalizeConfig,
    LocalizeError,
    Status,
    TargetLocalizer,
    deproject_to_axis,
    fuse_window,
    kalman_fuse,
    nearest_cluster,
    predict_position,
    predict_reverting,
    sample_frames,
    stem_length_plausible,
)
from perception.tracking import TrackerConfig
from sim.keypoints import KEYPOINT_NAMES, NUM_KEYPOINTS, PICK_INDEX

INTR = Intrinsics(width=64, height=48, fx=600.0, fy=600.0, ppx=31.5, ppy=23.5, model="none", coeffs=(0.0,) * 5)
CAM = CameraModel(INTR, fps=90.0)


def test_stem_keypoints_are_the_simulators_stem_nodes():
    names = [KEYPOINT_NAMES[k] for k in DEFAULT_STEM_KEYPOINTS]
    assert names == ["leaf1_node", "leaf2_node", "leaf3_node", "pick_point"]
    assert (6, PICK_INDEX) in DEFAULT_STEM_PAIRS


def test_nearest_cluster_keeps_the_nearest_surface_with_enough_members():
    z = np.array([[0.85, 0.351, 0.86, 0.35, 0.84, np.nan, 0.352],   # stem (3) in front of background (3)
                  [0.30, 0.500, 0.505, 0.509, np.nan, np.nan, np.nan],  # a lone near pixel: too few, next surface
                  [0.40, np.nan, np.nan, np.nan, np.nan, np.nan, np.nan]])
    m = nearest_cluster(z, gap=0.01, min_count=2)
    np.testing.assert_array_equal(m[0], [False, True, False, True, False, False, True])
    np.testing.assert_array_equal(m[1], [False, True, True, True, False, False, False])
    assert not m[2].any()
    assert nearest_cluster(z[2:], gap=0.01, min_count=1)[0, 0]


def test_nearest_cluster_sampling_finds_the_stem_where_a_median_finds_the_background():
    depth = np.full((1, 48, 64), 850, np.uint16)  # background 0.85 m
    depth[0, :, 30:32] = 350  # a 2 px stem at 0.35 m
    uv = np.array([[[31.0, 20.0]]])  # on the stem: a 5x5 window holds 10 stem and 15 background pixels
    near = sample_frames(depth, uv, CAM, LocalizeConfig())
    median = sample_frames(depth, uv, CAM, LocalizeConfig(depth_sampling="median"))
    assert near[0, 0] == pytest.approx(0.35)
    assert median[0, 0] == pytest.approx(0.85)


def test_stem_radius_is_added_along_the_view_ray():
    uv = np.array([[31.5 + 60.0, 23.5]])  # x/z = 0.1
    p = deproject_to_axis(INTR, uv, np.array([0.5]), np.array([0.002]))[0]
    surface = np.array([0.05, 0.0, 0.5])
    np.testing.assert_allclose(p, surface + 0.002 * surface / np.linalg.norm(surface), atol=1e-12)


def test_stem_length_check_blames_the_keypoint_that_jumped():
    n = 6
    pts = np.zeros((1, NUM_KEYPOINTS, n, 3))
    pts[0, 6, :, 2] = 0.35
    pts[0, 7, :, 2] = 0.35
    pts[0, 7, :, 1] = 0.015  # a 15 mm segment leaf3_node -> pick_point
    pts[0, 7, 3, 2] = 0.85  # the pick point fell onto the background in frame 3
    ok = stem_length_plausible(pts, ((6, 7),), 0.5, 0.003)
    assert not ok[0, 7, 3] and ok[0, 6].all()
    assert ok[0, 7, [0, 1, 2, 4, 5]].all()


def test_kalman_recovers_a_constant_velocity_track_and_predicts_with_the_damped_model():
    n, cfg = 10, LocalizeConfig(velocity_time_constant_s=1e6)  # effectively undamped
    t = np.arange(n) / 90.0
    p0, v = np.array([0.1, 0.2, 0.4]), np.array([0.09, -0.045, 0.0])  # m, m/s
    pts = (p0 + t[:, None] * v)[None]
    cov = np.broadcast_to(np.eye(3) * 1e-8, (1, n, 3, 3))
    kf = kalman_fuse(pts, np.ones((1, n), bool), t, cov, cfg)
    np.testing.assert_allclose(kf.position[0], p0 + t[-1] * v, atol=2e-4)
    np.testing.assert_allclose(kf.velocity[0], v, atol=0.02)
    assert kf.n_used[0] == n
    damped = LocalizeConfig(velocity_time_constant_s=0.1)
    ahead = predict_position(kf.position, kf.velocity, 10.0, damped)
    np.testing.assert_allclose(ahead[0], kf.position[0] + 0.1 * kf.velocity[0], atol=1e-9)  # tau * v at h >> tau


def test_kalman_gates_an_outlier_and_the_speed_bound():
    n, cfg = 10, LocalizeConfig()
    t = np.arange(n) / 90.0
    pts = np.tile(np.array([0.0, 0.0, 0.35]), (1, n, 1))
    pts[0, 5, 2] = 0.85  # one frame on the background
    cov = np.broadcast_to(np.eye(3) * 1e-6, (1, n, 3, 3))
    kf = kalman_fuse(pts, np.ones((1, n), bool), t, cov, cfg)
    assert kf.n_used[0] == n - 1
    np.testing.assert_allclose(kf.position[0], [0.0, 0.0, 0.35], atol=1e-6)


def _window(n, stem_frames):
    """N depth frames: background 0.85 m, a vertical 3 px stem at 0.35 m; the keypoint sits on the stem in
    ``stem_frames`` and 8 px beside it (only background in its 5x5 window) in the others."""
    depth = np.full((n, 48, 64), 850, np.uint16)
    depth[:, :, 30:33] = 350
    uv = np.full((1, NUM_KEYPOINTS, n, 2), np.nan)
    for k in range(n):
        uv[0, PICK_INDEX, k] = (31.0 if k in stem_frames else 39.0, 23.5)
    T = np.broadcast_to(np.eye(4), (n, 4, 4))
    return depth, uv, T, np.arange(n) / 90.0


def test_a_half_stem_half_background_window_fuses_to_the_stem_not_between():
    n = 10
    depth, uv, T, t = _window(n, stem_frames={0, 2, 4, 6, 8})
    cfg = LocalizeConfig(frames=n)
    z = sample_frames(depth, uv, CAM, cfg)
    assert np.nanmin(z[0, PICK_INDEX]) == pytest.approx(0.35) and np.nanmax(z[0, PICK_INDEX]) == pytest.approx(0.85)
    consistent = np.isfinite(uv).all(axis=-1)
    fused = fuse_window(uv, consistent, z, T, t, CAM, cfg)
    axis_z = 0.35 + cfg.stem_radius_m  # the keypoint is on the image centre row, nearly on the optical axis
    assert fused.depth_m[0, PICK_INDEX] == pytest.approx(axis_z, abs=1e-3)
    assert fused.status[0, PICK_INDEX] == Status.OK and fused.rule_used[0, PICK_INDEX] == "kalman"
    # The paper's rule on the same samples: sigma = 0.25 m > T, so the median of the mixture: in free air.
    adaptive = fuse_window(uv, consistent, z, T, t, CAM, dataclasses.replace(cfg, rule="adaptive"))
    assert adaptive.depth_m[0, PICK_INDEX] == pytest.approx(0.6 + cfg.stem_radius_m, abs=1e-3)


def test_failure_status_names_the_missing_piece():
    n = 4
    depth, uv, T, t = _window(n, stem_frames=set(range(n)))
    depth[:] = 0  # no depth anywhere
    cfg = LocalizeConfig(frames=n)
    z = sample_frames(depth, uv, CAM, cfg)
    fused = fuse_window(uv, np.isfinite(uv).all(axis=-1), z, T, t, CAM, cfg)
    assert fused.status[0, PICK_INDEX] == Status.NO_DEPTH
    assert fused.status[0, 0] == Status.NOT_REPORTED
    lost = uv.copy()
    lost[0, PICK_INDEX, -1] = np.nan
    z = sample_frames(_window(n, set(range(n)))[0], lost, CAM, cfg)
    paper = fuse_window(lost, np.isfinite(lost).all(axis=-1), z, T, t, CAM, dataclasses.replace(cfg, rule="adaptive"))
    assert paper.status[0, PICK_INDEX] == Status.TRACK_LOST  # the paper's rule needs the last frame's pixel
    kalman = fuse_window(lost, np.isfinite(lost).all(axis=-1), z, T, t, CAM, cfg)
    assert kalman.status[0, PICK_INDEX] == Status.OK  # the motion model carries the point to the last frame


def test_config_checks_name_the_field():
    for kwargs, field in (({"rule": "mode"}, "rule"), ({"keypoints": "x"}, "keypoints"),
                          ({"sample_window_px": 4}, "sample_window_px"), ({"cluster_gap_m": 0}, "cluster_gap_m"),
                          ({"temporal_cluster_share": 0}, "temporal_cluster_share"),
                          ({"depth_sampling": "mode"}, "depth_sampling")):
        with pytest.raises(LocalizeError, match=field):
            LocalizeConfig(**kwargs)


WINDOW = 8  # frames of the recorded window below


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """WINDOW frames of seed 3 at 3 m/s, recorded once for the tests that localize on them."""
    from harvest.commands.sweep import SeedRecordingSpec, ensure_recordings
    from sim.recording import Recording

    spec = SeedRecordingSpec(seconds=WINDOW / 90.0, wind_speed_mps=3.0)
    return Recording.open(ensure_recordings([3], spec, tmp_path_factory.mktemp("rec"))[0])


def _recorded_args(rec, entries: list) -> tuple:
    """TargetLocalizer.localize's frame arguments (RGB, depth, poses, times, contexts) for the recorded frames."""
    return ([rec.rgb(k) for k in range(len(entries))], np.stack([rec.depth_z16(k) for k in range(len(entries))]),
            np.array([e["T_world_camera"] for e in entries]), np.array([e["t"] for e in entries]), entries)


@pytest.mark.slow
def test_the_episode_and_the_sweep_give_the_same_fused_point_for_the_same_frames(recording):
    """The episode's TargetLocalizer and the sweep's per-window path run the one pipeline on one recording."""
    from perception.localize import localize_window, make_detector, recording_detector_seed
    from perception.pipeline import TargetLocalizer

    rec, n = recording, WINDOW
    det = make_detector("oracle", seed=recording_detector_seed(0, rec.ground_truth["seed"]))
    cfg = LocalizeConfig(frames=n)
    swept = localize_window(rec, n - 1, cfg, det)
    camera = CameraModel.from_json(rec.camera)
    entries = [rec.frames[k] for k in range(n)]
    target = int(np.argmax(swept.has_truth[:, PICK_INDEX] & np.isfinite(swept.estimate_world[:, PICK_INDEX, 0])))
    truth0 = np.array(entries[0]["shoots"][target]["keypoints_world"])
    loc = TargetLocalizer(det, camera, cfg, PICK_INDEX).localize(*_recorded_args(rec, entries), truth0[PICK_INDEX],
                                                                 gate_m=0.02)
    assert loc.detected and loc.detection.shoot_id == swept.shoot_ids[target]
    assert np.isfinite(loc.keypoints_world[PICK_INDEX]).all()
    np.testing.assert_allclose(loc.keypoints_world, swept.estimate_world[target], atol=1e-12, equal_nan=True)


def test_predict_reverting_decays_the_last_deviation_towards_the_window_mean():
    p, m = np.array([[0.010, 0.0, 0.35]]), np.array([[0.0, 0.0, 0.35]])
    np.testing.assert_allclose(predict_reverting(p, m, 0.0, 0.05), p)  # no time left: the last fused point
    np.testing.assert_allclose(predict_reverting(p, m, 0.05, 0.05), m + np.exp(-1.0) * (p - m))
    np.testing.assert_allclose(predict_reverting(p, m, 0.3, 0.0), m)  # time constant 0: the mean
    with pytest.raises(LocalizeError, match="time_constant_s"):
        predict_reverting(p, m, 0.3, -1.0)


def test_the_window_mean_averages_the_accepted_stem_frames_only():
    n = 10
    depth, uv, T, t = _window(n, stem_frames={0, 2, 4, 6, 8})
    cfg = LocalizeConfig(frames=n)
    fused = fuse_window(uv, np.isfinite(uv).all(axis=-1), sample_frames(depth, uv, CAM, cfg), T, t, CAM, cfg)
    cam_mean = (fused.window_mean[0, PICK_INDEX] - T[-1, :3, 3]) @ T[-1, :3, :3]
    assert cam_mean[2] == pytest.approx(0.35 + cfg.stem_radius_m, abs=1e-3)  # background frames never enter
    assert fused.n_used[0, PICK_INDEX] <= 5


def test_a_keypoint_measured_in_fewer_frames_than_the_cluster_share_keeps_agreeing_measurements():
    """Issue 11 at 5 m/s: the pick point left the image after 2 of 10 frames; the temporal cluster needed
    a quarter of N (3) members, so its 2 agreeing measurements were dropped ('depth inconsistent')."""
    n = 10
    depth, uv, T, t = _window(n, stem_frames=set(range(n)))
    uv[0, PICK_INDEX, 2:] = np.nan  # out of the image from frame 2 on
    cfg = LocalizeConfig(frames=n)
    z = sample_frames(depth, uv, CAM, cfg)
    assert np.isfinite(z[0, PICK_INDEX]).sum() == 2
    fused = fuse_window(uv, np.isfinite(uv).all(axis=-1), z, T, t, CAM, cfg)
    assert fused.status[0, PICK_INDEX] == Status.OK and fused.n_used[0, PICK_INDEX] == 2
    assert fused.depth_m[0, PICK_INDEX] == pytest.approx(0.35 + cfg.stem_radius_m, abs=1e-3)  # a still stem
    # Two measurements that disagree (stem, then background) are still 'depth inconsistent', not a guess.
    uv[0, PICK_INDEX, 1, 0] = 39.0
    z = sample_frames(depth, uv, CAM, cfg)
    fused = fuse_window(uv, np.isfinite(uv).all(axis=-1), z, T, t, CAM, cfg)
    assert fused.status[0, PICK_INDEX] == Status.INCONSISTENT


def test_a_near_surface_in_two_of_ten_frames_does_not_beat_the_stem():
    """The share still guards a fully measured window: a leaf 5 cm in front in 2 frames is not the keypoint."""
    n = 10
    depth, uv, T, t = _window(n, stem_frames=set(range(n)))
    depth[[3, 7], :, 30:33] = 300
    cfg = LocalizeConfig(frames=n)
    fused = fuse_window(uv, np.isfinite(uv).all(axis=-1), sample_frames(depth, uv, CAM, cfg), T, t, CAM, cfg)
    assert fused.status[0, PICK_INDEX] == Status.OK and fused.n_used[0, PICK_INDEX] == n - 2
    assert fused.depth_m[0, PICK_INDEX] == pytest.approx(0.35 + cfg.stem_radius_m, abs=1e-3)


class _BlindFor:
    """A detector that reports nothing in the frames whose context index is in `blind`."""

    def __init__(self, detector, blind: set[int]) -> None:
        self.detector, self.blind = detector, blind

    def detect(self, rgb, context):
        return [] if context["index"] in self.blind else self.detector.detect(rgb, context)


def test_a_target_missed_in_the_first_frames_is_reacquired_in_a_later_one(recording):
    """Re-acquisition tries each frame of the window in turn: a detector blind in frames 0-1 still localizes the
    target from frames 2-7 (no keypoints before), and only a window blind throughout is a gate miss."""
    from perception.localize import make_detector, recording_detector_seed
    from perception.pipeline import TargetLocalizer

    rec, n = recording, WINDOW
    camera = CameraModel.from_json(rec.camera)
    entries = [{**rec.frames[k], "index": k} for k in range(n)]
    args = _recorded_args(rec, entries)
    seed = recording_detector_seed(0, rec.ground_truth["seed"])
    full = TargetLocalizer(make_detector("oracle", seed=seed), camera, LocalizeConfig(frames=n), PICK_INDEX)
    shoots = entries[0]["shoots"]
    target = next(i for i, s in enumerate(shoots) if np.isfinite(np.array(s["keypoints_world"])[PICK_INDEX]).all()
                  and np.array(s["visibility"])[PICK_INDEX] > 0)
    pick0 = np.array(shoots[target]["keypoints_world"])[PICK_INDEX]
    whole = full.localize(*args, pick0, gate_m=0.02)
    assert whole.detected and np.isfinite(whole.keypoints_world[PICK_INDEX]).all()

    late = TargetLocalizer(_BlindFor(make_detector("oracle", seed=seed), {0, 1}), camera, LocalizeConfig(frames=n),
                           PICK_INDEX).localize(*args, pick0, gate_m=0.02)
    assert late.detected and late.detection.shoot_id == whole.detection.shoot_id
    assert np.isnan(late.tracks_px[:, :2]).all() and np.isfinite(late.tracks_px[PICK_INDEX, 2:]).all()
    assert int(late.frames_used[PICK_INDEX]) <= n - 2
    truth = np.array(entries[-1]["shoots"][target]["keypoints_world"])[PICK_INDEX]
    assert np.linalg.norm(late.keypoints_world[PICK_INDEX] - truth) < 0.01  # a stem point, within the 10 mm tolerance

    blind = TargetLocalizer(_BlindFor(make_detector("oracle", seed=seed), set(range(n))), camera,
                            LocalizeConfig(frames=n), PICK_INDEX).localize(*args, pick0, gate_m=0.02)
    assert not blind.detected and blind.reason == "gate miss"


class _PosedShoot:
    """A detector that reports one shoot fixed in the world, projected into each frame's pose (context "T")."""

    def __init__(self, intr, points_world: np.ndarray) -> None:
        self.intr, self.points = intr, points_world

    def detect(self, rgb, context):
        T = context["T"]
        uv = project(self.intr, (self.points - T[:3, 3]) @ T[:3, :3])  # (8, 2)
        box = np.r_[uv.min(axis=0) - 5, uv.max(axis=0) + 5]
        return [Detection(uv, np.ones(len(uv)), box, 0.9)]


def test_the_cameras_own_motion_keeps_every_frames_detection_matched():
    # a camera sliding sideways 15 mm a frame past a shoot 0.3 m away: the image moves 30 px a frame, beyond the
    # tracker's 20 px association gate, on a blank image where LK finds nothing. Carried by the frames' poses, the
    # last frame's pixels are matched to every frame's detection and the pick point is fused from all N frames
    intr = Intrinsics(640, 480, 600.0, 600.0, 320.0, 240.0)
    camera = CameraModel(intr)
    n, z = 6, 0.3
    uv0 = np.stack([np.full(8, 200.0), 420.0 - 20.0 * np.arange(8)[::-1]], axis=-1)  # a vertical shoot
    points = deproject(intr, uv0, np.full(8, z))  # (8, 3): world = the first camera's frame
    T = np.repeat(np.eye(4)[None], n, axis=0)
    T[:, 0, 3] = 0.015 * np.arange(n)
    rgb = [np.full((480, 640, 3), 128, np.uint8)] * n
    depth = np.full((n, 480, 640), round(z / camera.depth_scale_m), np.uint16)
    contexts = [{"index": i, "T": T[i]} for i in range(n)]
    used = {}
    for ego in (True, False):
        cfg = LocalizeConfig(frames=n, stem_radius_m=0.0, ego_motion=ego)
        loc = TargetLocalizer(_PosedShoot(intr, points), camera, cfg, PICK_INDEX).localize(
            rgb, depth, T, np.arange(n) / camera.fps, contexts, points[PICK_INDEX], 0.02)
        used[ego] = int(loc.frames_used[PICK_INDEX])
        if ego:
            np.testing.assert_allclose(loc.keypoints_world[PICK_INDEX], points[PICK_INDEX], atol=1e-3)
    assert 600.0 * 0.015 / z > TrackerConfig().associate_max_px
    assert used[True] == n and used[False] < n
