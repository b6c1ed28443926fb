"""`teasim batch`: the full grid of episodes (seeds x wind x detector x N x T x rule) on a process pool or Ray."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import tomllib
from pathlib import Path

from sim.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `batch` subcommand."""
    from perception.fusion import RULES
    from perception.localize import DETECTORS

    p = sub.add_parser("batch", help="run many episodes over seeds, wind speeds, detectors and fusion settings",
                       description="Run one episode for every combination of the given settings (a grid), on a "
                                   "process pool on this machine or as Ray tasks, and write episodes.csv, "
                                   "targets.csv, summary.md/json (pooled rates with 95 % Wilson intervals) and "
                                   "figures under --out. Re-running the same command skips finished episodes. "
                                   "See docs/batch.md.")
    p.add_argument("--seeds", nargs="+", required=True, metavar="A[-B]",
                   help="scene seeds: ranges A-B (inclusive) and single seeds, e.g. 0-49 or 0-9 20")
    p.add_argument("--wind-speed", type=float, nargs="+", default=None, metavar="M_PER_S",
                   help="mean wind speeds in m/s (default: the scene's, 2.0 for the built-in scene)")
    p.add_argument("--detector", nargs="+", default=None, metavar="NAME",
                   help=f"detectors ({' '.join(DETECTORS)}; default ecs-tea on the shipped weights)")
    p.add_argument("--frames", type=int, nargs="+", default=None, metavar="N",
                   help="fusion window lengths N in frames (default 10)")
    p.add_argument("--threshold-m", type=float, nargs="+", default=None, metavar="T",
                   help="adaptive fusion thresholds T in metres (default 0.01)")
    p.add_argument("--fusion", nargs="+", default=None, metavar="RULE",
                   help=f"depth fusion rules (default the episode's, kalman; one of {' '.join(RULES)})")
    p.add_argument("--approach", nargs="+", default=None, metavar="MODE",
                   help="cut approaches: open-loop (move to the fused point, cut) and/or servo (wrist camera in "
                        "the loop, cut in the blade window); default the episode's (servo)")
    p.add_argument("--targets", type=int, default=None, metavar="K",
                   help="shoots attempted per episode (default 10, or the config file's)")
    p.add_argument("--config", type=Path, default=None,
                   help="TOML file: a scene (as for `teasim episode`, e.g. assets/scenes/ci.toml) or a whole "
                        "episode config (tables scene, localization, ik, controller and episode keys)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: a process pool on this machine (default); ray: one Ray task per episode")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="parallel episodes (default: this machine's cores; for ray, CPUs of the local instance)")
    p.add_argument("--threads-per-worker", type=int, default=None, metavar="N",
                   help="torch threads per episode (default: cores / workers; 1 on a Ray cluster)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="address of an existing Ray cluster (e.g. ray://head:10001 or auto); implies --backend ray")
    p.add_argument("--dry-run", action="store_true", help="list the grid (and what is done) without running")
    p.add_argument("--out", type=Path, default=Path("runs/batch"),
                   help="output folder (default runs/batch); the same command again resumes the batch there")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the tables of another grid's batch in --out (its finished episode records, keyed "
                        "by their full config, are kept and reused)")
    p.set_defaults(func=run)


TABLES = ("episodes.csv", "targets.csv", "summary.md", "summary.json", "harvest_vs_wind.png", "outcomes.png",
          "cut_offsets.png", "grid.json")


def check_grid(out: Path, keys: list[str], overwrite: bool) -> None:
    """A batch folder holds one grid's tables: another grid's are replaced only with --overwrite."""
    grid_file = out / "grid.json"
    if not grid_file.is_file() or overwrite:
        return
    try:
        earlier = json.loads(grid_file.read_text()).get("keys")
    except (OSError, ValueError, AttributeError):
        earlier = None
    if earlier != keys:
        raise ConfigError("--out", str(out), "holds the tables of another batch grid (grid.json); run the same "
                                             "command to resume that one, pass --overwrite to replace its tables "
                                             "(finished episodes are reused), or choose a new --out")


def parse_seed_list(tokens: list[str]) -> tuple[int, ...]:
    """['0-9', '20'] -> (0, ..., 9, 20), duplicates dropped, order kept."""
    from harvest.commands.sweep import parse_seeds

    seeds: list[int] = []
    for tok in tokens:
        seeds.extend(s for s in parse_seeds(tok) if s not in seeds)
    return tuple(seeds)


def base_config(path: Path | None, targets: int | None):
    """The grid's base EpisodeConfig from --config (scene or episode TOML) and --targets."""
    from harvest.episode_config import EpisodeConfig
    from sim.scene import SceneConfig

    cfg = EpisodeConfig()
    if path is not None:
        if not Path(path).is_file():
            raise ConfigError("--config", str(path), "no such file")
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError("--config", str(path), f"not a readable TOML file: {exc}") from None
        scene_keys = {f.name for f in dataclasses.fields(SceneConfig)}
        try:
            if set(data) <= scene_keys:
                cfg = EpisodeConfig(scene=SceneConfig.from_dict(data))
            else:
                cfg = EpisodeConfig.from_dict(data)
        except ConfigError as exc:
            raise ConfigError("--config", f"{path}: {exc.field}", str(exc)) from None
        except TypeError as exc:
            raise ConfigError("--config", str(path), f"a setting has the wrong type: {exc}") from None
    if targets is not None:
        if targets < 1:
            raise ConfigError("--targets", targets, "K must be an integer >= 1")
        cfg = dataclasses.replace(cfg, targets=targets)
    return cfg


def build_grid(args: argparse.Namespace):
    """BatchGrid from the flags; every bad value raises ConfigError naming its flag, before anything runs."""
    from harvest.batch import BatchGrid
    from harvest.detectors import resolve_detector
    from harvest.episode_config import APPROACHES
    from perception.fusion import RULES

    for rule in args.fusion or ():
        if rule not in RULES:
            raise ConfigError("--fusion", rule, f"unknown fusion rule; choose one of {', '.join(RULES)}")
    for a in args.approach or ():
        if a not in APPROACHES:
            raise ConfigError("--approach", a, f"choose from {' '.join(APPROACHES)}")
    for n in args.frames or ():
        if n < 1:
            raise ConfigError("--frames", n, "N must be an integer >= 1")
    for t in args.threshold_m or ():
        if not (math.isfinite(t) and t >= 0):
            raise ConfigError("--threshold-m", t, "must be a finite number >= 0 (metres)")
    for w in args.wind_speed or ():
        if not (math.isfinite(w) and w >= 0):
            raise ConfigError("--wind-speed", w, "must be a finite number >= 0 (m/s)")
    base = base_config(args.config, args.targets)
    # Named detectors must be usable: missing ECS-Tea weights are an error, never a silent oracle.
    detectors = tuple(resolve_detector(d) for d in (args.detector or [base.detector]))
    return BatchGrid(base=base, seeds=parse_seed_list(args.seeds),
                     wind_speeds_mps=tuple(float(w) for w in args.wind_speed or ()), detectors=detectors,
                     frames=tuple(args.frames or ()), thresholds_m=tuple(float(t) for t in args.threshold_m or ()),
                     fusion_rules=tuple(args.fusion or ()), approaches=tuple(args.approach or ()))


def make_backend(args: argparse.Namespace):
    from harvest.batch import LocalBackend, RayBackend

    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "must be an integer >= 1")
    if args.threads_per_worker is not None and args.threads_per_worker < 1:
        raise ConfigError("--threads-per-worker", args.threads_per_worker, "must be an integer >= 1")
    if args.backend == "ray" or args.address:
        return RayBackend(args.workers, args.threads_per_worker, args.address)
    return LocalBackend(args.workers, args.threads_per_worker)


def run(args: argparse.Namespace) -> int:
    """Validate the grid, run what is not done, write the tables and figures."""
    from tqdm import tqdm

    from harvest.batch.figures import write_figures
    from harvest.batch.grid import SWEPT
    from harvest.batch.run import is_done, load_records, run_batch
    from harvest.batch.tables import write_tables
    from harvest.output import staged_output
    from perception.data.atomic import write_bytes_atomic

    grid = build_grid(args)
    cells = grid.cells()
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "exists and is not a folder")
    keys = [c.key for c in cells]
    check_grid(out, keys, args.overwrite)
    done = [is_done(out, c) for c in cells]
    if args.dry_run:
        print(f"{len(cells)} episodes ({sum(done)} done under {out}):")
        print("  ".join(f"{k:>14}" for k in ("seed", *SWEPT)) + "  status")
        for c, d in zip(cells, done):
            print("  ".join(f"{str(c.settings[k]):>14}" for k in ("seed", *SWEPT)) + ("  done" if d else "  to run"))
        return 0
    backend = make_backend(args)
    todo = len(cells) - sum(done)
    print(f"teasim batch: {len(cells)} episodes, {sum(done)} already done, {todo} to run on {backend.name} "
          f"({backend.workers} workers x {backend.threads} threads) -> {out}", file=sys.stderr)
    t0 = time.perf_counter()
    bar = tqdm(total=todo, desc="batch", unit="episode", disable=None, smoothing=0.1)
    failed = 0

    def progress(record: dict) -> None:
        nonlocal failed
        failed += record["status"] != "done"
        bar.update(1)
        bar.set_postfix(failed=failed)
        if record["status"] != "done":
            tqdm.write(f"episode {record['key']} failed: {record['error']}", file=sys.stderr)

    try:
        outcome = run_batch(cells, out, backend, progress)
    except KeyboardInterrupt:
        bar.close()
        print(f"\ninterrupted: finished episodes are kept under {out / 'episodes'}; the same command resumes",
              file=sys.stderr)
        return 130
    bar.close()
    records = load_records(cells, out)
    with staged_output(out, TABLES, overwrite=True) as build:  # the tables of one grid, swapped in together
        summary = write_tables(records, build)
        figures = write_figures(summary, build)
        write_bytes_atomic(build / "grid.json", (json.dumps({"keys": keys}, indent=1) + "\n").encode())
    print((out / "summary.md").read_text())
    print(f"ran {outcome.ran} episodes ({outcome.failed} failed), skipped {outcome.skipped} done, in "
          f"{time.perf_counter() - t0:.1f} s; wrote {out}/episodes.csv, targets.csv, summary.md, summary.json, "
          + ", ".join(p.name for p in figures))
    return 1 if outcome.failed else 0
