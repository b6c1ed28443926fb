"""A row of trees: each tree is the tree its own seed generates, moved to its trunk; the first is the scene's
tree as before; stations for the arm's base follow the row."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.errors import ConfigError
from sim.scene import Scene, SceneConfig
from sim.tree import RowConfig

CI = SceneConfig.from_toml("assets/scenes/ci.toml")


def test_each_tree_of_a_row_is_its_seed_s_tree_at_its_trunk():
    row = RowConfig(count=3, spacing_m=2.5, direction_deg=90.0, seeds=(4, 0, 9))
    scene = Scene(dataclasses.replace(CI, row=row))
    try:
        n = CI.tree.n_shoots
        assert len(scene.shoot_ids) == 3 * n and list(scene.shoot_ids) == list(range(3 * n))
        np.testing.assert_array_equal(np.bincount(scene.shoot_tree), [n, n, n])
        kw = scene.keypoints_world()
        for k, seed in enumerate(row.seeds):
            alone = Scene(dataclasses.replace(CI, tree=dataclasses.replace(CI.tree, seed=seed)))
            expected = alone.keypoints_world() + np.array([0.0, 2.5 * k, 0.0])
            np.testing.assert_allclose(kw[scene.shoot_tree == k], expected, atol=1e-9)
            np.testing.assert_allclose(scene.station_base_pos_m(k), np.asarray(CI.arm.base_pos_m) + [0.0, 2.5 * k, 0.0],
                                       atol=1e-12)
            alone.close()
        assert len(scene.tree_modes) == 3 * n  # every twig of every tree is checked against the time step
        scene.advance(0.3)
        assert np.isfinite(scene.data.qpos).all()
    finally:
        scene.close()


def test_a_single_tree_row_is_the_scene_as_before_and_seeds_follow_the_scene_seed():
    one = Scene(CI.with_seed(3))
    two = Scene(dataclasses.replace(CI, row=RowConfig(count=2)).with_seed(3))
    try:
        n = CI.tree.n_shoots
        np.testing.assert_array_equal(one.keypoints_world(), two.keypoints_world()[:n])
        assert not np.allclose(two.keypoints_world()[n:] - [0.0, 3.0, 0.0], one.keypoints_world())  # seed 4 differs
    finally:
        one.close()
        two.close()


@pytest.mark.parametrize("row, field", [
    ({"count": 2, "seeds": (1,)}, "row.seeds"),
    ({"count": 2, "spacing_m": 1.0}, "row.spacing_m"),
    ({"count": 0}, "row.count"),
    ({"count": 2, "seeds": (1, -2)}, "row.seeds[1]"),
])
def test_bad_rows_are_refused_naming_the_field(row, field):
    with pytest.raises(ConfigError) as exc:
        dataclasses.replace(CI, row=RowConfig(**row))
    assert str(exc.value).startswith(field + "=")


def test_row_round_trips_through_a_dict():
    cfg = dataclasses.replace(CI, row=RowConfig(count=2, spacing_m=2.0, seeds=(5, 6)))
    assert SceneConfig.from_dict(cfg.to_dict()) == cfg
