"""A row episode (`teasim episode --trees 2`): the base rides the rail to each tree's station, each tree's shoots
are attempted from its own station (out of the arm's reach from any other), and the row's totals are the sums of
its trees' and agree with the targets listed."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

import sim  # noqa: F401
from harvest.cli import main
from harvest.report import COUNT_KEYS, TREE_KEYS
from sim.arm import UR5E_A, UR5E_D
from sim.scene import SceneConfig
from sim.tree import generate_layout

CI = Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml"
ROW = "\n[row]\ncount = 2\nspacing_m = 2.5\nseeds = [0, 5]\n"
# Farthest the cutter can be from the shoulder (base + d1): every other link length and offset, and the cutter.
REACH_M = sum(abs(a) for a in UR5E_A) + sum(UR5E_D[1:]) + 0.14


@pytest.fixture(scope="module")
def row_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("row")
    toml = tmp / "row.toml"
    toml.write_text(CI.read_text() + ROW)
    rc = main(["episode", "--config", str(toml), "--trees", "2", "--seed", "0", "--wind-speed", "1.0",
               "--detector", "oracle", "--targets", "2", "--frames", "4", "--no-rrd", "--out", str(tmp / "out")])
    assert rc == 0
    return json.loads((tmp / "out" / "report.json").read_text()), SceneConfig.from_toml(toml)


def test_each_tree_is_harvested_from_its_own_station(row_run):
    report, cfg = row_run
    row = report["row"]
    assert row["count"] == 2 and [t["tree"] for t in row["trees"]] == [0, 1]
    assert [t["seed"] for t in row["trees"]] == [0, 5]
    # where the base stood: the configured base moved k * spacing along the row's +y (direction 90 deg)
    stations = [np.asarray(cfg.arm.base_pos_m) + [0.0, 2.5 * k, 0.0] for k in range(2)]
    for k, tree in enumerate(row["trees"]):
        assert all(key in tree for key in TREE_KEYS)
        np.testing.assert_allclose(tree["station_base_pos_m"], stations[k], atol=1e-3)
    assert row["trees"][0]["travel_s"] == 0 and row["trees"][1]["travel_s"] > 2.5 / 0.5  # at most 0.5 m/s
    # which tree a shoot grows on, from the trees' own layouts (shoots are numbered on from tree to tree)
    sizes = [len(generate_layout(dataclasses.replace(cfg.tree, seed=s)).twigs) for s in (0, 5)]
    tree_of = np.repeat([0, 1], sizes)
    attempted = {0: 0, 1: 0}
    for t in report["targets"]:
        if t["shoot_id"] is None:
            continue
        assert t["tree"] == tree_of[t["shoot_id"]] == t["station"], t
        if t["cut"]["attempted"]:
            attempted[t["station"]] += 1
        if t["cut"]["success"]:  # the cutter was at the true pick point: reachable from this station only
            pick = np.asarray(t["keypoints_gt_world_m"][7])
            dist = [float(np.linalg.norm(pick - (s + [0.0, 0.0, UR5E_D[0]]))) for s in stations]
            assert dist[t["station"]] < REACH_M < dist[1 - t["station"]], dist
    assert attempted[0] >= 1 and attempted[1] >= 1
    assert sum(t["cut"]["success"] for t in report["targets"]) >= 2


def test_row_totals_are_the_sums_of_the_trees_and_match_the_targets(row_run):
    report, _ = row_run
    row, targets, metrics = report["row"], report["targets"], report["metrics"]
    for key in COUNT_KEYS:
        assert row["totals"][key] == sum(t["counts"][key] for t in row["trees"]), key
    totals = row["totals"]
    assert totals["targets"] == len(targets)
    assert totals["cuts_attempted"] == sum(t["cut"]["attempted"] for t in targets)
    assert totals["cuts_successful"] == sum(t["cut"]["success"] for t in targets)
    assert totals["detected"] == sum(t["detected"] for t in targets)
    assert totals["arm_tree_contacts"] == metrics["arm_tree_contacts"] == sum(t["arm_tree_contacts"] for t in targets)
    for key in ("in_scope_shoots", "unreachable_candidates", "rejected_candidates"):
        assert totals[key] == metrics[key], key
    assert math.isclose(metrics["harvest_success_rate"], totals["cuts_successful"] / totals["targets"], abs_tol=1e-6)
    for tree in row["trees"]:
        mine = [t for t in targets if t["station"] == tree["tree"]]
        assert tree["counts"]["targets"] == len(mine) >= 1
        assert math.isclose(tree["metrics"]["harvest_success_rate"],
                            sum(t["cut"]["success"] for t in mine) / len(mine), abs_tol=1e-6)


def test_trees_the_config_cannot_hold_are_refused_naming_the_flag(tmp_path, capsys):
    toml = tmp_path / "row.toml"
    toml.write_text(CI.read_text() + ROW)  # two seeds
    assert main(["episode", "--config", str(toml), "--trees", "3", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--trees=3" in err and "row.seeds" in err
    assert not (tmp_path / "o").exists()
