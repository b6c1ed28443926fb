"""teasim/Harvest-v0: Gymnasium's own checker, a vector of two, reproducible resets, and what a cut earns."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from harvest.episode import EpisodeConfig
from harvest.gym_env import ENV_ID, HarvestEnvConfig, vector_env_fns
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig


def _config(action: str = "joint", wind_mps: float = 1.0) -> HarvestEnvConfig:
    scene = SceneConfig.from_toml("assets/scenes/ci.toml")
    scene = dataclasses.replace(scene, wind=dataclasses.replace(scene.wind, mean_speed_mps=wind_mps))
    return HarvestEnvConfig(episode=EpisodeConfig(scene=scene, detector="oracle"), action=action, max_steps=5)


@pytest.mark.slow
def test_gymnasium_env_checker_passes():
    env = gym.make(ENV_ID, config=_config(), render_mode="rgb_array")
    try:
        check_env(env.unwrapped, skip_render_check=False)
        env.reset(seed=1)
        frame = env.render()
        assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    finally:
        env.close()


@pytest.mark.slow
def test_async_vector_env_of_two_steps_and_truncates():
    envs = gym.vector.AsyncVectorEnv(vector_env_fns(2, _config(action="cartesian")), context="spawn")
    try:
        obs, info = envs.reset(seed=[0, 1])
        assert obs["rgb"].shape == (2, 480, 640, 3) and obs["depth"].dtype == np.uint16
        assert not np.array_equal(obs["rgb"][0], obs["rgb"][1])  # two trees
        zero = np.zeros(envs.action_space.shape, np.float32)
        for _ in range(5):
            obs, reward, terminated, truncated, info = envs.step(zero)
        assert truncated.all() and not terminated.any()  # max_steps = 5
        assert np.all(reward < 0)  # the time cost, nothing cut
    finally:
        envs.close()


def test_same_seed_same_observations():
    env = gym.make(ENV_ID, config=_config())
    try:
        a, _ = env.reset(seed=4)
        act = env.action_space.sample()
        a1 = env.step(act)[0]
        b, _ = env.reset(seed=4)  # the same tree again: the scene is reset, not rebuilt
        b1 = env.step(act)[0]
        for k in ("rgb", "depth", "qpos", "cutter_pos"):
            np.testing.assert_array_equal(a[k], b[k])
            np.testing.assert_array_equal(a1[k], b1[k])
    finally:
        env.close()


def test_a_cut_at_the_true_pick_point_earns_the_cut_reward_and_a_cut_in_the_air_does_not():
    cfg = _config(wind_mps=0.0)
    env = gym.make(ENV_ID, config=cfg)
    try:
        obs, info = env.reset(seed=0)
        base = env.unwrapped
        plans = {}
        for i in np.flatnonzero(info["reachable"]):
            kp = info["keypoints_world_m"][i]
            plans[int(i)] = base.episode._plan(kp[PICK_INDEX], kp[PICK_INDEX - 1] - kp[PICK_INDEX], with_obstacles=False)
        i, plan = next((i, p) for i, p in plans.items() if p is not None)
        hold = np.zeros(env.action_space.shape, np.float32)
        _, r_air, *_ , cut_air = env.step(np.r_[hold[:-1], 1.0].astype(np.float32))
        assert cut_air["cut"]["success"] is False and r_air < 0
        base.scene.set_arm_q(plan["q_cut"])  # the cutter onto the pick point (what a policy would steer to)
        base.controller.reset_command()
        _, reward, terminated, _, info = env.step(np.r_[hold[:-1], 1.0].astype(np.float32))
        assert info["cut"]["success"] and info["cut"]["shoot_id"] == int(info["shoot_ids"][i])
        assert info["cut"]["error_mm"] <= cfg.episode.cut_tolerance_m * 1000
        assert reward == pytest.approx(cfg.cut_reward - cfg.time_cost_per_s / 50, abs=cfg.contact_penalty * 3)
        assert info["removed"][i] and info["harvested"] == 1
        assert terminated == (info["reachable"].sum() == 1)
    finally:
        env.close()


def test_bad_env_config_is_named():
    from sim.errors import ConfigError

    with pytest.raises(ConfigError, match="action"):
        HarvestEnvConfig(action="torque")
    from harvest.gym_env import HarvestEnv

    with pytest.raises(ConfigError, match="render_mode"):
        HarvestEnv(_config(), render_mode="human")


def test_a_step_before_reset_and_after_close_names_the_order():
    """Gymnasium's order is reset, then step: before the first reset (and after close) a step says so."""
    from harvest.gym_env import HarvestEnv

    env = HarvestEnv(_config())
    action = np.zeros(env.action_space.shape)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(action)
    env.close()
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(action)
