"""Hand-computed cases for perception.metrics3d."""

import math

import numpy as np
import pytest

from perception.metrics3d import DEFAULT_OKS_K, MetricsError, keypoint_errors_mm, oks, pck, shoot_scale_mm

NAN = np.nan


def test_pck_counts_misses_as_failures_and_is_inclusive():
    e = [1.0, 4.0, 5.0, 6.0, None, NAN, 20.0, 0.0]
    np.testing.assert_allclose(pck(e, [0.0, 5.0, 10.0, 25.0]), [1 / 8, 4 / 8, 5 / 8, 6 / 8])
    assert pck([3.0, 7.0], 5.0) == 0.5


def test_pck_over_any_shape():
    e = np.array([[1.0, 12.0], [NAN, 9.0]])
    np.testing.assert_allclose(pck(e, (5.0, 10.0)), [0.25, 0.5])


def test_oks_hand_case():
    # s=50 mm, k=0.1: exp(-25 / (2 * 2500 * 0.01)) = exp(-0.5)
    got = oks([0.0, 5.0, NAN], 50.0, 0.1)
    assert got == pytest.approx((1.0 + math.exp(-0.5) + 0.0) / 3)


def test_oks_ignores_keypoints_without_truth():
    got = oks([0.0, 5.0, NAN], 50.0, 0.1, has_truth=[True, True, False])
    assert got == pytest.approx((1.0 + math.exp(-0.5)) / 2)
    assert np.isnan(oks([1.0, 2.0], 50.0, 0.1, has_truth=[False, False]))


def test_oks_defaults_give_half_to_four_fifths_for_5mm_on_80mm_shoot():
    per_kp = np.array([oks(np.where(np.arange(8) == i, 5.0, 0.0), 80.0) * 8 - 7 for i in range(8)])
    assert ((per_kp > 0.5) & (per_kp < 0.8)).all()
    assert per_kp[7] == pytest.approx(math.exp(-25 / (2 * 6400 * 0.055 ** 2)))  # pick point, strictest
    assert per_kp[7] == per_kp.min()
    assert DEFAULT_OKS_K.shape == (8,)


def test_oks_batched_scales_and_per_keypoint_k():
    e = np.array([[10.0, 10.0], [10.0, 10.0]])
    got = oks(e, np.array([100.0, 50.0]), np.array([0.1, 0.2]))
    expected = [(math.exp(-100 / (2 * 1e4 * 0.01)) + math.exp(-100 / (2 * 1e4 * 0.04))) / 2,
                (math.exp(-100 / (2 * 2500 * 0.01)) + math.exp(-100 / (2 * 2500 * 0.04))) / 2]
    np.testing.assert_allclose(got, expected)


def test_keypoint_errors_and_scale():
    est = np.array([[0.0, 0.0, 0.0], [NAN, 0.0, 0.0]])
    gt = np.array([[3.0, 4.0, 0.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(keypoint_errors_mm(est, gt), [5.0, NAN])
    shoot = np.zeros((8, 3))
    shoot[0] = [0.0, 60.0, 80.0]
    assert shoot_scale_mm(shoot) == pytest.approx(100.0)


@pytest.mark.parametrize("call, field", [
    (lambda: pck([-1.0], 5.0), "errors_mm"),
    (lambda: pck([], 5.0), "errors_mm"),
    (lambda: pck([1.0], -5.0), "thresholds_mm"),
    (lambda: oks([1.0], 0.0, 0.1), "scale_mm"),
    (lambda: oks([1.0, 2.0], 50.0, [0.1, 0.1, 0.1]), "k"),
    (lambda: shoot_scale_mm(np.zeros((7, 3))), "keypoints_mm"),
])
def test_bad_input_names_the_argument(call, field):
    with pytest.raises(MetricsError) as info:
        call()
    assert info.value.field == field
