"""Training loss of the pose models: task-aligned assignment, CIoU + DFL boxes, BCE classes, OKS keypoints, BCE visibility."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

from perception.model.assigner import TaskAlignedAssigner
from perception.model.boxes import bbox2dist, bbox_ciou
from perception.model.decode import decode_boxes, keypoints_grid
from perception.model.head import RawPreds

if TYPE_CHECKING:
    from perception.model.build import PoseModel

LOSS_NAMES = ("box", "pose", "kobj", "cls", "dfl")
SMALL_BOX_PX = 16.0  # candidate anchors of GT sides under this come from the side widened to it (the reference's rule)


@dataclass(frozen=True)
class LossGains:
    """Ultralytics default.yaml gains."""

    box: float = 7.5
    pose: float = 12.0
    kobj: float = 1.0
    cls: float = 0.5
    dfl: float = 1.5


def pad_targets(targets: list[torch.Tensor], nkpt: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image (n_i, 1 + 4 + 3K) -> padded (bs, M, 1 + 4 + 3K) and validity mask (bs, M)."""
    m = max((t.shape[0] for t in targets), default=0)
    out = torch.zeros(len(targets), m, 5 + 3 * nkpt, device=device)
    valid = torch.zeros(len(targets), m, dtype=torch.bool, device=device)
    for i, t in enumerate(targets):
        out[i, : len(t)] = t.to(device=device, dtype=out.dtype)
        valid[i, : len(t)] = True
    return out, valid


def dfl_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(n, 4, R) logits, (n, 4) distances in [0, R - 1) -> (n, 1): CE to the two neighbouring bins, linearly weighted."""
    tl = target.long()  # (n, 4)
    wl = tl + 1 - target

    def ce(bins: torch.Tensor) -> torch.Tensor:
        return F.cross_entropy(logits.flatten(0, 1), bins.flatten(), reduction="none").view(bins.shape)

    return (ce(tl) * wl + ce(tl + 1) * (1 - wl)).mean(-1, keepdim=True)


def oks_loss(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, area: torch.Tensor, sigmas: torch.Tensor) -> torch.Tensor:
    """Mean of 1 - exp(-d^2 / (2 (2 sigma)^2 area)) over visible keypoints, reweighted by K / n_visible per instance."""
    d2 = (pred[..., 0] - gt[..., 0]).pow(2) + (pred[..., 1] - gt[..., 1]).pow(2)  # (n, K)
    factor = mask.shape[1] / (mask.sum(1) + 1e-9)  # (n,)
    e = d2 / ((2 * sigmas).pow(2) * (area + 1e-9) * 2)
    return (factor[:, None] * (1 - torch.exp(-e)) * mask).mean()


class Loss:
    """Loss(model)(raw, targets) -> (scalar to backpropagate = sum of gained terms x bs,
    detached (5,) [box, pose, kobj, cls, dfl]).

    targets: one float tensor per image of shape (n, 1 + 4 + 3K): class, box x1 y1 x2 y2 in input pixels,
    then K keypoints x y v in input pixels (v = 0 for unlabelled or invisible, anything else visible).
    """

    def __init__(self, model: PoseModel, gains: LossGains = LossGains(), topk: int = 10,
                 min_box_px: float = SMALL_BOX_PX) -> None:
        """`min_box_px`: the assigner's small-box rule (0 turns it off)."""
        head = model.head
        self.nc, self.reg_max = head.nc, head.reg_max
        self.nkpt = head.kpt_shape[0]
        self.gains = gains
        self.assigner = TaskAlignedAssigner(topk=topk, num_classes=self.nc, alpha=0.5, beta=6.0, min_box_px=min_box_px)
        self.sigmas = torch.full((self.nkpt,), 1.0 / self.nkpt)  # COCO's sigmas only apply to 17 keypoints

    def __call__(self, raw: RawPreds, targets: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Weighted loss of one batch (see class doc)."""
        bs, a, _ = raw.box.shape
        device = raw.box.device
        gt, valid = pad_targets(targets, self.nkpt, device)  # (bs, M, 5 + 3K), (bs, M)
        gt_labels, gt_boxes = gt[..., 0].long(), gt[..., 1:5]
        gt_kpts = gt[..., 5:].unflatten(-1, (self.nkpt, 3))  # (bs, M, K, 3)

        pd_boxes = decode_boxes(raw.box, raw.anchors)  # (bs, A, 4) grid units
        asg = self.assigner(raw.cls.detach().sigmoid(), (pd_boxes.detach() * raw.strides).to(gt_boxes.dtype),
                            raw.anchors * raw.strides, gt_labels, gt_boxes, valid)
        score_sum = asg.scores.sum().clamp(min=1)

        loss = torch.zeros(5, device=device)  # box, pose, kobj, cls, dfl
        loss[3] = F.binary_cross_entropy_with_logits(raw.cls, asg.scores, reduction="sum") / score_sum
        fg = asg.fg
        if fg.any():
            weight = asg.scores.sum(-1)[fg].unsqueeze(-1)  # (n_pos, 1)
            t_boxes = asg.boxes / raw.strides  # (bs, A, 4) grid units
            ciou = bbox_ciou(pd_boxes[fg], t_boxes[fg])
            loss[0] = ((1.0 - ciou) * weight).sum() / score_sum
            anchors = raw.anchors.expand(bs, a, 2)
            t_dist = bbox2dist(anchors, t_boxes, self.reg_max - 1)[fg]  # (n_pos, 4)
            loss[4] = (dfl_loss(raw.box[fg].view(-1, 4, self.reg_max), t_dist) * weight).sum() / score_sum

            batch = torch.arange(bs, device=device)[:, None]
            t_kpts = gt_kpts[batch, asg.gt_idx][fg]  # (n_pos, K, 3) pixels
            stride = raw.strides.expand(bs, a, 1)[fg]  # (n_pos, 1)
            t_xy = t_kpts[..., :2] / stride[:, None]  # grid units
            p_kpts = keypoints_grid(raw.kpt, raw.anchors, self.nkpt)[fg]  # (n_pos, K, 3)
            vis = t_kpts[..., 2] != 0  # (n_pos, K)
            area = (t_boxes[fg][:, 2:] - t_boxes[fg][:, :2]).prod(-1, keepdim=True)  # (n_pos, 1) grid units^2
            loss[1] = oks_loss(p_kpts, t_xy, vis, area, self.sigmas.to(device))
            loss[2] = F.binary_cross_entropy_with_logits(p_kpts[..., 2], vis.float())

        g = self.gains
        loss = loss * torch.tensor([g.box, g.pose, g.kobj, g.cls, g.dfl], device=device)
        return loss.sum() * bs, loss.detach()
