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
from harvest.survey import Candidate, merge_candidates, ray_distance_m, shoot_distance_m, worth_a_target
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


def test_a_twin_placed_along_its_survey_view_s_lines_of_sight_is_dropped_by_the_ray_gate():
    """A survey camera at the origin saw the cut shoot 0.55 m out but put it 60 mm nearer along its rays (every
    keypoint scaled by 0.49 / 0.55 about the camera), 3 mm across them (by hand: the median distance of the cut
    shoot's keypoints from those lines of sight is about 3 mm * 0.55 / 0.49 = 3.37 mm, as the lines diverge). Neither
    the pick gate nor the shoot gate holds it (60 mm); the ray gate does; a shoot 60 mm beside it stays."""
    o = np.zeros(3)
    shoot = np.array([[0.0, 0.10 - 0.01 * i, 0.55] for i in range(8)])
    near = shoot * 0.49 / 0.55 + [0.003, 0.0, 0.0]
    twin = dataclasses.replace(cand(near[PICK_INDEX], near), view_origin_m=o)
    beside = dataclasses.replace(cand(shoot[PICK_INDEX] + [0.06, 0.0, 0.0], shoot + [0.06, 0.0, 0.0]), view_origin_m=o)
    # (perpendicular to a ray a few degrees off the optical axis: within 0.1 % of the offset along x)
    assert ray_distance_m(twin.keypoints_world, o, shoot) == pytest.approx(0.003 * 0.55 / 0.49, rel=1e-3)
    assert ray_distance_m(beside.keypoints_world, o, shoot) > 0.05
    assert shoot_distance_m(twin.keypoints_world, shoot) > 0.05
    assert twins_dropped([twin, beside], shoot, 0.03, 0.05) == [twin, beside]
    assert twins_dropped([twin, beside], shoot, 0.03, 0.05, 0.015) == [beside]
    unknown = dataclasses.replace(twin, view_origin_m=None)  # no survey camera: the ray test drops nothing
    assert twins_dropped([unknown], shoot, 0.03, 0.05, 0.015) == [unknown]
    assert np.isnan(ray_distance_m(np.full((8, 3), np.nan), o, shoot))


def test_merged_candidates_keep_the_camera_of_the_view_they_keep():
    from perception.detector import Detection

    def det(score, pick):
        kp = np.zeros((8, 2))
        return Detection(kp, np.ones(8), np.zeros(4), score), fused(pick)

    (d1, k1), (d2, k2) = det(0.6, [1.0, 0.0, 2.0]), det(0.9, [1.0, 0.01, 2.0])
    cands = merge_candidates([(d1, k1, np.array([0.0, 0.0, 1.0])), (d2, k2, np.array([0.0, 0.5, 1.0]))])
    assert len(cands) == 1 and cands[0].views == 2
    assert np.allclose(cands[0].view_origin_m, [0.0, 0.5, 1.0]) and np.allclose(cands[0].pick_world, k2[PICK_INDEX])
    assert merge_candidates([(d1, k1)])[0].view_origin_m is None


def _episode_with_a_twin(monkeypatch: pytest.MonkeyPatch, gate_m: float, shoot_gate_m: float = 0.0,
                         pick_only_m: float = 0.0):
    """The CI scene's first candidate and a twin of it 20 mm farther from the base (as a second view's placement
    would be), the only two candidates; with `pick_only_m`, the twin is the candidate with only its pick point
    moved that far sideways, level and across the line from the base (a pick keypoint placed off its shoot; the
    rest on it; moved away from the base, as before session 17's shorter settling, it leaves the arm's reach after
    the first cut, and towards the base the twin is chosen first)."""
    survey = Episode.survey

    def with_twin(self):
        cands = survey(self)
        first = min((c for c in cands if worth_a_target(c, self.config.min_score, self.config.min_score_one_view)),
                    key=lambda c: float(np.linalg.norm(c.pick_world - self.base)))
        away = first.pick_world - self.base
        away[2] = 0.0
        kp = first.keypoints_world + 0.02 * away / np.linalg.norm(away)
        if pick_only_m:
            kp = first.keypoints_world.copy()
            side = np.array([-away[1], away[0], 0.0])
            kp[PICK_INDEX] += pick_only_m * side / np.linalg.norm(side)
        twin = dataclasses.replace(first, keypoints_world=kp)
        return [first, twin]

    monkeypatch.setattr(Episode, "survey", with_twin)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=2,
                        duplicate_gate_m=gate_m, duplicate_shoot_gate_m=shoot_gate_m,
                        duplicate_ray_gate_m=0.0)  # the twins here lie near the first's survey rays: that gate apart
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


def test_a_twin_with_its_pick_point_40_mm_off_spends_no_attempt_with_the_shoot_gate(monkeypatch):
    kept = _episode_with_a_twin(monkeypatch, 0.03, 0.0, pick_only_m=0.04)
    assert len(kept.targets) == 2 and kept.targets[0].cut_success and kept.duplicates == 0
    dropped = _episode_with_a_twin(monkeypatch, 0.03, 0.05, pick_only_m=0.04)
    assert len(dropped.targets) == 1 and dropped.targets[0].cut_success and dropped.duplicates == 1


def test_a_different_shoot_dropped_as_a_twin_is_a_lost_target():
    """Scoring: a twin gate so wide (1 m) that after the first cut it drops every other candidate. The shoots
    the default run went on to attempt are then not silently out of the count: each is a lost target noted
    'dropped as a twin of a cut shoot'."""
    scene = SceneConfig.from_toml(CI).with_seed(0)
    runs = {gate: Episode(EpisodeConfig(scene=scene, detector="oracle", targets=3, duplicate_shoot_gate_m=gate)).run()
            for gate in (0.05, 1.0)}
    default, wide = runs[0.05], runs[1.0]
    assert default.targets[0].cut_success and wide.targets[0].shoot_id == default.targets[0].shoot_id
    later = {t.shoot_id for t in default.targets[1:] if t.cut_attempted}
    assert later  # the default run attempted more than one shoot
    dropped = {t.shoot_id for t in wide.targets if t.note.startswith("dropped as a twin")}
    assert later <= dropped
    assert sum(t.cut_attempted for t in wide.targets) == 1
    report = build_report(wide, "test")
    cut = sum(t.cut_success for t in wide.targets)
    assert report["metrics"]["harvest_success_rate"] == pytest.approx(cut / len(wide.targets))
    assert len(wide.targets) >= 1 + len(dropped)
