"""Wall time of the default `teasim episode`, split into physics, rendering, perception, fusion and IK; with
--compare, the previous paths against the new ones side by side in one run (alternating episodes).

    .venv/bin/python bench/bench_episode.py [--seed S] [--targets K] [--detector ecs-tea|oracle] [--rrd]
    .venv/bin/python bench/bench_episode.py --compare [--seeds 0 1] [--rounds 1] [--new-threads 2]

Prints the split as seconds and shares of the wall time, and the episode's headline metrics. --compare runs, per
seed and round, the same episode (same harvest/ and perception/ code) on the previous paths and on the new ones:

  previous  drag recomputed every 2 ms step with the dense bodies x elements sum and double-precision gusts, and
            captures as three rasterisations with the ground truth of every frame computed at capture
            (bench_sim.py's previous paths), torch at its default thread count (this machine's cores);
  new       the defaults: drag at the gust field's rate, one geometry pass read back as depth and segmentation,
            ground truth when read, and torch at `teasim episode --threads`' default (1);
  --new-threads N adds a third run per seed, the new paths with torch at N threads (what the sim-side paths alone
            give, with N = the previous thread count).

The previous physics are not step for step the new (the drag is held between gust samples), so the two episodes
of a seed are not frame for frame the same work; both figures are wall seconds per episode and per simulated
second.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import sim  # noqa: E402,F401
from harvest.episode import EpisodeConfig, run_episode  # noqa: E402
from harvest.metrics import episode_metrics, pick_pck  # noqa: E402
from sim.scene import SceneConfig  # noqa: E402

STAGES = ("physics", "rendering", "perception", "fusion", "ik", "recording", "other")


def previous_paths(scene) -> None:
    """Put this scene instance on the previous physics and capture paths (bench_sim.py's)."""
    import mujoco
    import numpy as np
    from bench_sim import apply_wind_dense, capture_previous, dense_scatter, velocity_previous

    S = dense_scatter(scene)

    def step(n: int = 1) -> None:
        d = scene.data
        field = scene.wind  # reset() makes a new field: evaluate the gusts as before on whichever is current
        if "velocity" not in vars(field):
            field.velocity = lambda p, t, f=field: velocity_previous(f, p, t)
        for _ in range(n):
            apply_wind_dense(scene, S)
            mujoco.mj_step(scene.model, d)
            if not np.isfinite(d.qpos).all():
                raise RuntimeError("unstable")

    scene.step = step
    scene.capture = lambda ground_truth=True, camera="wrist", shadows=None: capture_previous(scene)


def one(cfg: EpisodeConfig, previous: bool, threads: int):
    import torch

    from harvest.batch.worker import set_threads
    from sim.scene import Scene

    set_threads(threads)
    scene = Scene(cfg.scene)
    if previous:
        previous_paths(scene)
    t0 = time.perf_counter()
    try:
        result = run_episode(cfg, scene=scene)
    finally:
        scene.close()
    assert torch.get_num_threads() == threads
    return result, time.perf_counter() - t0


def compare(args) -> None:
    import os

    default_threads = os.cpu_count() or 1
    from harvest.commands.episode import DEFAULT_THREADS

    variants = [("previous", True, default_threads), ("new", False, DEFAULT_THREADS)]
    if args.new_threads:
        variants.append((f"new@{args.new_threads}", False, args.new_threads))
    rows = {name: [] for name, _, _ in variants}
    for _ in range(args.rounds):
        for seed in args.seeds:
            cfg = EpisodeConfig(scene=SceneConfig().with_seed(seed), targets=args.targets, detector=args.detector)
            for name, prev, threads in variants:
                result, wall = one(cfg, prev, threads)
                rows[name].append((seed, wall, result))
                s = result.split_s
                print(f"  seed {seed} {name:8s} ({threads} torch thread(s)): {wall:6.1f} s wall, {result.sim_s:5.1f} s "
                      f"simulated, {len(result.targets)} targets; " + ", ".join(f"{k} {s.get(k, 0):.1f}" for k in STAGES
                                                                         if s.get(k, 0) >= 0.05), flush=True)
    wall = {k: sum(w for _, w, _ in v) for k, v in rows.items()}
    sim_s = {k: sum(r.sim_s for _, _, r in v) for k, v in rows.items()}
    split = {k: {st: sum(r.split_s.get(st, 0.0) for _, _, r in v) for st in STAGES} for k, v in rows.items()}
    print(f"default episode, {args.detector}, seeds {args.seeds} x {args.rounds}: previous {wall['previous']:.1f} s, "
          f"new {wall['new']:.1f} s wall in all -> new is {wall['previous'] / wall['new']:.2f}x faster "
          f"(per simulated second {wall['previous'] / sim_s['previous']:.2f} vs {wall['new'] / sim_s['new']:.2f} s: "
          f"{(wall['previous'] / sim_s['previous']) / (wall['new'] / sim_s['new']):.2f}x)")
    for st in STAGES:
        if sum(split[k][st] for k in rows) >= 0.1:
            print(f"  {st:<11} " + "  ".join(f"{k} {split[k][st]:7.1f} s" for k in rows))
    for k in rows:
        if k != "previous":
            per = [wp / wn for (_, wp, _), (_, wn, _) in zip(rows["previous"], rows[k])]
            print(f"  {k}: {wall['previous'] / wall[k]:.2f}x faster than previous in all; per episode "
                  + " / ".join(f"{x:.2f}x" for x in per))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--detector", default="ecs-tea", help="ecs-tea (the default episode's) or oracle")
    ap.add_argument("--rrd", action="store_true", help="also write episode.rrd (adds a 'recording' share)")
    ap.add_argument("--compare", action="store_true", help="previous paths against the new, alternating")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="--compare: scene seeds")
    ap.add_argument("--rounds", type=int, default=1, help="--compare: passes over the seeds")
    ap.add_argument("--new-threads", type=int, default=0, help="--compare: also the new paths at this many threads")
    args = ap.parse_args()
    if args.compare:
        compare(args)
        return
    from harvest.batch.worker import set_threads
    from harvest.commands.episode import DEFAULT_THREADS

    set_threads(DEFAULT_THREADS)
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
    for stage in STAGES:
        s = split.get(stage, 0.0)
        print(f"{stage:<12} {s:8.2f} {100 * s / wall:6.1f}%")
    m = episode_metrics(result.targets, cfg.localization_tolerance_m * 1000, result.contacts)
    print(f"targets {len(result.targets)}, harvest success {m['harvest_success_rate']}, "
          f"pick PCK@10mm {pick_pck(result.targets)}, cycle {m['cycle_time_s_mean']} s, contacts {m['arm_tree_contacts']}")


if __name__ == "__main__":
    main()
