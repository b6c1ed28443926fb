"""Time-varying, spatially travelling wind and the quadratic drag it puts on leaves, stems and buds.

The field is mean wind plus frozen turbulence (Taylor's hypothesis) advected at the mean speed:
a sum of Fourier modes per component (along-wind, cross-wind, vertical) whose amplitudes follow a
gust spectrum, so neighbouring shoots feel the same gust a little apart in time and phase:
coherent but not identical. Steady wind alone bends branches but gives no sway, hence the gusts.

Drag (per geom, applied through xfrc_applied at the geom centre):
  plate (leaf)   F = 0.5 rho Cd A |u.n| (u.n) n + 0.5 rho Cf A |u_t| u_t
  cylinder       F = 0.5 rho Cd D L |u_perp| u_perp
with u the wind velocity relative to the moving geom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.checks import Checked, Number, OneOf, Range, integer, non_negative, positive, spec
from sim.errors import ConfigError
from sim.rotations import azimuth_unit

# Beyond a strong gale the quadratic leaf drag with fixed coefficients (and an intact canopy) is no model.
MAX_WIND_MPS = 25.0


@dataclass(frozen=True)
class WindConfig(Checked):
    """Mean wind, turbulence and drag coefficients."""

    PREFIX = "wind"
    mean_speed_mps: float = spec(2.0, Number(0.0, MAX_WIND_MPS, unit="m/s"),
                                 "mean wind speed (the drag model holds up to a gale)")
    direction_deg: float = spec(90.0, Number(unit="deg"), "azimuth the wind blows towards (0 = +x)")
    turbulence_intensity: float = spec(0.35, Number(0.0, 2.0), "sigma_u / U, typical inside a canopy")
    gust_spectrum: str = spec("kaimal", OneOf(("kaimal", "von_karman")), "gust spectrum")
    integral_length_m: float = spec(3.0, positive("m", 1000.0), "turbulence integral length")
    frequency_range_hz: tuple[float, float] = spec((0.05, 20.0), Range(Number(0.0, 100.0, lo_open=True, unit="Hz")),
                                                   "gust modes span this band, past the twigs' first modes (5-11 Hz)")
    n_modes: int = spec(32, integer(1, 4096), "gust modes per component, log-spaced")
    lateral_ratio: float = spec(0.75, non_negative(), "sigma_v / sigma_u")
    vertical_ratio: float = spec(0.5, non_negative(), "sigma_w / sigma_u")
    lateral_coherence: float = spec(0.6, non_negative(), "transverse wavenumber relative to the along-wind one")
    air_density_kgm3: float = spec(1.204, positive("kg/m^3"), "air density")
    leaf_drag_coefficient: float = spec(1.2, non_negative(), "leaf normal drag coefficient")
    leaf_friction_coefficient: float = spec(0.05, non_negative(), "leaf skin friction coefficient")
    stem_drag_coefficient: float = spec(1.1, non_negative(), "stem (cylinder) drag coefficient")
    field_rate_hz: float = spec(100.0, Number(10.0, 10000.0, unit="Hz"),
                                "the gust field is sampled at this rate and held between samples")
    drag_update: str = spec("field", OneOf(("field", "step")),
                            "drag recomputed at the field's rate and held (field), or every step (step)")
    seed: int = spec(0, integer(0), "gust phase seed")

    def check(self) -> None:
        if self.frequency_range_hz[1] > 0.25 * self.field_rate_hz:
            raise ConfigError("wind.frequency_range_hz", self.frequency_range_hz,
                              f"the highest gust frequency must be at most a quarter of wind.field_rate_hz "
                              f"({self.field_rate_hz:g} Hz): a field held between samples passes less of it")

    def direction(self) -> np.ndarray:
        """Unit vector (horizontal) the mean wind blows towards."""
        return azimuth_unit(self.direction_deg)


def gust_psd(f_hz: np.ndarray, spectrum: str, sigma: float, U: float, L: float) -> np.ndarray:
    """One-sided gust power spectral density S(f) (m^2/s^2/Hz) integrating to about sigma^2."""
    n = f_hz * L / U
    if spectrum == "kaimal":
        return sigma**2 * (4.0 * L / U) / (1.0 + 6.0 * n) ** (5.0 / 3.0)
    return sigma**2 * (4.0 * L / U) / (1.0 + 70.8 * n**2) ** (5.0 / 6.0)


def band_variance(edges_hz: np.ndarray, spectrum: str, sigma: float, U: float, L: float) -> np.ndarray:
    """Variance of the gust spectrum in each band [edges[i], edges[i+1]] (m^2/s^2): each mode carries its whole
    band, so the field's band variances follow the spectrum wherever a mode's frequency falls inside its band."""
    sub = np.geomspace(edges_hz[:-1], edges_hz[1:], 17, axis=1)  # (M, 17) per band
    return np.trapezoid(gust_psd(sub, spectrum, sigma, U, L), sub, axis=1)


class WindField:
    """u(x, t) = U e + sum_m a_m c_m cos(k_m . x - 2 pi f_m t + phi_m), vectorised over points."""

    def __init__(self, cfg: WindConfig, seed: int | None = None) -> None:
        self.cfg = cfg
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0 if seed is None else seed, 0x57D]))
        U = cfg.mean_speed_mps
        e = cfg.direction()
        e_perp = np.array([-e[1], e[0], 0.0])
        self.mean = U * e
        sigma_u = cfg.turbulence_intensity * U
        f_lo, f_hi = cfg.frequency_range_hz
        M = cfg.n_modes
        edges = np.geomspace(f_lo, f_hi, M + 1)
        amps, dirs, ks, freqs, phases = [], [], [], [], []
        U_c = max(U, 0.5)  # advection speed of the frozen turbulence
        for comp_dir, ratio in ((e, 1.0), (e_perp, cfg.lateral_ratio), (np.array([0.0, 0, 1]), cfg.vertical_ratio)):
            f = np.sqrt(edges[1:] * edges[:-1]) * np.exp(rng.uniform(-0.3, 0.3, M) * np.log(edges[1] / edges[0]))
            sigma = ratio * sigma_u
            a = np.sqrt(2.0 * band_variance(edges, cfg.gust_spectrum, sigma, max(U, 1e-6), cfg.integral_length_m))
            if sigma > 0:  # renormalise the truncated band to the requested variance
                a *= sigma / math.sqrt(0.5 * np.sum(a**2))
            k_along = 2 * math.pi * f / U_c
            tdir = rng.normal(size=(M, 3))
            tdir -= (tdir @ e)[:, None] * e[None, :]
            tdir /= np.linalg.norm(tdir, axis=1, keepdims=True)
            k = k_along[:, None] * e[None, :] + (cfg.lateral_coherence * k_along
                                                  * rng.uniform(0.5, 1.5, M))[:, None] * tdir
            amps.append(a)
            dirs.append(np.repeat(comp_dir[None, :], M, 0))
            ks.append(k)
            freqs.append(f)
            phases.append(rng.uniform(0, 2 * math.pi, M))
        self.a = np.concatenate(amps)  # (3M,)
        self.c = np.concatenate(dirs)  # (3M, 3)
        self.k = np.concatenate(ks)  # (3M, 3)
        self.omega = 2 * math.pi * np.concatenate(freqs)  # (3M,)
        self.phi = np.concatenate(phases)  # (3M,)
        self._kT = np.ascontiguousarray(self.k.T)
        self._ac = (self.a[:, None] * self.c).astype(np.float32)  # (3M, 3) amplitude times direction

    def velocity(self, points: np.ndarray, t: float) -> np.ndarray:
        """Wind velocity (P, 3) at world points (P, 3) and time t. The temporal phase is reduced mod 2 pi in double
        precision, so the cosines can run in single precision (7x faster; velocities agree to ~1e-6 m/s)."""
        phase = np.mod(self.phi - self.omega * t, 2.0 * math.pi)  # (3M,)
        arg = (points @ self._kT + phase).astype(np.float32)  # (P, 3M)
        return self.mean[None, :] + np.cos(arg) @ self._ac  # (P, 3)

    def speed_at(self, point: np.ndarray, t: float) -> float:
        """Wind speed at one point (for logging)."""
        return float(np.linalg.norm(self.velocity(np.asarray(point, float)[None, :], t)[0]))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (P, 3) arrays (faster than np.cross for small P)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def drag_forces(u_rel: np.ndarray, axis: np.ndarray, area_m2: np.ndarray, is_plate: np.ndarray,
                rho: float, cd_plate: float, cf_plate: float, cd_cyl: float) -> np.ndarray:
    """Quadratic drag (P, 3) for relative wind u_rel (P, 3) on plates (normal axis) or cylinders (axis)."""
    un = np.sum(u_rel * axis, axis=1, keepdims=True)  # (P, 1) component along the normal / axis
    normal_part = un * axis
    tangential = u_rel - normal_part
    t_speed = np.linalg.norm(tangential, axis=1, keepdims=True)
    q = 0.5 * rho * area_m2[:, None]
    plate = q * (cd_plate * np.abs(un) * normal_part + cf_plate * t_speed * tangential)
    cylinder = q * cd_cyl * t_speed * tangential
    return np.where(is_plate[:, None], plate, cylinder)
