"""Turn a `TreeLayout` into MuJoCo bodies: static scaffold, hinged twig chains, shoots with keypoint sites.

Hinge stiffness comes from beam theory, k = E*I/L for the length L of beam a hinge stands for
(both bending axes), with I from the section at the middle of that span (`beam.chain_hinge_stiffness_nm_per_rad`):
interior hinges stand for half a segment either side, the clamped root hinge of a twig for the first
half segment (k = 2*E*I/l, I a quarter segment out). Damping is stiffness-proportional per twig, so that
the twig's first mode has the configured damping ratio, and the gravity-balancing spring reference needs
the compiled masses, so `finalize_tree` runs after a first compile and edits the spec: the generated shape
is then the loaded equilibrium (see docs/simulator.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
import scipy.linalg

from sim import beam
from sim.keypoints import KEYPOINT_NAMES
from sim.leaf_mesh import make_leaf
from sim.tree import LeafSpec, ShootSpec, TreeConfig, TreeLayout, frame_from_z

TREE_CONTYPE = 1  # tree geoms collide with the arm only (see sim.arm)
TREE_CONAFFINITY = 0
HINGE_ARMATURE = 1e-7  # tiny reflected inertia: keeps the lightest hinges stable at dt = 2 ms


@dataclass
class DragElement:
    """One geom that feels the wind: its body, centre and axis in the body frame, and its size."""

    body: str
    geom: str
    center_b: np.ndarray  # (3,)
    axis_b: np.ndarray  # (3,) leaf normal, or cylinder axis
    kind: str  # "plate" (leaf), "cylinder" (stem/twig), "sphere" (bud)
    area_m2: float  # plate area, or cylinder diameter*length, or sphere frontal area


@dataclass
class ShootHandles:
    """Names of one shoot's sites, geoms and bodies in the compiled model."""

    id: int
    sites: tuple[str, ...]  # 8 keypoint sites in KEYPOINT_NAMES order
    geoms: list[str] = field(default_factory=list)
    bodies: list[str] = field(default_factory=list)


@dataclass
class TreeHandles:
    """What the scene needs to know about the built tree."""

    shoots: list[ShootHandles]
    drag: list[DragElement]
    joints: list[tuple[str, float]]  # (hinge name, stiffness) for damping/springref
    tree_geoms: list[str]


def _quat(R: np.ndarray) -> list[float]:
    """Rotation matrix to MuJoCo quaternion (w, x, y, z)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q.tolist()


class _Builder:
    """Stateful helper that adds the tree and records handles."""

    def __init__(self, spec: mujoco.MjSpec, layout: TreeLayout | None, materials: dict[str, list[str]],
                 prefix: str = "") -> None:
        self.spec, self._layout, self.mat, self.prefix = spec, layout, materials, prefix
        self.handles = TreeHandles(shoots=[], drag=[], joints=[], tree_geoms=[])

    @property
    def layout(self) -> TreeLayout:
        """The tree being built (`add_cantilever`'s bare chains are built without one)."""
        if self._layout is None:
            raise ValueError("this builder has no tree layout: it builds bare chains only (add_cantilever)")
        return self._layout

    @property
    def cfg(self) -> TreeConfig:
        return self.layout.config

    def geom(self, body, name: str, **kw):
        g = body.add_geom(name=name, contype=TREE_CONTYPE, conaffinity=TREE_CONAFFINITY, group=0, **kw)
        self.handles.tree_geoms.append(name)
        return g

    def hinges(self, body, name: str, k: float) -> None:
        for axis, tag in (([1, 0, 0], "x"), ([0, 1, 0], "y")):
            body.add_joint(name=f"{name}_{tag}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis, stiffness=[k, 0.0, 0.0],
                           damping=0.0, armature=HINGE_ARMATURE)
            self.handles.joints.append((f"{name}_{tag}", k))

    def leaf(self, body, name: str, leaf: LeafSpec, p_body: np.ndarray, R_body: np.ndarray, material: str,
             sink: list[str] | None = None, drag: bool = True) -> np.ndarray:
        """Add a leaf mesh geom; returns its tip in the body frame."""
        mesh = make_leaf(leaf.length_m, leaf.width_m, self.cfg.leaf_thickness_m, leaf.curl_m, leaf.fold_rad)
        self.spec.add_mesh(name=f"mesh_{name}", uservert=mesh.vertices.astype(np.float32).ravel().tolist(),
                           userface=mesh.faces.ravel().tolist(),
                           usertexcoord=mesh.uv.astype(np.float32).ravel().tolist())
        R_bl = R_body.T @ leaf.R  # body-from-leaf
        pos = R_body.T @ (leaf.node - p_body)
        self.geom(body, name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"mesh_{name}", pos=pos.tolist(),
                  quat=_quat(R_bl), material=material, mass=mesh.area_m2 * self.cfg.leaf_areal_density_kgm2)
        if sink is not None:
            sink.append(name)
        centroid = mesh.vertices.mean(axis=0)
        if drag:
            self.handles.drag.append(DragElement(body.name, name, pos + R_bl @ centroid, R_bl @ mesh.normal, "plate",
                                                 mesh.area_m2))
        return pos + R_bl @ mesh.tip

    def capsule(self, body, name: str, length: float, radius: float, material: str, density: float,
                sink: list[str] | None = None) -> None:
        """Add a capsule along the body's +z from 0 to length, and its drag element."""
        self.geom(body, name, type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0, 0, length], size=[radius, 0, 0],
                  material=material, density=density)
        if sink is not None:
            sink.append(name)
        self.handles.drag.append(DragElement(body.name, name, np.array([0, 0, 0.5 * length]), np.array([0.0, 0, 1]),
                                             "cylinder", 2 * radius * length))

    def build(self) -> TreeHandles:
        wb = self.spec.worldbody
        p = self.prefix
        static = wb.add_body(name=f"{p}tree")
        for i, br in enumerate(self.layout.rigid):
            self.geom(static, f"{p}scaffold{i}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                      fromto=np.r_[br.p0, br.p1].tolist(), size=[br.radius_m, 0, 0], material="mat_bark")
        for q, leaf in enumerate(self.layout.static_leaves):
            self.leaf(static, f"{p}fill_leaf{q}", leaf, np.zeros(3), np.eye(3), self.mat["mature"][q % len(self.mat["mature"])],
                      drag=False)
        for t, twig in enumerate(self.layout.twigs):
            self.twig(t, twig)
        return self.handles

    def chain(self, name: str, points: np.ndarray, radii: np.ndarray, node_radii: np.ndarray,
              youngs_modulus_pa: float, density_kgm3: float, material: str):
        """Hinged capsule chain through points, clamped to the world; returns its bodies with their world poses.
        Capsule i has radius radii[i]; the hinges take their stiffness from the taper node_radii (n+1,)."""
        parent, p_parent, R_parent = self.spec.worldbody, np.zeros(3), np.eye(3)
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
        k = beam.chain_hinge_stiffness_nm_per_rad(youngs_modulus_pa, node_radii[:-1], node_radii[1:], lengths)
        bodies = []
        for i in range(len(points) - 1):
            d = points[i + 1] - points[i]
            L = float(lengths[i])
            R = frame_from_z(d)
            body = parent.add_body(name=f"{name}_{i}", pos=(R_parent.T @ (points[i] - p_parent)).tolist(),
                                   quat=_quat(R_parent.T @ R))
            r = float(radii[i])
            self.hinges(body, f"{name}_{i}", float(k[i]))
            self.capsule(body, f"{name}_{i}_wood", L, r, material, density_kgm3)
            bodies.append((body, points[i], R))
            parent, p_parent, R_parent = body, points[i], R
        return bodies

    def twig(self, t: int, twig) -> None:
        cfg = self.cfg
        bodies = self.chain(f"{self.prefix}twig{t}", twig.points, twig.radii_m, twig.node_radii_m, cfg.wood_youngs_modulus_pa,
                            cfg.wood_density_kgm3, "mat_twig")
        for q, (seg, leaf) in enumerate(twig.leaves):
            body, p, R = bodies[seg]
            self.leaf(body, f"{self.prefix}twig{t}_leaf{q}", leaf, p, R, self.mat["mature"][(t + q) % len(self.mat["mature"])])
        body, p, R = bodies[-1]
        self.shoot(body, p, R, twig.shoot)

    def shoot(self, parent, p_parent: np.ndarray, R_parent: np.ndarray, s: ShootSpec) -> None:
        cfg = self.cfg
        h3, h2, h1 = s.h_node_m
        axis = s.R[:, 2]
        hs = ShootHandles(id=s.id, sites=tuple(f"shoot{s.id}_{n}" for n in KEYPOINT_NAMES))
        young = self.mat["young"]
        mat_leaf = [young[(s.id + k) % len(young)] for k in range(3)]
        # Lower stem: base -> leaf2 node, carrying leaf3 and the pick point.
        a = parent.add_body(name=f"shoot{s.id}_a", pos=(R_parent.T @ (s.base - p_parent)).tolist(),
                            quat=_quat(R_parent.T @ s.R))
        r_b = 0.8 * s.stem_radius_m
        L_b = s.h_bud_base_m + 0.3 * s.bud_length_m - h2
        # The stem as a two-segment chain (radius r, then 0.8 r), clamped at the twig tip: the same lumping rule.
        radii = np.array([s.stem_radius_m, r_b])
        k_a, k_b = beam.chain_hinge_stiffness_nm_per_rad(cfg.shoot_youngs_modulus_pa, radii, radii,
                                                         np.array([h2, max(L_b, 0.01)]))
        self.hinges(a, f"shoot{s.id}_a", float(k_a))
        self.capsule(a, f"shoot{s.id}_stem_a", h2, s.stem_radius_m, "mat_twig", 1000.0, hs.geoms)
        tip3 = self.leaf(a, f"shoot{s.id}_leaf3", s.leaves[2], s.base, s.R, mat_leaf[2], hs.geoms)
        # Upper stem: leaf2 node -> bud, carrying leaf2, leaf1 and the bud.
        b = a.add_body(name=f"shoot{s.id}_b", pos=[0, 0, h2])
        self.hinges(b, f"shoot{s.id}_b", float(k_b))
        self.capsule(b, f"shoot{s.id}_stem_b", L_b, r_b, "mat_twig", 1000.0, hs.geoms)
        base_b = s.base + h2 * axis
        tip2 = self.leaf(b, f"shoot{s.id}_leaf2", s.leaves[1], base_b, s.R, mat_leaf[1], hs.geoms)
        tip1 = self.leaf(b, f"shoot{s.id}_leaf1", s.leaves[0], base_b, s.R, mat_leaf[0], hs.geoms)
        z_bud = s.h_bud_base_m - h2 + 0.5 * s.bud_length_m
        self.geom(b, f"shoot{s.id}_bud", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, pos=[0, 0, z_bud],
                  size=[s.bud_radius_m, s.bud_radius_m, 0.5 * s.bud_length_m],
                  material=self.mat["bud"][s.id % len(self.mat["bud"])], density=900.0)
        hs.geoms.append(f"shoot{s.id}_bud")
        self.handles.drag.append(DragElement(b.name, f"shoot{s.id}_bud", np.array([0, 0, z_bud]), np.array([0.0, 0, 1]),
                                             "cylinder",
                                             2 * s.bud_radius_m * s.bud_length_m))
        hs.bodies += [a.name, b.name]
        # Keypoint sites, in KEYPOINT_NAMES order; hidden (group 4) so they never render.
        where = {
            "bud_tip": (b, [0, 0, s.h_bud_base_m - h2 + s.bud_length_m]),
            "leaf1_tip": (b, tip1.tolist()),
            "leaf1_node": (b, [0, 0, h1 - h2]),
            "leaf2_tip": (b, tip2.tolist()),
            "leaf2_node": (b, [0, 0, 0]),
            "leaf3_tip": (a, tip3.tolist()),
            "leaf3_node": (a, [0, 0, h3]),
            "pick_point": (a, [0, 0, s.h_pick_m]),
        }
        for name, site in zip(KEYPOINT_NAMES, hs.sites):
            body, pos = where[name]
            body.add_site(name=site, pos=list(pos), size=[0.001, 0, 0], group=4)
        self.handles.shoots.append(hs)


def add_tree(spec: mujoco.MjSpec, layout: TreeLayout, materials: dict[str, list[str]], prefix: str = "") -> TreeHandles:
    """Add the whole tree under spec.worldbody; its names start with prefix (shoot names carry their ids)."""
    return _Builder(spec, layout, materials, prefix).build()


def add_cantilever(spec: mujoco.MjSpec, youngs_modulus_pa: float, radius_m: float, length_m: float,
                   density_kgm3: float, n_segments: int, tip_mass_kg: float = 0.0,
                   direction: tuple[float, float, float] = (1.0, 0.0, 0.0)) -> TreeHandles:
    """A uniform branch clamped at the origin, built exactly as the tree's twigs are (for beam tests)."""
    spec.add_material(name="mat_twig")
    b = _Builder(spec, None, {})
    pts = np.outer(np.linspace(0.0, length_m, n_segments + 1), np.asarray(direction, float))
    bodies = b.chain("branch", pts, np.full(n_segments, radius_m), np.full(n_segments + 1, radius_m),
                     youngs_modulus_pa, density_kgm3, "mat_twig")
    last, p, R = bodies[-1]
    if tip_mass_kg > 0:
        last.add_site(name="branch_tip", pos=[0, 0, length_m / n_segments])
        tip = last.add_body(name="branch_tip_mass", pos=[0, 0, length_m / n_segments])
        tip.add_geom(name="branch_tip_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.002, 0, 0],
                     mass=tip_mass_kg, contype=0, conaffinity=0)
    else:
        last.add_site(name="branch_tip", pos=[0, 0, length_m / n_segments])
    return b.handles


@dataclass(frozen=True)
class ChainModes:
    """The small-amplitude modes of one hinged chain (a twig with its shoot) about its built pose."""

    root: str  # body name of the chain's root (clamped to the world)
    omega_rad_s: np.ndarray  # (n,) ascending natural frequencies
    damping_ratio: np.ndarray  # (n,) modal damping ratios (stiffness-proportional: zeta * omega / omega1)

    def max_timestep_s(self) -> tuple[float, int]:
        """The largest step MuJoCo's semi-implicit integrator keeps every mode bounded at, and the mode that sets
        it: h*w < 2*(zeta + sqrt(zeta^2 + 1)) (beam.symplectic_stable)."""
        z, w = self.damping_ratio, self.omega_rad_s
        with np.errstate(divide="ignore"):
            h = 2.0 * (z + np.sqrt(z**2 + 1.0)) / w
        i = int(np.argmin(h))
        return float(h[i]), i


def chain_modes(m: mujoco.MjModel, d: mujoco.MjData,
                stiffness: dict[str, float]) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per chain root body id: (dof ids, stiffness per dof, eigenvalues w^2 of K v = w^2 M v) at the current pose,
    M the joint-space mass matrix (armature included) and K the hinge springs."""
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    k_dof = np.zeros(m.nv)
    for name, k in stiffness.items():
        k_dof[m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = k
    roots = m.body_rootid[m.dof_bodyid]
    out = {}
    for root in np.unique(roots[k_dof > 0]):
        dofs = np.nonzero((roots == root) & (k_dof > 0))[0]
        lam = scipy.linalg.eigh(np.diag(k_dof[dofs]), M[np.ix_(dofs, dofs)], eigvals_only=True)
        out[int(root)] = (dofs, k_dof[dofs], lam)
    return out


def finalize_tree(spec: mujoco.MjSpec, handles: TreeHandles, damping_ratio: float) -> list[ChainModes]:
    """Set hinge damping (stiffness-proportional per chain, its first mode at damping_ratio) and springref to
    balance gravity at the built pose; returns each chain's modes (for the time-step check)."""
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    stiffness = dict(handles.joints)
    modes = []
    for root, (dofs, k, lam) in chain_modes(m, d, stiffness).items():
        omega = np.sqrt(np.maximum(lam, 0.0))
        omega1 = float(omega[0]) if omega[0] > 0 else math.inf  # springs too weak to matter: no damping
        c = beam.stiffness_proportional_damping(k, omega1, damping_ratio)
        for dof, c_dof in zip(dofs, c):
            jid = int(m.dof_jntid[dof])
            joint = spec.joint(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, jid))
            joint.damping = [float(c_dof), 0.0, 0.0]
        modes.append(ChainModes(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, root), omega,
                                damping_ratio * omega / omega1))
    for name, k_joint in handles.joints:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        # qfrc_bias at rest is the gravity torque; a spring k*(q0 - q_ref) must cancel it at q = 0.
        spec.joint(name).springref = float(d.qfrc_bias[m.jnt_dofadr[jid]]) / k_joint
    return modes
