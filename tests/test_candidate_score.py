"""The survey's score rule (`min_score`, and `min_score_one_view` for a candidate one survey view saw) and the
selection: which candidates become targets, and the in-scope shoots the rule or an unreachable survey point kept
from being targets are scored as lost, not dropped."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import sim  # noqa: F401
from harvest.episode import Episode, EpisodeConfig
from harvest.results import no_shoot_note, out_of_reach_note
from harvest.survey import merge_candidates, worth_a_target
from perception.detector import Detection
from perception.errors import ConfigError
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig

CI = Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml"


def det(score: float, pick, pick_conf: float = 0.9):
    kw = np.full((8, 3), np.nan)
    kw[PICK_INDEX] = pick
    conf = np.full(8, 0.9)
    conf[PICK_INDEX] = pick_conf
    return Detection(np.zeros((8, 2)), conf, np.zeros(4), score), kw


def test_a_candidate_one_view_saw_needs_the_higher_score():
    a, b = det(0.35, [1.0, 0.0, 2.0]), det(0.33, [1.0, 0.01, 2.0])  # two views, 10 mm apart: one candidate
    (two,) = merge_candidates([a, b])
    assert two.views == 2 and two.score == pytest.approx(0.35)  # the better view's score
    (one,) = merge_candidates([a])
    assert one.views == 1
    assert worth_a_target(two, 0.3, 0.4) and not worth_a_target(one, 0.3, 0.4)
    assert worth_a_target(one, 0.3, 0.35)  # at the threshold counts
    assert not worth_a_target(one, 0.4, 0.2)  # a one-view threshold below min_score asks min_score
    (high,) = merge_candidates([det(0.45, [1.0, 0.0, 2.0])])
    assert worth_a_target(high, 0.3, 0.4)
    (low_two,) = merge_candidates([det(0.29, [1.0, 0.0, 2.0]), det(0.28, [1.0, 0.0, 2.0])])
    assert low_two.views == 2 and not worth_a_target(low_two, 0.3, 0.4)  # below min_score, views or not
    (blind,) = merge_candidates([det(0.9, [1.0, 0.0, 2.0], pick_conf=0.0)])
    assert not worth_a_target(blind, 0.3, 0.4)  # no visible pick point


@pytest.mark.parametrize("value", [1.5, -0.1, float("nan")])
def test_a_bad_one_view_score_is_named(value):
    with pytest.raises(ConfigError, match="min_score_one_view"):
        EpisodeConfig(min_score_one_view=value)


def _episode_with_scores(monkeypatch: pytest.MonkeyPatch, score: float, one_view: float):
    """The CI scene's oracle survey with every candidate's score set to `score` and each seen by one view."""
    import harvest.episode

    def rescored(found, *args, **kw):
        return [dataclasses.replace(c, score=score, views=1) for c in merge_candidates(found, *args, **kw)]

    monkeypatch.setattr(harvest.episode, "merge_candidates", rescored)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=1,
                        min_score_one_view=one_view)
    return Episode(cfg).run()


def test_shoots_seen_only_below_the_score_rule_are_targets_the_survey_missed(monkeypatch):
    """Scored against ground truth: with every candidate at 0.35 from one view and the one-view threshold 0.4,
    nothing is attempted and every in-scope shoot counts as a lost target 'missed in the survey' (before session
    25 they left the count: a higher threshold would have raised the harvest rate for nothing); at 0.3 the same
    survey gives an attempt."""
    dropped = _episode_with_scores(monkeypatch, 0.35, 0.4)
    assert dropped.in_scope > 0 and dropped.survey_detected == 0
    assert len(dropped.targets) == dropped.in_scope
    assert all(t.note == "missed in the survey" and not t.cut_attempted for t in dropped.targets)
    kept = _episode_with_scores(monkeypatch, 0.35, 0.3)
    assert kept.in_scope == dropped.in_scope and kept.survey_detected > 0
    assert kept.targets[0].cut_attempted


def _episode_with_a_shoot_out_of_reach(monkeypatch: pytest.MonkeyPatch, shoot_id: int | None, truth_too: bool,
                                       select_with_stem: bool = False):
    """The CI scene's oracle episode (one attempt) where every plan for a point within 3 cm of shoot `shoot_id`'s
    pick point fails: the selection's plans of its survey point (no stem direction) only, or with `truth_too` the
    scorer's plans of its true point (with the stem) as well."""
    plan = Episode._plan

    def patched(self, pick, stem, *args, **kw):
        if shoot_id is not None and (stem is None or truth_too):
            gi = int(np.flatnonzero(self.scene.shoot_ids == shoot_id)[0])
            if np.linalg.norm(np.asarray(pick) - self.scene.keypoints_world()[gi, PICK_INDEX]) < 0.03:
                return None
        return plan(self, pick, stem, *args, **kw)

    monkeypatch.setattr(Episode, "_plan", patched)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=1,
                        select_with_stem=select_with_stem)
    return Episode(cfg).run()


def test_an_in_scope_shoot_dropped_at_selection_is_a_lost_target(monkeypatch):
    """Scoring: the first target of the default run made unreachable at its survey point only is dropped at the
    selection and counted as a lost target 'out of reach at selection ...' (before session 25 it left the count);
    unreachable at its true point too, it is out of scope for the harvest and no target."""
    first = _episode_with_a_shoot_out_of_reach(monkeypatch, None, False).targets[0]
    assert first.cut_attempted and first.shoot_id is not None
    lost = _episode_with_a_shoot_out_of_reach(monkeypatch, first.shoot_id, False)
    mine = [t for t in lost.targets if t.shoot_id == first.shoot_id]
    assert len(mine) == 1 and not mine[0].cut_attempted and not mine[0].cut_success
    assert mine[0].note.startswith("out of reach at selection")
    assert "planned with an upright stem" in mine[0].note  # the oracle's survey point is within tolerance
    assert any(t.cut_attempted and t.shoot_id != first.shoot_id for t in lost.targets)  # the next candidate
    assert lost.stations[0].unreachable >= 1
    out = _episode_with_a_shoot_out_of_reach(monkeypatch, first.shoot_id, True)
    assert all(t.shoot_id != first.shoot_id for t in out.targets)


def test_a_survey_point_no_approach_from_the_base_reaches_is_planned_along_its_stem(monkeypatch):
    """`select_with_stem`: the default run's first target made unreachable to the stem-less plan only is planned
    again along its survey stem and attempted first, as in the default run; without the option it is dropped."""
    first = _episode_with_a_shoot_out_of_reach(monkeypatch, None, False).targets[0]
    kept = _episode_with_a_shoot_out_of_reach(monkeypatch, first.shoot_id, False, select_with_stem=True)
    assert kept.targets[0].shoot_id == first.shoot_id and kept.targets[0].cut_attempted
    assert kept.stations[0].unreachable == 0
    dropped = _episode_with_a_shoot_out_of_reach(monkeypatch, first.shoot_id, False, select_with_stem=False)
    assert dropped.targets[0].shoot_id != first.shoot_id


def test_a_shoot_only_the_upright_plan_reaches_is_in_scope(monkeypatch):
    """Scoring (since session 27): a shoot whose pick point no plan along its true stem reaches, but the robot's
    own upright-stem plan does, is in scope and a target like any other (before, the scorer planned along the true
    stem only and left such shoots out of scope, so missing them cost nothing)."""
    default = _episode_with_a_shoot_out_of_reach(monkeypatch, None, False)
    first = default.targets[0]
    plan = Episode._plan

    def patched(self, pick, stem, *args, **kw):
        gi = int(np.flatnonzero(self.scene.shoot_ids == first.shoot_id)[0])
        if stem is not None and np.linalg.norm(np.asarray(pick) - self.scene.keypoints_world()[gi, PICK_INDEX]) < 0.03:
            return None
        return plan(self, pick, stem, *args, **kw)

    monkeypatch.setattr(Episode, "_plan", patched)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=1)
    upright_only = Episode(cfg).run()
    assert upright_only.in_scope == default.in_scope > 0
    assert upright_only.targets[0].shoot_id == first.shoot_id and upright_only.targets[0].cut_success


@pytest.mark.parametrize("err_mm, reachable, at_selection, start, words", [
    (0.9, True, False, "out of reach at the edge (", "0.9 mm from the true one"),
    (25.04, True, False, "fused pick point out of reach (", "25.0 mm away, is reachable: a localization error"),
    (25.0, False, False, "out of reach (the true pick point is unreachable too)", ""),
    (0.9, False, False, "out of reach (the true pick point is unreachable too)", ""),
    (10.0, True, True, "out of reach at selection (", "planned with an upright stem"),
    (10.05, True, True, "out of reach at selection (", "10.1 mm from the true one; the true one is reachable: a "
                                                       "localization error"),
])
def test_out_of_reach_notes_name_the_planner_within_tolerance_and_localization_beyond(err_mm, reachable,
                                                                                     at_selection, start, words):
    """A planned point within the localization tolerance (10 mm) of the true one is the planner's loss, beyond it
    localization's; a true point the scorer cannot reach either is out of reach whatever the error."""
    note = out_of_reach_note(err_mm, 10.0, reachable, at_selection=at_selection)
    assert note.startswith(start) and words in note


def test_no_shoot_note_tells_a_misplaced_shoot_from_a_false_detection():
    """By hand: the survey camera at the origin looking along +x, the candidate 0.50 m out. A true pick point
    0.60 m out and 12 mm off the ray is a shoot the survey's depth placed 100 mm nearer; one 50 mm off the ray is
    no match (the nearest true point's distance is given); one behind the camera never matches; a cut shoot
    within 30 mm of the survey point is a second placement of it."""
    o, p = np.zeros(3), np.array([0.5, 0.0, 0.0])
    none = np.zeros((0, 3))
    near_ray = np.array([[0.6, 0.012, 0.0]])
    assert no_shoot_note(p, o, near_ray, none, 0.03) == (
        "not a shoot where the survey placed it (a true pick point 12 mm from its survey ray, 100 mm farther than "
        "the survey's depth)")
    assert no_shoot_note(p, o, np.array([[0.45, 0.0, 0.02]]), none, 0.03).endswith(
        "(a true pick point 20 mm from its survey ray, 50 mm nearer than the survey's depth)")
    off = np.array([[0.5, 0.05, 0.0]])
    assert no_shoot_note(p, o, off, none, 0.03) == "not a shoot (no true pick point within 50 mm)"
    assert no_shoot_note(p, None, near_ray, none, 0.03) == "not a shoot (no true pick point within 101 mm)"
    behind = np.array([[-0.6, 0.0, 0.0]])
    assert no_shoot_note(p, o, behind, none, 0.03) == "not a shoot (no true pick point within 1100 mm)"
    assert no_shoot_note(p, o, off, np.array([[0.51, 0.0, 0.0]]), 0.03) == "its shoot was cut before"


def test_a_true_shoot_localized_far_off_is_scored_as_that_shoot(monkeypatch):
    """Scoring (since session 27): the first target's fused keypoints moved 0.2 m away from every shoot (a depth on
    the background, say) leave the re-acquisition gate; the target is the shoot whose survey point the robot went
    for, lost to localization with its pick error, not "not a shoot" (a false detection) as before."""
    first = _episode_with_a_shoot_out_of_reach(monkeypatch, None, False).targets[0]
    localize = Episode._localize
    calls = []

    def shifted(self, *args, **kw):
        loc = localize(self, *args, **kw)
        calls.append(1)
        if len(calls) == 1:  # and without the oracle's shoot id on the re-detection, as ECS-Tea's has none
            loc = dataclasses.replace(loc, keypoints_world=loc.keypoints_world + np.array([0.2, 0.0, 0.0]),
                                      detection=dataclasses.replace(loc.detection, shoot_id=None))
        return loc

    monkeypatch.setattr(Episode, "_localize", shifted)
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=1)
    lost = Episode(cfg).run().targets[0]
    assert lost.shoot_id == first.shoot_id and not lost.cut_attempted
    assert lost.note == "gate miss: the fused pick point left the re-acquisition gate"
    assert lost.pick_error_mm == pytest.approx(200.0, abs=10.0)
