"""Task-aligned assigner (TOOD / YOLOv8): anchors inside a GT ranked by score^alpha * CIoU^beta, top-k per GT.

The small-box rule (the reference trainer's): when choosing a GT's candidate anchors, box sides under
`min_box_px` are widened to `min_box_px` about the box centre, so that a shoot narrower than the
finest stride still has anchors inside it (with 16 px and strides 8/16/32 every GT gets at least one
stride-8 candidate). Alignment, targets and loss still use the true box.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from perception.model.boxes import bbox_ciou


class Assignment(NamedTuple):
    """Per-anchor training targets (M = max GTs per image in the batch)."""

    labels: torch.Tensor  # (bs, A) class index of the assigned GT
    boxes: torch.Tensor  # (bs, A, 4) xyxy of the assigned GT, same units as the input boxes
    scores: torch.Tensor  # (bs, A, nc) one-hot class x normalised alignment (0 on negatives)
    fg: torch.Tensor  # (bs, A) bool, positive anchors
    gt_idx: torch.Tensor  # (bs, A) index of the assigned GT in 0..M-1


def enlarge_small_boxes(boxes: torch.Tensor, min_side: float) -> torch.Tensor:
    """(..., 4) xyxy boxes with every side shorter than min_side widened to min_side about its centre."""
    if min_side <= 0:
        return boxes
    centre = (boxes[..., :2] + boxes[..., 2:]) / 2
    half = (boxes[..., 2:] - boxes[..., :2]).clamp(min=min_side) / 2
    return torch.cat((centre - half, centre + half), -1)


def anchors_in_boxes(points: torch.Tensor, boxes: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """(A, 2) points strictly inside (bs, M, 4) xyxy boxes -> (bs, M, A) bool."""
    lt = points[None, None] - boxes[..., None, :2]  # (bs, M, A, 2)
    rb = boxes[..., None, 2:] - points[None, None]
    return torch.cat((lt, rb), -1).amin(-1) > eps


class TaskAlignedAssigner(nn.Module):
    """Assign each GT its top-k inside anchors by align = score^alpha * CIoU^beta; an anchor claimed twice keeps the
    larger IoU."""

    def __init__(self, topk: int = 10, num_classes: int = 1, alpha: float = 0.5, beta: float = 6.0, eps: float = 1e-9,
                 min_box_px: float = 0.0) -> None:
        super().__init__()
        self.topk, self.nc, self.alpha, self.beta, self.eps = topk, num_classes, alpha, beta, eps
        self.min_box_px = min_box_px

    @torch.no_grad()
    def forward(self, pd_scores: torch.Tensor, pd_boxes: torch.Tensor, points: torch.Tensor,
                gt_labels: torch.Tensor, gt_boxes: torch.Tensor, gt_valid: torch.Tensor) -> Assignment:
        """Scores (bs, A, nc) in [0, 1], boxes (bs, A, 4) and points (A, 2) in pixels; GTs (bs, M), (bs, M, 4), valid (bs, M)."""
        bs, a, _ = pd_scores.shape
        m = gt_boxes.shape[1]
        if m == 0:
            zeros = torch.zeros(bs, a, dtype=torch.long, device=pd_scores.device)
            return Assignment(zeros, torch.zeros_like(pd_boxes), torch.zeros_like(pd_scores), zeros.bool(), zeros)

        candidates = anchors_in_boxes(points, enlarge_small_boxes(gt_boxes, self.min_box_px)) & gt_valid[..., None]
        overlaps = torch.zeros(bs, m, a, dtype=pd_boxes.dtype, device=pd_boxes.device)
        b_idx, g_idx, a_idx = candidates.nonzero(as_tuple=True)
        overlaps[b_idx, g_idx, a_idx] = bbox_ciou(gt_boxes[b_idx, g_idx], pd_boxes[b_idx, a_idx]).squeeze(-1).clamp_(0)
        cls_score = pd_scores[b_idx, a_idx, gt_labels[b_idx, g_idx]]  # score of the GT's class at the anchor
        align = torch.zeros_like(overlaps)
        align[b_idx, g_idx, a_idx] = cls_score.pow(self.alpha) * overlaps[b_idx, g_idx, a_idx].pow(self.beta)

        topk_idx = align.topk(min(self.topk, a), dim=-1).indices  # (bs, M, k)
        in_topk = torch.zeros_like(candidates).scatter_(-1, topk_idx, True)
        pos = in_topk & candidates  # (bs, M, A)

        multi = pos.sum(1, keepdim=True) > 1  # (bs, 1, A) anchors claimed by several GTs
        if multi.any():
            best = F.one_hot(overlaps.argmax(1), m).permute(0, 2, 1).bool()  # (bs, M, A)
            pos = torch.where(multi, best & candidates, pos)
        fg = pos.any(1)  # (bs, A)
        gt_idx = pos.to(torch.uint8).argmax(1)  # (bs, A)

        batch = torch.arange(bs, device=gt_idx.device)[:, None]
        labels = gt_labels[batch, gt_idx]  # (bs, A)
        boxes = gt_boxes[batch, gt_idx]  # (bs, A, 4)
        scores = F.one_hot(labels, self.nc).to(pd_scores.dtype) * fg[..., None]  # (bs, A, nc)

        align = align * pos
        max_align = align.amax(-1, keepdim=True)  # (bs, M, 1)
        max_overlap = (overlaps * pos).amax(-1, keepdim=True)
        norm = (align * max_overlap / (max_align + self.eps)).amax(1)  # (bs, A)
        return Assignment(labels, boxes, scores * norm[..., None], fg, gt_idx)
