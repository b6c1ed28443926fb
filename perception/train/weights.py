"""The one weights loader: shipped weights files and trainer checkpoints, read with weights_only=True.

A weights file is a plain dict {"name", "imgsz", "state_dict", "meta"} of half-precision tensors; a
trainer checkpoint (last.pt) holds {"config", "name", "imgsz", "epoch", "model", "ema", "updates",
"optimizer", "best_fitness"}. Every way a file can be unusable (missing, empty, truncated, random
bytes, a pickle with code in it, another model's tensors, the wrong keypoint shape, NaN values) is a
`WeightsError` that names the file and what is wrong, never a raw torch traceback. Writes go through
the project's atomic writer (fsync'ed, then renamed), so an interrupted save never leaves half a file.
"""

from __future__ import annotations

import io
import math
import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from perception.data.atomic import write_bytes_atomic
from perception.errors import ConfigError, WeightsError
from perception.keypoints import NUM_KEYPOINTS
from perception.model import PoseModel, build_model
from perception.model.build import ABLATION_NAMES, canonical_name

DEFAULT_IMGSZ = 320
CHECKPOINT_KEYS = ("config", "name", "imgsz", "epoch", "model", "ema", "updates", "optimizer", "best_fitness")
KPT_HEAD_KEY = "head.kpt.0.2.bias"  # the first scale's keypoint output: NUM_KEYPOINTS * 3 channels


def half_state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state dict with floating tensors in float16 (integer buffers kept)."""
    return {k: (v.detach().half() if v.is_floating_point() else v.detach()).cpu().contiguous().clone()
            for k, v in model.state_dict().items()}


def save_torch(obj: Any, path: str | Path) -> Path:
    """torch.save `obj` to `path` atomically (serialised in memory, written, fsync'ed, renamed)."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    write_bytes_atomic(Path(path), buffer.getvalue())
    return Path(path)


def save_weights(model: torch.nn.Module, name: str, imgsz: int, path: str | Path, meta: dict | None = None) -> Path:
    """Write the (unfused) model as a half-precision weights file."""
    return save_torch({"name": name, "imgsz": int(imgsz), "state_dict": half_state_dict(model),
                       "meta": meta or {}}, path)


def load_file(path: str | Path) -> Any:
    """torch.load(path, weights_only=True), every failure a WeightsError naming the file."""
    path = Path(path)
    if path.is_dir():
        raise WeightsError(path, "is a folder, not a weights file")
    if not path.is_file():
        raise WeightsError(path, "no such weights file")
    if path.stat().st_size == 0:
        raise WeightsError(path, "is empty (0 bytes)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "GLOBAL" in str(exc):  # the weights_only unpickler met a class or function reference
            raise WeightsError(path, "refused: it holds Python objects other than tensors and plain data "
                                     "(teasim loads weights with weights_only=True, so a file cannot run code)") from None
        raise WeightsError(path, "is not a torch weights file (corrupt or truncated?)") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError, KeyError, IndexError, OSError) as exc:
        reason = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
        raise WeightsError(path, f"is not a torch weights file (corrupt or truncated?): {reason}") from None


def _check_name(path: Path, name: object) -> str:
    """The canonical model name, or a WeightsError for a missing or unknown one."""
    if not isinstance(name, str):
        raise WeightsError(path, f"has no valid model name ('name' is {name!r}); expected one of "
                                 f"{', '.join(ABLATION_NAMES)}")
    try:
        return canonical_name(name)
    except ConfigError:
        raise WeightsError(path, f"names model {name!r}, which teasim does not know "
                                 f"(known: {', '.join(ABLATION_NAMES)})") from None


def _check_state(path: Path, state: object, what: str) -> dict[str, torch.Tensor]:
    """A dict of finite tensors (float32 copies of the floating ones)."""
    if not isinstance(state, Mapping) or not state:
        raise WeightsError(path, f"its {what} is {type(state).__name__}, not a non-empty dict of tensors")
    out = {}
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise WeightsError(path, f"{what}[{key!r}] is a {type(value).__name__}, not a tensor")
        if value.is_floating_point():
            value = value.float()
            if not bool(torch.isfinite(value).all()):
                raise WeightsError(path, f"{what}[{key!r}] holds NaN or infinite values (a diverged run?)")
        out[str(key)] = value
    return out


def _check_imgsz(path: Path, imgsz: object) -> int:
    if isinstance(imgsz, bool) or not isinstance(imgsz, int) or imgsz < 32 or imgsz % 32:
        raise WeightsError(path, f"its training size imgsz={imgsz!r} is not a positive multiple of 32")
    return imgsz


def read_weights(path: str | Path, name: str | None = None) -> tuple[str, int, dict, dict]:
    """(model name, imgsz, float32 state dict, meta) of a weights file or trainer checkpoint (its EMA).

    `name` is the model the caller expects: a file naming another model is refused, and a bare state
    dict (no name inside) needs it.
    """
    path = Path(path)
    data = load_file(path)
    if not isinstance(data, Mapping):
        raise WeightsError(path, f"holds a {type(data).__name__}, not a weights dict")
    if "ema" in data:  # trainer checkpoint
        state, meta, what = data["ema"], {"epoch": data.get("epoch")}, "ema"
        file_name, imgsz = data.get("name"), data.get("imgsz", DEFAULT_IMGSZ)
    elif "state_dict" in data:
        state, meta, what = data["state_dict"], data.get("meta", {}), "state_dict"
        file_name, imgsz = data.get("name"), data.get("imgsz", DEFAULT_IMGSZ)
    elif data and all(isinstance(v, torch.Tensor) for v in data.values()):  # a bare state dict
        if name is None:
            raise WeightsError(path, "is a bare state dict without a model name; say which model it is")
        state, meta, what, file_name, imgsz = data, {}, "state dict", name, DEFAULT_IMGSZ
    else:
        raise WeightsError(path, f"is not a teasim weights file (keys: {sorted(map(str, data))[:8]}); "
                                 "expected 'name', 'imgsz' and 'state_dict'")
    file_name = _check_name(path, file_name)
    if name is not None and canonical_name(name) != file_name:
        raise WeightsError(path, f"holds {file_name!r} weights, not {canonical_name(name)!r}")
    if not isinstance(meta, Mapping):
        meta = {}
    return file_name, _check_imgsz(path, imgsz), _check_state(path, state, what), dict(meta)


def load_state(model: torch.nn.Module, state: Mapping[str, torch.Tensor], path: str | Path) -> None:
    """model.load_state_dict(state), a mismatch explained (keypoint shape, another model) as a WeightsError."""
    path = Path(path)
    expected = model.state_dict()
    if KPT_HEAD_KEY in state and KPT_HEAD_KEY in expected and state[KPT_HEAD_KEY].shape != expected[KPT_HEAD_KEY].shape:
        got, want = state[KPT_HEAD_KEY].shape[0], expected[KPT_HEAD_KEY].shape[0]
        raise WeightsError(path, f"its keypoint head has {got} outputs per anchor ({got / 3:g} keypoints x 3); "
                                 f"teasim's schema needs {want} ({NUM_KEYPOINTS} keypoints x 3)")
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    if missing or unexpected:
        raise WeightsError(path, f"does not fit model {getattr(model, 'name', type(model).__name__)!r}: "
                                 f"{len(missing)} tensors missing (e.g. {missing[:2]}), {len(unexpected)} unexpected "
                                 f"(e.g. {unexpected[:2]}); are these another model's weights?")
    for key, value in expected.items():
        if state[key].shape != value.shape:
            raise WeightsError(path, f"tensor {key!r} has shape {tuple(state[key].shape)}, the model expects "
                                     f"{tuple(value.shape)}")
    model.load_state_dict(state)


def load_model(path: str | Path, name: str | None = None, fuse: bool = True) -> tuple[PoseModel, int, dict]:
    """(model in eval mode, fused unless fuse=False; its training imgsz; meta) from a weights file."""
    name, imgsz, state, meta = read_weights(path, name)
    model = build_model(name)
    load_state(model, state, path)
    model.eval()
    if fuse:
        model.fuse()
    return model, imgsz, {"name": name, **meta}


def read_checkpoint(path: str | Path) -> dict:
    """A trainer checkpoint (RUN/last.pt) with every entry `--resume` needs, its tensors checked."""
    path = Path(path)
    data = load_file(path)
    if not isinstance(data, Mapping):
        raise WeightsError(path, f"holds a {type(data).__name__}, not a training checkpoint")
    missing = [k for k in CHECKPOINT_KEYS if k not in data]
    if missing:
        hint = " (a shipped weights file cannot be resumed; use --init to start from it)" if "state_dict" in data else ""
        raise WeightsError(path, f"is not a training checkpoint: {', '.join(missing)} missing{hint}")
    if not isinstance(data["config"], Mapping):
        raise WeightsError(path, "its 'config' is not a dict of training settings")
    ckpt = dict(data)
    ckpt["name"] = _check_name(path, data["name"])
    ckpt["model"] = _check_state(path, data["model"], "model")
    ckpt["ema"] = _check_state(path, data["ema"], "ema")
    for key in ("epoch", "updates"):
        if isinstance(data[key], bool) or not isinstance(data[key], int) or data[key] < 0:
            raise WeightsError(path, f"its {key!r} is {data[key]!r}, not an integer >= 0")
    if not isinstance(data["best_fitness"], (int, float)) or math.isnan(data["best_fitness"]):
        raise WeightsError(path, f"its 'best_fitness' is {data['best_fitness']!r}, not a number")
    return ckpt


REFINER_NAME = "pick-refiner"  # the `name` of a pick-point refiner file (perception.refiner)


def save_refiner(net: torch.nn.Module, config: Mapping[str, Any], path: str | Path, meta: dict | None = None) -> Path:
    """Write a pick-point refiner (unfused) as a half-precision weights file with its RefinerConfig as a dict."""
    return save_torch({"name": REFINER_NAME, "config": dict(config), "state_dict": half_state_dict(net),
                       "meta": meta or {}}, path)


def read_refiner(path: str | Path) -> tuple[dict, dict, dict]:
    """(float32 state dict, config dict, meta) of a pick-point refiner file; a pose model's file (or anything else)
    is a WeightsError naming the file."""
    path = Path(path)
    data = load_file(path)
    if not isinstance(data, Mapping) or "state_dict" not in data:
        raise WeightsError(path, "is not a pick-refiner weights file (expected 'name', 'config' and 'state_dict')")
    if data.get("name") != REFINER_NAME:
        raise WeightsError(path, f"holds {data.get('name')!r} weights, not a {REFINER_NAME!r} (a pose model's "
                                 "weights go to --weights, the refiner's to --refiner)")
    if not isinstance(data.get("config"), Mapping):
        raise WeightsError(path, f"its 'config' is {type(data.get('config')).__name__}, not a dict of refiner settings")
    meta = data.get("meta", {})
    return _check_state(path, data["state_dict"], "state_dict"), dict(data["config"]), dict(meta) if isinstance(
        meta, Mapping) else {}
