"""Scene benchmark: physics real-time factor with wind, and emulated RGB-D frames per second.

The RGB-D rate (RGB + z16 depth with the D435i noise model + segmentation-based ground truth)
is measured side by side with MuJoCo rendering the same scene, same camera, RGB + depth only.

    .venv/bin/python bench/bench_scene.py [--seconds 5] [--frames 30]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sim  # noqa: F401  (MUJOCO_GL before mujoco)
from sim.scene import Scene, SceneConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds for the physics rate")
    ap.add_argument("--frames", type=int, default=30, help="frames per rendering variant")
    args = ap.parse_args()

    scene = Scene(SceneConfig())
    print(f"default scene: nv={scene.model.nv}, ngeom={scene.model.ngeom}, drag elements={len(scene.drag_body)}, "
          f"dt={scene.model.opt.timestep * 1000:.1f} ms, wind {scene.config.wind.mean_speed_mps} m/s gusty")
    t0 = time.perf_counter()
    scene.advance(args.seconds)
    wall = time.perf_counter() - t0
    print(f"physics + wind drag: {args.seconds:.1f} sim s in {wall:.2f} s wall -> real-time factor {args.seconds / wall:.2f}")

    t0 = time.perf_counter()
    scene.step(500)
    t_with = time.perf_counter() - t0
    import mujoco

    t0 = time.perf_counter()
    for _ in range(500):
        mujoco.mj_step(scene.model, scene.data)
    t_without = time.perf_counter() - t0
    print(f"  per step: {t_with / 500 * 1e6:.0f} us with wind drag, {t_without / 500 * 1e6:.0f} us MuJoCo alone")

    scene.aim_at(scene.keypoints_world()[scene.nearest_shoot(), -1], 0.4)
    r = scene.renderer
    scene.capture()  # warm up

    def plain() -> None:
        r.update_scene(scene.data, camera=scene.cam_id, scene_option=scene._scene_option)
        r.render()
        r.enable_depth_rendering()
        r.update_scene(scene.data, camera=scene.cam_id, scene_option=scene._scene_option)
        r.render()
        r.disable_depth_rendering()

    times = {"mujoco rgb+depth": [], "teasim rgb-d (noise + ground truth)": []}
    for _ in range(args.frames):  # interleaved so both see the same machine load
        scene.step(5)
        t0 = time.perf_counter()
        plain()
        times["mujoco rgb+depth"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        _ = scene.capture().truth  # ground truth is computed when read
        times["teasim rgb-d (noise + ground truth)"].append(time.perf_counter() - t0)
    res = scene.config.camera.resolution
    fps = {k: 1.0 / np.median(v) for k, v in times.items()}
    for k, v in fps.items():
        print(f"{k:40s} {v:6.1f} frames/s at {res} (median of {args.frames})")
    a, b = fps["teasim rgb-d (noise + ground truth)"], fps["mujoco rgb+depth"]
    print(f"ratio teasim / plain MuJoCo: {a / b:.2f} (the extra cost is the segmentation pass, noise and labels)")
    scene.close()


if __name__ == "__main__":
    main()
