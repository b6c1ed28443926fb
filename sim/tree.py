"""Procedural arbor tea tree: a `TreeConfig` and the pure-numpy layout it generates.

The layout is plain data in world coordinates (metres): rigid trunk and scaffold limbs, flexible
twigs as chains of capsule segments, mature leaves on the twigs, and at each twig tip a
"one bud, three leaves" shoot. `sim.tree_builder` turns it into MuJoCo bodies. Same seed, same tree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from perception.checks import Checked, Number, Seq, integer, non_negative, pair, positive, spec
from sim.errors import ConfigError
from sim.rotations import axis_rotation, azimuth_unit

MAX_STEM_RADIUS_M = 0.005  # a tender "one bud, three leaves" stem is 1-3 mm thick


@dataclass(frozen=True)
class TreeConfig(Checked):
    """Parameters of one procedurally generated arbor tea tree."""

    PREFIX = "tree"
    seed: int = spec(0, integer(0), "tree seed (layout, lengths, leaves)")
    n_shoots: int = spec(14, integer(1, 400), "harvestable shoots on the tree")
    canopy_height_m: tuple[float, float] = spec((1.3, 2.3), pair(0.2, 10.0, "m"), "canopy bottom and top")
    canopy_radius_m: float = spec(0.75, positive("m", 10.0), "canopy radius")
    trunk_height_m: float = spec(1.0, positive("m", 10.0), "trunk height (below the canopy)")
    trunk_radius_m: float = spec(0.06, positive("m", 1.0), "trunk radius")
    n_scaffolds: int = spec(4, integer(1, 32), "scaffold branches")
    facing_deg: float = spec(0.0, Number(unit="deg"), "azimuth (about +z, from +x) the shoot-bearing side faces")
    sector_deg: float = spec(110.0, Number(1.0, 360.0, unit="deg"), "twig tips lie within facing +- sector/2")
    min_shoot_spacing_m: float = spec(0.12, non_negative("m"), "least distance between two shoots")
    twig_length_m: tuple[float, float] = spec((0.35, 0.55), pair(0.02, 2.0, "m"), "twig length range")
    twig_base_radius_m: float = spec(0.0045, positive("m", 0.05), "twig radius at its base")
    twig_tip_radius_m: float = spec(0.0020, positive("m", 0.05), "twig radius at its tip (a twig tapers)")
    twig_segments: int = spec(3, integer(1, 32), "hinged segments per twig (finer needs a smaller time step)")
    shoot_stem_radius_m: float = spec(0.0015, Number(1e-4, MAX_STEM_RADIUS_M, unit="m"), "shoot stem radius")
    wood_youngs_modulus_pa: float = spec(2.5e9, positive("Pa"), "Young's modulus of green current-season tea wood")
    wood_density_kgm3: float = spec(1000.0, positive("kg/m^3"), "green wood density, sap included")
    shoot_youngs_modulus_pa: float = spec(0.8e9, positive("Pa"), "Young's modulus of the tender shoot stem")
    damping_ratio: float = spec(0.03, Number(1e-4, 1.0), "modal damping ratio of the twigs")
    pick_offset_m: float = spec(0.015, Number(0.01, 0.02, unit="m"), "pick point below leaf3_node along the stem")
    mature_leaves_per_twig: int = spec(5, integer(0, 100), "mature leaves per twig")
    n_static_twigs: int = spec(24, integer(0, 1000),
                               "rigid leafy twigs all round the canopy: density and occluders, no DOFs")
    leaf_areal_density_kgm2: float = spec(0.2, positive("kg/m^2"), "leaf mass per area")
    leaf_thickness_m: float = spec(6e-4, positive("m", 0.01), "leaf thickness")

    def check(self) -> None:
        if self.trunk_height_m >= self.canopy_height_m[0]:
            raise ConfigError("tree.trunk_height_m", self.trunk_height_m,
                              f"must be below the canopy bottom {self.canopy_height_m[0]}")
        if self.twig_tip_radius_m > self.twig_base_radius_m:
            raise ConfigError("tree.twig_tip_radius_m", self.twig_tip_radius_m,
                              f"a twig tapers: the tip cannot be thicker than its base ({self.twig_base_radius_m} m)")


@dataclass(frozen=True)
class RowConfig(Checked):
    """A row of trees: tree k stands k * spacing_m from the first (whose trunk is at the origin) along the azimuth
    direction_deg, each generated from TreeConfig with its own seed (seeds, or tree.seed + k when empty)."""

    PREFIX = "row"
    count: int = spec(1, integer(1, 100), "trees in the row")
    spacing_m: float = spec(3.0, positive("m", 100.0), "trunk to trunk distance")
    direction_deg: float = spec(90.0, Number(unit="deg"),
                                "azimuth the row runs along (90: +y, across the arm's view of the first tree)")
    seeds: tuple[int, ...] = spec((), Seq(integer(0)), "one tree seed per tree, or none for tree.seed + k")
    # the arm's base rides a rail along the row (rows of more than one tree): a carriage on a slide joint
    rail_kp_n_per_m: float = spec(1e6, positive("N/m", 1e8), "position servo of the rail carriage: gain (a stiff "
                                                            "drive: the arm's reaction forces move it < 0.1 mm) ...")
    rail_kv_ns_per_m: float = spec(25000.0, positive("N s/m", 1e7), "... and damping (with the 134 kg of carriage, "
                                                                  "pedestal and arm: about critical)")

    def check(self) -> None:
        if self.seeds and len(self.seeds) != self.count:
            raise ConfigError("row.seeds", self.seeds, f"must hold one seed per tree (row.count = {self.count}) or none")

    def offsets_m(self) -> np.ndarray:
        """(count, 3) trunk positions."""
        return np.outer(np.arange(self.count) * self.spacing_m, self.direction())

    def direction(self) -> np.ndarray:
        """Unit vector along the row (horizontal)."""
        return azimuth_unit(self.direction_deg)

    def tree_seed(self, tree: TreeConfig, k: int) -> int:
        return int(self.seeds[k]) if self.seeds else tree.seed + k


@dataclass(frozen=True)
class RigidBranch:
    """A static capsule of the trunk or scaffold, from p0 to p1."""

    p0: np.ndarray
    p1: np.ndarray
    radius_m: float


@dataclass(frozen=True)
class LeafSpec:
    """A leaf blade placed by its node position and frame (columns: midrib, width, normal)."""

    node: np.ndarray  # (3,) world
    R: np.ndarray  # (3,3) world-from-leaf
    length_m: float
    width_m: float
    curl_m: float
    fold_rad: float
    young: bool


@dataclass(frozen=True)
class ShootSpec:
    """A 'one bud, three leaves' shoot: stem frame and heights along it, its three leaves and bud."""

    id: int
    base: np.ndarray  # (3,) where the stem leaves the twig tip
    R: np.ndarray  # (3,3) world-from-stem; column 2 is the stem axis (base -> bud)
    stem_radius_m: float
    h_pick_m: float
    h_node_m: tuple[float, float, float]  # leaf3, leaf2, leaf1 node heights
    h_bud_base_m: float
    bud_length_m: float
    bud_radius_m: float
    leaves: tuple[LeafSpec, LeafSpec, LeafSpec]  # leaf1 (youngest), leaf2, leaf3


@dataclass(frozen=True)
class TwigSpec:
    """A flexible twig: a chain of capsule segments through `points`, carrying mature leaves and a shoot."""

    points: np.ndarray  # (n+1, 3)
    radii_m: np.ndarray  # (n,) per segment: the capsule (mass, looks, drag)
    node_radii_m: np.ndarray  # (n+1,) the taper at the nodes: the sections the hinges take their stiffness from
    leaves: tuple[tuple[int, LeafSpec], ...]  # (segment index, leaf)
    shoot: ShootSpec


@dataclass(frozen=True)
class TreeLayout:
    """Everything needed to build the tree."""

    config: TreeConfig
    rigid: tuple[RigidBranch, ...]
    twigs: tuple[TwigSpec, ...]
    static_leaves: tuple[LeafSpec, ...] = ()
    extra: dict = field(default_factory=dict)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def frame_from_z(z: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
    """A right-handed rotation whose third column is z (x chosen perpendicular, near hint)."""
    z = _unit(np.asarray(z, dtype=float))
    h = np.array([0.0, 0.0, 1.0]) if hint is None else np.asarray(hint, dtype=float)
    if abs(np.dot(h, z)) > 0.95:
        h = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = _unit(h - np.dot(h, z) * z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _leaf_frame(stem_axis: np.ndarray, azimuth_dir: np.ndarray, angle_from_stem: float, roll: float) -> np.ndarray:
    """Leaf frame: midrib at angle_from_stem off the stem, towards azimuth_dir; upper side towards the stem tip."""
    x = _unit(math.cos(angle_from_stem) * stem_axis + math.sin(angle_from_stem) * azimuth_dir)
    y = _unit(np.cross(stem_axis, azimuth_dir))
    z = np.cross(x, y)
    R = np.stack([x, y, z], axis=1)
    return R @ axis_rotation(np.array([1.0, 0.0, 0.0]), roll)


def _shoot(rng: np.random.Generator, cfg: TreeConfig, sid: int, base: np.ndarray, twig_dir: np.ndarray) -> ShootSpec:
    """One bud and three leaves growing up and out from a twig tip."""
    axis = _unit(0.45 * twig_dir + np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.12, 3))
    R = frame_from_z(axis, hint=rng.normal(size=3))
    h_pick = rng.uniform(0.010, 0.016)
    h3 = h_pick + cfg.pick_offset_m
    h2 = h3 + rng.uniform(0.018, 0.026)
    h1 = h2 + rng.uniform(0.012, 0.018)
    h_bud = h1 + rng.uniform(0.004, 0.007)
    bud_len = rng.uniform(0.018, 0.026)
    phi3 = rng.uniform(0, 2 * math.pi)
    phis = (phi3 + 2 * math.pi * 0.8 + rng.normal(0, 0.2), phi3 + math.pi + rng.normal(0, 0.25), phi3)
    # leaf1 youngest (small, upright, folded) ... leaf3 oldest (large, open); Pu-erh large-leaf proportions.
    lengths = (rng.uniform(0.032, 0.044), rng.uniform(0.050, 0.066), rng.uniform(0.068, 0.088))
    angles = (math.radians(rng.uniform(25, 40)), math.radians(rng.uniform(45, 60)), math.radians(rng.uniform(55, 72)))
    folds = (0.45, 0.30, 0.20)
    leaves = []
    for k, (h, phi) in enumerate(zip((h1, h2, h3), phis)):
        az = R @ np.array([math.cos(phi), math.sin(phi), 0.0])
        Rl = _leaf_frame(axis, az, angles[k], rng.normal(0, 0.25))
        L = lengths[k]
        leaves.append(LeafSpec(node=base + h * axis, R=Rl, length_m=L, width_m=L * rng.uniform(0.36, 0.42),
                               curl_m=L * rng.uniform(0.04, 0.12), fold_rad=folds[k], young=True))
    return ShootSpec(id=sid, base=base, R=R, stem_radius_m=cfg.shoot_stem_radius_m, h_pick_m=h_pick,
                     h_node_m=(h3, h2, h1), h_bud_base_m=h_bud, bud_length_m=bud_len,
                     bud_radius_m=rng.uniform(0.0030, 0.0038), leaves=(leaves[0], leaves[1], leaves[2]))


def _canopy_radius(cfg: TreeConfig, z: float) -> float:
    """Radius of the ellipsoidal canopy shell at height z."""
    lo, hi = cfg.canopy_height_m
    zc, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * 1.25
    return cfg.canopy_radius_m * math.sqrt(max(0.15, 1.0 - ((z - zc) / half) ** 2))


def _mature_leaf(rng: np.random.Generator, node: np.ndarray, seg_dir: np.ndarray, side_sign: float) -> LeafSpec:
    """A mature leaf growing from node off a twig running along seg_dir."""
    side = _unit(np.cross(seg_dir, np.array([0.0, 0.0, 1.0])) * side_sign + rng.normal(0, 0.3, 3))
    side = _unit(side - np.dot(side, seg_dir) * seg_dir)
    Rl = _leaf_frame(seg_dir, side, math.radians(rng.uniform(40, 70)), rng.normal(0, 0.4))
    L = rng.uniform(0.11, 0.16)
    return LeafSpec(node=node, R=Rl, length_m=L, width_m=L * rng.uniform(0.38, 0.44),
                    curl_m=L * rng.uniform(0.05, 0.15), fold_rad=0.12, young=False)


def _static_twigs(rng: np.random.Generator, cfg: TreeConfig, centre: np.ndarray,
                  anchors: np.ndarray) -> tuple[list[RigidBranch], list[LeafSpec]]:
    """Rigid leafy twigs spread over the whole canopy shell (fill and occluders; they do not sway)."""
    lo, hi = cfg.canopy_height_m
    branches, leaves = [], []
    for _ in range(cfg.n_static_twigs):
        z = rng.uniform(lo + 0.1, hi - 0.05)
        az = rng.uniform(-math.pi, math.pi)
        r = _canopy_radius(cfg, z) * rng.uniform(0.75, 1.0)
        tip = np.array([centre[0] + r * math.cos(az), centre[1] + r * math.sin(az), z])
        j = int(np.argmin(np.linalg.norm(anchors - tip, axis=1)))
        base = anchors[j] + 0.6 * (tip - anchors[j])
        branches.append(RigidBranch(base, tip, 0.004))
        d = _unit(tip - base)
        for q in range(4):
            leaves.append(_mature_leaf(rng, base + rng.uniform(0.3, 1.0) * (tip - base), d, 1 if q % 2 else -1))
    return branches, leaves


def generate_layout(cfg: TreeConfig) -> TreeLayout:
    """Generate the tree for cfg.seed; deterministic."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x7EA]))
    lo, hi = cfg.canopy_height_m
    facing = math.radians(cfg.facing_deg)
    half_sector = math.radians(cfg.sector_deg) / 2
    lean = rng.normal(0, 0.03, 2)
    trunk_top = np.array([lean[0], lean[1], cfg.trunk_height_m])
    rigid = [RigidBranch(np.zeros(3), trunk_top, cfg.trunk_radius_m)]
    # Scaffold limbs fan out over the sector and one to the back, rising into the canopy.
    n = cfg.n_scaffolds
    scaffold_az = facing + np.linspace(-half_sector, half_sector, n) * (0.8 if n > 1 else 0.0)
    scaffold_az = scaffold_az + rng.normal(0, 0.1, n)
    ends = []
    for az in scaffold_az:
        r = 0.40 * cfg.canopy_radius_m
        end = trunk_top + np.array([r * math.cos(az), r * math.sin(az), 0.0])
        end[2] = lo + rng.uniform(0.05, 0.35) * (hi - lo)
        rigid.append(RigidBranch(trunk_top, end, 0.55 * cfg.trunk_radius_m))
        ends.append(end)
    scaffold_ends = np.array(ends)

    # Twig tips: stratified over height and azimuth, kept apart by min_shoot_spacing_m.
    tips: list[np.ndarray] = []
    attempts = 0
    while len(tips) < cfg.n_shoots:
        attempts += 1
        if attempts > 20000:
            raise ConfigError("tree.n_shoots", cfg.n_shoots,
                              "too many shoots for the canopy sector at min_shoot_spacing_m")
        k = len(tips)
        z = lo + 0.08 + (hi - lo - 0.16) * ((k + rng.uniform()) / cfg.n_shoots) if cfg.n_shoots > 1 \
            else 0.5 * (lo + hi)
        z = float(np.clip(z + rng.normal(0, 0.05), lo + 0.05, hi - 0.05))
        az = facing + rng.uniform(-half_sector, half_sector)
        r = _canopy_radius(cfg, z) * rng.uniform(0.92, 1.05)
        tip = np.array([r * math.cos(az), r * math.sin(az), z]) + np.r_[trunk_top[:2], 0.0]
        if all(np.linalg.norm(tip - t) >= cfg.min_shoot_spacing_m for t in tips):
            tips.append(tip)
    tips.sort(key=lambda p: (p[2], math.atan2(p[1], p[0])))

    twigs = []
    for sid, tip in enumerate(tips):
        radial = _unit(np.r_[tip[:2] - trunk_top[:2], 0.0])
        elev = math.radians(rng.uniform(15, 40))
        direction = _unit(math.cos(elev) * radial + math.sin(elev) * np.array([0.0, 0.0, 1.0]))
        L = rng.uniform(*cfg.twig_length_m)
        base = tip - L * direction
        # Secondary rigid branch from the nearest scaffold end to the twig base.
        j = int(np.argmin(np.linalg.norm(scaffold_ends - base, axis=1)))
        rigid.append(RigidBranch(scaffold_ends[j], base, max(0.012, 0.25 * cfg.trunk_radius_m)))
        ns = cfg.twig_segments
        s = np.linspace(0.0, 1.0, ns + 1)
        bend = _unit(np.array([0.0, 0.0, 1.0]) - np.dot([0.0, 0.0, 1.0], direction) * direction)
        pts = base[None, :] + L * s[:, None] * direction[None, :] + (0.06 * L * (s**2 - s))[:, None] * bend[None, :]
        pts[-1] = tip
        r_nodes = np.linspace(cfg.twig_base_radius_m, cfg.twig_tip_radius_m, ns + 1)
        radii = 0.5 * (r_nodes[1:] + r_nodes[:-1])
        leaves = []
        for q in range(cfg.mature_leaves_per_twig):
            seg = int(rng.integers(0, ns))
            frac = rng.uniform(0.3, 0.9)
            seg_dir = _unit(pts[seg + 1] - pts[seg])
            node = pts[seg] + frac * (pts[seg + 1] - pts[seg])
            leaves.append((seg, _mature_leaf(rng, node, seg_dir, 1 if q % 2 == 0 else -1)))
        shoot = _shoot(rng, cfg, sid, tip, direction)
        twigs.append(TwigSpec(points=pts, radii_m=radii, node_radii_m=r_nodes, leaves=tuple(leaves), shoot=shoot))
    fill_rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0xF111]))  # shoots unaffected by the fill
    branches, static_leaves = _static_twigs(fill_rng, cfg, trunk_top, scaffold_ends)
    return TreeLayout(config=cfg, rigid=tuple(rigid + branches), twigs=tuple(twigs), static_leaves=tuple(static_leaves))


def place_layout(layout: TreeLayout, offset_m: np.ndarray, first_shoot_id: int) -> TreeLayout:
    """The same tree moved by offset_m, its shoots numbered from first_shoot_id (for a row of trees)."""
    o = np.asarray(offset_m, float)

    def leaf(lf: LeafSpec) -> LeafSpec:
        return replace(lf, node=lf.node + o)

    def shoot_leaves(s: ShootSpec) -> tuple[LeafSpec, LeafSpec, LeafSpec]:
        a, b, c = s.leaves
        return leaf(a), leaf(b), leaf(c)

    twigs = tuple(replace(tw, points=tw.points + o, leaves=tuple((seg, leaf(lf)) for seg, lf in tw.leaves),
                          shoot=replace(tw.shoot, id=tw.shoot.id + first_shoot_id, base=tw.shoot.base + o,
                                        leaves=shoot_leaves(tw.shoot)))
                  for tw in layout.twigs)
    return replace(layout, rigid=tuple(replace(b, p0=b.p0 + o, p1=b.p1 + o) for b in layout.rigid), twigs=twigs,
                   static_leaves=tuple(leaf(lf) for lf in layout.static_leaves))
