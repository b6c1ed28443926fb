"""Euler-Bernoulli beam theory for branch hinges: k = E*I/L, I = pi*r^4/4, the lumping rule that places a
tapered beam's compliance at the hinges of a chain of rigid segments, modal damping, and cantilever frequencies."""

from __future__ import annotations

import math

import numpy as np

# First root of 1 + cos(bL) cosh(bL) = 0 (clamped-free cantilever).
BETA1_L = 1.8751040687119611


def second_moment_m4(radius_m: float) -> float:
    """Area moment of inertia I of a solid circular section."""
    return math.pi * radius_m**4 / 4.0


def hinge_stiffness_nm_per_rad(youngs_modulus_pa: float, radius_m: float, length_m: float) -> float:
    """Rotational stiffness of a segment lumped at its hinge: k = E*I/L."""
    return youngs_modulus_pa * second_moment_m4(radius_m) / length_m


def chain_hinge_stiffness_nm_per_rad(youngs_modulus_pa: float, radius_start_m: np.ndarray,
                                     radius_end_m: np.ndarray, segment_lengths_m: np.ndarray) -> np.ndarray:
    """Stiffness (n,) of the hinges of a chain of n rigid segments standing for a cantilever whose radius runs
    linearly from radius_start_m[i] to radius_end_m[i] along segment i (a taper, a step, or uniform).

    Lumping rule: hinge i sits at the start of segment i and stands for the beam from the middle of segment
    i-1 to the middle of segment i; the clamped root hinge stands for the beam from the clamp to the middle of
    segment 0. Its compliance is that span over E*I of the section at the middle of the span (midpoint rule):
    for equal segments the section at the hinge itself, and a quarter segment out for the root hinge. A
    uniform chain gets k = E*I/l inside and 2*E*I/l at the root. Taking instead the mean radius of the segment
    after each hinge makes a tapered twig too soft (1.7x the tip deflection of the tapered-beam integral).
    """
    r0 = np.asarray(radius_start_m, float)
    r1 = np.asarray(radius_end_m, float)
    lengths = np.asarray(segment_lengths_m, float)
    n = len(lengths)
    k = np.empty(n)
    for i in range(n):
        before = 0.0 if i == 0 else 0.5 * lengths[i - 1]  # span behind the hinge (none at the clamp)
        span = before + 0.5 * lengths[i]
        x = 0.5 * span - before  # middle of the span, measured from the hinge along the chain
        if x >= 0:
            r = r0[i] + (r1[i] - r0[i]) * x / lengths[i]
        else:
            r = r1[i - 1] + (r0[i - 1] - r1[i - 1]) * (-x) / lengths[i - 1]
        k[i] = youngs_modulus_pa * second_moment_m4(r) / span
    return k


def stiffness_proportional_damping(stiffness: np.ndarray, omega1_rad_s: float, damping_ratio: float) -> np.ndarray:
    """Joint damping c = beta*k with beta = 2*zeta/omega1: the first mode of the chain gets exactly the damping
    ratio zeta (modal damping of C = beta*K is zeta_n = beta*omega_n/2), higher modes more."""
    return 2.0 * damping_ratio / omega1_rad_s * np.asarray(stiffness, float)


def symplectic_stable(omega_rad_s: np.ndarray, damping_ratio: np.ndarray, timestep_s: float) -> np.ndarray:
    """Whether MuJoCo's semi-implicit step (explicit spring, implicit damping) keeps modes omega with damping
    ratios zeta bounded at step h: h^2 w^2 - 4 zeta w h - 4 < 0, i.e. h*w < 2*zeta + 2*sqrt(zeta^2 + 1)
    (h*w < 2 undamped)."""
    w = np.asarray(omega_rad_s, float)
    z = np.asarray(damping_ratio, float)
    return timestep_s * w < 2.0 * z + 2.0 * np.sqrt(z**2 + 1.0)


def cantilever_frequency_hz(
    youngs_modulus_pa: float, radius_m: float, length_m: float, density_kgm3: float, tip_mass_kg: float = 0.0
) -> float:
    """First natural frequency of a uniform circular cantilever with an optional tip mass.

    Without a tip mass this is the exact (1.875^2/2pi) sqrt(EI/(rho A L^4)); with one it is
    Rayleigh's estimate with the beam's effective mass 33/140 m at the tip, rescaled so that it
    reduces to the exact value at zero tip mass.
    """
    EI = youngs_modulus_pa * second_moment_m4(radius_m)
    area = math.pi * radius_m**2
    m_beam = density_kgm3 * area * length_m
    f_exact = BETA1_L**2 / (2.0 * math.pi) * math.sqrt(EI / (density_kgm3 * area * length_m**4))
    k_tip = 3.0 * EI / length_m**3
    f_rayleigh0 = math.sqrt(k_tip / (33.0 / 140.0 * m_beam)) / (2.0 * math.pi)
    f_rayleigh = math.sqrt(k_tip / (33.0 / 140.0 * m_beam + tip_mass_kg)) / (2.0 * math.pi)
    return f_exact * f_rayleigh / f_rayleigh0
