"""episode.rrd: a rerun recording of an episode on the simulated-time timeline `sim_time`.

Entities (docs/harvest.md lists them with their archetypes):

    world/tree                 LineStrips3D, static: tree capsules at the start (logged once)
    world/arm                  LineStrips3D: the arm's joint chain, every control tick
    world/cutter_path          LineStrips3D: the cutter's path so far, every control tick
    world/camera               Transform3D (pose) + Pinhole (K, column-major in the store)
    world/camera/rgb           EncodedImage (JPEG)
    world/camera/depth         EncodedDepthImage (PNG16, meter = 1/depth unit)
    world/camera/detections    Points2D with keypoint ids under the static AnnotationContext (skeleton)
    world/camera/boxes         Boxes2D of the detections
    world/camera/tracks        LineStrips2D: tracked keypoint trails over the observation window
    world/keypoints/fused      Points3D: fused 3D keypoints (keypoint ids, same annotation context)
    world/keypoints/truth      Points3D: ground truth at the same instant
    world/keypoints/error      LineStrips3D: fused -> truth error lines
    world/cuts                 Points3D: cutter position at each cut instant
    metrics/pick_error_mm, metrics/fusion_sigma_mm, metrics/cut_error_mm, metrics/wind_speed_mps   Scalars
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr

from perception import d435
from perception.rrd import (
    SHOOT_CLASS,
    annotation_context,
    log_camera_frame,
    log_detections,
    open_recording,
)
from sim.keypoints import KEYPOINT_NAMES, PICK_INDEX


class EpisodeRecorder:
    """Writes an episode to an .rrd file (deterministic: no log_time column)."""

    def __init__(self, path: Path, recording_id: str = "teasim-episode", jpeg_quality: int = 90,
                 tick_every: int = 1) -> None:
        self.path = Path(path)
        self._partial = self.path.with_name(f".{self.path.name}.partial")
        self.rec = open_recording(self._partial, recording_id)  # renamed into place by close()
        self.jpeg_quality = jpeg_quality
        self.tick_every = tick_every
        self._ticks = 0
        self._cutter_path: list[np.ndarray] = []
        self._wind_point = np.zeros(3)

    def _time(self, t: float) -> None:
        self.rec.set_time("sim_time", duration=float(t))

    # ------------------------------------------------------------------ static
    def static(self, scene, intr) -> None:
        m, d = scene.model, scene.data
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("world/camera", annotation_context(), static=True)
        self.rec.log("world/keypoints", annotation_context(), static=True)
        strips, radii = [], []
        for g in scene.tree_geom_ids:
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
                continue
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
            strips.append([d.geom_xpos[g] - axis, d.geom_xpos[g] + axis])
            radii.append(m.geom_size[g, 0])
        self.rec.log("world/tree", rr.LineStrips3D(np.array(strips), radii=np.array(radii),
                                                   colors=(120, 85, 50)), static=True)
        self._arm_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in scene.arm_desc.chain_bodies]
        shoots = scene.keypoints_world()[:, PICK_INDEX]
        self._wind_point = shoots.mean(axis=0)

    # ------------------------------------------------------------------ per tick
    def tick(self, scene) -> None:
        self._ticks += 1
        d = scene.data
        self._cutter_path.append(d.site_xpos[scene.cutter_site].copy())
        if self._ticks % self.tick_every:
            return
        self._time(scene.time)
        chain = np.vstack([d.xpos[self._arm_ids], d.site_xpos[scene.cutter_site][None]])
        self.rec.log("world/arm", rr.LineStrips3D([chain], radii=0.02, colors=(150, 170, 200)))
        self.rec.log("world/cutter_path", rr.LineStrips3D([np.array(self._cutter_path)], radii=0.002,
                                                          colors=(230, 60, 60)))
        self.rec.log("metrics/wind_speed_mps", rr.Scalars(scene.wind.speed_at(self._wind_point, scene.time)))

    # ------------------------------------------------------------------ frames
    def frame(self, frame, intr) -> None:
        self._time(frame.t)
        log_camera_frame(self.rec, "world/camera", frame.rgb, frame.depth_z16, intr, d435.DEPTH_UNITS_M, frame.T_world_camera,
                         self.jpeg_quality)

    def detections(self, dets) -> None:
        log_detections(self.rec, "world/camera", dets)

    # ------------------------------------------------------------------ localization
    def localization(self, loc, truth_world: np.ndarray, frames) -> None:
        self._time(frames[-1].t)
        if loc.detection is not None:
            self.detections([loc.detection])
            trails = [tr[np.isfinite(tr).all(axis=1)] for tr in loc.tracks_px]
            self.rec.log("world/camera/tracks", rr.LineStrips2D([t for t in trails if len(t) > 1] or [[[0, 0]]],
                                                                 colors=(250, 200, 40)))
        est = loc.keypoints_world
        ok = np.isfinite(est).all(axis=1) & np.isfinite(truth_world).all(axis=1)
        ids = np.arange(len(KEYPOINT_NAMES))
        self.rec.log("world/keypoints/fused", rr.Points3D(est[ok], keypoint_ids=ids[ok], class_ids=SHOOT_CLASS,
                                                          radii=0.002, colors=(40, 120, 250)))
        self.rec.log("world/keypoints/truth", rr.Points3D(truth_world[np.isfinite(truth_world).all(axis=1)],
                                                          keypoint_ids=ids[np.isfinite(truth_world).all(axis=1)],
                                                          class_ids=SHOOT_CLASS, radii=0.002,
                                                          colors=(60, 220, 60)))
        self.rec.log("world/keypoints/error", rr.LineStrips3D(np.stack([est[ok], truth_world[ok]], axis=1),
                                                              colors=(250, 60, 60)))
        pick_err = float(np.linalg.norm(est[PICK_INDEX] - truth_world[PICK_INDEX]) * 1000)
        if np.isfinite(pick_err):
            self.rec.log("metrics/pick_error_mm", rr.Scalars(pick_err))
        sigma = loc.sigma_m[PICK_INDEX]
        if np.isfinite(sigma):
            self.rec.log("metrics/fusion_sigma_mm", rr.Scalars(float(sigma) * 1000))

    def cut(self, scene, result) -> None:
        self._time(scene.time)
        self.rec.log("world/cuts", rr.Points3D(scene.data.site_xpos[scene.cutter_site][None], radii=0.005,
                                               colors=(40, 220, 60) if result.cut_success else (230, 30, 30)))
        if np.isfinite(result.cut_error_mm):
            self.rec.log("metrics/cut_error_mm", rr.Scalars(result.cut_error_mm))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self._partial, self.path)
