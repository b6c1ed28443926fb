"""Validation as Ultralytics' pose validator does it: NMS conf 0.001 IoU 0.7, IoU/OKS matching, 101-point AP.

    metrics = evaluate(model, PoseDataset(root, "test", imgsz=320))       # the 8 metrics + counts
    report = validate("assets/weights/ecs-tea.pt", root, split="test")    # + params, GFLOPs, latency
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from perception.data.atomic import write_bytes_atomic
from perception.data.errors import DatasetError
from perception.keypoints import NUM_KEYPOINTS
from perception.model import count_flops, count_params
from perception.refiner import PickRefiner
from perception.train.dataset import PoseDataset
from perception.train.metrics import METRIC_KEYS, PICK_CONF, PickStats, PoseStats
from perception.train.predict import postprocess
from perception.train.weights import load_model

VAL_CONF = 0.001
VAL_IOU = 0.7


def gt_arrays(sample) -> tuple[np.ndarray, np.ndarray]:
    """GT boxes (m, 4) and keypoints (m, 8, 3) of a Sample."""
    boxes = np.array([i.bbox_xyxy for i in sample.instances]).reshape(-1, 4)
    kpts = np.array([np.concatenate([i.keypoints, i.visibility[:, None]], 1) for i in sample.instances])
    return boxes, kpts.reshape(-1, 8, 3)


@torch.no_grad()
def evaluate(model: torch.nn.Module, dataset: PoseDataset, batch_size: int = 16, conf: float = VAL_CONF,
             iou: float = VAL_IOU, device: str | torch.device = "cpu", half: bool = False,
             refiner: PickRefiner | None = None) -> dict:
    """The 8 metrics (METRIC_KEYS) of `model` (eval mode is set) on an unaugmented dataset, in original pixels,
    and the pick keypoint's pixel error on matched shoots (PickStats: pick_px_median, pick_px_p90, ...).

    With a `refiner` (the optional second stage) the keypoints of every detection the detector reports (score >=
    PICK_CONF, 0.25) are re-placed from the full-resolution image before scoring; lower-scored rows are not."""
    was_training = model.training
    model.eval()
    stats, picks = PoseStats(), PickStats()
    try:
        for images, _, metas in dataset.val_batches(batch_size):
            x = images.to(device)
            with torch.autocast("cuda", enabled=half and x.is_cuda):
                pred = model(x)
            for rows, meta in zip(postprocess(pred.float(), [m.letterbox for m in metas], conf, iou), metas):
                if refiner is not None:
                    sel = rows[:, 4] >= PICK_CONF
                    if sel.any():
                        kp = rows[sel, 6:].reshape(-1, NUM_KEYPOINTS, 3)
                        rows[sel, 6:] = refiner.refine(meta.sample.image, kp).reshape(int(sel.sum()), -1)
                gt = gt_arrays(meta.sample)
                stats.add(rows, *gt)
                picks.add(rows, *gt)
    finally:
        model.train(was_training)
    return {**stats.compute(), **picks.compute()}


@torch.no_grad()
def latency_ms(model: torch.nn.Module, shape: tuple[int, int], runs: int = 20, warmup: int = 3) -> float:
    """Median batch-1 forward time (decode included, NMS excluded) in ms on the model's device."""
    device = next(model.parameters()).device
    x = torch.rand(1, 3, *shape, device=device)
    times = []
    for k in range(warmup + runs):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        model(x)
        if device.type == "cuda":
            torch.cuda.synchronize()
        if k >= warmup:
            times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def validate(weights: str | Path, data: str | Path, split: str = "test", imgsz: int | None = None,
             batch_size: int = 16, device: str = "cpu", out: str | Path | None = None, limit: int | None = None,
             latency_runs: int = 20, refiner: str | Path | None = None) -> dict:
    """Metrics of a weights file on a dataset split, with params (fused), GFLOPs at 640 and latency; writes out/metrics.json.
    `refiner`: a pick-refiner weights file whose second stage re-places the reported detections' stem keypoints."""
    model, trained, info = load_model(weights)
    second = PickRefiner.load(refiner) if refiner is not None else None
    imgsz = imgsz or trained
    dataset = PoseDataset(data, split, imgsz=imgsz, augment=None, limit=limit)
    if len(dataset) == 0:
        raise DatasetError(f"{data}: the {split!r} split holds no image to validate on")
    model.to(device)
    t = time.perf_counter()
    metrics = evaluate(model, dataset, batch_size, device=device, refiner=second)
    wall = time.perf_counter() - t
    lat = latency_ms(model, dataset.shape, runs=latency_runs)
    report = {
        "weights": str(weights), "refiner": None if refiner is None else str(refiner),
        "model": info["name"], "data": str(data), "split": split, "images": len(dataset),
        "imgsz": imgsz, "input_shape": list(dataset.shape), **metrics,
        "params": count_params(model), "GFLOPs@640": round(count_flops(model, 640).conv / 1e9, 3),
        f"GFLOPs@{imgsz}": round(count_flops(model, imgsz).conv / 1e9, 3),
        "latency_ms": round(lat, 2), "FPS": round(1000.0 / lat, 1), "device": device,
        "torch_threads": torch.get_num_threads(), "val_wall_s": round(wall, 2),
    }
    if out is not None:
        write_bytes_atomic(Path(out) / "metrics.json", (json.dumps(report, indent=1) + "\n").encode())
    return report


def format_metrics(report: dict) -> str:
    """A one-table text view of a validate() report."""
    head = " ".join(f"{k:>12}" for k in METRIC_KEYS)
    vals = " ".join(f"{report[k]:>12.3f}" for k in METRIC_KEYS)
    tail = (f"images {report.get('images')}  labels {report.get('labels')}  params {report.get('params'):,}  "
            f"GFLOPs@640 {report.get('GFLOPs@640')}  latency {report.get('latency_ms')} ms "
            f"({report.get('device')}, input {report.get('input_shape')})")
    if report.get("conf_f1(K)") is not None:
        tail += (f"\nscore of maximum F1 (a calibrated threshold): boxes {report['conf_f1(B)']:.3f}, "
                 f"keypoints {report['conf_f1(K)']:.3f}")
    pick = ""
    if "pick_px_median" in report:
        pick = (f"\npick keypoint error on {report['pick_n']} matched shoots ({100 * report['pick_matched']:.0f} % of the "
                f"labelled picks; score >= 0.25, box IoU >= 0.5), original pixels: median {report['pick_px_median']:.2f} "
                f"(95 % CI {report['pick_px_median_ci95'][0]:.2f}-{report['pick_px_median_ci95'][1]:.2f}), "
                f"p90 {report['pick_px_p90']:.2f}; reported (conf >= 0.5) {100 * report['pick_reported']:.0f} %")
    names = [k[len("kpt_n["):-1] for k in report if k.startswith("kpt_n[")]
    if names:
        pick += "\nper keypoint, matched shoots, original pixels:\n" + f"{'keypoint':>12} {'n':>6} {'median':>8} {'p90':>8}"
        for n in names:
            pick += (f"\n{n:>12} {report[f'kpt_n[{n}]']:>6} {report[f'kpt_px_median[{n}]']:>8.2f} "
                     f"{report[f'kpt_px_p90[{n}]']:>8.2f}")
    return f"{head}\n{vals}\n{tail}{pick}"
