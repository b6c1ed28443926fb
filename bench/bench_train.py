"""Training images per second in float32 vs CPU bfloat16 autocast + channels_last, and the mAP of both after one short run.

Part 1 times full training steps (forward, float32 loss, backward, SGD step) on the same augmented
batches, alternating fp32 and bf16 rounds so that both see the same machine load; the data pipeline
(augmentation of cached images) is timed separately, then training steps fed in line against fed by the
background prefetch thread (`teasim train --prefetch`). A table then counts, for the earlier data
pipeline and the reference's, the labelled shoots per augmented training image and the share of them
that have no candidate anchor (the assigner never learns those). Part 2 (--epochs > 0) trains the same recipe twice
from the same seed, once per precision, and validates both on the same split. Without --data a small
dataset is rendered to a temporary folder first. No assertions.

    .venv/bin/python bench/bench_train.py [--data runs/ds --test-data runs/ds_test --split test]
                                          [--model ecs-tea] [--imgsz 320] [--batch 16] [--steps 4] [--rounds 3]
                                          [--epochs 3 --limit 128] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import sim  # noqa: F401


def render_small(out: Path, images: int, seed: int, split: tuple[float, float, float]) -> Path:
    from harvest.dataset_render import RenderConfig, render_dataset
    from perception.data.splits import SplitConfig

    render_dataset(RenderConfig(images=images, seed=seed, images_per_tree=max(images // 4, 1)), out,
                   splits=SplitConfig(*split))
    return out


def step_rates(args: argparse.Namespace, data: Path) -> None:
    """Images per second of training steps in each precision, and of the data pipeline."""
    from perception.data.augment import AugmentConfig
    from perception.model import Loss, build_model
    from perception.train.dataset import PoseDataset
    from perception.train.trainer import forward_loss, parameter_groups

    ds = PoseDataset(data, "train", args.imgsz, augment=AugmentConfig(), limit=args.batch * args.steps, square=True)
    t = time.perf_counter()
    batches = list(ds.batches(args.batch, np.random.default_rng(0)))[: args.steps]
    data_s = time.perf_counter() - t
    n_images = sum(len(b[1]) for b in batches)
    runs = {}
    for bf16 in (False, True):
        torch.manual_seed(0)
        fmt = torch.channels_last if bf16 else torch.contiguous_format
        model = build_model(args.model).to(memory_format=fmt).train()
        opt = torch.optim.SGD(parameter_groups(model, 5e-4), lr=0.01, momentum=0.937, nesterov=True)
        runs[bf16] = (model, opt, Loss(model), fmt)

    def one_round(bf16: bool) -> float:
        model, opt, loss_fn, fmt = runs[bf16]
        t0 = time.perf_counter()
        for images, targets, _ in batches:
            loss, _ = forward_loss(model, loss_fn, images.contiguous(memory_format=fmt), targets, bf16=bf16)
            loss.backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
        return time.perf_counter() - t0

    one_round(False), one_round(True)  # warm-up
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.rounds):
        for bf16 in (False, True):
            times[bf16].append(one_round(bf16))
    print(f"{args.model}, batch {args.batch}, {args.imgsz}x{args.imgsz} squares, {torch.get_num_threads()} thread(s), "
          f"{args.steps} steps x {args.rounds} alternating rounds")
    print(f"{'precision':<22} {'s/step':>8} {'img/s':>8}")
    rate = {}
    for bf16, label in ((False, "float32"), (True, "bf16 + channels_last")):
        s = statistics.median(times[bf16]) / len(batches)
        rate[bf16] = n_images / statistics.median(times[bf16])
        print(f"{label:<22} {s:>8.3f} {rate[bf16]:>8.1f}")
    print(f"  bf16 / fp32 step time = {rate[False] / rate[True]:.3f} (speed-up {rate[True] / rate[False]:.2f}x)")
    print(f"data pipeline (mosaic, affine, flip, HSV, field set, letterbox): {n_images / data_s:.1f} img/s")


def prefetch_rates(args: argparse.Namespace, data: Path) -> None:
    """Images per second of training steps fed in line against fed by the background prefetch thread (the same
    augmented batches either way), alternating rounds, float32."""
    from perception.data.augment import AugmentConfig
    from perception.model import Loss, build_model
    from perception.train.dataset import PoseDataset
    from perception.train.prefetch import prefetched
    from perception.train.trainer import forward_loss, parameter_groups

    ds = PoseDataset(data, "train", args.imgsz, augment=AugmentConfig(), limit=args.batch * args.steps, square=True)
    torch.manual_seed(0)
    model = build_model(args.model).train()
    opt = torch.optim.SGD(parameter_groups(model, 5e-4), lr=0.01, momentum=0.937, nesterov=True)
    loss_fn = Loss(model)

    def one_round(depth: int, k: int) -> tuple[float, int]:
        t0 = time.perf_counter()
        n = 0
        for images, targets, _ in prefetched(ds.batches(args.batch, np.random.default_rng(k)), depth):
            loss, _ = forward_loss(model, loss_fn, images, targets)
            loss.backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
            n += len(targets)
        return time.perf_counter() - t0, n

    one_round(0, 0)  # warm-up
    times: dict[int, list[float]] = {0: [], 2: []}
    n_images = 0
    for k in range(args.rounds):
        for depth in (0, 2):
            dt, n_images = one_round(depth, k + 1)
            times[depth].append(dt)
    rate = {d: n_images / statistics.median(t) for d, t in times.items()}
    print(f"\ntraining steps with augmentation, float32, {torch.get_num_threads()} torch thread(s), {n_images} images "
          f"x {args.rounds} alternating rounds")
    print(f"{'batches':<34} {'img/s':>8}")
    print(f"{'augmented in line (prefetch 0)':<34} {rate[0]:>8.2f}")
    print(f"{'augmented ahead in a thread (2)':<34} {rate[2]:>8.2f}")
    print(f"  prefetch speed-up {rate[2] / rate[0]:.2f}x")


def pipeline_stats(args: argparse.Namespace, data: Path) -> None:
    """Shoots per training image and the share of them without a candidate anchor, earlier pipeline vs the reference's."""
    from perception.data.augment import AugmentConfig
    from perception.model.assigner import anchors_in_boxes, enlarge_small_boxes
    from perception.train.dataset import PoseDataset

    variants = (("earlier: rect, 1x canvas, no rule", False, 1.0, 0.0),
                ("rect, 2x canvas, no rule", False, 2.0, 0.0),
                ("square, 1x canvas, no rule", True, 1.0, 0.0),
                ("now: square, 2x canvas, 16 px rule", True, 2.0, 16.0))
    print(f"\ndata pipeline on {args.pipeline_images} augmented training images (mosaic on, seed 0)")
    print(f"{'pipeline':<36} {'input':>9} {'shoots/img':>10} {'no candidate':>12} {'sides<16px':>10} {'img/s':>7}")
    for label, square, canvas, rule in variants:
        ds = PoseDataset(data, "train", args.imgsz, augment=AugmentConfig(mosaic_canvas_scale=canvas), square=square)
        h, w = ds.shape
        pts = []
        for stride in (8, 16, 32):
            gy, gx = torch.meshgrid(torch.arange(h // stride) * stride + stride / 2,
                                    torch.arange(w // stride) * stride + stride / 2, indexing="ij")
            pts.append(torch.stack((gx, gy), -1).view(-1, 2).float())
        points = torch.cat(pts)
        rng = np.random.default_rng(0)
        shoots = orphans = small = 0
        t = time.perf_counter()
        for k in range(args.pipeline_images):
            _, targets, _ = ds.item(k % len(ds), rng, ds.augment)
            boxes = targets[:, 1:5]
            shoots += len(boxes)
            small += int(((boxes[:, 2:] - boxes[:, :2]).min(1).values < 16).sum())
            if len(boxes):
                inside = anchors_in_boxes(points, enlarge_small_boxes(boxes[None], rule))[0]
                orphans += int((~inside.any(-1)).sum())
        rate = args.pipeline_images / (time.perf_counter() - t)
        n = args.pipeline_images
        print(f"{label:<36} {w:>4}x{h:<4} {shoots / n:>10.2f} {100 * orphans / max(shoots, 1):>11.2f}% "
              f"{100 * small / max(shoots, 1):>9.1f}% {rate:>7.1f}")


def short_runs(args: argparse.Namespace, data: Path, test_data: Path) -> None:
    """Train the same short recipe in each precision and validate both."""
    from perception.train.trainer import TrainConfig, train
    from perception.train.validate import validate

    print(f"\nshort run: {args.epochs} epochs, {args.limit or 'all'} train images, seed 0, scored on "
          f"{test_data}:{args.split}")
    print(f"{'precision':<22} {'train s':>8} {'mAP50(B)':>9} {'mAP50(K)':>9} {'mAP50-95(K)':>12}")
    with tempfile.TemporaryDirectory() as tmp:
        for bf16, label in ((False, "float32"), (True, "bf16 + channels_last")):
            out = Path(tmp) / label.split()[0]
            config = TrainConfig(data=str(data), model=args.model, epochs=args.epochs, imgsz=args.imgsz,
                                 batch=args.batch, out=str(out), warmup_epochs=1, close_mosaic=1,
                                 val_period=args.epochs, limit=args.limit, threads=args.threads, bf16=bf16)
            t = time.perf_counter()
            train(config, progress=False)
            train_s = time.perf_counter() - t
            r = validate(out / "best.pt", test_data, args.split, latency_runs=1)
            print(f"{label:<22} {train_s:>8.0f} {r['mAP50(B)']:>9.3f} {r['mAP50(K)']:>9.3f} {r['mAP50-95(K)']:>12.3f}",
                  flush=True)


def main() -> None:
    """Parse arguments, benchmark, print the tables."""
    from perception.train.trainer import cpu_bf16_supported

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="dataset with a train split (default: render 64 images)")
    ap.add_argument("--test-data", type=Path, default=None, help="dataset holding --split (default --data)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--model", default="ecs-tea")
    ap.add_argument("--imgsz", type=int, default=320)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=3, help="training steps per timing round")
    ap.add_argument("--rounds", type=int, default=3, help="alternating timing rounds")
    ap.add_argument("--epochs", type=int, default=2, help="epochs of the short runs (0: skip them)")
    ap.add_argument("--limit", type=int, default=None, help="train images of the short runs (default all)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--pipeline-images", type=int, default=200,
                    help="augmented images for the data-pipeline table (0: skip it)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}; CPU bfloat16 (AMX / AVX512-BF16): {cpu_bf16_supported()}")
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or render_small(Path(tmp) / "ds", 64, 0, (0.75, 0.25, 0.0))
        step_rates(args, data)
        prefetch_rates(args, data)
        if args.pipeline_images > 0:
            pipeline_stats(args, data)
        if args.epochs > 0:
            short_runs(args, data, args.test_data or data)


if __name__ == "__main__":
    main()
