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
from harvest.survey import Candidate
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig

CI = Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml"


def cand(pick) -> Candidate:
    kp = np.full((8, 3), np.nan)
    kp[PICK_INDEX] = pick
    return Candidate(kp, 0.8, 0.9)


def test_candidates_within_the_gate_of_the_cut_pick_point_are_dropped():
    a, b, c = cand([1.0, 0.0, 2.0]), cand([1.0, 0.029, 2.0]), cand([1.0, 0.0, 2.031])
    assert twins_dropped([a, b, c], np.array([1.0, 0.0, 2.0]), 0.03) == [c]  # 0 and 29 mm away; 31 mm is kept
    assert twins_dropped([a, b, c], np.array([1.0, 0.0, 2.0]), 0.0) == [a, b, c]
    assert twins_dropped([a, b, c], np.full(3, np.nan), 0.03) == [a, b, c]  # no fused point: nothing known


def _episode_with_a_twin(monkeypatch: pytest.MonkeyPatch, gate_m: float):
    """The CI scene's first candidate and a twin of it 20 mm farther from the base (as a second view's placement
    would be), the only two candidates."""
    survey = Episode.survey

    def with_twin(self):
        cands = survey(self)
        first = min((c for c in cands if c.score >= self.config.min_score and c.pick_conf > 0),
                    key=lambda c: float(np.linalg.norm(c.pick_world - self.base)))
        away = first.pick_world - self.base
        away[2] = 0.0
        twin = dataclasses.replace(first, keypoints_world=first.keypoints_world + 0.02 * away / np.linalg.norm(away))
        return [first, twin]

    monkeypatch.setattr(Episode, "survey", with_twin)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=2,
                        duplicate_gate_m=gate_m)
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
