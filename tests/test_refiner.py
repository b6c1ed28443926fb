"""The pick-point refiner (perception.refiner, issue 15 item 4): crops, the soft-argmax's pixel convention, the
one weights loader, the second stage in the detector and validation, and that its training learns (seeded)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from perception.errors import ConfigError, WeightsError
from perception.keypoints import KEYPOINT_NAMES, PICK_INDEX
from perception.model.refiner import RefinerNet
from perception.refiner import PickRefiner, RefinerConfig, crop_origin, cut_crops
from perception.train.weights import read_refiner, read_weights, save_refiner

torch.set_num_threads(1)


def _uniform_net(k: int, width: int = 8) -> RefinerNet:
    """A network whose heatmaps are flat: the soft-argmax is then the mean of the cell centres."""
    net = RefinerNet(k, width)
    with torch.no_grad():
        net.heat.weight.zero_()
        net.heat.bias.zero_()
    return net.eval()


def test_crops_are_original_pixels_with_repeated_borders() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    origin = crop_origin(np.array([[20.4, 10.6]]), 8)
    assert origin.tolist() == [[16, 7]]  # round(20.4) - 4, round(10.6) - 4
    crop = cut_crops(rgb, origin, 8)[0]
    assert np.array_equal(crop, rgb[7:15, 16:24])
    corner = cut_crops(rgb, np.array([[-3, -2]]), 8)[0]
    assert np.array_equal(corner[2:, 3:], rgb[:6, :5])
    assert np.array_equal(corner[0, 0], rgb[0, 0]) and np.array_equal(corner[1, 7], rgb[0, 4])


def test_soft_argmax_of_a_flat_heatmap_is_the_crop_centre() -> None:
    for s in (32, 48):
        xy = _uniform_net(2)(torch.rand(3, 3, s, s))
        assert torch.allclose(xy, torch.full_like(xy, (s - 1) / 2), atol=1e-4)


def test_soft_argmax_follows_a_peaked_heatmap() -> None:
    net = _uniform_net(1)
    peak = torch.full((1, 1, 16, 16), -30.0)
    peak[0, 0, 5, 9] = 30.0  # cell (row 5, column 9) covers crop pixels x 18-19, y 10-11
    net.heatmaps = lambda x, wide=None: peak.expand(len(x), -1, -1, -1)
    assert torch.allclose(net(torch.rand(1, 3, 32, 32)), torch.tensor([[[18.5, 10.5]]]), atol=1e-3)


def test_refine_moves_only_the_configured_keypoints(tmp_path: Path) -> None:
    cfg = RefinerConfig(crop_px=32, keypoints=("leaf3_node", "pick_point"), width=8, max_shift_px=10.0)
    refiner = PickRefiner(_uniform_net(2), cfg)
    kp = np.zeros((2, 8, 3))
    kp[:, :, 0], kp[:, :, 1], kp[:, :, 2] = 100.0, 80.0, 0.9
    kp[0, PICK_INDEX, :2] = (40.2, 30.7)
    kp[1, PICK_INDEX, :2] = (60.0, 50.0)
    kp[0, KEYPOINT_NAMES.index("leaf3_node"), :2] = (44.0, 27.0)  # within 10 px of the flat net's answer
    out = refiner.refine(np.zeros((120, 160, 3), np.uint8), kp)
    # flat heatmaps answer the crop centre: origin round(c) - 16, plus 15.5
    np.testing.assert_allclose(out[0, PICK_INDEX, :2], (39.5, 30.5), atol=1e-3)
    np.testing.assert_allclose(out[0, KEYPOINT_NAMES.index("leaf3_node"), :2], (39.5, 30.5), atol=1e-3)
    np.testing.assert_allclose(out[1, KEYPOINT_NAMES.index("leaf3_node"), :2], (100.0, 80.0))  # 50 px away: kept
    np.testing.assert_allclose(out[:, :6], kp[:, :6])
    np.testing.assert_allclose(out[..., 2], kp[..., 2])
    assert refiner.refine(np.zeros((8, 8, 3), np.uint8), np.zeros((0, 8, 3))).shape == (0, 8, 3)


def test_refiner_file_round_trip_and_named_errors(tmp_path: Path) -> None:
    torch.manual_seed(3)
    cfg = RefinerConfig(crop_px=32, keypoints=("pick_point",), width=8)
    net = RefinerNet(1, 8).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    path = save_refiner(net, cfg.to_dict(), tmp_path / "r.pt", {"seed": 3})
    loaded = PickRefiner.load(path)
    assert loaded.config == cfg and loaded.meta == {"seed": 3}
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():  # fused half-precision weights against the float32 original
        assert torch.allclose(loaded.net(x), net(x), atol=0.05)
    with pytest.raises(WeightsError, match="r.pt.*not know"):
        read_weights(path)  # a refiner is not a pose model
    from perception.model import build_model
    from perception.train.weights import save_weights

    pose = save_weights(build_model("ecs-tea"), "ecs-tea", 320, tmp_path / "pose.pt")
    with pytest.raises(WeightsError, match="pose.pt.*'ecs-tea' weights, not a 'pick-refiner'"):
        read_refiner(pose)
    bad = save_refiner(net, {**cfg.to_dict(), "crop_px": 30}, tmp_path / "bad.pt")
    with pytest.raises(WeightsError, match="bad.pt.*crop_px"):
        PickRefiner.load(bad)


@pytest.mark.parametrize("kw, field", [({"crop_px": 36}, "refiner.crop_px"), ({"keypoints": ("stem",)},
                                        "refiner.keypoints[0]"), ({"keypoints": ()}, "refiner.keypoints"),
                                       ({"max_shift_px": 0.0}, "refiner.max_shift_px")])
def test_bad_config_names_the_field(kw, field) -> None:
    with pytest.raises(ConfigError) as err:
        RefinerConfig(**kw)
    assert err.value.field == field


def _marked_dataset(root: Path, images: int, seed: int) -> Path:
    from perception.data.splits import SplitConfig
    from perception.data.synthetic import marked_sample
    from perception.data.writer import write_dataset

    rng = np.random.default_rng(seed)
    samples = [marked_sample(rng, 96, 80, n_instances=1, margin_px=12, radius_px=2, file_name=f"m{i}")
               for i in range(images)]
    write_dataset(samples, root, splits=SplitConfig(0.75, 0.25, 0.0))
    return root


def test_training_learns_the_pick_mark_and_is_seeded(tmp_path: Path) -> None:
    """On images whose pick point is a coloured disc, a short run brings the val error far below the displacement
    it starts from; the same seed gives the same weights."""
    from perception.train.refine import RefineTrainConfig, train_refiner

    data = _marked_dataset(tmp_path / "ds", 96, 0)

    def config(name: str, epochs: int) -> RefineTrainConfig:
        return RefineTrainConfig(data=(str(data),), out=str(tmp_path / name), epochs=epochs, batch=16, lr0=4e-3,
                                 crop_px=32, keypoints=("pick_point",), width=8, jitter_px=4.0, wide_jitter_px=6.0,
                                 max_offset_px=8.0, min_side_px=0.0, seed=5, threads=1, bf16=False)

    learnt = train_refiner(config("long", 12), progress=False)
    assert learnt["start_px_median"] > 4.0
    assert learnt["pick_point_px_median"] < 1.0, learnt  # the disc is 5 px wide
    assert (tmp_path / "long" / "results.csv").read_text().count("\n") == 13  # header + one row an epoch
    for name in ("a", "b"):
        train_refiner(config(name, 1), progress=False)
    a, b = (read_refiner(tmp_path / n / "refiner.pt")[0] for n in ("a", "b"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_hop_displacements_run_along_the_stem_and_leave_old_recipes_alone() -> None:
    """A hop draw moves the crop centre along the true pick-to-leaf3-node vector by at most hop_span of it (with no
    jitter it is parallel to the vector, to the rounding); hop_fraction 0 draws exactly what it drew before."""
    from perception.train.refine import RefineTrainConfig, displacements

    stem = np.tile([[3.0, -12.0]], (400, 1))  # up the stem, 12.4 px
    hop = RefineTrainConfig(data=("x",), jitter_px=0.0, wide_jitter_px=0.0, hop_fraction=1.0, hop_span=2.0,
                            max_offset_px=40.0)
    d = displacements(np.random.default_rng(1), 400, hop, stem).astype(float)
    u = stem[0] / np.linalg.norm(stem[0])
    along, beside = d @ u, np.abs(d[:, 0] * u[1] - d[:, 1] * u[0])
    assert beside.max() <= np.sqrt(0.5) + 1e-9  # rounding to whole pixels only
    assert np.abs(along).max() <= 2.0 * np.linalg.norm(stem[0]) + 1.0
    assert (along > 12).sum() > 50 and (along < -12).sum() > 50  # both ways, beyond one node spacing
    capped = displacements(np.random.default_rng(1), 400, RefineTrainConfig(
        data=("x",), hop_fraction=1.0, hop_span=8.0, max_offset_px=20.0), stem * 4)
    assert np.linalg.norm(capped, axis=1).max() <= 20.0 + 1.0
    old = RefineTrainConfig(data=("x",))
    assert np.array_equal(displacements(np.random.default_rng(2), 50, old),
                          displacements(np.random.default_rng(2), 50, old, stem[:50]))
    with pytest.raises(ConfigError, match="stem"):
        displacements(np.random.default_rng(1), 4, hop)


def test_the_detector_runs_the_second_stage_when_asked(tmp_path: Path) -> None:
    """make_detector('ecs-tea', refiner=FILE): every detection's refined keypoints come from the refiner (a flat one
    answers its crop's centre, round(pick) - 0.5), the others and the scores stay the detector's."""
    from perception.localize import LocalizeError, make_detector

    cfg = RefinerConfig(crop_px=32, keypoints=("leaf3_node", "pick_point"), width=8, max_shift_px=500.0)
    path = save_refiner(_uniform_net(2), cfg.to_dict(), tmp_path / "flat.pt")
    rgb = np.random.default_rng(1).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    plain = make_detector("ecs-tea")
    refined = make_detector("ecs-tea", refiner=path)
    for det in (plain, refined):
        det.kpt_conf, det.predictor.conf, det.predictor.max_det = 0.0, 0.0, 5
    a, b = plain.detect(rgb), refined.detect(rgb)
    assert len(a) == len(b) == 5
    for p, r in zip(a, b):
        pick = np.floor(p.keypoints_px[PICK_INDEX] + 0.5) - 0.5
        np.testing.assert_allclose(r.keypoints_px[PICK_INDEX], pick, atol=1e-3)
        np.testing.assert_allclose(r.keypoints_px[KEYPOINT_NAMES.index("leaf3_node")], pick, atol=1e-3)
        np.testing.assert_allclose(r.keypoints_px[:6], p.keypoints_px[:6], atol=1e-4)
        assert r.score == p.score
    with pytest.raises(LocalizeError, match="refiner"):
        make_detector("oracle", refiner=path)


def test_the_episode_config_names_a_bad_refiner(tmp_path: Path) -> None:
    from harvest.episode import EpisodeConfig

    weights = tmp_path / "r.pt"
    weights.write_bytes(b"")
    assert EpisodeConfig.from_dict({"pick_refiner": str(weights)}).pick_refiner == str(weights)
    assert EpisodeConfig.from_dict({"pick_refiner": ""}).pick_refiner == ""  # off
    assert EpisodeConfig.from_dict({"pick_refiner": None}).pick_refiner == ""  # off, as records before it was on
    for bad in (3, None, str(tmp_path / "missing.pt")):
        with pytest.raises(ConfigError) as err:
            EpisodeConfig(pick_refiner=bad)
        assert err.value.field == "pick_refiner" and err.value.value == bad
    # the oracle never runs the refiner, so its file is not asked for
    assert EpisodeConfig(detector="oracle", pick_refiner=str(tmp_path / "missing.pt")).detector == "oracle"


def test_the_default_episode_refines_ecs_tea_with_the_shipped_refiner() -> None:
    """The episode's default refiner is the shipped file, found like the shipped detector (the installed assets),
    and it loads through the one weights loader as a refiner of the pick point."""
    import assets
    from harvest.episode import EpisodeConfig
    from perception.ecs_tea_detector import DEFAULT_WEIGHTS

    default = Path(EpisodeConfig().pick_refiner)
    assert default == assets.path("weights/pick-refiner.pt") and default.parent == DEFAULT_WEIGHTS.parent
    assert default.is_file()
    refiner = PickRefiner.load(default)
    assert "pick_point" in refiner.config.keypoints
    assert EpisodeConfig().detector == "ecs-tea"


def test_the_oracle_episode_never_refines() -> None:
    """The default refiner is ECS-Tea's second stage only: an oracle episode's detector is the plain oracle, an
    ECS-Tea one's runs the shipped refiner, and pick_refiner = "" turns it off."""
    import sim  # noqa: F401  (MUJOCO_GL before mujoco)
    from harvest.episode import Episode, EpisodeConfig
    from perception.detector import OracleDetector
    from sim.scene import Scene, SceneConfig

    scene_cfg = SceneConfig.from_toml(Path(__file__).resolve().parent.parent / "assets" / "scenes" / "ci.toml")
    scene = Scene(scene_cfg)
    oracle = Episode(EpisodeConfig(scene=scene_cfg, detector="oracle"), scene=scene)
    assert oracle.refiner is None and isinstance(oracle.localizer.detector, OracleDetector)
    ecs = Episode(EpisodeConfig(scene=scene_cfg), scene=scene)
    assert isinstance(ecs.localizer.detector.predictor.refiner, PickRefiner)
    off = Episode(EpisodeConfig(scene=scene_cfg, pick_refiner=""), scene=scene)
    assert off.refiner is None and off.localizer.detector.predictor.refiner is None


def test_downsample_is_the_block_mean() -> None:
    from perception.refiner import downsample

    crops = np.arange(2 * 6 * 6 * 3, dtype=np.uint8).reshape(2, 6, 6, 3)
    out = downsample(crops, 3)
    assert out.shape == (2, 2, 2, 3)
    assert out[1, 0, 1, 2] == pytest.approx(crops[1, 0:3, 3:6, 2].astype(float).mean())


def test_a_wide_view_refiner_sees_at_run_time_what_it_was_trained_on(tmp_path: Path) -> None:
    """The training crops' wide view (no augmentation, no shift) is the run-time refiner's: the context_px crop on
    the rounded pick point averaged down; its file round-trips; a bad context_px names the field."""
    from perception.refiner import crops_tensor, downsample
    from perception.train.dataset import load_split
    from perception.train.refine import RefineTrainConfig, batch_crops, crop_set

    data = _marked_dataset(tmp_path / "ds", 4, 1)
    cfg = RefineTrainConfig(data=(str(data),), crop_px=32, context_px=64, keypoints=("pick_point",), width=8,
                            max_offset_px=4.0, min_side_px=0.0)
    cs = crop_set((data,), "train", cfg)
    crops, wide, tgt, mask = batch_crops(cs, np.arange(len(cs)), np.zeros((len(cs), 2), np.int64), cfg)
    samples = [(s.image, inst.keypoints[PICK_INDEX]) for s in load_split(data, "train")
               for inst in s.instances if inst.visibility[PICK_INDEX]]
    assert len(samples) == len(cs) and wide is not None and wide.shape == crops.shape == (len(cs), 3, 32, 32)
    for i, (image, pick) in enumerate(samples):
        c = cut_crops(image, crop_origin(pick[None], 64), 64)
        assert torch.allclose(wide[i], crops_tensor(downsample(c, 2))[0])
        assert torch.equal(crops[i], crops_tensor(cut_crops(image, crop_origin(pick[None], 32), 32))[0])
        np.testing.assert_allclose(tgt[i, 0].numpy(), pick - crop_origin(pick[None], 32)[0], atol=1e-4)
    net = RefinerNet(1, 8, context=2).eval()
    with pytest.raises(ValueError, match="wide"):
        net(crops)
    rc = cfg.refiner_config()
    path = save_refiner(net, rc.to_dict(), tmp_path / "w.pt")
    loaded = PickRefiner.load(path)
    assert loaded.config.context_px == 64 and loaded.config.context == 2
    kp = np.zeros((1, 8, 3))
    kp[0, :, :2] = samples[0][1]
    with torch.no_grad():
        want = net(crops[:1], wide[:1]).numpy()[0, 0] + crop_origin(samples[0][1][None], 32)[0]
    np.testing.assert_allclose(loaded.refine(samples[0][0], kp)[0, PICK_INDEX, :2], want, atol=0.1)
    with pytest.raises(ConfigError) as err:
        RefinerConfig(crop_px=32, context_px=40)
    assert err.value.field == "refiner.context_px"
