"""Bad input through the real `teasim` entry point: a non-zero exit, no traceback, and a message that names
the flag, the config key or the file (issue 13). Library-level cases for label files follow."""

from __future__ import annotations

import json
import re

import pytest

from harvest.cli import main

CI = "assets/scenes/ci.toml"


def _toml(tmp_path, text: str) -> str:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    return str(f)


def _binary(tmp_path) -> str:
    f = tmp_path / "binary.toml"
    f.write_bytes(bytes(range(256)) * 4)
    return str(f)


def _empty_dir(tmp_path) -> str:
    (tmp_path / "empty").mkdir()
    return str(tmp_path / "empty")


CASES = [
    # teasim scene: runaway or impossible sizes
    ("scene-seconds-inf", lambda t: ["scene", "--seconds", "inf"], "--seconds"),
    ("scene-seconds-huge", lambda t: ["scene", "--seconds", "1e6"], "--seconds"),
    ("scene-no-frame", lambda t: ["scene", "--seconds", "1", "--fps", "0.4"], "--fps"),
    ("scene-fps-huge", lambda t: ["scene", "--fps", "1e6"], "--fps"),
    ("scene-standoff-1e6", lambda t: ["scene", "--standoff-m", "1e6"], "--standoff-m"),
    ("scene-wind-inf", lambda t: ["scene", "--wind-speed", "inf"], "--wind-speed"),
    ("scene-seed-negative", lambda t: ["scene", "--seed", "-1"], "--seed"),
    # teasim episode: flags and config files
    ("episode-frames-1e9", lambda t: ["episode", "--frames", "1000000000"], "--frames"),
    ("episode-threads-0", lambda t: ["episode", "--threads", "0"], "--threads"),
    ("episode-trees-0", lambda t: ["episode", "--trees", "0"], "--trees"),
    ("episode-wind-inf-names-the-flag", lambda t: ["episode", "--wind-speed", "inf"], "--wind-speed"),
    ("episode-binary-toml", lambda t: ["episode", "--config", _binary(t)], "binary.toml"),
    ("episode-kp-length-1", lambda t: ["episode", "--config", _toml(t, "[arm]\nkp_nm_per_rad = [2000.0]\n")],
     "arm.kp_nm_per_rad"),
    ("episode-base-length-2", lambda t: ["episode", "--config", _toml(t, "[arm]\nbase_pos_m = [1.0, 2.0]\n")],
     "arm.base_pos_m"),
    ("episode-survey-strings", lambda t: ["episode", "--config", _toml(t, '[arm]\nsurvey_q_rad = ["a","b","c","d","e","f"]\n')],
     "arm.survey_q_rad"),
    ("episode-shadows-no", lambda t: ["episode", "--config", _toml(t, '[lighting]\nshadows = "no"\n')], "lighting.shadows"),
    ("episode-n-modes-float", lambda t: ["episode", "--config", _toml(t, "[wind]\nn_modes = 1e8\n")], "wind.n_modes"),
    ("episode-out-is-a-file", lambda t: ["episode", "--detector", "oracle", "--config", CI, "--targets", "1",
                                         "--out", str(_file(t))], "taken"),
    # teasim dataset
    ("dataset-images-1e9", lambda t: ["dataset", "--images", "1000000000", "--out", str(t / "ds")], "--images"),
    ("labelme-empty-folder", lambda t: ["dataset", "import-labelme", _empty_dir(t), "--out", str(t / "ds")],
     "no Labelme"),
    # teasim batch
    ("batch-seeds-reversed", lambda t: ["batch", "--seeds", "9-3", "--out", str(t / "b")], "--seeds"),
    # teasim val / predict: flags declared once (perception/train/options.py)
    ("val-batch-negative", lambda t: ["val", "--weights", ECS, "--data", str(t), "--batch", "-2"], "--batch"),
    ("val-batch-zero", lambda t: ["val", "--weights", ECS, "--data", str(t), "--batch", "0"], "--batch"),
    ("val-imgsz-negative", lambda t: ["val", "--weights", ECS, "--data", str(t), "--imgsz", "-320"], "--imgsz"),
    ("val-imgsz-33", lambda t: ["val", "--weights", ECS, "--data", str(t), "--imgsz", "33"], "multiple of 32"),
    ("val-imgsz-huge", lambda t: ["val", "--weights", ECS, "--data", str(t), "--imgsz", "100000"], "--imgsz"),
    ("val-device-tpu", lambda t: ["val", "--weights", ECS, "--data", str(t), "--device", "tpu"], "--device"),
    ("val-split-typo", lambda t: ["val", "--weights", ECS, "--data", str(t), "--split", "tset"], "--split"),
    ("val-empty-split", lambda t: ["val", "--weights", ECS, "--data", _empty_split(t)], "no image"),
    ("predict-iou-2", lambda t: ["predict", _image(t), "--iou", "2"], "--iou"),
    ("predict-conf-nan", lambda t: ["predict", _image(t), "--conf", "nan"], "--conf"),
    ("predict-kpt-conf-nan", lambda t: ["predict", _image(t), "--kpt-conf", "nan"], "--kpt-conf"),
    ("predict-empty-folder", lambda t: ["predict", _empty_dir(t)], "holds no image"),
    ("predict-missing-input", lambda t: ["predict", str(t / "nope.png")], "no such file"),
    # teasim train: flags from TrainConfig's declarations
    ("train-warmup-nan", lambda t: ["train", "--data", str(t), "--warmup-epochs", "nan"], "--warmup-epochs"),
    ("train-limit-negative", lambda t: ["train", "--data", str(t), "--limit", "-1"], "--limit"),
    ("train-close-mosaic-negative", lambda t: ["train", "--data", str(t), "--close-mosaic", "-5"], "--close-mosaic"),
    ("train-imgsz-33", lambda t: ["train", "--data", str(t), "--imgsz", "33"], "--imgsz"),
    ("train-lr0-zero", lambda t: ["train", "--data", str(t), "--lr0", "0"], "--lr0"),
    ("train-model-typo", lambda t: ["train", "--data", str(t), "--model", "yolo12"], "model"),
    ("train-device-tpu", lambda t: ["train", "--data", str(t), "--device", "tpu"], "device"),
]

ECS = "assets/weights/ecs-tea.pt"


def _empty_split(tmp_path) -> str:
    for sub in ("images/test", "labels/test"):
        (tmp_path / "ds0" / sub).mkdir(parents=True)
    return str(tmp_path / "ds0")


def _image(tmp_path) -> str:
    import cv2
    import numpy as np

    cv2.imwrite(str(tmp_path / "img.png"), np.zeros((48, 64, 3), np.uint8))
    return str(tmp_path / "img.png")


def _file(tmp_path):
    f = tmp_path / "taken"
    f.write_text("precious")
    return f


@pytest.mark.parametrize("name, argv, needle", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_a_named_error_not_a_traceback(tmp_path, capsys, name, argv, needle):
    args = argv(tmp_path)
    if "--out" not in args:
        args += ["--out", str(tmp_path / "out")]
    try:
        code = main(args)
    except SystemExit as exc:  # argparse refuses a flag value its declared check rejects
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "ds").exists()


@pytest.mark.parametrize("line, words", [
    ("0 0.5 0.5 1.5 0.2" + " 0.1 0.1 2" * 8, "outside [0, 1]"),  # a side in (1, 2] used to pass
    ("0 nan 0.5 0.2 0.2" + " 0.1 0.1 2" * 8, "non-finite"),
    ("0 0.5 0.5 0.2 0.2" + " 0.1 0.1 3" * 8, "visibility"),
])
def test_yolo_label_lines_name_file_and_line(tmp_path, line, words):
    from perception.data.errors import DatasetError
    from perception.data.yolo import load_yolo_labels

    f = tmp_path / "img.txt"
    f.write_text("0 0.5 0.5 0.2 0.2" + " 0.1 0.1 2" * 8 + "\n" + line + "\n")
    with pytest.raises(DatasetError, match=r"img.txt:2: .*" + re.escape(words)):
        load_yolo_labels(f, 640, 480)


def test_coco_negative_width_names_the_annotation(tmp_path):
    from perception.data.coco import load_coco
    from perception.data.errors import DatasetError

    f = tmp_path / "test.json"
    f.write_text(json.dumps({"images": [{"id": 1, "file_name": "a.png", "width": 64, "height": 48}],
                             "annotations": [{"image_id": 1, "bbox": [1, 1, -5, 4], "keypoints": [1, 1, 2] * 8}]}))
    with pytest.raises(DatasetError, match=r"test.json: annotation 0: bbox width and height must be >= 0"):
        load_coco(f)


@pytest.mark.parametrize("toml, key", [
    ("[wind]\nmean_speed_mps = 1e6\n", "wind.mean_speed_mps"),
    ("[tree]\nshoot_stem_radius_m = 5.0\n", "tree.shoot_stem_radius_m"),
    ("[tree]\ntwig_tip_radius_m = 0.009\n", "tree.twig_tip_radius_m"),
    ("[arm]\nbase_pos_m = [1000.0, 0.0, 1.6]\n", "arm.base_pos_m"),
])
def test_physically_impossible_scenes_are_refused_before_building(tmp_path, capsys, toml, key):
    assert main(["episode", "--config", _toml(tmp_path, toml), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err


def test_val_and_predict_refuse_to_replace_earlier_results_without_overwrite(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["predict", _image(tmp_path), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert sorted(before) == ["img.png", "predictions.json"]
    assert main(["predict", _image(tmp_path), "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["predict", _image(tmp_path), "--out", str(out), "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["img.png", "predictions.json"]
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "metrics.json").write_text("precious")
    assert main(["val", "--weights", ECS, "--data", str(tmp_path), "--out", str(tmp_path / "v")]) == 2
    assert (tmp_path / "v" / "metrics.json").read_text() == "precious"
