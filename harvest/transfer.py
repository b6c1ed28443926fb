"""Transfers that keep clear of the canopy: the joint-space line between two poses, or, where that line passes
through leaves, a path that first backs the cutter out along its own axis and/or comes into the goal along its
axis from further out.

A min-jerk joint move follows the straight joint-space line, and between two poses outside the canopy (after the
retreat, before the pre-cut pose) that line can still swing the blades through the leaves between the two targets:
over seeds 1600-1602 at 3 m/s (oracle) every transfer with contacts had a summed intrusion of 0.05 m or more into a
2 cm margin around static leaf copies (`sim.ik.ClearanceModel`), and none under it did (`runs/s18/transfer_diag.py`);
the episode's defaults are tighter (a 3 cm margin, 0.02 m), since the leaves sway into a path judged clear.
Backing out costs time in proportion to the joint spans added (a min-jerk move lasts 1.875 span / peak speed), so
the cheapest clear path is taken, and the line is kept when it is clear enough or nothing is clearer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.ik import ArmIK, ClearanceModel

SAMPLES_PER_SEGMENT = 8  # configurations checked along each joint-space segment


@dataclass(frozen=True)
class TransferPath:
    """Waypoints of a transfer (the goal last, the start excluded), its summed intrusion and its joint span."""

    waypoints: tuple[np.ndarray, ...]
    intrusion_m: float
    span_rad: float
    backoff_m: tuple[float, float]  # (at the start, at the goal); (0, 0): the joint-space line


def path_span_rad(q_start: np.ndarray, waypoints: Sequence[np.ndarray]) -> float:
    """Sum over the segments of the largest joint change (what a chain of min-jerk moves takes time for)."""
    qs = [np.asarray(q_start, float), *(np.asarray(q, float) for q in waypoints)]
    return float(sum(np.max(np.abs(b - a)) for a, b in zip(qs[:-1], qs[1:])))


def backed_out(ik: ArmIK, q: np.ndarray, distance_m: float) -> np.ndarray | None:
    """Joint angles that put the cutter `distance_m` back along its own pointing axis from where q puts it (IK from
    q, so the posture stays), or None when that is unreachable."""
    p, axis = ik.site_pose(q)
    res = ik.solve(p - distance_m * axis, axis, q0=q)
    return res.q if res.converged else None


def clear_transfer(ik: ArmIK, clearance: ClearanceModel, q_start: np.ndarray, q_goal: np.ndarray,
                   backoffs_m: Sequence[float], max_intrusion_m: float) -> TransferPath:
    """The transfer from q_start to q_goal: the joint-space line if its intrusion is at most max_intrusion_m; else,
    of the paths that back out by one of `backoffs_m` at the start, at the goal or at both, the one with the
    smallest joint span among those within max_intrusion_m, or failing that the least intruding one if it
    intrudes less than the line."""
    q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
    line = TransferPath((q_goal,), clearance.path_intrusion_m([q_start, q_goal], SAMPLES_PER_SEGMENT),
                        path_span_rad(q_start, [q_goal]), (0.0, 0.0))
    if line.intrusion_m <= max_intrusion_m:
        return line
    options = []
    for d in backoffs_m:
        a, b = backed_out(ik, q_start, d), backed_out(ik, q_goal, d)
        for via, back in (((a,), (d, 0.0)), ((b,), (0.0, d)), ((a, b), (d, d))):
            if any(q is None for q in via):
                continue
            wp = (*via, q_goal)
            options.append(TransferPath(wp, clearance.path_intrusion_m([q_start, *wp], SAMPLES_PER_SEGMENT),
                                        path_span_rad(q_start, wp), back))
    clear = [p for p in options if p.intrusion_m <= max_intrusion_m]
    if clear:
        return min(clear, key=lambda p: p.span_rad)
    best = min(options, key=lambda p: p.intrusion_m, default=line)
    return best if best.intrusion_m < line.intrusion_m else line
