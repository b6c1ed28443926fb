"""Session 17: with servo_hold_height the servo's re-fusions move the goal only across the observed stem."""

import numpy as np
import pytest

from harvest.episode import height_held


def test_height_held_drops_the_offset_along_the_stem_by_hand():
    origin = np.array([1.0, 2.0, 3.0])
    stem = np.array([0.0, 0.0, 0.015])  # the stem runs up z; its length does not matter
    # 12 mm up the stem and (3, -4) mm across it -> only the (3, -4) mm stay
    p = origin + [0.003, -0.004, 0.012]
    assert np.allclose(height_held(p, origin, stem), origin + [0.003, -0.004, 0.0])
    tilted = np.array([0.0, 1.0, 1.0])  # 45 degrees: of (0, 0, 0.02) the half along it, (0, 0.01, 0.01), goes
    assert np.allclose(height_held(origin + [0.0, 0.0, 0.02], origin, tilted), origin + [0.0, -0.01, 0.01])
    # a point across the stem stays where it is
    assert np.allclose(height_held(origin + [0.005, 0.0, 0.0], origin, stem), origin + [0.005, 0.0, 0.0])
    assert np.allclose(height_held(origin, origin, stem), origin)
    with pytest.raises(ValueError):
        height_held(np.zeros(2), origin, stem)
