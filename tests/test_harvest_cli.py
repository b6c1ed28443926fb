"""`teasim episode` bad input fails before any simulation, with exit code 2 and a message naming the flag."""

from pathlib import Path

import pytest

import sim  # noqa: F401
import sim.scene
from harvest.cli import build_parser, main

REFINER = Path(__file__).resolve().parent.parent / "assets" / "weights" / "pick-refiner.pt"


@pytest.fixture(autouse=True)
def no_simulation(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("the scene was built before the input was checked")

    monkeypatch.setattr(sim.scene.Scene, "__init__", refuse)


@pytest.mark.parametrize("extra, flag", [
    (["--detector", "yolo"], "--detector"),
    (["--fusion", "mode"], "--fusion"),
    (["--frames", "0"], "--frames"),
    (["--threshold-m", "-0.01"], "--threshold-m"),
    (["--config", "/nonexistent/scene.toml"], "--config"),
    (["--targets", "0"], "--targets"),
    (["--refiner", "/nonexistent/pick-refiner.pt"], "--refiner"),
    (["--detector", "oracle", "--refiner", str(REFINER)], "--refiner"),
])
def test_bad_input_exits_2_naming_the_flag(extra, flag, capsys, tmp_path):
    assert main(["episode", "--out", str(tmp_path)] + extra) == 2
    err = capsys.readouterr().err
    assert flag in err


def test_unreadable_config(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wind\nmean_speed_mps = ")
    assert main(["episode", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert "config" in capsys.readouterr().err
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[wind]\nspeed = 3\n")
    assert main(["episode", "--config", str(unknown), "--out", str(tmp_path)]) == 2
    assert "--config" in capsys.readouterr().err


def test_help_explains_every_flag_with_units(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["episode", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for flag in ("--config", "--seed", "--wind-speed", "--detector", "--frames", "--threshold-m", "--fusion",
                 "--targets", "--out"):
        assert flag in text
    assert "m/s" in text and "metres" in text and "90 Hz" in text


def test_episodes_default_to_the_shipped_ecs_tea_weights():
    from harvest.detectors import ECS_TEA_WEIGHTS, build_detector, resolve_detector
    from perception.ecs_tea_detector import EcsTeaDetector

    assert ECS_TEA_WEIGHTS.is_file()
    assert resolve_detector(None) == "ecs-tea" and resolve_detector("oracle") == "oracle"
    assert isinstance(build_detector(resolve_detector(None), seed=0), EcsTeaDetector)


def test_refiner_flag_defaults_to_the_shipped_refiner_and_none_turns_it_off():
    from harvest.commands.episode import build_episode_config

    def config(*flags):
        return build_episode_config(build_parser().parse_args(["episode", *flags]))

    assert Path(config().pick_refiner) == REFINER
    assert config("--refiner", "none").pick_refiner == ""
    assert config("--refiner", str(REFINER)).pick_refiner == str(REFINER)
    assert config("--detector", "oracle", "--refiner", "none").pick_refiner == ""
