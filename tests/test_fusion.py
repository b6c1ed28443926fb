"""Tests of perception.fusion: each rule on windows with known answers."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.fusion import (
    ARRAY_RULES,
    ESTIMATOR_NAMES,
    RULES,
    Estimator,
    FusionError,
    fuse_depth,
    median_of_valid,
    rms_z_m,
    scaled_threshold_m,
    valid_mask,
)
from sim.errors import ConfigError

NAN = np.nan


def test_rules_list_names_rs_temporal_last():
    assert RULES[-1] == "rs-temporal"
    assert set(ARRAY_RULES) == {"single", "mean", "median", "adaptive", "adaptive-scaled"}


def test_clean_window_adaptive_takes_mean():
    s = np.array([1.000, 1.002, 0.998, 1.004])
    r = fuse_depth(s, threshold_m=0.01)
    assert r.d_hat == pytest.approx(1.001)
    assert r.rule_used == Estimator.MEAN
    assert r.n_valid == 4
    assert r.sigma == pytest.approx(np.std(s))


def test_outlier_switches_adaptive_to_median():
    s = np.array([0.50, 0.50, 0.51, 0.49, 0.80])  # one 30 cm outlier -> sigma ~ 0.12 m > T
    r = fuse_depth(s, threshold_m=0.01)
    assert r.rule_used == Estimator.MEDIAN
    assert r.d_hat == pytest.approx(0.50)
    assert fuse_depth(s, rule="mean").d_hat == pytest.approx(0.56)


def test_invalid_samples_are_ignored_by_every_rule():
    s = np.array([0.0, 0.70, NAN, 0.72, 0.0])
    assert fuse_depth(s, rule="mean").d_hat == pytest.approx(0.71)
    assert fuse_depth(s, rule="median").d_hat == pytest.approx(0.71)
    assert fuse_depth(s, rule="adaptive").d_hat == pytest.approx(0.71)
    assert fuse_depth(s, rule="mean").n_valid == 2
    assert fuse_depth(s, rule="mean").sigma == pytest.approx(0.01)


def test_single_uses_last_frame_only():
    s = np.array([[0.4, 0.5, 0.6], [0.4, 0.5, 0.0]])
    r = fuse_depth(s, rule="single")
    np.testing.assert_array_equal(r.d_hat, [0.6, NAN])
    np.testing.assert_array_equal(r.rule_names(), ["single", "none"])
    np.testing.assert_array_equal(r.n_valid, [3, 2])


@pytest.mark.parametrize("rule", ARRAY_RULES)
def test_all_invalid_window_gives_nan(rule):
    r = fuse_depth(np.array([[0.0, NAN, 0.0], [0.3, 0.3, 0.3]]), rule=rule)
    assert np.isnan(r.d_hat[0]) and np.isnan(r.sigma[0])
    assert r.n_valid[0] == 0 and r.rule_used[0] == Estimator.NONE
    assert r.d_hat[1] == pytest.approx(0.3)


@pytest.mark.parametrize("rule", ["mean", "median", "adaptive", "adaptive-scaled"])
def test_single_valid_sample_is_returned_with_zero_sigma(rule):
    r = fuse_depth(np.array([0.0, 0.0, 1.234, NAN]), rule=rule)
    assert r.d_hat == pytest.approx(1.234)
    assert r.sigma == 0.0 and r.n_valid == 1


def test_even_count_median_is_mean_of_middle_pair():
    s = np.array([0.1, 0.4, 0.2, 0.3, 0.0])
    assert fuse_depth(s, rule="median").d_hat == pytest.approx(0.25)


def test_threshold_is_inclusive():
    s = np.array([0.99, 1.01, 1.05])  # sigma ~ 0.02494
    sigma = float(np.std(s))
    assert fuse_depth(s, threshold_m=sigma).rule_used == Estimator.MEAN
    assert fuse_depth(s, threshold_m=sigma * 0.999).rule_used == Estimator.MEDIAN


def test_rms_formula_matches_shared_notes_table():
    # depth-camera notes 3.1: 4.18 mm at 1 m and 16.7 mm at 2 m for f=383, s=0.08, B=50 mm
    np.testing.assert_allclose(rms_z_m(np.array([1.0, 2.0])), [4.178e-3, 16.71e-3], rtol=1e-3)


def test_adaptive_scaled_keeps_mean_on_clean_far_data():
    rng = np.random.default_rng(1)
    z = 2.0
    s = z + rng.normal(0.0, float(rms_z_m(z)), size=(2000, 10))
    fixed = fuse_depth(s, 0.01, "adaptive")
    scaled = fuse_depth(s, 0.01, "adaptive-scaled")
    assert (fixed.rule_used == Estimator.MEDIAN).mean() > 0.7  # notes section 9: 89 % at 2 m
    assert (scaled.rule_used == Estimator.MEAN).mean() > 0.99


def test_adaptive_scaled_still_rejects_outliers_and_equals_adaptive_near():
    near = np.array([0.5, 0.501, 0.499, 0.5])
    assert fuse_depth(near, rule="adaptive-scaled").d_hat == fuse_depth(near, rule="adaptive").d_hat
    far = np.array([2.0, 2.01, 1.99, 2.0, 2.6])
    r = fuse_depth(far, rule="adaptive-scaled")
    assert r.rule_used == Estimator.MEDIAN and r.d_hat == pytest.approx(2.0)


def test_scaled_threshold_floor_is_T():
    t = scaled_threshold_m(np.array([0.2, 3.0, NAN]), 0.01, k=3.0)
    assert t[0] == 0.01 and t[2] == 0.01
    assert t[1] == pytest.approx(3 * 9 * 0.08 / (383 * 0.05))


def test_vectorised_over_leading_dims_matches_per_row():
    rng = np.random.default_rng(0)
    s = rng.normal(1.0, 0.02, size=(4, 6, 7))
    s[rng.random(s.shape) < 0.2] = 0.0
    r = fuse_depth(s, 0.01, "adaptive")
    assert r.d_hat.shape == (4, 6) and r.rule_used.shape == (4, 6)
    for i in range(4):
        for j in range(6):
            one = fuse_depth(s[i, j], 0.01, "adaptive")
            assert one.d_hat == r.d_hat[i, j] and one.rule_used == r.rule_used[i, j]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.just(0.0), st.floats(0.1, 3.0)), min_size=1, max_size=12))
def test_median_of_valid_matches_numpy(values):
    x = np.array(values)
    valid = valid_mask(x)
    expected = np.median(x[valid]) if valid.any() else NAN
    np.testing.assert_allclose(median_of_valid(x, valid), expected)


def test_median_of_valid_on_empty_axis_is_nan():
    assert median_of_valid(np.zeros((3, 0)), np.zeros((3, 0), bool)).shape == (3,)
    assert np.isnan(median_of_valid(np.zeros((3, 0)), np.zeros((3, 0), bool))).all()


def test_rs_temporal_rule_points_to_its_module():
    with pytest.raises(FusionError, match="perception.rs_temporal"):
        fuse_depth(np.ones(3), rule="rs-temporal")


@pytest.mark.parametrize("kwargs, field", [
    ({"rule": "mode"}, "rule"),
    ({"threshold_m": -0.01}, "threshold_m"),
    ({"threshold_m": float("nan")}, "threshold_m"),
    ({"rule": "adaptive-scaled", "k": 0.0}, "k"),
    ({"rule": "adaptive-scaled", "focal_px": -383.0}, "focal_px"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ConfigError) as info:
        fuse_depth(np.ones(3), **kwargs)
    assert info.value.field == field


@pytest.mark.parametrize("samples", [np.array([0.5, -0.2]), np.array([0.5, np.inf]), np.zeros((3, 0))])
def test_bad_samples_raise(samples):
    with pytest.raises(FusionError, match="samples_m"):
        fuse_depth(samples)


def test_estimator_names_cover_codes():
    assert ESTIMATOR_NAMES == ("none", "single", "mean", "median")
