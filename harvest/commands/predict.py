"""`teasim predict`: detect shoots and their 8 keypoints in images and write annotated copies."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from perception.checks import flag
from perception.train.options import PredictOptions


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `predict` subcommand."""
    p = sub.add_parser("predict", help="run pose weights on images and write annotated images",
                       description="Letterbox, forward, decode, NMS; writes DIR/NAME.png with boxes, skeletons and "
                                   "keypoints, and DIR/predictions.json.")
    p.add_argument("images", type=Path, nargs="+", help="image files or folders")
    p.add_argument("--weights", type=Path, default=None, help="weights file (default: the shipped ECS-Tea weights)")
    p.add_argument("--out", type=Path, default=Path("runs/predict"), help="output folder (default runs/predict)")
    p.add_argument("--overwrite", action="store_true", help="replace earlier predictions in --out")
    for name in ("imgsz", "conf", "iou", "kpt_conf", "device"):
        p.add_argument(f"--{name.replace('_', '-')}", **flag(PredictOptions, name))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Predict every image and write the annotated copies and a JSON of detections (built beside, swapped in)."""
    from harvest.output import staged_output
    from perception.data.atomic import write_bytes_atomic, write_image_atomic
    from perception.ecs_tea_detector import DEFAULT_WEIGHTS
    from perception.train.dataset import IMAGE_SUFFIXES, read_rgb
    from perception.train.predict import Predictor, draw_prediction
    from sim.errors import ConfigError

    opts = PredictOptions(imgsz=args.imgsz, conf=args.conf, iou=args.iou, kpt_conf=args.kpt_conf, device=args.device)
    paths = []
    for p in args.images:
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise ConfigError("images", str(p), f"holds no image ({', '.join(IMAGE_SUFFIXES)})")
            paths += found
        elif p.is_file():
            paths.append(p)
        else:
            raise ConfigError("images", str(p), "no such file or folder")
    names = [f"{path.stem}.png" for path in paths]
    if len(set(names)) != len(names):
        raise ConfigError("images", [str(p) for p in args.images], "two inputs share a file name stem")
    predictor = Predictor(args.weights or DEFAULT_WEIGHTS, opts.imgsz, opts.conf, opts.iou, opts.device)
    results = {}
    with staged_output(args.out, [*names, "predictions.json"], args.overwrite) as build:
        for path, name in zip(paths, names):
            rgb = read_rgb(path)
            pred = predictor(rgb)
            write_image_atomic(build / name, draw_prediction(rgb, pred, opts.kpt_conf))
            results[path.name] = [{"bbox_xyxy": b.round(2).tolist(), "score": round(float(s), 4),
                                   "keypoints": k.round(3).tolist()}
                                  for b, s, k in zip(pred.boxes, pred.scores, pred.keypoints)]
            print(f"{path}: {len(pred)} shoots")
        write_bytes_atomic(build / "predictions.json", (json.dumps(results, indent=1) + "\n").encode())
    print(f"wrote {len(paths)} images to {args.out}")
    return 0
