"""`teasim localize`: the one localization pipeline on any frame source -> keypoints.json (and PCK/OKS with truth)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from sim.errors import ConfigError

SOURCES = ("recording:DIR | bag:PATH (.db3/.mcap folder) | realsense[:SERIAL] | realsense-file:FILE.db3 | "
           "sim[:SEED] (the live simulator)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `localize` subcommand."""
    p = sub.add_parser("localize", help="localize shoots' 3-D keypoints on a recording, a ROS 2 bag or a RealSense",
                       description="Split the source's frames into windows of N, detect shoots at each window's first "
                                   "frame, follow their keypoints, fuse depth (the episode's pipeline) and write "
                                   "keypoints.json: per window and shoot the 8 fused keypoints in the camera frame "
                                   "(and the world frame when the source has poses), sigma and valid frames. On a "
                                   "simulator recording the ground truth adds pick error, PCK and OKS.")
    p.add_argument("--source", required=True, help=SOURCES)
    p.add_argument("--detector", default="ecs-tea", help="ecs-tea (shipped weights; default) or oracle (recordings)")
    p.add_argument("--frames", type=int, default=10, metavar="N", help="window length in frames (default 10)")
    p.add_argument("--threshold-m", type=float, default=0.01, metavar="T", help="adaptive threshold T, m (0.01)")
    p.add_argument("--fusion", default=None, metavar="RULE", help="fusion rule (default: the pipeline's)")
    p.add_argument("--max-windows", type=int, default=None, metavar="W", help="stop after W windows (live cameras)")
    p.add_argument("--config", type=Path, default=None, help="sim source: scene TOML (default the built-in scene)")
    p.add_argument("--seconds", type=float, default=1.0, help="sim source: simulated seconds (default 1.0)")
    p.add_argument("--fps", type=float, default=90.0, help="sim source: frames per simulated second (default 90)")
    p.add_argument("--wind-speed", type=float, default=None, metavar="M_PER_S",
                   help="sim source: mean wind speed, m/s (default the scene's)")
    p.add_argument("--standoff-m", type=float, default=0.45, metavar="M",
                   help="sim source: camera distance to the aimed shoot, m (default 0.45)")
    p.add_argument("--out", type=Path, default=Path("runs/localize"), help="output folder (default runs/localize)")
    p.add_argument("--no-rrd", action="store_true", help="skip localize.rrd")
    p.add_argument("--overwrite", action="store_true", help="replace earlier keypoints.json / localize.rrd in --out")
    p.set_defaults(func=run)


def open_source(spec: str, args: argparse.Namespace | None = None):
    """(FrameSource, camera.json dict or None, has_truth) for a --source value."""
    from perception.sources.realsense import RealSenseSource
    from perception.sources.recording import RecordingSource
    from perception.sources.rosbag import BagSource

    kind, _, arg = spec.partition(":")
    if kind == "recording":
        if not Path(arg).is_dir():
            raise ConfigError("--source", spec, "no such recording folder")
        src = RecordingSource(arg, with_truth=True)
        return src, src.recording.camera, True
    if kind == "bag":
        return BagSource(arg), None, False
    if kind == "realsense":
        return RealSenseSource(arg or None), None, False
    if kind == "realsense-file":
        return RealSenseSource(playback=arg), None, False
    if kind == "sim":
        return _sim_source(spec, arg, args)
    raise ConfigError("--source", spec, f"must be one of {SOURCES}")


def _sim_source(spec: str, arg: str, args: argparse.Namespace | None):
    """The live simulator aimed at the nearest shoot (harvest.commands.scene's scene, seed and wind)."""
    from harvest.commands.scene import aimed_scene, build_config, check_capture
    from sim.frame_source import SimulatorSource

    if arg and not arg.isdigit():
        raise ConfigError("--source", spec, "sim:SEED needs a seed that is an integer >= 0")
    seconds, fps, standoff = (args.seconds, args.fps, args.standoff_m) if args else (1.0, 90.0, 0.45)
    check_capture(seconds, fps, standoff)
    cfg_args = argparse.Namespace(config=getattr(args, "config", None), seed=int(arg or 0),
                                  wind_speed=getattr(args, "wind_speed", None))
    scene, _ = aimed_scene(build_config(cfg_args), None, standoff)
    source = SimulatorSource(scene, seconds, fps, with_truth=True)
    return source, source.camera_json, True


def run(args: argparse.Namespace) -> int:
    """Validate, localize window by window, write keypoints.json."""
    import dataclasses

    from harvest.commands.episode import MAX_FRAMES
    from harvest.output import staged_output
    from perception.localize import make_detector
    from perception.localize_rrd import LocalizeRecorder
    from perception.pipeline import LocalizeConfig
    from sim.recording import write_json_atomic

    if not 1 <= args.frames <= MAX_FRAMES:
        raise ConfigError("--frames", args.frames, f"N must be an integer in [1, {MAX_FRAMES}]")
    if not (math.isfinite(args.threshold_m) and args.threshold_m >= 0):
        raise ConfigError("--threshold-m", args.threshold_m, "must be a finite number >= 0 (metres)")
    if args.max_windows is not None and args.max_windows < 1:
        raise ConfigError("--max-windows", args.max_windows, "must be an integer >= 1")
    try:
        config = LocalizeConfig(frames=args.frames, threshold_m=args.threshold_m)
        if args.fusion:
            config = dataclasses.replace(config, rule=args.fusion)
    except ConfigError as exc:
        raise ConfigError("--fusion" if args.fusion else "--frames", exc.value, str(exc)) from None
    source, camera_json, has_truth = open_source(args.source, args)
    if args.detector == "oracle" and not has_truth:
        raise ConfigError("--detector", "oracle", "needs ground truth: only recording:DIR and sim sources have it")
    detector = make_detector(args.detector)
    t0 = time.perf_counter()
    outputs = ("keypoints.json",) if args.no_rrd else ("keypoints.json", "localize.rrd")
    with staged_output(args.out, outputs, args.overwrite) as build:
        recorder = None if args.no_rrd else LocalizeRecorder(build / "localize.rrd")
        try:
            report = _localize(args, source, camera_json, has_truth, detector, config, recorder)
        except BaseException:
            if recorder is not None:
                recorder.discard()
            raise
        if recorder is not None:
            recorder.close()
        write_json_atomic(build / "keypoints.json", report)
    n = sum(len(w["shoots"]) for w in report["windows"])
    print(f"{len(report['windows'])} windows, {n} shoot estimates -> {args.out / 'keypoints.json'}"
          + ("" if args.no_rrd else " and localize.rrd")
          + f" ({time.perf_counter() - t0:.1f} s)" + (f"; {report['metrics']}" if has_truth else ""), file=sys.stderr)
    return 0


def _localize(args, source, camera_json, has_truth, detector, config, recorder) -> dict:
    """Localize window by window; the keypoints.json report (NaN as null)."""
    import numpy as np

    from perception.localize_frames import camera_model, localize_window, score_against_truth, windows
    from perception.metrics3d import pck

    out_windows, errors, oks_values = [], [], []
    camera = None
    for win in windows(source, args.frames, args.max_windows):
        camera = camera or camera_model(win, camera_json)
        res = localize_window(win, detector, config, camera)
        cam_pts, f = res.camera_points(), res.fused
        entry: dict[str, Any] = {"t_s": round(res.t_s, 6), "frame_meta": {k: v for k, v in win[-1].meta.items() if k == "index"},
                 "shoots": []}
        scored, truth_cam, pick_errors = None, None, []
        if has_truth:
            truth = np.array([s["keypoints_world"] for s in win[-1].meta["shoots"]], float).reshape(-1, 8, 3)
            scored = score_against_truth(res, truth)["matches"]
            if res.T_world_camera is not None:
                T_cw = np.linalg.inv(res.T_world_camera)
                truth_cam = truth @ T_cw[:3, :3].T + T_cw[:3, 3]
        for s, det in enumerate(res.detections):
            shoot = {"score": round(float(det.score), 4),
                     "keypoints_camera_m": np.round(cam_pts[s], 7).tolist(),
                     "keypoints_world_m": None if res.T_world_camera is None else np.round(f.world[s], 7).tolist(),
                     "sigma_m": np.round(f.sigma_m[s], 7).tolist(), "valid_frames": f.n_used[s].astype(int).tolist(),
                     "status": [str(x) for x in f.status_names()[s]]}
            if scored is not None:
                m = scored[s]
                shoot["truth"] = None if m is None else {
                    "pick_error_mm": round(float(m["errors_mm"][7]), 3), "oks": round(m["oks"], 4),
                    "errors_mm": np.round(m["errors_mm"], 3).tolist()}
                if m is not None:
                    errors.append(m["errors_mm"])
                    oks_values.append(m["oks"])
                    pick_errors.append(float(m["errors_mm"][7]))
            entry["shoots"].append(shoot)
        out_windows.append(entry)
        if recorder is not None:
            recorder.window(win[-1], res, truth_cam, pick_errors)
    if not out_windows:
        raise ConfigError("--source", args.source, f"gave fewer than {args.frames} frames: no window to localize")
    report = {"source": args.source, "detector": args.detector, "frames": args.frames, "fusion": config.rule,
              "windows": out_windows}
    if has_truth:
        e = np.array(errors, float).reshape(-1, 8)
        report["metrics"] = {"matched_shoots": len(e),
                             "pick_pck_5_10mm": [float(x) for x in pck(np.nan_to_num(e[:, 7], nan=np.inf), [5, 10])]
                             if len(e) else None,
                             "pick_error_mm_median": float(np.nanmedian(e[:, 7])) if np.isfinite(e[:, 7]).any() else None,
                             "oks_mean": float(np.mean(oks_values)) if oks_values else None}
    return _finite(report)


def _finite(obj):
    """NaN and inf as JSON null, recursively."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
