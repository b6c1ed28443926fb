"""Pose head (YOLO11 Pose, non-legacy): per level a DFL box branch, a depthwise class branch and a keypoint branch."""

from __future__ import annotations

import math
from typing import NamedTuple, cast

import torch
from torch import nn

from perception.model.conv import Conv, DWConv


class RawPreds(NamedTuple):
    """Undecoded head outputs, anchors flattened level by level (A = sum of h*w, 8400 at 640)."""

    box: torch.Tensor  # (bs, A, 4 * reg_max) DFL logits of the l, t, r, b distances
    cls: torch.Tensor  # (bs, A, nc) class logits
    kpt: torch.Tensor  # (bs, A, 3 * K) raw keypoints, interleaved x0, y0, v0, x1, ...
    anchors: torch.Tensor  # (A, 2) cell centres (x, y) in grid units of their level
    strides: torch.Tensor  # (A, 1) stride of each anchor's level in pixels


def make_anchors(feats: list[torch.Tensor], strides: tuple[int, ...], offset: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """Cell centres (A, 2) in grid units and their strides (A, 1) for feature maps (bs, c, h, w)."""
    points, stride_list = [], []
    for f, s in zip(feats, strides):
        h, w = f.shape[2:]
        sy = torch.arange(h, device=f.device, dtype=f.dtype) + offset
        sx = torch.arange(w, device=f.device, dtype=f.dtype) + offset
        gy, gx = torch.meshgrid(sy, sx, indexing="ij")
        points.append(torch.stack((gx, gy), -1).view(-1, 2))  # (h*w, 2)
        stride_list.append(torch.full((h * w, 1), float(s), device=f.device, dtype=f.dtype))
    return torch.cat(points), torch.cat(stride_list)


def dfl_expectation(logits: torch.Tensor, proj: torch.Tensor) -> torch.Tensor:
    """(..., 4 * R) logits -> (..., 4) distances: softmax over R bins, expectation with bin values proj (R,)."""
    return logits.unflatten(-1, (4, proj.numel())).softmax(-1) @ proj.to(logits.dtype)


class DFL(nn.Module):
    """Distribution focal loss integral: a frozen 1x1 conv holding 0..R-1 (16 params counted, as in Ultralytics)."""

    def __init__(self, reg_max: int = 16) -> None:
        super().__init__()
        self.conv = nn.Conv2d(reg_max, 1, 1, bias=False).requires_grad_(False)
        self.conv.weight.data[:] = torch.arange(reg_max, dtype=torch.float).view(1, reg_max, 1, 1)

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        """(..., 4 * R) -> (..., 4) expected distances in grid units."""
        return dfl_expectation(logits, self.conv.weight.view(-1))


def branch(c1: int, c_mid: int, c_out: int) -> nn.Sequential:
    """Conv 3x3 -> Conv 3x3 -> Conv2d 1x1 with bias (box and keypoint branches)."""
    return nn.Sequential(Conv(c1, c_mid, 3), Conv(c_mid, c_mid, 3), nn.Conv2d(c_mid, c_out, 1))


def dw_branch(c1: int, c_mid: int, c_out: int) -> nn.Sequential:
    """[DWConv 3x3, Conv 1x1] x 2 -> Conv2d 1x1 with bias (YOLO11's class branch)."""
    return nn.Sequential(
        nn.Sequential(DWConv(c1, c1, 3), Conv(c1, c_mid, 1)),
        nn.Sequential(DWConv(c_mid, c_mid, 3), Conv(c_mid, c_mid, 1)),
        nn.Conv2d(c_mid, c_out, 1),
    )


class PoseHead(nn.Module):
    """Box (4 x reg_max DFL bins), class (nc) and keypoint (K x 3) predictions for every anchor of 3 levels."""

    def __init__(self, ch: tuple[int, ...], nc: int = 1, kpt_shape: tuple[int, int] = (8, 3),
                 strides: tuple[int, ...] = (8, 16, 32), reg_max: int = 16) -> None:
        super().__init__()
        self.nc, self.kpt_shape, self.reg_max, self.strides = nc, kpt_shape, reg_max, strides
        nk = kpt_shape[0] * kpt_shape[1]
        c2 = max(16, ch[0] // 4, reg_max * 4)
        c3 = max(ch[0], min(nc, 100))
        c4 = max(ch[0] // 4, nk)
        self.box = nn.ModuleList(branch(c, c2, 4 * reg_max) for c in ch)
        self.cls = nn.ModuleList(dw_branch(c, c3, nc) for c in ch)
        self.kpt = nn.ModuleList(branch(c, c4, nk) for c in ch)
        self.dfl = DFL(reg_max)
        self.bias_init()

    def bias_init(self) -> None:
        """Box bias 1.0; class bias log(5 / nc / (640 / s)^2), about 5 objects per 640 image a priori."""
        for box, cls, s in zip(self.box, self.cls, self.strides):
            box_out, cls_out = cast(nn.Sequential, box)[-1], cast(nn.Sequential, cls)[-1]  # their last 1x1 convs
            nn.init.constant_(cast(torch.Tensor, box_out.bias), 1.0)
            nn.init.constant_(cast(torch.Tensor, cls_out.bias), math.log(5 / self.nc / (640 / s) ** 2))

    def forward(self, feats: list[torch.Tensor]) -> RawPreds:
        """Three maps (bs, c_i, H/s, W/s) -> RawPreds with A = sum(H/s * W/s) anchors."""
        def flat(layers: nn.ModuleList) -> torch.Tensor:
            return torch.cat([m(f).flatten(2) for m, f in zip(layers, feats)], 2).transpose(1, 2)  # (bs, A, c)

        anchors, strides = make_anchors(feats, self.strides)  # (A, 2), (A, 1)
        return RawPreds(flat(self.box), flat(self.cls), flat(self.kpt), anchors, strides)
