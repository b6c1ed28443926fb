"""Tests of perception.rs_temporal: the SDK temporal filter on synthetic z16 frames."""

import numpy as np
import pytest

pytest.importorskip("pyrealsense2")

from perception.deproject import Intrinsics  # noqa: E402
from perception.rs_temporal import (  # noqa: E402
    RsTemporalConfig,
    RsTemporalConfigError,
    RsTemporalError,
    RsTemporalFilter,
    rs_temporal_sample,
)

W, H, F, B = 48, 40, 383.0, 0.05
INTR = Intrinsics(W, H, F, F, (W - 1) / 2, (H - 1) / 2, "brown_conrady")


def noisy_plane(n: int, z_m: float, seed: int, s_px: float = 0.08) -> np.ndarray:
    """n z16 frames (mm) of a fronto-parallel plane at z_m with iid disparity noise of s_px."""
    rng = np.random.default_rng(seed)
    d = F * B / z_m + rng.normal(0.0, s_px, size=(n, H, W))
    return np.round(F * B / d * 1000.0).astype(np.uint16)


def disparity_px(z16: np.ndarray) -> np.ndarray:
    """Disparity in px of z16 frames in mm."""
    return F * B * 1000.0 / z16.astype(float)


@pytest.mark.parametrize("alpha", [0.4, 0.2])
def test_static_plane_std_drops_by_ema_factor_without_bias(alpha):
    frames = noisy_plane(80, 1.0, seed=int(alpha * 10))
    with RsTemporalFilter(INTR, RsTemporalConfig(alpha=alpha)) as filt:
        out = np.stack([filt.process(f) for f in frames])
    steady = slice(30, None)
    ratio = disparity_px(out[steady]).std(axis=0).mean() / disparity_px(frames[steady]).std(axis=0).mean()
    assert ratio == pytest.approx(np.sqrt(alpha / (2 - alpha)), rel=0.15)
    bias_mm = out[steady].astype(float).mean() - frames[steady].astype(float).mean()
    assert abs(bias_mm) < 0.3  # z16-domain filtering would be about -1 mm at alpha=0.4


def test_first_frame_after_reset_passes_unchanged():
    frames = noisy_plane(6, 0.8, seed=3)
    with RsTemporalFilter(INTR) as filt:
        for f in frames[:5]:
            filt.process(f)
        assert not np.array_equal(filt.process(frames[5]), frames[5])  # history is being used
        filt.reset()
        np.testing.assert_array_equal(filt.process(frames[5]), frames[5])


@pytest.mark.parametrize("persistence, filled", [(0, False), (3, True), (8, True)])
def test_zero_pixels_follow_persistence(persistence, filled):
    frames = np.full((6, H, W), 700, np.uint16)
    frames[-1, 10:14, 20:24] = 0
    with RsTemporalFilter(INTR, RsTemporalConfig(persistence=persistence)) as filt:
        last = filt.process_window(frames)
    hole = last[10:14, 20:24]
    if filled:
        np.testing.assert_allclose(hole, 700, atol=1)
    else:
        assert (hole == 0).all()
    assert np.abs(last[0:5].astype(int) - 700).max() <= 1


def test_rs_temporal_sample_reads_last_filtered_frame():
    frames = np.full((4, H, W), 900, np.uint16)
    frames[:, 5, 7] = [880, 900, 920, 940]  # jumps are < delta, so the EMA follows them
    with RsTemporalFilter(INTR, RsTemporalConfig(alpha=0.5, delta_32nd_px=100)) as filt:
        z = rs_temporal_sample(frames, np.array([[7.0, 5.0], [0.0, 0.0], [-3.0, 0.0]]), filt)
    # disparity EMA of the four samples lands between the last two; outside the image -> NaN
    assert 0.915 < z[0] < 0.94
    assert z[1] == pytest.approx(0.9)
    assert np.isnan(z[2])


@pytest.mark.parametrize("focal_px, smoothed", [(383.0, True), (None, False)])
def test_delta_is_in_disparity_steps_of_the_chosen_focal(focal_px, smoothed):
    # +30 mm at 1 m: 17.8 steps of 1/32 px at f=383 (< delta 20, blended); 28.4 at the frames' fx=610 (edge)
    intr = Intrinsics(W, H, 610.0, 610.0, (W - 1) / 2, (H - 1) / 2, "inverse_brown_conrady")
    frames = np.full((6, H, W), 1000, np.uint16)
    frames[-1] = 1030
    with RsTemporalFilter(intr, RsTemporalConfig(disparity_focal_px=focal_px)) as filt:
        last = filt.process_window(frames)
    if smoothed:
        assert 1005 < last.mean() < 1025
    else:
        assert (last == 1030).all()


def test_bad_frames_and_settings_raise():
    with pytest.raises(RsTemporalConfigError, match="alpha"):
        RsTemporalConfig(alpha=1.5)
    with pytest.raises(RsTemporalConfigError, match="persistence"):
        RsTemporalConfig(persistence=9)
    with RsTemporalFilter(INTR) as filt:
        with pytest.raises(RsTemporalError, match="uint16"):
            filt.process(np.zeros((H, W), np.float32))
        with pytest.raises(RsTemporalError, match="shape"):
            filt.process(np.zeros((H + 1, W), np.uint16))
    with pytest.raises(RsTemporalError, match="closed"):
        filt.process(np.zeros((H, W), np.uint16))
