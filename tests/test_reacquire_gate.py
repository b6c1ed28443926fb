"""The re-acquisition gate: how far the fused pick point lies from the survey's, measured across the survey camera's
line of sight (where the survey's single-frame depth cannot err) or across the observation camera's axis."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.survey import gate_offset_m


def test_a_depth_error_along_the_survey_ray_is_no_offset_from_it_but_is_one_across_the_observation_axis():
    """Survey camera at the origin looking along +z at a pick point 0.5 m out; the fused point lies 0.2 m further along
    that ray and 1 cm beside it. By hand: 0.01 m from the survey's ray; across an observation axis along +x, the
    shift (0.01, 0, 0.2) loses its x part and leaves 0.2 m."""
    survey, fused = np.array([0.0, 0.0, 0.5]), np.array([0.01, 0.0, 0.7])
    assert gate_offset_m(survey, fused, survey_origin_m=np.zeros(3)) == pytest.approx(0.01, abs=1e-12)
    assert gate_offset_m(survey, fused, view_axis=np.array([1.0, 0.0, 0.0])) == pytest.approx(0.2, abs=1e-12)
    # the survey's ray wins when both are given; an observation axis along the survey ray agrees with it
    assert gate_offset_m(survey, fused, np.array([1.0, 0.0, 0.0]), np.zeros(3)) == pytest.approx(0.01, abs=1e-12)
    assert gate_offset_m(survey, fused, view_axis=np.array([0.0, 0.0, 1.0])) == pytest.approx(0.01, abs=1e-12)


def test_an_oblique_ray_by_hand():
    """Survey camera at (1, 1, 0), the ray (0.6, 0, 0.8), the survey pick point 0.5 m along it; a fused point
    moved 3 cm along y (perpendicular to the ray) and 4 cm along the ray is 3 cm off it."""
    o = np.array([1.0, 1.0, 0.0])
    u = np.array([0.6, 0.0, 0.8])
    survey = o + 0.5 * u
    fused = survey + np.array([0.0, 0.03, 0.0]) + 0.04 * u
    assert gate_offset_m(survey, fused, survey_origin_m=o) == pytest.approx(0.03, abs=1e-12)


def test_without_a_line_of_sight_it_refuses():
    with pytest.raises(ValueError, match="view_axis"):
        gate_offset_m(np.zeros(3), np.ones(3))
