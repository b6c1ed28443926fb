"""Weights files: half-precision state dicts with the model name and training size, loaded with weights_only=True.

A weights file is a plain dict {"name", "imgsz", "state_dict", "meta"}; `load_model` also reads the
trainer's checkpoints (last.pt / best.pt, whose "ema" entry it uses) and a bare state dict when
`name` is given.
"""

from __future__ import annotations

from pathlib import Path

import torch

from perception.data.errors import DatasetError
from perception.model import PoseModel, build_model

DEFAULT_IMGSZ = 320


def half_state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state dict with floating tensors in float16 (integer buffers kept)."""
    return {k: (v.detach().half() if v.is_floating_point() else v.detach()).cpu().contiguous().clone()
            for k, v in model.state_dict().items()}


def save_weights(model: torch.nn.Module, name: str, imgsz: int, path: str | Path, meta: dict | None = None) -> Path:
    """Write the (unfused) model as a half-precision weights file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"name": name, "imgsz": int(imgsz), "state_dict": half_state_dict(model), "meta": meta or {}}, tmp)
    tmp.replace(path)
    return path


def read_weights(path: str | Path, name: str | None = None) -> tuple[str, int, dict, dict]:
    """(model name, imgsz, float32 state dict, meta) of a weights file or trainer checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such weights file")
    data = torch.load(path, map_location="cpu", weights_only=True)
    if "ema" in data:  # trainer checkpoint
        state, meta = data["ema"], {"epoch": data.get("epoch")}
        name, imgsz = name or data["name"], data.get("imgsz", DEFAULT_IMGSZ)
    elif "state_dict" in data:
        state, meta = data["state_dict"], data.get("meta", {})
        name, imgsz = name or data["name"], data.get("imgsz", DEFAULT_IMGSZ)
    else:  # a bare state dict
        if name is None:
            raise DatasetError(f"{path}: a bare state dict needs the model name")
        state, meta, imgsz = data, {}, DEFAULT_IMGSZ
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    return name, int(imgsz), state, meta


def load_model(path: str | Path, name: str | None = None, fuse: bool = True) -> tuple[PoseModel, int, dict]:
    """(model in eval mode, fused unless fuse=False; its training imgsz; meta) from a weights file."""
    name, imgsz, state, meta = read_weights(path, name)
    model = build_model(name)
    model.load_state_dict(state)
    model.eval()
    if fuse:
        model.fuse()
    return model, imgsz, {"name": name, **meta}
