"""Model summary: parameter counts, FLOPs from torch's FlopCounterMode, and a per-layer table."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

if TYPE_CHECKING:
    from perception.model.build import PoseModel


def count_params(model: nn.Module) -> int:
    """All parameters, frozen ones included (as Ultralytics' model.info counts them)."""
    return sum(p.numel() for p in model.parameters())


@dataclass(frozen=True)
class Flops:
    """FLOPs of one forward pass; torch counts 2 FLOPs per multiply-accumulate (so GFLOPs = 2 x GMACs, like thop x 2)."""

    total: float  # every op FlopCounterMode knows: convolutions and matmuls (attention)
    conv: float  # convolutions only: what Ultralytics' thop-based GFLOPs counts for these models

    @property
    def gflops(self) -> float:
        """total / 1e9."""
        return self.total / 1e9

    @property
    def conv_gflops(self) -> float:
        """conv / 1e9."""
        return self.conv / 1e9


def count_flops(model: nn.Module, imgsz: int = 640) -> Flops:
    """FLOPs of model on one (1, 3, imgsz, imgsz) image, in the model's current mode."""
    p = next(model.parameters())
    x = torch.zeros(1, 3, imgsz, imgsz, dtype=p.dtype, device=p.device)
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(x)
    by_op = counter.get_flop_counts()["Global"]
    conv = sum(v for op, v in by_op.items() if "convolution" in str(op))
    return Flops(float(counter.get_total_flops()), float(conv))


def _shapes(out: object) -> str:
    """Shape text of a tensor or of a (nested) sequence of tensors."""
    if isinstance(out, torch.Tensor):
        return str(tuple(out.shape))
    if isinstance(out, (list, tuple)):
        return "[" + ", ".join(_shapes(o) for o in out) + "]"
    return type(out).__name__


def describe(m: nn.Module) -> str:
    """Class name; 'MBConv x5' for a Sequential of one block type."""
    kinds = {type(c).__name__ for c in m.children()}
    if isinstance(m, nn.Sequential) and len(kinds) == 1:
        return f"{kinds.pop()} x{len(m)}"
    return type(m).__name__


@dataclass(frozen=True)
class Layer:
    """One row of the layer table."""

    index: int
    name: str
    module: str
    params: int
    output: str


def layer_table(model: PoseModel, imgsz: int = 640) -> list[Layer]:
    """The children of model.backbone and model.neck, then model.head, in call order with params and output shapes."""
    parts = [(f"{part}.{n}", m) for part in ("backbone", "neck") for n, m in getattr(model, part).named_children()]
    parts = [(n, m) for n, m in parts if not isinstance(m, nn.Identity)] + [("head", model.head)]
    seen: dict[str, str] = {}  # insertion order = call order

    def record(name: str):  # a hook that returns None leaves the module's output alone
        def hook(_m: nn.Module, _i: object, out: object) -> None:
            seen.setdefault(name, _shapes(out))
        return hook

    hooks = [m.register_forward_hook(record(n)) for n, m in parts]
    try:
        p = next(model.parameters())
        with torch.no_grad():
            model.raw(torch.zeros(1, 3, imgsz, imgsz, dtype=p.dtype, device=p.device))
    finally:
        for h in hooks:
            h.remove()
    modules = dict(parts)
    return [Layer(i, n, describe(modules[n]), count_params(modules[n]), out) for i, (n, out) in enumerate(seen.items())]
