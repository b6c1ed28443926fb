"""Wind: drag magnitude against 0.5 rho Cd A U^2, sway in gusts, none without wind, determinism, any azimuth."""

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
import trimesh

from sim.scene import Scene, SceneConfig
from sim.wind import WindConfig, WindField, gust_psd


def pick_point_track(scene: Scene, seconds: float, every: int = 10) -> np.ndarray:
    """(T, S, 3) pick-point positions sampled every `every` steps."""
    out = []
    for _ in range(int(seconds / scene.model.opt.timestep / every)):
        scene.step(every)
        out.append(scene.keypoints_world()[:, -1].copy())
    return np.array(out)


def test_leaf_drag_matches_quadratic_law():
    """Steady 5 m/s: each leaf's force is 0.5 rho Cd A (U.n)^2 within 2x, with A and n from the compiled mesh."""
    cfg = SceneConfig(wind=WindConfig(mean_speed_mps=5.0, turbulence_intensity=0.0))
    scene = Scene(cfg)
    m, d = scene.model, scene.data
    centre, _, F = scene.drag_element_forces()
    U = scene.wind.velocity(centre, 0.0)
    rho, cd = cfg.wind.air_density_kgm3, cfg.wind.leaf_drag_coefficient
    checked = 0
    for e, elem in enumerate(scene.handles.drag):
        if elem.kind != "plate":
            continue
        # Independent area and normal: the mesh as compiled, in world coordinates.
        g = m.geom(elem.geom).id
        mesh_id = m.geom_dataid[g]
        va, nv_ = m.mesh_vertadr[mesh_id], m.mesh_vertnum[mesh_id]
        fa, nf = m.mesh_faceadr[mesh_id], m.mesh_facenum[mesh_id]
        V = m.mesh_vert[va:va + nv_] @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        tm = trimesh.Trimesh(V, m.mesh_face[fa:fa + nf], process=False)
        area = tm.area / 2.0  # two faces of a thin blade (the rim is negligible)
        normal = d.geom_xmat[g].reshape(3, 3)[:, np.argmin(m.geom_size[g])]  # thinnest principal axis
        un = float(U[e] @ normal)
        if abs(un) < 0.7 * np.linalg.norm(U[e]):
            continue  # only leaves roughly facing the wind: edge-on ones feel mostly skin friction
        expected = 0.5 * rho * cd * area * un**2
        ratio = np.linalg.norm(F[e]) / expected
        assert 0.5 < ratio < 2.0, (elem.body, ratio)
        checked += 1
    assert checked >= 8


def test_gusts_sway_pick_points_and_calm_does_not():
    gusty = Scene(SceneConfig(wind=WindConfig(mean_speed_mps=3.0)))
    gusty.advance(1.0)
    P = pick_point_track(gusty, 3.0)
    sway_mm = 1000 * np.sqrt(((P - P.mean(0)) ** 2).sum(-1).mean(0))  # per shoot
    assert 2.0 <= np.median(sway_mm) <= 50.0, sway_mm
    assert sway_mm.max() < 50.0

    calm = Scene(SceneConfig(wind=WindConfig(mean_speed_mps=0.0)))
    rest = calm.keypoints_world()[:, -1].copy()
    P0 = pick_point_track(calm, 2.0)
    assert 1000 * np.sqrt(((P0 - rest) ** 2).sum(-1).mean(0)).max() < 0.5


def test_steady_wind_bends_but_does_not_sway():
    scene = Scene(SceneConfig(wind=WindConfig(mean_speed_mps=3.0, turbulence_intensity=0.0)))
    rest = scene.keypoints_world()[:, -1].copy()
    scene.advance(3.0)  # let the initial transient decay
    P = pick_point_track(scene, 1.0)
    bend = np.linalg.norm(P.mean(0) - rest, axis=1)
    sway = np.sqrt(((P - P.mean(0)) ** 2).sum(-1).mean(0))
    assert np.median(bend) > 5 * np.median(sway)


def test_same_seed_same_trajectory_other_seed_differs():
    cfg = SceneConfig(wind=WindConfig(mean_speed_mps=3.0))
    a, b = Scene(cfg), Scene(cfg)
    a.advance(0.5)
    b.advance(0.5)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    b.reset(seed=7)
    b.advance(0.5)
    assert not np.allclose(a.data.qpos, b.data.qpos)


def test_gust_field_statistics_and_coherence():
    cfg = WindConfig(mean_speed_mps=3.0, turbulence_intensity=0.3, direction_deg=0.0)
    field = WindField(cfg, seed=1)
    t = np.arange(0, 600, 0.05)
    p = np.array([[0.5, 0.0, 1.5]])
    u = np.array([field.velocity(p, ti)[0] for ti in t[::4]])
    assert u[:, 0].mean() == pytest.approx(3.0, abs=0.15)
    assert u[:, 0].std() == pytest.approx(0.9, rel=0.2)  # sigma_u = I U
    # Neighbouring points (10 cm apart) are strongly but not perfectly correlated; far ones less.
    pts = np.array([[0.5, 0, 1.5], [0.5, 0.1, 1.5], [0.5, 3.0, 1.5]])
    series = np.array([field.velocity(pts, ti)[:, 0] for ti in t[::4]])
    near = np.corrcoef(series[:, 0], series[:, 1])[0, 1]
    far = np.corrcoef(series[:, 0], series[:, 2])[0, 1]
    assert 0.8 < near < 0.9999
    assert far < near


def test_spectrum_integrates_to_variance():
    f = np.geomspace(1e-4, 1e3, 20000)
    for kind in ("kaimal", "von_karman"):
        S = gust_psd(f, kind, sigma=1.0, U=3.0, L=3.0)
        assert np.trapezoid(S, f) == pytest.approx(1.0, rel=0.1)


def test_gust_band_variance_follows_the_kaimal_spectrum_to_20_hz():
    """Along-wind gusts at a point, 600 s at 100 Hz, 4 seeds: each band's variance is the Kaimal integral over the
    band (S(f) = sigma^2 4 (L/U) / (1 + 6 f L/U)^(5/3)), scaled as the field is to sigma_u over its frequency range.
    Bands start and end on the edges of the field's log-spaced mode bins (one mode somewhere in each bin), and the
    field reaches past the twigs' first modes (5-11 Hz) up to 20 Hz."""
    U, I, L = 3.0, 0.35, 3.0
    cfg = WindConfig(mean_speed_mps=U, turbulence_intensity=I, direction_deg=0.0, integral_length_m=L)
    lo, hi = cfg.frequency_range_hz
    assert hi >= 15.0
    s2 = (I * U) ** 2
    kaimal = lambda f: s2 * 4 * L / U / (1 + 6 * f * L / U) ** (5 / 3)
    scale = s2 / scipy.integrate.quad(kaimal, lo, hi)[0]
    edges = np.geomspace(lo, hi, cfg.n_modes + 1)
    cut = [np.searchsorted(edges, x) for x in (0.5, 5.0, 10.0, 15.0)]  # bin edges at or just above these
    bands = [(edges[0], edges[cut[0]]), (edges[cut[0]], edges[cut[1]]), (edges[cut[1]], hi), (edges[cut[2]], hi),
             (edges[cut[3]], hi)]
    t = np.arange(0.0, 600.0, 0.01)
    for seed in range(4):
        field = WindField(cfg, seed=seed)
        u = np.array([field.velocity(np.array([[0.5, 0.0, 1.5]]), ti)[0, 0] for ti in t]) - U
        f, P = scipy.signal.periodogram(u, 100.0, window="hann")
        ratio = [np.trapezoid(P[(f >= a) & (f < b)], f[(f >= a) & (f < b)])
                 / (scale * scipy.integrate.quad(kaimal, a, b)[0]) for a, b in bands]
        np.testing.assert_allclose(ratio, 1.0, atol=0.05, err_msg=f"seed {seed}: {np.round(ratio, 3)}")


@pytest.mark.parametrize("direction_deg", [0.0, 135.0, 270.0])
def test_steady_wind_bends_shoots_downwind_in_any_direction(direction_deg):
    """Steady 4 m/s from any azimuth: the drag does positive work, so (nearly) every pick point moves with a
    positive component along the wind's azimuth (cos, sin of direction_deg), and the shoots' mean horizontal
    displacement points within 25 deg of it (each twig's hinges let it bend only in some directions)."""
    wind = WindConfig(mean_speed_mps=4.0, turbulence_intensity=0.0, direction_deg=direction_deg)
    scene = Scene(SceneConfig(wind=wind))
    rest = scene.keypoints_world()[:, -1].copy()
    scene.advance(3.0)
    horiz = (pick_point_track(scene, 0.5).mean(0) - rest)[:, :2]  # (S, 2) mean horizontal displacement
    th = np.radians(direction_deg)
    downwind = np.array([np.cos(th), np.sin(th)])
    assert np.median(np.linalg.norm(horiz, axis=1)) > 1e-3  # bent by millimetres at least
    assert np.mean(horiz @ downwind > 0) >= 0.9, horiz @ downwind
    mean = horiz.mean(0)
    assert mean @ downwind / np.linalg.norm(mean) > np.cos(np.radians(25.0)), mean


def test_gust_field_follows_the_wind_azimuth():
    """At 210 deg the mean wind is U (cos, sin) of the azimuth and the gusts' along-wind spread is I U, the
    cross-wind one lateral_ratio times that (the field's axes turn with the wind)."""
    cfg = WindConfig(mean_speed_mps=3.0, turbulence_intensity=0.3, direction_deg=210.0)
    field = WindField(cfg, seed=2)
    u = np.array([field.velocity(np.array([[0.5, 0.0, 1.5]]), t)[0] for t in np.arange(0, 600, 0.2)])
    th = np.radians(210.0)
    along, cross = np.array([np.cos(th), np.sin(th), 0.0]), np.array([-np.sin(th), np.cos(th), 0.0])
    np.testing.assert_allclose(u.mean(0)[:2], 3.0 * along[:2], atol=0.2)
    assert (u @ along).std() == pytest.approx(0.9, rel=0.2)
    assert (u @ cross).std() == pytest.approx(0.75 * 0.9, rel=0.25)
