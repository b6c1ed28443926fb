"""Render the README pictures: an overview of the default scene and a wrist frame with ground truth.

    .venv/bin/python docs/make_figures.py   # writes docs/images/*.jpg
"""

from pathlib import Path

import cv2
import numpy as np

import sim  # noqa: F401
from sim.keypoints import SKELETON
from sim.scene import Scene, SceneConfig

OUT = Path(__file__).parent / "images"


def draw_truth(rgb: np.ndarray, truth) -> np.ndarray:
    """Boxes, keypoints (colour by visibility) and skeletons of every shoot in view."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    colour = {2: (0, 255, 255), 1: (0, 140, 255)}
    for s in range(len(truth.ids)):
        vis, kp, box = truth.visibility[s], truth.keypoints_px[s], truth.bbox_px[s]
        if not (vis > 0).any() or np.isnan(box).any():
            continue
        x0, y0, x1, y1 = np.round(box).astype(int)
        cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), 1)
        for a, b in SKELETON:
            if vis[a] and vis[b]:
                cv2.line(img, tuple(np.round(kp[a]).astype(int)), tuple(np.round(kp[b]).astype(int)), (255, 0, 255), 1)
        for k in range(8):
            if vis[k]:
                cv2.circle(img, tuple(np.round(kp[k]).astype(int)), 3, colour[int(vis[k])], -1)
    return img


def main() -> None:
    OUT.mkdir(exist_ok=True)
    scene = Scene(SceneConfig())
    scene.advance(0.5)
    i = scene.nearest_shoot()
    scene.aim_at(scene.keypoints_world()[i, -1], 0.35)
    scene.place_free_camera([2.6, -1.4, 2.2], [0.6, 0.0, 1.7])
    over = scene.capture(camera="free")
    wrist = scene.capture()
    depth = wrist.depth_z16.astype(np.float32) / 1000.0
    depth_vis = cv2.applyColorMap((np.clip(depth / 1.5, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    depth_vis[wrist.depth_z16 == 0] = 0
    cv2.imwrite(str(OUT / "overview.jpg"), cv2.cvtColor(over.rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    cv2.imwrite(str(OUT / "wrist_truth.jpg"), np.hstack([draw_truth(wrist.rgb, wrist.truth), depth_vis]),
                [cv2.IMWRITE_JPEG_QUALITY, 85])
    scene.close()
    print(f"wrote {OUT}/overview.jpg and wrist_truth.jpg")


if __name__ == "__main__":
    main()
