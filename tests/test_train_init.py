"""Warm start (`teasim train --init`) and training on several dataset folders (`--data A --data B`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import sim  # noqa: F401

torch.set_num_threads(1)


def _render(out: Path, seed: int) -> Path:
    from harvest.dataset_render import RenderConfig, render_dataset
    from perception.data.splits import SplitConfig

    render_dataset(RenderConfig(images=2, seed=seed, images_per_tree=2, distance_m=(0.4, 0.8)), out,
                   splits=SplitConfig(0.5, 0.5, 0.0))
    return out


@pytest.fixture(scope="module")
def two_sets(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("data")
    return _render(root / "a", 31), _render(root / "b", 32)


def _config(data, out: Path, **kw):
    from perception.train.trainer import TrainConfig

    return TrainConfig(data=data, model=kw.pop("model", "yolo11n-pose"), epochs=1, imgsz=128, batch=1, out=str(out),
                       nbs=1, close_mosaic=0, warmup_epochs=0, threads=1, **kw)


def test_several_folders_concatenate_their_splits(two_sets) -> None:
    from perception.train.dataset import PoseDataset, load_split

    a, b = two_sets
    for split in ("train", "val"):
        mixed = PoseDataset([a, b], split, 128, augment=None)
        parts = load_split(a, split) + load_split(b, split)
        assert len(mixed) == len(parts) == 2
        assert [s.file_name for s in mixed.originals] == [s.file_name for s in parts]
        assert [len(s.instances) for s in mixed.samples] == [len(s.instances) for s in parts]
    assert PoseDataset(str(a), "train", 128).roots == (a,)


def test_init_loads_the_weights_with_a_fresh_schedule(two_sets, tmp_path: Path) -> None:
    from perception.model import build_model
    from perception.train.trainer import Trainer
    from perception.train.weights import save_weights

    torch.manual_seed(7)
    source = build_model("yolo11n-pose")
    with torch.no_grad():  # make the source differ from any seeded fresh model
        for p in source.parameters():
            p.add_(0.01 * torch.randn_like(p))
    path = save_weights(source, "yolo11n-pose", 128, tmp_path / "w.pt")
    t = Trainer(_config(str(two_sets[0]), tmp_path / "run", init=str(path)))
    expected = {k: v.half().float() if v.is_floating_point() else v for k, v in source.state_dict().items()}
    for k, v in t.model.state_dict().items():
        assert torch.equal(v, expected[k]), k
    for k, v in t.ema.ema.state_dict().items():
        assert torch.equal(v, expected[k]), k
    assert t.start_epoch == 0 and t.ema.updates == 0 and not t.optimizer.state
    fresh = Trainer(_config(str(two_sets[0]), tmp_path / "fresh"))
    assert not torch.equal(fresh.model.state_dict()["backbone.l0.conv.weight"], expected["backbone.l0.conv.weight"])


def test_init_from_a_checkpoint_and_mixed_data_through_the_cli(two_sets, tmp_path: Path) -> None:
    from harvest.cli import main

    a, b = two_sets
    run1, run2 = tmp_path / "r1", tmp_path / "r2"
    common = ["--model", "yolo11n-pose", "--epochs", "1", "--imgsz", "128", "--batch", "1", "--nbs", "1",
              "--close-mosaic", "0", "--warmup-epochs", "0", "--threads", "1"]
    assert main(["train", "--data", str(a), "--data", str(b), "--out", str(run1), *common]) == 0
    saved = json.loads((run1 / "config.json").read_text())
    assert saved["data"] == [str(a), str(b)] and saved["init"] is None
    ckpt = torch.load(run1 / "last.pt", weights_only=True)
    assert tuple(ckpt["config"]["data"]) == (str(a), str(b))

    from perception.train.trainer import Trainer

    t = Trainer(_config((str(a), str(b)), run2, init=str(run1 / "last.pt")))  # a checkpoint: its EMA weights
    assert len(t.train_set) == 2
    for k, v in t.model.state_dict().items():
        assert torch.equal(v, ckpt["ema"][k].float() if v.is_floating_point() else ckpt["ema"][k]), k

    assert main(["train", "--data", str(a), "--out", str(run2), "--init", str(run1 / "best.pt"), "--lr0", "0.002",
                 *common]) == 0
    saved = json.loads((run2 / "config.json").read_text())
    assert saved["init"] == str(run1 / "best.pt") and saved["lr0"] == 0.002
    resumed = Trainer(_config("", run2), resume=True)  # resume keeps the saved data and init, loads last.pt
    assert resumed.start_epoch == 1 and resumed.config.init == str(run1 / "best.pt")


def test_init_with_another_models_weights_is_refused(two_sets, tmp_path: Path) -> None:
    from perception.errors import ConfigError
    from perception.model import build_model
    from perception.train.trainer import Trainer
    from perception.train.weights import save_weights

    path = save_weights(build_model("ecs-tea"), "ecs-tea", 128, tmp_path / "ecs.pt")
    with pytest.raises(ConfigError, match=r"init.*'ecs-tea' weights, not 'yolo11n-pose'"):
        Trainer(_config(str(two_sets[0]), tmp_path / "run", init=str(path)))


def test_empty_data_list_is_refused() -> None:
    from perception.errors import ConfigError
    from perception.train.trainer import TrainConfig

    with pytest.raises(ConfigError, match="data"):
        TrainConfig(data=())
