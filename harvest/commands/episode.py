"""`teasim episode`: one headless closed-loop harvest episode -> report.json, episode.rrd, a summary table."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
from pathlib import Path

from harvest.episode_config import EpisodeConfig
from perception.checks import flag
from sim.errors import ConfigError, SimulationError
from sim.scene import SceneConfig
from sim.tree import RowConfig
from sim.wind import WindConfig

EPISODE_OUTPUTS = ("report.json", "episode.rrd")
MAX_FRAMES = 900
# Torch's intra-op threads for ECS-Tea on the CPU. One: an episode never renders and infers at once, and on a
# shared 2-core box two OpenMP threads wait on each other's preempted partner at every layer (a forward pass took
# 2.26 s with two threads against 0.17 s with one at load 6.5; docs/simulator.md).
DEFAULT_THREADS = 1
REFINER_OFF = "none"  # --refiner none: the one-stage ECS-Tea (EpisodeConfig.pick_refiner = "")
MAX_THREADS = 256

FLAGS_HELP = {
    "config": "scene TOML file (default: the built-in scene; assets/scenes/ci.toml is the small CI scene)",
    "seed": "seed of tree, wind, lighting, sensor noise and detector noise",
    "wind_speed": "mean wind speed (default: the scene's)",
    "detector": "ecs-tea (the shipped assets/weights/ecs-tea.pt, docs/model-card.md; the default) or oracle "
                "(ground truth + 1 px noise: perception out of the loop)",
    "refiner": "ECS-Tea's second stage: pick-refiner weights that re-place each detection's pick point and stem "
               "nodes from a full-resolution crop (default: the shipped assets/weights/pick-refiner.pt, "
               "docs/model-card.md; 'none': off, the one-stage detector)",
    "frames": "N, frames captured per target at the camera rate (90 Hz by default) and fused (default 10)",
    "threshold_m": "T, the adaptive fusion threshold on the depth std in metres (default 0.01)",
    "fusion": "fusion rule (default kalman: every frame deprojected and fused in 3-D by a motion model; adaptive "
              "is the paper's depth rule)",
    "targets": "K, number of shoots to attempt before the episode ends (with --trees: per tree)",
    "time_budget_s": "simulated seconds after which no new target is started (with --trees: per tree, from the "
                     "arrival at its station)",
    "trees": "a row of this many trees (spacing and per-tree seeds from the config's [row]); the arm's base rides a "
             "rail along the row and visits each tree's station in turn (default: the config's row.count)",
    "standoff_m": "camera distance to the shoot at the standoff observation pose (--observe standoff, and the "
                  "fallback view when the pre-cut view misses the pick point)",
    "observe": "precut: the N frames are taken from the pre-cut pose 12 cm before the pick point, no transfer "
               "between observing and approaching; standoff: a camera pose --standoff-m away first, then a transfer "
               "to the pre-cut pose (the cycle before issue 11); auto: standoff for ECS-Tea (42 %% against 28 %% "
               "harvest at 3 m/s, seeds 200-209), precut for the oracle (shorter cycle)",
    "tolerance_m": "cut and localization tolerance: cutter (or fused pick point) within this many metres of "
                   "the true pick point (default 0.01)",
    "approach": "servo (default): keep the wrist camera in the loop while the pick point is beyond its minimum "
                "range, re-aim at the pick point predicted at the cut, wait there and close the blades when the "
                "cut sensor's beams see the stem in the mouth; open-loop: approach the point fused at the "
                "observation and cut",
    "out": "output folder for report.json and episode.rrd (default runs/episode)",
    "no_rrd": "do not write episode.rrd",
    "overwrite": "replace the report.json / episode.rrd of an earlier run in --out (only once the new run is complete)",
    "threads": f"torch intra-op threads for the detector on the CPU (default {DEFAULT_THREADS}: faster on a shared "
               "machine, where more threads wait on each other; another count changes the float reduction order, "
               "so keypoints and the report can differ slightly: rerun with the same --threads)",
}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `episode` subcommand."""
    from perception.pipeline import PIPELINE_RULES as RULES

    p = sub.add_parser("episode", help="run one closed-loop harvest episode (the main job)",
                       description="Survey the canopy with the wrist camera, then per target: observe at a standoff, "
                                   "track and fuse N RGB-D frames, drive the arm physically (50 Hz joint targets, "
                                   "the tree keeps swaying) to the fused picking point and cut. Writes report.json "
                                   "(docs/report-format.md) and episode.rrd (open with `rerun episode.rrd`).")
    p.add_argument("--config", type=Path, help=FLAGS_HELP["config"])
    p.add_argument("--seed", **flag(SceneConfig, "seed", FLAGS_HELP["seed"], default=None))
    p.add_argument("--wind-speed", **flag(WindConfig, "mean_speed_mps", FLAGS_HELP["wind_speed"], default=None))
    p.add_argument("--trees", **flag(RowConfig, "count", FLAGS_HELP["trees"], default=None))
    p.add_argument("--detector", default=None, help=FLAGS_HELP["detector"])
    p.add_argument("--refiner", default=None, metavar="FILE.pt|none", help=FLAGS_HELP["refiner"])
    p.add_argument("--frames", type=int, default=10, metavar="N", help=FLAGS_HELP["frames"])
    p.add_argument("--threshold-m", type=float, default=0.01, metavar="T", help=FLAGS_HELP["threshold_m"])
    p.add_argument("--fusion", default="kalman", metavar="RULE",
                   help=FLAGS_HELP["fusion"] + f"; one of {', '.join(RULES)}")
    for name in ("targets", "time_budget_s", "standoff_m"):
        p.add_argument(f"--{name.replace('_', '-')}", **flag(EpisodeConfig, name, FLAGS_HELP[name]))
    p.add_argument("--tolerance-m", type=float, default=0.01, metavar="M", help=FLAGS_HELP["tolerance_m"])
    p.add_argument("--approach", **flag(EpisodeConfig, "approach", FLAGS_HELP["approach"]))
    p.add_argument("--observe", **flag(EpisodeConfig, "observe", FLAGS_HELP["observe"]))
    p.add_argument("--arm", type=Path, default=None, metavar="FILE.xml",
                   help="an arm of your own as MJCF, attached on the pedestal in place of the built-in UR5e "
                        "(docs/harvest.md: the cutter and camera site conventions)")
    p.add_argument("--cutter-site", default=None, metavar="NAME", help="--arm: the site between the blade tips")
    p.add_argument("--camera-site", default=None, metavar="NAME", help="--arm: the wrist camera's site")
    p.add_argument("--out", type=Path, default=Path("runs/episode"), help=FLAGS_HELP["out"])
    p.add_argument("--no-rrd", action="store_true", help=FLAGS_HELP["no_rrd"])
    p.add_argument("--overwrite", action="store_true", help=FLAGS_HELP["overwrite"])
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS, metavar="N", help=FLAGS_HELP["threads"])
    p.set_defaults(func=run)


def build_episode_config(args: argparse.Namespace):
    """EpisodeConfig from the flags; every bad value raises ConfigError naming its flag, before any simulation."""
    from harvest.commands.scene import build_config
    from harvest.detectors import resolve_detector
    from harvest.episode_config import APPROACHES, OBSERVE_POSES, EpisodeConfig
    from perception.pipeline import PIPELINE_RULES as RULES
    from perception.pipeline import LocalizeConfig

    detector = resolve_detector(args.detector)
    if args.fusion not in RULES:
        raise ConfigError("--fusion", args.fusion, f"unknown fusion rule; choose one of {', '.join(RULES)}")
    if not 1 <= args.frames <= MAX_FRAMES:
        raise ConfigError("--frames", args.frames, f"N must be an integer in [1, {MAX_FRAMES}] (10 s at 90 Hz)")
    if not (math.isfinite(args.threshold_m) and args.threshold_m >= 0):
        raise ConfigError("--threshold-m", args.threshold_m, "must be a finite number >= 0 (metres)")
    if args.approach not in APPROACHES:
        raise ConfigError("--approach", args.approach, f"choose one of {', '.join(APPROACHES)}")
    if args.observe not in OBSERVE_POSES:
        raise ConfigError("--observe", args.observe, f"choose one of {', '.join(OBSERVE_POSES)}")
    if args.targets < 1:
        raise ConfigError("--targets", args.targets, "K must be an integer >= 1")
    for name, value in (("--time-budget-s", args.time_budget_s), ("--standoff-m", args.standoff_m),
                        ("--tolerance-m", args.tolerance_m)):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(name, value, "must be a finite number > 0")
    if args.config is not None and not Path(args.config).is_file():
        raise ConfigError("--config", str(args.config), "no such file")
    refiner = refiner_setting(args.refiner, detector)
    try:
        scene = build_config(args)
    except ConfigError as exc:
        if exc.field in ("--seed", "--wind-speed", "config"):
            raise
        raise ConfigError("--config", f"{args.config}: {exc.field}", str(exc)) from None
    scene = with_trees(with_arm(scene, args), args.trees)
    loc = LocalizeConfig(frames=args.frames, threshold_m=args.threshold_m, rule=args.fusion)
    return EpisodeConfig(scene=scene, detector=detector, localization=loc, targets=args.targets,
                         time_budget_s=args.time_budget_s, standoff_m=args.standoff_m,
                         cut_tolerance_m=args.tolerance_m, localization_tolerance_m=args.tolerance_m,
                         approach=args.approach, observe=args.observe, **refiner)


def refiner_setting(value: str | None, detector: str) -> dict:
    """EpisodeConfig keywords for --refiner: None -> the default (the shipped refiner), REFINER_OFF -> off (""), a
    path -> that file; a missing file, or a file with another detector than ECS-Tea, is a ConfigError naming it."""
    if value is None:
        return {}
    if value == REFINER_OFF:
        return {"pick_refiner": ""}
    if not Path(value).is_file():
        raise ConfigError("--refiner", value, f"no such file (--refiner {REFINER_OFF} turns the refiner off)")
    if detector != "ecs-tea":
        raise ConfigError("--refiner", value, f"refines the ECS-Tea detector's keypoints, not {detector!r}'s")
    return {"pick_refiner": value}


def with_trees(scene, trees: int | None):
    """The scene with a row of `trees` trees (None: the config's); a row the config cannot hold (its row.seeds
    of another length, a spacing the canopies overlap at) is a ConfigError naming --trees."""
    import dataclasses

    if trees is None:
        return scene
    try:
        return dataclasses.replace(scene, row=dataclasses.replace(scene.row, count=trees))
    except ConfigError as exc:
        raise ConfigError("--trees", trees, f"{exc.field}: {exc.reason}") from None


def with_arm(scene, args: argparse.Namespace):
    """The scene with --arm FILE.xml (and its --cutter-site / --camera-site) in place of the built-in arm; the
    survey pose defaults to all zeros unless the config file gives one of the right length."""
    import dataclasses

    from sim.arm import load_mjcf_arm

    if args.arm is None:
        for name in ("cutter_site", "camera_site"):
            if getattr(args, name) is not None:
                raise ConfigError(f"--{name.replace('_', '-')}", getattr(args, name), "needs --arm FILE.xml")
        return scene
    if not args.arm.is_file():
        raise ConfigError("--arm", str(args.arm), "no such MJCF file")
    dof = len(load_mjcf_arm(args.arm, "--arm")[1])
    arm = scene.arm
    survey = arm.survey_q_rad if arm.mjcf_path is not None and len(arm.survey_q_rad) == dof else (0.0,) * dof
    arm = dataclasses.replace(arm, mjcf_path=str(args.arm), survey_q_rad=survey,
                              cutter_site=args.cutter_site or arm.cutter_site,
                              camera_site=args.camera_site or arm.camera_site)
    return dataclasses.replace(scene, arm=arm)


def summary_table(report: dict) -> str:
    """Per-target lines and the stage rates beside Li et al. (2024)."""
    from harvest.metrics import comparison_rows

    row = report["row"]
    lines = [f"{'tree':>4} {'shoot':>5} {'detected':>8} {'pick err mm':>11} {'cut err mm':>10} {'cut':>4} "
             f"{'cycle s':>7}  note"]
    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    for t in report["targets"]:
        lines.append(f"{t['station']:>4d} {fmt(t['shoot_id'], 'd'):>5} {str(t['detected']):>8} "
                     f"{fmt(t['pick_error_mm'], '.2f'):>11} "
                     f"{fmt(t['cut']['error_mm'], '.2f'):>10} {'ok' if t['cut']['success'] else '-':>4} "
                     f"{fmt(t['cycle_time_s'], '.2f'):>7}  {t['note']}")
    m = report["metrics"]
    if row["count"] > 1:
        lines.append("")
        lines.append(f"{'tree':>4} {'seed':>5} {'targets':>7} {'cut ok':>6} {'in scope':>8} {'arrived s':>9}")
        for tr in row["trees"] + [{"tree": "row", "seed": "", "counts": row["totals"], "arrived_s": None}]:
            c = tr["counts"]
            lines.append(f"{tr['tree']:>4} {tr['seed']:>5} {c['targets']:>7} {c['cuts_successful']:>6} "
                         f"{c['in_scope_shoots']:>8} {fmt(tr['arrived_s'], '.1f'):>9}")
    lines.append("")
    lines.append(f"{'metric':<28} {'episode':>10} {'Li et al. 2024':>15}")
    for name, ours, ref in comparison_rows(m):
        lines.append(f"{name:<28} {ours:>10} {ref:>15}")
    pck = m["pck"]
    lines.append("PCK@2/5/10/20 mm: " + " / ".join(fmt(pck[k], ".3f") for k in ("2", "5", "10", "20"))
                 + f"   OKS mean {fmt(m['oks_mean'], '.3f')}   median pick error {fmt(m['pick_error_mm_median'], '.2f')} mm"
                 + f"   arm-tree contacts {m['arm_tree_contacts']}")
    tm = report["timing"]
    lines.append(f"simulated {tm['sim_s']:.1f} s in {tm['wall_s']:.1f} s wall")
    return "\n".join(lines)


@contextlib.contextmanager
def torch_threads(threads: int | None):
    """Torch's intra-op thread count set to `threads` for the block and restored after it (None: untouched, and
    torch not imported: the oracle never needs it)."""
    if threads is None:
        yield
        return
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def run(args: argparse.Namespace) -> int:
    """Validate, simulate, write, summarise."""
    from tqdm import tqdm

    from harvest.cli import version
    from harvest.episode import run_episode
    from harvest.output import staged_output
    from harvest.recorder import EpisodeRecorder
    from harvest.report import build_report, unstable_report, write_report

    cfg = build_episode_config(args)
    if not 1 <= args.threads <= MAX_THREADS:
        raise ConfigError("--threads", args.threads, f"must be an integer in [1, {MAX_THREADS}]")
    out = Path(args.out)
    bar = tqdm(total=cfg.targets * cfg.scene.row.count, desc="episode", unit="target", disable=not sys.stderr.isatty())

    def progress(state: str, info: dict) -> None:
        if state == "target":
            bar.update(1)
            bar.set_postfix(shoot=info["shoot_id"], cut="ok" if info["cut_success"] else "miss")
        else:
            bar.set_description(state)

    t0 = time.perf_counter()
    with staged_output(out, EPISODE_OUTPUTS, args.overwrite) as build:  # an interrupted run leaves `out` as it was
        recorder = None if args.no_rrd else EpisodeRecorder(build / "episode.rrd",
                                                            recording_id=f"episode-{cfg.scene.seed}")
        unstable: SimulationError | None
        try:
            with torch_threads(args.threads if cfg.detector == "ecs-tea" else None):
                result = run_episode(cfg, recorder, progress)
        except SimulationError as exc:  # a report that says so (never a success), the partial .rrd, exit 2
            write_report(build / "report.json", unstable_report(cfg, exc, version()))
            unstable = exc
        else:
            unstable = None
        finally:
            bar.close()
            if recorder is not None:
                recorder.close()
        if unstable is None:
            report = build_report(result, version())
            write_report(build / "report.json", report)
    if unstable is not None:
        raise SimulationError(f"{unstable} (report.json in {out} says so; no target counts as harvested)")
    print(summary_table(report))
    print(f"wrote {out / 'report.json'}" + ("" if args.no_rrd else f" and {out / 'episode.rrd'}")
          + f" ({time.perf_counter() - t0:.1f} s)")
    return 0
