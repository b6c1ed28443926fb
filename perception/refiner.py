"""The pick-point refiner: a second stage on a full-resolution crop around each detected shoot (issue 15 item 4).

This goes beyond the ECS-Tea paper on purpose. The one-stage pose model sees the image at 320 px (one input pixel is
two image pixels) and places the pick point several pixels off a stem a few pixels wide; the refiner looks at an
S x S crop of the original image centred on the detector's pick point and re-places the pick point and the stem nodes
next to it (`RefinerConfig.keypoints`) with `perception.model.refiner.RefinerNet`.

    refiner = PickRefiner.load("assets/weights/pick-refiner.pt")
    keypoints = refiner.refine(rgb, keypoints)     # (n, 8, 3) x y conf in original pixels -> refined copy
    Predictor(weights, refiner=refiner)            # the detector with the second stage (EcsTeaDetector(refiner=...))

Crops are cut at integer offsets, so a crop pixel is an original pixel (no resampling); outside the image the border
pixels are repeated. With `context_px` the network also gets a wider crop on the same centre averaged down to the
crop's size (`downsample`), as in its training. A refined point that moved farther than `max_shift_px` from the
detector's is not trusted (the detector's point is kept).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from perception.checks import Checked, Number, OneOf, Seq, integer, positive, spec
from perception.ecs_tea_detector import DEFAULT_REFINER_WEIGHTS
from perception.errors import ConfigError, WeightsError
from perception.keypoints import KEYPOINT_NAMES, NUM_KEYPOINTS, PICK_INDEX
from perception.model.refiner import RefinerNet
from perception.train.weights import REFINER_NAME, load_state, read_refiner

__all__ = ["DEFAULT_REFINER_WEIGHTS", "REFINER_NAME", "PickRefiner", "RefinerConfig", "crop_origin", "cut_crops",
           "downsample"]

STEM_KEYPOINTS = ("leaf2_node", "leaf3_node", "pick_point")
CROP_PX = Number(32, 512, integer=True, multiple=8, unit="px")  # three stride-2 stages
CONTEXT_PX = Number(0, 4096, integer=True, unit="px")  # 0 or 2-8 x crop_px (RefinerConfig.check)
KEYPOINTS = Seq(OneOf(KEYPOINT_NAMES), min_length=1)


@dataclass(frozen=True)
class RefinerConfig(Checked):
    """What the refiner looks at and re-places (stored in its weights file)."""

    PREFIX = "refiner"
    crop_px: int = spec(96, CROP_PX, "side of the full-resolution crop centred on the detector's pick point")
    keypoints: tuple[str, ...] = spec(STEM_KEYPOINTS, KEYPOINTS,
                                      "keypoints the refiner re-places (the others keep the detector's position)")
    width: int = spec(24, integer(8, 128), "channels of the network's first stage")
    max_shift_px: float = spec(32.0, positive("px"), "a refined point farther than this from the detector's is not "
                                                     "trusted (the detector's is kept)")
    context_px: int = spec(0, CONTEXT_PX,
                           "side of a wider crop on the same centre, averaged down to crop_px, that the network also "
                           "sees (0 = none; else 2 to 8 times crop_px)")

    def check(self) -> None:
        if len(set(self.keypoints)) != len(self.keypoints):
            raise ConfigError("refiner.keypoints", self.keypoints, "must not name a keypoint twice")
        if self.context_px and (self.context_px % self.crop_px or not 2 <= self.context_px // self.crop_px <= 8):
            raise ConfigError("refiner.context_px", self.context_px,
                              f"must be 0 or 2 to 8 times crop_px ({self.crop_px})")

    @property
    def context(self) -> int:
        """How many original pixels one pixel of the wide view averages per side (0: no wide view)."""
        return self.context_px // self.crop_px

    @property
    def indices(self) -> np.ndarray:
        """Indices of `keypoints` in the 8-keypoint schema."""
        return np.array([KEYPOINT_NAMES.index(k) for k in self.keypoints])

    def to_dict(self) -> dict:
        out = asdict(self)
        out["keypoints"] = list(self.keypoints)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> RefinerConfig:
        data = dict(data)
        if "keypoints" in data and isinstance(data["keypoints"], list):
            data["keypoints"] = tuple(data["keypoints"])
        return cls(**data)


def crop_origin(centre_xy: np.ndarray, crop_px: int) -> np.ndarray:
    """(n, 2) integer top-left corners of the crops centred on `centre_xy` (n, 2) (pixel centres are integers)."""
    return np.floor(np.asarray(centre_xy, dtype=np.float64) + 0.5).astype(np.int64) - crop_px // 2


def cut_crops(rgb: np.ndarray, origins: np.ndarray, crop_px: int) -> np.ndarray:
    """(n, S, S, 3) uint8 crops of an (H, W, 3) image at integer `origins` (n, 2) (x0, y0); border pixels repeated."""
    h, w = rgb.shape[:2]
    origins = np.asarray(origins, dtype=np.int64).reshape(-1, 2)
    r = np.arange(crop_px)
    out = np.empty((len(origins), crop_px, crop_px, 3), np.uint8)
    for i, (x0, y0) in enumerate(origins):
        ys = np.clip(y0 + r, 0, h - 1)
        xs = np.clip(x0 + r, 0, w - 1)
        out[i] = rgb[ys[:, None], xs[None, :]]
    return out


def downsample(crops: np.ndarray, factor: int) -> np.ndarray:
    """(n, fS, fS, 3) uint8 -> (n, S, S, 3) float32: the mean of each factor x factor block (area averaging)."""
    n, h, w, c = crops.shape
    return crops.reshape(n, h // factor, factor, w // factor, factor, c).mean((2, 4), dtype=np.float32)


def crops_tensor(crops: np.ndarray) -> torch.Tensor:
    """(n, S, S, 3) uint8 (or float in 0-255) -> float (n, 3, S, S) in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(crops.transpose(0, 3, 1, 2))).float().div_(255.0)


class PickRefiner:
    """A loaded refiner network and its config: `refine(rgb, keypoints)` re-places the configured keypoints."""

    def __init__(self, net: RefinerNet, config: RefinerConfig, meta: dict | None = None) -> None:
        self.net = net.eval()
        self.config = config
        self.meta = meta or {}

    @classmethod
    def load(cls, path: str | Path = DEFAULT_REFINER_WEIGHTS) -> PickRefiner:
        """From a refiner weights file (`perception.train.weights.read_refiner`; fused, eval mode)."""
        state, config, meta = read_refiner(path)
        try:
            cfg = RefinerConfig.from_dict(config)
        except (ConfigError, TypeError) as exc:
            raise WeightsError(path, f"its refiner config {config!r} is not usable: {exc}") from None
        net = RefinerNet(len(cfg.keypoints), cfg.width, cfg.context)
        load_state(net, state, path)
        return cls(net.eval().fuse(), cfg, meta)

    @torch.no_grad()
    def refine(self, rgb: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        """A copy of `keypoints` (n, 8, 3) (x, y, conf in original pixels of `rgb`) with the configured keypoints
        re-placed from a crop centred on each shoot's pick point; confidences are kept."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ConfigError("rgb", f"{rgb.dtype} {rgb.shape}", "must be an (H, W, 3) uint8 RGB image")
        kp = np.array(keypoints, dtype=np.float64).reshape(-1, NUM_KEYPOINTS, 3)
        if not len(kp):
            return kp
        centre = kp[:, PICK_INDEX, :2]
        if not np.isfinite(centre).all():
            raise ConfigError("keypoints", "non-finite pick point", "the refiner needs every shoot's pick (x, y)")
        s, c = self.config.crop_px, self.config.context_px
        origins = crop_origin(centre, s)
        wide = crops_tensor(downsample(cut_crops(rgb, crop_origin(centre, c), c), self.config.context)) if c else None
        xy = self.net(crops_tensor(cut_crops(rgb, origins, s)), wide).double().numpy() + origins[:, None, :]
        idx = self.config.indices
        moved = np.linalg.norm(xy - kp[:, idx, :2], axis=-1) <= self.config.max_shift_px
        kp[:, idx, :2] = np.where(moved[..., None], xy, kp[:, idx, :2])
        return kp
