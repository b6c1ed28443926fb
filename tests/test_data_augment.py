"""Augmentations keep boxes, keypoints and visibility aligned with the pixels."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.data import geometry
from perception.data.augment import AugmentConfig, augment
from perception.data.geometry import BoxFilter, flip_sample, mosaic_samples, translation, warp_sample
from perception.data.occlusion import occlude
from perception.data.preview import preview_grid
from perception.data.sample import Instance, Sample
from perception.data.synthetic import find_mark, mark_colour, marked_sample
from sim.errors import ConfigError

W, H = 160, 120
RADIUS = 3
TOLERANCE_PX = 0.75  # measured error of the mark centroid is below 0.4 px; a 1 px label shift fails


def spread_sample(seed: int, first_colour: int = 0, name: str = "s") -> Sample:
    """One fully visible shoot whose 8 marks are at least 20 px apart."""
    rng = np.random.default_rng(seed)
    return marked_sample(rng, W, H, 1, margin_px=12, first_colour=first_colour, file_name=name,
                         radius_px=RADIUS, min_separation_px=20)


def assert_marks_follow(out: Sample, first_colour: int = 0, edge_px: float = RADIUS * 1.3 + 2) -> int:
    """Every labelled keypoint away from the border sits on the centroid of its mark; returns how many were checked."""
    checked = 0
    for inst in out.instances:
        for j, (point, vis) in enumerate(zip(inst.keypoints, inst.visibility)):
            if vis == 0:
                assert point.tolist() == [0.0, 0.0]
                continue
            if not (edge_px <= point[0] <= W - 1 - edge_px and edge_px <= point[1] <= H - 1 - edge_px):
                continue
            centroid, count = find_mark(out.image, mark_colour(first_colour + j), point)
            assert count >= 5, f"keypoint {j} at {point}: mark not found"
            assert np.linalg.norm(centroid - point) <= TOLERANCE_PX, f"keypoint {j}: {point} vs mark {centroid}"
            checked += 1
    return checked


def only(**overrides: float) -> AugmentConfig:
    """A config running just the named steps."""
    return AugmentConfig.disabled(**overrides)


GEOMETRIC = {
    "affine": only(affine_probability=1.0, affine_degrees=25.0, affine_translate_fraction=0.15,
                   affine_scale_fraction=0.2, affine_shear_degrees=8.0),
    "rotation": only(rotation_probability=1.0, rotation_degrees=60.0),
    "flip": only(flip_probability=1.0),
}


@pytest.mark.parametrize("name", sorted(GEOMETRIC))
@pytest.mark.parametrize("seed", range(4))
def test_geometric_step_moves_labels_with_pixels(name: str, seed: int) -> None:
    sample = spread_sample(seed)
    out = augment(sample, GEOMETRIC[name], np.random.default_rng(seed))
    assert out.image.shape == sample.image.shape
    assert len(out.instances) == 1
    assert assert_marks_follow(out) >= 4


@settings(max_examples=15, deadline=None, database=None)
@given(
    angle=st.floats(-180, 180), scale=st.floats(0.8, 1.25), shear=st.floats(-10, 10),
    tx=st.floats(-30, 30), ty=st.floats(-30, 30),
)
def test_any_affine_matrix_keeps_marks_on_keypoints(angle: float, scale: float, shear: float, tx: float,
                                                    ty: float) -> None:
    matrix = geometry.affine_matrix(W, H, angle, scale, shear, -shear / 2, tx, ty)
    out = warp_sample(spread_sample(7), matrix, BoxFilter(0.0, 0.0))
    assert_marks_follow(out)


def test_flip_mirrors_coordinates_exactly() -> None:
    sample = spread_sample(1)
    out = flip_sample(sample, BoxFilter())
    (a,), (b,) = sample.instances, out.instances
    np.testing.assert_array_equal(b.keypoints[:, 0], W - 1 - a.keypoints[:, 0])
    np.testing.assert_array_equal(b.bbox_xyxy, [W - 1 - a.bbox_xyxy[2], a.bbox_xyxy[1], W - 1 - a.bbox_xyxy[0],
                                                a.bbox_xyxy[3]])
    np.testing.assert_array_equal(out.image, sample.image[:, ::-1])


def test_flip_renames_keypoints_by_flip_idx(monkeypatch: pytest.MonkeyPatch) -> None:
    swapped = (0, 3, 4, 1, 2, 5, 6, 7)  # as if leaf 1 and leaf 2 were a left/right pair
    monkeypatch.setattr(geometry, "FLIP_IDX", swapped)
    sample = spread_sample(2)
    (a,), (b,) = sample.instances, flip_sample(sample, BoxFilter()).instances
    for i, src in enumerate(swapped):
        assert b.keypoints[i].tolist() == [W - 1 - a.keypoints[src][0], a.keypoints[src][1]]
    # The marks moved with their pixels: the mark of source keypoint `src` is under flipped keypoint i.
    out = flip_sample(sample, BoxFilter())
    for i, src in enumerate(swapped):
        centroid, _ = find_mark(out.image, mark_colour(src), b.keypoints[i])
        assert np.linalg.norm(centroid - b.keypoints[i]) <= TOLERANCE_PX


def test_mosaic_places_each_tile_and_its_labels() -> None:
    tiles = tuple(spread_sample(10 + q, first_colour=8 * q, name=f"t{q}") for q in range(4))
    cx, cy = 70, 50
    out = mosaic_samples(tiles, cx, cy, BoxFilter(0.0, 0.0))
    assert out.image.shape == (H, W, 3) and out.file_name == "t0"
    shifts = [(cx - W, cy - H), (cx, cy - H), (cx - W, cy), (cx, cy)]
    quadrants = [(0, 0, cx, cy), (cx, 0, W, cy), (0, cy, cx, H), (cx, cy, W, H)]
    expected = []
    for tile, (dx, dy), (x0, y0, x1, y1) in zip(tiles, shifts, quadrants):
        kp = tile.instances[0].keypoints + [dx, dy]
        inside = (kp[:, 0] >= x0 - 0.5) & (kp[:, 0] <= x1 - 0.5) & (kp[:, 1] >= y0 - 0.5) & (kp[:, 1] <= y1 - 0.5)
        expected.append(inside)
        np.testing.assert_array_equal(out.image[y0:y1, x0:x1], tile.image[y0 - dy : y1 - dy, x0 - dx : x1 - dx])
    kept = [q for q in range(4) if expected[q].any()]
    for inst in out.instances:
        # Every labelled keypoint of every kept tile is where that tile's mark of that keypoint is.
        for j in np.flatnonzero(inst.visibility):
            u, v = np.rint(inst.keypoints[j]).astype(int)
            assert tuple(out.image[v, u]) in {mark_colour(8 * q + j) for q in kept}
    assert sum(int((i.visibility > 0).sum()) for i in out.instances) <= sum(int(e.sum()) for e in expected)


def test_mosaic_step_in_augment_keeps_marks_under_keypoints() -> None:
    tiles = [spread_sample(20 + q, first_colour=8 * q, name=f"t{q}") for q in range(4)]
    for seed in range(5):
        out = augment(tiles[0], only(mosaic_probability=1.0), np.random.default_rng(seed), tiles[1:])
        assert out.instances, "the split point keeps part of at least one tile"
        for inst in out.instances:
            for j in np.flatnonzero(inst.visibility):
                u, v = np.rint(inst.keypoints[j]).astype(int)
                assert tuple(out.image[v, u]) in {mark_colour(8 * q + j) for q in range(4)}


PHOTOMETRIC = {
    "hsv": only(hsv_probability=1.0),
    "brightness": only(brightness_probability=1.0),
    "fog": only(fog_probability=1.0),
    "rain": only(rain_probability=1.0),
    "blur": only(blur_probability=1.0),
    "noise": only(noise_probability=1.0),
}


@pytest.mark.parametrize("name", sorted(PHOTOMETRIC))
def test_photometric_step_changes_pixels_but_not_labels(name: str) -> None:
    sample = spread_sample(3)
    out = augment(sample, PHOTOMETRIC[name], np.random.default_rng(0))
    assert out.image.shape == sample.image.shape and out.image.dtype == np.uint8
    assert not np.array_equal(out.image, sample.image)
    (a,), (b,) = sample.instances, out.instances
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    np.testing.assert_array_equal(a.bbox_xyxy, b.bbox_xyxy)
    np.testing.assert_array_equal(a.visibility, b.visibility)


def test_occlusion_marks_covered_keypoints_labelled_but_hidden() -> None:
    sample = spread_sample(4)
    (inst,) = sample.instances
    u, v = inst.keypoints[5].astype(int)
    out = occlude(sample, np.array([[u - 2, v - 2, u + 3, v + 3]]))
    assert np.all(out.image[v - 2 : v + 3, u - 2 : u + 3] == 0)
    expected = np.full(8, 2)
    expected[5] = 1
    np.testing.assert_array_equal(out.instances[0].visibility, expected)
    np.testing.assert_array_equal(out.instances[0].keypoints, inst.keypoints)


def test_occlusion_step_hides_exactly_the_blackened_keypoints() -> None:
    hidden = 0
    config = only(occlusion_probability=1.0, occlusion_count_max=4, occlusion_size_max_fraction=0.4)
    for seed in range(20):
        sample = spread_sample(seed)
        out = augment(sample, config, np.random.default_rng(seed))
        (inst,) = out.instances
        np.testing.assert_array_equal(inst.keypoints, sample.instances[0].keypoints)
        for point, vis in zip(inst.keypoints, inst.visibility):
            u, v = np.rint(point).astype(int)
            assert vis == (1 if np.all(out.image[v, u] == 0) else 2)
            hidden += int(vis == 1)
    assert hidden > 0


def test_keypoints_pushed_out_become_invisible_and_zeroed() -> None:
    sample = spread_sample(5)
    (inst,) = sample.instances
    dx = W - np.median(inst.keypoints[:, 0])  # push about half the keypoints past the right edge
    out = warp_sample(sample, translation(dx, 0.0), BoxFilter(0.0, 0.0))
    (moved,) = out.instances
    gone = inst.keypoints[:, 0] + dx > W - 0.5
    assert gone.any() and not gone.all()
    np.testing.assert_array_equal(moved.visibility[gone], 0)
    np.testing.assert_array_equal(moved.keypoints[gone], 0.0)
    np.testing.assert_allclose(moved.keypoints[~gone], inst.keypoints[~gone] + [dx, 0])
    assert moved.bbox_xyxy[2] == pytest.approx(W - 0.5)


def test_box_pushed_out_is_dropped() -> None:
    sample = spread_sample(6)
    assert warp_sample(sample, translation(W + 50, 0.0), BoxFilter()).instances == ()
    # A sliver narrower than min_box_side_px is dropped too.
    x1 = sample.instances[0].bbox_xyxy[2]
    assert warp_sample(sample, translation(-(x1 - 0.5) - 1.0, 0.0), BoxFilter(min_box_side_px=2.0)).instances == ()


def test_same_rng_state_gives_identical_output_and_another_differs() -> None:
    samples = [spread_sample(30 + q, name=f"t{q}") for q in range(4)]
    config = AugmentConfig(rotation_probability=0.5, occlusion_probability=0.5, rain_probability=0.5,
                           fog_probability=0.5, noise_probability=0.5, blur_probability=0.5)
    a = augment(samples[0], config, np.random.default_rng(9), samples)
    b = augment(samples[0], config, np.random.default_rng(9), samples)
    c = augment(samples[0], config, np.random.default_rng(10), samples)
    assert a.image.tobytes() == b.image.tobytes()
    assert [i.keypoints.tolist() for i in a.instances] == [i.keypoints.tolist() for i in b.instances]
    assert a.image.tobytes() != c.image.tobytes()


@pytest.mark.parametrize(
    ("field", "value"),
    [("rain_probability", 1.5), ("flip_probability", -0.1), ("affine_scale_fraction", 1.0),
     ("occlusion_count_max", 0), ("blur_sigma_px_min", 5.0), ("fog_density_max", float("nan"))],
)
def test_bad_augment_config_names_the_field(field: str, value: float) -> None:
    with pytest.raises(ConfigError) as err:
        dataclasses.replace(AugmentConfig(), **{field: value})
    assert err.value.field == field


def test_preview_grid_writes_a_deterministic_png(tmp_path: Path) -> None:
    samples = [spread_sample(40 + q, name=f"t{q}") for q in range(3)]
    config = AugmentConfig(occlusion_probability=0.5, rotation_probability=0.5)
    a = preview_grid(samples, config, seed=1, out_png=tmp_path / "a.png", n=6, tile_px=80)
    b = preview_grid(samples, config, seed=1, out_png=tmp_path / "b.png", n=6, tile_px=80)
    assert a.read_bytes() == b.read_bytes()
    grid = cv2.imread(str(a))
    assert grid.shape == (2 * 60, 3 * 80, 3)  # 6 tiles in 3 columns, 80 x 60 each
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]  # no temporary files left behind


def test_instances_without_keypoints_survive_photometric_and_occlusion() -> None:
    inst = Instance([10, 10, 50, 50], np.zeros((8, 2)), np.zeros(8))
    sample = Sample(np.full((H, W, 3), 90, np.uint8), (inst,), "blank")
    out = augment(sample, only(occlusion_probability=1.0, noise_probability=1.0), np.random.default_rng(0))
    assert len(out.instances) == 1 and out.instances[0].visibility.tolist() == [0] * 8


def test_parse_overrides_checks_each_value_by_its_declaration() -> None:
    from perception.data.augment import FIELD_SET, field_set_off, parse_overrides
    from perception.errors import ConfigError

    assert parse_overrides(["fog_probability=0.25", " rain_streak_count = 40"]) == {"fog_probability": 0.25,
                                                                                   "rain_streak_count": 40}
    off = AugmentConfig(**field_set_off())
    assert all(getattr(off, f"{n}_probability") == 0.0 for n in FIELD_SET)
    assert off.mosaic_probability == 1.0 and off.flip_probability == 0.5 and off.hsv_probability == 1.0
    with pytest.raises(ConfigError, match="NAME=VALUE"):
        parse_overrides(["fog_probability"])
    with pytest.raises(ConfigError, match="augment.fog_probability"):
        parse_overrides(["fog_probability=abc"])
    with pytest.raises(ConfigError, match="blur_sigma_px_min"):  # min above the default max 2.0
        parse_overrides(["blur_sigma_px_min=3"])
