"""Images rendered and labelled per second at 640x480, and the share of time spent rendering vs labelling.

Renders N views with `harvest.dataset_render.render_views` (a new tree every --per-tree images) and splits
each image's time into: render (tree building, physics for the wind phase, domain randomisation,
the RGB / depth / segmentation passes, fog) and label (ground truth from the z-buffer and
segmentation, boxes, Instances). Optionally also times DatasetWriter's PNG writing. No assertions.

    .venv/bin/python bench/bench_dataset.py [--images 40] [--per-tree 20] [--write]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import sim  # noqa: F401


def main() -> None:
    """Parse arguments, render, print one table."""
    from harvest.dataset_render import RenderConfig, render_views

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--per-tree", type=int, default=20, help="images per generated tree (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--write", action="store_true", help="also write the dataset (PNG + labels) and time it")
    args = ap.parse_args()
    config = RenderConfig(images=args.images, seed=args.seed, images_per_tree=args.per_tree)
    render = label = write = 0.0
    shoots = 0
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        writer = None
        if args.write:
            from perception.data.writer import DatasetWriter

            writer = DatasetWriter(tmp)
        for view in render_views(config):
            render += view.render_s
            label += view.label_s
            shoots += len(view.sample.instances)
            if writer is not None:
                t = time.perf_counter()
                writer.add(view.sample)
                write += time.perf_counter() - t
        if writer is not None:
            t = time.perf_counter()
            writer.close()
            write += time.perf_counter() - t
    wall = time.perf_counter() - t0
    total = render + label + write
    print(f"{args.images} images at 640x480, {shoots} labelled shoots, a new tree every {args.per_tree} images")
    print(f"{'stage':<8} {'s':>8} {'ms/img':>8} {'share':>7}")
    for name, s in (("render", render), ("label", label), ("write", write)):
        if name == "write" and not args.write:
            continue
        print(f"{name:<8} {s:>8.2f} {1e3 * s / args.images:>8.1f} {100 * s / total:>6.1f}%")
    print(f"rendered+labelled: {args.images / (render + label):.2f} img/s; wall incl. everything {args.images / wall:.2f} img/s")


if __name__ == "__main__":
    main()
