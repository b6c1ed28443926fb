"""The grid of a batch: every combination of the swept settings over one base EpisodeConfig."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from dataclasses import dataclass, field

from harvest.episode_config import EpisodeConfig
from harvest.report import jsonable
from sim.errors import ConfigError

# Swept settings, in the order they appear in keys, tables and summaries.
SWEPT: tuple[str, ...] = ("detector", "wind_speed_mps", "frames", "threshold_m", "fusion", "approach")
MAX_CELLS = 100_000

# EpisodeConfig field (as ConfigError names it) -> the batch flag that sets it.
FIELD_FLAGS: dict[str, str] = {"frames": "--frames", "threshold_m": "--threshold-m", "fusion": "--fusion",
                               "mean_speed_mps": "--wind-speed", "seed": "--seeds", "detector": "--detector",
                               "targets": "--targets", "approach": "--approach"}


@dataclass(frozen=True)
class Cell:
    """One episode of the grid: its swept settings and the full config it runs (a plain dict)."""

    key: str
    settings: dict = field(hash=False)
    config: dict = field(hash=False)


def config_digest(config: dict) -> str:
    """8 hex digits that change with any setting of the config."""
    return hashlib.sha1(json.dumps(config, sort_keys=True).encode()).hexdigest()[:8]


def cell_key(settings: dict, config: dict) -> str:
    """A file-name-safe key: the swept settings in words plus the config digest."""
    s = settings
    return (f"{s['detector']}_w{s['wind_speed_mps']:g}_N{s['frames']}_T{s['threshold_m']:g}_{s['fusion']}"
            f"_{s['approach']}_s{s['seed']:05d}_{config_digest(config)}")


@dataclass(frozen=True)
class BatchGrid:
    """Seeds x wind speeds x detectors x N x T x fusion rules x approaches over `base` (empty tuple = the
    base's value)."""

    base: EpisodeConfig = field(default_factory=EpisodeConfig)
    seeds: tuple[int, ...] = (0,)
    wind_speeds_mps: tuple[float, ...] = ()
    detectors: tuple[str, ...] = ()
    frames: tuple[int, ...] = ()
    thresholds_m: tuple[float, ...] = ()
    fusion_rules: tuple[str, ...] = ()
    approaches: tuple[str, ...] = ()

    def axes(self) -> dict[str, tuple]:
        """Each swept setting's values (the base's own value where none were given)."""
        b = self.base
        return {"detector": self.detectors or (b.detector,),
                "wind_speed_mps": self.wind_speeds_mps or (b.scene.wind.mean_speed_mps,),
                "frames": self.frames or (b.localization.frames,),
                "threshold_m": self.thresholds_m or (b.localization.threshold_m,),
                "fusion": self.fusion_rules or (b.localization.rule,),
                "approach": self.approaches or (b.approach,),
                "seed": self.seeds}

    def size(self) -> int:
        n = 1
        for values in self.axes().values():
            n *= len(values)
        return n

    def config_for(self, settings: dict) -> EpisodeConfig:
        """The EpisodeConfig of one combination; a bad value raises ConfigError naming its flag."""
        b = self.base
        try:
            scene = b.scene.with_seed(settings["seed"])
            scene = dataclasses.replace(scene, wind=dataclasses.replace(scene.wind,
                                                                        mean_speed_mps=settings["wind_speed_mps"]))
            loc = dataclasses.replace(b.localization, frames=settings["frames"], threshold_m=settings["threshold_m"],
                                      rule=settings["fusion"])
            return dataclasses.replace(b, scene=scene, detector=settings["detector"], localization=loc,
                                       approach=settings["approach"])
        except ConfigError as exc:
            flag = FIELD_FLAGS.get(exc.field.rsplit(".", 1)[-1], exc.field)
            raise ConfigError(flag, exc.value, str(exc).split(": ", 1)[-1]) from None

    def cells(self) -> list[Cell]:
        """Every combination, seeds innermost; configs validated before anything runs."""
        if self.size() > MAX_CELLS:
            raise ConfigError("grid", self.size(), f"more than {MAX_CELLS} episodes; split the batch")
        if not self.seeds:
            raise ConfigError("--seeds", self.seeds, "needs at least one seed")
        axes = self.axes()
        names = list(axes)
        out, seen = [], set()
        for values in itertools.product(*axes.values()):
            settings = dict(zip(names, values))
            config = jsonable(self.config_for(settings).to_dict())
            cell = Cell(cell_key(settings, config), settings, config)
            if cell.key not in seen:  # a value listed twice runs once
                seen.add(cell.key)
                out.append(cell)
        return out
