"""YOLO-pose metrics: hand-built cases and a cross-check of keypoint AP against pycocotools' COCOeval."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from perception.train.metrics import (
    OKS_AREA_FACTOR,
    OKS_SIGMA,
    PoseStats,
    ap_per_class,
    compute_ap,
    fitness,
    keypoint_oks,
    match_predictions,
)


def _det(box, score, kpts):
    return np.concatenate([box, [score, 0.0], np.concatenate([kpts, np.ones((8, 1))], 1).ravel()])


def _shoot(rng, x0, y0, w=40.0, h=60.0):
    box = np.array([x0, y0, x0 + w, y0 + h])
    kpts = np.stack([rng.uniform(x0 + 2, x0 + w - 2, 8), rng.uniform(y0 + 2, y0 + h - 2, 8)], 1)
    return box, np.concatenate([kpts, np.full((8, 1), 2.0)], 1)


def test_oks_matches_the_formula() -> None:
    gt = np.zeros((1, 8, 3))
    gt[0, :2, 2] = [2, 1]  # two labelled keypoints, the rest v=0 (ignored)
    pred = np.zeros((1, 8, 3))
    pred[0, 0, :2] = [3.0, 4.0]  # d = 5 px; keypoint 1 exact
    pred[0, 2:, :2] = 100.0  # unlabelled keypoints far away do not matter
    area = np.array([400.0])
    e = 25.0 / ((2 * OKS_SIGMA[0]) ** 2 * area[0] * 2)
    assert keypoint_oks(gt, pred, area)[0, 0] == pytest.approx((np.exp(-e) + 1.0) / 2, rel=1e-6)


def test_match_predictions_uses_each_label_once() -> None:
    iou = np.array([[0.9, 0.8, 0.3]])  # one label, three detections
    tp = match_predictions(np.zeros(3), np.zeros(1), iou)
    assert tp[:, 0].tolist() == [True, False, False]
    assert tp[1].sum() == 0 and tp[0].sum() == 9  # 0.9 passes thresholds 0.50 ... 0.90
    # two labels each best matched by a different detection
    tp = match_predictions(np.zeros(2), np.zeros(2), np.array([[0.6, 0.7], [0.2, 0.95]]))
    assert tp[:, 0].tolist() == [True, True]


def test_perfect_and_half_recall_ap() -> None:
    assert compute_ap(np.array([0.5, 1.0]), np.array([1.0, 1.0])) == pytest.approx(0.995)  # YOLO's perfect score
    # Ultralytics' sentinel (recall 1, precision 0) is joined linearly to the last point: recall 0.5 at precision 1
    # integrates to 0.5 + 0.25, where COCO's 101 recall thresholds would give 0.5.
    assert compute_ap(np.array([0.25, 0.5]), np.array([1.0, 1.0])) == pytest.approx(0.75, abs=0.006)
    tp = np.array([[True] * 10, [False] * 10, [True] * 10])  # a false positive between two hits
    res = ap_per_class(tp, np.array([0.9, 0.8, 0.7]), np.zeros(3), np.zeros(2))
    # precision envelope 1 up to recall 0.5, then 2/3 up to recall 1
    assert res.map50 == pytest.approx(0.5 + 0.5 * 2 / 3, abs=0.01)
    assert res.r[0] == pytest.approx(1.0, abs=0.02) and res.p[0] == pytest.approx(2 / 3, abs=0.02)  # max F1 0.8


def test_pose_stats_perfect_and_empty() -> None:
    rng = np.random.default_rng(0)
    stats = PoseStats()
    for i in range(3):
        box, kp = _shoot(rng, 10 + 60 * i, 20)
        stats.add(_det(box, 0.9, kp[:, :2])[None], box[None], kp[None])
    m = stats.compute()
    for k in ("mAP50(B)", "mAP50-95(B)", "mAP50(K)", "mAP50-95(K)"):
        assert m[k] == pytest.approx(0.995)
    assert m["P(K)"] == pytest.approx(1.0) and m["R(K)"] == pytest.approx(1.0)
    assert fitness(m) == pytest.approx(2 * 0.995)
    assert PoseStats().compute()["mAP50(K)"] == 0.0


def _fixture(seed: int = 3):
    """GT shoots in 8 images and noisy detections with misses and false positives."""
    rng = np.random.default_rng(seed)
    images = []
    for _ in range(8):
        gts, dets = [], []
        for k in range(3):
            box, kp = _shoot(rng, 20 + 120 * k, 30 + 20 * k, rng.uniform(25, 50), rng.uniform(40, 80))
            kp[rng.random(8) < 0.2, 2] = 1
            kp[0, 2] = 2
            gts.append((box, kp))
            if rng.random() < 0.85:
                noise = rng.choice([0.5, 1.5, 3.0, 6.0])
                dets.append(_det(box + rng.normal(0, 1.5, 4), rng.uniform(0.3, 1.0),
                                 kp[:, :2] + rng.normal(0, noise, (8, 2))))
        for _ in range(rng.integers(0, 3)):  # false positives
            b, kp = _shoot(rng, rng.uniform(0, 400), rng.uniform(150, 300))
            dets.append(_det(b, rng.uniform(0.05, 0.6), kp[:, :2]))
        dets = np.array(dets).reshape(-1, 30)
        images.append((gts, dets[np.argsort(-dets[:, 4])]))
    return images


def coco_style_ap(tp: np.ndarray, conf: np.ndarray, n_labels: int) -> float:
    """COCOeval's AP of one TP column: precision envelope sampled at 101 recall thresholds (0 past max recall)."""
    order = np.argsort(-conf, kind="mergesort")
    tp = tp[order].astype(float)
    tpc, fpc = np.cumsum(tp), np.cumsum(1 - tp)
    rc, pr = tpc / n_labels, tpc / (tpc + fpc)
    pr = np.maximum.accumulate(pr[::-1])[::-1]
    idx = np.searchsorted(rc, np.linspace(0, 1, 101), side="left")
    return float(np.mean([pr[i] if i < len(pr) else 0.0 for i in idx]))


def test_keypoint_ap_agrees_with_pycocotools(tmp_path) -> None:
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images = _fixture()
    stats = PoseStats()
    gt_doc = {"images": [], "annotations": [], "categories": [{"id": 1, "name": "tea_shoot",
                                                               "keypoints": [str(i) for i in range(8)], "skeleton": []}]}
    det_doc = []
    for i, (gts, dets) in enumerate(images, start=1):
        boxes = np.array([g[0] for g in gts])
        kpts = np.array([g[1] for g in gts])
        stats.add(dets, boxes, kpts)
        gt_doc["images"].append({"id": i, "width": 640, "height": 480, "file_name": f"{i}.png"})
        for box, kp in gts:
            w, h = box[2] - box[0], box[3] - box[1]
            gt_doc["annotations"].append({
                "id": len(gt_doc["annotations"]) + 1, "image_id": i, "category_id": 1, "iscrowd": 0,
                "bbox": [box[0], box[1], w, h], "area": w * h * OKS_AREA_FACTOR,
                "keypoints": kp.ravel().tolist(), "num_keypoints": int((kp[:, 2] > 0).sum())})
        for d in dets:
            det_doc.append({"image_id": i, "category_id": 1, "score": float(d[4]),
                            "keypoints": d[6:].tolist(), "bbox": [d[0], d[1], d[2] - d[0], d[3] - d[1]]})
    (tmp_path / "gt.json").write_text(json.dumps(gt_doc))
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO(str(tmp_path / "gt.json"))
        ev = COCOeval(coco, coco.loadRes(det_doc), "keypoints")
        ev.params.kpt_oks_sigmas = OKS_SIGMA.copy()
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    ours = stats.compute()
    coco_ap, coco_ap50 = ev.stats[0], ev.stats[1]
    assert 0.3 < coco_ap < 0.9  # the fixture is neither trivial nor hopeless
    # Our OKS matching, integrated the COCO way, reproduces COCOeval at every threshold.
    tp, conf = np.concatenate(stats.tp_kpt), np.concatenate(stats.conf)
    n = sum(len(g) for g, _ in images)
    per_t = [coco_style_ap(tp[:, t], conf, n) for t in range(10)]
    assert per_t[0] == pytest.approx(coco_ap50, abs=0.01)
    assert np.mean(per_t) == pytest.approx(coco_ap, abs=0.01)
    # Ultralytics' integration only adds the sentinel's triangle beyond the maximum recall.
    assert ours["mAP50(K)"] >= coco_ap50 - 0.01 and ours["mAP50-95(K)"] >= coco_ap - 0.01


def test_full_recall_ap50_matches_pycocotools_integration() -> None:
    """When every label is found the two integrations agree closely (no sentinel triangle)."""
    rng = np.random.default_rng(5)
    tp = rng.random(60) < 0.7
    tp[-5:] = True
    conf = np.linspace(1, 0.01, 60)
    n = int(tp.sum())
    ours = ap_per_class(np.repeat(tp[:, None], 10, 1), conf, np.zeros(60), np.zeros(n)).map50
    assert ours == pytest.approx(coco_style_ap(tp, conf, n), abs=0.015)


def test_pick_errors_on_matched_shoots_hand_built() -> None:
    from perception.train.metrics import PickStats
    from sim.keypoints import PICK_INDEX

    def det(box, score, pick_xy, pick_conf):
        kp = np.zeros((8, 3))
        kp[PICK_INDEX] = [*pick_xy, pick_conf]
        return np.concatenate([box, [score, 0.0], kp.ravel()])

    gt_boxes = np.array([[0, 0, 40, 40], [100, 100, 120, 140], [200, 0, 260, 60]], dtype=float)
    gt_kpts = np.zeros((3, 8, 3))
    gt_kpts[0, PICK_INDEX] = [20, 30, 2]
    gt_kpts[1, PICK_INDEX] = [110, 130, 1]
    gt_kpts[2, PICK_INDEX] = [0, 0, 0]  # pick not labelled: not scored
    dets = np.array([
        det([1, 1, 41, 41], 0.9, (23, 34), 0.8),        # GT 0: error 5, reported
        det([0, 0, 30, 30], 0.8, (20, 30), 0.9),        # also GT 0 (IoU 0.56 < 0.91): the pair goes to the one above
        det([100, 101, 120, 141], 0.3, (110, 131.5), 0.2),  # GT 1: error 1.5, not reported (conf < 0.5)
        det([200, 0, 260, 60], 0.9, (0, 0), 0.9),       # GT 2: matched, but its pick is unlabelled
        det([100, 100, 120, 140], 0.1, (110, 130), 0.9),  # below the score threshold: ignored
    ])
    stats = PickStats()
    stats.add(dets, gt_boxes, gt_kpts)
    stats.add(np.zeros((0, 30)), gt_boxes[:1], gt_kpts[:1])  # a missed shoot counts in the matched share only
    out = stats.compute()
    assert out["pick_n"] == 2 and out["pick_matched"] == pytest.approx(2 / 3, abs=1e-4)
    assert out["pick_px_median"] == pytest.approx(3.25)
    assert out["pick_px_p90"] == pytest.approx(1.5 + 0.9 * 3.5)
    assert out["pick_reported"] == pytest.approx(0.5)
    assert out["pick_n[32-64]"] == 1 and out["pick_px_median[32-64]"] == pytest.approx(5.0)  # side 40 px
    assert out["pick_n[16-32]"] == 1 and out["pick_px_median[16-32]"] == pytest.approx(1.5)  # side sqrt(800)


def test_per_keypoint_errors_on_matched_shoots_hand_built() -> None:
    from perception.keypoints import KEYPOINT_NAMES, PICK_INDEX
    from perception.train.metrics import PickStats

    gt_boxes = np.array([[0, 0, 40, 40], [100, 100, 140, 140]], dtype=float)
    gt_kpts = np.zeros((2, 8, 3))
    gt_kpts[0, :, :2] = np.arange(16).reshape(8, 2)
    gt_kpts[0, :, 2] = 2
    gt_kpts[0, 1, 2] = 0  # leaf1_tip of shoot 0 unlabelled: not scored
    gt_kpts[1, :, :2] = 120
    gt_kpts[1, 0, 2] = 1  # shoot 1: only bud_tip and the pick labelled
    gt_kpts[1, PICK_INDEX, 2] = 2
    pred0 = gt_kpts[0].copy()
    pred0[0, :2] += (3, 4)  # bud_tip off by 5
    pred0[PICK_INDEX, :2] += (0, 2)  # pick off by 2
    pred1 = gt_kpts[1].copy()
    pred1[0, :2] += (6, 8)  # bud_tip off by 10
    pred1[PICK_INDEX, :2] += (1, 0)  # pick off by 1
    pred1[2, :2] += 50  # unlabelled on this shoot: not scored
    dets = np.stack([np.concatenate([[0, 0, 40, 40, 0.9, 0], pred0.ravel()]),
                     np.concatenate([[100, 100, 140, 140, 0.9, 0], pred1.ravel()])])
    stats = PickStats()
    stats.add(dets, gt_boxes, gt_kpts)
    out = stats.compute()
    bud, leaf1, node1, pick = (KEYPOINT_NAMES[i] for i in (0, 1, 2, PICK_INDEX))
    assert out[f"kpt_n[{bud}]"] == 2 and out[f"kpt_px_median[{bud}]"] == pytest.approx(7.5)
    assert out[f"kpt_px_p90[{bud}]"] == pytest.approx(5 + 0.9 * 5)
    assert out[f"kpt_n[{leaf1}]"] == 0 and np.isnan(out[f"kpt_px_median[{leaf1}]"])
    assert out[f"kpt_n[{node1}]"] == 1 and out[f"kpt_px_median[{node1}]"] == pytest.approx(0.0)
    assert out[f"kpt_n[{pick}]"] == 2 and out[f"kpt_px_median[{pick}]"] == pytest.approx(out["pick_px_median"])
    assert out["pick_px_median"] == pytest.approx(1.5)


def test_median_interval_brackets_the_median_and_narrows_with_more_shoots() -> None:
    from perception.train.metrics import median_ci

    rng = np.random.default_rng(3)
    small, large = rng.exponential(5.0, 50), rng.exponential(5.0, 2000)
    lo_s, hi_s = median_ci(small)
    lo_l, hi_l = median_ci(large)
    assert lo_s <= np.median(small) <= hi_s and lo_l <= np.median(large) <= hi_l
    assert hi_l - lo_l < 0.5 * (hi_s - lo_s)
    # the exponential's median is 5 ln 2; the large sample's 95 % interval holds it
    assert lo_l < 5 * np.log(2) < hi_l
    assert median_ci(small) == median_ci(small)  # seeded
    assert all(np.isnan(median_ci(np.array([]))))


def test_f1_optimal_confidence_is_the_best_f1_threshold_hand_built() -> None:
    """Three shoots and five detections scored 0.9 hit, 0.8 hit, 0.6 false, 0.5 hit, 0.15 false. Keeping the
    detections at or above each score gives F1 = 2PR/(P+R) of 0.5, 0.8, 0.667, 0.857 (P 3/4, R 1) and 0.75: the best
    threshold is 0.5, and the reported conf_f1 lies nearer to it than to its neighbours 0.6 and 0.15."""
    rng = np.random.default_rng(1)
    shoots = [_shoot(rng, 10 + 80 * i, 20) for i in range(3)]
    far = [_shoot(rng, 10 + 80 * i, 300)[0] for i in range(2)]
    kp = [s[1][:, :2] for s in shoots]
    dets = np.array([_det(shoots[0][0], 0.9, kp[0]), _det(shoots[1][0], 0.8, kp[1]), _det(far[0], 0.6, kp[0] + 280),
                     _det(shoots[2][0], 0.5, kp[2]), _det(far[1], 0.15, kp[1] + 280)])
    stats = PoseStats()
    stats.add(dets, np.array([s[0] for s in shoots]), np.array([s[1] for s in shoots]))
    m = stats.compute()
    f1 = {t: 2 * p * r / (p + r) for t, p, r in ((0.9, 1, 1 / 3), (0.8, 1, 2 / 3), (0.6, 2 / 3, 2 / 3), (0.5, 3 / 4, 1),
                                                 (0.15, 3 / 5, 1))}
    best = max(f1, key=f1.get)
    assert best == 0.5
    for tag in ("B", "K"):
        assert (0.5 + 0.15) / 2 < m[f"conf_f1({tag})"] < (0.5 + 0.6) / 2, m
    assert PoseStats().compute()["conf_f1(K)"] is None
