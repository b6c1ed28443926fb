"""Declarative field checks (perception/checks.py): each rule against hand-picked values on both sides of
its bounds, the config base class, and argparse flags built from the same declarations."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np
import pytest

from perception.checks import Checked, Flag, Maybe, Number, OneOf, Range, Seq, Text, flag, spec
from perception.errors import ConfigError


@pytest.mark.parametrize("check, good, bad", [
    (Number(0, 25, unit="m/s"), [0, 25, 3.5, np.float32(1.0)], [-1e-9, 25.0001, math.nan, math.inf, "3", True, None]),
    (Number(0, lo_open=True), [1e-12, 5], [0, -1]),
    (Number(1, integer=True), [1, 7, np.int64(3)], [0, 1.0, 2.5, True, "2"]),
    (Number(32, 2048, integer=True, multiple=32), [32, 320, 2048], [33, 0, 2080, 100000]),
    (OneOf(("cpu", "cuda")), ["cpu"], ["tpu", "", None]),
    (Flag(), [True, False], ["no", 0, 1]),
    (Text(), ["x"], ["", 3]),
    (Seq(Number(), 3), [(1, 2, 3), [0.0, 0, 1e3]], [(1, 2), [1, 2, 3, 4], "abc", (1, "a", 2), (1, math.nan, 2)]),
    (Range(Number(0, 10)), [(1, 2), (3, 3)], [(2, 1), (1, 11), (1,), 5]),
    (Maybe(Number(1, integer=True)), [None, 4], [0, 1.5]),
])
def test_each_rule_accepts_and_refuses(check, good, bad):
    for v in good:
        assert check.check("f", v) is v
    for v in bad:
        with pytest.raises(ConfigError, match=r"^f(\[\d\])?="):
            check.check("f", v)


def test_describe_states_the_rule_with_its_unit():
    assert Number(0, 25, unit="m/s").describe() == "a finite number in [0, 25] m/s"
    assert Number(0, lo_open=True).describe() == "a finite number > 0"
    assert Number(1, integer=True).describe() == "an integer >= 1"
    assert Number(32, 64, integer=True, multiple=32).describe() == "a multiple of 32 in [32, 64]"


@dataclass(frozen=True)
class _Demo(Checked):
    """A config with declared fields and one cross-field rule."""

    PREFIX = "demo"
    speed_mps: float = spec(2.0, Number(0, 25, unit="m/s"), "mean wind speed")
    frames: int = spec(10, Number(1, 1000, integer=True), "frames fused")
    span_m: tuple[float, float] = spec((0.3, 1.2), Range(Number(0.05, 5)), "distance range")
    mode: str = spec("kalman", OneOf(("kalman", "adaptive")), "fusion rule")

    def check(self) -> None:
        if self.mode == "adaptive" and self.frames > 100:
            raise ConfigError("demo.frames", self.frames, "the adaptive rule takes at most 100 frames")


def test_checked_config_names_the_dotted_field():
    assert _Demo().frames == 10
    with pytest.raises(ConfigError, match=r"demo\.speed_mps=30"):
        _Demo(speed_mps=30)
    with pytest.raises(ConfigError, match=r"demo\.span_m="):
        _Demo(span_m=(1.0, 0.5))
    with pytest.raises(ConfigError, match="at most 100"):
        _Demo(mode="adaptive", frames=200)


def test_flags_come_from_the_declarations():
    p = argparse.ArgumentParser(prog="t", exit_on_error=False)
    p.add_argument("--speed-mps", **flag(_Demo, "speed_mps"))
    p.add_argument("--frames", **flag(_Demo, "frames", default=None))
    p.add_argument("--mode", **flag(_Demo, "mode"))
    assert vars(p.parse_args([])) == {"speed_mps": 2.0, "frames": None, "mode": "kalman"}
    assert p.parse_args(["--speed-mps", "4.5", "--frames", "7"]).frames == 7
    help_text = p.format_help()
    assert "M_PER_S" in help_text and "[0, 25] m/s" in help_text and "default 2.0" in help_text
    for argv in (["--speed-mps", "26"], ["--speed-mps", "nan"], ["--frames", "0"], ["--frames", "2.5"],
                 ["--mode", "median"]):
        with pytest.raises(argparse.ArgumentError) as err:
            p.parse_args(argv)
        assert argv[0] in str(err.value)


CONFIGS = [
    ("sim.tree", "TreeConfig"), ("sim.tree", "RowConfig"), ("sim.wind", "WindConfig"), ("sim.camera", "CameraConfig"),
    ("sim.arm", "ArmConfig"), ("sim.appearance", "LightingConfig"), ("sim.scene", "SceneConfig"),
    ("harvest.dataset_render", "RenderConfig"), ("harvest.episode", "EpisodeConfig"), ("sim.ik", "IKConfig"),
    ("harvest.controller", "ControllerConfig"), ("harvest.survey", "ShootLimits"), ("harvest.gym_env", "HarvestEnvConfig"),
    ("perception.pipeline", "LocalizeConfig"), ("perception.tracking", "TrackerConfig"),
    ("perception.rs_temporal", "RsTemporalConfig"), ("perception.detector", "OracleConfig"),
    ("perception.train.trainer", "TrainConfig"), ("perception.data.augment", "AugmentConfig"),
    ("perception.data.splits", "SplitConfig"), ("perception.data.labelme", "LabelmeConfig"),
    ("perception.train.options", "PredictOptions"), ("perception.train.options", "ValOptions"),
]
UNDECLARED_OK = {("TrainConfig", "data"), ("TrainConfig", "augment"), ("TrackerConfig", "loftr_weights")}


@pytest.mark.parametrize("module, name", CONFIGS, ids=[c[1] for c in CONFIGS])
def test_every_config_field_is_declared_once(module, name):
    """Each scalar or list field carries its check (nested configs check themselves), and the default passes it."""
    import dataclasses
    import importlib

    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, Checked)
    for f in dataclasses.fields(cls):
        check = f.metadata.get("check")
        default = f.default if f.default is not dataclasses.MISSING else None
        if check is None:
            nested = f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory())
            assert nested or (name, f.name) in UNDECLARED_OK, f"{name}.{f.name} declares no check"
        else:
            assert f.metadata.get("help"), f"{name}.{f.name} has no help text"
            if f.default is not dataclasses.MISSING:
                check.check(f.name, default)
