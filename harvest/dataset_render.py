"""Domain-randomised keypoint datasets rendered from freshly generated tea trees.

    for view in render_views(RenderConfig(images=100, seed=0)):
        view.sample      # perception.data Sample: RGB image, one Instance per visible shoot
        view.frame       # the Frame it came from (seg_shoot, depth, truth) for checks
    summary = render_dataset(RenderConfig(images=100, seed=0), "runs/ds")   # COCO + YOLO-pose

Every `images_per_tree` images a new tree (and lighting rig) is generated. Each image draws its
own view from a generator keyed to (seed, image index): a free D435i colour camera 0.3-2 m from
a random shoot, 1.5-2.5 m above ground, from within +-azimuth of the shoot-bearing side, aimed
with jitter and rolled; the sim is advanced a random time so the wind phase differs; sun
direction and intensity (with backlit and shaded draws), ambient and headlight; a multiplicative
colour jitter of bud, young-leaf and mature-leaf materials; an optional occluder (a leaf-textured
plate or a bark-textured branch) between camera and shoot; optional depth-based fog composited
from the rendered planar depth (MuJoCo's own fog is not drawn by this renderer).

Labels come from the simulator's ground truth (sim.ground_truth): a shoot is labelled when it
has at least one keypoint with visibility > 0 and a box of at least `min_box_side_px` on each
side; keypoints with visibility 0 (outside the image or occluded) are stored as zeros.
The same config gives the same images and byte-identical labels.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

import sim  # noqa: F401  (MUJOCO_GL)
from perception.checks import (
    Checked,
    Number,
    Text,
    fraction,
    integer,
    non_negative,
    pair,
    spec,
)
from sim.scene import Frame, Scene, SceneConfig

if TYPE_CHECKING:
    from perception.data.sample import Sample

OCCLUDER_GEOM = "occluder_geom"
PARKED = np.array([0.0, 0.0, -5.0])
JITTERED_MATERIALS = ("mat_young", "mat_mature", "mat_bud")
# Narrower shoots are not labelled: a few leaf pixels no annotator can tell apart as one bud, three leaves.
MIN_BOX_SIDE_PX = 12.0
MAX_IMAGES = 1_000_000  # about three days of rendering on two cores


@dataclass(frozen=True)
class RenderConfig(Checked):
    """How many views, from which trees, and the randomisation ranges of each view."""

    images: int = spec(100, integer(1, MAX_IMAGES), "images to render")
    seed: int = spec(0, integer(0), "dataset seed (trees, views, randomisation)")
    resolution: str = spec("640x480", Text(), "image size WxH")
    images_per_tree: int = spec(25, integer(1), "views rendered per tree")
    n_shoots: tuple[int, int] = spec((8, 14), pair(1, 200, integer=True), "shoots per tree (range)")
    distance_m: tuple[float, float] = spec((0.3, 1.2), pair(0.05, 10.0, "m"),
                                           "camera to the aimed shoot, log-uniform: the wrist camera's range")
    camera_height_m: tuple[float, float] = spec((1.5, 2.5), pair(0.1, 10.0, "m"), "camera height range")
    azimuth_deg: float = spec(75.0, Number(0.0, 180.0, unit="deg"), "camera azimuth about the tree axis: facing +- this")
    roll_deg: float = spec(20.0, Number(0.0, 180.0, unit="deg"), "camera roll range +-")
    aim_jitter_fraction: float = spec(0.5, fraction(), "aim point offset, as a fraction of the half field of view")
    wind_advance_s: tuple[float, float] = spec((0.02, 0.5), pair(0.0, 10.0, "s"), "wind simulated before a view")
    wind_speed_mps: tuple[float, float] = spec((0.5, 4.0), pair(0.0, 25.0, "m/s"), "mean wind speed range")
    sun_elevation_deg: tuple[float, float] = spec((10.0, 80.0), pair(0.0, 90.0, "deg"), "sun elevation range")
    sun_intensity: tuple[float, float] = spec((0.45, 1.1), pair(0.0, 3.0), "sun intensity range")
    backlight_probability: float = spec(0.2, fraction(), "share of views with the sun behind the canopy")
    shade_probability: float = spec(0.2, fraction(), "share of views in shade")
    shade_intensity: tuple[float, float] = spec((0.05, 0.3), pair(0.0, 3.0), "sun intensity range in shade")
    ambient: tuple[float, float] = spec((0.12, 0.45), pair(0.0, 1.0), "ambient light range")
    headlight: tuple[float, float] = spec((0.1, 0.4), pair(0.0, 1.0), "headlight range")
    colour_jitter: float = spec(0.15, fraction(), "per-channel std of the material colour multipliers")
    fog_probability: float = spec(0.15, fraction(), "share of views with fog")
    fog_visibility_m: tuple[float, float] = spec((4.0, 25.0), pair(0.1, 1e4, "m"),
                                                 "meteorological visibility, beta = 3.912 / V")
    occluder_probability: float = spec(0.35, fraction(), "share of views with a foreground occluder")
    branch_occluder_fraction: float = spec(0.4, fraction(), "share of occluders that are branches")
    min_box_side_px: float = spec(MIN_BOX_SIDE_PX, non_negative("px"), "narrower shoots are not labelled")


@dataclass
class View:
    """One rendered, labelled image and what produced it."""

    index: int
    tree_seed: int
    sample: Sample
    frame: Frame
    params: dict
    render_s: float  # scene building, physics and rendering
    label_s: float  # ground truth and labels


def tree_seed(config: RenderConfig, tree_index: int) -> int:
    """The SceneConfig seed of the tree_index-th tree of a dataset."""
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, tree_index, 0x7EE]))
    return int(rng.integers(0, 2**31 - 1))


def scene_config(config: RenderConfig, tree_index: int) -> SceneConfig:
    """The scene (tree, wind, lighting rig) of one tree of the dataset: ideal depth, random shoot count and wind."""
    seed = tree_seed(config, tree_index)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CE]))
    base = SceneConfig().with_seed(seed)
    return dataclasses.replace(
        base,
        tree=dataclasses.replace(base.tree, n_shoots=int(rng.integers(config.n_shoots[0], config.n_shoots[1] + 1))),
        wind=dataclasses.replace(base.wind, mean_speed_mps=float(rng.uniform(*config.wind_speed_mps))),
        camera=dataclasses.replace(base.camera, resolution=config.resolution, noise="ideal"),
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


class _Randomiser:
    """Applies one view's draws to a scene; remembers the scene's base materials."""

    def __init__(self, scene: Scene, config: RenderConfig) -> None:
        self.scene, self.config = scene, config
        m = scene.model
        self.base_rgba = m.mat_rgba.copy()
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_MATERIAL, i) or "" for i in range(m.nmat)]
        self.jittered = np.array([i for i, n in enumerate(names) if n.startswith(JITTERED_MATERIALS)])
        self.occ_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, OCCLUDER_GEOM)
        self.mat_leaf = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, "mat_mature0")
        self.mat_bark = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, "mat_bark")
        self.half_fov = math.radians(scene.intrinsics.fovy_deg) / 2

    def camera(self, rng: np.random.Generator) -> dict:
        """Draw and place the free camera; returns the draws."""
        c, s = self.config, self.scene
        kw = s.keypoints_world()
        shoot = int(rng.integers(len(kw)))
        target = kw[shoot].mean(axis=0)
        height = float(rng.uniform(*c.camera_height_m))
        dz = height - target[2]
        lo = max(c.distance_m[0], abs(dz) * 1.05 + 0.05)
        hi = max(lo, c.distance_m[1])
        dist = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        horiz = math.sqrt(max(dist**2 - dz**2, 1e-4))
        facing = math.radians(s.config.tree.facing_deg)
        # Azimuth about the shoot, around the outward direction of the shoot from the trunk axis.
        out = math.atan2(target[1], target[0]) if np.hypot(target[0], target[1]) > 0.1 else facing
        az = 0.5 * (out + facing) + math.radians(rng.uniform(-c.azimuth_deg, c.azimuth_deg))
        pos = target + np.array([horiz * math.cos(az), horiz * math.sin(az), dz])
        # Aim off the shoot so it lands anywhere in the frame, not only at the centre.
        fwd = _unit(target - pos)
        side = _unit(np.cross(fwd, [0.0, 0.0, 1.0]))
        up = np.cross(side, fwd)
        j = c.aim_jitter_fraction * math.tan(self.half_fov) * dist
        look = target + side * rng.uniform(-j, j) * 1.3 + up * rng.uniform(-j, j)
        roll = math.radians(rng.uniform(-c.roll_deg, c.roll_deg))
        s.place_free_camera(pos, look, roll)
        return {"shoot": shoot, "distance_m": dist, "camera_pos_m": pos.round(4).tolist(), "roll_rad": roll}

    def lighting(self, rng: np.random.Generator, cam_pos: np.ndarray, target: np.ndarray) -> dict:
        """Sun direction and intensity (backlit / shaded draws), ambient and headlight."""
        c, m = self.config, self.scene.model
        el = math.radians(rng.uniform(*c.sun_elevation_deg))
        mode = "sun"
        u = rng.random()
        if u < c.backlight_probability:  # sun behind the shoot, shining towards the camera
            mode = "backlight"
            to_cam = cam_pos - target
            az = math.atan2(to_cam[1], to_cam[0]) + math.radians(rng.uniform(-30, 30))
        else:
            az = rng.uniform(-math.pi, math.pi)
            if u < c.backlight_probability + c.shade_probability:
                mode = "shade"
        intensity = rng.uniform(*(c.shade_intensity if mode == "shade" else c.sun_intensity))
        if mode == "backlight":  # light travels from behind the shoot towards the camera
            d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
        else:  # sun at azimuth az, elevation el
            d = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        tint = np.array([1.0, rng.uniform(0.92, 1.0), rng.uniform(0.8, 1.0)])
        m.light_dir[0] = d
        m.light_pos[0] = target - 4.0 * d
        m.light_diffuse[0] = intensity * tint
        amb = rng.uniform(*c.ambient)
        m.vis.headlight.ambient[:] = amb
        m.vis.headlight.diffuse[:] = rng.uniform(*c.headlight)
        return {"light": mode, "sun_intensity": float(intensity), "ambient": float(amb)}

    def colours(self, rng: np.random.Generator) -> None:
        """Multiplicative colour jitter of bud and leaf materials around their base colour."""
        m = self.scene.model
        m.mat_rgba[:] = self.base_rgba
        k = len(self.jittered)
        gain = rng.uniform(0.8, 1.0, size=(k, 1)) * np.clip(rng.normal(1.0, self.config.colour_jitter, (k, 3)), 0.5, 1.2)
        m.mat_rgba[self.jittered, :3] = np.clip(self.base_rgba[self.jittered, :3] * gain, 0.0, 1.0)

    def occluder(self, rng: np.random.Generator, cam_pos: np.ndarray, target: np.ndarray) -> str:
        """Maybe put a leaf plate or a branch between the camera and the aimed shoot."""
        c, s, m = self.config, self.scene, self.scene.model
        if rng.random() >= c.occluder_probability:
            s.place_occluder(PARKED, np.array([0.0, 0.0, 1.0]))
            return "none"
        ray = target - cam_pos
        dist = float(np.linalg.norm(ray))
        f = rng.uniform(0.3, 0.8)
        side = _unit(np.cross(ray, [0.0, 0.0, 1.0]))
        up = np.cross(side, _unit(ray))
        spread = 0.05 * dist * f + 0.01
        pos = cam_pos + f * ray + side * rng.normal(0, spread) + up * rng.normal(0, spread)
        normal = -_unit(ray) + rng.normal(0, 0.35, 3)
        if rng.random() < c.branch_occluder_fraction:
            kind = "branch"
            r = rng.uniform(0.004, 0.012)
            m.geom_size[self.occ_geom] = [r, rng.uniform(0.08, 0.25), r]
            m.geom_matid[self.occ_geom] = self.mat_bark
        else:
            kind = "leaf"
            m.geom_size[self.occ_geom] = [rng.uniform(0.02, 0.06), rng.uniform(0.012, 0.035), 0.001]
            m.geom_matid[self.occ_geom] = self.mat_leaf
        s.place_occluder(pos, normal)
        return kind


def add_fog(rgb: np.ndarray, depth_m: np.ndarray, visibility_m: float, airlight: np.ndarray) -> np.ndarray:
    """Koschmieder fog from planar depth: I = J t + A (1 - t), t = exp(-3.912 z / V); background gets A."""
    beta = 3.912 / visibility_m
    t = np.exp(-beta * np.where(np.isfinite(depth_m), depth_m, 1e6))[..., None]
    out = rgb.astype(np.float32) * t + airlight[None, None, :] * (1.0 - t)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def labelled_shoots(frame: Frame, min_box_side_px: float = MIN_BOX_SIDE_PX) -> list[int]:
    """Indices of the shoots a frame labels: a box of min_box_side_px or more and a keypoint with v > 0."""
    truth = frame.scored_truth()
    out = []
    for s in range(len(truth.ids)):
        box, vis = truth.bbox_px[s], truth.visibility[s]
        if np.isnan(box).any() or not (vis > 0).any():
            continue
        if box[2] - box[0] >= min_box_side_px and box[3] - box[1] >= min_box_side_px:
            out.append(s)
    return out


def frame_instances(frame: Frame, min_box_side_px: float = MIN_BOX_SIDE_PX) -> tuple:
    """One perception.data Instance per labelled shoot (labelled_shoots order); area_px = its rendered pixels."""
    from perception.data.sample import Instance

    truth = frame.scored_truth()
    areas = np.bincount(frame.seg_shoot[frame.seg_shoot >= 0].ravel(), minlength=len(truth.ids))
    out = []
    for s in labelled_shoots(frame, min_box_side_px):
        vis = truth.visibility[s]
        kpts = np.where((vis > 0)[:, None], truth.keypoints_px[s], 0.0)
        out.append(Instance(truth.bbox_px[s], kpts, vis, float(areas[s])))
    return tuple(out)


def render_views(config: RenderConfig) -> Iterator[View]:
    """Render and label config.images views, a new tree every config.images_per_tree images."""
    from perception.data.sample import Sample

    scene: Scene | None = None
    rand: _Randomiser | None = None
    try:
        for index in range(config.images):
            t0 = time.perf_counter()
            tree_index = index // config.images_per_tree
            if scene is None or index % config.images_per_tree == 0:
                if scene is not None:
                    scene.close()
                scene = Scene(scene_config(config, tree_index))
                rand = _Randomiser(scene, config)
            assert scene is not None and rand is not None  # the first index starts a tree
            rng = np.random.default_rng(np.random.SeedSequence([config.seed, index, 0x1EA]))
            scene.advance(float(rng.uniform(*config.wind_advance_s)))
            params = rand.camera(rng)
            cam_pos = np.array(params["camera_pos_m"])
            target = scene.keypoints_world()[params["shoot"]].mean(axis=0)
            params.update(rand.lighting(rng, cam_pos, target))
            rand.colours(rng)
            params["occluder"] = rand.occluder(rng, cam_pos, target)
            frame = scene.capture(ground_truth=False, camera="free")
            fog = rng.random() < config.fog_probability
            if fog:
                vis_m = float(math.exp(rng.uniform(*np.log(config.fog_visibility_m))))
                airlight = rng.uniform(175, 235) * np.array([1.0, rng.uniform(0.98, 1.02), rng.uniform(1.0, 1.06)])
                frame.rgb = add_fog(frame.rgb, frame.depth_ideal_m, vis_m, np.clip(airlight, 0, 255))
                params["fog_visibility_m"] = vis_m
            t1 = time.perf_counter()
            frame.truth = scene.truth(frame.T_world_camera, frame.seg_shoot, frame.depth_ideal_m)
            sample = Sample(frame.rgb, frame_instances(frame, config.min_box_side_px),
                            f"s{config.seed}_{index:06d}")
            t2 = time.perf_counter()
            yield View(index, scene.config.seed, sample, frame, params, t1 - t0, t2 - t1)
    finally:
        if scene is not None:
            scene.close()


def render_dataset(config: RenderConfig, out_dir: str | Path, splits=None, imgsz: int | None = None,
                   overwrite: bool = False, progress: bool = False, extra_files: dict[str, str] | None = None) -> dict:
    """Render config.images views into a COCO + YOLO-pose dataset folder (built beside it and swapped in
    when complete, with `extra_files` name -> text); returns the writer's summary plus timings."""
    from perception.data.splits import SplitConfig
    from perception.data.writer import DatasetWriter

    splits = splits or SplitConfig(seed=config.seed)
    render_s = label_s = write_s = 0.0
    views: Iterable[View] = render_views(config)
    if progress:
        from tqdm import tqdm

        views = tqdm(views, total=config.images, desc="rendering", unit="img")
    with DatasetWriter(out_dir, imgsz, splits, overwrite=overwrite) as writer:
        for view in views:
            t = time.perf_counter()
            writer.add(view.sample)
            write_s += time.perf_counter() - t
            render_s += view.render_s
            label_s += view.label_s
        for name, text in (extra_files or {}).items():
            writer.add_file(name, text)
    assert writer.summary is not None  # close() (the with block's exit) wrote it
    summary = dict(writer.summary)
    summary["timing_s"] = {"render": round(render_s, 3), "label": round(label_s, 3), "write": round(write_s, 3)}
    return summary
