"""The scene: tree + wind + arm + D435i-like wrist camera, built from one `SceneConfig`.

    scene = Scene(SceneConfig().with_seed(3))
    scene.reset()
    scene.advance(0.5)          # physics with wind
    frame = scene.capture()     # RGB, z16 depth, ground truth

Rendering follows the speed notes: MSAA off, sites hidden in every pass, one renderer per model.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

import sim  # noqa: F401  (MUJOCO_GL)
from perception.checks import Checked, Flag, Number, integer, spec
from sim.aim import AimResult, aim_camera, look_rotation
from sim.appearance import LightingConfig, add_lights, add_materials, save_textures
from sim.arm import ARM_CONAFFINITY, CAMERA_NAME, ArmConfig, add_arm, build_arm_model, describe_arm
from sim.camera import CameraConfig, CameraIntrinsics, camera_pose, configure_mujoco_camera, project
from sim.config_dict import config_from_dict
from sim.depth_noise import D435DepthNoise
from sim.errors import ConfigError, SimulationError
from sim.ground_truth import shoot_boxes, union_with_keypoints, visibility
from sim.substeps import impact_substeps
from sim.tree import RowConfig, TreeConfig, frame_from_z, generate_layout, place_layout
from sim.tree_builder import TREE_CONAFFINITY, TREE_CONTYPE, ChainModes, TreeHandles, add_tree, finalize_tree
from sim.wind import WindConfig, WindField, cross, drag_forces

FREE_CAMERA = "free_cam"
MAX_ARM_GAP_M = 2.0
RAIL_JOINT, RAIL_ACTUATOR = "base_rail", "act_base_rail"  # a row's rail carriage under the arm's pedestal
RAIL_OVERHANG_M = 0.5  # the rail runs this far past the first and the last station
RAIL_CARRIAGE_KG = 20.0
STABILITY_MARGIN = 0.9  # of the linear stability limit: room for large deflections, drag and contacts
BAD_QACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


@dataclass(frozen=True)
class SceneConfig(Checked):
    """Everything that defines a scene; `with_seed` re-seeds tree, wind and episode together."""

    seed: int = spec(0, integer(0), "scene seed: tree, wind, lighting, sensor noise and detector noise")
    tree: TreeConfig = field(default_factory=TreeConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    row: RowConfig = field(default_factory=RowConfig)  # one tree, or a row of them (the arm faces the first)
    timestep_s: float = spec(0.002, Number(1e-4, 0.005, unit="s"), "physics time step")
    background: bool = spec(True, Flag(), "ground, sky and background trees")
    substep_speed_rad_s: float = spec(25.0, Number(0.0, unit="rad/s"),
                                      "a step while the fastest tree hinge turns faster than this is split into "
                                      "ceil(speed / this) substeps (arm impacts; sway stays under 6 rad/s); 0 = never")
    max_substeps: int = spec(32, integer(1, 1000), "at most this many substeps per physics step")

    def check(self) -> None:
        if self.row.count > 1 and self.row.spacing_m < 2 * self.tree.canopy_radius_m:
            raise ConfigError("row.spacing_m", self.row.spacing_m,
                              f"is less than two canopy radii ({2 * self.tree.canopy_radius_m:g} m): the trees would grow "
                              "into each other")
        # The trunk stands at the origin; an arm (reach about 1 m) farther out than this never meets the canopy.
        reach = self.tree.canopy_radius_m + MAX_ARM_GAP_M
        if math.hypot(self.arm.base_pos_m[0], self.arm.base_pos_m[1]) > reach:
            raise ConfigError("arm.base_pos_m", self.arm.base_pos_m,
                              f"is more than {reach:g} m from the trunk (canopy radius + {MAX_ARM_GAP_M:g} m): "
                              "the arm could not reach a single shoot")

    def with_seed(self, seed: int) -> SceneConfig:
        """The same scene recipe with every random draw keyed to seed."""
        return dataclasses.replace(self, seed=seed, tree=dataclasses.replace(self.tree, seed=seed),
                                   wind=dataclasses.replace(self.wind, seed=seed))

    def to_dict(self) -> dict:
        """Plain nested dict (JSON/TOML friendly)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SceneConfig:
        """Build from a nested dict (the inverse of to_dict); unknown keys are errors that name the key."""
        return config_from_dict(cls, data)

    @classmethod
    def from_toml(cls, path: str | Path) -> SceneConfig:
        """Read a TOML scene file (see assets/scenes/default.toml)."""
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except OSError as exc:
            raise ConfigError("config", str(p), f"cannot read: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise ConfigError("config", str(p), "not a TOML file (not UTF-8 text)") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("config", str(p), f"not valid TOML: {exc}") from None
        return cls.from_dict(data)


def check_time_step(cfg: SceneConfig, modes: list[ChainModes]) -> None:
    """Refuse a time step above STABILITY_MARGIN of the semi-implicit step's limit for the fastest tree mode
    (explicit springs, implicit damping: h*w < 2*(zeta + sqrt(zeta^2 + 1)) per mode), naming the limit."""
    if not modes:
        return
    limits = [m.max_timestep_s() for m in modes]
    c = int(np.argmin([h for h, _ in limits]))
    h, i = limits[c]
    allowed = STABILITY_MARGIN * h
    if cfg.timestep_s > allowed:
        w, z = modes[c].omega_rad_s[i], modes[c].damping_ratio[i]
        raise ConfigError("timestep_s", cfg.timestep_s,
                          f"is above the stability limit {allowed * 1e3:.3g} ms with tree.twig_segments="
                          f"{cfg.tree.twig_segments}: the fastest mode of {modes[c].root} ({w:.0f} rad/s, damping "
                          f"ratio {z:.2f}) needs h*w < 2*(zeta + sqrt(zeta^2 + 1)), h < {h * 1e3:.3g} ms, of which "
                          f"{STABILITY_MARGIN:g} is allowed; use timestep_s <= {allowed:.3g} or fewer, longer twig "
                          "segments")


@dataclass
class ShootTruth:
    """Ground truth of every shoot in one frame (S shoots, 8 keypoints)."""

    ids: np.ndarray  # (S,)
    keypoints_world: np.ndarray  # (S, 8, 3) m
    keypoints_px: np.ndarray  # (S, 8, 2)
    keypoints_depth_m: np.ndarray  # (S, 8)
    visibility: np.ndarray  # (S, 8) 0/1/2
    bbox_px: np.ndarray  # (S, 4) x_min, y_min, x_max, y_max; NaN when not in view

    def to_json(self) -> list[dict]:
        """Per-shoot dicts as in ground_truth.json."""
        out = []
        for s in range(len(self.ids)):
            box = self.bbox_px[s]
            out.append({
                "id": int(self.ids[s]),
                "keypoints_world": np.round(self.keypoints_world[s], 7).tolist(),
                "keypoints_px": np.round(self.keypoints_px[s], 4).tolist(),
                "keypoints_depth_m": np.round(self.keypoints_depth_m[s], 6).tolist(),
                "visibility": self.visibility[s].astype(int).tolist(),
                "bbox_px": None if np.isnan(box).any() else np.round(box, 2).tolist(),
            })
        return out


@dataclass
class Frame:
    """One captured RGB-D frame; its ground truth is computed from what was captured the first time `truth` is
    read (frames nobody scores cost no ground truth), or is None for capture(ground_truth=False)."""

    t: float
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_z16: np.ndarray  # (H, W) uint16, depth units, 0 = invalid
    depth_ideal_m: np.ndarray  # (H, W) float32 planar depth, inf = background
    seg_shoot: np.ndarray  # (H, W) int32 shoot index, -1 elsewhere
    T_world_camera: np.ndarray  # (4, 4)
    truth_source: Callable[[], ShootTruth] | None = field(default=None, repr=False, compare=False)
    _truth: ShootTruth | None = field(default=None, repr=False, compare=False)

    @property
    def truth(self) -> ShootTruth | None:
        if self._truth is None and self.truth_source is not None:
            self._truth, self.truth_source = self.truth_source(), None
        return self._truth

    @truth.setter
    def truth(self, value: ShootTruth | None) -> None:
        self._truth, self.truth_source = value, None

    def scored_truth(self) -> ShootTruth:
        """`truth` for a caller that scores the frame: a ValueError for one captured without ground truth."""
        t = self.truth
        if t is None:
            raise ValueError("this frame was captured with ground_truth=False: there is nothing to score it against")
        return t


class Scene:
    """Build, step, render and reset the simulated tea tree and arm."""

    def __init__(self, config: SceneConfig | None = None, check_time_step: bool = True) -> None:
        """Build the scene; a time step the stiffest tree mode cannot run at is a ConfigError before the model is
        compiled (check_time_step=False builds it anyway: for showing that such a scene does blow up)."""
        self.config = config or SceneConfig()
        self._check_time_step = check_time_step
        cfg = self.config
        self.intrinsics = CameraIntrinsics.from_config(cfg.camera)
        self.layouts = self._row_layouts()
        self.layout = self.layouts[0]  # the tree the arm faces
        self.spec, self.handles, self.lighting = self._build_spec()
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self.arm_model = build_arm_model(cfg.arm, self.intrinsics.fovy_deg)
        self.arm_desc = describe_arm(cfg.arm, self.arm_model)  # joints, sites, limits: the arm as data
        self._index()
        self._renderer: mujoco.Renderer | None = None
        self.reset()

    # ---------------------------------------------------------------- building
    def _build_spec(self) -> tuple[mujoco.MjSpec, TreeHandles, dict]:
        cfg = self.config
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0xA99]))
        spec = mujoco.MjSpec()
        spec.modelname = "teasim"
        spec.compiler.degree = False
        spec.option.timestep = cfg.timestep_s
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.visual.global_.offwidth = max(848, cfg.camera.width)
        spec.visual.global_.offheight = max(480, cfg.camera.height)
        spec.visual.map.znear = 0.01  # of the extent
        spec.stat.extent = 4.0
        spec.stat.center = [0.5, 0.0, 1.2]
        materials = add_materials(spec, rng)
        lighting = add_lights(spec, cfg.lighting, rng)
        wb = spec.worldbody
        wb.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[12, 12, 0.1], material="mat_soil",
                    contype=TREE_CONTYPE, conaffinity=TREE_CONAFFINITY)
        if cfg.background:  # neighbouring trees: textured blobs well behind the canopy
            for i in range(9):
                az = math.radians(cfg.tree.facing_deg + 180.0 + rng.uniform(-100, 100))
                r = rng.uniform(3.0, 4.5)
                h = rng.uniform(1.2, 2.4)
                wb.add_geom(name=f"bush{i}", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                            pos=[r * math.cos(az), r * math.sin(az), h],
                            size=[rng.uniform(0.8, 1.4), rng.uniform(0.8, 1.4), rng.uniform(0.7, 1.2)],
                            material="mat_foliage", contype=0, conaffinity=0)
        # A movable flat occluder (mocap), parked under the ground until `place_occluder` is called.
        occ = wb.add_body(name="occluder", mocap=True, pos=[0, 0, -5])
        occ.add_geom(name="occluder_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.06, 0.06, 0.002],
                     material="mat_mature0", contype=0, conaffinity=0)
        # A free-flying copy of the D435i colour camera (datasets, overviews), moved with `place_free_camera`.
        fc = wb.add_body(name="free_cam_body", mocap=True, pos=[2.5, 0, 1.7])
        fc.add_camera(name=FREE_CAMERA, fovy=self.intrinsics.fovy_deg)
        handles = add_tree(spec, self.layouts[0], materials)
        for k, layout in enumerate(self.layouts[1:], start=1):  # the rest of the row: names start with tree<k>_
            more = add_tree(spec, layout, materials, prefix=f"tree{k}_")
            handles.shoots += more.shoots
            handles.drag += more.drag
            handles.joints += more.joints
            handles.tree_geoms += more.tree_geoms
        add_arm(spec, cfg.arm, self.intrinsics.fovy_deg, self._add_rail(spec))
        configure_mujoco_camera(spec.camera(CAMERA_NAME), self.intrinsics)
        configure_mujoco_camera(spec.camera(FREE_CAMERA), self.intrinsics)
        self.tree_modes = finalize_tree(spec, handles, cfg.tree.damping_ratio)
        if self._check_time_step:
            check_time_step(cfg, self.tree_modes)
        return spec, handles, lighting

    def _add_rail(self, spec: mujoco.MjSpec) -> mujoco.MjsBody | None:
        """For a row of more than one tree: a rail on the ground along the row under the arm's pedestal and a
        carriage on a slide joint (RAIL_JOINT, 0 at the first station) driven by a position servo (RAIL_ACTUATOR,
        row.rail_kp_n_per_m / rail_kv_ns_per_m): the body the arm is built on. None (the arm on the ground, as
        before) for one tree."""
        row, arm = self.config.row, self.config.arm
        if row.count == 1:
            return None
        u = row.direction()
        length = (row.count - 1) * row.spacing_m
        mid = np.array([arm.base_pos_m[0], arm.base_pos_m[1], 0.0]) + 0.5 * length * u
        yaw = math.atan2(u[1], u[0])
        quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        spec.worldbody.add_geom(name="rail", type=mujoco.mjtGeom.mjGEOM_BOX, pos=(mid + [0, 0, 0.01]).tolist(),
                                quat=quat, size=[0.5 * length + RAIL_OVERHANG_M, 0.08, 0.01],
                                rgba=[0.45, 0.45, 0.47, 1], contype=0, conaffinity=0)
        carriage = spec.worldbody.add_body(name="rail_carriage", pos=[0.0, 0.0, 0.0])
        carriage.add_joint(name=RAIL_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=u.tolist(),
                           range=[-RAIL_OVERHANG_M, length + RAIL_OVERHANG_M], limited=mujoco.mjtLimited.mjLIMITED_TRUE)
        carriage.add_geom(name="rail_carriage_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                          pos=[arm.base_pos_m[0], arm.base_pos_m[1], 0.035], quat=quat, size=[0.2, 0.16, 0.015],
                          rgba=[0.3, 0.3, 0.32, 1], contype=0, conaffinity=0, mass=RAIL_CARRIAGE_KG)
        kp, kv = row.rail_kp_n_per_m, row.rail_kv_ns_per_m
        spec.add_actuator(name=RAIL_ACTUATOR, target=RAIL_JOINT, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                          gainprm=[kp] + [0] * 9, biasprm=[0, -kp, -kv] + [0] * 7,
                          ctrlrange=[-RAIL_OVERHANG_M, length + RAIL_OVERHANG_M],
                          ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE)
        return carriage

    def _row_layouts(self) -> list:
        """The first tree as generated, then the rest of the row moved to their trunks, shoots numbered on."""
        cfg = self.config
        row, offsets = cfg.row, cfg.row.offsets_m()
        layouts = [generate_layout(dataclasses.replace(cfg.tree, seed=row.tree_seed(cfg.tree, 0)))]
        for k in range(1, row.count):
            layout = generate_layout(dataclasses.replace(cfg.tree, seed=row.tree_seed(cfg.tree, k)))
            layouts.append(place_layout(layout, offsets[k], sum(len(lt.twigs) for lt in layouts)))
        return layouts

    def station_base_pos_m(self, tree: int) -> np.ndarray:
        """Where the arm's base stands to face tree `tree` as it faces the first (rail position station_rail_m)."""
        if not 0 <= tree < self.config.row.count:
            raise ConfigError("tree", tree, f"must be in [0, {self.config.row.count - 1}]")
        return np.asarray(self.config.arm.base_pos_m, float) + self.config.row.offsets_m()[tree]

    def station_rail_m(self, tree: int) -> float:
        """Rail position (m along the row from the first station) of tree `tree`'s station."""
        self.station_base_pos_m(tree)  # checks the index
        return tree * self.config.row.spacing_m

    def base_pos_m(self) -> np.ndarray:
        """Where the arm's base (the pedestal top) is now: arm.base_pos_m moved by the rail carriage."""
        return self.data.xpos[self.pedestal_body] + [0.0, 0.0, self.config.arm.base_pos_m[2]]

    def rail_m(self) -> float:
        """The carriage's rail position now (0 for a one-tree scene, which has no rail)."""
        return 0.0 if self.rail_qadr is None else float(self.data.qpos[self.rail_qadr])

    def arm_config_here(self) -> ArmConfig:
        """The arm's config with its base where it stands now (for kinematics on an arm-alone model: sim.ik)."""
        x, y, z = (float(v) for v in self.base_pos_m())
        return dataclasses.replace(self.config.arm, base_pos_m=(x, y, z))

    def _index(self) -> None:
        """Id lookups for sites, geoms, drag elements and arm joints."""
        m = self.model
        name2id = lambda t, n: mujoco.mj_name2id(m, t, n)  # noqa: E731
        self.shoot_ids = np.array([h.id for h in self.handles.shoots])
        self.shoot_tree = np.concatenate([np.full(len(lt.twigs), k) for k, lt in enumerate(self.layouts)])
        self.site_ids = np.array([[name2id(mujoco.mjtObj.mjOBJ_SITE, s) for s in h.sites] for h in self.handles.shoots])
        self.geom_shoot = np.full(m.ngeom, -1, dtype=np.int32)
        for i, h in enumerate(self.handles.shoots):
            for geom in h.geoms:
                self.geom_shoot[name2id(mujoco.mjtObj.mjOBJ_GEOM, geom)] = i
        # Radius of thin structures (capsules of twigs and stems) for the stereo thin-structure holes.
        self.geom_thin_radius = np.full(m.ngeom, np.nan)
        for g in range(m.ngeom):
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE and m.geom_size[g, 0] < 0.006:
                self.geom_thin_radius[g] = m.geom_size[g, 0]
        self.tree_geom_ids = np.array([name2id(mujoco.mjtObj.mjOBJ_GEOM, g) for g in self.handles.tree_geoms])
        self.arm_geom_mask = (m.geom_conaffinity == ARM_CONAFFINITY) & (m.geom_contype == 0)
        drag = self.handles.drag
        self.drag_body = np.array([name2id(mujoco.mjtObj.mjOBJ_BODY, e.body) for e in drag])
        self.drag_center = np.array([e.center_b for e in drag])
        self.drag_axis = np.array([e.axis_b for e in drag])
        self.drag_area = np.array([e.area_m2 for e in drag])
        self.drag_plate = np.array([e.kind == "plate" for e in drag])
        self.drag_root = m.body_rootid[self.drag_body]
        self._drag_bodies, self._drag_slot = np.unique(self.drag_body, return_inverse=True)  # element -> body slot
        joints = self.arm_desc.joint_names
        self.arm_qadr = np.array([m.jnt_qposadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints])
        self.arm_dofadr = np.array([m.jnt_dofadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints])
        self.arm_actuators = np.array([name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, f"act_{j}") for j in joints])
        self.cam_id = name2id(mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        self.free_cam_id = name2id(mujoco.mjtObj.mjOBJ_CAMERA, FREE_CAMERA)
        self.free_cam_mocap = m.body_mocapid[name2id(mujoco.mjtObj.mjOBJ_BODY, "free_cam_body")]
        self.tree_geom_mask = np.zeros(m.ngeom, dtype=bool)
        self.tree_geom_mask[self.tree_geom_ids] = True
        self.drag_shoot = np.array([self.geom_shoot[name2id(mujoco.mjtObj.mjOBJ_GEOM, e.geom)] for e in drag])
        self.cutter_site = name2id(mujoco.mjtObj.mjOBJ_SITE, self.arm_desc.cutter_site)
        # The cut sensor's rangefinders (sensor i on beam site i); the scene reads no other sensor.
        self.beam_adr = np.array([m.sensor_adr[name2id(mujoco.mjtObj.mjOBJ_SENSOR, b)] for b in self.arm_desc.beam_sites],
                                 dtype=int)
        self.pedestal_body = name2id(mujoco.mjtObj.mjOBJ_BODY, "pedestal")
        rail = name2id(mujoco.mjtObj.mjOBJ_JOINT, RAIL_JOINT)
        self.rail_qadr = int(m.jnt_qposadr[rail]) if rail >= 0 else None
        self.rail_dofadr = int(m.jnt_dofadr[rail]) if rail >= 0 else None
        self.tree_dofadr = np.array([m.jnt_dofadr[name2id(mujoco.mjtObj.mjOBJ_JOINT, j)] for j, _ in self.handles.joints],
                                    dtype=int)
        self.rail_actuator = name2id(mujoco.mjtObj.mjOBJ_ACTUATOR, RAIL_ACTUATOR) if rail >= 0 else None
        self.removed = np.zeros(len(self.shoot_ids), dtype=bool)
        self.drag_active = np.ones(len(drag), dtype=bool)
        # As built: what remove_shoot changes and reset restores.
        self._geom_built = (m.geom_group.copy(), m.geom_contype.copy(), m.geom_conaffinity.copy(),
                            m.geom_rgba.copy(), m.geom_matid.copy())

    # ---------------------------------------------------------------- state
    def reset(self, seed: int | None = None) -> None:
        """Back to the built state: every cut shoot restored (geometry, collisions, drag, labels), the arm at
        its survey pose; re-seed wind phases and sensor noise."""
        cfg = self.config
        self.episode_seed = int(integer(0).check("seed", cfg.seed if seed is None else seed))
        m = self.model
        m.geom_group[:], m.geom_contype[:], m.geom_conaffinity[:], m.geom_rgba[:], m.geom_matid[:] = self._geom_built
        self.enable_beams(False)
        self.removed[:] = False
        self.drag_active[:] = True
        mujoco.mj_resetData(self.model, self.data)
        self.set_arm_q(np.array(cfg.arm.survey_q_rad))
        self.wind = WindField(cfg.wind, seed=self.episode_seed)
        self._wind_u: np.ndarray | None = None
        self._wind_next_t = 0.0
        self.substeps_taken = 0  # substeps of the split (impact) steps since the reset
        self.noise = D435DepthNoise(cfg.camera, self.intrinsics,
                                    np.random.default_rng(np.random.SeedSequence([self.episode_seed, 0xD435])))
        mujoco.mj_forward(self.model, self.data)

    def enable_beams(self, on: bool = True) -> None:
        """Compute the cut sensor's rangefinders at every physics step from now on (on) or not (off, the default:
        the rays cost time and nothing else reads them). The readings after a step are those of its start."""
        flag = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        opt = self.model.opt
        opt.disableflags = (opt.disableflags & ~flag) if on else (opt.disableflags | flag)

    def beam_ranges_m(self) -> np.ndarray:
        """The cut sensor's readings (one per beam of arm_desc.beam_sites): distance along the beam to the nearest
        surface, -1 where it meets nothing; as of the last physics step with the beams enabled."""
        return self.data.sensordata[self.beam_adr].copy()

    def set_arm_q(self, q: np.ndarray) -> None:
        """Place the arm kinematically at q (and hold it there with the servos)."""
        self.data.qpos[self.arm_qadr] = q
        self.data.qvel[self.arm_dofadr] = 0.0
        self.data.ctrl[self.arm_actuators] = q
        mujoco.mj_forward(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)

    def drag_element_forces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per drag element: world centre (P,3), axis (P,3) and aerodynamic force (P,3) now."""
        d = self.data
        b = self.drag_body
        R = d.xmat[b].reshape(-1, 3, 3)
        centre = d.xpos[b] + np.einsum("pij,pj->pi", R, self.drag_center)  # (P, 3)
        axis = np.einsum("pij,pj->pi", R, self.drag_axis)  # (P, 3)
        # Point velocity from the com-based spatial velocity cvel = [omega, v at subtree_com of root].
        cvel = d.cvel[b]
        v = cvel[:, 3:] + cross(cvel[:, :3], centre - d.subtree_com[self.drag_root])
        if d.time >= self._wind_next_t or self._wind_u is None:  # sample-and-hold of the gust field
            self._wind_u = self.wind.velocity(centre, d.time)
            self._wind_next_t = d.time + 1.0 / self.wind.cfg.field_rate_hz - 1e-9
        wcfg = self.wind.cfg
        F = drag_forces(self._wind_u - v, axis, self.drag_area, self.drag_plate, wcfg.air_density_kgm3,
                        wcfg.leaf_drag_coefficient, wcfg.leaf_friction_coefficient, wcfg.stem_drag_coefficient)
        F[~self.drag_active] = 0.0
        return centre, axis, F

    def apply_wind(self) -> None:
        """Write the aerodynamic forces now (and their moments about each body's CoM) into xfrc_applied, summed
        per body by index: cost linear in the number of drag elements."""
        d = self.data
        centre, _, F = self.drag_element_forces()
        ft = np.concatenate([F, cross(centre - d.xipos[self.drag_body], F)], axis=1)  # (P, 6) [force, torque]
        n = len(self._drag_bodies)
        d.xfrc_applied[self._drag_bodies] = np.stack(
            [np.bincount(self._drag_slot, weights=ft[:, j], minlength=n) for j in range(6)], axis=1)

    def step(self, n: int = 1) -> None:
        """Advance n physics steps with wind; an unstable step raises SimulationError (never a silent reset).

        With wind.drag_update = "field" the drag is recomputed when the gust field is sampled (every
        1/field_rate_hz) and held in between; "step" recomputes it every step (docs/simulator.md: the difference).
        A step begun while a tree hinge turns faster than substep_speed_rad_s (an arm impact) is taken as
        `sim.substeps.impact_substeps` equal substeps, the drag recomputed before each."""
        m, d = self.model, self.data
        cfg = self.config
        every_step = self.wind.cfg.drag_update == "step"
        for _ in range(n):
            t = d.time
            if every_step or t >= self._wind_next_t or self._wind_u is None:
                self.apply_wind()
            k = (impact_substeps(float(np.max(np.abs(d.qvel[self.tree_dofadr]))), cfg.substep_speed_rad_s,
                                 cfg.max_substeps) if len(self.tree_dofadr) else 1)
            if k == 1:
                mujoco.mj_step(m, d)
            else:
                dt = m.opt.timestep
                m.opt.timestep = dt / k
                try:
                    for i in range(k):
                        if i:
                            self.apply_wind()
                        mujoco.mj_step(m, d)
                finally:
                    m.opt.timestep = dt
                self.substeps_taken += k
            if d.warning[BAD_QACC].number or not np.isfinite(d.qpos).all():  # MuJoCo has reset the state
                raise SimulationError(
                    f"the simulation went unstable at t={t:.4f} s (non-finite accelerations or state): the "
                    f"time step {self.model.opt.timestep} s is too large for the stiffest hinge and lightest segment, "
                    "or a setting is physically impossible (see docs/simulator.md)")

    def advance(self, seconds: float) -> None:
        """Advance by (at least) the given simulated seconds."""
        self.step(max(0, int(round(seconds / self.model.opt.timestep))))

    def keypoints_world(self) -> np.ndarray:
        """(S, 8, 3) world positions of every shoot's keypoint sites."""
        return self.data.site_xpos[self.site_ids]

    # ---------------------------------------------------------------- rendering
    @property
    def renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            cam = self.config.camera
            self._renderer = mujoco.Renderer(self.model, height=cam.height, width=cam.width)
            self._scene_option = mujoco.MjvOption()
            self._scene_option.sitegroup[:] = 0
            self._scene_option.geomgroup[:] = [1, 1, 1, 0, 0, 0]
        return self._renderer

    def _camera_id(self, camera: str) -> int:
        if camera not in ("wrist", "free"):
            raise ConfigError("camera", camera, "must be 'wrist' or 'free'")
        return self.cam_id if camera == "wrist" else self.free_cam_id

    def render_passes(self, camera: str = "wrist", shadows: bool | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plain MuJoCo passes: RGB (H,W,3), planar depth (H,W) m and segmentation (H,W,2): two rasterisations,
        the colour pass (shadows as `lighting.shadows` says unless `shadows` is given, with a
        `lighting.shadow_size_px` map) and one segmentation pass, never shadowed, whose colour (ids) and depth
        buffers are both read back."""
        r = self.renderer
        cam = self._camera_id(camera)
        r.update_scene(self.data, camera=cam, scene_option=self._scene_option)
        flags = r.scene.flags.copy()
        try:
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.config.lighting.shadows if shadows is None else shadows
            rgb = r.render().copy()
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # only geometry matters here
            depth, seg = self._depth_and_segmentation(r)
        finally:
            np.copyto(r.scene.flags, flags)
        return rgb, depth, seg

    @staticmethod
    def _depth_and_segmentation(r: mujoco.Renderer) -> tuple[np.ndarray, np.ndarray]:
        """Depth (m) and segmentation of the scene `r` holds from one segmentation-flagged render; the same
        arithmetic as Renderer.render in its depth and segmentation modes (which both render with these
        flags), so the result is identical to the two separate passes (tests/test_sim_camera.py)."""
        scn, ctx, rect = r._scene, r._mjr_context, r._rect
        flags = scn.flags.copy()
        try:
            scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            if r._gl_context:
                r._gl_context.make_current()
            ids = np.empty((rect.height, rect.width, 3), np.uint8)
            zbuf = np.empty((rect.height, rect.width), np.float32)
            mujoco.mjr_render(rect, scn, ctx)
            mujoco.mjr_readPixels(ids, zbuf, rect, ctx)
        finally:
            np.copyto(scn.flags, flags)
        extent = r._model.stat.extent
        zfar, znear = np.float32(r._model.vis.map.zfar * extent), np.float32(r._model.vis.map.znear * extent)
        c = np.float32(-0.5) * (-(zfar + znear) / (zfar - znear)) - np.float32(0.5)  # reversed-Z perspective
        d = np.float32(-0.5) * (-(np.float32(2) * zfar * znear) / (zfar - znear))
        depth = (d / (zbuf.astype(np.float64) + c)).astype(np.float32)
        image3 = ids.astype(np.uint32)
        segimage = image3[..., 0] + image3[..., 1] * (2**8) + image3[..., 2] * (2**16)
        lut = np.full((scn.ngeom + 1, 2), -1, np.int32)  # seg id 0 is background
        visible = [g for g in scn.geoms[:scn.ngeom] if g.segid != -1]
        lut[[g.segid + 1 for g in visible], 0] = [g.objid for g in visible]
        lut[[g.segid + 1 for g in visible], 1] = [g.objtype for g in visible]
        seg = lut[segimage]
        if r._gl_context:  # EGL/OSMesa/GLFW read the image bottom-up
            depth, seg = np.flipud(depth).copy(), np.flipud(seg).copy()
        return depth, seg

    def camera_pose(self, camera: str = "wrist") -> np.ndarray:
        """The wrist (or free) camera's pose now, T_world_camera (4, 4): the pose a capture now would carry."""
        return camera_pose(self.data, self._camera_id(camera))

    def capture(self, ground_truth: bool = True, camera: str = "wrist", shadows: bool | None = None) -> Frame:
        """Render the wrist (or free) camera and emulate the D435i: RGB, aligned z16 depth, and the ground truth of
        this instant (computed when first read). `shadows` overrides lighting.shadows for the RGB pass."""
        rgb, depth, seg = self.render_passes(camera, shadows)
        is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
        geom = np.where(is_geom, seg[..., 0], -1)
        far = self.model.vis.map.zfar * self.model.stat.extent
        depth_m = np.where((geom >= 0) & (depth < 0.999 * far), depth, np.float32(np.inf)).astype(np.float32)
        seg_shoot = np.where(geom >= 0, self.geom_shoot[np.maximum(geom, 0)], -1).astype(np.int32)
        cam = self.config.camera
        if cam.noise == "ideal":
            z16 = np.where(np.isfinite(depth_m) & (depth_m >= cam.min_z_m) & (depth_m <= cam.max_z_m),
                           np.round(depth_m / cam.depth_units_m), 0).astype(np.uint16)
        else:
            r = np.where(geom >= 0, self.geom_thin_radius[np.maximum(geom, 0)], np.nan)
            with np.errstate(invalid="ignore", divide="ignore"):
                thin_px = np.where(np.isfinite(r), 2 * r * cam.depth_focal_px / depth_m, np.inf)
            z16 = self.noise.apply(depth_m, thin_px)
        T = self.camera_pose(camera)
        source = None
        if ground_truth:
            kw, removed = self.keypoints_world().copy(), self.removed.copy()
            source = lambda: self.truth(T, seg_shoot, depth_m, kw, removed)  # this instant's state
        return Frame(t=self.time, rgb=rgb, depth_z16=z16, depth_ideal_m=depth_m, seg_shoot=seg_shoot,
                     T_world_camera=T, truth_source=source)

    def truth(self, T_world_camera: np.ndarray, seg_shoot: np.ndarray, depth_m: np.ndarray,
              keypoints_world: np.ndarray | None = None, removed: np.ndarray | None = None) -> ShootTruth:
        """Keypoints in world and pixels, visibility from z-buffer and segmentation, boxes (keypoints and cut shoots
        as now unless given)."""
        kw = self.keypoints_world().copy() if keypoints_world is None else keypoints_world
        uv, z = project(self.intrinsics, T_world_camera, kw)
        vis = visibility(uv, z, seg_shoot, depth_m, self.intrinsics.fx)
        vis[self.removed if removed is None else removed] = 0
        box = union_with_keypoints(shoot_boxes(seg_shoot, len(self.shoot_ids)), uv, vis,
                                   self.intrinsics.width, self.intrinsics.height)
        return ShootTruth(ids=self.shoot_ids.copy(), keypoints_world=kw, keypoints_px=uv, keypoints_depth_m=z,
                          visibility=vis, bbox_px=box)

    # ---------------------------------------------------------------- helpers
    def aim_at(self, target_m: np.ndarray, standoff_m: float = 0.45, view_dir: np.ndarray | None = None) -> AimResult:
        """Kinematically place the wrist camera at a standoff from target, looking at it."""
        target = np.asarray(target_m, float)
        if view_dir is None:  # from the arm base towards the target, horizontal component only
            base = self.base_pos_m()
            view_dir = target - base
            view_dir[2] = 0.25 * view_dir[2]
        q0 = self.data.qpos[self.arm_qadr].copy()
        res = aim_camera(self.arm_config_here(), self.intrinsics.fovy_deg, q0, target, standoff_m, view_dir,
                         seed=self.episode_seed)
        self.set_arm_q(res.q)
        return res

    def place_occluder(self, pos_m: np.ndarray, normal: np.ndarray | None = None) -> None:
        """Move the 12 x 12 cm flat occluder to pos_m, facing along normal (default: the camera)."""
        if normal is None:
            normal = self.data.cam_xpos[self.cam_id] - np.asarray(pos_m, float)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, frame_from_z(np.asarray(normal, float)).ravel())
        mid = self.model.body_mocapid[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "occluder")]
        self.data.mocap_pos[mid] = pos_m
        self.data.mocap_quat[mid] = q
        mujoco.mj_forward(self.model, self.data)

    def place_free_camera(self, pos_m: np.ndarray, look_at_m: np.ndarray, roll_rad: float = 0.0) -> None:
        """Put the free camera at pos_m looking at look_at_m (image up near world up, then rolled)."""
        R = look_rotation(np.asarray(look_at_m, float) - np.asarray(pos_m, float))
        c, s_ = math.cos(roll_rad), math.sin(roll_rad)
        R = R @ np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1.0]])
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, R.ravel())
        self.data.mocap_pos[self.free_cam_mocap] = pos_m
        self.data.mocap_quat[self.free_cam_mocap] = q
        mujoco.mj_forward(self.model, self.data)

    def remove_shoot(self, index: int) -> None:
        """Harvest shoot `index`: hide its geometry (all passes), stop its drag and collisions, drop its labels."""
        if not 0 <= index < len(self.shoot_ids):
            raise ConfigError("shoot", index, f"must be in [0, {len(self.shoot_ids) - 1}]")
        m = self.model
        geoms = np.nonzero(self.geom_shoot == index)[0]
        m.geom_group[geoms] = 5  # group 5 is never rendered
        m.geom_contype[geoms] = 0
        m.geom_conaffinity[geoms] = 0
        # Rays (the cut sensor's rangefinders) ignore geom groups but skip geoms with no material and alpha 0.
        m.geom_matid[geoms] = -1
        m.geom_rgba[geoms, 3] = 0.0
        self.removed[index] = True
        self.drag_active[self.drag_shoot == index] = False
        self.data.xfrc_applied[self.drag_body[self.drag_shoot == index]] = 0.0  # no held drag on what is gone

    def arm_tree_contact_pairs(self) -> np.ndarray:
        """(n, 2) geom ids (arm geom, tree geom) of the active arm-tree contacts."""
        n = self.data.ncon
        g = self.data.contact.geom[:n].copy()  # (ncon, 2)
        arm, tree = self.arm_geom_mask, self.tree_geom_mask
        forward = arm[g[:, 0]] & tree[g[:, 1]]
        backward = arm[g[:, 1]] & tree[g[:, 0]]
        return np.concatenate([g[forward], g[backward][:, ::-1]]).reshape(-1, 2)

    def arm_tree_contacts(self) -> int:
        """Number of active contacts between arm geoms and tree geoms."""
        return len(self.arm_tree_contact_pairs())

    def nearest_shoot(self) -> int:
        """Index of the shoot whose pick point is nearest the arm base (where it stands now)."""
        base = self.base_pos_m()
        d = np.linalg.norm(self.keypoints_world()[:, -1] - base, axis=1)
        d[self.removed] = np.inf
        return int(np.argmin(d))

    def save_xml(self, path: Path) -> None:
        """Write the model as MJCF with its textures as PNGs beside it (loadable by MjModel.from_xml_path)."""
        path = Path(path)
        spec = self.spec.copy()
        save_textures(spec, path.parent / "textures")
        spec.compiler.texturedir = ""
        spec.modelfiledir = str(path.parent.resolve())
        xml = spec.to_xml()
        tmp = path.with_suffix(".xml.tmp")
        tmp.write_text(xml)
        tmp.replace(path)

    def close(self) -> None:
        """Free the renderer's GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

