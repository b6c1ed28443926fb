"""`teasim dataset`: render a labelled keypoint dataset, import Labelme, or preview augmentations.

    teasim dataset --images 1000 --seed 0 --out runs/ds [--imgsz 640x480] [--split 0.7 0.1 0.2]
                   [--distance-m 0.3 1.2] [--camera-height-m 1.5 2.5]
    teasim dataset import-labelme SRC --out DIR
    teasim dataset preview DIR [--split train] [--n 16] [--out grid.png]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

from harvest.dataset_render import RenderConfig
from perception.checks import flag
from sim.errors import ConfigError

IMGSZ = re.compile(r"^(\d+)x(\d+)$")
RESOLUTIONS = {(640, 480): "640x480", (848, 480): "848x480"}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `dataset` subcommand and its `import-labelme` and `preview` actions."""
    p = sub.add_parser("dataset", help="render a labelled tea-shoot keypoint dataset (COCO + YOLO-pose)",
                       description="Render domain-randomised views of freshly generated trees, labelled with boxes "
                                   "and 8 keypoints from the simulator (docs/dataset-format.md). Actions: "
                                   "import-labelme, preview.")
    p.add_argument("--images", **flag(RenderConfig, "images", "images to render (needed to render)", default=None,
                                      show_default=False))
    p.add_argument("--seed", **flag(RenderConfig, "seed", help="dataset seed: same seed, same files"))
    p.add_argument("--out", type=Path, default=None, help="output folder")
    p.add_argument("--imgsz", default="640x480",
                   help="WxH of the stored images (default 640x480); rendered at 640x480 or 848x480 and resized")
    p.add_argument("--split", type=float, nargs=3, default=(0.7, 0.1, 0.2), metavar=("TRAIN", "VAL", "TEST"),
                   help="split fractions (default 0.7 0.1 0.2)")
    p.add_argument("--images-per-tree", **flag(RenderConfig, "images_per_tree", help="a new tree every this many images"))
    p.add_argument("--distance-m", **flag(RenderConfig, "distance_m", default=None,
                                          help="camera to aimed shoot, log-uniform (close range e.g. 0.25 0.65)"))
    p.add_argument("--camera-height-m", **flag(RenderConfig, "camera_height_m", default=None,
                                               help="camera height above ground"))
    p.add_argument("--overwrite", action="store_true", help="replace existing dataset outputs in --out")
    p.set_defaults(func=run_render, action=None)
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    im = actions.add_parser("import-labelme", help="convert Labelme JSON files into the dataset formats")
    im.add_argument("src", type=Path, help="folder of Labelme *.json files and their images")
    im.add_argument("--out", type=Path, required=True, help="output folder")
    im.add_argument("--split", type=float, nargs=3, default=(0.7, 0.1, 0.2), metavar=("TRAIN", "VAL", "TEST"))
    im.add_argument("--seed", type=int, default=0, help="split seed (default 0)")
    im.add_argument("--imgsz", type=int, default=None, help="resize so the longer side is this (default: keep)")
    im.add_argument("--overwrite", action="store_true")
    im.set_defaults(func=run_import)
    pv = actions.add_parser("preview", help="write a PNG grid of augmented samples with keypoints drawn")
    pv.add_argument("dir", type=Path, help="dataset folder")
    pv.add_argument("--split", default="train", help="split to sample from (default train)")
    pv.add_argument("--n", type=int, default=16, help="number of tiles (16)")
    pv.add_argument("--seed", type=int, default=0)
    pv.add_argument("--out", type=Path, default=None, help="PNG path (default DIR/preview.png)")
    pv.set_defaults(func=run_preview)


def parse_imgsz(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480)."""
    m = IMGSZ.match(text)
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise ConfigError("--imgsz", text, "must be WxH, e.g. 640x480")
    return int(m.group(1)), int(m.group(2))


def render_resolution(width: int, height: int) -> tuple[str, int | None]:
    """The camera mode to render at and the writer's longer-side size (None: keep)."""
    if (width, height) in RESOLUTIONS:
        return RESOLUTIONS[(width, height)], None
    for (w, h), name in RESOLUTIONS.items():
        if abs(width / height - w / h) < 0.02 and width <= w:
            return name, max(width, height)
    raise ConfigError("--imgsz", f"{width}x{height}", "must be 640x480 or 848x480 or a downscale with that aspect")


def _splits(args: argparse.Namespace):
    from perception.data.splits import SplitConfig

    train, val, test = args.split
    return SplitConfig(train, val, test, seed=args.seed)


def run_render(args: argparse.Namespace) -> int:
    """Render, label and write the dataset; print the summary."""
    from harvest.dataset_render import render_dataset
    from perception.data.summary import format_summary

    if args.images is None or args.out is None:
        raise ConfigError("--images/--out", None, "rendering needs --images N and --out DIR")
    resolution, imgsz = render_resolution(*parse_imgsz(args.imgsz))
    ranges: dict[str, Any] = {name: tuple(getattr(args, name)) for name in ("distance_m", "camera_height_m")
              if getattr(args, name, None) is not None}
    config = RenderConfig(images=args.images, seed=args.seed, resolution=resolution,
                          images_per_tree=args.images_per_tree, **ranges)
    render_config = json.dumps(
        {"command": "teasim dataset " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["dataset"] else None,
         "config": config.__dict__ | {"resolution": resolution}, "imgsz": imgsz}, indent=1, default=list) + "\n"
    t0 = time.perf_counter()
    summary = render_dataset(config, args.out, _splits(args), imgsz=imgsz, overwrite=args.overwrite, progress=True,
                             extra_files={"render_config.json": render_config})
    wall = time.perf_counter() - t0
    print(format_summary(summary))
    timing = summary["timing_s"]
    print(f"\n{args.images} images in {wall:.1f} s ({args.images / wall:.2f} img/s): render {timing['render']:.1f} s, "
          f"label {timing['label']:.1f} s, write {timing['write']:.1f} s -> {args.out}")
    return 0


def run_import(args: argparse.Namespace) -> int:
    """Convert a Labelme folder; skipped files are listed and make the exit code 1."""
    from perception.data.labelme import import_labelme

    report = import_labelme(args.src, args.out, splits=_splits(args), imgsz=args.imgsz, overwrite=args.overwrite)
    print(report.format())
    return 1 if report.skipped else 0


def run_preview(args: argparse.Namespace) -> int:
    """Load up to 64 samples of a split and write the augmentation preview grid."""
    from perception.data.augment import AugmentConfig
    from perception.data.preview import preview_grid
    from perception.train.dataset import load_split

    samples = load_split(args.dir, args.split, limit=64)
    out = preview_grid(samples, AugmentConfig(), args.seed, args.out or Path(args.dir) / "preview.png", n=args.n)
    print(f"wrote {out}")
    return 0
