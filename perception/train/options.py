"""Declared settings of inference and validation (the `teasim predict` / `val` flags come from these)."""

from __future__ import annotations

from dataclasses import dataclass

from perception.checks import Checked, Maybe, Number, OneOf, fraction, integer, spec
from perception.data.splits import SPLITS
from perception.errors import ConfigError

MAX_IMGSZ = 2048
IMGSZ = Maybe(Number(32, MAX_IMGSZ, integer=True, multiple=32, unit="px"))
DEVICES = ("cpu", "cuda")


def check_device(device: str) -> None:
    """cuda only where torch sees a CUDA device."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError("device", device, "no CUDA device on this machine (use cpu)")


@dataclass(frozen=True)
class PredictOptions(Checked):
    """Post-processing of `teasim predict`."""

    imgsz: int | None = spec(None, IMGSZ, "input size, longer side (default: the weights' training size)")
    conf: float = spec(0.25, fraction(), "minimum detection score")
    iou: float = spec(0.7, fraction(), "NMS IoU threshold")
    kpt_conf: float = spec(0.5, fraction(), "draw keypoints with at least this confidence")
    device: str = spec("cpu", OneOf(DEVICES), "cpu or cuda")

    def check(self) -> None:
        check_device(self.device)


@dataclass(frozen=True)
class ValOptions(Checked):
    """Settings of `teasim val`."""

    split: str = spec("test", OneOf(SPLITS), "dataset split to score")
    imgsz: int | None = spec(None, IMGSZ, "input size, longer side (default: the weights' training size)")
    batch: int = spec(16, integer(1, 1024), "images per forward pass")
    device: str = spec("cpu", OneOf(DEVICES), "cpu or cuda")

    def check(self) -> None:
        check_device(self.device)
