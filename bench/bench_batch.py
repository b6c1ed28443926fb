"""Episodes per minute of `teasim batch` with 1 and 2 local workers, and the Ray backend's overhead per episode.

    .venv/bin/python bench/bench_batch.py [--episodes 4] [--targets 1]

Runs the same grid (the CI scene, oracle detector, 1 m/s, seeds 0..E-1) three times side by side in one run:
local with 1 worker (2 torch threads), local with 2 workers (1 thread each), Ray with 2 workers (1 thread
each), each into a fresh folder, and prints episodes/min, the 2-vs-1 speed-up and Ray's extra wall
seconds per episode against local at the same width (Ray start-up included, as a user pays it).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import sim  # noqa: E402,F401
from harvest.batch import BatchGrid, LocalBackend, RayBackend, run_batch  # noqa: E402
from harvest.episode import EpisodeConfig  # noqa: E402
from sim.scene import SceneConfig  # noqa: E402


def timed(cells, backend) -> float:
    out = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    t0 = time.perf_counter()
    res = run_batch(cells, out, backend)
    wall = time.perf_counter() - t0
    assert res.failed == 0 and res.ran == len(cells), res
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4, help="episodes per backend (seeds 0..E-1; default 4)")
    ap.add_argument("--targets", type=int, default=1, help="targets per episode (default 1)")
    args = ap.parse_args()
    scene = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets/scenes/ci.toml")
    grid = BatchGrid(EpisodeConfig(scene=scene, detector="oracle", targets=args.targets),
                     seeds=tuple(range(args.episodes)), wind_speeds_mps=(1.0,))
    cells = grid.cells()
    runs = {"local x1": LocalBackend(workers=1, threads=2), "local x2": LocalBackend(workers=2, threads=1),
            "ray x2": RayBackend(workers=2, threads=1)}
    wall = {name: timed(cells, b) for name, b in runs.items()}
    n = len(cells)
    print(f"{n} episodes each (CI scene, oracle, K={args.targets}), wall incl. worker start-up:")
    print(f"{'backend':<10} {'wall s':>8} {'episodes/min':>13}")
    for name, w in wall.items():
        print(f"{name:<10} {w:8.1f} {60 * n / w:13.2f}")
    print(f"speed-up 2 vs 1 local workers: {wall['local x1'] / wall['local x2']:.2f}x")
    print(f"Ray overhead vs local (2 workers): {(wall['ray x2'] - wall['local x2']) / n:+.2f} s per episode "
          f"({wall['ray x2'] / wall['local x2']:.2f}x the wall time)")


if __name__ == "__main__":
    main()
