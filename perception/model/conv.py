"""Conv = Conv2d + BatchNorm + SiLU, its depthwise variant, and BN folding (as Ultralytics fuses)."""

from __future__ import annotations

import math

import torch
from torch import nn

BN_EPS = 1e-3  # Ultralytics' initialize_weights sets every BatchNorm2d to these two values
BN_MOMENTUM = 0.03


def autopad(k: int, d: int = 1) -> int:
    """'Same' padding for an odd kernel k with dilation d."""
    return d * (k - 1) // 2


def batchnorm(c: int) -> nn.BatchNorm2d:
    """BatchNorm2d with the Ultralytics eps and momentum."""
    return nn.BatchNorm2d(c, eps=BN_EPS, momentum=BN_MOMENTUM)


class Conv(nn.Module):
    """Conv2d(bias=False) -> BatchNorm2d -> SiLU (act=False: no activation)."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, g: int = 1, d: int = 1, act: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, autopad(k, d), dilation=d, groups=g, bias=False)
        self.bn: nn.Module = batchnorm(c2)
        self.act = nn.SiLU() if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(bs, c1, h, w) -> (bs, c2, h/s, w/s)."""
        return self.act(self.bn(self.conv(x)))

    def fuse(self) -> None:
        """Fold the BatchNorm into the conv (idempotent): the conv gains a bias, bn becomes Identity."""
        if isinstance(self.bn, nn.BatchNorm2d):
            self.conv = fuse_conv_bn(self.conv, self.bn)
            self.bn = nn.Identity()


class DWConv(Conv):
    """Conv with groups = gcd(c1, c2): fully depthwise when c1 == c2."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, d: int = 1, act: bool = True) -> None:
        super().__init__(c1, c2, k, s, g=math.gcd(c1, c2), d=d, act=act)


def fold_bn(w: torch.Tensor, b: torch.Tensor | None, bn: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """Kernel and bias of the single conv equal to bn(conv_{w,b}(x)) in eval mode (bn may be Identity)."""
    w = w.detach()
    b = b.detach() if b is not None else torch.zeros(w.shape[0], dtype=w.dtype, device=w.device)
    if not isinstance(bn, nn.BatchNorm2d):
        return w, b
    assert bn.running_var is not None and bn.running_mean is not None, "fold_bn needs running statistics"
    scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps)  # (c2,)
    return w * scale.view(-1, 1, 1, 1), bn.bias.detach() + (b - bn.running_mean) * scale


def fuse_conv_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A new Conv2d with bias that computes bn(conv(x)) with bn's running statistics."""
    pair = lambda v: (int(v[0]), int(v[1]))  # noqa: E731  (Conv2d's attributes are typed tuple[int, ...])
    padding = conv.padding if isinstance(conv.padding, str) else pair(conv.padding)
    fused = nn.Conv2d(
        conv.in_channels, conv.out_channels, pair(conv.kernel_size), pair(conv.stride), padding,
        dilation=pair(conv.dilation), groups=conv.groups, bias=True,
    ).to(conv.weight.device)
    w, b = fold_bn(conv.weight, conv.bias, bn)
    assert fused.bias is not None
    fused.weight.data.copy_(w)
    fused.bias.data.copy_(b)
    fused.requires_grad_(False)
    return fused


def fuse_model(model: nn.Module) -> nn.Module:
    """Fold every module that has a fuse() (Conv, DWConv, RepVGG) in place; returns model in eval mode."""
    model.eval()
    for m in list(model.modules()):  # pre-order: a RepVGG folds its own branches before they are visited
        fuse = getattr(m, "fuse", None) if m is not model else None
        if callable(fuse):
            fuse()
    return model
