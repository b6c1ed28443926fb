"""A headless CI episode (oracle detector, fixed seed, 1 m/s wind): success, PCK, determinism, report, .rrd."""

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

import sim  # noqa: F401
from harvest.cli import main
from harvest.report import METRIC_KEYS, REPORT_KEYS, TARGET_KEYS

CI = Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml"
ARGS = ["episode", "--config", str(CI), "--seed", "0", "--wind-speed", "1.0", "--detector", "oracle",
        "--targets", "4", "--frames", "6"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    assert main(ARGS + ["--out", str(a)]) == 0
    assert main(ARGS + ["--out", str(b), "--no-rrd"]) == 0
    return a, b


def load(folder):
    return json.loads((folder / "report.json").read_text())


def test_report_schema_and_success(runs):
    r = load(runs[0])
    assert tuple(r) == REPORT_KEYS
    assert all(k in r["metrics"] for k in METRIC_KEYS)
    assert set(r["metrics"]["pck"]) == {"2", "5", "10", "20"}
    assert len(r["targets"]) >= 3
    for t in r["targets"]:
        assert all(k in t for k in TARGET_KEYS)
        assert np.array(t["keypoints_gt_world_m"], float).shape == (8, 3)
        assert len(t["keypoint_error_mm"]) == 8 and len(t["fusion"]["rule_used"]) == 8
    m = r["metrics"]
    assert m["harvest_success_rate"] >= 0.8
    picks = np.array([t["pick_error_mm"] if t["pick_error_mm"] is not None else np.inf for t in r["targets"]])
    assert np.mean(picks <= 10.0) >= 0.9  # pick-point PCK@10 mm
    assert r["config"]["scene"]["wind"]["mean_speed_mps"] == 1.0
    assert r["timing"]["sim_s"] > 0 and r["timing"]["wall_s"] > 0


def test_contacts_with_the_target_shoot_are_logged_apart(runs):
    """The blades must touch the target's stem to cut it: those contacts are the target's own (target_contact_events,
    its geoms only), never arm-tree contacts; a cut that closed on its stem touched it."""
    r = load(runs[0])
    cut = [t for t in r["targets"] if t["cut"]["success"]]
    assert cut
    for t in r["targets"]:
        own = f"shoot{t['shoot_id']}_"
        assert all(own in e.rsplit(":", 1)[-1] for e in t["target_contact_events"])
        assert not any(own in e.rsplit(":", 1)[-1] for e in t["arm_tree_contact_events"])
    assert sum(any(f"shoot{t['shoot_id']}_stem" in e for e in t["target_contact_events"]) for t in cut) >= len(cut) / 2


def test_cut_offsets_split_the_cut_error_along_and_beside_the_true_stem(runs):
    """report cut.along_stem_mm / beside_stem_mm are orthogonal parts of cut.error_mm (Pythagoras), and a cut that
    harvested closed within the tolerance both ways."""
    r = load(runs[0])
    cut = [t["cut"] for t in r["targets"] if t["cut"]["attempted"] and t["cut"]["error_mm"] is not None]
    assert cut
    for c in cut:
        assert np.hypot(c["along_stem_mm"], c["beside_stem_mm"]) == pytest.approx(c["error_mm"], abs=2e-4)
        assert c["beside_stem_mm"] >= 0
        if c["success"]:
            assert abs(c["along_stem_mm"]) <= 10.0 and c["beside_stem_mm"] <= 10.0


def test_same_seed_same_report_apart_from_timing(runs):
    a, b = load(runs[0]), load(runs[1])
    a.pop("timing"), b.pop("timing")
    assert a == b


def test_rrd_holds_the_entities_with_logged_values(runs):
    from rerun.chunk import RrdReader

    report = load(runs[0])
    chunks = list(RrdReader(str(runs[0] / "episode.rrd")).stream().to_chunks())
    by_entity = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path, []).append(c)
    for e in ("/world/tree", "/world/arm", "/world/cutter_path", "/world/camera", "/world/camera/rgb",
              "/world/camera/depth", "/world/camera/detections", "/world/camera/boxes", "/world/camera/tracks",
              "/world/keypoints/fused", "/world/keypoints/truth", "/world/keypoints/error",
              "/metrics/pick_error_mm", "/metrics/fusion_sigma_mm", "/metrics/wind_speed_mps"):
        assert e in by_entity, e
    assert all(c.is_static for c in by_entity["/world/tree"])

    def table(entity):
        t = pa.concat_tables([pa.Table.from_batches([c.to_record_batch()]) for c in by_entity[entity]
                              if not c.is_static], promote_options="permissive")
        return t.sort_by("sim_time")

    # pick errors logged equal the report's, in order
    errs = np.concatenate([np.asarray(v, float) for v in table("/metrics/pick_error_mm")["Scalars:scalars"]
                           .to_pylist()])
    expected = [t["pick_error_mm"] for t in report["targets"] if t["pick_error_mm"] is not None]
    np.testing.assert_allclose(errs, expected, atol=1e-3)
    # fused keypoints of the last target equal the report's estimate
    fused = table("/world/keypoints/fused")["Points3D:positions"].to_pylist()[-1]
    est = np.array(report["targets"][len(expected) - 1]["keypoints_est_world_m"], dtype=float)
    np.testing.assert_allclose(np.array(fused), est[np.isfinite(est).all(axis=1)], atol=1e-5)
    # one RGB JPEG and one depth PNG per captured frame; K column-major
    rgb = table("/world/camera/rgb")
    depth = table("/world/camera/depth")
    assert rgb.num_rows == depth.num_rows >= 4 + 6 * len(report["targets"]) - 6
    assert bytes(rgb["EncodedImage:blob"].to_pylist()[0][0][:2]) == b"\xff\xd8"
    K = [k for k in table("/world/camera")["Pinhole:image_from_camera"].to_pylist() if k is not None]
    K = np.array(K[0], dtype=float).reshape(-1)
    assert K[0] > 500 and K[6] > 300  # fx first, ppx in the third column (column-major)


def test_annotation_context_names_the_keypoints(runs):
    from rerun.chunk import RrdReader

    chunks = [c for c in RrdReader(str(runs[0] / "episode.rrd")).stream().to_chunks()
              if c.entity_path == "/world/camera" and c.is_static]
    text = str([c.to_record_batch() for c in chunks])
    assert "pick_point" in text and "bud_tip" in text


@pytest.mark.slow
def test_default_detector_episode_runs_on_the_shipped_weights(tmp_path):
    """Without --detector the episode runs ECS-Tea on the images; its targets are scored against ground truth."""
    args = ["episode", "--config", str(CI), "--seed", "0", "--wind-speed", "1.0", "--targets", "2", "--frames", "4"]
    assert main(args + ["--out", str(tmp_path), "--no-rrd"]) == 0
    r = load(tmp_path)
    assert r["config"]["detector"] == "ecs-tea"
    assert r["targets"] and r["metrics"]["detection_rate"] > 0
    cfg = r["config"]
    for t in r["targets"]:
        assert t["shoot_id"] is None or np.isfinite(np.array(t["keypoints_gt_world_m"], float)).all()
        if t["note"] == "missed in the survey":  # no survey view detected it
            assert t["scores"]["survey_views"] == 0
            continue
        assert t["scores"]["survey_views"] >= 1  # the survey detections merged into the candidate
        # the candidate's survey score passed the threshold; one observation score per frame, a detector score
        assert t["scores"]["survey"] >= cfg["min_score"]
        obs = t["scores"]["observe"]
        assert len(obs) == cfg["localization"]["frames"]
        assert all(x is None or 0.0 < x <= 1.0 for x in obs)
        if t["detected"]:  # the detection that re-acquired the target sits on its tracked pick point
            assert any(x is not None for x in obs)


@pytest.mark.slow
def test_servo_cut_harvests_more_than_the_open_loop_cut_at_5_mps(tmp_path):
    """Issue 11: the same CI scene and seed in 5 m/s gusts; the servo observes from the pre-cut pose and keeps
    the wrist camera in the loop, then waits at the predicted pick point and closes the blades when the cut
    sensor's beams see the stem in the mouth (the camera is blind for the last 8 cm). An xfail from session 12
    (command_speed_limit: 3 of 4 both) to session 17, when frames once the camera has stopped and no pre-cut settle
    before the servo made it 3 of 4 against the open-loop cut's 2 of 4; over seeds the sensed cut harvests 88.6 %
    against 67.1 % at 5 m/s on the fresh seeds 700-709 (docs/harvest.md 'Sensed cut').
    Since session 22 (joint commands scaled as a whole, `command_speed_scaling`) the open-loop cut harvests seed 0's
    4 of 4 as well, so the comparison runs over seeds 0-2 (open-loop 8 of 12 there, the servo 11 of 12)."""
    harvested = {"open-loop": 0, "servo": 0}
    for seed in (0, 1, 2):
        base = ["episode", "--config", str(CI), "--seed", str(seed), "--wind-speed", "5", "--detector", "oracle",
                "--targets", "4", "--no-rrd"]
        for approach in harvested:
            out = tmp_path / f"{approach}-{seed}"
            assert main(base + ["--approach", approach, "--out", str(out)]) == 0
            r = load(out)
            assert r["config"]["approach"] == approach
            harvested[approach] += sum(t["cut"]["success"] for t in r["targets"])
    assert harvested["servo"] > harvested["open-loop"]


def test_ecs_tea_episode_on_the_848x480_stream(tmp_path):
    """The D435i's other stream (848x480: another width, focal and principal point) end to end with ECS-Tea:
    detection letterboxed from the wider image, keypoints back in its pixels, deprojection with its intrinsics.
    Every detected target's fused pick point lies within 5 mm of the true one (an intrinsics slip puts it
    centimetres off) and the CI scene's two targets are cut."""
    cfg = tmp_path / "ci848.toml"
    cfg.write_text(CI.read_text() + '\n[camera]\nresolution = "848x480"\n')
    out = tmp_path / "out"
    assert main(["episode", "--config", str(cfg), "--seed", "0", "--wind-speed", "1.0", "--targets", "2",
                 "--frames", "4", "--out", str(out), "--no-rrd"]) == 0
    r = load(out)
    assert r["config"]["scene"]["camera"]["resolution"] == "848x480" and r["config"]["detector"] == "ecs-tea"
    detected = [t for t in r["targets"] if t["detected"]]
    assert len(detected) == 2
    assert all(t["pick_error_mm"] < 5.0 for t in detected), [t["pick_error_mm"] for t in detected]
    assert sum(t["cut"]["success"] for t in r["targets"]) == 2
