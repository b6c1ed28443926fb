"""A shoot the survey placed twice is two candidates; once it is cut, the other one is dropped (duplicate_gate_m)
instead of being spent on as a target whose shoot is gone (a certain gate miss)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import sim  # noqa: F401
from harvest.episode import Episode, EpisodeConfig, twins_dropped
from harvest.report import build_report
from harvest.survey import Candidate, shoot_distance_m
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig

CI = Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml"


def cand(pick, rest=None) -> Candidate:
    kp = np.full((8, 3), np.nan) if rest is None else np.array(rest, float)
    kp[PICK_INDEX] = pick
    return Candidate(kp, 0.8, 0.9)


def fused(pick) -> np.ndarray:
    kp = np.full((8, 3), np.nan)
    kp[PICK_INDEX] = pick
    return kp


def test_candidates_within_the_gate_of_the_cut_pick_point_are_dropped():
    a, b, c = cand([1.0, 0.0, 2.0]), cand([1.0, 0.029, 2.0]), cand([1.0, 0.0, 2.031])
    cut = fused([1.0, 0.0, 2.0])
    assert twins_dropped([a, b, c], cut, 0.03) == [c]  # 0 and 29 mm away; 31 mm is kept
    assert twins_dropped([a, b, c], cut, 0.0) == [a, b, c]
    assert twins_dropped([a, b, c], np.full((8, 3), np.nan), 0.03, 0.05) == [a, b, c]  # nothing known: kept


def test_a_twin_whose_pick_point_sits_a_node_off_is_dropped_by_its_whole_shoot():
    """One survey view put the pick point 40 mm down the stem, the other seven keypoints 4 mm from the cut
    shoot's: median distance 4 mm (by hand), so the shoot gate drops it; a shoot 120 mm away stays."""
    shoot = np.array([[0.0, 0.0, 0.10 - 0.01 * i] for i in range(8)]) + [1.0, 0.0, 2.0]
    cut = shoot.copy()
    twin = cand(shoot[PICK_INDEX] + [0.0, 0.0, -0.040], shoot + [0.0, 0.004, 0.0])
    other = cand(shoot[PICK_INDEX] + [0.12, 0.0, 0.0], shoot + [0.12, 0.0, 0.0])
    assert shoot_distance_m(twin.keypoints_world, cut) == pytest.approx(0.004)
    assert shoot_distance_m(other.keypoints_world, cut) == pytest.approx(0.12)
    assert twins_dropped([twin, other], cut, 0.03) == [twin, other]  # the pick gate alone keeps it (40 mm)
    assert twins_dropped([twin, other], cut, 0.03, 0.05) == [other]
    half = cut.copy()
    half[:4] = np.nan  # only the lower four keypoints fused: the median runs over the four known in both
    assert shoot_distance_m(twin.keypoints_world, half) == pytest.approx(np.median([0.004] * 3 + [np.hypot(0.004, 0.04)]))
    assert np.isnan(shoot_distance_m(np.full((8, 3), np.nan), cut))


def _episode_with_a_twin(monkeypatch: pytest.MonkeyPatch, gate_m: float, shoot_gate_m: float = 0.0,
                         pick_only_m: float = 0.0):
    """The CI scene's first candidate and a twin of it 20 mm farther from the base (as a second view's placement
    would be), the only two candidates; with `pick_only_m`, the twin is the candidate with only its pick point
    moved that far away from the base (a pick keypoint placed off its shoot; the rest on it)."""
    survey = Episode.survey

    def with_twin(self):
        cands = survey(self)
        first = min((c for c in cands if c.score >= self.config.min_score and c.pick_conf > 0),
                    key=lambda c: float(np.linalg.norm(c.pick_world - self.base)))
        away = first.pick_world - self.base
        away[2] = 0.0
        kp = first.keypoints_world + 0.02 * away / np.linalg.norm(away)
        if pick_only_m:
            kp = first.keypoints_world.copy()
            kp[PICK_INDEX] += pick_only_m * away / np.linalg.norm(away)
        twin = dataclasses.replace(first, keypoints_world=kp)
        return [first, twin]

    monkeypatch.setattr(Episode, "survey", with_twin)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=2,
                        duplicate_gate_m=gate_m, duplicate_shoot_gate_m=shoot_gate_m)
    return Episode(cfg).run()


def test_the_twin_of_a_cut_shoot_spends_no_attempt(monkeypatch):
    kept = _episode_with_a_twin(monkeypatch, 0.0)
    assert len(kept.targets) == 2 and kept.targets[0].cut_success
    assert kept.targets[1].note.startswith("gate miss")  # its shoot is gone: a target lost for nothing
    dropped = _episode_with_a_twin(monkeypatch, 0.03)
    assert len(dropped.targets) == 1 and dropped.targets[0].cut_success
    assert dropped.targets[0].shoot_id == kept.targets[0].shoot_id  # the same first cut
    assert dropped.duplicates == 1 and kept.duplicates == 0
    report = build_report(dropped, "test")
    assert report["metrics"]["duplicate_candidates"] == 1 == report["row"]["totals"]["duplicate_candidates"]
    assert report["metrics"]["harvest_success_rate"] == 1.0


def test_a_twin_with_its_pick_point_a_node_down_spends_no_attempt_with_the_shoot_gate(monkeypatch):
    kept = _episode_with_a_twin(monkeypatch, 0.03, 0.0, pick_only_m=0.04)
    assert len(kept.targets) == 2 and kept.targets[0].cut_success and kept.duplicates == 0
    dropped = _episode_with_a_twin(monkeypatch, 0.03, 0.05, pick_only_m=0.04)
    assert len(dropped.targets) == 1 and dropped.targets[0].cut_success and dropped.duplicates == 1
