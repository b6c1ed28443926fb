"""`teasim localize` runs the one pipeline on any frame source: a recording and the bag exported from it give
identical fused points; with the recording's ground truth it scores them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harvest.cli import main


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    root = tmp_path_factory.mktemp("loc")
    assert main(["scene", "--config", "assets/scenes/ci.toml", "--seconds", "0.05", "--fps", "60", "--standoff-m", "0.35",
                 "--out", str(root / "rec"), "--bag", str(root / "rec.mcap")]) == 0
    return root


def _points(path):
    doc = json.loads((path / "keypoints.json").read_text())
    return doc, [np.array(s["keypoints_world_m"], float) for w in doc["windows"] for s in w["shoots"]]


@pytest.mark.slow
def test_recording_and_bag_give_identical_fused_points(sources, tmp_path):
    for name, spec in (("a", f"recording:{sources / 'rec'}"), ("b", f"bag:{sources / 'rec.mcap'}")):
        assert main(["localize", "--source", spec, "--detector", "ecs-tea", "--frames", "3", "--out",
                     str(tmp_path / name)]) == 0
    (doc_a, a), (doc_b, b) = _points(tmp_path / "a"), _points(tmp_path / "b")
    assert len(a) == len(b) >= 1 and any(np.isfinite(x).any() for x in a)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        np.testing.assert_allclose(x[np.isfinite(x)], y[np.isfinite(y)], atol=1e-9, rtol=0)
    assert "metrics" in doc_a and "metrics" not in doc_b  # only the recording has ground truth


def test_oracle_on_a_recording_is_scored_against_ground_truth(sources, tmp_path):
    assert main(["localize", "--source", f"recording:{sources / 'rec'}", "--detector", "oracle", "--frames", "3",
                 "--out", str(tmp_path / "o")]) == 0
    doc, pts = _points(tmp_path / "o")
    m = doc["metrics"]
    assert m["matched_shoots"] >= 1 and m["pick_error_mm_median"] < 10.0 and 0.0 < m["oks_mean"] <= 1.0
    shoot = doc["windows"][0]["shoots"][0]
    assert np.array(shoot["keypoints_camera_m"], float).shape == (8, 3) and len(shoot["valid_frames"]) == 8


@pytest.mark.parametrize("argv, needle", [
    (["--source", "webcam:0"], "--source"),
    (["--source", "recording:/no/such/dir"], "--source"),
    (["--source", "bag:/no/such.mcap", "--detector", "oracle"], "bag"),
    (["--source", "recording:.", "--frames", "0"], "--frames"),
])
def test_bad_sources_are_named(argv, needle, tmp_path, capsys):
    assert main(["localize", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
