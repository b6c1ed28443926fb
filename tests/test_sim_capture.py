"""Captures: the RGB the detector sees is the shadowed colour pass, unchanged by the per-pass shadow choice; ground
truth is computed when read, for the instant captured; drag summed by index and held at the gust field's rate."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from sim.scene import Scene, SceneConfig
from sim.wind import WindConfig

CI = SceneConfig.from_toml("assets/scenes/ci.toml")


@pytest.fixture(scope="module")
def scene():
    s = Scene(dataclasses.replace(CI, wind=WindConfig(mean_speed_mps=3.0)).with_seed(1))
    s.aim_at(s.keypoints_world()[s.nearest_shoot(), -1], 0.35)
    yield s
    s.close()


def plain_rgb(scene: Scene, shadow: bool) -> np.ndarray:
    r = scene.renderer
    r.update_scene(scene.data, camera=scene.cam_id, scene_option=scene._scene_option)
    r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadow
    try:
        return r.render().copy()
    finally:
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = True


def test_default_rgb_is_the_shadowed_colour_pass_whatever_was_rendered_before(scene):
    reference = plain_rgb(scene, shadow=True)
    first = scene.capture().rgb
    np.testing.assert_array_equal(first, reference)
    unshadowed = scene.capture(shadows=False).rgb
    np.testing.assert_array_equal(unshadowed, plain_rgb(scene, shadow=False))
    assert (unshadowed != first).any(axis=-1).mean() > 0.01  # the sun does cast shadows in this view
    np.testing.assert_array_equal(scene.capture().rgb, reference)  # flags restored: the next default is unchanged


def test_ground_truth_is_of_the_instant_captured_and_computed_when_read(scene):
    scene.reset()
    scene.aim_at(scene.keypoints_world()[scene.nearest_shoot(), -1], 0.35)
    scene.advance(0.1)
    f = scene.capture()
    expected = scene.truth(f.T_world_camera, f.seg_shoot, f.depth_ideal_m)  # now, eagerly
    assert f.truth_source is not None  # not computed yet
    scene.advance(0.3)  # the shoots move on, and one is cut
    scene.remove_shoot(int(np.argmax(expected.visibility.sum(1))))
    truth = f.truth
    assert f.truth_source is None and f.truth is truth  # computed once
    np.testing.assert_array_equal(truth.keypoints_world, expected.keypoints_world)
    np.testing.assert_array_equal(truth.visibility, expected.visibility)
    np.testing.assert_array_equal(truth.bbox_px, expected.bbox_px)
    assert not np.allclose(scene.keypoints_world(), expected.keypoints_world)
    assert scene.capture(ground_truth=False).truth is None
    scene.reset()


def test_apply_wind_sums_each_element_into_its_body(scene):
    scene.reset()
    scene.advance(0.05)
    d = scene.data
    centre, _, F = scene.drag_element_forces()
    expected = np.zeros((scene.model.nbody, 6))
    for e, b in enumerate(scene.drag_body):  # one element at a time: force, and its moment about the body's CoM
        expected[b, :3] += F[e]
        expected[b, 3:] += np.cross(centre[e] - d.xipos[b], F[e])
    d.xfrc_applied[:] = 0.0
    scene.apply_wind()
    np.testing.assert_allclose(d.xfrc_applied, expected, rtol=1e-12, atol=1e-15)
    scene.reset()


def test_drag_held_at_the_field_rate_sways_like_drag_every_step():
    """3 m/s gusts, 2.5 s: pick-point sway per shoot within 5 % (median) of recomputing the drag every step."""
    sway = {}
    for mode in ("step", "field"):
        s = Scene(dataclasses.replace(CI, wind=WindConfig(mean_speed_mps=3.0, drag_update=mode)))
        s.advance(0.5)
        P = []
        for _ in range(200):
            s.step(5)
            P.append(s.keypoints_world()[:, -1].copy())
        P = np.array(P)
        sway[mode] = np.sqrt(((P - P.mean(0)) ** 2).sum(-1).mean(0))
        s.close()
    rel = sway["field"] / sway["step"] - 1.0
    assert abs(np.median(rel)) < 0.05 and np.abs(rel).max() < 0.15, rel


def test_a_cut_shoot_feels_no_held_drag(scene):
    scene.reset()
    scene.advance(0.013)  # between two field samples: the drag is being held
    i = scene.nearest_shoot()
    bodies = scene.drag_body[scene.drag_shoot == i]
    assert np.abs(scene.data.xfrc_applied[bodies]).sum() > 0
    scene.remove_shoot(i)
    assert np.abs(scene.data.xfrc_applied[bodies]).sum() == 0
    scene.reset()
