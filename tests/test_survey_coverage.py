"""The default survey views overlap: nearly every shoot whose pick point a view sees lies whole in some view."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvest.episode import Episode, EpisodeConfig
from sim.camera import camera_pose, project
from sim.keypoints import PICK_INDEX
from sim.scene import SceneConfig


def _inside(uv: np.ndarray, z: np.ndarray, width: int, height: int, margin_px: float = 0.0) -> np.ndarray:
    """Which projected points (..., 2) lie in front of the camera and inside the image (by margin_px)."""
    with np.errstate(invalid="ignore"):
        return ((z > 0) & (uv[..., 0] >= margin_px) & (uv[..., 0] <= width - 1 - margin_px)
                & (uv[..., 1] >= margin_px) & (uv[..., 1] <= height - 1 - margin_px))


# The four views the episode surveyed from before session 12 (two rows 0.40 m apart: 0.02 m of overlap at 0.55 m).
FOUR_VIEWS_M = ((0.65, -0.22, 1.55), (0.65, 0.22, 1.55), (0.65, 0.22, 1.95), (0.65, -0.22, 1.95))


def _survey_projections(seed: int, points_m=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(pixels (S, 8, 2), depths (S, 8)) of every shoot's keypoints in each survey view (default: the episode's),
    the camera placed by the episode's own survey IK (`Episode.survey_view`; occlusion ignored)."""
    cfg = EpisodeConfig(scene=SceneConfig().with_seed(seed), detector="oracle")
    if points_m is not None:
        cfg = dataclasses.replace(cfg, survey_points_m=points_m)
    ep = Episode(cfg)
    try:
        scene = ep.scene
        kw = scene.keypoints_world().copy()
        q = ep.controller.q_cmd
        out = []
        for aim in cfg.survey_points_m:
            res = ep.survey_view(aim, q)
            assert res.converged, f"survey view aimed at {aim} is unreachable"
            q = res.q  # the survey moves there before solving the next view
            scene.set_arm_q(q)
            out.append(project(scene.intrinsics, camera_pose(scene.data, scene.cam_id), kw))
        return out
    finally:
        ep.scene.close()


def _cut_off(views, width: int, height: int) -> tuple[int, int]:
    """(shoots whose pick point some view holds but no view holds whole, shoots whose pick point some view holds);
    whole: the pick point and at least six of the other seven keypoints inside the frame (a bud tip just past the
    edge still leaves a shoot to detect)."""
    pick_seen = np.zeros(len(views[0][0]), bool)
    whole = np.zeros_like(pick_seen)
    for uv, z in views:
        ins = _inside(uv, z, width, height)
        pick_seen |= ins[:, PICK_INDEX]
        whole |= ins[:, PICK_INDEX] & (ins.sum(axis=1) >= 7)
    return int((pick_seen & ~whole).sum()), int(pick_seen.sum())


def _cut_off_share(points_m, seeds=range(8)) -> float:
    w, h = (int(x) for x in EpisodeConfig().scene.camera.resolution.split("x"))
    cut, seen = np.sum([_cut_off(_survey_projections(s, points_m), w, h) for s in seeds], axis=0)
    assert seen >= 10 * len(seeds)  # the views see the canopy
    return cut / seen


@pytest.mark.slow
def test_the_survey_views_hold_the_shoots_they_see_whole():
    """A view that sees a shoot's pick point only at its image edge (the shoot itself outside the frame) gives the
    detector nothing to find (docs/harvest.md: the survey's misses were such shoots). With the default rows'
    overlap some view holds whole all but at most 2 % of the shoots whose pick point a view sees (0.4 % over seeds
    0-15); the previous two rows of views (0.40 m apart) left more than 5 % cut off (15 % over seeds 0-15)."""
    assert _cut_off_share(None) <= 0.02
    assert _cut_off_share(FOUR_VIEWS_M) >= 0.05
