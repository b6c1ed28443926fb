"""`teasim val`: P, R, mAP@0.5 and mAP@0.5:0.95 for boxes and keypoints, params, GFLOPs, latency."""

from __future__ import annotations

import argparse
from pathlib import Path

from perception.checks import flag
from perception.train.options import ValOptions


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `val` subcommand."""
    p = sub.add_parser("val", help="validate pose weights on a dataset split (YOLO-pose metrics)",
                       description="NMS conf 0.001 IoU 0.7, IoU / OKS (sigma 1/8, area x 0.53) matching, 101-point "
                                   "AP, P and R at max F1; writes RUN/metrics.json.")
    p.add_argument("--weights", type=Path, required=True, help="weights file (teasim train's best.pt or shipped)")
    p.add_argument("--refiner", type=Path, default=None,
                   help="pick-refiner weights (teasim refiner): the optional second stage re-places the reported "
                        "detections' pick point and stem nodes from a full-resolution crop before scoring")
    p.add_argument("--data", type=Path, required=True, help="dataset folder")
    p.add_argument("--split", **flag(ValOptions, "split"))
    p.add_argument("--imgsz", **flag(ValOptions, "imgsz"))
    p.add_argument("--batch", **flag(ValOptions, "batch"))
    p.add_argument("--device", **flag(ValOptions, "device"))
    p.add_argument("--out", type=Path, default=Path("runs/val"), help="folder for metrics.json (default runs/val)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier metrics.json in --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate and print the table."""
    from harvest.output import check_out
    from perception.train.validate import format_metrics, validate

    opts = ValOptions(split=args.split, imgsz=args.imgsz, batch=args.batch, device=args.device)
    check_out(args.out, ["metrics.json"], args.overwrite)
    report = validate(args.weights, args.data, opts.split, opts.imgsz, opts.batch, opts.device, args.out,
                      refiner=args.refiner)
    print(format_metrics(report))
    print(f"wrote {args.out / 'metrics.json'}")
    return 0
