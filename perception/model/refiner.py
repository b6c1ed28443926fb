"""`RefinerNet`: the pick-point refiner's network (issue 15 item 4; beyond the ECS-Tea paper).

A small U-Net over a full-resolution RGB crop (S x S original pixels, S a multiple of 8) centred on the detector's
pick point. It ends in one heatmap per refined keypoint at half the crop's resolution; a spatial soft-argmax
turns each heatmap into sub-pixel (x, y) crop coordinates (integral regression), so the loss is on coordinates
directly and the output is not quantised to the heatmap grid.

    net = RefinerNet(keypoints=3)
    xy = net(crops)      # crops (bs, 3, S, S) in [0, 1] -> (bs, K, 2) crop pixels (pixel centres are integers)

With `context` = f > 1 the network also looks at a wider view: an f S x f S crop on the same centre, averaged down
to S x S (`downsample`), through an encoder of its own to 1/8 and one more stride-2 stage (a receptive field
across most of the wide crop); the centre 1/f of those features, resized to the fine 1/8 grid, joins the fine
encoder's output before the decoder. Which stem junction is the lowest leaf's can be told from the shoot above
it (the bud and the three leaves), which a 96 px crop at 0.35 m does not hold.

    net = RefinerNet(keypoints=3, context=3)
    xy = net(crops, wide)  # wide (bs, 3, S, S): the 3S x 3S crop averaged 3 x 3
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from perception.model.conv import Conv


class RefinerNet(nn.Module):
    """Encoder 1/2, 1/4, 1/8 -> decoder back to 1/2 with skips -> K heatmaps -> soft-argmax (crop pixels)."""

    def __init__(self, keypoints: int, width: int = 24, context: int = 0) -> None:
        super().__init__()
        c1, c2, c3 = width, 2 * width, 3 * width
        self.keypoints = keypoints
        self.context = context
        self.enc1 = nn.Sequential(Conv(3, 16, 3, 1), Conv(16, c1, 3, 2), Conv(c1, c1, 3))    # 1/2
        self.enc2 = nn.Sequential(Conv(c1, c2, 3, 2), Conv(c2, c2, 3))                        # 1/4
        self.enc3 = nn.Sequential(Conv(c2, c3, 3, 2), Conv(c3, c3, 3), Conv(c3, c3, 3))       # 1/8
        if context:
            self.ctx = nn.Sequential(Conv(3, 16, 3, 2), Conv(16, c1, 3, 2), Conv(c1, c2, 3, 2),  # 1/8 of the wide view
                                     Conv(c2, c3, 3), Conv(c3, c3, 3))
            self.ctx_down = nn.Sequential(Conv(c3, c3, 3, 2), Conv(c3, c3, 3))                 # 1/16
            self.ctx_join = Conv(2 * c3, c3, 1)
        self.dec2 = nn.Sequential(Conv(c3 + c2, c2, 1), Conv(c2, c2, 3))                      # 1/4
        self.dec1 = nn.Sequential(Conv(c2 + c1, c1, 1), Conv(c1, c1, 3))                      # 1/2
        self.heat = nn.Conv2d(c1, keypoints, 1)
        for m in self.modules():  # torch's default momentum: running statistics settle within a short run
            if isinstance(m, nn.BatchNorm2d):
                m.momentum = 0.1

    def heatmaps(self, x: torch.Tensor, wide: torch.Tensor | None = None) -> torch.Tensor:
        """(bs, 3, S, S) [+ the wide view (bs, 3, S, S) when `context`] -> logits (bs, K, S/2, S/2)."""
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)                                                                    # (bs, c3, S/8, S/8)
        if self.context:
            if wide is None:
                raise ValueError("this refiner looks at a wide view too: pass wide (bs, 3, S, S)")
            w = self.ctx(wide)                                                                # (bs, c3, S/8, S/8)
            w = w + F.interpolate(self.ctx_down(w), size=w.shape[-2:], mode="nearest")
            n = w.shape[-1]
            lo, hi = (n - n // self.context) // 2, (n + n // self.context + 1) // 2  # the fine crop's cells
            centre = F.interpolate(w[..., lo:hi, lo:hi], size=e3.shape[-2:], mode="bilinear", align_corners=False)
            e3 = self.ctx_join(torch.cat([e3, centre], 1))                                    # (bs, c3, S/8, S/8)
        d2 = self.dec2(torch.cat([F.interpolate(e3, size=e2.shape[-2:], mode="nearest"), e2], 1))
        d1 = self.dec1(torch.cat([F.interpolate(d2, size=e1.shape[-2:], mode="nearest"), e1], 1))
        return self.heat(d1)

    def forward(self, x: torch.Tensor, wide: torch.Tensor | None = None) -> torch.Tensor:
        """(bs, 3, S, S) [, wide (bs, 3, S, S)] -> (bs, K, 2) expected (x, y) in crop pixels."""
        return soft_argmax(self.heatmaps(x, wide))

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
