"""Survey: look at the canopy from a few wide views, detect shoots and keep one world estimate per shoot.

Each detection is placed in the world from its own frame (single-frame depth, a 5 px median window)
and detections of different views within `merge_gate_m` of each other (pick points) are taken for
one shoot; the higher-scoring view's estimate is kept. No ground-truth id is used for merging.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perception.checks import Checked, pair, spec
from perception.detector import Detection
from perception.keypoints import LEAF3_NODE
from sim.keypoints import KEYPOINT_NAMES, PICK_INDEX

LEAF2_NODE = KEYPOINT_NAMES.index("leaf2_node")
BUD_TIP = KEYPOINT_NAMES.index("bud_tip")


@dataclass(frozen=True)
class ShootLimits(Checked):
    """What the fused keypoints of a tea shoot look like in 3-D (m), wide around the one-bud-three-leaves
    geometry (pick point 10-20 mm below the leaf3 node, 18-26 mm between the leaf3 and leaf2 nodes,
    about 65-95 mm from the pick point to the bud tip); a candidate outside them is not cut."""

    PREFIX = "shoot_limits"
    stem_m: tuple[float, float] = spec((0.004, 0.040), pair(0.0, 1.0, "m"), "pick point - leaf3 node distance")
    internode_m: tuple[float, float] = spec((0.006, 0.060), pair(0.0, 1.0, "m"), "leaf3 node - leaf2 node distance")
    length_m: tuple[float, float] = spec((0.025, 0.200), pair(0.0, 1.0, "m"), "pick point - bud tip distance")


def implausible_shoot(keypoints_world: np.ndarray, limits: ShootLimits = ShootLimits()) -> str:
    """Why fused world keypoints (8, 3) are not a tea shoot ("" when every measurable distance is in its
    range; a distance with an unknown end is not checked)."""
    kp = np.asarray(keypoints_world, float)
    for name, (a, b), (lo, hi) in (("stem", (PICK_INDEX, LEAF3_NODE), limits.stem_m),
                                   ("internode", (LEAF3_NODE, LEAF2_NODE), limits.internode_m),
                                   ("length", (PICK_INDEX, BUD_TIP), limits.length_m)):
        d = float(np.linalg.norm(kp[a] - kp[b]))
        if np.isfinite(d) and not lo <= d <= hi:
            return f"{name} {d * 1000:.0f} mm, a tea shoot's is {lo * 1000:.0f}-{hi * 1000:.0f} mm"
    return ""


def shoot_distance_m(a_world: np.ndarray, b_world: np.ndarray) -> float:
    """Median over the keypoints known in both of the distances between two shoots' world keypoints (8, 3) (m;
    NaN when none is known in both): small for two estimates of one shoot even where one keypoint of one of them
    is far off (a survey pick point placed a stem node away)."""
    return _median_known(np.linalg.norm(np.asarray(a_world, float) - np.asarray(b_world, float), axis=-1))


def _median_known(d: np.ndarray) -> float:
    """Median of the finite per-keypoint distances d (8,), NaN when none is finite."""
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else float("nan")


@dataclass(eq=False)
class Candidate:
    """A shoot seen in the survey: world keypoints (NaN unknown), detector score and pick-point confidence."""

    keypoints_world: np.ndarray  # (8, 3)
    score: float
    pick_conf: float
    views: int = 1
    shoot_id_hint: int | None = None  # what the detector said (oracle only); used for scoring, never for control
    view_origin_m: np.ndarray | None = None  # (3,) world position of the camera whose view gave the keypoints

    @property
    def pick_world(self) -> np.ndarray:
        return self.keypoints_world[PICK_INDEX]

    @property
    def stem_dir(self) -> np.ndarray | None:
        """Unit vector from the pick point up the stem, or None when either keypoint is unknown."""
        d = self.keypoints_world[LEAF3_NODE] - self.pick_world
        n = float(np.linalg.norm(d))
        return d / n if np.isfinite(n) and n > 1e-4 else None


def worth_a_target(c: Candidate, min_score: float, min_score_one_view: float) -> bool:
    """Whether a survey candidate may become a target: a visible pick point and a score of at least `min_score`, and
    when only one survey view saw it of at least `min_score_one_view` too."""
    return c.pick_conf > 0 and c.score >= (max(min_score, min_score_one_view) if c.views <= 1 else min_score)


def ray_distance_m(a_world: np.ndarray, origin_m: np.ndarray, b_world: np.ndarray) -> float:
    """Median over the keypoints known in both of the distances of shoot b's world keypoints (8, 3) from the lines
    of sight through shoot a's from `origin_m` (m; NaN when none is known in both): small when a is b seen from
    there but placed at another depth along the view's rays."""
    a, b, o = np.asarray(a_world, float), np.asarray(b_world, float), np.asarray(origin_m, float)
    ray = a - o  # (8, 3)
    u = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    off = b - o  # (8, 3)
    return _median_known(np.linalg.norm(off - np.sum(off * u, axis=-1, keepdims=True) * u, axis=-1))  # of (8,)


def gate_offset_m(survey_pick_m: np.ndarray, fused_pick_m: np.ndarray, view_axis: np.ndarray | None = None,
                  survey_origin_m: np.ndarray | None = None) -> float:
    """How far a fused pick point lies from the survey's across a line of sight (m): with `survey_origin_m`, from the
    survey camera's ray through its pick point (along which the survey's depth error lies); else across
    `view_axis` (a unit vector: the observation camera's axis)."""
    p, q = np.asarray(survey_pick_m, float), np.asarray(fused_pick_m, float)
    if survey_origin_m is None:
        if view_axis is None:
            raise ValueError("gate_offset_m needs view_axis or survey_origin_m")
        survey_origin_m = p - np.asarray(view_axis, float)  # the line through the survey's point along the axis
    return ray_distance_m(p[None], survey_origin_m, q[None])


def merge_candidates(found: Sequence[tuple[Detection, np.ndarray] | tuple[Detection, np.ndarray, np.ndarray]],
                     merge_gate_m: float = 0.03) -> list[Candidate]:
    """One candidate per shoot from (detection, world keypoints (8, 3)[, the view's camera position (3,)]) of all
    survey views."""
    out: list[Candidate] = []
    for entry in sorted(found, key=lambda x: -x[0].score):
        det, kw, origin = entry[0], entry[1], entry[2:]
        pick = kw[PICK_INDEX]
        if not np.isfinite(pick).all():
            continue
        for c in out:
            if np.linalg.norm(c.pick_world - pick) < merge_gate_m:
                c.views += 1
                break
        else:
            out.append(Candidate(kw.copy(), float(det.score), float(det.keypoint_conf[PICK_INDEX]), 1,
                                 det.shoot_id, np.array(origin[0], float) if origin else None))
    return out
