"""Simulator speed, new path against the previous one, side by side in one run (interleaved, so both see the
same machine load): physics with wind, apply_wind at 1x/2x/4x the twigs, the impact substeps' per-step check (on
against off), and the RGB-D capture.

Previous paths, kept here for the comparison only:
  physics  drag recomputed every 2 ms step (gusts in double-precision cosines) and summed into the bodies by a
           dense bodies x elements matrix;
  capture  the colour pass, then MuJoCo's depth mode and segmentation mode as two more rasterisations, the noise
           model, and the ground truth of every frame computed at capture.
The new capture reads its ground truth too (the figure includes it), so the ratio is like for like.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_sim.py [--steps 500] [--rounds 5] [--frames 12]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import sim  # noqa: F401  # isort: skip  (MUJOCO_GL before mujoco)

import mujoco
import numpy as np

from sim.appearance import LightingConfig
from sim.scene import Frame, Scene, SceneConfig
from sim.tree import TreeConfig
from sim.wind import WindConfig, cross


def dense_scatter(scene: Scene) -> np.ndarray:
    """The previous per-body sum: a (bodies, elements) 0/1 matrix."""
    S = np.zeros((len(scene._drag_bodies), len(scene.drag_body)))
    S[scene._drag_slot, np.arange(len(scene.drag_body))] = 1.0
    return S


def apply_wind_dense(scene: Scene, S: np.ndarray) -> None:
    d = scene.data
    centre, _, F = scene.drag_element_forces()
    torque = cross(centre - d.xipos[scene.drag_body], F)
    d.xfrc_applied[scene._drag_bodies] = S @ np.concatenate([F, torque], axis=1)


def velocity_previous(field, points: np.ndarray, t: float) -> np.ndarray:
    """The gust field as it was evaluated before: double-precision cosines of the full phase."""
    arg = points @ field.k.T - field.omega[None, :] * t + field.phi[None, :]
    return field.mean[None, :] + (np.cos(arg) * field.a[None, :]) @ field.c


def step_previous(scene: Scene, S: np.ndarray, n: int) -> None:
    """Drag every step, dense sum, previous gust evaluation (the watchdog as before)."""
    d = scene.data
    field = scene.wind
    field.velocity = lambda p, t: velocity_previous(field, p, t)  # this instance only, for this call
    try:
        for _ in range(n):
            apply_wind_dense(scene, S)
            mujoco.mj_step(scene.model, d)
            if not np.isfinite(d.qpos).all():
                raise RuntimeError("unstable")
    finally:
        del field.velocity


def capture_previous(scene: Scene) -> Frame:
    """Colour pass, MuJoCo depth mode and segmentation mode (two more rasterisations), noise, ground truth now."""
    r = scene.renderer
    opt = scene._scene_option
    r.update_scene(scene.data, camera=scene.cam_id, scene_option=opt)
    rgb = r.render().copy()
    r.enable_depth_rendering()
    r.update_scene(scene.data, camera=scene.cam_id, scene_option=opt)
    depth = r.render().copy()
    r.disable_depth_rendering()
    r.enable_segmentation_rendering()
    r.update_scene(scene.data, camera=scene.cam_id, scene_option=opt)
    seg = r.render().copy()
    r.disable_segmentation_rendering()
    geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    far = scene.model.vis.map.zfar * scene.model.stat.extent
    depth_m = np.where((geom >= 0) & (depth < 0.999 * far), depth, np.float32(np.inf)).astype(np.float32)
    seg_shoot = np.where(geom >= 0, scene.geom_shoot[np.maximum(geom, 0)], -1).astype(np.int32)
    cam = scene.config.camera
    rad = np.where(geom >= 0, scene.geom_thin_radius[np.maximum(geom, 0)], np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        thin_px = np.where(np.isfinite(rad), 2 * rad * cam.depth_focal_px / depth_m, np.inf)
    z16 = scene.noise.apply(depth_m, thin_px)
    from sim.camera import camera_pose
    T = camera_pose(scene.data, scene.cam_id)
    f = Frame(t=scene.time, rgb=rgb, depth_z16=z16, depth_ideal_m=depth_m, seg_shoot=seg_shoot, T_world_camera=T)
    f.truth = scene.truth(T, seg_shoot, depth_m)
    return f


def capture_new(scene: Scene, shadows: bool | None = None) -> Frame:
    f = scene.capture(shadows=shadows)
    _ = f.truth  # ground truth included in the figure
    return f


def apply_wind_cost(sc: Scene, S: np.ndarray, n: int, rounds: int) -> dict[str, float]:
    """Seconds for n apply_wind calls, each at a gust sample (the field evaluated too): new against previous."""
    def new():
        for _ in range(n):
            sc._wind_u = None
            sc.apply_wind()

    def dense():
        field = sc.wind
        field.velocity = lambda p, t: velocity_previous(field, p, t)
        try:
            for _ in range(n):
                sc._wind_u = None
                apply_wind_dense(sc, S)
        finally:
            del field.velocity

    return interleaved({"new": new, "dense": dense}, rounds)


def interleaved(fns: dict, rounds: int) -> dict[str, float]:
    """Median seconds per call of each function, called in turn `rounds` times."""
    times = {k: [] for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def scaled_scene(factor: int) -> Scene:
    """factor x the default tree's twigs (all round the canopy, closer together)."""
    tree = TreeConfig(n_shoots=14 * factor, sector_deg=360.0, min_shoot_spacing_m=0.1 / factor, n_static_twigs=0)
    return Scene(SceneConfig(tree=tree, wind=WindConfig(mean_speed_mps=3.0), background=False))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=500, help="physics steps per round")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (physics)")
    ap.add_argument("--frames", type=int, default=12, help="frames per capture variant")
    args = ap.parse_args()

    scene = Scene(SceneConfig(wind=WindConfig(mean_speed_mps=3.0)))
    S = dense_scatter(scene)
    scene.advance(0.2)
    print(f"default scene: nv={scene.model.nv}, drag elements={len(scene.drag_body)}, bodies with drag="
          f"{len(scene._drag_bodies)}, dt={scene.model.opt.timestep * 1e3:g} ms, wind 3 m/s gusty, "
          f"gust field {scene.config.wind.field_rate_hz:g} Hz")

    def mujoco_only():
        for _ in range(args.steps):
            mujoco.mj_step(scene.model, scene.data)

    t = interleaved({"previous": lambda: step_previous(scene, S, args.steps),
                     "new": lambda: scene.step(args.steps), "mj_step only": mujoco_only}, args.rounds)
    us = {k: v / args.steps * 1e6 for k, v in t.items()}
    print(f"physics with wind, per step: previous {us['previous']:.0f} us, new {us['new']:.0f} us "
          f"(MuJoCo alone {us['mj_step only']:.0f} us) -> new is {us['previous'] / us['new']:.2f}x faster; "
          f"real-time factor new {scene.model.opt.timestep * 1e6 / us['new']:.1f}")

    # Impact substeps (session 26): their per-step check of the tree's speeds, on against off, on sway (no split)
    plain = Scene(dataclasses.replace(scene.config, substep_speed_rad_s=0.0))
    plain.advance(0.2)
    t = interleaved({"on": lambda: scene.step(args.steps), "off": lambda: plain.step(args.steps)}, args.rounds)
    on_us, off_us = t["on"] / args.steps * 1e6, t["off"] / args.steps * 1e6
    print(f"impact substeps' check, per step in sway: on {on_us:.0f} us, off {off_us:.0f} us -> {on_us / off_us:.3f}x "
          f"(steps split: {scene.substeps_taken} substeps on)")
    plain.close()

    print("apply_wind per call at a gust sample, 1x / 2x / 4x twigs (sum by index vs the previous dense matrix and "
          "gust evaluation):")
    base = None
    for factor in (1, 2, 4):
        sc = scaled_scene(factor)
        Sd = dense_scatter(sc)
        sc.advance(0.05)
        n = 200
        tt = apply_wind_cost(sc, Sd, n, args.rounds)
        new_us, dense_us = tt["new"] / n * 1e6, tt["dense"] / n * 1e6
        base = base or (new_us, dense_us)
        print(f"  {factor}x ({len(sc.drag_body)} elements, {len(sc._drag_bodies)} bodies): new {new_us:.0f} us "
              f"({new_us / base[0]:.2f}x the 1x), dense {dense_us:.0f} us ({dense_us / base[1]:.2f}x the 1x)")
        sc.close()

    small = Scene(dataclasses.replace(scene.config, lighting=LightingConfig(shadow_size_px=512)))
    for sc in (scene, small):
        sc.aim_at(sc.keypoints_world()[sc.nearest_shoot(), -1], 0.4)
        capture_previous(sc)
        capture_new(sc)
    print(f"capture at {scene.config.camera.resolution} (RGB + depth + segmentation + noise + ground truth), "
          f"median of {args.frames}:")
    t = interleaved({"previous": lambda: capture_previous(scene),
                     "new": lambda: capture_new(scene),
                     "new, 512 px shadow map": lambda: capture_new(small),
                     "new, no shadows (geometry only)": lambda: capture_new(scene, shadows=False)}, args.frames)
    for k, v in t.items():
        print(f"  {k:34s} {v * 1e3:6.0f} ms  {t['previous'] / v:.2f}x the previous")
    scene.close()
    small.close()


if __name__ == "__main__":
    main()
