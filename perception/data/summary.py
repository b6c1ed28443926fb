"""Dataset summary: images, instances and keypoint visibility per split."""

from __future__ import annotations

import numpy as np

from perception.data.sample import Instance
from perception.data.splits import SPLITS
from perception.keypoints import KEYPOINT_NAMES


def summarize(per_split: dict[str, list[tuple[Instance, ...]]]) -> dict:
    """Counts per split and in total; `visibility` is [n_v0, n_v1, n_v2] over all keypoints, also per keypoint name."""
    summary: dict = {}
    names = [*SPLITS, "total"]
    for name in names:
        groups = [g for s in SPLITS for g in per_split.get(s, [])] if name == "total" else per_split.get(name, [])
        vis = np.array([i.visibility for g in groups for i in g], dtype=np.int64).reshape(-1, len(KEYPOINT_NAMES))
        per_kpt = {k: np.bincount(vis[:, j], minlength=3).tolist() for j, k in enumerate(KEYPOINT_NAMES)}
        summary[name] = {
            "images": len(groups),
            "instances": int(sum(len(g) for g in groups)),
            "visibility": np.bincount(vis.ravel(), minlength=3).tolist(),
            "keypoint_visibility": per_kpt,
        }
    return summary


def format_summary(summary: dict) -> str:
    """A printable table of a summary."""
    rows = [f"{'split':<6} {'images':>7} {'shoots':>7} {'v=0':>7} {'v=1':>7} {'v=2':>7}"]
    for name in [*SPLITS, "total"]:
        s = summary[name]
        v0, v1, v2 = s["visibility"]
        rows.append(f"{name:<6} {s['images']:>7} {s['instances']:>7} {v0:>7} {v1:>7} {v2:>7}")
    rows.append("")
    rows.append(f"{'keypoint':<11} {'v=0':>7} {'v=1':>7} {'v=2':>7}   (all splits)")
    for name, (v0, v1, v2) in summary["total"]["keypoint_visibility"].items():
        rows.append(f"{name:<11} {v0:>7} {v1:>7} {v2:>7}")
    return "\n".join(rows)
