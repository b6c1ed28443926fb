"""`RefinerNet`: the pick-point refiner's network (issue 15 item 4; beyond the ECS-Tea paper).

A small U-Net over a full-resolution RGB crop (S x S original pixels, S a multiple of 8) centred on the detector's
pick point. It ends in one heatmap per refined keypoint at half the crop's resolution; a spatial soft-argmax
turns each heatmap into sub-pixel (x, y) crop coordinates (integral regression), so the loss is on coordinates
directly and the output is not quantised to the heatmap grid.

    net = RefinerNet(keypoints=3)
    xy = net(crops)      # crops (bs, 3, S, S) in [0, 1] -> (bs, K, 2) crop pixels (pixel centres are integers)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from perception.model.conv import Conv


class RefinerNet(nn.Module):
    """Encoder 1/2, 1/4, 1/8 -> decoder back to 1/2 with skips -> K heatmaps -> soft-argmax (crop pixels)."""

    def __init__(self, keypoints: int, width: int = 24) -> None:
        super().__init__()
        c1, c2, c3 = width, 2 * width, 3 * width
        self.keypoints = keypoints
        self.enc1 = nn.Sequential(Conv(3, 16, 3, 1), Conv(16, c1, 3, 2), Conv(c1, c1, 3))    # 1/2
        self.enc2 = nn.Sequential(Conv(c1, c2, 3, 2), Conv(c2, c2, 3))                        # 1/4
        self.enc3 = nn.Sequential(Conv(c2, c3, 3, 2), Conv(c3, c3, 3), Conv(c3, c3, 3))       # 1/8
        self.dec2 = nn.Sequential(Conv(c3 + c2, c2, 1), Conv(c2, c2, 3))                      # 1/4
        self.dec1 = nn.Sequential(Conv(c2 + c1, c1, 1), Conv(c1, c1, 3))                      # 1/2
        self.heat = nn.Conv2d(c1, keypoints, 1)
        for m in self.modules():  # torch's default momentum: running statistics settle within a short run
            if isinstance(m, nn.BatchNorm2d):
                m.momentum = 0.1

    def heatmaps(self, x: torch.Tensor) -> torch.Tensor:
        """(bs, 3, S, S) -> logits (bs, K, S/2, S/2)."""
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        d2 = self.dec2(torch.cat([F.interpolate(e3, size=e2.shape[-2:], mode="nearest"), e2], 1))
        d1 = self.dec1(torch.cat([F.interpolate(d2, size=e1.shape[-2:], mode="nearest"), e1], 1))
        return self.heat(d1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(bs, 3, S, S) -> (bs, K, 2) expected (x, y) in crop pixels."""
        return soft_argmax(self.heatmaps(x))

    def fuse(self) -> RefinerNet:
        """Fold every BatchNorm into its conv (inference)."""
        for m in self.modules():
            if isinstance(m, Conv):
                m.fuse()
        return self


def cell_centres(n: int, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> torch.Tensor:
    """Crop-pixel coordinate of each of n heatmap cells along one axis: cell j covers pixels 2j, 2j + 1."""
    return torch.arange(n, dtype=dtype, device=device) * 2.0 + 0.5


def soft_argmax(logits: torch.Tensor) -> torch.Tensor:
    """Heatmap logits (bs, K, h, w) at stride 2 -> expected (x, y) (bs, K, 2) in crop pixels (in float32)."""
    logits = logits.float()
    bs, k, h, w = logits.shape
    prob = logits.flatten(2).softmax(-1).view(bs, k, h, w)
    xs, ys = cell_centres(w, prob.dtype, prob.device), cell_centres(h, prob.dtype, prob.device)
    return torch.stack([(prob.sum(2) * xs).sum(-1), (prob.sum(3) * ys).sum(-1)], -1)
