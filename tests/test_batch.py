"""teasim batch: Wilson intervals, the grid, local and Ray backends, resume, failing cells, tables and figures."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import cv2
import numpy as np
import pytest
from scipy.stats import binomtest

from harvest.batch import BatchGrid, Cell, LocalBackend, RayBackend, run_batch
from harvest.batch.figures import write_figures
from harvest.batch.run import load_records, record_path
from harvest.batch.tables import EPISODE_COLUMNS, episode_row, outcome, write_tables
from harvest.cli import main
from harvest.episode import EpisodeConfig
from harvest.localization import LocalizationConfig
from harvest.stats import wilson_interval
from sim.scene import SceneConfig


@pytest.mark.parametrize("k, n, lo, hi", [
    # by hand from centre = (k + z^2/2) / (n + z^2), half = z / (n + z^2) sqrt(k (n - k) / n + z^2 / 4), z = 1.96
    (0, 10, 0.0, 0.27753), (5, 10, 0.23659, 0.76341), (10, 10, 0.72247, 1.0), (17, 21, 0.59999, 0.92333),
])
def test_wilson_interval_by_hand(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=2e-5)


@pytest.mark.parametrize("k, n", [(0, 1), (1, 3), (7, 9), (40, 57), (300, 1000)])
def test_wilson_interval_matches_scipy(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_wilson_interval_refuses_impossible_counts():
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    with pytest.raises(ValueError, match="3 of 2"):
        wilson_interval(3, 2)


def _grid(**kw) -> BatchGrid:
    scene = SceneConfig.from_toml("assets/scenes/ci.toml")
    # The open-loop cut: these tests check the batch machinery, not the cut, and it is the cheaper episode (the servo
    # also captures frames through the approach); grids that sweep the approach set it per cell.
    base = EpisodeConfig(scene=scene, detector="oracle", targets=1, approach="open-loop",
                         localization=dataclasses.replace(LocalizationConfig(), frames=4))
    return BatchGrid(base=base, **kw)


def test_grid_cells_are_the_full_product_with_recorded_configs():
    grid = _grid(seeds=(3, 4, 3), wind_speeds_mps=(0.0, 5.0), frames=(4, 6), approaches=("open-loop", "servo"))
    cells = grid.cells()
    assert len(cells) == 2 * 2 * 2 * 2  # the repeated seed runs once
    assert len({c.key for c in cells}) == len(cells)
    for c in cells:
        cfg = EpisodeConfig.from_dict(c.config)
        assert cfg.scene.seed == cfg.scene.tree.seed == cfg.scene.wind.seed == c.settings["seed"]
        assert cfg.scene.wind.mean_speed_mps == c.settings["wind_speed_mps"]
        assert cfg.localization.frames == c.settings["frames"]
        assert cfg.approach == c.settings["approach"]
        assert cfg.scene.tree.n_shoots == 8  # the base (CI scene) is kept


def test_grid_names_the_bad_flag():
    with pytest.raises(Exception, match="--frames"):
        _grid(seeds=(0,), frames=(0,)).cells()


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.mark.slow
def test_local_and_ray_backends_give_the_same_episodes_csv_and_resume_skips(tmp_path):
    cells = _grid(seeds=(0, 1), wind_speeds_mps=(1.0, 5.0)).cells()
    local = run_batch(cells, tmp_path / "local", LocalBackend(workers=2, threads=1))
    assert (local.ran, local.skipped, local.failed) == (4, 0, 0)
    ray_out = run_batch(cells, tmp_path / "ray", RayBackend(workers=2, threads=1))
    assert (ray_out.ran, ray_out.failed) == (4, 0)
    for d in ("local", "ray"):
        write_tables(load_records(cells, tmp_path / d), tmp_path / d)
    rows_local, rows_ray = _rows(tmp_path / "local/episodes.csv"), _rows(tmp_path / "ray/episodes.csv")
    assert len(rows_local) == 4 and all(r["status"] == "done" for r in rows_local)
    assert _without_wall(rows_local) == _without_wall(rows_ray)
    assert (tmp_path / "local/targets.csv").read_text() == (tmp_path / "ray/targets.csv").read_text()
    # a report's config replays the same episode: the stored config is the cell's
    rec = json.loads(record_path(tmp_path / "local", cells[0]).read_text())
    assert EpisodeConfig.from_dict(rec["report"]["config"]) == EpisodeConfig.from_dict(cells[0].config)
    # resume: nothing runs again, nothing is rewritten
    stamps = {c.key: record_path(tmp_path / "local", c).stat().st_mtime_ns for c in cells}
    again = run_batch(cells, tmp_path / "local", LocalBackend(workers=2, threads=1))
    assert (again.ran, again.skipped) == (0, 4)
    assert stamps == {c.key: record_path(tmp_path / "local", c).stat().st_mtime_ns for c in cells}


@pytest.mark.slow
def test_a_failing_cell_is_recorded_and_the_rest_finish(tmp_path):
    good = _grid(seeds=(2,)).cells()[0]
    bad_config = json.loads(json.dumps(good.config))
    bad_config["scene"]["tree"]["n_shoots"] = -3  # refused when the worker builds the config
    bad = Cell("bad-cell", {**good.settings, "seed": 99}, bad_config)
    res = run_batch([bad, good], tmp_path, LocalBackend(workers=2, threads=1))
    assert (res.ran, res.failed) == (2, 1)
    recs = load_records([bad, good], tmp_path)
    assert [r["status"] for r in recs] == ["error", "done"]
    assert "n_shoots" in recs[0]["error"]
    rows = [episode_row(r) for r in recs]
    assert rows[0]["status"] == "error" and "harvest_success_rate" not in rows[0] and rows[1]["targets"] >= 1
    # the failed cell runs again on resume, the done one does not
    again = run_batch([bad, good], tmp_path, LocalBackend(workers=1, threads=1))
    assert (again.ran, again.skipped, again.failed) == (1, 1, 1)


def _fake_record(key, seed, detector, wind, outcomes):
    """A finished episode's record with targets whose outcome is given ('ok', 'miss', 'note:<text>'; a note ending
    in 'not a shoot' is a candidate that matched no true shoot)."""
    targets = []
    for o in outcomes:
        ok = o == "ok"
        note = o[5:] if o.startswith("note:") else ""
        targets.append({"shoot_id": None if note.endswith("not a shoot") else 1, "detected": not note,
                        "pick_error_mm": None if note else 3.0,
                        "cut": {"attempted": not note, "error_mm": 2.0 if ok else 15.0, "success": ok,
                                "along_stem_mm": None if note else (1.2 if ok else 12.0),
                                "beside_stem_mm": None if note else (1.6 if ok else 9.0)},
                        "cycle_time_s": 2.0, "arm_tree_contacts": 0, "note": note})
    settings = {"seed": seed, "detector": detector, "wind_speed_mps": wind, "frames": 10, "threshold_m": 0.01,
                "fusion": "adaptive", "approach": "open-loop"}
    metrics = {"pck": {"2": 0, "5": 1, "10": 1, "20": 1}, "oks_mean": 0.9, "pick_error_mm_median": 3.0,
               "detection_rate": 1, "localization_success_rate": 1, "cut_success_rate": 1,
               "harvest_success_rate": 1, "cycle_time_s_mean": 2.0, "arm_tree_contacts": 0, "in_scope_shoots": 3,
               "unreachable_candidates": 0}
    return {"key": key, "settings": settings, "config": {}, "status": "done",
            "report": {"targets": targets, "metrics": metrics, "timing": {"sim_s": 10.0, "wall_s": 5.0},
                       "config": {"localization_tolerance_m": 0.01}}}


def test_summary_pools_targets_over_seeds_and_counts_outcomes(tmp_path):
    recs = [_fake_record("a", 0, "oracle", 3.0, ["ok", "ok", "miss"]),
            _fake_record("b", 1, "oracle", 3.0, ["ok", "note:no pick-point depth"]),
            _fake_record("c", 0, "oracle", 5.0, ["miss", "note:track lost (frame 3)"]),
            _fake_record("d", 1, "oracle", 5.0, ["ok", "note:gate miss: no detection near it; not a shoot"])]
    summary = write_tables(recs, tmp_path)
    g3 = next(g for g in summary if g["settings"]["wind_speed_mps"] == 3.0)
    assert g3["episodes"] == 2 and g3["harvest"]["successes"] == 3 and g3["harvest"]["trials"] == 5
    assert g3["harvest"]["ci95"] == pytest.approx(list(wilson_interval(3, 5)))
    assert g3["detection"]["trials"] == 5 and g3["detection"]["successes"] == 4
    assert g3["cut"]["trials"] == 4 and g3["cut"]["successes"] == 3
    assert g3["outcomes"] == {"harvested": 3, "cut missed": 1, "no pick-point depth": 1}
    assert g3["false_candidates"] == 0 and g3["harvest_true_shoots"] == g3["harvest"]
    g5 = next(g for g in summary if g["settings"]["wind_speed_mps"] == 5.0)
    assert g5["outcomes"] == {"cut missed": 1, "track lost": 1, "harvested": 1, "gate miss": 1}
    # 1 of 4 targets harvested; one of the four was no shoot: 1 of the 3 true-shoot targets
    assert (g5["harvest"]["successes"], g5["harvest"]["trials"]) == (1, 4) and g5["false_candidates"] == 1
    assert (g5["harvest_true_shoots"]["successes"], g5["harvest_true_shoots"]["trials"]) == (1, 3)
    assert "false candidates, lost targets above): 1; harvest of the true-shoot targets 33.3 %" in (
        tmp_path / "summary.md").read_text()
    rows = _rows(tmp_path / "episodes.csv")
    assert list(rows[0]) == list(EPISODE_COLUMNS) and [r["harvested"] for r in rows] == ["2", "1", "0", "1"]
    assert len(_rows(tmp_path / "targets.csv")) == 9
    assert "3/5" in (tmp_path / "summary.md").read_text()
    assert json.loads((tmp_path / "summary.json").read_text())["groups"][0]["harvest"]["trials"] == 5
    # where the four attempted cuts at 3 m/s closed: three harvested (1.2 along, 1.6 beside), one missed (12, 9)
    assert sorted(g3["cut_offsets_mm"]) == [[1.2, 1.6, True]] * 3 + [[12.0, 9.0, False]]
    assert g3["missed_cuts"] == {"missed": 1, "along_stem": 1, "beside_stem": 0, "along_mm_median": 12.0,
                                 "beside_mm_median": 9.0}
    assert "1 mostly along the stem" in (tmp_path / "summary.md").read_text()
    paths = write_figures(summary, tmp_path)
    assert [p.name for p in paths] == ["harvest_vs_wind.png", "outcomes.png", "cut_offsets.png"]
    for p in paths:
        img = cv2.imread(str(p))
        assert img is not None and img.shape[0] > 100 and img.std() > 5  # a picture, not a blank canvas


def test_outcome_names_the_reason_without_its_figures():
    t = {"cut": {"success": False, "attempted": True}, "note": ""}
    assert outcome(t) == "cut missed"
    assert outcome({**t, "note": "gate miss (41 px)"}) == "gate miss"
    assert outcome({**t, "note": "gate miss: the fused pick point left the gate"}) == "gate miss"
    assert outcome({**t, "cut": {"success": True, "attempted": True}}) == "harvested"


def test_a_cut_missed_on_a_mislocalized_point_is_its_own_outcome():
    """Issue 11: a cut that went 33 mm off because the fused pick point was 38 mm off (a leaf's depth) is a
    localization loss; one whose fused point was within the localization tolerance stays 'cut missed'."""
    from harvest.episode import cut_miss_note

    t = {"cut": {"success": False, "attempted": True}}
    assert cut_miss_note(33.26, 38.3, 10.0) == ("cut missed, fused point off (33.3 mm; fused 38.3 mm from the true "
                                                "pick point)")
    assert outcome({**t, "note": cut_miss_note(33.26, 38.3, 10.0)}) == "cut missed, fused point off"
    assert outcome({**t, "note": cut_miss_note(10.9, 1.2, 10.0)}) == "cut missed"
    assert outcome({**t, "note": cut_miss_note(10.9, 10.0, 10.0)}) == "cut missed"  # within: <= tolerance
    assert outcome({**t, "note": cut_miss_note(12.0, float("nan"), 10.0)}) == "cut missed"


def test_a_cut_missed_after_the_arm_met_the_targets_own_leaf_says_so():
    """The target's own leaves and bud in its contact events (not its stem, which the blades must touch) are named
    in the note and make an outcome of their own."""
    from harvest.episode import cut_miss_note, shoot_parts_met

    events = ["approach:servo:cutter_bladel/shoot6_leaf3", "approach:servo:shoot6_stem_a/cutter_bladel",
              "retreat:linear:shoot6_bud/cutter_blader", "approach:servo:cutter_blader/shoot6_leaf3"]
    assert shoot_parts_met(events) == ["bud", "leaf3"]
    assert shoot_parts_met(events[1:2]) == []
    t = {"cut": {"success": False, "attempted": True}}
    note = cut_miss_note(14.72, 2.2, 10.0, ["leaf3"])
    assert note == "cut missed, the arm met its leaf3 (14.7 mm)"
    assert outcome({**t, "note": note}) == "cut missed, the arm met its leaf3"
    assert outcome({**t, "note": cut_miss_note(23.1, 22.0, 10.0, ["bud", "leaf3"])}) == (
        "cut missed, fused point off, the arm met its bud and leaf3")
    assert cut_miss_note(10.9, 1.2, 10.0, []) == "cut missed (10.9 mm)"


def test_cut_offset_by_hand():
    """Along the stem from the pick point towards the leaf3 node, and the distance from the stem's axis line."""
    from harvest.metrics import cut_offset_mm

    pick, node = np.array([0.1, 0.2, 1.5]), np.array([0.1, 0.2, 1.515])  # a vertical stem, node 15 mm up
    along, beside = cut_offset_mm(pick + [0.003, 0.004, 0.020], pick, node)
    assert (along, beside) == (pytest.approx(20.0), pytest.approx(5.0))  # 3-4-5 beside it, 20 mm up
    along, beside = cut_offset_mm(pick + [0.0, 0.0, -0.0189], pick, node)
    assert (along, beside) == (pytest.approx(-18.9), pytest.approx(0.0, abs=1e-9))
    # a stem tilted 45 degrees in x-z; the cutter 10 mm along it and 6 mm out along y
    node = pick + np.array([0.01, 0.0, 0.01])
    along, beside = cut_offset_mm(pick + 0.01 * np.array([1, 0, 1]) / np.sqrt(2) + [0, 0.006, 0], pick, node)
    assert (along, beside) == (pytest.approx(10.0), pytest.approx(6.0))
    assert np.isnan(cut_offset_mm(pick, pick, pick)).all()  # no stem axis
    assert np.isnan(cut_offset_mm(np.full(3, np.nan), pick, node)).all()


def test_a_missed_cut_says_where_on_the_stem_the_blades_closed():
    from harvest.batch.tables import missed_cut_split
    from harvest.episode import cut_miss_note

    t = {"cut": {"success": False, "attempted": True}}
    note = cut_miss_note(26.7, 2.4, 10.0, ["leaf3"], (26.51, 3.2))
    assert note == "cut missed, the arm met its leaf3 (26.7 mm: 26.5 mm up the stem, 3.2 mm beside it)"
    assert outcome({**t, "note": note}) == "cut missed, the arm met its leaf3"
    note = cut_miss_note(19.3, 12.0, 10.0, (), (-18.9, 3.4))
    assert note == ("cut missed, fused point off (19.3 mm: 18.9 mm down the stem, 3.4 mm beside it; fused 12.0 mm "
                    "from the true pick point)")
    assert outcome({**t, "note": note}) == "cut missed, fused point off"
    assert cut_miss_note(10.9, 1.2, 10.0, [], (float("nan"), float("nan"))) == "cut missed (10.9 mm)"

    def target(ok, along, beside):
        return {"cut": {"attempted": True, "success": ok, "along_stem_mm": along, "beside_stem_mm": beside}}
    split = missed_cut_split([target(False, 26.5, 3.2), target(False, -18.9, 3.4), target(False, 2.0, 12.0),
                              target(True, 1.0, 1.0), target(False, None, None),
                              {"cut": {"attempted": False, "success": False}}])
    assert split == {"missed": 3, "along_stem": 2, "beside_stem": 1, "along_mm_median": 18.9,
                     "beside_mm_median": 3.4}
    assert missed_cut_split([]) == {"missed": 0, "along_stem": 0, "beside_stem": 0, "along_mm_median": None,
                                    "beside_mm_median": None}


@pytest.mark.parametrize("argv, needle", [
    (["--seeds", "5-2"], "--seeds"),
    (["--seeds", "0", "--fusion", "bogus"], "--fusion"),
    (["--seeds", "0", "--frames", "0"], "--frames"),
    (["--seeds", "0", "--threshold-m", "nan"], "--threshold-m"),
    (["--seeds", "0", "--wind-speed", "-1"], "--wind-speed"),
    (["--seeds", "0", "--workers", "0"], "--workers"),
    (["--seeds", "0", "--detector", "yolo"], "--detector"),
    (["--seeds", "0", "--config", "no/such.toml"], "--config"),
    (["--seeds", "0", "--targets", "0"], "--targets"),
    (["--seeds", "0", "--approach", "teleport"], "--approach"),
])
def test_bad_flags_are_named(argv, needle, tmp_path, capsys):
    assert main(["batch", *argv, "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "b").exists()


def test_bad_config_file_is_named(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scene.wind]\nspeed = 3\n")
    assert main(["batch", "--seeds", "0", "--config", str(bad), "--out", str(tmp_path / "b")]) == 2
    assert "scene.wind.speed" in capsys.readouterr().err


def test_dry_run_lists_the_grid(tmp_path, capsys):
    assert main(["batch", "--seeds", "0-2", "--wind-speed", "0", "3", "--detector", "oracle",
                 "--config", "assets/scenes/ci.toml", "--dry-run", "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("6 episodes (0 done") and out.count("to run") == 6
    assert not (tmp_path / "b").exists()


def test_episode_toml_config_sets_nested_sections(tmp_path):
    from harvest.commands.batch import base_config

    f = tmp_path / "ep.toml"
    f.write_text("targets = 3\ndetector = 'oracle'\n[scene]\nseed = 0\n[scene.tree]\nn_shoots = 5\n"
                 "[localization]\nframes = 7\n")
    cfg = base_config(f, None)
    assert (cfg.targets, cfg.detector, cfg.scene.tree.n_shoots, cfg.localization.frames) == (3, "oracle", 5, 7)
    assert base_config(f, 2).targets == 2


def test_a_cell_in_flight_at_two_worker_deaths_is_recorded_the_rest_run_again():
    cells = [Cell(k, {}, {}) for k in ("a", "b", "c", "d")]
    deaths, results = {}, []
    again = LocalBackend._after_death(cells[:2], list(reversed(cells[2:])), results.append, deaths)
    assert [c.key for c in again] == ["a", "b", "c", "d"] and results == []
    again = LocalBackend._after_death([cells[0]], list(reversed(again[1:])), results.append, deaths)
    assert [c.key for c in again] == ["b", "c", "d"]
    assert [(r["key"], r["status"]) for r in results] == [("a", "error")] and "died twice" in results[0]["error"]


def test_a_batch_folder_holds_one_grids_tables_another_needs_overwrite(tmp_path, capsys):
    out = tmp_path / "b"
    common = ["batch", "--detector", "oracle", "--config", "assets/scenes/ci.toml", "--targets", "1",
              "--approach", "open-loop", "--workers", "1", "--threads-per-worker", "1", "--out", str(out)]
    assert main([*common, "--seeds", "0"]) == 0
    tables = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert set(tables) == {"episodes.csv", "targets.csv", "summary.md", "summary.json", "harvest_vs_wind.png",
                           "outcomes.png", "cut_offsets.png", "grid.json"}
    assert main([*common, "--seeds", "0"]) == 0  # the same command resumes: nothing to run
    assert "1 already done, 0 to run" in capsys.readouterr().err
    assert main([*common, "--seeds", "1"]) == 2
    assert "another batch grid" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == tables
    assert main([*common, "--seeds", "1", "--overwrite"]) == 0
    assert len(list((out / "episodes").iterdir())) == 2  # both episodes' records kept
    assert (out / "episodes.csv").read_text().count("\n") == 2  # header + the new grid's one episode
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
