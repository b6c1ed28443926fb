"""Over-fitting 4 rendered images: the loss falls and decoded keypoints land within 3 px of the labels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import sim  # noqa: F401

torch.set_num_threads(1)
IMGSZ = 192
STEPS = 160


@pytest.fixture(scope="module")
def batch():
    from harvest.dataset_render import RenderConfig, render_views
    from perception.train.dataset import prepare_image, targets_tensor, to_tensor

    views = list(render_views(RenderConfig(images=4, seed=7, images_per_tree=4, distance_m=(0.35, 0.7),
                                           occluder_probability=0.0, fog_probability=0.0)))
    prepared = [prepare_image(v.sample.image, IMGSZ) for v in views]
    images = to_tensor([p[0] for p in prepared])
    targets = [targets_tensor(v.sample, p[1]) for v, p in zip(views, prepared)]
    assert images.shape == (4, 3, 160, 192) and sum(len(t) for t in targets) >= 6
    return images, targets


def test_overfit_four_rendered_images(batch) -> None:
    from perception.model import Loss, build_model, decode, non_max_suppression
    from perception.model.boxes import box_iou

    images, targets = batch
    torch.manual_seed(0)
    model = build_model("ecs-tea").train()
    loss_fn = Loss(model)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)
    losses = []
    for _ in range(STEPS):
        loss, _ = loss_fn(model(images), targets)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.25 * np.mean(losses[:5])
    with torch.no_grad():  # batch statistics: 120 steps are too few for BN running averages to settle
        dets = non_max_suppression(decode(model.raw(images)), conf_thres=0.25)
    errors, checked, matched = [], 0, 0
    for det, tgt in zip(dets, targets):
        for gt in tgt:
            kp = gt[5:].view(8, 3)
            vis = kp[:, 2] > 0
            w, h = gt[3] - gt[1], gt[4] - gt[2]
            if min(w, h) < 10 or vis.sum() < 4:  # slivers at the border and nearly hidden shoots
                continue
            checked += 1
            iou = box_iou(gt[None, 1:5], det[:, :4])[0] if len(det) else torch.zeros(1)
            if iou.max() < 0.5:
                continue
            matched += 1
            pred = det[iou.argmax(), 6:].view(8, 3)
            errors += (pred[vis, :2] - kp[vis, :2]).norm(dim=1).tolist()
    errors = np.array(errors)
    assert checked >= 5 and matched >= 0.8 * checked, (matched, checked)
    assert np.median(errors) < 1.5 and np.mean(errors < 3.0) >= 0.9, np.round(errors, 1)
