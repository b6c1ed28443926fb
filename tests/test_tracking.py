"""Tests of perception.tracking: LK sub-pixel accuracy, consistency flags, redetect association, LoFTR loading."""

import cv2
import numpy as np
import pytest

from perception.tracking import (
    SOURCE_DETECTED,
    TrackerConfig,
    TrackerError,
    associate_detections,
    consistency_mask,
    flow_from_matches,
    follow,
    lk_step,
    load_loftr,
    track,
    track_loftr,
)

H, W = 120, 160
NAN_PX = float("nan")


def textured(seed: int = 0) -> np.ndarray:
    """A smooth random RGB texture (contrast at a few-pixel scale), uint8 (H, W, 3)."""
    rng = np.random.default_rng(seed)
    grey = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.5)
    grey = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX)
    return np.repeat(grey.astype(np.uint8)[..., None], 3, axis=2)


def shifted(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    """``img`` with its content moved by (du, dv) pixels (bilinear)."""
    m = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


GRID = np.stack(np.meshgrid(np.linspace(40, 120, 4), np.linspace(35, 85, 3)), axis=-1).reshape(-1, 2)


def test_lk_recovers_subpixel_shift():
    img = textured()
    res = track([img, shifted(img, 1.37, -0.62)], GRID)
    assert res.uv_px.shape == (12, 2, 2) and res.valid.all()
    err = res.uv_px[:, 1] - (GRID + [1.37, -0.62])
    assert np.abs(err).max() < 0.1


def test_lk_flags_a_jump_larger_than_epsilon():
    img = textured(1)
    offsets = [(0, 0), (1.0, 0.5), (2.0, 1.0), (7.0, 1.0), (8.0, 1.5)]  # 5 px jump into frame 3
    frames = [shifted(img, du, dv) for du, dv in offsets]
    res = track(frames, GRID[4:8])
    assert res.valid.all()
    np.testing.assert_allclose(res.uv_px[:, -1], GRID[4:8] + [8.0, 1.5], atol=0.15)
    assert res.consistent[:, [0, 1, 2, 4]].all()
    assert not res.consistent[:, 3].any()


def test_lk_loses_points_leaving_the_image_and_keeps_them_lost():
    img = textured(2)
    frames = [img, shifted(img, 4, 0), shifted(img, 8, 0)]
    res = track(frames, np.array([[153.0, 60.0], [60.0, 60.0], [-3.0, 5.0]]))
    assert res.valid[1].all()
    assert not res.valid[0, 2] and np.isnan(res.uv_px[0, 2]).all()  # 161 is past the last column, 159
    assert not res.valid[2].any()  # outside at frame 0


def test_lk_keeps_leading_keypoint_shape():
    img = textured(3)
    kp = np.broadcast_to(GRID[:8].reshape(1, 8, 2), (2, 8, 2))
    res = track([img, shifted(img, 0.5, 0.5)], kp)
    assert res.uv_px.shape == (2, 8, 2, 2) and res.consistent.shape == (2, 8, 2)


def test_consistency_mask_epsilon_jitter_and_invalid():
    steps = np.array([1.0, 1.1, 0.9, 1.0, 2.5, 1.0, 1.05, 4.0])  # 2.5 is jitter, 4.0 a jump
    uv = np.zeros((1, 9, 2))
    uv[0, 1:, 0] = np.cumsum(steps)
    valid = np.ones((1, 9), bool)
    cons = consistency_mask(uv, valid, epsilon_px=3.0, jitter_k=3.0, jitter_min_px=1.0)
    np.testing.assert_array_equal(cons[0], [1, 1, 1, 1, 1, 0, 1, 1, 0])
    # jitter test off (huge floor): only the jump is flagged; an invalid frame is never consistent
    valid[0, 2] = False
    cons = consistency_mask(uv, valid, 3.0, 3.0, jitter_min_px=100.0)
    np.testing.assert_array_equal(cons[0], [1, 1, 0, 1, 1, 1, 1, 1, 0])


def test_single_frame_window_is_consistent_where_valid():
    res = track([textured()], np.array([[50.0, 50.0], [NAN_PX, 3.0]]))
    np.testing.assert_array_equal(res.consistent, [[True], [False]])


def test_consistency_mask_static_track_is_not_jitter():
    uv = np.zeros((3, 6, 2))
    uv[1, :, 0] = [0, 0.01, 0.0, 0.02, 0.3, 0.3]  # tiny noise on a static point stays under the 1 px floor
    uv[2, :, 1] = [0, 0, 0, 0, 0, 3.5]
    cons = consistency_mask(uv, np.ones((3, 6), bool))
    assert cons[:2].all() and not cons[2, 5] and cons[2, :5].all()


def shoots(n: int, seed: int) -> np.ndarray:
    """n synthetic shoots (n, 8, 2) spread over the image."""
    rng = np.random.default_rng(seed)
    base = rng.uniform([40, 40], [600, 300], size=(n, 1, 2))
    return base + np.arange(8)[None, :, None] * np.array([2.0, 15.0])


def test_redetect_associates_shuffled_detections():
    rng = np.random.default_rng(0)
    truth = shoots(4, 1)
    motion = np.array([3.0, -2.0])
    frames, order = [], []
    for t in range(5):
        perm = rng.permutation(4)
        det = truth[perm] + t * motion + rng.normal(0, 0.5, (4, 8, 2))
        if t == 2:
            det = det[perm != 1]  # shoot 1 missed in frame 2
            det[0, 3] = np.nan  # and one keypoint of another shoot not found
        frames.append(det)
        order.append(perm)
    res = associate_detections(truth, frames)
    assert res.uv_px.shape == (4, 8, 5, 2)
    expected = truth[:, :, None] + np.arange(5)[None, None, :, None] * motion
    err = np.linalg.norm(res.uv_px - expected, axis=-1)
    assert np.nanmax(err) < 3.0
    assert not res.valid[1, :, 2].any() and res.valid[1, :, 3].all()  # re-acquired after the miss
    assert (~res.valid[:, :, 2]).sum() == 8 + 1


def test_redetect_gate_rejects_far_detections_and_empty_frames():
    truth = shoots(2, 2)
    far = truth + 50.0
    res = associate_detections(truth, [truth, far, np.zeros((0, 8, 2))])
    assert res.valid[:, :, 0].all() and not res.valid[:, :, 1:].any()


def test_track_dispatch_redetect_needs_detections():
    img = textured()
    with pytest.raises(TrackerError, match="detections"):
        track([img, img], shoots(1, 0), TrackerConfig(method="redetect"))
    res = track([img, img], shoots(1, 0), TrackerConfig(method="redetect"), detections=[shoots(1, 0)] * 2)
    assert res.valid.all()


def test_flow_from_matches_uses_median_within_radius():
    m0 = np.array([[10, 10], [12, 10], [10, 12], [11, 11], [90, 90], [91, 90], [90, 91]], float)
    flow = np.array([[1, 0], [1, 0], [1, 0], [40, 40], [0, 2], [0, 2], [0, 2]], float)  # one outlier near (10, 10)
    new, ok = flow_from_matches(np.array([[11.0, 11.0], [90.0, 90.0], [50.0, 50.0]]), m0, m0 + flow, 5.0, 3)
    np.testing.assert_array_equal(ok, [True, True, False])
    np.testing.assert_allclose(new[:2], [[12.0, 11.0], [90.0, 92.0]])
    _, ok = flow_from_matches(np.array([[1.0, 1.0]]), np.zeros((0, 2)), np.zeros((0, 2)), 5.0, 1)
    assert not ok.any()


def test_loftr_without_weights_raises_tracker_error():
    img = textured()
    with pytest.raises(TrackerError, match="local weights file"):
        track([img, img], GRID, TrackerConfig(method="loftr"))
    with pytest.raises(TrackerError, match="no such weights file"):
        load_loftr("/nonexistent/loftr.ckpt")


def test_track_loftr_with_a_matcher_moves_points_by_matches():
    torch = pytest.importorskip("torch")
    ys, xs = np.mgrid[10:110:6, 10:150:6]
    k0 = np.stack([xs.ravel(), ys.ravel()], axis=-1).astype(np.float32)

    def fake_matcher(pair):
        """Pretend matcher: every grid point moves by (2, -1)."""
        assert pair["image0"].shape == (1, 1, H, W)
        return {"keypoints0": torch.from_numpy(k0), "keypoints1": torch.from_numpy(k0 + [2, -1]),
                "confidence": torch.ones(len(k0))}

    img = textured()
    res = track_loftr([img, img, img], GRID, TrackerConfig(method="loftr"), matcher=fake_matcher)
    np.testing.assert_allclose(res.uv_px[:, 2], GRID + [4.0, -2.0])
    assert res.consistent.all()


def test_load_loftr_accepts_bare_state_dict_and_matcher_prefix(tmp_path):
    torch = pytest.importorskip("torch")
    kornia_feature = pytest.importorskip("kornia.feature")
    torch.manual_seed(0)
    state = kornia_feature.LoFTR(pretrained=None).state_dict()
    key = "backbone.conv1.weight"
    layouts = {"bare.ckpt": state, "lightning.ckpt": {"state_dict": state},
               "prefixed.ckpt": {"state_dict": {f"matcher.{k}": v for k, v in state.items()}}}
    for name, payload in layouts.items():
        torch.save(payload, tmp_path / name)
        net = load_loftr(tmp_path / name)
        assert not net.training
        assert torch.equal(net.state_dict()[key], state[key])
    torch.save({f"model.{k}": v for k, v in list(state.items())[:3]}, tmp_path / "wrong.ckpt")
    with pytest.raises(TrackerError, match="does not fit LoFTR"):
        load_loftr(tmp_path / "wrong.ckpt")
    (tmp_path / "garbage.ckpt").write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(TrackerError, match="garbage.ckpt.*not a torch weights file"):  # the one loader's reasons
        load_loftr(tmp_path / "garbage.ckpt")


@pytest.mark.parametrize("kwargs, field", [({"method": "sift"}, "method"), ({"epsilon_px": 0.0}, "epsilon_px"),
                                           ({"win_size_px": 20}, "win_size_px"), ({"max_level": -1}, "max_level")])
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(TrackerError) as info:
        TrackerConfig(**kwargs)
    assert info.value.field == field


def test_bad_frames_raise():
    with pytest.raises(TrackerError, match="frames_rgb"):
        track([np.zeros((H, W, 3), np.float32)], GRID)
    with pytest.raises(TrackerError, match="frames_rgb"):
        track([textured(), textured()[:-1]], GRID)


def test_follow_carries_pixels_by_the_camera_motion():
    # the image moves 8 px right and 24 px down a frame (26 px: beyond the 20 px association gate), as on a
    # servoed approach; the detections move with it. Matched against frame t-1's pixels they all fall outside the
    # gate; carried by the known motion first, every one is matched
    img = textured(4)
    motion = np.array([8.0, 24.0])
    kp0 = np.array([[40.0, 20.0]]) + np.arange(8)[:, None] * np.array([2.0, 3.0])  # (8, 2): one shoot
    frames = [shifted(img, *(t * motion)) for t in range(4)]
    dets = [[kp0 + t * motion] for t in range(4)]
    assert np.linalg.norm(motion) > TrackerConfig().associate_max_px
    plain, src_plain = follow(frames, kp0[None], dets)
    carried, src = follow(frames, kp0[None], dets, predict_px=lambda t, uv: uv + motion)
    assert (src[0, :, 1:] == SOURCE_DETECTED).all()
    np.testing.assert_allclose(carried.uv_px[0], kp0[:, None] + np.arange(4)[None, :, None] * motion, atol=1e-9)
    assert not (src_plain[0, :, 1] == SOURCE_DETECTED).any()  # frame 1: no match, LK bridges (or loses) them


def test_lk_step_starts_from_a_guess():
    # 30 px in one step is more than the pyramid finds on its own on this texture; from a guess 1 px off it is exact
    img = textured(5)
    pts = GRID[4:8]
    moved, ok = lk_step(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.cvtColor(shifted(img, 30.0, 0.0), cv2.COLOR_RGB2GRAY),
                        pts, TrackerConfig(), guess_px=pts + [29.0, 0.5])
    assert ok.all()
    np.testing.assert_allclose(moved, pts + [30.0, 0.0], atol=0.1)
