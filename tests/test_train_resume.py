"""The trainer: an interrupted run resumed from last.pt ends exactly where an uninterrupted one does."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

import sim  # noqa: F401

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    from harvest.dataset_render import RenderConfig, render_dataset
    from perception.data.splits import SplitConfig

    out = tmp_path_factory.mktemp("data")
    render_dataset(RenderConfig(images=4, seed=21, images_per_tree=4, distance_m=(0.4, 0.8)), out,
                   splits=SplitConfig(0.5, 0.5, 0.0))
    return out


def _config(data: Path, out: Path, **kw):
    from perception.train.trainer import TrainConfig

    return TrainConfig(data=str(data), model="yolo11n-pose", epochs=3, imgsz=128, batch=1, out=str(out), nbs=2,
                       close_mosaic=1, threads=1, **kw)


def test_resume_matches_uninterrupted_run(tiny_data: Path, tmp_path: Path) -> None:
    from perception.train.trainer import train

    train(_config(tiny_data, tmp_path / "full"), progress=False)
    part = train(_config(tiny_data, tmp_path / "part", stop_after=1), progress=False)
    assert part["last"]["epoch"] == 1
    resumed = train(_config(tiny_data, tmp_path / "part"), resume=True, progress=False)
    assert resumed["last"]["epoch"] == 3
    a = torch.load(tmp_path / "full" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "part" / "last.pt", weights_only=True)
    for key in ("model", "ema"):
        for name, value in a[key].items():
            assert torch.equal(value, b[key][name]), (key, name)
    with open(tmp_path / "part" / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    with open(tmp_path / "full" / "results.csv") as f:
        assert [r["train/box"] for r in csv.DictReader(f)] == [r["train/box"] for r in rows]
    assert (tmp_path / "part" / "results.png").stat().st_size > 0
    assert (tmp_path / "part" / "best.pt").exists()


def test_resume_without_checkpoint_is_an_error(tiny_data: Path, tmp_path: Path) -> None:
    from perception.data.errors import DatasetError
    from perception.train.trainer import Trainer

    with pytest.raises(DatasetError, match="nothing to resume"):
        Trainer(_config(tiny_data, tmp_path / "none"), resume=True)


def test_parameter_groups_and_schedule() -> None:
    from perception.model import build_model
    from perception.train.trainer import lr_factor, parameter_groups

    model = build_model("ecs-tea")
    biases, weights, norms = parameter_groups(model, 5e-4)
    assert weights["weight_decay"] == 5e-4 and biases["weight_decay"] == norms["weight_decay"] == 0.0
    assert all(p.ndim > 1 for p in weights["params"]) and all(p.ndim == 1 for p in norms["params"])
    n = sum(p.numel() for g in (biases, weights, norms) for p in g["params"])
    assert n == sum(p.numel() for p in model.parameters() if p.requires_grad)
    assert lr_factor(0, 10, 0.01) == 1.0 and lr_factor(10, 10, 0.01) == pytest.approx(0.01)


def test_prefetched_batches_train_the_same_weights(tiny_data: Path, tmp_path: Path) -> None:
    """Batches augmented ahead in a background thread are the in-line ones: the same weights to the last bit."""
    from perception.train.trainer import train

    train(_config(tiny_data, tmp_path / "inline", prefetch=0), progress=False)
    train(_config(tiny_data, tmp_path / "ahead", prefetch=3), progress=False)
    a = torch.load(tmp_path / "inline" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "ahead" / "last.pt", weights_only=True)
    assert a["config"]["prefetch"] == 0 and b["config"]["prefetch"] == 3
    for key in ("model", "ema"):
        for name, value in a[key].items():
            assert torch.equal(value, b[key][name]), (key, name)
