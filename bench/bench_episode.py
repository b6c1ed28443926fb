"""Wall time of the default `teasim episode`, split into physics, rendering, perception, fusion and IK.

    .venv/bin/python bench/bench_episode.py [--seed S] [--targets K] [--detector ecs-tea|oracle] [--rrd]

Prints the split as seconds and shares of the wall time, and the episode's headline metrics.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import sim  # noqa: E402,F401
from harvest.episode import EpisodeConfig, run_episode  # noqa: E402
from harvest.metrics import episode_metrics, pick_pck  # noqa: E402
from sim.scene import SceneConfig  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--detector", default="ecs-tea", help="ecs-tea (the default episode's) or oracle")
    ap.add_argument("--rrd", action="store_true", help="also write episode.rrd (adds a 'recording' share)")
    args = ap.parse_args()
    cfg = EpisodeConfig(scene=SceneConfig().with_seed(args.seed), targets=args.targets, detector=args.detector)
    recorder = None
    if args.rrd:
        from harvest.recorder import EpisodeRecorder

        recorder = EpisodeRecorder(Path(tempfile.mkdtemp()) / "episode.rrd")
    t0 = time.perf_counter()
    result = run_episode(cfg, recorder)
    if recorder is not None:
        with_timer = time.perf_counter()
        recorder.close()
        result.split_s["recording"] = result.split_s.get("recording", 0.0) + time.perf_counter() - with_timer
    wall = time.perf_counter() - t0
    split = result.split_s
    print(f"default episode, seed {args.seed}, K={args.targets}: {result.sim_s:.1f} s simulated in {wall:.1f} s wall "
          f"({result.sim_s / wall:.2f}x real time)")
    print(f"{'stage':<12} {'wall s':>8} {'share':>7}")
    for stage in ("physics", "rendering", "perception", "fusion", "ik", "recording", "other"):
        s = split.get(stage, 0.0)
        print(f"{stage:<12} {s:8.2f} {100 * s / wall:6.1f}%")
    m = episode_metrics(result.targets, cfg.localization_tolerance_m * 1000, result.contacts)
    print(f"targets {len(result.targets)}, harvest success {m['harvest_success_rate']}, "
          f"pick PCK@10mm {pick_pck(result.targets)}, cycle {m['cycle_time_s_mean']} s, contacts {m['arm_tree_contacts']}")


if __name__ == "__main__":
    main()
