"""CPU cost of the pick-point refiner (the optional second stage) beside the one-stage ECS-Tea detector it follows.

Times, on one 640x480 image, the shipped ECS-Tea forward at its training size (decode included) and the shipped
refiner on n detections (cropping included), alternating rounds so both see the same machine load; medians. No
assertions.

    .venv/bin/python bench/bench_refiner.py [--threads 1] [--rounds 5] [--iters 5] [--detections 1 4 8]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from perception.ecs_tea_detector import DEFAULT_WEIGHTS
from perception.refiner import DEFAULT_REFINER_WEIGHTS, PickRefiner
from perception.train.dataset import prepare_image, to_tensor
from perception.train.weights import load_model


def seconds(fn, iters: int) -> float:
    """Mean seconds per call over iters calls."""
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - t0) / iters


def main() -> None:
    """Parse arguments, benchmark, print one table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    ap.add_argument("--iters", type=int, default=5, help="calls per round")
    ap.add_argument("--detections", type=int, nargs="+", default=[1, 4, 8], help="detections refined per image")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, imgsz, _ = load_model(DEFAULT_WEIGHTS)
    refiner = PickRefiner.load(DEFAULT_REFINER_WEIGHTS)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    x = to_tensor([prepare_image(rgb, imgsz)[0]])
    kps = {n: np.concatenate([rng.uniform([40, 40], [600, 440], (n, 8, 2)), np.ones((n, 8, 1))], -1)
           for n in args.detections}
    jobs = {"ecs-tea": lambda: model(x), **{f"refiner x{n}": (lambda n=n: refiner.refine(rgb, kps[n]))
                                          for n in args.detections}}
    runs: dict[str, list[float]] = {name: [] for name in jobs}
    with torch.no_grad():
        for fn in jobs.values():  # warm-up
            seconds(fn, 1)
        for _ in range(args.rounds):
            for name, fn in jobs.items():
                runs[name].append(seconds(fn, args.iters))
    print(f"torch {torch.__version__}, {args.threads} thread(s); refiner crop {refiner.config.crop_px} px, "
          f"keypoints {', '.join(refiner.config.keypoints)}")
    base = 1e3 * statistics.median(runs["ecs-tea"])
    for name, r in runs.items():
        ms = 1e3 * statistics.median(r)
        print(f"{name:<14} {ms:>8.2f} ms  ({ms / base:.2f} x the detector's forward)")


if __name__ == "__main__":
    main()
