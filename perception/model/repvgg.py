"""RepVGG block (3x3 + 1x1 branches, optional identity BN) and its re-parameterisation into one 3x3 conv."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from perception.model.conv import Conv, batchnorm, fold_bn


class RepVGG(nn.Module):
    """act(BN(conv3x3(x)) + BN(conv1x1(x)) [+ BN(x)]); fuse() turns it into act(conv3x3_with_bias(x))."""

    def __init__(self, c1: int, c2: int, act: bool = True, identity: bool = False) -> None:
        super().__init__()
        self.conv3: Conv | None = Conv(c1, c2, 3, act=False)
        self.conv1: Conv | None = Conv(c1, c2, 1, act=False)
        self.bn: nn.BatchNorm2d | None = batchnorm(c2) if identity and c1 == c2 else None
        self.act = nn.SiLU() if act else nn.Identity()
        self.fused: nn.Conv2d | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(bs, c1, h, w) -> (bs, c2, h, w)."""
        if self.fused is not None:
            return self.act(self.fused(x))
        assert self.conv3 is not None and self.conv1 is not None  # unfused: both branches are there
        y = self.conv3(x) + self.conv1(x)
        if self.bn is not None:
            y = y + self.bn(x)
        return self.act(y)

    def fuse(self) -> None:
        """Re-parameterise the branches into a single 3x3 conv with bias (eval-mode equivalent)."""
        if self.fused is not None:
            return
        assert self.conv3 is not None and self.conv1 is not None
        w3, b3 = fold_bn(self.conv3.conv.weight, self.conv3.conv.bias, self.conv3.bn)  # (c2, c1, 3, 3)
        w1, b1 = fold_bn(self.conv1.conv.weight, self.conv1.conv.bias, self.conv1.bn)  # (c2, c1, 1, 1)
        w, b = w3 + F.pad(w1, [1, 1, 1, 1]), b3 + b1
        if self.bn is not None:
            eye = torch.zeros_like(w)
            idx = torch.arange(w.shape[0])
            eye[idx, idx, 1, 1] = 1.0  # the identity map as a 3x3 kernel
            wi, bi = fold_bn(eye, None, self.bn)
            w, b = w + wi, b + bi
        fused = nn.Conv2d(w.shape[1], w.shape[0], 3, 1, 1, bias=True).to(w.device).requires_grad_(False)
        assert fused.bias is not None
        fused.weight.data.copy_(w)
        fused.bias.data.copy_(b)
        self.fused = fused
        self.conv3 = self.conv1 = self.bn = None


class RepC3(nn.Module):
    """RT-DETR's CSPRepLayer: cv3(RepVGG^n(cv1(x)) + cv2(x)) with hidden width c2*e (cv3 Identity when e == 1)."""

    def __init__(self, c1: int, c2: int, n: int = 3, e: float = 1.0) -> None:
        super().__init__()
        c_ = int(c2 * e)
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c1, c_, 1)
        self.m = nn.Sequential(*(RepVGG(c_, c_) for _ in range(n)))
        self.cv3 = Conv(c_, c2, 1) if c_ != c2 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(bs, c1, h, w) -> (bs, c2, h, w)."""
        return self.cv3(self.m(self.cv1(x)) + self.cv2(x))
