"""`teasim train`: train a pose model on a dataset folder (docs/training.md)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from perception.checks import flag
from perception.train.trainer import TrainConfig


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `train` subcommand."""
    p = sub.add_parser("train", help="train yolo11n-pose / ecs-tea (or an ablation) on a dataset folder",
                       description="SGD-Nesterov training with warm-up, linear decay, EMA, AMP on CUDA, mosaic off for "
                                   "the last epochs; a checkpoint every epoch (RUN/last.pt, RUN/best.pt), "
                                   "RUN/results.csv and RUN/results.png.")
    p.add_argument("--data", type=Path, action="append",
                   help="dataset folder (YOLO-pose or COCO layout); repeat to train on several (their train and val "
                        "splits are concatenated)")
    p.add_argument("--model", default="ecs-tea", help="ecs-tea, yolo11n-pose or yolo11n-pose+B/+C/+D (default ecs-tea)")
    for name in ("epochs", "imgsz", "batch"):
        p.add_argument(f"--{name}", **flag(TrainConfig, name))
    p.add_argument("--out", type=Path, default=Path("runs/train"), help="run folder (default runs/train)")
    p.add_argument("--resume", action="store_true", help="continue from RUN/last.pt with its saved settings")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier run in --out: the new run is built beside it and swapped in when it "
                        "finishes (an interrupted overwrite leaves the earlier run as it was)")
    p.add_argument("--init", type=Path, default=None,
                   help="warm start from a weights file or checkpoint of the same --model (fresh optimiser, warm-up "
                        "and schedule)")
    p.add_argument("--lr0", **flag(TrainConfig, "lr0"))
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    for name in ("seed", "nbs", "warmup_epochs", "limit", "close_mosaic", "val_period", "threads", "prefetch"):
        p.add_argument(f"--{name.replace('_', '-')}", **flag(TrainConfig, name))
    p.add_argument("--export", type=Path, default=None, help="also write best.pt here as shipped weights")
    p.add_argument("--rect", action="store_true",
                   help="train on the rect validation shape (320x256 at 320) instead of imgsz x imgsz squares")
    p.add_argument("--mosaic-canvas", type=float, default=2.0,
                   help="mosaic canvas in output sizes: 2 (default) lays four whole images on a canvas twice the "
                        "input and crops; 1 is the earlier one-image canvas")
    p.add_argument("--augment", action="append", default=[], metavar="NAME=VALUE",
                   help="override one augmentation setting (a field of perception.data.augment.AugmentConfig, "
                        "docs/training.md), e.g. fog_probability=0 or affine_scale_fraction=0.3; repeat for several")
    p.add_argument("--no-field-aug", action="store_true",
                   help="turn the paper's field augmentations off (rotation, occlusion, brightness, fog, rain, blur, "
                        "noise: 0.1 each by default), leaving the reference trainer's pipeline")
    p.add_argument("--small-box-px", **flag(TrainConfig, "small_box_px"))
    p.add_argument("--bf16", choices=("auto", "on", "off"), default="auto",
                   help="CPU bfloat16 autocast + channels_last (auto: where the CPU has AMX / AVX512-BF16)")
    p.set_defaults(func=run)


BF16 = {"auto": None, "on": True, "off": False}


def run(args: argparse.Namespace) -> int:
    """Train (or resume), then print where the results are."""
    import dataclasses

    from harvest.output import check_out, staged_output
    from perception.data.atomic import write_bytes_atomic
    from perception.train.trainer import TrainConfig, train
    from sim.errors import ConfigError

    if args.resume:
        config = TrainConfig(data="", out=str(args.out), device=args.device, threads=args.threads,
                             prefetch=args.prefetch)
    else:
        if args.data is None:
            raise ConfigError("--data", None, "is required unless --resume")
        data = str(args.data[0]) if len(args.data) == 1 else tuple(str(d) for d in args.data)
        config = TrainConfig(data=data, model=args.model, epochs=args.epochs, imgsz=args.imgsz,
                             init=str(args.init) if args.init else None, lr0=args.lr0, batch=args.batch,
                             out=str(args.out), device=args.device, seed=args.seed, nbs=args.nbs,
                             close_mosaic=args.close_mosaic, val_period=args.val_period, threads=args.threads,
                             prefetch=args.prefetch,
                             warmup_epochs=args.warmup_epochs, limit=args.limit, square=not args.rect,
                             small_box_px=args.small_box_px, bf16=BF16[args.bf16],
                             augment=augment_overrides(args))
    if args.export is not None and args.export.is_dir():
        raise ConfigError("--export", str(args.export), "is a folder; name the weights file to write")
    if args.resume and args.overwrite:
        raise ConfigError("--overwrite", True, "cannot be combined with --resume (which continues the run in --out)")
    t = time.perf_counter()
    if args.resume:
        result = train(config, resume=True)
    else:
        check_out(args.out, RUN_FILES, args.overwrite)
        if any((args.out / name).exists() for name in RUN_FILES):  # --overwrite: build beside, swap in at the end
            with staged_output(args.out, RUN_FILES, overwrite=True) as build:
                result = train(dataclasses.replace(config, out=str(build)))
                saved = json.loads((build / "config.json").read_text())
                write_bytes_atomic(build / "config.json", (json.dumps({**saved, "out": str(args.out)}, indent=1)
                                                           + "\n").encode())
        else:
            result = train(config)
    print(json.dumps(result["last"]))
    print(f"trained in {time.perf_counter() - t:.0f} s; best fitness {result['best_fitness']:.4f}; "
          f"weights {args.out / 'best.pt'}")
    if args.export:
        write_bytes_atomic(args.export, (args.out / "best.pt").read_bytes())
        print(f"exported {args.export}")
    return 0


def augment_overrides(args: argparse.Namespace) -> dict:
    """The AugmentConfig overrides of --mosaic-canvas, --no-field-aug and --augment (applied in that order)."""
    from perception.data.augment import field_set_off, parse_overrides

    out: dict = {"mosaic_canvas_scale": args.mosaic_canvas} if args.mosaic_canvas != 2.0 else {}
    if args.no_field_aug:
        out.update(field_set_off())
    out.update(parse_overrides(args.augment))
    return out


RUN_FILES = ("last.pt", "best.pt", "results.csv", "results.png", "config.json")
