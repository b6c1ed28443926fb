"""Issue 15 item 5: a fused candidate whose 3-D size is not a tea shoot's is not cut."""

import numpy as np
import pytest

from harvest.survey import BUD_TIP, LEAF2_NODE, LEAF3_NODE, ShootLimits, implausible_shoot
from sim.errors import ConfigError
from sim.keypoints import PICK_INDEX


def shoot(stem_m=0.015, internode_m=0.022, tip_m=0.080) -> np.ndarray:
    """Keypoints (8, 3) of a straight vertical shoot: pick point at the origin, nodes and bud tip above it."""
    kp = np.full((8, 3), np.nan)
    kp[PICK_INDEX] = 0.0
    kp[LEAF3_NODE] = [0.0, 0.0, stem_m]
    kp[LEAF2_NODE] = [0.0, 0.0, stem_m + internode_m]
    kp[BUD_TIP] = [0.0, 0.0, tip_m]
    return kp


def test_a_tea_shoot_passes_and_each_wrong_distance_is_named():
    assert implausible_shoot(shoot()) == ""
    assert implausible_shoot(shoot(stem_m=0.06)).startswith("stem 60 mm")
    assert implausible_shoot(shoot(internode_m=0.002)).startswith("internode 2 mm")
    assert implausible_shoot(shoot(tip_m=0.45)).startswith("length 450 mm")


def test_unknown_keypoints_are_not_checked():
    kp = shoot(stem_m=0.06)
    kp[LEAF3_NODE] = np.nan  # the stem and internode cannot be measured; the length still can
    assert implausible_shoot(kp) == ""
    assert implausible_shoot(np.full((8, 3), np.nan)) == ""


def test_limits_are_validated_naming_the_field():
    with pytest.raises(ConfigError, match="shoot_limits.stem_m"):
        ShootLimits(stem_m=(0.05, 0.01))
