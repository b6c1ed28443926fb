"""The default tree's tapered twigs, in place, against beam theory computed here: static tip deflection against the
tapered-beam integral, first frequency against a finite-element model of the same tapered twig with its leaves
and shoot as rigid attached masses, and the damping ratio by logarithmic decrement."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal
import trimesh

from sim.leaf_mesh import make_leaf
from sim.scene import Scene, SceneConfig
from sim.wind import WindConfig


@pytest.fixture(scope="module")
def scene():
    s = Scene(SceneConfig(wind=WindConfig(mean_speed_mps=0.0)))
    yield s
    s.close()


def twig_frame(twig):
    """Chord base, unit axis, length and two unit normals (n1 horizontal, n2 = axis x n1)."""
    base, tip = twig.points[0], twig.points[-1]
    t = (tip - base) / np.linalg.norm(tip - base)
    n1 = np.cross(t, [0.0, 0.0, 1.0])
    n1 /= np.linalg.norm(n1)
    n2 = np.cross(t, n1)
    return base, t, float(np.sum(np.linalg.norm(np.diff(twig.points, axis=0), axis=1))), n1, n2


def radius_at(cfg, s, L):
    """The configured taper: linear from twig_base_radius_m to twig_tip_radius_m."""
    return cfg.twig_base_radius_m + (cfg.twig_tip_radius_m - cfg.twig_base_radius_m) * s / L


def tree_dofs(scene: Scene, t: int) -> np.ndarray:
    m = scene.model
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"twig{t}_0")
    return np.nonzero((m.body_rootid[m.dof_bodyid] == root) & (m.jnt_stiffness[m.dof_jntid] > 0))[0]


def tip_point(scene: Scene, t: int) -> np.ndarray:
    """World position of twig t's tip (the end of its last segment)."""
    n = scene.config.tree.twig_segments
    b = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, f"twig{t}_{n - 1}")
    L = np.linalg.norm(scene.layout.twigs[t].points[-1] - scene.layout.twigs[t].points[-2])
    return scene.data.xpos[b] + scene.data.xmat[b].reshape(3, 3) @ np.array([0.0, 0.0, L])


def rigid_attachments(scene: Scene, t: int):
    """(mass, CoM, inertia about CoM) in world axes of each mature leaf (from its mesh: mass = area x areal
    density, uniform solid) and of the whole shoot (from the compiled bodies at the built pose)."""
    cfg, twig = scene.config.tree, scene.layout.twigs[t]
    out = []
    for _, leaf in twig.leaves:
        mesh = make_leaf(leaf.length_m, leaf.width_m, cfg.leaf_thickness_m, leaf.curl_m, leaf.fold_rad)
        tm = trimesh.Trimesh(mesh.vertices @ leaf.R.T + leaf.node, mesh.faces, process=False)
        mass = mesh.area_m2 * cfg.leaf_areal_density_kgm2
        tm.density = mass / tm.volume
        out.append((mass, tm.center_mass, tm.moment_inertia, leaf.node))
    m, d = scene.model, scene.data
    sid = twig.shoot.id
    bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"shoot{sid}_{x}") for x in "ab"]
    mass = sum(m.body_mass[b] for b in bodies)
    com = sum(m.body_mass[b] * d.xipos[b] for b in bodies) / mass
    inertia = np.zeros((3, 3))
    for b in bodies:
        R = d.ximat[b].reshape(3, 3)
        r = d.xipos[b] - com
        inertia += R @ np.diag(m.body_inertia[b]) @ R.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    out.append((mass, com, inertia, twig.points[-1]))
    return out


def fe_first_frequency_hz(scene: Scene, t: int, n_el: int = 60) -> float:
    """Euler-Bernoulli Hermite elements along the twig's chord (radius tapering linearly base to tip, density and
    E as configured), both bending planes, clamped root; leaves and shoot as rigid bodies on the nearest node."""
    cfg, twig = scene.config.tree, scene.layout.twigs[t]
    base, ax, L, n1, n2 = twig_frame(twig)
    E, rho = cfg.wood_youngs_modulus_pa, cfg.wood_density_kgm3
    ndof = 4 * (n_el + 1)  # per node: w1, w1', w2, w2'
    K, M = np.zeros((ndof, ndof)), np.zeros((ndof, ndof))
    h = L / n_el
    ke = np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                   [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]]) / h**3
    me = np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                   [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]]) * h / 420
    for e in range(n_el):
        r = radius_at(cfg, (e + 0.5) * h, L)
        EI, rhoA = E * math.pi * r**4 / 4, rho * math.pi * r**2
        for plane in (0, 2):
            idx = np.array([4 * e + plane, 4 * e + plane + 1, 4 * e + 4 + plane, 4 * e + 5 + plane])
            K[np.ix_(idx, idx)] += EI * ke
            M[np.ix_(idx, idx)] += rhoA * me
    B_u = np.stack([n1, np.zeros(3), n2, np.zeros(3)], axis=1)  # node displacement from (w1, w1', w2, w2')
    B_phi = np.stack([np.zeros(3), n2, np.zeros(3), -n1], axis=1)  # node rotation: axis x d(u)/ds
    for mass, com, inertia, attach in rigid_attachments(scene, t):
        j = int(np.clip(round(float((attach - base) @ ax) / h), 0, n_el))
        e = com - (base + j * h * ax)
        ex = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
        Bv = B_u - ex @ B_phi  # CoM velocity = u' + phi' x e
        idx = np.arange(4 * j, 4 * j + 4)
        M[np.ix_(idx, idx)] += mass * Bv.T @ Bv + B_phi.T @ inertia @ B_phi
    free = np.arange(4, ndof)  # clamped: w and w' zero at the root
    lam = scipy.linalg.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], eigvals_only=True, subset_by_index=[0, 0])
    return math.sqrt(lam[0]) / (2 * math.pi)


def tapered_tip_deflection_m(scene: Scene, t: int, force_n: float) -> float:
    """delta = int_0^L F (L - s)^2 / (E I(s)) ds with I(s) = pi r(s)^4 / 4, r tapering linearly."""
    cfg, twig = scene.config.tree, scene.layout.twigs[t]
    _, _, L, _, _ = twig_frame(twig)
    E = cfg.wood_youngs_modulus_pa
    val, _ = scipy.integrate.quad(lambda s: (L - s) ** 2 / (E * math.pi * radius_at(cfg, s, L) ** 4 / 4), 0, L)
    return force_n * val


def test_static_tip_deflection_matches_the_tapered_beam_integral(scene):
    """A 20 mN tip load across each twig (horizontal, perpendicular to it), settled with extra damping."""
    m, d = scene.model, scene.data
    scene.reset()
    n = scene.config.tree.twig_segments
    rest = np.array([tip_point(scene, t) for t in range(len(scene.layout.twigs))])
    damping = m.dof_damping.copy()
    F = 0.02
    dirs = []
    try:
        m.dof_damping[m.jnt_stiffness[m.dof_jntid] > 0] *= 40.0  # settles in ~1 s; damping does not change the equilibrium
        for _ in range(900):
            d.xfrc_applied[:] = 0.0
            for t, twig in enumerate(scene.layout.twigs):
                _, _, _, n1, _ = twig_frame(twig)
                b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"twig{t}_{n - 1}")
                d.xfrc_applied[b, :3] = F * n1
                d.xfrc_applied[b, 3:] = np.cross(tip_point(scene, t) - d.xipos[b], F * n1)
            mujoco.mj_step(m, d)
        for t, twig in enumerate(scene.layout.twigs):
            _, _, _, n1, _ = twig_frame(twig)
            dirs.append(float((tip_point(scene, t) - rest[t]) @ n1) / tapered_tip_deflection_m(scene, t, F))
    finally:
        m.dof_damping[:] = damping
        d.xfrc_applied[:] = 0.0
        scene.reset()
    ratio = np.array(dirs)
    assert np.all(np.abs(ratio - 1.0) < 0.10), ratio


def _released_mode_one(scene: Scene, t: int, seconds: float = 2.0):
    """Start twig t from its first mode shape (the compiled model's M and hinge springs), release, and return the
    tip displacement along the initial deflection, sampled every step, and the step."""
    m, d = scene.model, scene.data
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    dofs = tree_dofs(scene, t)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    _, vecs = scipy.linalg.eigh(np.diag(m.jnt_stiffness[m.dof_jntid[dofs]]), M[np.ix_(dofs, dofs)])
    v = vecs[:, 0]
    rest = tip_point(scene, t)
    d.qpos[m.jnt_qposadr[m.dof_jntid[dofs]]] = 2e-3 * v / np.max(np.abs(v))
    mujoco.mj_forward(m, d)
    u = tip_point(scene, t) - rest
    u /= np.linalg.norm(u)
    x = []
    for _ in range(int(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)  # no wind: structural damping only
        x.append(float((tip_point(scene, t) - rest) @ u))
    return np.array(x), m.opt.timestep


def _frequency_hz(x: np.ndarray, dt: float) -> float:
    peaks, _ = scipy.signal.find_peaks(x)
    return (len(peaks) - 1) / ((peaks[-1] - peaks[0]) * dt)


def test_first_frequency_matches_a_finite_element_twig_with_its_masses(scene):
    """Like for like: the finite-element twig carries its shoot as a rigid body, so the simulated shoot is held
    rigid too (its hinges 100x stiffer, springref rescaled so gravity stays balanced, a 0.2 ms step for them)."""
    m = scene.model
    saved = m.jnt_stiffness.copy(), m.dof_damping.copy(), m.qpos_spring.copy(), m.opt.timestep
    shoot = np.array(["shoot" in mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)])
    try:
        m.jnt_stiffness[shoot] *= 100.0
        m.dof_damping[shoot[m.dof_jntid]] *= 100.0
        m.qpos_spring[m.jnt_qposadr[shoot]] /= 100.0
        m.opt.timestep = 2e-4
        ratio = np.array([_frequency_hz(*_released_mode_one(scene, t, 1.2)) / fe_first_frequency_hz(scene, t)
                          for t in range(len(scene.layout.twigs))])
    finally:
        m.jnt_stiffness[:], m.dof_damping[:], m.qpos_spring[:], m.opt.timestep = saved
        scene.reset()
    assert np.all(np.abs(ratio - 1.0) < 0.10), ratio


def test_damping_ratio_by_log_decrement(scene):
    """Each twig released from its first mode decays at the configured damping ratio (no wind, 2 ms steps)."""
    zeta = []
    for t in range(len(scene.layout.twigs)):
        x, _ = _released_mode_one(scene, t)
        peaks, _ = scipy.signal.find_peaks(x)
        N = min(8, len(peaks) - 1)  # delta = ln(x_0 / x_N) / N over the first ~8 periods
        delta = math.log(x[peaks[0]] / x[peaks[N]]) / N
        zeta.append(delta / math.sqrt(4 * math.pi**2 + delta**2))
    scene.reset()
    zeta = np.array(zeta)
    assert np.all(np.abs(zeta / scene.config.tree.damping_ratio - 1.0) < 0.20), zeta
