"""perception.localize: detection matching, windows, and the integration on simulated seeds.

The integration records 20 seeds once (10 frames each at 90 fps, 3 m/s gusts, camera aimed so the
pick point is 0.3-0.6 m away; about 1.5-2 min on 2 cores) and shares them between the LK test
and the fusion tests; 12 seeds at 5 m/s are recorded for the new pipeline against the old one.
"""

import numpy as np
import pytest

from harvest.commands.sweep import SeedRecordingSpec, ensure_recordings
from perception.detector import Detection, OracleDetector
from perception.fusion import RULES
from perception.localize import (
    CameraModel,
    LocalizeConfig,
    LocalizeError,
    estimate,
    evaluate,
    load_window,
    localize_window,
    make_detector,
    match_detections,
    observe_window,
    recording_detector_seed,
    slice_observation,
)
from perception.metrics3d import pck
from perception.sweep import rank_error_mm
from perception.tracking import track
from sim.keypoints import NUM_KEYPOINTS, PICK_INDEX
from sim.recording import Recording

SEEDS = range(20)
N = 10
WORKING_RANGE_M = (0.3, 0.6)
SPEC = SeedRecordingSpec(seconds=N / 90.0, fps=90.0, wind_speed_mps=3.0, standoff_m=WORKING_RANGE_M)
# The pipeline before issue 11 (what `teasim sweep` tuned): detect once, LK chain, 1x1 depth sample, 2-D check.
OLD = LocalizeConfig(frames=N, rule="adaptive", keypoints="track", depth_sampling="median", sample_window_px=1,
                     stem_radius_m=0.0, depth_range_m=WORKING_RANGE_M)
NEW = LocalizeConfig(frames=N, depth_range_m=WORKING_RANGE_M)  # the default: per-frame keypoints, 3-D Kalman


def _record(seeds, spec, folder):
    return [Recording.open(p) for p in ensure_recordings(seeds, spec, folder)]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    return _record(SEEDS, SPEC, tmp_path_factory.mktemp("recordings"))


@pytest.fixture(scope="module")
def recordings_5mps(tmp_path_factory):
    spec = SeedRecordingSpec(seconds=N / 90.0, fps=90.0, wind_speed_mps=5.0, standoff_m=WORKING_RANGE_M)
    return _record(range(12), spec, tmp_path_factory.mktemp("recordings5"))


def observe_all(recordings, config):
    """One N-frame window per seed, oracle with 1 px noise, keypoints scored in the working range."""
    out = []
    for rec in recordings:
        assert len(rec) == N and abs(rec.camera["fps"] - 90.0) < 10.0
        det = make_detector("oracle", pixel_noise_px=1.0, seed=recording_detector_seed(0, rec.ground_truth["seed"]))
        out.append((CameraModel.from_json(rec.camera), observe_window(rec, N - 1, N, det, config)))
    return out


@pytest.fixture(scope="module")
def observations(recordings):
    return observe_all(recordings, OLD)


def pick_errors(observations, config):
    """Pick-point errors (mm, NaN = missed) of every scored pick point."""
    errs = []
    for cam, obs in observations:
        result = evaluate(obs, estimate(obs, config, cam).world)
        errs.append(result.errors_mm[result.has_truth[:, PICK_INDEX], PICK_INDEX])
    return np.concatenate(errs)


def _with(config, **changes):
    import dataclasses

    return dataclasses.replace(config, **changes)


@pytest.mark.slow
def test_lk_median_error_against_ground_truth_pixels_under_1px(recordings):
    errors = []
    for rec in recordings:
        w = load_window(rec, N - 1, N)
        scored = w.visibility[0] > 0
        tracks = track(list(w.rgb), np.where(scored[..., None], w.keypoints_px[0], np.nan))
        e = np.linalg.norm(tracks.uv_px - w.keypoints_px.transpose(1, 2, 0, 3), axis=-1)  # (S, 8, N)
        errors.append(e[scored][:, 1:])
    errors = np.concatenate(errors)
    assert errors.shape[0] > 200  # scored keypoints over the 20 seeds
    median = rank_error_mm(errors, 0.5)  # a lost point ranks worst
    print(f"LK median error {median:.2f} px over {errors.size} keypoint-frames, lost {np.isnan(errors).mean():.3f}")
    assert median < 1.0
    assert np.isnan(errors).mean() < 0.15


@pytest.mark.slow
def test_adaptive_n10_has_lower_pick_median_error_than_single_frame(observations):
    adaptive, single = pick_errors(observations, OLD), pick_errors(observations, _with(OLD, rule="single"))
    assert adaptive.size >= 20
    print(f"pick median adaptive {rank_error_mm(adaptive, 0.5):.2f} mm, single {rank_error_mm(single, 0.5):.2f} mm "
          f"(misses: {np.isnan(adaptive).mean():.2f}, {np.isnan(single).mean():.2f})")
    assert rank_error_mm(adaptive, 0.5) < rank_error_mm(single, 0.5)


@pytest.mark.slow
@pytest.mark.xfail(reason="the paper's adaptive rule (pre-issue-11 pipeline) reached PCK@10 >= 0.9 on these windows "
                          "until the gusts reached 20 Hz (6794cd6/7e48ffe): 42/47 = 0.894 since; issue 11 stays open",
                   strict=False)
def test_adaptive_n10_pick_pck10_at_least_0_9(observations):
    adaptive = pick_errors(observations, OLD)
    print(f"pick PCK@10 adaptive N=10 T=0.01: {pck(adaptive, 10.0):.3f} over {adaptive.size} pick points")
    assert pck(adaptive, 10.0) >= 0.9


@pytest.mark.slow
def test_ecs_tea_localizes_from_the_image_alone(recordings):
    """The shipped ECS-Tea weights on the same windows: measured 0.59 of pick points detected, PCK@10 0.17
    (the oracle: 1.0 and 0.93); the model's keypoint accuracy is what limits it (docs/model-card.md)."""
    detector = make_detector("ecs-tea")
    found, errors = [], []
    for rec in recordings:
        cam = CameraModel.from_json(rec.camera)
        obs = observe_window(rec, N - 1, N, detector, OLD)
        result = evaluate(obs, estimate(obs, OLD, cam).world)
        scored = result.has_truth[:, PICK_INDEX]
        found.append(np.isfinite(obs.keypoints0_px[scored, PICK_INDEX, 0]))
        errors.append(result.errors_mm[scored, PICK_INDEX])
    found, errors = np.concatenate(found), np.concatenate(errors)
    print(f"ECS-Tea: {found.mean():.2f} of {found.size} pick points detected, PCK@10 {pck(errors, 10.0):.3f}")
    assert found.size >= 20 and found.mean() >= 0.4
    assert pck(errors, 10.0) >= 0.08


@pytest.mark.slow
def test_localize_window_matches_the_observation_path_and_the_window_mean(recordings):
    rec = recordings[0]
    cfg = LocalizeConfig(frames=N, rule="median", depth_range_m=WORKING_RANGE_M)
    det = OracleDetector()
    result = localize_window(rec, N - 1, cfg, det)
    obs = observe_window(rec, N - 1, N, det, cfg)
    cam = CameraModel.from_json(rec.camera)
    again = evaluate(obs, estimate(obs, cfg, cam).world)
    np.testing.assert_array_equal(result.errors_mm, again.errors_mm)
    assert result.errors_mm.shape == (len(result.shoot_ids), NUM_KEYPOINTS)
    assert np.isnan(result.errors_mm[~result.has_truth]).all()
    mean_gt = load_window(rec, N - 1, N).keypoints_world.mean(axis=0)
    np.testing.assert_allclose(result.truth_mean_world, mean_gt)
    assert result.n_tracked.max() <= N


@pytest.mark.slow
def test_slices_share_the_last_frame_and_recheck_consistency(observations):
    _, obs = observations[0]
    for n in (1, 4, N):
        s = slice_observation(obs, n, OLD)
        assert len(s.window) == n and s.window.end == obs.window.end
        np.testing.assert_array_equal(s.tracks.uv_px[..., -1, :], obs.tracks.uv_px[..., -1, :])
        np.testing.assert_array_equal(s.has_truth, obs.has_truth)
        assert s.samples_m.shape[-1] == n
        assert (s.tracks.consistent[..., 0] == s.tracks.valid[..., 0]).all()  # first frame has no step
    with pytest.raises(LocalizeError, match="n_frames"):
        slice_observation(obs, N + 1)


@pytest.mark.slow
@pytest.mark.parametrize("wind", [3, 5])
def test_new_pipeline_beats_the_old_adaptive_rule_and_almost_never_misses(wind, recordings, recordings_5mps):
    """Issue 11: pick PCK@5 mm of the new pipeline >= the old adaptive rule's, and >= 98 % of pick points estimated."""
    recs = recordings if wind == 3 else recordings_5mps
    old = pick_errors(observe_all(recs, OLD), OLD)
    new = pick_errors(observe_all(recs, NEW), NEW)
    assert old.size == new.size >= 20  # the same scored pick points (detection and scoring at the first frame)
    estimated = np.isfinite(new).mean()
    print(f"{wind} m/s, {new.size} pick points: PCK@5 new {pck(new, 5.0):.3f} old {pck(old, 5.0):.3f}; "
          f"estimated new {estimated:.3f} old {np.isfinite(old).mean():.3f}")
    assert pck(new, 5.0) >= pck(old, 5.0)
    assert estimated >= 0.98


def _det(kp, shoot_id=None):
    return Detection(keypoints_px=kp, keypoint_conf=np.ones(NUM_KEYPOINTS), bbox_px=np.zeros(4), score=1.0,
                     shoot_id=shoot_id)


def test_match_detections_by_id_then_by_keypoint_distance():
    truth = np.stack([np.full((NUM_KEYPOINTS, 2), 10.0), np.full((NUM_KEYPOINTS, 2), 100.0),
                      np.full((NUM_KEYPOINTS, 2), 300.0)])
    ids = np.array([4, 7, 9])
    dets = [_det(truth[1] + 1.0, shoot_id=7), _det(truth[0] + 2.0), _det(truth[2] + 50.0)]  # last is gated out
    out = match_detections(dets, ids, truth)
    np.testing.assert_array_equal(out[1], truth[1] + 1.0)
    np.testing.assert_array_equal(out[0], truth[0] + 2.0)
    assert np.isnan(out[2]).all()


def test_configs_and_choices_fail_naming_the_field():
    with pytest.raises(LocalizeError, match="frames"):
        LocalizeConfig(frames=0)
    with pytest.raises(LocalizeError, match="rule"):
        LocalizeConfig(rule="mode")
    with pytest.raises(LocalizeError, match="threshold_m"):
        LocalizeConfig(threshold_m=-0.01)
    with pytest.raises(LocalizeError, match="depth_range_m"):
        LocalizeConfig(depth_range_m=(0.6, 0.3))
    with pytest.raises(LocalizeError, match="detector"):
        make_detector("yolo")
    with pytest.raises(LocalizeError, match="weights"):
        make_detector("ecs-tea", weights="no/such/ecs-tea.pt")
    assert set(RULES) >= {"adaptive", "rs-temporal"}
    assert recording_detector_seed(0, 1) != recording_detector_seed(0, 2)


def test_camera_model_reads_the_stereo_fields():
    cam = CameraModel.from_json({"width": 640, "height": 480, "fx": 606.5, "fy": 606.1, "ppx": 321.2,
                                 "ppy": 240.7, "model": "inverse_brown_conrady", "coeffs": [0] * 5,
                                 "depth_scale": 0.001, "fps": 83.3, "baseline_m": 0.05, "depth_focal_px": 383.0,
                                 "subpixel_px": 0.08})
    rs = cam.rs_temporal_config()
    assert rs.fps == 83 and rs.disparity_focal_px == 383.0 and rs.baseline_mm == pytest.approx(50.0)
