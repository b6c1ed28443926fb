"""Pose models by name: YOLO11n-pose (A) plus any of EfficientNetV2 (B), CSFF (C), SCSA (D); ecs-tea = A+B+C+D."""

from __future__ import annotations

import torch
from torch import nn

from perception.errors import ConfigError
from perception.keypoints import NUM_KEYPOINTS
from perception.model.conv import fuse_model
from perception.model.csff import CSFF
from perception.model.decode import decode
from perception.model.efficientnetv2 import EfficientNetV2
from perception.model.head import PoseHead, RawPreds
from perception.model.scsa import SCSA
from perception.model.yolo11 import PAN, YOLO11Backbone, no_attn

BASELINE = "yolo11n-pose"
SWITCHES = {"B": "EfficientNetV2 backbone", "C": "CSFF neck", "D": "SCSA attention"}
ABLATION_NAMES: tuple[str, ...] = (
    BASELINE, f"{BASELINE}+B", f"{BASELINE}+C", f"{BASELINE}+D",
    f"{BASELINE}+B+C", f"{BASELINE}+B+D", f"{BASELINE}+C+D", "ecs-tea",
)
ALIASES = {"ecs-tea": f"{BASELINE}+B+C+D", "yolo11n-pose+A": BASELINE}


class PoseModel(nn.Module):
    """backbone -> neck -> PoseHead; training mode returns RawPreds, eval mode decoded (bs, A, 4 + nc + 3K)."""

    def __init__(self, backbone: YOLO11Backbone | EfficientNetV2, neck: PAN | CSFF, nc: int = 1,
                 kpt_shape: tuple[int, int] = (NUM_KEYPOINTS, 3), name: str = "") -> None:
        super().__init__()
        self.name = name
        self.backbone = backbone
        self.neck = neck
        self.head = PoseHead(neck.out_channels, nc, kpt_shape)

    def raw(self, x: torch.Tensor) -> RawPreds:
        """(bs, 3, H, W) with H, W multiples of 32 -> RawPreds, in either mode."""
        return self.head(self.neck(self.backbone(x)))

    def forward(self, x: torch.Tensor) -> RawPreds | torch.Tensor:
        """RawPreds while training (for Loss), else decode(RawPreds): (bs, A, 4 + nc + 3K) in input pixels."""
        raw = self.raw(x)
        return raw if self.training else decode(raw, self.head.kpt_shape[0])

    def fuse(self) -> PoseModel:
        """Fold BN into Conv/DWConv and RepVGG into one conv, in place (Ultralytics rules); leaves eval mode."""
        fuse_model(self)
        return self


def parse_name(name: str) -> frozenset[str]:
    """'yolo11n-pose+B+D' or 'ecs-tea' -> the set of switches {'B', 'D'}."""
    full = ALIASES.get(name.lower(), name.lower())
    base, *switches = full.split("+")
    switches = [s.upper() for s in switches]
    if base != BASELINE or any(s not in SWITCHES for s in switches) or len(set(switches)) != len(switches):
        raise ConfigError("model", name, f"expected one of {', '.join(ABLATION_NAMES)}")
    return frozenset(switches)


def canonical_name(name: str) -> str:
    """The ABLATION_NAMES spelling of a model name (switches sorted, A+B+C+D as 'ecs-tea')."""
    switches = sorted(parse_name(name))
    full = "+".join([BASELINE, *switches])
    return "ecs-tea" if len(switches) == len(SWITCHES) else full


def build_model(name: str = "ecs-tea", nc: int = 1, kpt_shape: tuple[int, int] = (NUM_KEYPOINTS, 3)) -> PoseModel:
    """A freshly initialised, unfused model; see ABLATION_NAMES and docs/model.md."""
    switches = parse_name(name)
    backbone: YOLO11Backbone | EfficientNetV2 = EfficientNetV2() if "B" in switches else YOLO11Backbone()
    attn = SCSA if "D" in switches else no_attn
    neck: PAN | CSFF = (CSFF if "C" in switches else PAN)(backbone.out_channels, attn=attn)
    return PoseModel(backbone, neck, nc, kpt_shape, canonical_name(name))
