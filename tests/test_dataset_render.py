"""`teasim dataset`: rendered labels load in pycocotools, agree between COCO and YOLO, match the render, and are seeded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import sim  # noqa: F401  (MUJOCO_GL before mujoco)
from harvest.dataset_render import RenderConfig, add_fog, labelled_shoots, render_dataset, render_views
from sim.ground_truth import MAX_RADIUS_PX, MIN_RADIUS_PX, NEIGHBOURHOOD_M, OCCLUDED_HIDDEN

# Close views with occluders and fog switched on often, so a few images exercise every branch.
TINY = RenderConfig(images=6, seed=11, images_per_tree=3, occluder_probability=0.6, fog_probability=0.5)


@pytest.fixture(scope="module")
def views():
    return list(render_views(TINY))


@pytest.fixture(scope="module")
def written(tmp_path_factory, views):
    from perception.data.splits import SplitConfig
    from perception.data.writer import write_dataset

    out = tmp_path_factory.mktemp("ds")
    write_dataset([v.sample for v in views], out, splits=SplitConfig(0.5, 0.0, 0.5, seed=0))
    return out


def test_views_have_labels_and_variety(views) -> None:
    assert len(views) == 6
    assert len({v.tree_seed for v in views}) == 2  # a new tree every 3 images
    assert sum(len(v.sample.instances) for v in views) >= 6
    assert {v.params["occluder"] for v in views} - {"none"}
    for v in views:
        # log-uniform in distance_m (0.3, 1.2); the lower end is raised when the height gap needs it
        assert 0.3 - 1e-9 <= v.params["distance_m"] <= 1.35
        assert 1.5 <= v.params["camera_pos_m"][2] <= 2.5
        assert v.sample.image.shape == (480, 640, 3)


def test_coco_loads_in_pycocotools_and_agrees_with_yolo(written) -> None:
    from pycocotools.coco import COCO

    from perception.data.yolo import load_yolo_labels

    n = 0
    for split in ("train", "test"):
        coco = COCO(str(written / "annotations" / f"{split}.json"))
        assert coco.loadCats(1)[0]["keypoints"][7] == "pick_point"
        for img in coco.loadImgs(coco.getImgIds()):
            anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
            yolo = load_yolo_labels(written / "labels" / split / (Path(img["file_name"]).stem + ".txt"),
                                    img["width"], img["height"])
            assert len(anns) == len(yolo)
            for a, y in zip(anns, yolo):
                x, yy, w, h = a["bbox"]
                np.testing.assert_allclose(y.bbox_xyxy, [x, yy, x + w, yy + h], atol=2e-3 * img["width"])
                k = np.array(a["keypoints"], float).reshape(8, 3)
                np.testing.assert_array_equal(y.visibility, k[:, 2])
                np.testing.assert_allclose(y.keypoints, k[:, :2], atol=2e-3 * img["width"])
                assert a["num_keypoints"] == int((k[:, 2] > 0).sum()) and a["iscrowd"] == 0 and a["area"] > 0
                n += 1
    assert n > 0


def test_visible_keypoints_lie_on_their_shoots_pixels(views) -> None:
    """Every v=2 keypoint has a pixel of its own shoot within 1 px (3 x 3 around its rounded position)."""
    checked = 0
    for v in views:
        seg = v.frame.seg_shoot
        H, W = seg.shape
        for s, inst in zip(labelled_shoots(v.frame), v.sample.instances):
            for j in np.flatnonzero(inst.visibility == 2):
                u, w = np.rint(inst.keypoints[j]).astype(int)
                patch = seg[max(w - 1, 0):min(w + 2, H), max(u - 1, 0):min(u + 2, W)]
                assert (patch == s).any(), (v.index, s, j, inst.keypoints[j])
                checked += 1
    assert checked > 20


def test_hidden_keypoints_are_outside_or_occluded(views) -> None:
    """v=0 keypoints of labelled shoots are outside the image, behind the camera or >80 % covered by nearer surfaces."""
    outside = occluded = 0
    for v in views:
        f = v.frame
        H, W = f.depth_ideal_m.shape
        fx = 606.5
        for s, inst in zip(labelled_shoots(f), v.sample.instances):
            for j in np.flatnonzero(inst.visibility == 0):
                np.testing.assert_array_equal(inst.keypoints[j], [0.0, 0.0])  # stored as zeros
                uv, z = f.truth.keypoints_px[s, j], f.truth.keypoints_depth_m[s, j]
                if not (z > 0 and -0.5 <= uv[0] < W - 0.5 and -0.5 <= uv[1] < H - 0.5):
                    outside += 1
                    continue
                r = np.clip(NEIGHBOURHOOD_M * fx / z, MIN_RADIUS_PX, MAX_RADIUS_PX)
                u0, v0 = np.rint(uv).astype(int)
                dv, du = np.mgrid[-10:11, -10:11]
                inside = (np.hypot(dv, du) <= r) & (u0 + du >= 0) & (u0 + du < W) & (v0 + dv >= 0) & (v0 + dv < H)
                d = f.depth_ideal_m[np.clip(v0 + dv, 0, H - 1), np.clip(u0 + du, 0, W - 1)]
                frac = ((d < z - 0.01) & inside).sum() / inside.sum()
                assert frac > OCCLUDED_HIDDEN, (v.index, s, j, frac)
                occluded += 1
    assert outside + occluded > 0


def _label_bytes(root: Path) -> dict[str, bytes]:
    files = sorted([*root.glob("labels/*/*.txt"), *root.glob("annotations/*.json"), root / "summary.json"])
    return {str(p.relative_to(root)): p.read_bytes() for p in files}


def test_same_seed_same_labels_and_cli(tmp_path: Path) -> None:
    from harvest.cli import main

    config = RenderConfig(images=3, seed=5, images_per_tree=25)
    render_dataset(config, tmp_path / "a")
    assert main(["dataset", "--images", "3", "--seed", "5", "--out", str(tmp_path / "b")]) == 0
    a, b = _label_bytes(tmp_path / "a"), _label_bytes(tmp_path / "b")
    assert a == b and len(a) >= 5
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["total"]["images"] == 3
    render_dataset(RenderConfig(images=3, seed=6), tmp_path / "c")
    assert _label_bytes(tmp_path / "c") != a
    assert main(["dataset", "preview", str(tmp_path / "a"), "--split", "train", "--n", "4"]) == 0
    assert (tmp_path / "a" / "preview.png").stat().st_size > 1000


def test_import_labelme_wrapper(tmp_path: Path) -> None:
    from harvest.cli import main

    src = Path(__file__).parent / "fixtures" / "labelme"
    rc = main(["dataset", "import-labelme", str(src), "--out", str(tmp_path / "lm"), "--split", "1", "0", "0"])
    assert rc == 1  # the fixture holds broken files, reported and skipped
    assert list((tmp_path / "lm" / "labels" / "train").glob("*.txt"))


def test_fog_uses_depth() -> None:
    rgb = np.full((2, 2, 3), 40, np.uint8)
    depth = np.array([[0.0, 1.0], [3.0, np.inf]], np.float32)
    out = add_fog(rgb, depth, 5.0, np.array([200.0, 200.0, 200.0]))
    assert out[0, 0, 0] == 40 and out[1, 1, 0] == 200 and 40 < out[0, 1, 0] < out[1, 0, 0] < 200
