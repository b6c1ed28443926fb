"""The training recipe of issue 15: the reference's mosaic, square inputs, the small-box rule, CPU bf16 autocast."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.data.augment import AugmentConfig, augment
from perception.data.geometry import BoxFilter, mosaic_samples
from perception.data.sample import Instance, Sample
from perception.data.synthetic import marked_sample
from perception.model import build_model
from perception.model.assigner import TaskAlignedAssigner, anchors_in_boxes, enlarge_small_boxes
from perception.model.loss import Loss

torch.set_num_threads(1)
W, H = 160, 120
RADIUS = 3


def tile(seed: int, q: int) -> Sample:
    """A 160 x 120 sample with one fully visible shoot whose marks use colours 8q .. 8q + 7."""
    return marked_sample(np.random.default_rng(seed), W, H, 1, margin_px=12, first_colour=8 * q, file_name=f"t{q}",
                         radius_px=RADIUS, min_separation_px=20)


def only(**overrides: float) -> AugmentConfig:
    return AugmentConfig.disabled(**overrides)


# ---------------------------------------------------------------------------------------------- mosaic
def test_double_canvas_mosaic_holds_four_whole_images() -> None:
    tiles = tuple(tile(30 + q, q) for q in range(4))
    out = mosaic_samples(tiles, W, H, BoxFilter(0.0, 0.0), canvas_wh=(2 * W, 2 * H))
    assert out.image.shape == (2 * H, 2 * W, 3)
    shifts = [(0, 0), (W, 0), (0, H), (W, H)]  # split at the canvas centre: each tile fills one quadrant exactly
    for t, (dx, dy) in zip(tiles, shifts):
        np.testing.assert_array_equal(out.image[dy:dy + H, dx:dx + W], t.image)
    assert len(out.instances) == 4  # nothing clipped away
    for t, (dx, dy), inst in zip(tiles, shifts, out.instances):
        np.testing.assert_array_equal(inst.keypoints, t.instances[0].keypoints + [dx, dy])
        np.testing.assert_array_equal(inst.bbox_xyxy, t.instances[0].bbox_xyxy + [dx, dy, dx, dy])
        assert (inst.visibility == 2).all()


GREY = 114.0  # the border fill of geometry.BORDER_VALUE


def blob_tile(seed: int) -> Sample:
    """A 160 x 120 grey sample with one shoot whose 8 keypoints (>= 20 px apart, >= 12 px from the edges) carry
    Gaussian blobs (sigma 2 px) in the red channel: the blob's intensity-weighted centroid is the keypoint."""
    from perception.data.synthetic import random_shoot

    inst = random_shoot(np.random.default_rng(seed), W, H, margin_px=12, min_separation_px=20)
    yy, xx = np.mgrid[0:H, 0:W]
    red = np.zeros((H, W))
    for u, v in inst.keypoints:
        red += np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 2.0**2))
    image = np.full((H, W, 3), GREY)
    image[..., 0] += 141 * np.clip(red, 0, 1)
    return Sample(np.rint(image).astype(np.uint8), (inst,), f"b{seed}")


def weighted_centroid(image: np.ndarray, near: np.ndarray, radius: int = 6) -> np.ndarray:
    u, v = np.rint(near).astype(int)
    win = image[v - radius:v + radius + 1, u - radius:u + radius + 1, 0].astype(np.float64) - GREY
    win = np.clip(win, 0, None)
    ys, xs = np.mgrid[v - radius:v + radius + 1, u - radius:u + radius + 1]
    return np.array([(xs * win).sum(), (ys * win).sum()]) / win.sum()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.0, 0.25), translate=st.floats(0.0, 0.1))
def test_mosaic_and_affine_crop_keep_every_keypoint_at_its_pixels(seed: int, scale: float, translate: float) -> None:
    """Through the reference mosaic (2x canvas) and the random affine crop to a 160 x 160 square, every labelled
    keypoint stays within 0.5 px of where the pixels of its blob went (the blob's weighted centroid)."""
    tiles = [blob_tile(seed * 4 + q) for q in range(4)]
    config = only(mosaic_probability=1.0, affine_probability=1.0, affine_scale_fraction=scale,
                  affine_translate_fraction=translate)
    out = augment(tiles[0], config, np.random.default_rng(seed), tiles[1:], out_wh=(W, W))
    assert out.image.shape == (W, W, 3)
    errors = []
    for inst in out.instances:
        for j in np.flatnonzero(inst.visibility):
            p = inst.keypoints[j]
            if 8 <= p[0] <= W - 9 and 8 <= p[1] <= W - 9:
                errors.append(np.linalg.norm(weighted_centroid(out.image, p) - p))
    assert errors, "a 2x canvas cropped at scale >= 0.75 keeps some whole-tile keypoints in view"
    assert max(errors) <= 0.5, np.round(errors, 2)


def small_shoots(rng: np.random.Generator, n: int, name: str) -> Sample:
    """A 160 x 120 grey image with n shoots of 8-20 px boxes spread over it (labels only; the pixels don't matter)."""
    instances = []
    for _ in range(n):
        w, h = rng.uniform(8, 20, 2)
        x, y = rng.uniform(0, W - w), rng.uniform(0, H - h)
        kp = np.stack([np.linspace(x + 1, x + w - 1, 8), np.linspace(y + 1, y + h - 1, 8)], 1)
        instances.append(Instance(np.array([x, y, x + w, y + h]), kp, np.full(8, 2)))
    return Sample(np.full((H, W, 3), 90, np.uint8), tuple(instances), name)


def shoots_per_image(scale: float, seeds: range) -> float:
    """Mean labelled shoots per augmented 160 x 160 image, mosaic on a canvas `scale` x the output."""
    rng0 = np.random.default_rng(99)
    pool = [small_shoots(rng0, 20, f"p{k}") for k in range(8)]
    config = AugmentConfig(mosaic_canvas_scale=scale, rotation_probability=0.0, occlusion_probability=0.0)
    counts = [len(augment(pool[s % 8], config, np.random.default_rng(s), pool, out_wh=(W, W)).instances)
              for s in seeds]
    return float(np.mean(counts))


def test_double_canvas_mosaic_shows_more_shoots_per_image() -> None:
    """Four whole images cropped to the input square (the reference) carry more shoots per training image than
    four quadrants of a one-image canvas: more of the four images is in view (by area 4/3 of one image at scale 1)."""
    one, two = shoots_per_image(1.0, range(200)), shoots_per_image(2.0, range(200))
    assert two > 1.2 * one, (one, two)


def test_square_output_letterboxes_an_unmosaicked_image() -> None:
    s = tile(5, 0)
    out = augment(s, only(), np.random.default_rng(0), out_wh=(W, W))
    pad = (W - H) // 2
    assert out.image.shape == (W, W, 3)
    np.testing.assert_array_equal(out.image[pad:pad + H], s.image)
    assert (out.image[:pad] == 114).all() and (out.image[pad + H:] == 114).all()
    np.testing.assert_allclose(out.instances[0].keypoints, s.instances[0].keypoints + [0, pad], atol=1e-9)


def test_mosaic_canvas_scale_is_checked() -> None:
    from sim.errors import ConfigError

    with pytest.raises(ConfigError, match="mosaic_canvas_scale"):
        AugmentConfig(mosaic_canvas_scale=0.5)


# ---------------------------------------------------------------------------------------------- small-box rule
def level_points(size: int = 64, strides: tuple[int, ...] = (8, 16, 32)) -> tuple[torch.Tensor, torch.Tensor]:
    """Anchor centres (A, 2) in pixels of every level of a size x size input, and each anchor's stride (A,)."""
    pts, st_ = [], []
    for s in strides:
        c = torch.arange(size // s, dtype=torch.float) * s + s / 2
        gy, gx = torch.meshgrid(c, c, indexing="ij")
        pts.append(torch.stack((gx, gy), -1).view(-1, 2))
        st_.append(torch.full((len(c) ** 2,), s))
    return torch.cat(pts), torch.cat(st_)


def test_small_box_rule_hand_computed_candidates() -> None:
    pts, strides = level_points()
    # 2.5 x 2.5 px between the centres of every level (4, 12, ... at stride 8; 8, 24, ... at 16; 16, 48 at 32)
    gt = torch.tensor([[[5.0, 5.0, 7.5, 7.5]]])
    assert not anchors_in_boxes(pts, gt).any()  # without the rule: no candidate at all
    # widened to 16 x 16 about (6.25, 6.25): (-1.75, 14.25) on both axes holds the stride-8 centres 4 and 12
    # (four anchors) and the stride-16 centre 8 (one); the stride-32 centre 16 lies outside
    cand = anchors_in_boxes(pts, enlarge_small_boxes(gt, 16.0))[0, 0]
    got = {(float(x), float(y), int(s)) for (x, y), s in zip(pts[cand], strides[cand])}
    assert got == {(4.0, 4.0, 8), (12.0, 4.0, 8), (4.0, 12.0, 8), (12.0, 12.0, 8), (8.0, 8.0, 16)}
    wide = torch.tensor([[[0.0, 20.0, 40.0, 26.0]]])  # 40 x 6: only the height is widened, to (15, 31)
    np.testing.assert_allclose(enlarge_small_boxes(wide, 16.0)[0, 0].numpy(), [0.0, 15.0, 40.0, 31.0])
    big = torch.tensor([[[3.0, 7.0, 40.0, 30.0]]])
    assert torch.equal(enlarge_small_boxes(big, 16.0), big)


@settings(max_examples=40, deadline=None)
@given(x=st.floats(0, 318), y=st.floats(0, 318), w=st.floats(1, 40), h=st.floats(1, 40))
def test_small_box_rule_leaves_no_box_without_a_candidate(x: float, y: float, w: float, h: float) -> None:
    pts, _ = level_points(320)
    box = torch.tensor([[[x, y, min(x + w, 320.0), min(y + h, 320.0)]]])
    assert anchors_in_boxes(pts, enlarge_small_boxes(box, 16.0)).sum() >= 1


def test_assigner_with_the_rule_gives_a_tiny_shoot_positives() -> None:
    pts, _ = level_points()
    a = len(pts)
    gt = torch.tensor([[[5.0, 5.0, 7.5, 7.5]]])
    pd = gt[0, 0].repeat(1, a, 1)  # every anchor predicts the GT box exactly
    args = (torch.full((1, a, 1), 0.5), pd, pts, torch.zeros(1, 1, dtype=torch.long), gt, torch.ones(1, 1, dtype=torch.bool))
    assert not TaskAlignedAssigner(topk=10)(*args).fg.any()
    fg = TaskAlignedAssigner(topk=10, min_box_px=16.0)(*args).fg[0]
    assert int(fg.sum()) == 5  # the five candidates above
    assert torch.equal(TaskAlignedAssigner(topk=10, min_box_px=16.0)(*args).boxes[0, fg], gt[0].expand(5, 4))


# ---------------------------------------------------------------------------------------------- bf16
def blob_targets(n: int = 2, size: int = 128, seed: int = 0) -> tuple[torch.Tensor, list[torch.Tensor]]:
    rng = np.random.default_rng(seed)
    images = torch.from_numpy(rng.uniform(0, 1, (n, 3, size, size)).astype(np.float32))
    targets = []
    for _ in range(n):
        rows = []
        for _ in range(3):
            x, y = rng.uniform(10, size - 40, 2)
            w, h = rng.uniform(12, 30, 2)
            kp = np.stack([np.linspace(x, x + w, 8), np.linspace(y, y + h, 8), np.full(8, 2.0)], 1).ravel()
            rows.append(np.concatenate([[0, x, y, x + w, y + h], kp]))
        targets.append(torch.tensor(np.array(rows), dtype=torch.float32))
    return images, targets


@pytest.mark.skipif("not __import__('perception.train.trainer', fromlist=['x']).cpu_bf16_supported()",
                    reason="this CPU has no native bfloat16")
@pytest.mark.parametrize("name", ["ecs-tea", "yolo11n-pose"])
def test_bf16_channels_last_loss_matches_fp32_at_init(name: str) -> None:
    from perception.train.trainer import forward_loss

    torch.manual_seed(0)
    model = build_model(name).train()
    images, targets = blob_targets()
    loss_fn = Loss(model)
    with torch.no_grad():
        ref, ref_items = forward_loss(model, loss_fn, images, targets, bf16=False)
        model.to(memory_format=torch.channels_last)
        got, got_items = forward_loss(model, loss_fn, images.contiguous(memory_format=torch.channels_last), targets,
                                      bf16=True)
    assert got.dtype == torch.float32
    assert abs(got.item() - ref.item()) <= 0.02 * ref.item(), (got.item(), ref.item())
    torch.testing.assert_close(got_items, ref_items, rtol=0.05, atol=0.01)


def test_bf16_choice_falls_back_without_support(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    from perception.train import trainer

    monkeypatch.setattr(trainer.torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    monkeypatch.setattr(trainer.torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    assert trainer.cpu_bf16_supported() is False


def test_trainer_defaults_are_the_cpu_recipe() -> None:
    from perception.train.trainer import TrainConfig

    c = TrainConfig(data="x")
    assert c.nbs == 16 and c.square and c.small_box_px == 16.0 and c.bf16 is None
    assert AugmentConfig().mosaic_canvas_scale == 2.0


@pytest.fixture(scope="module")
def marked_data(tmp_path_factory):
    """A 6-image synthetic dataset (train 4, val 2) of marked shoots: enough to build a Trainer."""
    from perception.data.splits import SplitConfig
    from perception.data.writer import write_dataset

    rng = np.random.default_rng(3)
    out = tmp_path_factory.mktemp("marked")
    write_dataset([marked_sample(rng, 128, 96, 2, file_name=f"m{k}.png") for k in range(6)], out,
                  splits=SplitConfig(4 / 6, 2 / 6, 0.0))
    return out


@pytest.mark.parametrize("bf16", [False, True])
def test_trainer_memory_format_and_square_batches(marked_data, tmp_path, bf16: bool) -> None:
    from perception.train.trainer import TrainConfig, Trainer, cpu_bf16_supported

    if bf16 and not cpu_bf16_supported():
        pytest.skip("no native bfloat16 on this CPU")
    t = Trainer(TrainConfig(data=str(marked_data), model="ecs-tea", epochs=1, imgsz=96, batch=2, out=str(tmp_path),
                            threads=1, bf16=bf16))
    assert t.bf16 is bf16
    weight = next(p for p in t.model.parameters() if p.ndim == 4 and p.shape[-1] > 1 and p.shape[1] > 1)
    assert weight.is_contiguous(memory_format=torch.channels_last) is bf16
    images, targets, _ = next(t.train_set.batches(2, np.random.default_rng(0)))
    assert images.shape == (2, 3, 96, 96)
    t.train_epoch(0, progress=False)
    assert all(torch.isfinite(p).all() for p in t.model.parameters())


def test_rect_and_square_shapes(marked_data) -> None:
    from perception.train.dataset import PoseDataset

    assert PoseDataset(marked_data, "train", 128, augment=AugmentConfig()).shape == (96, 128)
    square = PoseDataset(marked_data, "train", 128, augment=AugmentConfig(), square=True)
    assert square.shape == (128, 128)
    images, targets, _ = next(square.batches(4, np.random.default_rng(0)))
    assert images.shape == (4, 3, 128, 128)
    for t in targets:  # targets are in input pixels of the square
        assert (t[:, 1:5] >= -0.5 - 1e-4).all() and (t[:, 1:5] <= 127.5 + 1e-4).all()
