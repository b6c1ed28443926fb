"""`teasim sweep`: tune the fusion window N and threshold T on identical recorded frames.

    teasim sweep --seeds 0-19 --wind-speed 3 --out runs/sweep
    teasim sweep --recordings runs/scene runs/scene2 --frames 1 5 10 --rules adaptive single --out runs/sweep

With ``--seeds``, each seed is first recorded (cached under ``runs/recordings/<key>``, the key
naming every recording setting): the camera is aimed at a shoot whose pick point lies at a working
distance drawn in ``--standoff-m LO HI``, after ``--warmup-s`` of wind. See docs/sweep.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.errors import ConfigError

DEFAULT_CACHE = Path("runs/recordings")


@dataclass(frozen=True)
class SeedRecordingSpec:
    """How `teasim sweep --seeds` records one seed (defaults: the issue's 0.3-0.6 m, 90 fps, 3 m/s gusts)."""

    seconds: float = 0.5
    fps: float = 90.0
    wind_speed_mps: float = 3.0
    standoff_m: tuple[float, float] = (0.3, 0.6)  # working distance range of the aimed pick point
    warmup_s: float = 1.0  # wind before the first frame, so the gusts have set the shoots swaying
    resolution: str = "640x480"

    def __post_init__(self) -> None:
        """Check the fields, naming the command-line flag of each."""
        for flag, value in (("--seconds", self.seconds), ("--fps", self.fps)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(flag, value, "must be > 0")
        if not (np.isfinite(self.wind_speed_mps) and self.wind_speed_mps >= 0):
            raise ConfigError("--wind-speed", self.wind_speed_mps, "must be >= 0 m/s")
        lo, hi = self.standoff_m
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise ConfigError("--standoff-m", self.standoff_m, "needs 0 < LO <= HI metres")
        if not (np.isfinite(self.warmup_s) and self.warmup_s >= 0):
            raise ConfigError("--warmup-s", self.warmup_s, "must be >= 0 s")

    def key(self, seed: int) -> str:
        """Cache folder name of one seed: every setting that changes the frames."""
        lo, hi = self.standoff_m
        return (f"seed{seed}_wind{self.wind_speed_mps:g}_fps{self.fps:g}_{self.seconds:g}s_{self.resolution}"
                f"_standoff{lo:g}-{hi:g}_warmup{self.warmup_s:g}")


def _pick_depth_in_view(scene, index: int) -> float:
    """Planar depth of shoot ``index``'s pick point in the wrist camera now (NaN if outside the image)."""
    from sim.camera import camera_pose, project

    T = camera_pose(scene.data, scene.cam_id)
    uv, z = project(scene.intrinsics, T, scene.keypoints_world()[index, -1])
    w, h = scene.intrinsics.width, scene.intrinsics.height
    inside = 0 <= uv[0] < w and 0 <= uv[1] < h and z > 0
    return float(z) if inside else float("nan")


def aim_in_range(scene, standoff_m: float, depth_range_m: tuple[float, float], tries: int = 4) -> tuple[int, float]:
    """Aim at the nearest shoots in turn until one's pick point is in view within ``depth_range_m``.

    Returns (shoot index, its pick depth). The IK does not always reach the standoff, so the depth
    reached is checked; if no shoot of the first ``tries`` fits, the one closest to the range is kept.
    """
    base = np.asarray(scene.config.arm.base_pos_m, float)
    order = np.argsort(np.linalg.norm(scene.keypoints_world()[:, -1] - base, axis=1))
    lo, hi = depth_range_m
    best = (np.inf, int(order[0]), np.nan, None)
    q0 = scene.data.qpos[scene.arm_qadr].copy()
    for i in order[:tries]:
        scene.set_arm_q(q0)
        scene.aim_at(scene.keypoints_world()[i, -1], standoff_m)
        z = _pick_depth_in_view(scene, int(i))
        miss = max(lo - z, z - hi, 0.0) if np.isfinite(z) else np.inf
        if miss < best[0]:
            best = (miss, int(i), z, scene.data.qpos[scene.arm_qadr].copy())
        if miss == 0.0:
            break
    if best[3] is not None:
        scene.set_arm_q(best[3])
    return best[1], best[2]


def record_seed(seed: int, spec: SeedRecordingSpec, out: Path) -> Path:
    """Record one seed for the sweep into ``out`` (overwritten); returns ``out``."""
    from harvest.commands.scene import build_config
    from sim.recording import record
    from sim.scene import Scene

    args = argparse.Namespace(config=None, seed=seed, wind_speed=spec.wind_speed_mps,
                              resolution=spec.resolution, ideal_depth=False)
    scene = Scene(build_config(args))
    try:
        scene.advance(spec.warmup_s)
        standoff = float(np.random.default_rng([seed, 0x57A]).uniform(*spec.standoff_m))
        aim_in_range(scene, standoff, spec.standoff_m)
        return record(scene, out, spec.seconds, spec.fps, overwrite=True)
    finally:
        scene.close()


def ensure_recordings(seeds: Sequence[int], spec: SeedRecordingSpec, cache_dir: Path = DEFAULT_CACHE,
                      progress: Callable[[int], None] | None = None) -> list[Path]:
    """The recording folder of every seed, recording the ones not yet in ``cache_dir``."""
    paths = []
    for seed in seeds:
        out = Path(cache_dir) / spec.key(seed)
        if not (out / "ground_truth.json").is_file():
            record_seed(seed, spec, out)
        paths.append(out)
        if progress:
            progress(seed)
    return paths


def parse_seeds(text: str) -> list[int]:
    """'A-B' (inclusive) or 'A' -> seeds; a bad range raises ConfigError naming --seeds."""
    try:
        lo, _, hi = text.partition("-")
        a, b = int(lo), int(hi) if hi else int(lo)
    except ValueError:
        raise ConfigError("--seeds", text, "needs A-B (inclusive) or one seed A") from None
    if a < 0 or b < a:
        raise ConfigError("--seeds", text, "needs 0 <= A <= B")
    return list(range(a, b + 1))


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `sweep` subcommand."""
    from perception.localize import DETECTORS
    from perception.pipeline import PIPELINE_RULES as RULES

    p = sub.add_parser("sweep", help="tune the depth-fusion window N and threshold T on recorded frames",
                       description="Score every (rule, N, T) on identical frames of recordings (or of seeds "
                                   "recorded first) and write sweep.csv, figures and the best (N, T) per rule.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--recordings", nargs="+", type=Path, metavar="DIR", help="recording folders (teasim scene)")
    src.add_argument("--seeds", help="record seeds A-B first (cached under --cache)")
    p.add_argument("--wind-speed", type=float, default=3.0, help="mean wind of recorded seeds, m/s (default 3)")
    p.add_argument("--seconds", type=float, default=0.5, help="simulated seconds per recorded seed (default 0.5)")
    p.add_argument("--fps", type=float, default=90.0, help="frame rate of recorded seeds (default 90)")
    p.add_argument("--standoff-m", type=float, nargs=2, default=(0.3, 0.6), metavar=("LO", "HI"),
                   help="working-distance range of recorded seeds, m (default 0.3 0.6)")
    p.add_argument("--warmup-s", type=float, default=1.0, help="wind before recording a seed, s (default 1)")
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="recordings cache (default runs/recordings)")
    p.add_argument("--frames", type=int, nargs="+", default=[1, 3, 5, 8, 10], metavar="N",
                   help="window lengths N (default 1 3 5 8 10)")
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.002, 0.005, 0.01, 0.02, 0.05], metavar="T",
                   help="adaptive thresholds T in metres (default 0.002 0.005 0.01 0.02 0.05)")
    p.add_argument("--rules", nargs="+", default=list(RULES), metavar="RULE",
                   help=f"fusion rules (default all: {' '.join(RULES)})")
    p.add_argument("--detector", default="oracle", help=f"detector ({' '.join(DETECTORS)}; default oracle)")
    p.add_argument("--pixel-noise-px", type=float, default=1.0, help="oracle keypoint noise std, px (default 1)")
    p.add_argument("--miss-rate", type=float, default=0.0, help="oracle shoot miss rate (default 0)")
    p.add_argument("--tracker", default="lk", help="LK settings' method for --keypoints track: lk (default), "
                                                   "redetect or loftr")
    p.add_argument("--keypoints", default="redetect",
                   help="per-frame keypoints: redetect (detect in every frame, LK bridges gaps; default) or track "
                        "(detect at the first frame and track, as before issue 11)")
    p.add_argument("--depth-sampling", default="nearest-cluster",
                   help="depth per keypoint and frame: nearest-cluster (nearest surface in the window; default) or "
                        "median (of the window)")
    p.add_argument("--sample-window-px", type=int, default=5, metavar="W",
                   help="odd side of the depth window around each keypoint, px (default 5; 1 = the paper's pixel)")
    p.add_argument("--depth-range-m", type=float, nargs=2, default=(0.3, 0.6), metavar=("LO", "HI"),
                   help="score keypoints whose true depth is in this range, m (default 0.3 0.6)")
    p.add_argument("--all-depths", action="store_true", help="score keypoints at any depth")
    p.add_argument("--window-stride", type=int, default=None, help="frames between windows (default: max N)")
    p.add_argument("--loftr-weights", type=Path, default=None, metavar="FILE",
                   help="local LoFTR checkpoint for --tracker loftr (teasim never downloads weights)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"), help="output folder (default runs/sweep)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier sweep's outputs in --out (the new ones are built beside and swapped in)")
    p.set_defaults(func=run)


def sweep_config(args: argparse.Namespace):
    """SweepConfig from the parsed flags (errors name the flag)."""
    from perception.sweep import SweepConfig
    from perception.tracking import TrackerConfig, TrackerError

    if args.tracker == "loftr" and args.loftr_weights is None:
        raise ConfigError("--loftr-weights", None, "--tracker loftr needs a local LoFTR checkpoint (teasim never "
                                                   "downloads weights)")
    if args.loftr_weights is not None and not args.loftr_weights.is_file():
        raise ConfigError("--loftr-weights", str(args.loftr_weights), "no such file")
    try:
        tracker = TrackerConfig(method=args.tracker,
                                loftr_weights=str(args.loftr_weights) if args.loftr_weights else None)
    except TrackerError as exc:
        raise ConfigError("--tracker", args.tracker, str(exc)) from None
    return SweepConfig(frames=tuple(args.frames), thresholds_m=tuple(args.thresholds), rules=tuple(args.rules),
                       tracker=tracker, keypoints=args.keypoints, depth_sampling=args.depth_sampling,
                       sample_window_px=args.sample_window_px, detector=args.detector, pixel_noise_px=args.pixel_noise_px,
                       miss_rate=args.miss_rate, window_stride=args.window_stride,
                       depth_range_m=None if args.all_depths else tuple(args.depth_range_m))


def open_recordings(paths: Sequence[Path]):
    """Recording of every folder; a missing or malformed one raises ConfigError naming --recordings."""
    from sim.errors import RecordingError
    from sim.recording import Recording

    out = []
    for p in paths:
        if not Path(p).is_dir():
            raise ConfigError("--recordings", str(p), "no such recording folder")
        try:
            out.append(Recording.open(p))
        except RecordingError as exc:
            raise ConfigError("--recordings", str(p), str(exc)) from None
    return out


def run(args: argparse.Namespace) -> int:
    """Record (if asked), sweep, write the report and print the table."""
    from tqdm import tqdm

    from harvest.output import check_out, staged_output
    from perception.sweep import FIGURES, run_sweep, sweep_steps, table_text, write_report

    t0 = time.perf_counter()
    config = sweep_config(args)
    outputs = ["sweep.csv", *FIGURES]
    check_out(args.out, outputs, args.overwrite)  # before any recording or sweeping
    live = sys.stderr.isatty()
    if args.seeds is not None:
        seeds = parse_seeds(args.seeds)
        spec = SeedRecordingSpec(seconds=args.seconds, fps=args.fps, wind_speed_mps=args.wind_speed,
                                 standoff_m=tuple(args.standoff_m), warmup_s=args.warmup_s)
        with tqdm(total=len(seeds), desc="recording seeds", unit="seed", disable=not live) as bar:
            paths = ensure_recordings(seeds, spec, args.cache, progress=lambda _: bar.update(1))
    else:
        paths = args.recordings
    recordings = open_recordings(paths)
    short = [str(r.root) for r in recordings if len(r) < config.max_frames]
    if short:
        raise ConfigError("--frames", config.max_frames, f"is longer than recordings {short}")
    with tqdm(total=sweep_steps(recordings, config), desc="sweep", unit="step", disable=not live) as bar:
        result = run_sweep(recordings, config, progress=lambda: bar.update(1))
    with staged_output(args.out, outputs, args.overwrite) as build:
        rows, best = write_report(result, build)
    print(table_text(rows))
    print(f"\nbest (N, T) per rule by pick-point PCK@5 mm, over {result.n_windows} windows, "
          f"{len(result.instances)} shoot instances:")
    print(table_text(list(best.values())))
    print(f"wrote {args.out / 'sweep.csv'} and {4} figures in {time.perf_counter() - t0:.1f} s")
    return 0
