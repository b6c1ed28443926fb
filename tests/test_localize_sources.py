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


def test_the_live_simulator_gives_the_recordings_fused_points_and_an_rrd(sources, tmp_path):
    """sim:SEED with the recording's scene, rate and standoff localizes the very frames `teasim scene` recorded."""
    from rerun.chunk import RrdReader

    common = ["--detector", "oracle", "--frames", "3"]
    assert main(["localize", "--source", f"recording:{sources / 'rec'}", *common, "--out", str(tmp_path / "r")]) == 0
    assert main(["localize", "--source", "sim:0", "--config", "assets/scenes/ci.toml", "--seconds", "0.05",
                 "--fps", "60", "--standoff-m", "0.35", *common, "--out", str(tmp_path / "s")]) == 0
    (doc_r, r), (doc_s, s) = _points(tmp_path / "r"), _points(tmp_path / "s")
    assert len(r) == len(s) >= 1
    for x, y in zip(r, s):
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        np.testing.assert_allclose(x[np.isfinite(x)], y[np.isfinite(y)], atol=1e-9, rtol=0)
    assert doc_s["metrics"] == doc_r["metrics"]
    chunks = list(RrdReader(str(tmp_path / "s" / "localize.rrd")).stream().to_chunks())
    entities = {c.entity_path for c in chunks}
    assert {"/camera/rgb", "/camera/depth", "/camera/detections", "/camera/fused", "/camera/truth"} <= entities
    fused = [c for c in chunks if c.entity_path == "/camera/fused"]
    n_points = sum(len(v) for c in fused for v in c.to_record_batch().column("Points3D:positions").to_pylist())
    assert n_points == sum(int(np.isfinite(x).all(axis=1).sum()) for x in s)
    assert not list((tmp_path / "s").glob(".*partial*"))


def test_localize_without_rrd_writes_only_keypoints(sources, tmp_path):
    assert main(["localize", "--source", f"recording:{sources / 'rec'}", "--detector", "oracle", "--frames", "3",
                 "--no-rrd", "--out", str(tmp_path / "n")]) == 0
    assert sorted(p.name for p in (tmp_path / "n").iterdir()) == ["keypoints.json"]
