"""`teasim ablate`: train the 8 ablation models with one recipe and tabulate them beside the paper.

The paper body (its Tables 4 and 5) was not available; the abstract gives ECS-Tea's totals and its
keypoint gains over the baseline, which are the only paper numbers in the table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from perception.checks import flag
from perception.model.loss import SMALL_BOX_PX
from perception.train.trainer import TrainConfig

# From the paper's abstract (Front. Plant Sci. 16:1697209): the only figures we have.
PAPER: dict[str, dict[str, object]] = {
    "yolo11n-pose": {"params": 2_696_611, "GFLOPs": 6.7},
    "ecs-tea": {"params": 1_372_343, "GFLOPs": 4.5, "size_MB": 3.3, "FPS": 370.4,
                "note": "98.7 % detection, 95.3 % keypoint accuracy; vs A: mAP@0.5(K) +4.9, R(K) +3.8, P(K) +3.4"},
}
COLUMNS = ("P(B)", "R(B)", "mAP50(B)", "P(K)", "R(K)", "mAP50(K)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `ablate` subcommand."""
    p = sub.add_parser("ablate", help="train and validate the 8 ablation models (the paper's Tables 4-5)",
                       description="Trains yolo11n-pose with every combination of +B (EfficientNetV2), +C (CSFF) and "
                                   "+D (SCSA) with one recipe, validates each on --split and writes OUT/ablation.md.")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--nbs", type=int, default=16)
    p.add_argument("--close-mosaic", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup-epochs", type=float, default=3.0)
    p.add_argument("--limit", type=int, default=None, help="use only the first N images of the train and val splits")
    p.add_argument("--no-field-aug", action="store_true",
                   help="the paper's field augmentations off for every model (as `teasim train --no-field-aug`)")
    p.add_argument("--small-box-px", **flag(TrainConfig, "small_box_px"))
    p.add_argument("--split", default="test", help="split to report (default test)")
    p.add_argument("--test-data", type=Path, default=None, help="dataset holding --split (default --data)")
    p.add_argument("--models", nargs="+", default=None, help="subset of the 8 names (default all)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/ablate"), help="output folder (default runs/ablate)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted ablation in --out (same settings): finished models are kept, "
                        "interrupted ones resume from their last.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier ablation in --out (the new one is built beside it and swapped in)")
    p.set_defaults(func=run)


SETTINGS = ("data", "epochs", "imgsz", "batch", "nbs", "close_mosaic", "seed", "warmup_epochs", "limit", "split",
            "test_data", "models", "no_field_aug", "small_box_px")
# settings added later: what an ablation started before them ran with
LATER_DEFAULTS = {"no_field_aug": False, "small_box_px": SMALL_BOX_PX}
OUTPUTS = ("ablation.json", "ablation.md", "settings.json")


def _row(name: str, r: dict) -> str:
    size = f"{r['size_MB']:.2f}"
    ours = " | ".join(f"{100 * r[k]:.1f}" for k in COLUMNS)
    paper = PAPER.get(name, {})
    ref = ", ".join(f"{k} {v:,}" if isinstance(v, int) else f"{k} {v}" for k, v in paper.items()) or "—"
    return (f"| {name} | {ours} | {r['FPS']:.1f} | {size} | {r['params']:,} | {r['GFLOPs@640']:.2f} | "
            f"{r['train_s'] / 60:.1f} | {ref} |")


def table(results: dict, header: str) -> str:
    """The markdown table of every trained model."""
    lines = [header, "",
             "| model | P(B) | R(B) | mAP@0.5(B) | P(K) | R(K) | mAP@0.5(K) | FPS (CPU, bs 1) | size MB | params (fused) "
             "| GFLOPs@640 | train min | paper (abstract) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [_row(n, r) for n, r in results.items()]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    """Check the output policy, then train, validate and tabulate (in --out, or beside it for --overwrite)."""
    from harvest.output import check_out, staged_output
    from perception.data.atomic import write_bytes_atomic
    from perception.model import ABLATION_NAMES
    from sim.errors import ConfigError

    names = args.models or list(ABLATION_NAMES)
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k in SETTINGS}
    settings["models"] = names
    if args.resume and args.overwrite:
        raise ConfigError("--overwrite", True, "cannot be combined with --resume")
    runs = [name.replace("+", "_") for name in names]
    if args.resume:
        saved = args.out / "settings.json"
        if not saved.is_file():
            raise ConfigError("--resume", str(args.out), "holds no earlier ablation (settings.json) to continue")
        earlier = json.loads(saved.read_text())
        changed = sorted(k for k in settings if earlier.get(k, LATER_DEFAULTS.get(k)) != settings[k])
        if changed:
            raise ConfigError("--resume", str(args.out), f"was started with other settings ({', '.join(changed)}); "
                                                         "use the same flags, or a new --out")
        return _ablate(args, names, args.out)
    check_out(args.out, [*OUTPUTS, *runs], args.overwrite)
    if not any((args.out / name).exists() for name in (*OUTPUTS, *runs)):  # a new ablation: in place, resumable
        write_bytes_atomic(args.out / "settings.json", (json.dumps(settings, indent=1) + "\n").encode())
        return _ablate(args, names, args.out)
    with staged_output(args.out, [*OUTPUTS, *runs], overwrite=True) as build:  # replacing one: beside, swapped in
        write_bytes_atomic(build / "settings.json", (json.dumps(settings, indent=1) + "\n").encode())
        return _ablate(args, names, build)


def _ablate(args: argparse.Namespace, names: list[str], out: Path) -> int:
    """Train each model (resuming finished or interrupted runs in `out`), validate, write the table."""
    from perception.data.atomic import write_bytes_atomic
    from perception.data.augment import field_set_off
    from perception.train.trainer import train
    from perception.train.validate import validate

    results = {}
    for name in names:
        run_dir = out / name.replace("+", "_")
        config = TrainConfig(data=str(args.data), model=name, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
                             out=str(run_dir), device=args.device, seed=args.seed, nbs=args.nbs,
                             close_mosaic=args.close_mosaic, val_period=max(1, args.epochs), threads=args.threads,
                             warmup_epochs=args.warmup_epochs, limit=args.limit, small_box_px=args.small_box_px,
                             augment=field_set_off() if args.no_field_aug else {})
        t = time.perf_counter()
        done = (run_dir / "best.pt").exists() and (run_dir / "results.csv").exists() and \
            len((run_dir / "results.csv").read_text().splitlines()) > args.epochs
        if not done:
            train(config, resume=(run_dir / "last.pt").exists())
        train_s = time.perf_counter() - t
        report = validate(run_dir / "best.pt", args.test_data or args.data, args.split, args.imgsz,
                          device=args.device, out=run_dir)
        report["size_MB"] = (run_dir / "best.pt").stat().st_size / 1e6
        report["train_s"] = train_s
        results[name] = report
        write_bytes_atomic(out / "ablation.json", (json.dumps(results, indent=1) + "\n").encode())
        print(f"{name}: mAP50(B) {report['mAP50(B)']:.3f} mAP50(K) {report['mAP50(K)']:.3f}", flush=True)
    limit = f", first {args.limit} train images" if args.limit else ""
    recipe = ("the paper's field set off, " if args.no_field_aug else "") + f"small-box rule {args.small_box_px:g} px"
    header = (f"Ablation on simulated data: {args.epochs} epochs at {args.imgsz} px{limit}, batch {args.batch}, nbs {args.nbs}, "
              f"{recipe}, seed {args.seed}, data {args.data}, reported on {args.test_data or args.data}:{args.split}. "
              f"Metrics in %.")
    write_bytes_atomic(out / "ablation.md", table(results, header).encode())
    print(table(results, header))
    return 0
