"""`teasim refiner`: train the pick-point refiner, the optional second stage on full-resolution crops (docs/training.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from perception.checks import flag
from perception.train.refine import RefineTrainConfig

RUN_FILES = ("best.pt", "refiner.pt", "results.csv")
FLAGS = ("epochs", "batch", "lr0", "crop_px", "width", "jitter_px", "wide_jitter_px", "wide_fraction",
         "hop_fraction", "hop_span", "max_offset_px", "context_px", "min_side_px", "seed", "threads", "limit")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `refiner` subcommand."""
    p = sub.add_parser("refiner", help="train the pick-point refiner (second stage on full-resolution crops)",
                       description="Crops around the true pick points of rendered datasets, displaced by a simulated "
                                   "detector error, train a small heatmap network (soft-argmax) to re-place the pick "
                                   "point and its stem neighbours; RUN/best.pt (lowest val median pick error), "
                                   "RUN/refiner.pt (last epoch), RUN/results.csv. Use it with teasim val --refiner.")
    p.add_argument("--data", type=Path, action="append", required=True,
                   help="dataset folder (its train and val splits); repeat to use several")
    p.add_argument("--out", type=Path, default=Path("runs/refiner"), help="run folder (default runs/refiner)")
    p.add_argument("--keypoints", **flag(RefineTrainConfig, "keypoints"))
    for name in FLAGS:
        p.add_argument(f"--{name.replace('_', '-')}", **flag(RefineTrainConfig, name))
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train and print the last epoch's validation row."""
    from harvest.output import check_out
    from perception.train.refine import train_refiner

    config = RefineTrainConfig(data=tuple(str(d) for d in args.data), out=str(args.out),
                               keypoints=tuple(args.keypoints), **{n: getattr(args, n) for n in FLAGS})
    check_out(args.out, list(RUN_FILES), args.overwrite)
    result = train_refiner(config)
    print(json.dumps(result))
    print(f"weights {args.out / 'best.pt'}")
    return 0
