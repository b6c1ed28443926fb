"""Which detector an episode uses: ECS-Tea on the shipped weights, or the ground-truth oracle."""

from __future__ import annotations

from pathlib import Path

from perception.detector import Detector, GroundTruth
from perception.ecs_tea_detector import DEFAULT_WEIGHTS as ECS_TEA_WEIGHTS
from perception.localize import DETECTORS, make_detector
from sim.errors import ConfigError


def ecs_tea_available() -> bool:
    """The shipped ECS-Tea weights are present."""
    return ECS_TEA_WEIGHTS.is_file()


# Episodes run on what a robot would see: the shipped ECS-Tea weights (docs/model-card.md; CPU-trained,
# mAP@0.5(K) 0.685 on the fresh test set, below the 0.90 target). `--detector oracle` (ground truth +
# 1 px noise) isolates fusion and control from perception.
def resolve_detector(name: str | None) -> str:
    """The detector name to use: None -> ECS-Tea; an unknown name, or ECS-Tea without its shipped weights,
    -> ConfigError (never a silent fall-back to the oracle)."""
    if name is None:
        name = "ecs-tea"
    if name not in DETECTORS:
        raise ConfigError("--detector", name, f"unknown detector; choose one of {', '.join(DETECTORS)}")
    if name == "ecs-tea" and not ecs_tea_available():
        raise ConfigError("--detector", name, f"the shipped ECS-Tea weights {ECS_TEA_WEIGHTS} are missing (an install "
                                              "without assets/weights?); reinstall, or pass --detector oracle")
    return name


def build_detector(name: str, seed: int, pixel_noise_px: float = 1.0, miss_rate: float = 0.0,
                   truth: GroundTruth | None = None, refiner: str | Path | None = None,
                   reference_depth_m: float = 0.0, refine_full_res: bool = True) -> Detector:
    """A ready detector for a resolved name (the oracle with the ground-truth stream `truth`; ECS-Tea with the
    optional pick-refiner second stage `refiner`, a weights file)."""
    return make_detector(name, pixel_noise_px=pixel_noise_px, miss_rate=miss_rate, seed=seed, truth=truth,
                         refiner=refiner, reference_depth_m=reference_depth_m, refine_full_res=refine_full_res)
