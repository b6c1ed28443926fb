"""`teasim scene`: simulate the default (or a configured) scene and record the wrist camera."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

from tqdm import tqdm

from perception.checks import flag
from sim.errors import ConfigError
from sim.scene import SceneConfig
from sim.wind import WindConfig

MAX_SECONDS = 600.0
MAX_FPS = 300.0  # the D435i's fastest depth mode
MAX_RECORDED_FRAMES = 20_000
MAX_STANDOFF_M = 3.0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `scene` subcommand."""
    p = sub.add_parser("scene", help="simulate a tea tree in wind and record the wrist RGB-D camera",
                       description="Simulate D seconds of the scene and record the wrist camera (pointed at the "
                                   "shoot nearest the arm) at F frames per second of simulated time.")
    p.add_argument("--config", type=Path, help="scene TOML file (default: the built-in scene)")
    p.add_argument("--seed", **flag(SceneConfig, "seed"))
    p.add_argument("--wind-speed", **flag(WindConfig, "mean_speed_mps", default=None))
    p.add_argument("--seconds", type=float, default=1.0, help="simulated seconds to record (default 1.0)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per simulated second (default 30)")
    p.add_argument("--resolution", default=None, help="640x480 (default) or 848x480")
    p.add_argument("--standoff-m", type=float, default=0.45, help="camera distance to the aimed shoot in m (0.45)")
    p.add_argument("--shoot", type=int, default=None, help="index of the shoot to aim at (default: nearest)")
    p.add_argument("--ideal-depth", action="store_true", help="noise-free depth (control)")
    p.add_argument("--out", type=Path, default=Path("runs/scene"), help="output folder (default runs/scene)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument("--bag", type=Path, default=None, metavar="PATH.db3|PATH.mcap",
                   help="also write the recording as a ROS 2 bag folder (realsense-ros topics, CameraInfo, /tf; "
                        "sqlite3 or MCAP storage by the suffix), readable without ROS (docs/real-camera.md)")
    p.set_defaults(func=run)


def build_config(args: argparse.Namespace):
    """SceneConfig from the file (or defaults) with the command-line overrides."""
    cfg = SceneConfig.from_toml(args.config) if args.config else SceneConfig()
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("--seed", args.seed, "must be >= 0")
        cfg = cfg.with_seed(args.seed)
    if args.wind_speed is not None:
        try:  # WindConfig's declared range, named as the flag
            wind = dataclasses.replace(cfg.wind, mean_speed_mps=args.wind_speed)
        except ConfigError as exc:
            raise ConfigError("--wind-speed", args.wind_speed, exc.reason) from None
        cfg = dataclasses.replace(cfg, wind=wind)
    cam = cfg.camera
    if getattr(args, "resolution", None):
        cam = dataclasses.replace(cam, resolution=args.resolution)
    if getattr(args, "ideal_depth", False):
        cam = dataclasses.replace(cam, noise="ideal")
    return dataclasses.replace(cfg, camera=cam)


def check_capture(seconds: float, fps: float, standoff_m: float) -> None:
    """The --seconds, --fps and --standoff-m of a simulated capture (a recording, or the live sim source)."""
    if not (math.isfinite(seconds) and 0 < seconds <= MAX_SECONDS):
        raise ConfigError("--seconds", seconds, f"must be in (0, {MAX_SECONDS:g}] simulated seconds")
    if not (math.isfinite(fps) and 0 < fps <= MAX_FPS):
        raise ConfigError("--fps", fps, f"must be in (0, {MAX_FPS:g}] frames per second")
    if int(round(seconds * fps)) < 1:
        raise ConfigError("--fps", fps, f"records no frame in {seconds:g} s: seconds x fps must be >= 1")
    if int(round(seconds * fps)) > MAX_RECORDED_FRAMES:
        raise ConfigError("--seconds", seconds, f"x --fps {fps:g} is more than {MAX_RECORDED_FRAMES} frames")
    if not (math.isfinite(standoff_m) and 0 < standoff_m <= MAX_STANDOFF_M):
        raise ConfigError("--standoff-m", standoff_m,
                          f"must be in (0, {MAX_STANDOFF_M:g}] m (the D435i's depth range ends at 6 m)")


def aimed_scene(cfg, shoot: int | None, standoff_m: float):
    """(Scene, shoot index): the scene with the wrist camera aimed at `shoot` (default: the nearest) from
    `standoff_m`; a pose the arm cannot reach is a warning, not an error."""
    from sim.scene import Scene

    scene = Scene(cfg)
    if shoot is not None and not 0 <= shoot < len(scene.shoot_ids):
        raise ConfigError("--shoot", shoot, f"must be in [0, {len(scene.shoot_ids) - 1}]")
    i = scene.nearest_shoot() if shoot is None else shoot
    aim = scene.aim_at(scene.keypoints_world()[i, -1], standoff_m)
    if not aim.converged:
        print(f"warning: camera pose for shoot {i} not reached ({aim.position_error_m * 1000:.1f} mm off)",
              file=sys.stderr)
    return scene, i


def run(args: argparse.Namespace) -> int:
    """Build, aim, simulate, record."""
    from sim.recording import record

    check_capture(args.seconds, args.fps, args.standoff_m)
    if args.bag is not None and (args.bag.suffix not in (".db3", ".mcap") or args.bag.exists()):
        raise ConfigError("--bag", str(args.bag), "must be a new path ending in .db3 or .mcap")
    t0 = time.perf_counter()
    scene, i = aimed_scene(build_config(args), args.shoot, args.standoff_m)
    n = int(round(args.seconds * args.fps))
    with tqdm(total=n, desc="recording", unit="frame", disable=not sys.stderr.isatty()) as bar:
        out = record(scene, args.out, args.seconds, args.fps, overwrite=args.overwrite,
                     progress=lambda k, _: bar.update(1))
    if args.bag is not None:
        from perception.sources.recording import RecordingSource
        from perception.sources.rosbag import write_bag

        write_bag(RecordingSource(out), args.bag)
    wall = time.perf_counter() - t0
    print(f"wrote {n} frames of seed {scene.config.seed} (aimed at shoot {i}) to {out}"
          + (f" and {args.bag}" if args.bag else "") + f" in {wall:.1f} s")
    return 0
