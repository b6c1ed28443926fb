"""The training loop, mirroring Ultralytics' recipe (design notes §7) on our own models and loss.

    result = train(TrainConfig(data="runs/ds", model="ecs-tea", epochs=30, imgsz=320, batch=16, out="runs/train"))

* SGD, Nesterov, lr0 0.01, momentum 0.937; weight decay 5e-4 (scaled by batch x accumulate / nbs) on conv
  and linear weights only, none on norm weights and biases (three parameter groups, biases first).
* Gradient accumulation to a nominal batch `nbs` (64 in Ultralytics); warm-up over max(3 epochs, 100)
  iterations: bias lr 0.1 -> lr, other lrs 0 -> lr, momentum 0.8 -> 0.937, accumulate 1 -> nbs / batch.
* Linear decay lf(e) = (1 - e / E)(1 - lrf) + lrf with lrf 0.01 (final lr 1 % of lr0).
* EMA of the weights, decay 0.9999 (1 - exp(-updates / 2000)); validation and checkpoints use it.
* Gradient-norm clipping at 10; AMP (float16 autocast + GradScaler) on CUDA; on a CPU with bfloat16
  support (AMX or AVX512-BF16) the forward runs under bfloat16 autocast in channels_last memory order,
  the loss in float32 (`bf16=None` picks this automatically; False is plain float32).
* The data pipeline of the reference: square `imgsz` x `imgsz` training inputs, the mosaic on a canvas
  twice that size, and the assigner's small-box rule (`small_box_px` 16); `square=False`,
  `augment={"mosaic_canvas_scale": 1.0}` and `small_box_px=0` give the earlier pipeline back.
* Mosaic off for the last `close_mosaic` epochs.
* The next batches are augmented in a background thread while the model steps (`prefetch`, 2 ahead; the
  same batches as in line, `perception.train.prefetch`).
* Seeded: the data order and augmentation of epoch e come from a generator keyed to (seed, e), so a
  resumed run repeats exactly what an uninterrupted one does.
* After every epoch: validation on the val split, a row of results.csv, results.png, last.pt and
  (when the fitness improves) best.pt. `resume=True` continues from out/last.pt.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from collections.abc import Iterator
from copy import deepcopy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from perception.checks import Checked, Flag, Maybe, Number, OneOf, Text, integer, non_negative, positive, spec
from perception.data.augment import AugmentConfig
from perception.data.errors import DatasetError
from perception.data.splits import SPLITS
from perception.errors import ConfigError, WeightsError
from perception.model import Loss, build_model
from perception.model.build import parse_name
from perception.model.loss import SMALL_BOX_PX
from perception.train.dataset import PoseDataset
from perception.train.metrics import METRIC_KEYS, fitness
from perception.train.prefetch import Prefetcher, prefetched
from perception.train.validate import evaluate
from perception.train.weights import (
    load_state,
    read_checkpoint,
    read_weights,
    save_torch,
    save_weights,
)

LOSS_NAMES = ("box", "pose", "kobj", "cls", "dfl")


@dataclass
class TrainConfig(Checked):
    """Everything a training run depends on (saved in every checkpoint)."""

    data: str | tuple[str, ...]  # a dataset folder, or several whose splits are concatenated
    model: str = spec("ecs-tea", Text(), "ecs-tea, yolo11n-pose or yolo11n-pose+B/+C/+D")
    epochs: int = spec(30, integer(1, 100_000), "epochs")
    imgsz: int = spec(320, Number(32, 4096, integer=True, multiple=32, unit="px"), "input size, longer side")
    batch: int = spec(16, integer(1, 1024), "images per batch")
    out: str = spec("runs/train", Text(), "run folder")
    device: str = spec("cpu", Text(), "cpu, cuda or cuda:N")
    seed: int = spec(0, integer(0), "seed of initialisation, data order and augmentation")
    lr0: float = spec(0.01, Number(0.0, 10.0, lo_open=True, hi_open=True), "initial learning rate")
    lrf: float = spec(0.01, Number(0.0, 1.0, lo_open=True), "final learning rate as a fraction of lr0")
    momentum: float = spec(0.937, Number(0.0, 1.0, hi_open=True), "SGD momentum (Nesterov)")
    weight_decay: float = spec(5e-4, non_negative(), "weight decay at the nominal batch")
    warmup_epochs: float = spec(3.0, non_negative(hi=1000.0), "warm-up length in epochs (>= 100 iterations)")
    warmup_momentum: float = spec(0.8, Number(0.0, 1.0, hi_open=True), "momentum at the start of the warm-up")
    warmup_bias_lr: float = spec(0.1, non_negative(hi=10.0), "bias learning rate at the start of the warm-up")
    nbs: int = spec(16, integer(1, 4096), "nominal batch for gradient accumulation (the reference's 64 gives a CPU "
                                          "budget four times fewer optimiser steps)")
    close_mosaic: int = spec(10, integer(0), "epochs at the end without mosaic")
    grad_clip: float = spec(10.0, positive(), "gradient norm clip")
    ema_decay: float = spec(0.9999, Number(0.0, 1.0, hi_open=True), "EMA decay")
    ema_tau: float = spec(2000.0, positive(), "EMA ramp, in updates")
    val_split: str = spec("val", OneOf(SPLITS), "split validated during training")
    val_period: int = spec(1, integer(1), "validate every N epochs (and at the end)")
    limit: int | None = spec(None, Maybe(integer(1)), "use only the first N images of each split (tests)")
    threads: int | None = spec(None, Maybe(integer(1, 1024)), "torch CPU threads")
    prefetch: int = spec(2, integer(0, 64), "training batches augmented ahead in a background thread (0: in line; "
                                            "the batches are the same either way)")
    stop_after: int | None = spec(None, Maybe(integer(1)), "end this call after N epochs (an interruption; tests)")
    augment: dict = field(default_factory=dict)  # AugmentConfig overrides
    square: bool = spec(True, Flag(), "imgsz x imgsz training inputs (False: the validation's rect shape)")
    small_box_px: float = spec(SMALL_BOX_PX, Number(0.0, 1e4, hi_open=True, unit="px"),
                               "assigner: GT sides under this many input px widened to it (0 = off)")
    bf16: bool | None = spec(None, Maybe(Flag()), "CPU bfloat16 autocast + channels_last; None = where supported")
    init: str | None = spec(None, Maybe(Text()), "warm start: weights file or checkpoint of the same model")

    def check(self) -> None:
        """The dataset list, the model name, the device and the augmentation overrides."""
        if not isinstance(self.data, str):
            self.data = tuple(str(d) for d in self.data)
            if not self.data:
                raise ConfigError("data", self.data, "needs at least one dataset folder")
        parse_name(self.model)
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ConfigError("device", self.device, "must be cpu or cuda")
        AugmentConfig(**self.augment)


class ModelEMA:
    """Exponential moving average of a model's state, decay ramped up as d (1 - exp(-updates / tau))."""

    def __init__(self, model: nn.Module, decay: float = 0.9999, tau: float = 2000.0, updates: int = 0) -> None:
        self.ema = deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, updates

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """One EMA step towards model's current state."""
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)


def parameter_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """[biases (no decay), conv/linear weights (decay), norm weights (no decay)]."""
    biases, weights, norms = [], [], []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if not p.requires_grad:
                continue
            if name == "bias":
                biases.append(p)
            elif isinstance(module, (nn.BatchNorm2d, nn.GroupNorm, nn.LayerNorm)) or p.ndim <= 1:
                norms.append(p)
            else:
                weights.append(p)
    return [{"params": biases, "weight_decay": 0.0}, {"params": weights, "weight_decay": weight_decay},
            {"params": norms, "weight_decay": 0.0}]


def lr_factor(epoch: float, epochs: int, lrf: float) -> float:
    """Linear decay from 1 to lrf over the run."""
    return (1 - epoch / epochs) * (1.0 - lrf) + lrf


def cpu_bf16_supported() -> bool:
    """True when this CPU runs bfloat16 natively (AMX tiles or AVX512-BF16) and a bf16 autocast conv works."""
    cpu = getattr(torch, "cpu", None)
    native = False
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        check = getattr(cpu, name, None)
        try:
            native = native or bool(check and check())
        except RuntimeError:
            continue
    if not native:
        return False
    try:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = nn.functional.conv2d(torch.ones(1, 3, 8, 8), torch.ones(4, 3, 3, 3))
        return y.dtype == torch.bfloat16 and bool(torch.isfinite(y.float()).all())
    except RuntimeError:
        return False


def forward_loss(model: nn.Module, loss_fn: Loss, images: torch.Tensor, targets: list[torch.Tensor], bf16: bool = False,
                 cuda_amp: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """The model's forward under bfloat16 autocast on the CPU (bf16) or float16 on CUDA (cuda_amp), the loss in float32."""
    if bf16:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            raw = model(images)
    else:
        with torch.autocast("cuda", enabled=cuda_amp):
            raw = model(images)
    raw = raw._replace(box=raw.box.float(), cls=raw.cls.float(), kpt=raw.kpt.float(),
                       anchors=raw.anchors.float(), strides=raw.strides.float())
    return loss_fn(raw, targets)


def seed_everything(seed: int) -> None:
    """Seed torch (CPU and CUDA) and ask for deterministic CPU kernels."""
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def _plot(csv_path: Path, png_path: Path) -> None:
    """results.png: the five train losses and the eight val metrics against epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    ep = [int(r["epoch"]) for r in rows]
    keys = [f"train/{n}" for n in LOSS_NAMES] + list(METRIC_KEYS)
    fig, axes = plt.subplots(2, 7, figsize=(21, 6))
    validated = [float(r["fitness"]) >= 0 for r in rows]  # fitness -1 marks an epoch without validation
    for ax, key in zip(axes.ravel(), keys + ["fitness"]):
        xy = [(e, float(r[key])) for e, r, v in zip(ep, rows, validated) if v or key.startswith("train/")]
        ax.plot([x for x, _ in xy], [y for _, y in xy], marker=".")
        ax.set_title(key, fontsize=9)
    for ax in axes.ravel()[len(keys) + 1:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(png_path, dpi=80)
    plt.close(fig)


def init_from(model: nn.Module, name: str, path: str | Path) -> dict:
    """Load a weights file's (or a checkpoint's EMA) state into `model` (a warm start); returns the file's meta.

    The file's model name must be `name`: a warm start across architectures is refused (ConfigError).
    """
    file_name, _, state, meta = read_weights(path)
    if file_name != name:
        raise ConfigError("init", str(path), f"holds {file_name!r} weights, not {name!r}")
    load_state(model, state, path)
    return meta


class Trainer:
    """One run: model, EMA, optimiser, data; `fit()` trains to the end (or to stop_after)."""

    def __init__(self, config: TrainConfig, resume: bool = False) -> None:
        self.out = Path(config.out)
        ckpt = None
        if resume:
            last = self.out / "last.pt"
            if not last.is_file():
                raise DatasetError(f"{last}: nothing to resume")
            ckpt = read_checkpoint(last)
            saved = {**ckpt["config"], "device": config.device, "stop_after": config.stop_after,
                     "threads": config.threads, "prefetch": config.prefetch,
                     "out": config.out}  # the run folder may have been moved
            try:
                config = TrainConfig(**saved)
            except TypeError as exc:  # a checkpoint written by another teasim version
                raise WeightsError(last, f"its saved settings do not fit this teasim: {exc}") from None
        self.config = c = config
        if c.threads:
            torch.set_num_threads(c.threads)
        seed_everything(c.seed)
        self.device = torch.device(c.device)
        self.amp = self.device.type == "cuda"
        on_cpu = self.device.type == "cpu"
        self.bf16 = on_cpu and (cpu_bf16_supported() if c.bf16 is None else bool(c.bf16))
        self.memory_format = torch.channels_last if self.bf16 else torch.contiguous_format
        self.model = build_model(c.model)
        if c.init and ckpt is None:
            init_from(self.model, c.model, c.init)
        # Module.to takes memory_format at run time; its stubs omit it
        self.model = self.model.to(self.device, memory_format=self.memory_format).train()  # type: ignore[call-overload]
        aug = AugmentConfig(**c.augment)
        self.aug, self.aug_last = aug, dataclasses.replace(aug, mosaic_probability=0.0)
        self.train_set = PoseDataset(c.data, "train", c.imgsz, augment=aug, limit=c.limit, square=c.square)
        if len(self.train_set) == 0:
            raise DatasetError(f"{c.data}: the train split is empty")
        self.val_set = PoseDataset(c.data, c.val_split, c.imgsz, augment=None, limit=c.limit)
        self.accumulate = max(round(c.nbs / c.batch), 1)
        wd = c.weight_decay * c.batch * self.accumulate / c.nbs
        self.optimizer = torch.optim.SGD(parameter_groups(self.model, wd), lr=c.lr0, momentum=c.momentum, nesterov=True)
        for g in self.optimizer.param_groups:
            g["initial_lr"] = c.lr0
        self.loss_fn = Loss(self.model, min_box_px=c.small_box_px)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.ema = ModelEMA(self.model, c.ema_decay, c.ema_tau)
        self.start_epoch, self.best_fitness = 0, -1.0
        if ckpt is not None:
            load_state(self.model, ckpt["model"], last)
            load_state(self.ema.ema, ckpt["ema"], last)
            self.ema.updates = int(ckpt["updates"])
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.start_epoch, self.best_fitness = int(ckpt["epoch"]) + 1, float(ckpt["best_fitness"])
        self.nb = math.ceil(len(self.train_set) / c.batch)
        self.nw = max(round(c.warmup_epochs * self.nb), 100) if c.warmup_epochs > 0 else -1

    # ------------------------------------------------------------------ one epoch
    def _warmup(self, ni: int, epoch: int) -> None:
        """Interpolate lr, momentum and accumulate during the warm-up iterations."""
        c = self.config
        xi = [0, self.nw]
        self.accumulate = max(1, round(float(np.interp(ni, xi, [1, c.nbs / c.batch]))))
        for j, g in enumerate(self.optimizer.param_groups):
            g["lr"] = float(np.interp(ni, xi, [c.warmup_bias_lr if j == 0 else 0.0,
                                                g["initial_lr"] * lr_factor(epoch, c.epochs, c.lrf)]))
            g["momentum"] = float(np.interp(ni, xi, [c.warmup_momentum, c.momentum]))

    def train_epoch(self, epoch: int, progress: bool = True) -> np.ndarray:
        """One pass over the train split; returns the mean of the five loss items."""
        c = self.config
        rng = np.random.default_rng(np.random.SeedSequence([c.seed, epoch]))
        torch.manual_seed(c.seed * 100003 + epoch)
        aug = self.aug_last if epoch >= c.epochs - c.close_mosaic else self.aug
        source = prefetched(self.train_set.batches(c.batch, rng, shuffle=True, augment=aug), c.prefetch)
        try:
            return self._train_batches(source, epoch, progress)
        finally:
            if isinstance(source, Prefetcher):
                source.close()

    def _train_batches(self, batches: Iterator, epoch: int, progress: bool) -> np.ndarray:
        """The optimiser steps of one epoch over `batches`; returns the mean of the five loss items."""
        c = self.config
        bar = None
        if progress:
            from tqdm import tqdm

            batches = bar = tqdm(batches, total=self.nb, desc=f"epoch {epoch + 1}/{c.epochs}", unit="batch", leave=False)
        self.model.train()
        mean = np.zeros(len(LOSS_NAMES))
        last_step = -1
        for i, (images, targets, _) in enumerate(batches):
            ni = i + self.nb * epoch
            if ni <= self.nw:
                self._warmup(ni, epoch)
            images = images.to(self.device, non_blocking=True).contiguous(memory_format=self.memory_format)
            targets = [t.to(self.device) for t in targets]
            loss, items = forward_loss(self.model, self.loss_fn, images, targets, self.bf16, self.amp)
            self.scaler.scale(loss).backward()
            if ni - last_step >= self.accumulate or i == self.nb - 1:
                self.optimizer_step()
                last_step = ni
            mean = (mean * i + items.cpu().numpy()) / (i + 1)
            if bar is not None:
                bar.set_postfix({n: f"{v:.3f}" for n, v in zip(LOSS_NAMES, mean)})
        return mean

    def optimizer_step(self) -> None:
        """Unscale, clip, step, zero, EMA."""
        self.scaler.unscale_(self.optimizer)
        nn.utils.clip_grad_norm_(self.model.parameters(), max_norm=self.config.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        self.ema.update(self.model)

    # ------------------------------------------------------------------ bookkeeping
    def _checkpoint(self, epoch: int, fit: float) -> None:
        c = self.config
        state = {"config": dataclasses.asdict(c), "name": c.model, "imgsz": c.imgsz, "epoch": epoch,
                 "model": self.model.state_dict(), "ema": self.ema.ema.state_dict(), "updates": self.ema.updates,
                 "optimizer": self.optimizer.state_dict(), "best_fitness": max(fit, self.best_fitness)}
        save_torch(state, self.out / "last.pt")
        if fit > self.best_fitness:
            self.best_fitness = fit
            save_weights(self.ema.ema, c.model, c.imgsz, self.out / "best.pt",
                         {"epoch": epoch, "fitness": fit, "seed": c.seed, "data": c.data})

    def _log(self, row: dict) -> None:
        path = self.out / "results.csv"
        new = not path.exists() or row["epoch"] == 1
        with open(path, "w" if new else "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        _plot(path, self.out / "results.png")

    def fit(self, progress: bool = True) -> dict:
        """Train from start_epoch to the end; returns the last row of results and the run's paths."""
        c = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(dataclasses.asdict(c), indent=1) + "\n")
        row: dict = {}
        end = c.epochs if c.stop_after is None else min(c.epochs, self.start_epoch + c.stop_after)
        for epoch in range(self.start_epoch, end):
            t0 = time.perf_counter()
            losses = self.train_epoch(epoch, progress)
            train_s = time.perf_counter() - t0
            for g in self.optimizer.param_groups:  # the scheduler step at the end of the epoch
                g["lr"] = g["initial_lr"] * lr_factor(epoch + 1, c.epochs, c.lrf)
            final = epoch == c.epochs - 1
            if (epoch + 1) % c.val_period == 0 or final:
                metrics = evaluate(self.ema.ema, self.val_set, batch_size=2 * c.batch, device=self.device, half=self.amp)
            else:
                metrics = {k: float("nan") for k in METRIC_KEYS}
            fit = fitness(metrics) if not math.isnan(metrics["mAP50(B)"]) else -1.0
            row = {"epoch": epoch + 1, "train_s": round(train_s, 2), "epoch_s": round(time.perf_counter() - t0, 2),
                   "lr": round(self.optimizer.param_groups[1]["lr"], 6),
                   **{f"train/{n}": round(float(v), 5) for n, v in zip(LOSS_NAMES, losses)},
                   **{k: round(float(metrics[k]), 5) for k in METRIC_KEYS}, "fitness": round(fit, 5)}
            self._checkpoint(epoch, fit)
            self._log(row)
            if progress:
                print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
        if end == c.epochs and (self.out / "best.pt").exists() is False:
            save_weights(self.ema.ema, c.model, c.imgsz, self.out / "best.pt", {"epoch": end - 1})
        return {"last": row, "best_fitness": self.best_fitness, "out": str(self.out)}


def train(config: TrainConfig, resume: bool = False, progress: bool = True) -> dict:
    """Build a Trainer (resuming from config.out/last.pt when asked) and fit it."""
    return Trainer(config, resume=resume).fit(progress=progress)
