"""`teasim/Harvest-v0`: the harvest scene and arm as a Gymnasium environment (registered on import).

    import gymnasium as gym
    import harvest.gym_env  # noqa: F401  (registers teasim/Harvest-v0)
    env = gym.make("teasim/Harvest-v0", config=HarvestEnvConfig(action="joint"))

One step is one control period of the arm (50 Hz by default): the action moves the joint command (or, with
``action="cartesian"``, the cutter) and may close the blades; the world sways in the wind meanwhile.
docs/gym.md gives the spaces, the reward and a scripted expert.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

import sim  # noqa: F401, I001  (MUJOCO_GL before mujoco)
from harvest.controller import ArmController
from harvest.episode import Episode, EpisodeConfig
from perception.checks import Checked, OneOf, integer, non_negative, positive, spec
from perception.errors import ConfigError
from sim.arm import describe_arm
from sim.keypoints import PICK_INDEX
from sim.scene import Frame, Scene

ENV_ID = "teasim/Harvest-v0"
ACTIONS = ("joint", "cartesian")
MAX_QVEL_RAD_S = 100.0  # observation bound of the joint speeds (the servos stay far below)
REACH_BOUND_M = 2.0  # observation bound of the cutter around the arm base (the UR5e-like arm reaches 1 m)


@dataclass(frozen=True)
class HarvestEnvConfig(Checked):
    """Scene, arm and scoring (an EpisodeConfig), the action space and the reward terms."""

    episode: EpisodeConfig = field(default_factory=lambda: EpisodeConfig(detector="oracle"))
    action: str = spec("joint", OneOf(ACTIONS),
                       "joint: joint-position deltas; cartesian: cutter position deltas solved by mink IK")
    max_steps: int = spec(3000, integer(1), "truncation: 60 s at 50 Hz")
    cartesian_speed_m_s: float = spec(0.25, positive("m/s", 2.0), "largest cutter speed of a cartesian action")
    cut_reward: float = spec(1.0, non_negative(), "per shoot cut within cut_tolerance_m of its true pick point")
    contact_penalty: float = spec(0.1, non_negative(), "per new arm-tree contact")
    time_cost_per_s: float = spec(0.05, non_negative("1/s"), "per simulated second")


class HarvestEnv(gym.Env):
    """Wrist RGB-D, joint state and cutter pose in; joint (or cutter) deltas and a cut trigger out."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, config: HarvestEnvConfig | None = None, render_mode: str | None = None) -> None:
        self.config = config or HarvestEnvConfig()
        if render_mode not in (None, "rgb_array"):
            raise ConfigError("render_mode", render_mode, "must be None or 'rgb_array'")
        self.render_mode = render_mode
        ep = self.config.episode
        self.scene: Scene | None = None
        cam = ep.scene.camera
        h, w = _image_shape(cam)
        self.dt = 1.0 / ep.controller.control_hz
        desc = describe_arm(ep.scene.arm)  # any arm: its joints, limits and cutter site
        self.joint_range = np.clip(np.array(desc.joint_range_rad, float), -2 * np.pi, 2 * np.pi)
        lo, hi = self.joint_range[:, 0], self.joint_range[:, 1]
        n = desc.dof
        base = np.asarray(ep.scene.arm.base_pos_m, float)
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": spaces.Box(0, 65535, (h, w), np.uint16),  # z16, depth units (mm by default), 0 = no depth
            "qpos": spaces.Box(lo, hi, (n,), np.float64),
            "qvel": spaces.Box(-MAX_QVEL_RAD_S, MAX_QVEL_RAD_S, (n,), np.float64),
            "cutter_pos": spaces.Box(base - REACH_BOUND_M, base + REACH_BOUND_M, (3,), np.float64),  # world, m
            "cutter_quat": spaces.Box(-1.0, 1.0, (4,), np.float64),  # world, w x y z
        })
        if self.config.action == "joint":
            step = ep.controller.max_joint_speed_rad_s * self.dt
            low = np.r_[np.full(n, -step), 0.0].astype(np.float32)
        else:
            step = self.config.cartesian_speed_m_s * self.dt
            low = np.r_[np.full(3, -step), 0.0].astype(np.float32)
        high = -low
        high[-1] = 1.0  # the cut trigger: the blades close when > 0.5
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._frame: Frame | None = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        first = self.scene is None
        super().reset(seed=seed)
        ep = self.config.episode
        if seed is not None:
            scene_seed = int(seed)
        elif first:
            scene_seed = ep.scene.seed
        else:  # a new tree and wind from the environment's own stream
            scene_seed = int(self.np_random.integers(0, 2**31 - 1))
        cfg = ep.scene.with_seed(scene_seed)
        if self.scene is not None and self.scene.config == cfg:
            self.scene.reset()
        else:
            if self.scene is not None:
                self.scene.close()
            self.scene = Scene(cfg)
        # The episode's own machinery on this scene: IK, controller, planner and localizer (for the expert).
        self.episode = Episode(dataclasses.replace(ep, scene=cfg), scene=self.scene)
        self.ik, self.controller = self.episode.ik, self.episode.controller
        self.steps = 0
        self.harvested = 0
        self.reachable = self._reachable_shoots()
        self._frame = self._sc.capture()
        return self._obs(), self._info(cut=None)

    def step(self, action):
        sc = self._sc
        a = np.asarray(action, np.float64).reshape(self.action_space.shape)
        if not np.isfinite(a).all():
            raise ConfigError("action", action, "must be finite")
        a = np.clip(a, self.action_space.low, self.action_space.high)
        ctl, cfg = self.controller, self.config
        q_cmd = ctl.q_cmd.copy()
        if cfg.action == "joint":
            q = np.clip(q_cmd + a[:-1], self.joint_range[:, 0], self.joint_range[:, 1])
        else:
            p, axis = self.ik.site_pose(q_cmd, self.ik.cutter_site)
            q = self.ik.iterate(q_cmd, p + a[:3], axis, self.ik.cutter_site, cfg.episode.controller.ik_iters_per_tick)
        contacts0 = ctl.contact_events
        ArmController.tick(ctl, q, (q - q_cmd) / self.dt)  # the class's own tick (an expert may route ctl.tick here)
        reward = -cfg.contact_penalty * (ctl.contact_events - contacts0) - cfg.time_cost_per_s * self.dt
        cut = self._cut() if a[-1] > 0.5 else None
        if cut is not None and cut["success"]:
            reward += cfg.cut_reward
        self.steps += 1
        self._frame = sc.capture()
        left = [i for i in self.reachable if not sc.removed[i]]
        terminated = sc.time >= cfg.episode.time_budget_s or not left
        truncated = not terminated and self.steps >= cfg.max_steps
        return self._obs(), float(reward), bool(terminated), bool(truncated), self._info(cut)

    def render(self):
        if self.render_mode == "rgb_array" and self._frame is not None:
            return self._frame.rgb.copy()
        return None

    def close(self) -> None:
        if self.scene is not None:
            self.scene.close()
            self.scene = None

    # ------------------------------------------------------------------ pieces
    @property
    def _sc(self) -> Scene:
        """The scene; a clear error before the first reset() (Gymnasium's order: reset, then step)."""
        if self.scene is None:
            raise RuntimeError("HarvestEnv: call reset() before step() (or after close())")
        return self.scene

    @property
    def _f(self) -> Frame:
        """The last captured frame (set by reset() and every step())."""
        if self._frame is None:
            raise RuntimeError("HarvestEnv: call reset() before step() (or after close())")
        return self._frame

    def _reachable_shoots(self) -> list[int]:
        """Shoots whose observation, pre-cut and cut poses the episode's planner reaches (its scoring rule)."""
        rng = np.random.default_rng(np.random.SeedSequence([self._sc.config.seed, 0x6E7]))  # not the arm's
        kp = self._sc.keypoints_world()
        return [i for i in range(len(kp)) if self.episode._reaches_truth(kp[i], False, rng)]

    def _cut(self) -> dict:
        """Close the blades: the nearest shoot whose true pick point is within the tolerance is harvested."""
        sc, tol = self._sc, self.config.episode.cut_tolerance_m
        cutter = self.controller.cutter_pos()
        dist = np.linalg.norm(sc.keypoints_world()[:, PICK_INDEX] - cutter, axis=1)
        dist[sc.removed] = np.inf
        i = int(np.argmin(dist))
        ok = bool(dist[i] <= tol)
        if ok:
            sc.remove_shoot(i)
            self.harvested += 1
        return {"success": ok, "shoot_id": int(sc.shoot_ids[i]) if ok else None, "error_mm": float(dist[i] * 1000)}

    def _obs(self) -> dict:
        sc, f = self._sc, self._f
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, sc.data.site_xmat[sc.cutter_site])
        return {"rgb": f.rgb, "depth": f.depth_z16, "qpos": self.controller.q.astype(np.float64),
                "qvel": sc.data.qvel[sc.arm_dofadr].astype(np.float64),
                "cutter_pos": sc.data.site_xpos[sc.cutter_site].astype(np.float64), "cutter_quat": quat}

    def _info(self, cut: dict | None) -> dict:
        """Ground truth for reward shaping and scoring (never in the observation)."""
        sc, t = self._sc, self._f.scored_truth()
        return {"time_s": sc.time, "shoot_ids": sc.shoot_ids.copy(), "removed": sc.removed.copy(),
                "keypoints_px": t.keypoints_px.copy(), "visibility": t.visibility.copy(),
                "keypoints_world_m": sc.keypoints_world().copy(),
                "reachable": np.isin(np.arange(len(sc.shoot_ids)), self.reachable),  # fixed size for vector envs
                "harvested": self.harvested, "arm_tree_contacts": self.controller.contact_events,
                "T_world_camera": self._f.T_world_camera.copy(), "cut": cut}


def _image_shape(camera) -> tuple[int, int]:
    w, h = (int(x) for x in camera.resolution.split("x"))
    return h, w


def make_env(config: HarvestEnvConfig | None = None, render_mode: str | None = None) -> gym.Env:
    """gym.make of teasim/Harvest-v0 (a picklable factory for vector environments)."""
    return gym.make(ENV_ID, config=config, render_mode=render_mode)


def vector_env_fns(n: int, config: HarvestEnvConfig | None = None) -> list:
    """n picklable env factories for gymnasium.vector.AsyncVectorEnv."""
    return [functools.partial(make_env, config) for _ in range(n)]


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="harvest.gym_env:HarvestEnv", disable_env_checker=False)

__all__ = ["ENV_ID", "HarvestEnv", "HarvestEnvConfig", "make_env", "vector_env_fns"]
