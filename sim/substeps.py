"""Impact substeps: a physics step split while the tree moves far faster than any sway.

The tree's lightest hinges are stable at dt = 2 ms for sway (under about 6 rad/s in gusts of 5 m/s) and for the
time-step check's linear modes, but not for an arm pressing hard into a twig: a leaf pushed 10-36 mm deep whips the
shoot segments beside it to hundreds of rad/s, where the step turns them by most of a radian and the velocity terms
the integrator treats explicitly grow without bound (docs/simulator.md, "Impact substeps"). Splitting only those
steps keeps every ordinary step exactly as it was.
"""

from __future__ import annotations

import math


def impact_substeps(max_speed_rad_s: float, per_substep_rad_s: float, max_substeps: int) -> int:
    """How many equal substeps a physics step takes when the fastest tree hinge turns at max_speed_rad_s: one
    while it is at most per_substep_rad_s, else ceil(speed / per_substep_rad_s), at most max_substeps
    (per_substep_rad_s = 0: always one)."""
    if per_substep_rad_s <= 0 or not max_speed_rad_s > per_substep_rad_s:  # NaN speeds too: the step reports them
        return 1
    return int(min(max_substeps, math.ceil(max_speed_rad_s / per_substep_rad_s)))
