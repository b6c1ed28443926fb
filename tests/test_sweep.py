"""teasim sweep end to end on 2 tiny recordings, its flag errors, and perception.sweep's pieces."""

import csv

import numpy as np
import pytest

from harvest.cli import main
from harvest.commands.sweep import SeedRecordingSpec, parse_seeds
from perception.localize import LocalizeError
from perception.pipeline import PIPELINE_RULES as RULES
from perception.sweep import (
    CSV_COLUMNS,
    FIGURES,
    SweepConfig,
    SweepResult,
    best_per_rule,
    per_keypoint_oks,
    rank_error_mm,
    run_sweep,
    summarize,
    window_ends,
)
from sim.errors import ConfigError
from sim.recording import Recording

FRAMES = 3
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """`teasim sweep --seeds 0-1` recording 3 frames per seed into a cache, then its outputs."""
    root = tmp_path_factory.mktemp("sweep")
    argv = ["sweep", "--seeds", "0-1", "--seconds", str(FRAMES / 90.0), "--cache", str(root / "cache"),
            "--frames", "1", "2", "3", "--thresholds", "0.005", "0.01", "--all-depths", "--out", str(root / "out")]
    assert main(argv) == 0
    return root


@pytest.mark.slow
def test_sweep_writes_the_documented_csv_and_figures(swept, capsys):
    out = swept / "out"
    with open(out / "sweep.csv") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        rows = list(reader)
    t_rules, plain = {"adaptive", "adaptive-scaled"}, set(RULES) - {"adaptive", "adaptive-scaled"}
    assert len(rows) == 3 * (len(plain) + 2 * len(t_rules))
    for r in rows:
        assert (r["threshold_m"] == "") == (r["rule"] in plain)
        for col in ("pick_pck_5mm", "all_pck_10mm", "mean_oks", "rejected_share"):
            v = float(r[col])
            assert np.isnan(v) or 0.0 <= v <= 1.0
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    assert not list(out.glob(".*.tmp"))


@pytest.mark.slow
def test_sweep_reuses_cached_recordings_and_prints_the_best(swept, capsys):
    recs = sorted((swept / "cache").iterdir())
    assert len(recs) == 2 and all(len(Recording.open(p)) == FRAMES for p in recs)
    spec = SeedRecordingSpec(seconds=FRAMES / 90.0)
    assert {p.name for p in recs} == {spec.key(0), spec.key(1)}
    argv = ["sweep", "--recordings", *map(str, recs), "--frames", "1", "3", "--thresholds", "0.01",
            "--rules", "single", "adaptive", "rs-temporal", "--all-depths", "--out", str(swept / "out2")]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "best (N, T) per rule" in printed and "rs-temporal" in printed
    assert len((swept / "out2" / "sweep.csv").read_text().splitlines()) == 1 + 3 * 2


@pytest.mark.slow
def test_a_second_sweep_into_the_same_out_needs_overwrite(swept, capsys):
    out = swept / "out"
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    recs = sorted((swept / "cache").iterdir())
    argv = ["sweep", "--recordings", *map(str, recs), "--frames", "1", "--thresholds", "0.01", "--rules", "single",
            "--all-depths", "--out", str(out)]
    assert main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main([*argv, "--overwrite"]) == 0
    assert len((out / "sweep.csv").read_text().splitlines()) == 1 + 1
    assert sorted(p.name for p in out.iterdir()) == sorted(before)
    assert not [p for p in swept.iterdir() if p.name.startswith(".")]


def test_loftr_without_weights_names_the_flag(tmp_path, capsys):
    argv = ["sweep", "--recordings", str(tmp_path), "--tracker", "loftr", "--keypoints", "track",
            "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    assert "--loftr-weights" in capsys.readouterr().err


@pytest.mark.slow
def test_sweep_fusion_is_the_same_as_per_window_localization(swept):
    from perception.localize import LocalizeConfig, localize_window, make_detector, recording_detector_seed

    rec = Recording.open(sorted((swept / "cache").iterdir())[0])
    config = SweepConfig(frames=(FRAMES,), thresholds_m=(0.01,), rules=("adaptive", "rs-temporal", "kalman"),
                         depth_range_m=None)
    result = run_sweep([rec], config)
    det = make_detector(seed=recording_detector_seed(0, rec.ground_truth["seed"]))
    for rule in ("adaptive", "rs-temporal", "kalman"):
        single = localize_window(rec, FRAMES - 1, LocalizeConfig(frames=FRAMES, rule=rule), det)
        keep = single.has_truth.any(axis=-1)
        np.testing.assert_allclose(result.errors_mm[result.combo_index(rule, FRAMES, 0.01)],
                                   single.errors_mm[keep], equal_nan=True)


@pytest.mark.parametrize("flags, flag", [
    (["--rules", "mode"], "--rules"),
    (["--frames", "0"], "--frames"),
    (["--thresholds", "-0.01"], "--thresholds"),
    (["--recordings", "/nonexistent/teasim-recording"], "--recordings"),
    (["--seeds", "5-2"], "--seeds"),
    (["--detector", "yolo"], "--detector"),
])
def test_bad_input_fails_naming_the_flag(flags, flag, tmp_path, capsys):
    argv = ["sweep", "--out", str(tmp_path / "out")] + flags
    if "--recordings" not in flags and "--seeds" not in flags:
        argv += ["--recordings", str(tmp_path)]
    assert main(argv) == 2
    assert flag in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_window_ends_and_seed_ranges():
    assert window_ends(25, 10) == [14, 24]
    assert window_ends(10, 10) == [9]
    assert window_ends(9, 10) == []
    assert window_ends(12, 3, stride=4) == [3, 7, 11]
    assert parse_seeds("3-5") == [3, 4, 5] and parse_seeds("7") == [7]
    with pytest.raises(ConfigError, match="--seeds"):
        parse_seeds("a-b")
    with pytest.raises(ConfigError, match="--standoff-m"):
        SeedRecordingSpec(standoff_m=(0.6, 0.3))


def test_rank_errors_count_misses_as_worst():
    e = np.array([1.0, 2.0, 3.0, np.nan])
    assert rank_error_mm(e, 0.5) == 2.0
    assert rank_error_mm(e, 0.75) == 3.0
    assert rank_error_mm(e, 0.95) == np.inf
    assert rank_error_mm(np.array([np.nan, np.nan, 4.0]), 0.5) == np.inf


def test_config_grid_is_validated_and_rows_per_rule():
    cfg = SweepConfig(frames=(5, 1, 5), thresholds_m=(0.01, 0.002), rules=("single", "adaptive"))
    assert cfg.frames == (1, 5) and cfg.thresholds_m == (0.002, 0.01)
    assert cfg.combos() == [("single", 1, None), ("single", 5, None), ("adaptive", 1, 0.002), ("adaptive", 1, 0.01),
                            ("adaptive", 5, 0.002), ("adaptive", 5, 0.01)]
    for kwargs, flag in (({"frames": (0,)}, "--frames"), ({"thresholds_m": (np.nan,)}, "--thresholds"),
                         ({"rules": ("x",)}, "--rules"), ({"depth_range_m": (1.0, 0.5)}, "--depth-range-m")):
        with pytest.raises(LocalizeError, match=flag):
            SweepConfig(**kwargs)


def _result(errors):
    """A SweepResult over one shoot instance with given (C, 1, 8) errors; combos single/adaptive at N 1, 2."""
    combos = [("single", 1, None), ("single", 2, None), ("adaptive", 2, 0.01)]
    errors = np.asarray(errors, float)
    k = errors.shape[-1]
    return SweepResult(SweepConfig(frames=(1, 2), thresholds_m=(0.01,), rules=("single", "adaptive")), combos,
                       errors, errors, np.zeros(errors.shape + (3,)), np.zeros((1, k, 3)),
                       np.eye(4)[None], np.ones((1, k), bool), np.array([80.0]), {1: 0.0, 2: 0.25},
                       [("r", 1, 0)], 1)


def test_summary_rows_and_best_per_rule():
    e = np.full((3, 1, 8), 1.0)
    e[0, 0, 7] = 12.0  # single N=1: pick point off by 12 mm
    e[1, 0, 7] = np.nan  # single N=2: pick point missed
    rows = summarize(_result(e))
    assert [r["rule"] for r in rows] == ["single", "single", "adaptive"]
    assert rows[0]["pick_pck_10mm"] == 0.0 and rows[0]["pick_median_mm"] == 12.0
    assert rows[1]["pick_missed"] == 1.0 and rows[1]["pick_median_mm"] == np.inf
    assert rows[2]["pick_pck_2mm"] == 1.0 and rows[2]["rejected_share"] == 0.25 and rows[2]["threshold_m"] == 0.01
    assert rows[1]["all_missed"] == pytest.approx(1 / 8)
    best = best_per_rule(rows)
    assert best["single"]["frames"] == 1 and best["adaptive"]["frames"] == 2
    oks_k = per_keypoint_oks(e[0], np.array([80.0]), np.ones((1, 8), bool))
    assert oks_k[7] < oks_k[0] and np.all((oks_k > 0) & (oks_k <= 1))
