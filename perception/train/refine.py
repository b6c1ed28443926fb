"""Training the pick-point refiner (`perception.refiner`, issue 15 item 4) on the crops of rendered datasets.

    result = train_refiner(RefineTrainConfig(data=("runs/ds_close", "runs/ds"), out="runs/refiner"))

* **Crops**: every labelled shoot whose pick point is labelled (v != 0) and whose box side sqrt(w h) is at least
  `min_side_px` gives one crop per epoch, cut from the full-resolution image around its true pick point displaced
  by a simulated detector error: per axis N(0, `jitter_px`), and with probability `wide_fraction` N(0,
  `wide_jitter_px`) instead; with probability `hop_fraction` the true stem's pick-to-leaf3-node vector times
  U(-`hop_span`, `hop_span`) is added (a pick keypoint that landed on a stem node, up or down the stem: the
  one-stage model's commonest large error); the displacement capped at `max_offset_px`. The targets are the
  refined keypoints' true positions in crop pixels; those with v = 0 or outside the crop do not count.
* **The wide view** (`context_px` > 0): the context_px-side crop on the same displaced centre, averaged down to
  crop_px (`perception.refiner.downsample`), as the refiner cuts it at run time.
* **Augmentation** (training only): horizontal flip (no keypoint has a mirror twin), brightness x U(0.7, 1.3),
  per-channel gain N(1, 0.08), Gaussian pixel noise of std U(0, 4) levels.
* **Loss**: the distance between the soft-argmax position and the truth (crop pixels) plus the cross-entropy of
  the heatmap against a Gaussian (sigma 2 px) around the truth, averaged over counted keypoints. AdamW (weight
  decay 1e-4), cosine decay from lr0 to lr0 / 100, bfloat16 autocast + channels_last on CPUs that support it (the
  loss in float32), one generator per (seed, epoch): same seed, same weights.
* **Validation** every epoch on the datasets' val splits with fixed displacements (seed 0): the median and p90
  distance of each refined keypoint to its truth and, as the yardstick, of the displaced centre to the true pick.
  `best.pt` holds the epoch with the lowest val median pick error; `results.csv` one row per epoch.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from perception.checks import Checked, Flag, Maybe, Number, Seq, Text, fraction, integer, spec
from perception.data.errors import DatasetError
from perception.errors import ConfigError
from perception.keypoints import LEAF3_NODE, PICK_INDEX
from perception.model.refiner import RefinerNet, cell_centres, soft_argmax
from perception.refiner import (
    CONTEXT_PX,
    CROP_PX,
    KEYPOINTS,
    STEM_KEYPOINTS,
    RefinerConfig,
    crop_origin,
    crops_tensor,
    cut_crops,
    downsample,
)
from perception.train.dataset import dataset_roots, load_split
from perception.train.weights import save_refiner

HEATMAP_SIGMA_PX = 2.0  # Gaussian target of the heatmap term (crop px; one heatmap cell is 2 px)
HEATMAP_WEIGHT = 1.0


@dataclass(frozen=True)
class RefineTrainConfig(Checked):
    """Everything a refiner training run depends on (saved in its weights' meta)."""

    data: tuple[str, ...] = spec(check=Seq(Text(), min_length=1), help="dataset folders (their train and val splits)")
    out: str = spec("runs/refiner", Text(), "run folder")
    epochs: int = spec(10, integer(1, 10_000), "epochs (one crop per shoot each)")
    batch: int = spec(32, integer(1, 4096), "crops per optimiser step")
    lr0: float = spec(2e-3, Number(0.0, 1.0, lo_open=True), "initial AdamW learning rate (cosine decay to lr0 / 100)")
    crop_px: int = spec(96, CROP_PX, "crop side")
    keypoints: tuple[str, ...] = spec(STEM_KEYPOINTS, KEYPOINTS, "keypoints refined")
    width: int = spec(24, integer(8, 128), "channels of the network's first stage")
    jitter_px: float = spec(6.0, Number(0.0, 256.0, unit="px"), "std per axis of the simulated detector error")
    wide_jitter_px: float = spec(14.0, Number(0.0, 256.0, unit="px"), "... the std of the wide draws")
    wide_fraction: float = spec(0.2, fraction(), "share of wide draws")
    hop_fraction: float = spec(0.0, fraction(), "share of draws also moved along the true stem by a multiple of the "
                                                "pick-to-leaf3-node vector")
    hop_span: float = spec(2.0, Number(0.0, 8.0), "... that multiple is drawn from U(-hop_span, hop_span)")
    max_offset_px: float = spec(32.0, Number(0.0, 256.0, unit="px"), "cap on the simulated error (the weights' "
                                                                      "max_shift_px is the larger of it and 32)")
    context_px: int = spec(0, CONTEXT_PX, "side of the wider view on the same centre, averaged down to crop_px "
                                          "(0 = none)")
    min_side_px: float = spec(24.0, Number(0.0, 4096.0, unit="px"), "shoots with a smaller box side sqrt(w h) are "
                                                                    "not used")
    seed: int = spec(0, integer(0), "seed of initialisation, displacements and augmentation")
    threads: int | None = spec(None, Maybe(integer(1, 1024)), "torch CPU threads (None: torch's default)")
    bf16: bool | None = spec(None, Maybe(Flag()), "bfloat16 autocast + channels_last; None = where supported")
    limit: int | None = spec(None, Maybe(integer(1)), "use only the first N images of each split (tests)")

    def check(self) -> None:
        self.refiner_config()  # the crop and keypoint rules are RefinerConfig's
        if self.max_offset_px >= self.crop_px / 2:
            raise ConfigError("max_offset_px", self.max_offset_px, f"must be below half the crop ({self.crop_px / 2:g} px)")

    def refiner_config(self) -> RefinerConfig:
        return RefinerConfig(crop_px=self.crop_px, keypoints=tuple(self.keypoints), width=self.width,
                             max_shift_px=max(self.max_offset_px, RefinerConfig.max_shift_px),
                             context_px=self.context_px)


@dataclass
class CropSet:
    """Patches around the true pick points of one split: wide enough to cut any displaced crop without re-reading."""

    patches: np.ndarray  # (n, P, P, 3) uint8, P = max(crop, context) + 2 (max_offset + 1), centred on the true pick
    targets: np.ndarray  # (n, K, 2) refined keypoints in patch pixels
    valid: np.ndarray  # (n, K) bool: labelled (v != 0)
    stem: np.ndarray  # (n, 2) the true pick point -> leaf3 node vector (px)

    def __len__(self) -> int:
        return len(self.patches)


def crop_set(roots: tuple[Path, ...], split: str, config: RefineTrainConfig) -> CropSet:
    """The CropSet of `split` over every dataset folder (one folder's images in memory at a time)."""
    rc = config.refiner_config()
    margin = int(math.ceil(config.max_offset_px)) + 1
    size = max(rc.crop_px, rc.context_px) + 2 * margin
    idx = rc.indices
    patches, targets, valid, stem = [], [], [], []
    for root in roots:
        for sample in load_split(root, split, config.limit):
            for inst in sample.instances:
                side = float(np.sqrt(np.prod(inst.bbox_xyxy[2:] - inst.bbox_xyxy[:2])))
                if inst.visibility[PICK_INDEX] == 0 or side < config.min_side_px:
                    continue
                origin = crop_origin(inst.keypoints[PICK_INDEX][None], size)
                patches.append(cut_crops(sample.image, origin, size)[0])
                targets.append(inst.keypoints[idx] - origin)
                valid.append(inst.visibility[idx] != 0)
                stem.append(inst.keypoints[LEAF3_NODE] - inst.keypoints[PICK_INDEX])
    if not patches:
        raise DatasetError(f"{', '.join(map(str, roots))}: no shoot in the {split!r} split has a labelled pick point "
                           f"and a box side of at least {config.min_side_px:g} px")
    return CropSet(np.stack(patches), np.asarray(targets, np.float32), np.asarray(valid),
                   np.nan_to_num(np.asarray(stem, np.float64)))


def displacements(rng: np.random.Generator, n: int, config: RefineTrainConfig, stem: np.ndarray | None = None
                  ) -> np.ndarray:
    """(n, 2) integer simulated detector errors (px); `stem` (n, 2), the true pick-to-leaf3-node vectors, is
    needed when config.hop_fraction > 0 (no extra draws otherwise: old recipes give the same errors)."""
    wide = rng.random(n) < config.wide_fraction
    std = np.where(wide, config.wide_jitter_px, config.jitter_px)[:, None]
    d = rng.normal(size=(n, 2)) * std
    if config.hop_fraction > 0:
        if stem is None or len(stem) != n:
            raise ConfigError("hop_fraction", config.hop_fraction, "needs the crops' stem vectors")
        hop = rng.random(n) < config.hop_fraction
        scale = rng.uniform(-config.hop_span, config.hop_span, n)
        d = d + np.where(hop, scale, 0.0)[:, None] * stem
    r = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.where(r > config.max_offset_px, d * config.max_offset_px / np.maximum(r, 1e-9), d)
    return np.round(d).astype(np.int64)


def batch_crops(cs: CropSet, index: np.ndarray, shift: np.ndarray, config: RefineTrainConfig,
                rng: np.random.Generator | None = None
                ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor, torch.Tensor]:
    """(crops (b, 3, S, S), the wide view (b, 3, S, S) or None, targets (b, K, 2) crop px, mask (b, K)) for
    patches `index` displaced by `shift`; augmented when `rng` is given (the two views alike)."""
    s, c = config.crop_px, config.context_px
    half = cs.patches.shape[1] // 2  # the patch's centre pixel: the rounded true pick point
    x0 = half - s // 2 + shift[:, 0]
    y0 = half - s // 2 + shift[:, 1]
    crops = np.stack([cs.patches[i, y:y + s, x:x + s] for i, x, y in zip(index, x0, y0)])
    wide = None
    if c:
        wide = np.stack([cs.patches[i, y:y + c, x:x + c] for i, x, y in zip(index, x0 + (s - c) // 2,
                                                                         y0 + (s - c) // 2)])
    tgt = cs.targets[index] - np.stack([x0, y0], 1)[:, None, :]
    if rng is not None:
        flip = rng.random(len(index)) < 0.5
        crops[flip] = crops[flip, :, ::-1]
        tgt[flip, :, 0] = s - 1 - tgt[flip, :, 0]
        gain = rng.uniform(0.7, 1.3, (len(index), 1, 1, 1)) * rng.normal(1.0, 0.08, (len(index), 1, 1, 3))
        noise = rng.normal(size=crops.shape) * rng.uniform(0.0, 4.0, (len(index), 1, 1, 1))
        crops = np.clip(crops * gain + noise, 0, 255).astype(np.uint8)
        if wide is not None:  # the same flip (both views share the centre) and lighting
            wide[flip] = wide[flip, :, ::-1]
            wide = np.clip(wide * gain, 0, 255).astype(np.uint8)
    if wide is not None:
        wide = downsample(wide, c // s)
    inside = ((tgt >= -0.5) & (tgt <= s - 0.5)).all(-1)
    mask = cs.valid[index] & inside
    return (crops_tensor(crops), None if wide is None else crops_tensor(wide),
            torch.from_numpy(tgt.astype(np.float32)), torch.from_numpy(mask))


def refiner_loss(logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, sigma_px: float = HEATMAP_SIGMA_PX
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss, mean distance in crop px) over the counted keypoints: the soft-argmax's distance to the truth plus
    the cross-entropy of the heatmap against a Gaussian of `sigma_px` around the truth (which gives the soft-argmax
    a gradient from the start; the distance term alone learns slowly from a flat map)."""
    logits = logits.float()
    bs, k, h, w = logits.shape
    d = torch.linalg.vector_norm(soft_argmax(logits) - target, dim=-1)
    xs, ys = cell_centres(w), cell_centres(h)
    g = (torch.exp(-0.5 * ((xs.view(1, 1, 1, w) - target[..., 0, None, None]) ** 2
                           + (ys.view(1, 1, h, 1) - target[..., 1, None, None]) ** 2) / sigma_px ** 2))
    g = g / g.flatten(2).sum(-1).clamp(min=1e-12)[..., None, None]
    ce = -(g * logits.flatten(2).log_softmax(-1).view(bs, k, h, w)).sum((-1, -2))
    m = mask.float()
    n = m.sum().clamp(min=1)
    dist = (d * m).sum() / n
    return dist + HEATMAP_WEIGHT * (ce * m).sum() / n, dist.detach()


@torch.no_grad()
def evaluate_crops(net: RefinerNet, cs: CropSet, config: RefineTrainConfig, batch: int = 64) -> dict:
    """Median / p90 error per refined keypoint on `cs` with fixed displacements (seed 0), and of the displaced
    centre (the detector-error yardstick) to the true pick point."""
    was = net.training
    net.eval()
    rng = np.random.default_rng(0)
    shift = displacements(rng, len(cs), config, cs.stem)
    errors, masks = [], []
    for s in range(0, len(cs), batch):
        index = np.arange(s, min(s + batch, len(cs)))
        crops, wide, tgt, valid = batch_crops(cs, index, shift[index], config)
        errors.append(torch.linalg.vector_norm(net(crops, wide) - tgt, dim=-1).numpy())
        masks.append(valid.numpy())
    net.train(was)
    err, mask = np.concatenate(errors), np.concatenate(masks)
    out = {}
    for j, name in enumerate(config.keypoints):
        e = err[mask[:, j], j]
        out[f"{name}_px_median"] = float(np.median(e)) if len(e) else float("nan")
        out[f"{name}_px_p90"] = float(np.percentile(e, 90)) if len(e) else float("nan")
    centre = np.linalg.norm(shift, axis=1)
    out["start_px_median"], out["start_px_p90"] = float(np.median(centre)), float(np.percentile(centre, 90))
    return out


def train_refiner(config: RefineTrainConfig, progress: bool = True) -> dict:
    """Train, validate each epoch, write OUT/{results.csv, best.pt, last weights refiner.pt}; the last row."""
    c = config
    if c.threads:
        torch.set_num_threads(c.threads)
    from perception.train.trainer import cpu_bf16_supported

    bf16 = cpu_bf16_supported() if c.bf16 is None else bool(c.bf16)
    fmt = torch.channels_last if bf16 else torch.contiguous_format
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    roots = dataset_roots(c.data)
    t0 = time.perf_counter()
    train_set, val_set = crop_set(roots, "train", c), crop_set(roots, "val", c)
    if progress:
        print(f"refiner: {len(train_set)} training crops, {len(val_set)} val crops ({time.perf_counter() - t0:.0f} s)")
    torch.manual_seed(c.seed)
    rcfg = c.refiner_config()
    # Module.to takes memory_format at run time; its stubs omit it
    net = RefinerNet(len(rcfg.keypoints), rcfg.width, rcfg.context).to(memory_format=fmt).train()  # type: ignore[call-overload]
    opt = torch.optim.AdamW(net.parameters(), lr=c.lr0, weight_decay=1e-4)
    steps = c.epochs * math.ceil(len(train_set) / c.batch)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * i / steps)))
    meta = {"train_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(c).items()},
            "train_crops": len(train_set), "val_crops": len(val_set)}
    best, row = math.inf, {}
    rows = []
    for epoch in range(1, c.epochs + 1):
        rng = np.random.default_rng([c.seed, epoch])
        order = rng.permutation(len(train_set))
        shift = displacements(rng, len(train_set), c, train_set.stem)
        te, losses = time.perf_counter(), []
        for s in range(0, len(order), c.batch):
            index = order[s:s + c.batch]
            crops, wide, tgt, mask = batch_crops(train_set, index, shift[index], c, rng)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                logits = net.heatmaps(crops.contiguous(memory_format=fmt),
                                      None if wide is None else wide.contiguous(memory_format=fmt))
            loss, dist = refiner_loss(logits, tgt, mask)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(dist))
        row = {"epoch": epoch, "train_l1_px": float(np.mean(losses)), "lr": opt.param_groups[0]["lr"],
               "epoch_s": round(time.perf_counter() - te, 1), **evaluate_crops(net, val_set, c)}
        rows.append(row)
        with open(out / "results.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(rows)
        metric = row.get("pick_point_px_median", row[f"{c.keypoints[-1]}_px_median"])
        if metric < best:
            best = metric
            save_refiner(net, rcfg.to_dict(), out / "best.pt", {**meta, "epoch": epoch, "val": row})
        if progress:
            print(json.dumps(row))
    save_refiner(net, rcfg.to_dict(), out / "refiner.pt", {**meta, "epoch": c.epochs, "val": row})
    return {**row, "best_pick_px_median": best, "wall_s": round(time.perf_counter() - t0, 1)}
