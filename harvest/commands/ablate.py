"""`teasim ablate`: train the 8 ablation models with one recipe and tabulate them beside the paper.

The paper body (its Tables 4 and 5) was not available; the abstract gives ECS-Tea's totals and its
keypoint gains over the baseline, which are the only paper numbers in the table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

# From the paper's abstract (Front. Plant Sci. 16:1697209): the only figures we have.
PAPER = {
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
    p.add_argument("--split", default="test", help="split to report (default test)")
    p.add_argument("--test-data", type=Path, default=None, help="dataset holding --split (default --data)")
    p.add_argument("--models", nargs="+", default=None, help="subset of the 8 names (default all)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/ablate"))
    p.set_defaults(func=run)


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
    """Train each model (resuming finished or interrupted runs), validate, write the table."""
    from perception.model import ABLATION_NAMES
    from perception.train.trainer import TrainConfig, train
    from perception.train.validate import validate

    names = args.models or list(ABLATION_NAMES)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in names:
        run_dir = args.out / name.replace("+", "_")
        config = TrainConfig(data=str(args.data), model=name, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
                             out=str(run_dir), device=args.device, seed=args.seed, nbs=args.nbs,
                             close_mosaic=args.close_mosaic, val_period=max(1, args.epochs), threads=args.threads,
                             warmup_epochs=args.warmup_epochs, limit=args.limit)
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
        (args.out / "ablation.json").write_text(json.dumps(results, indent=1) + "\n")
        print(f"{name}: mAP50(B) {report['mAP50(B)']:.3f} mAP50(K) {report['mAP50(K)']:.3f}", flush=True)
    limit = f", first {args.limit} train images" if args.limit else ""
    header = (f"Ablation on simulated data: {args.epochs} epochs at {args.imgsz} px{limit}, batch {args.batch}, nbs {args.nbs}, "
              f"seed {args.seed}, data {args.data}, reported on {args.test_data or args.data}:{args.split}. "
              f"Metrics in %.")
    (args.out / "ablation.md").write_text(table(results, header))
    print(table(results, header))
    return 0
