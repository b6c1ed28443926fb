"""EpisodeConfig round trips, scene reset between episodes, and scoring that leaves the arm's random stream alone."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from harvest.episode import EpisodeConfig, run_episode
from harvest.localization import LocalizationConfig
from harvest.report import build_report
from sim.errors import ConfigError
from sim.scene import Scene, SceneConfig


def _odd_config() -> EpisodeConfig:
    """A config whose every section differs from the defaults, with nested tuples."""
    scene = SceneConfig.from_toml("assets/scenes/ci.toml").with_seed(7)
    scene = dataclasses.replace(scene, wind=dataclasses.replace(scene.wind, mean_speed_mps=4.5))
    return EpisodeConfig(scene=scene, detector="oracle", targets=3, localization=LocalizationConfig(frames=4, rule="median"),
                      survey_points_m=((0.6, 0.1, 1.5), (0.7, -0.1, 1.8)), time_budget_s=33.5)


def test_episode_config_round_trips_through_json():
    cfg = _odd_config()
    assert EpisodeConfig.from_dict(cfg.to_dict()) == cfg
    assert EpisodeConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert EpisodeConfig.from_dict({}) == EpisodeConfig()


@pytest.mark.parametrize("data, field", [
    ({"scene": {"wind": {"speed": 3}}}, "scene.wind.speed"),
    ({"localization": {"tracker": {"bogus": 1}}}, "localization.tracker.bogus"),
    ({"targets": 0}, "targets"),
    ({"scene": 3}, "scene"),
])
def test_episode_config_from_dict_names_the_bad_key(data, field):
    with pytest.raises(ConfigError) as exc:
        EpisodeConfig.from_dict(data)
    assert field in str(exc.value)


def _ci_config(seed: int = 0) -> EpisodeConfig:
    scene = SceneConfig.from_toml("assets/scenes/ci.toml").with_seed(seed)
    return EpisodeConfig(scene=scene, detector="oracle", targets=2)


def _comparable(report: dict) -> dict:
    report = dict(report)
    report.pop("timing")
    return report


@pytest.mark.slow
def test_two_episodes_on_one_scene_equal_two_fresh_scenes():
    cfg = _ci_config()
    fresh = _comparable(build_report(run_episode(cfg), "test"))
    scene = Scene(cfg.scene)
    try:
        first = run_episode(cfg, scene=scene)
        assert any(t.cut_success for t in first.targets), "the first episode must cut something for the test to bite"
        assert scene.removed.any()
        second = _comparable(build_report(run_episode(cfg, scene=scene), "test"))
    finally:
        scene.close()
    assert _comparable(build_report(first, "test")) == fresh
    assert second == fresh


def test_reset_restores_cut_shoots():
    scene = Scene(SceneConfig.from_toml("assets/scenes/ci.toml"))
    try:
        built = (scene.model.geom_group.copy(), scene.model.geom_contype.copy(), scene.model.geom_conaffinity.copy())
        scene.remove_shoot(0)
        assert scene.removed[0] and not scene.drag_active[scene.drag_shoot == 0].any()
        scene.reset()
        assert not scene.removed.any() and scene.drag_active.all()
        for now, before in zip((scene.model.geom_group, scene.model.geom_contype, scene.model.geom_conaffinity), built):
            np.testing.assert_array_equal(now, before)
        scene.advance(0.05)
        assert (scene.capture().truth.visibility[0] >= 0).all()
    finally:
        scene.close()


def test_reused_scene_must_match_the_config():
    cfg = _ci_config()
    scene = Scene(cfg.scene.with_seed(1))
    try:
        with pytest.raises(ConfigError, match="scene"):
            run_episode(cfg, scene=scene)
    finally:
        scene.close()



def test_ik_restarts_draw_from_the_stream_they_are_given():
    """An unreachable goal forces restarts: with a stream of its own (the scorer's) the arm's stays untouched."""
    from sim.arm import ArmConfig
    from sim.ik import ArmIK, IKConfig

    cfg = IKConfig(max_iters=60, restart_every=20)
    ik = ArmIK(ArmConfig(), config=cfg)
    far = np.asarray(ArmConfig().base_pos_m, float) + np.array([3.0, 0.0, 0.5])
    before = ik.rng.bit_generator.state
    res = ik.solve(far, np.array([1.0, 0.0, 0.0]), rng=np.random.default_rng(5))
    assert not res.converged and res.restarts > 0
    assert ik.rng.bit_generator.state == before
    ik.solve(far, np.array([1.0, 0.0, 0.0]))
    assert ik.rng.bit_generator.state != before


@pytest.mark.parametrize("tree", [{"wood_youngs_modulus_pa": 1e-300, "shoot_youngs_modulus_pa": 1e-300}])
def test_an_unstable_simulation_stops_with_an_error_not_a_silent_reset(tree):
    from sim.errors import SimulationError

    cfg = SceneConfig.from_toml("assets/scenes/ci.toml")
    scene = Scene(dataclasses.replace(cfg, tree=dataclasses.replace(cfg.tree, **tree)))
    try:
        with pytest.raises(SimulationError, match="unstable at t="):
            scene.advance(0.5)
    finally:
        scene.close()


@pytest.mark.parametrize("data, field, words", [
    ({"scene": {"arm": {"kp_nm_per_rad": [2000.0]}}}, "scene.arm.kp_nm_per_rad", "2 values"),
    ({"scene": {"arm": {"base_pos_m": [1.0, 2.0]}}}, "scene.arm.base_pos_m", "3 values"),
    ({"scene": {"arm": {"survey_q_rad": ["a", 0, 0, 0, 0, 0]}}}, "scene.arm.survey_q_rad[0]", "number"),
    ({"scene": {"lighting": {"shadows": "no"}}}, "scene.lighting.shadows", "true or false"),
    ({"scene": {"wind": {"n_modes": 1e8}}}, "scene.wind.n_modes", "integer"),
    ({"targets": True}, "targets", "integer"),
    ({"survey_points_m": [[0.6, 0.1]]}, "survey_points_m[0]", "3 values"),
])
def test_from_dict_checks_types_and_shapes_by_annotation(data, field, words):
    with pytest.raises(ConfigError) as exc:
        EpisodeConfig.from_dict(data)
    assert str(exc.value).startswith(field + "=") and words in str(exc.value)


def test_a_binary_file_is_not_toml(tmp_path):
    f = tmp_path / "scene.toml"
    f.write_bytes(bytes(range(256)))
    with pytest.raises(ConfigError, match="not a TOML file"):
        SceneConfig.from_toml(f)


def test_an_unstable_episode_writes_a_report_that_says_so_and_exits_2(tmp_path, capsys):
    import json
    import tomllib

    from harvest.cli import main

    data = tomllib.loads(open("assets/scenes/ci.toml").read())
    data.setdefault("tree", {}).update(wood_youngs_modulus_pa=1e-300, shoot_youngs_modulus_pa=1e-300)
    bad = tmp_path / "soft.toml"
    bad.write_text("\n".join(_toml_lines(data)))
    code = main(["episode", "--config", str(bad), "--detector", "oracle", "--targets", "1", "--no-rrd",
                 "--out", str(tmp_path / "ep")])
    err = capsys.readouterr().err
    assert code == 2 and "unstable at t=" in err and "Traceback" not in err
    report = json.loads((tmp_path / "ep" / "report.json").read_text())
    assert report["status"] == "unstable" and "unstable at t=" in report["error"]
    assert report["targets"] == [] and report["metrics"] is None


def _toml_lines(data: dict, prefix: str = "") -> list[str]:
    """A nested dict as TOML (numbers, booleans, strings and lists of them), tables after the plain keys."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{prefix}{k}]", *_toml_lines(v, f"{prefix}{k}.")]
    return lines


def test_ground_truth_is_a_stream_the_oracle_takes_at_construction_and_ecs_tea_never_reads():
    from harvest.episode import Episode, frame_truth
    from perception.detector import OracleDetector

    calls = []

    class _Truth:
        def to_json(self):
            return [{"id": 4, "keypoints_px": [[10.0 + k, 20.0] for k in range(8)], "visibility": [2] * 8,
                     "bbox_px": [5.0, 15.0, 30.0, 30.0], "keypoints_world": [[0.0, 0.0, 0.0]] * 8}]

    class _Frame:
        @property
        def truth(self):
            calls.append(1)
            return _Truth()

    ctx = Episode.context(_Frame(), 7)
    assert sorted(ctx) == ["frame", "index"] and not calls  # the context itself carries no ground truth
    dets = OracleDetector(truth=frame_truth).detect(np.zeros((48, 64, 3), np.uint8), ctx)
    assert len(calls) == 1 and [d.shoot_id for d in dets] == [4]
