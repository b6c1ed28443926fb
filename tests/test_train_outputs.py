"""`teasim train` and the output policy (issue 13): an earlier run is replaced only with --overwrite, and then
only once the new run is complete; --export naming a folder is refused before any training."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import sim  # noqa: F401
from harvest.cli import main

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    from harvest.dataset_render import RenderConfig, render_dataset
    from perception.data.splits import SplitConfig

    out = tmp_path_factory.mktemp("data")
    render_dataset(RenderConfig(images=4, seed=23, images_per_tree=4, distance_m=(0.4, 0.8)), out,
                   splits=SplitConfig(0.5, 0.5, 0.0))
    return out


def _train(data: Path, out: Path, *extra: str) -> int:
    return main(["train", "--data", str(data), "--model", "yolo11n-pose", "--epochs", "1", "--imgsz", "128",
                 "--batch", "1", "--nbs", "2", "--close-mosaic", "1", "--threads", "1", "--out", str(out), *extra])


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_a_second_run_needs_overwrite_and_then_replaces_the_run_whole(tiny_data, tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(tiny_data, run) == 0
    first = _snapshot(run)
    assert {"last.pt", "best.pt", "results.csv", "config.json"} <= set(first)
    assert _train(tiny_data, run, "--seed", "1") == 2
    assert "--overwrite" in capsys.readouterr().err
    assert _snapshot(run) == first
    assert _train(tiny_data, run, "--seed", "1", "--overwrite") == 0
    second = _snapshot(run)
    assert set(second) == set(first) and second["last.pt"] != first["last.pt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial folder left
    assert '"out": "' + str(run) + '"' in second["config.json"].decode()


def test_export_to_a_folder_is_refused_before_training(tiny_data, tmp_path, capsys):
    (tmp_path / "dir").mkdir()
    assert _train(tiny_data, tmp_path / "run", "--export", str(tmp_path / "dir")) == 2
    assert "--export" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_ablate_refuses_an_earlier_ablation_and_resumes_only_with_the_same_settings(tiny_data, tmp_path, capsys):
    out = tmp_path / "abl"
    argv = ["ablate", "--data", str(tiny_data), "--models", "yolo11n-pose", "--epochs", "1", "--imgsz", "128",
            "--batch", "1", "--nbs", "2", "--close-mosaic", "1", "--split", "val", "--threads", "1", "--out", str(out)]
    assert main(argv) == 0
    table = (out / "ablation.md").read_bytes()
    assert main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0  # everything finished: nothing retrained, the table rebuilt
    assert b"| yolo11n-pose |" in table and b"| yolo11n-pose |" in (out / "ablation.md").read_bytes()
    argv[argv.index("--epochs") + 1] = "2"
    assert main([*argv, "--resume"]) == 2
    assert "epochs" in capsys.readouterr().err


def test_ablate_trains_every_model_with_the_recipe_flags(tiny_data, tmp_path, capsys):
    """--no-field-aug and --small-box-px reach each model's saved training config, the table's header and the
    settings a resume is checked against."""
    import json

    out = tmp_path / "abl"
    argv = ["ablate", "--data", str(tiny_data), "--models", "yolo11n-pose", "--epochs", "1", "--imgsz", "128",
            "--batch", "1", "--nbs", "2", "--close-mosaic", "1", "--split", "val", "--threads", "1", "--out", str(out),
            "--no-field-aug", "--small-box-px", "0"]
    assert main(argv) == 0
    saved = json.loads((out / "yolo11n-pose" / "config.json").read_text())
    assert saved["small_box_px"] == 0.0
    assert saved["augment"]["fog_probability"] == 0.0 and saved["augment"]["rotation_probability"] == 0.0
    assert "the paper's field set off, small-box rule 0 px" in (out / "ablation.md").read_text()
    assert main([*argv[:-3], "--resume"]) == 2  # started with the field set off and the rule at 0
    err = capsys.readouterr().err
    assert "no_field_aug" in err and "small_box_px" in err


def test_augment_flags_reach_the_saved_config_and_bad_ones_are_refused_before_training(tiny_data, tmp_path, capsys):
    import json

    run = tmp_path / "aug"
    assert _train(tiny_data, run, "--no-field-aug", "--augment", "fog_probability=0.3", "--augment",
                  "occlusion_count_max=2", "--mosaic-canvas", "1") == 0
    saved = json.loads((run / "config.json").read_text())["augment"]
    # the field set off, then the explicit override wins over it; integers stay integers
    assert saved == {"mosaic_canvas_scale": 1.0, "rotation_probability": 0.0, "occlusion_probability": 0.0,
                     "brightness_probability": 0.0, "fog_probability": 0.3, "rain_probability": 0.0,
                     "blur_probability": 0.0, "noise_probability": 0.0, "occlusion_count_max": 2}
    for bad, named in (("fog=0.3", "fog=0.3"), ("fog_probability=1.5", "augment.fog_probability"),
                       ("occlusion_count_max=2.5", "augment.occlusion_count_max"), ("blur_sigma_px_min=9", "blur_sigma_px_min")):
        assert _train(tiny_data, tmp_path / "bad", "--augment", bad) == 2
        assert named in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()
