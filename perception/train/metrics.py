"""Detection and keypoint metrics computed as Ultralytics' pose validator does (design notes §3).

Per image: IoU (boxes) and OKS (keypoints, area = GT box w*h x 0.53, sigma 1/8) between labels and
detections; `match_predictions` marks true positives at 10 thresholds 0.50:0.05:0.95. Over the set:
`ap_per_class` sorts by confidence, integrates the monotone precision envelope with 101-point
interpolation (trapezoid), and reports P and R at the confidence of maximum (smoothed) F1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception.keypoints import NUM_KEYPOINTS

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
OKS_SIGMA = np.full(NUM_KEYPOINTS, 1.0 / NUM_KEYPOINTS)
OKS_AREA_FACTOR = 0.53
EPS = 1e-7
METRIC_KEYS = ("P(B)", "R(B)", "mAP50(B)", "mAP50-95(B)", "P(K)", "R(K)", "mAP50(K)", "mAP50-95(K)")


def box_iou_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (N, M) of xyxy boxes a (N, 4) and b (M, 4)."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clip(0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clip(0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + EPS)


def keypoint_oks(gt: np.ndarray, pred: np.ndarray, area: np.ndarray, sigma: np.ndarray = OKS_SIGMA) -> np.ndarray:
    """OKS (N, M) between GT keypoints (N, K, 3: x, y, v) and predicted (M, K, >=2), GT areas (N,).

    e = d^2 / ((2 sigma)^2 * (area + eps) * 2); OKS = sum over GT keypoints with v != 0 of exp(-e) / their count.
    """
    d2 = ((gt[:, None, :, 0] - pred[None, :, :, 0]) ** 2 + (gt[:, None, :, 1] - pred[None, :, :, 1]) ** 2)
    e = d2 / ((2 * sigma) ** 2 * (area[:, None, None] + EPS) * 2)
    mask = gt[..., 2] != 0  # (N, K)
    return (np.exp(-e) * mask[:, None]).sum(-1) / (mask.sum(-1)[:, None] + EPS)


def match_predictions(pred_classes: np.ndarray, true_classes: np.ndarray, iou: np.ndarray,
                      thresholds: np.ndarray = IOU_THRESHOLDS) -> np.ndarray:
    """TP matrix (n_det, T): at each threshold, pairs sorted by IoU, each detection and each label used once.

    `iou` is (n_labels, n_det). Among a label's candidates the detection kept is the lowest index
    (highest confidence when detections are sorted) of those whose best pairing is that label.
    """
    correct = np.zeros((len(pred_classes), len(thresholds)), dtype=bool)
    iou = iou * (true_classes[:, None] == pred_classes[None, :])
    for t, thr in enumerate(thresholds):
        matches = np.array(np.nonzero(iou >= thr)).T  # (k, 2): label, detection
        if matches.shape[0] == 0:
            continue
        if matches.shape[0] > 1:
            matches = matches[iou[matches[:, 0], matches[:, 1]].argsort(kind="stable")[::-1]]
            matches = matches[np.unique(matches[:, 1], return_index=True)[1]]
            matches = matches[np.unique(matches[:, 0], return_index=True)[1]]
        correct[matches[:, 1], t] = True
    return correct


def smooth(y: np.ndarray, fraction: float = 0.05) -> np.ndarray:
    """Box filter of about `fraction` x 2 of the length, edges padded with the end values."""
    nf = round(len(y) * fraction * 2) // 2 + 1
    pad = np.ones(nf // 2)
    yp = np.concatenate((pad * y[0], y, pad * y[-1]))
    return np.convolve(yp, np.ones(nf) / nf, mode="valid")


def compute_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """101-point interpolated AP of one recall/precision curve (sentinels, monotone envelope, trapezoid)."""
    mrec = np.concatenate(([0.0], recall, [1.0]))
    mpre = np.concatenate(([1.0], precision, [0.0]))
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    x = np.linspace(0, 1, 101)
    return float(np.trapezoid(np.interp(x, mrec, mpre), x))


@dataclass
class APResult:
    """Per-class AP at every threshold and P, R, F1 at the max-F1 confidence (one class here)."""

    ap: np.ndarray  # (nc, T)
    p: np.ndarray  # (nc,)
    r: np.ndarray
    f1: np.ndarray
    conf: float  # confidence of max mean F1

    @property
    def map50(self) -> float:
        return float(self.ap[:, 0].mean()) if self.ap.size else 0.0

    @property
    def map(self) -> float:
        return float(self.ap.mean()) if self.ap.size else 0.0


def ap_per_class(tp: np.ndarray, conf: np.ndarray, pred_cls: np.ndarray, target_cls: np.ndarray) -> APResult:
    """AP per class over a whole set: tp (n, T) bool, conf (n,), pred_cls (n,), target_cls (n_labels,)."""
    order = np.argsort(-conf, kind="stable")
    tp, conf, pred_cls = tp[order], conf[order], pred_cls[order]
    classes, n_labels = np.unique(target_cls, return_counts=True)
    nc, T = len(classes), tp.shape[1]
    x = np.linspace(0, 1, 1000)
    ap = np.zeros((nc, T))
    p_curve, r_curve = np.zeros((nc, 1000)), np.zeros((nc, 1000))
    for ci, c in enumerate(classes):
        i = pred_cls == c
        if i.sum() == 0 or n_labels[ci] == 0:
            continue
        tpc = tp[i].cumsum(0)
        fpc = (1 - tp[i]).cumsum(0)
        recall = tpc / (n_labels[ci] + EPS)
        precision = tpc / (tpc + fpc)
        r_curve[ci] = np.interp(-x, -conf[i], recall[:, 0], left=0)
        p_curve[ci] = np.interp(-x, -conf[i], precision[:, 0], left=1)
        for j in range(T):
            ap[ci, j] = compute_ap(recall[:, j], precision[:, j])
    f1 = 2 * p_curve * r_curve / (p_curve + r_curve + EPS)
    k = int(smooth(f1.mean(0), 0.1).argmax()) if nc else 0
    return APResult(ap, p_curve[:, k], r_curve[:, k], f1[:, k], float(x[k]))


@dataclass
class PoseStats:
    """Accumulates per-image matches; `compute()` gives the 8 metrics of METRIC_KEYS."""

    tp_box: list = field(default_factory=list)
    tp_kpt: list = field(default_factory=list)
    conf: list = field(default_factory=list)
    pred_cls: list = field(default_factory=list)
    target_cls: list = field(default_factory=list)

    def add(self, det: np.ndarray, gt_boxes: np.ndarray, gt_kpts: np.ndarray, gt_cls: np.ndarray | None = None) -> None:
        """One image: det (n, 6 + 3K) [x1 y1 x2 y2 score cls kpts...] and GT boxes (m, 4), keypoints (m, K, 3)."""
        det = np.asarray(det, dtype=np.float64).reshape(-1, 6 + 3 * NUM_KEYPOINTS)
        gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        gt_kpts = np.asarray(gt_kpts, dtype=np.float64).reshape(-1, NUM_KEYPOINTS, 3)
        gt_cls = np.zeros(len(gt_boxes)) if gt_cls is None else np.asarray(gt_cls, dtype=np.float64)
        n = len(det)
        self.target_cls.append(gt_cls)
        if n == 0:
            return
        self.conf.append(det[:, 4])
        self.pred_cls.append(det[:, 5])
        if len(gt_boxes) == 0:
            self.tp_box.append(np.zeros((n, len(IOU_THRESHOLDS)), bool))
            self.tp_kpt.append(np.zeros((n, len(IOU_THRESHOLDS)), bool))
            return
        iou = box_iou_np(gt_boxes, det[:, :4])
        area = (gt_boxes[:, 2] - gt_boxes[:, 0]) * (gt_boxes[:, 3] - gt_boxes[:, 1]) * OKS_AREA_FACTOR
        oks = keypoint_oks(gt_kpts, det[:, 6:].reshape(n, NUM_KEYPOINTS, 3), area)
        self.tp_box.append(match_predictions(det[:, 5], gt_cls, iou))
        self.tp_kpt.append(match_predictions(det[:, 5], gt_cls, oks))

    def compute(self) -> dict:
        """P, R, mAP50, mAP50-95 for boxes (B) and keypoints (K), plus the label and detection counts and the
        score of maximum (smoothed) F1 for each, `conf_f1(B)` / `conf_f1(K)`: the threshold at which P and R are
        reported, and a calibrated score threshold for a consumer whose misses and false alarms cost alike."""
        target = np.concatenate(self.target_cls) if self.target_cls else np.zeros(0)
        out: dict[str, float | int | None] = {"labels": int(len(target)),
                                              "detections": int(sum(len(c) for c in self.conf))}
        if not self.conf or len(target) == 0:
            return {**{k: 0.0 for k in METRIC_KEYS}, **out, "conf_f1(B)": None, "conf_f1(K)": None}
        conf, cls = np.concatenate(self.conf), np.concatenate(self.pred_cls)
        for tag, tp in (("B", self.tp_box), ("K", self.tp_kpt)):
            res = ap_per_class(np.concatenate(tp), conf, cls, target)
            out[f"P({tag})"] = float(res.p.mean())
            out[f"R({tag})"] = float(res.r.mean())
            out[f"mAP50({tag})"] = res.map50
            out[f"mAP50-95({tag})"] = res.map
            out[f"conf_f1({tag})"] = res.conf
        return {**{k: out[k] for k in METRIC_KEYS}, "labels": out["labels"], "detections": out["detections"],
                "conf_f1(B)": out["conf_f1(B)"], "conf_f1(K)": out["conf_f1(K)"]}


PICK_CONF = 0.25  # the detector's default score threshold (perception.ecs_tea_detector)
PICK_KPT_CONF = 0.5  # the detector reports a keypoint at or above this confidence
PICK_IOU = 0.5
SIDE_BINS_PX = (16, 32, 64, 128)  # box side sqrt(w h) in original pixels, as the model card's recall table


def greedy_pairs(iou: np.ndarray, threshold: float) -> list[tuple[int, int]]:
    """(label, detection) pairs with IoU >= threshold, best IoU first, each label and detection used once."""
    rows, cols = np.nonzero(iou >= threshold)
    order = np.argsort(-iou[rows, cols], kind="stable")
    used_l, used_d, pairs = set(), set(), []
    for k in order:
        g, d = int(rows[k]), int(cols[k])
        if g not in used_l and d not in used_d:
            used_l.add(g)
            used_d.add(d)
            pairs.append((g, d))
    return pairs


def median_ci(values: np.ndarray, level: float = 0.95, resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of the median (seeded: same values, same interval); NaNs when empty."""
    values = np.asarray(values, dtype=np.float64)
    if not len(values):
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    medians = np.median(values[rng.integers(0, len(values), (resamples, len(values)))], axis=1)
    a = (1 - level) / 2
    return float(np.quantile(medians, a)), float(np.quantile(medians, 1 - a))


@dataclass
class PickStats:
    """Pick-point error in original pixels on matched shoots: each GT shoot whose pick keypoint is labelled (v != 0)
    and that a detection with score >= PICK_CONF matches at box IoU >= 0.5 (greedy, best IoU first).

    The same matched pairs also give every keypoint's error where its label has v != 0 (`kpt_px_median[name]`,
    `kpt_px_p90[name]`, `kpt_n[name]`: the per-keypoint table)."""

    errors: list = field(default_factory=list)
    keypoint_errors: list = field(default_factory=list)  # per matched pair, (8,) errors, NaN where not labelled
    sides: list = field(default_factory=list)
    reported: list = field(default_factory=list)
    labelled: int = 0

    def add(self, det: np.ndarray, gt_boxes: np.ndarray, gt_kpts: np.ndarray) -> None:
        """One image, the same arrays as PoseStats.add."""
        from perception.keypoints import PICK_INDEX

        det = np.asarray(det, dtype=np.float64).reshape(-1, 6 + 3 * NUM_KEYPOINTS)
        det = det[det[:, 4] >= PICK_CONF]
        gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        gt_kpts = np.asarray(gt_kpts, dtype=np.float64).reshape(-1, NUM_KEYPOINTS, 3)
        has_pick = gt_kpts[:, PICK_INDEX, 2] != 0
        self.labelled += int(has_pick.sum())
        if not len(det) or not len(gt_boxes):
            return
        kpts = det[:, 6:].reshape(-1, NUM_KEYPOINTS, 3)
        kp = kpts[:, PICK_INDEX]
        for g, d in greedy_pairs(box_iou_np(gt_boxes, det[:, :4]), PICK_IOU):
            err = np.linalg.norm(kpts[d, :, :2] - gt_kpts[g, :, :2], axis=1)
            self.keypoint_errors.append(np.where(gt_kpts[g, :, 2] != 0, err, np.nan))
            if has_pick[g]:
                self.errors.append(float(np.linalg.norm(kp[d, :2] - gt_kpts[g, PICK_INDEX, :2])))
                self.sides.append(float(np.sqrt(np.prod(gt_boxes[g, 2:] - gt_boxes[g, :2]))))
                self.reported.append(bool(kp[d, 2] >= PICK_KPT_CONF))

    def compute(self) -> dict:
        """pick_n (matched), pick_matched (share of labelled picks), median / p90 error, share reported, per side bin."""
        e, sides = np.asarray(self.errors), np.asarray(self.sides)
        out = {"pick_n": int(len(e)), "pick_matched": round(len(e) / max(self.labelled, 1), 4),
               "pick_px_median": float(np.median(e)) if len(e) else float("nan"),
               "pick_px_median_ci95": list(median_ci(e)),
               "pick_px_p90": float(np.percentile(e, 90)) if len(e) else float("nan"),
               "pick_reported": float(np.mean(self.reported)) if len(e) else float("nan")}
        edges = (*SIDE_BINS_PX, np.inf)
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (sides >= lo) & (sides < hi)
            name = f"{lo}-{hi}" if np.isfinite(hi) else f">={lo}"
            out[f"pick_px_median[{name}]"] = float(np.median(e[sel])) if sel.any() else float("nan")
            out[f"pick_n[{name}]"] = int(sel.sum())
        from perception.keypoints import KEYPOINT_NAMES

        ke = np.asarray(self.keypoint_errors, dtype=np.float64).reshape(-1, NUM_KEYPOINTS)
        for j, name in enumerate(KEYPOINT_NAMES):
            col = ke[:, j][~np.isnan(ke[:, j])]
            out[f"kpt_n[{name}]"] = len(col)
            out[f"kpt_px_median[{name}]"] = float(np.median(col)) if len(col) else float("nan")
            out[f"kpt_px_p90[{name}]"] = float(np.percentile(col, 90)) if len(col) else float("nan")
        return out


def fitness(metrics: dict) -> float:
    """Ultralytics' pose fitness: sum over B and K of 0.1 mAP50 + 0.9 mAP50-95."""
    return sum(0.1 * metrics[f"mAP50({t})"] + 0.9 * metrics[f"mAP50-95({t})"] for t in ("B", "K"))
