"""A scripted expert for teasim/Harvest-v0: the harvest episode's own state machine, acting through env.step.

`run_expert(env)` runs `harvest.episode.Episode` (survey, localization on the wrist camera's frames,
mink IK, the controller's motions and the cut) on the environment's scene, with every control period
turned into one joint-delta action and every cut into a cut-trigger action, so the reward and the
harvest count are the environment's. Differences from `teasim episode` on the same seed: the camera
frames of a fusion window fall on control periods (50 Hz) instead of the camera's 90 Hz, the joint
velocity feed-forward is the action's mean rate, and the environment judges the cut one control period
after the episode closes the blades.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.results import EpisodeResult


@dataclass
class ExpertRun:
    """What the expert earned in the environment, and the episode's own account of it."""

    steps: int
    total_reward: float
    harvested: int  # shoots the environment counted as cut
    cuts_triggered: int
    episode: EpisodeResult


class _CutTrigger:
    """Recorder stand-in: the episode's cut becomes a cut-trigger action; everything else is a no-op."""

    def __init__(self, act) -> None:
        self._act = act

    def cut(self, scene, result) -> None:
        self._act(cut=True)

    def __getattr__(self, name: str):
        return lambda *a, **k: None


def run_expert(env) -> ExpertRun:
    """Reset must have been called; runs one episode through env.step and returns its totals."""
    base = env.unwrapped
    if base.config.action != "joint":
        raise ValueError("the expert acts with joint deltas: use HarvestEnvConfig(action='joint')")
    ep, ctl = base.episode, base.controller
    n = env.action_space.shape[0]
    totals: dict[str, float] = {"steps": 0, "reward": 0.0, "cuts": 0}

    def act(delta: np.ndarray | None = None, cut: bool = False) -> None:
        action = np.zeros(n, np.float32)
        if delta is not None:
            action[:-1] = delta
        action[-1] = 1.0 if cut else 0.0
        _, reward, _, _, _ = env.step(action)
        totals["steps"] += 1
        totals["reward"] += reward
        totals["cuts"] += cut

    def tick(q_target: np.ndarray, qdot_target: np.ndarray | None = None) -> None:
        act(np.asarray(q_target, float) - ctl.q_cmd)

    def advance_to(t: float) -> None:  # whole control periods until t (the env steps no finer)
        while base.scene.time < t - 0.5 * base.scene.model.opt.timestep:
            act()

    ctl.tick, ctl.advance_to = tick, advance_to  # instance attributes: the class's own tick stays env.step's
    ep.recorder = _CutTrigger(act)
    try:
        result = ep.run()
    finally:
        del ctl.tick, ctl.advance_to
    return ExpertRun(int(totals["steps"]), totals["reward"], base.harvested, int(totals["cuts"]), result)
