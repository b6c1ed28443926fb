"""A sensed cut whose wait runs out with no stem in the mouth (issue 11): with `cut_retries` the blades stay open,
the arm backs off and tries the target again; with 0 they close anyway, as before. The beams are blinded for
the first wait only, so the first try must time out whatever the sway does."""

from __future__ import annotations

from pathlib import Path

import pytest

import sim  # noqa: F401
from harvest.controller import ArmController, CutSensor
from harvest.episode import EpisodeConfig, run_episode
from sim.scene import SceneConfig

CI = Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml"


def _first_target(monkeypatch: pytest.MonkeyPatch, retries: int):
    waits = {"n": 0}
    track, seen = ArmController.move_tracking, CutSensor.stem_in_mouth

    def counted(self, *args, **kwargs):
        waits["n"] += 1
        return track(self, *args, **kwargs)

    monkeypatch.setattr(ArmController, "move_tracking", counted)
    monkeypatch.setattr(CutSensor, "stem_in_mouth", lambda self, r, **kw: waits["n"] > 1 and seen(self, r, **kw))
    cfg = EpisodeConfig(scene=SceneConfig.from_toml(CI).with_seed(0), detector="oracle", targets=1,
                        cut_retries=retries)
    result = run_episode(cfg)
    return result.targets[0], waits["n"]


def test_a_blind_wait_is_tried_again_with_the_blades_open(monkeypatch):
    first, waits = _first_target(monkeypatch, retries=1)
    assert waits == 2 and first.retries == 1
    assert first.cut_trigger == "beam" and first.cut_success  # the second try saw the stem and cut it
    monkeypatch.undo()
    once, waits = _first_target(monkeypatch, retries=0)
    assert waits == 1 and once.retries == 0 and once.cut_trigger == "timeout"
    assert once.shoot_id == first.shoot_id  # the same target, the same first try
    assert first.cycle_time_s > once.cycle_time_s + 0.5  # the retry's back-off, observation and approach
