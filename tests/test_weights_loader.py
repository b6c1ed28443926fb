"""The one weights loader (issue 13): every bad weights file is a WeightsError naming the file and what is
wrong, through the library and through `teasim val` / `predict` / `train --resume`; good files still load."""

from __future__ import annotations

import os
import pickle

import pytest
import torch

from harvest.cli import main
from perception.errors import WeightsError
from perception.model import build_model
from perception.train.weights import half_state_dict, load_model, read_checkpoint, read_weights, save_weights

ECS = "assets/weights/ecs-tea.pt"
BASE = "assets/weights/yolo11n-pose.pt"


class _Evil:
    """A pickle that would run a shell command when unpickled without weights_only."""

    def __reduce__(self):
        return (os.system, ("touch /tmp/teasim-pwned",))


def _write(path, obj):
    torch.save(obj, path)
    return path


def _truncated(t):
    data = open(ECS, "rb").read()
    (t / "w.pt").write_bytes(data[: len(data) // 3])
    return t / "w.pt"


def _zero(t):
    (t / "w.pt").write_bytes(b"")
    return t / "w.pt"


def _random(t):
    (t / "w.pt").write_bytes(os.urandom(4096))
    return t / "w.pt"


def _other_model(t):  # the baseline's tensors under the ECS-Tea name
    base = torch.load(BASE, weights_only=True)
    return _write(t / "w.pt", {**base, "name": "ecs-tea"})


def _no_name(t):
    ecs = torch.load(ECS, weights_only=True)
    return _write(t / "w.pt", {k: v for k, v in ecs.items() if k != "name"})


def _unknown_name(t):
    ecs = torch.load(ECS, weights_only=True)
    return _write(t / "w.pt", {**ecs, "name": "resnet50"})


def _not_weights(t):
    return _write(t / "w.pt", {"hello": "world", "numbers": [1, 2, 3]})


def _evil(t):
    (t / "w.pt").write_bytes(pickle.dumps({"name": "ecs-tea", "state_dict": _Evil()}, protocol=2))
    return t / "w.pt"


def _nan(t):
    ecs = torch.load(ECS, weights_only=True)
    state = dict(ecs["state_dict"])
    key = next(k for k, v in state.items() if v.is_floating_point())
    state[key] = torch.full_like(state[key], float("nan"))
    return _write(t / "w.pt", {**ecs, "state_dict": state})


def _wrong_keypoints(t):  # a 17-keypoint (COCO person) head under the right name
    model = build_model("yolo11n-pose", kpt_shape=(17, 3))
    save_weights(model, "yolo11n-pose", 320, t / "w.pt")
    return t / "w.pt"


def _bad_imgsz(t):
    ecs = torch.load(ECS, weights_only=True)
    return _write(t / "w.pt", {**ecs, "imgsz": 333})


def _folder(t):
    (t / "w.pt").mkdir()
    return t / "w.pt"


BAD = [
    ("truncated", _truncated, "corrupt or truncated"),
    ("zero-bytes", _zero, "empty"),
    ("random-bytes", _random, "not a torch weights file"),
    ("other-models-tensors", _other_model, "does not fit"),
    ("no-name", _no_name, "no valid model name"),
    ("unknown-name", _unknown_name, "does not know"),
    ("not-weights", _not_weights, "not a teasim weights file"),
    ("code-in-pickle", _evil, "refused"),
    ("nan-values", _nan, "NaN"),
    ("17-keypoints", _wrong_keypoints, "17 keypoints"),
    ("imgsz-333", _bad_imgsz, "imgsz=333"),
    ("a-folder", _folder, "is a folder"),
    ("missing", lambda t: t / "nothing.pt", "no such weights file"),
]


@pytest.mark.parametrize("name, make, needle", BAD, ids=[b[0] for b in BAD])
def test_bad_weights_file_is_a_named_error(tmp_path, name, make, needle):
    path = make(tmp_path)
    with pytest.raises(WeightsError) as err:
        load_model(path)
    assert str(path) in str(err.value) and needle in str(err.value), str(err.value)
    assert not os.path.exists("/tmp/teasim-pwned")


@pytest.mark.parametrize("name, make, needle", [BAD[0], BAD[3], BAD[7], BAD[8]], ids=["truncated", "other", "evil", "nan"])
def test_val_and_predict_refuse_bad_weights_without_traceback(tmp_path, capsys, name, make, needle):
    path = make(tmp_path)
    img = tmp_path / "img.png"
    import cv2
    import numpy as np

    cv2.imwrite(str(img), np.zeros((48, 64, 3), np.uint8))
    for argv in (["val", "--weights", str(path), "--data", str(tmp_path), "--out", str(tmp_path / "v")],
                 ["predict", str(img), "--weights", str(path), "--out", str(tmp_path / "p")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert str(path) in err and needle in err and "Traceback" not in err, err
        assert not (tmp_path / "v").exists() and not (tmp_path / "p").exists()


def test_resume_refuses_a_shipped_weights_file_and_a_broken_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(open(ECS, "rb").read())
    with pytest.raises(WeightsError, match="not a training checkpoint.*--init"):
        read_checkpoint(run / "last.pt")
    assert main(["train", "--resume", "--out", str(run)]) == 2
    assert "last.pt" in capsys.readouterr().err
    (run / "last.pt").write_bytes(b"PK\x03\x04" + os.urandom(100))
    assert main(["train", "--resume", "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "corrupt or truncated" in err and "Traceback" not in err


def test_good_files_still_load_and_a_bare_state_dict_needs_its_name(tmp_path):
    model, imgsz, info = load_model(ECS)
    assert info["name"] == "ecs-tea" and imgsz % 32 == 0
    bare = _write(tmp_path / "bare.pt", half_state_dict(build_model("yolo11n-pose")))
    with pytest.raises(WeightsError, match="bare state dict"):
        read_weights(bare)
    assert read_weights(bare, "yolo11n-pose")[0] == "yolo11n-pose"
    with pytest.raises(WeightsError, match="holds 'ecs-tea' weights, not 'yolo11n-pose'"):
        read_weights(ECS, "yolo11n-pose")


def test_save_weights_leaves_no_temporary_file_and_a_readable_mode(tmp_path):
    path = save_weights(build_model("yolo11n-pose"), "yolo11n-pose", 320, tmp_path / "w.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.pt"]
    mask = os.umask(0)
    os.umask(mask)
    assert (path.stat().st_mode & 0o777) == 0o666 & ~mask
    assert read_weights(path)[0] == "yolo11n-pose"
