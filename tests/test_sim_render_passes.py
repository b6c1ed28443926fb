"""The one-rasterisation depth + segmentation pass equals mujoco.Renderer's separate depth and segmentation modes."""

from __future__ import annotations

import numpy as np

from sim.scene import Scene, SceneConfig


def _renderer_modes(scene: Scene, cam: int):
    r = scene.renderer
    out = []
    for enable, disable in ((None, None), (r.enable_depth_rendering, r.disable_depth_rendering),
                            (r.enable_segmentation_rendering, r.disable_segmentation_rendering)):
        if enable:
            enable()
        r.update_scene(scene.data, camera=cam, scene_option=scene._scene_option)
        out.append(r.render().copy())
        if disable:
            disable()
    return out


def test_single_geometry_pass_matches_the_renderer_modes_bit_for_bit():
    scene = Scene(SceneConfig.from_toml("assets/scenes/ci.toml").with_seed(2))
    try:
        scene.aim_at(scene.keypoints_world()[scene.nearest_shoot(), -1], 0.35)
        scene.advance(0.05)
        rgb, depth, seg = scene.render_passes("wrist")
        ref_rgb, ref_depth, ref_seg = _renderer_modes(scene, scene.cam_id)
        np.testing.assert_array_equal(rgb, ref_rgb)
        np.testing.assert_array_equal(depth, ref_depth)
        np.testing.assert_array_equal(seg, ref_seg)
        assert seg.shape == depth.shape + (2,) and (seg[..., 0] >= 0).mean() > 0.2  # a shoot is in view
        assert np.isfinite(depth).all() and 0.2 < float(np.median(depth)) < 5.0
    finally:
        scene.close()
