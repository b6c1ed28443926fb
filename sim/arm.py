"""A 6-DOF arm with UR5e kinematics (published DH parameters) on a pedestal, with cutter and wrist D435i.

Each DH frame is one body: the child of frame k-1 sits at (a_{k-1}, 0, d_{k-1}) rotated by
Rx(alpha_{k-1}), with its hinge about local z (standard DH, T = Rz(theta) Tz(d) Tx(a) Rx(alpha)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from perception.checks import Checked, Maybe, Number, Seq, Text, positive, spec
from perception.errors import ConfigError

# Universal Robots UR5e DH parameters (m, rad), from UR's published table.
UR5E_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
UR5E_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
UR5E_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
UR5E_MASS_KG = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)  # links 1..6
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
JOINT_LIMIT_RAD = (2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi)
MAX_TORQUE_NM = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)

ARM_CONTYPE = 0  # arm geoms touch tree and ground (contype 1) but not each other
ARM_CONAFFINITY = 1

CUTTER_SITE = "cutter"
CAMERA_SITE = "wrist_cam"
CAMERA_NAME = "wrist_d435i"
CUT_BEAM_PREFIX = "cut_beam"  # the cut sensor's beam sites (and their rangefinders): cut_beam0, cut_beam1, ...
# The built-in cutter's beams: across the mouth (tool x) every 3 mm, the 3 mm stem's diameter, so that a stem
# anywhere within 13.5 mm of the blade axis crosses at least one; each looks along tool +z from 3 cm inside the
# mouth. The inner ones trigger the cut, the outer ones steer the cutter towards a stem beside it (harvest.controller).
CUT_BEAM_X_M = (-0.012, -0.009, -0.006, -0.003, 0.0, 0.003, 0.006, 0.009, 0.012)
CUT_BEAM_DEPTH_M = 0.03


@dataclass(frozen=True)
class ArmConfig(Checked):
    """Placement, servo gains and tool geometry of the arm."""

    PREFIX = "arm"
    base_pos_m: tuple[float, float, float] = spec((1.55, 0.0, 1.60), Seq(Number(unit="m"), 3),
                                                  "top of the pedestal, world frame")
    base_yaw_deg: float = spec(180.0, Number(unit="deg"),
                               "base x axis azimuth (180: at the tree; UR a2, a3 < 0: pan 0 reaches away from it)")
    kp_nm_per_rad: tuple[float, float] = spec((2000.0, 500.0), Seq(positive("N m/rad"), 2),
                                              "position gains (shoulder/elbow, wrist)")
    kv_nms_per_rad: tuple[float, float] = spec((400.0, 60.0), Seq(positive("N m s/rad"), 2),
                                               "velocity gains (shoulder/elbow, wrist)")
    cutter_length_m: float = spec(0.14, positive("m", 1.0), "flange to the cutter blades along tool +z")
    camera_offset_m: tuple[float, float, float] = spec((0.0, -0.065, 0.045), Seq(Number(-0.5, 0.5, unit="m"), 3),
                                                       "wrist camera position in the flange frame")
    survey_q_rad: tuple[float, ...] = spec((0.602, -4.453, 2.664, 1.789, -0.969, -3.142),
                                           Seq(Number(-2 * math.pi, 2 * math.pi, unit="rad"), min_length=1),
                                           "joint angles of the survey pose (canopy in view), one per arm joint")
    mjcf_path: str | None = spec(None, Maybe(Text()),
                                 "an arm of your own as an MJCF file (attached on the pedestal); none = the built-in "
                                 "UR5e")
    cutter_site: str = spec(CUTTER_SITE, Text(), "MJCF arm: site between the blade tips (approach along its +z, "
                                                 "the stem along its y)")
    camera_site: str = spec(CAMERA_SITE, Text(), "MJCF arm: site at the wrist camera, oriented like a MuJoCo camera "
                                                 "(looking along -z, image up +y)")
    cut_beam_x_m: tuple[float, ...] = spec(CUT_BEAM_X_M, Seq(Number(-0.05, 0.05, unit="m")),
                                           "built-in cutter: the cut sensor's beams, at these offsets across the blade "
                                           "mouth (tool x), each looking along tool +z towards the blade tips; () = no "
                                           "cut sensor")
    cut_beam_depth_m: float = spec(CUT_BEAM_DEPTH_M, positive("m", 0.1),
                                   "built-in cutter: the beams start this far behind the blade tips, inside the mouth")
    cut_beam_prefix: str = spec(CUT_BEAM_PREFIX, Text(), "MJCF arm: its sites whose names start with this are the cut "
                                                         "sensor's beams (a rangefinder along each site's +z, "
                                                         "towards the blade tips); an arm without them has no sensor")
    ready_q_rad: tuple[float, ...] | None = spec(None, Maybe(Seq(Number(-2 * math.pi, 2 * math.pi, unit="rad"),
                                                                 min_length=1)),
                                                 "IK seed posture, one angle per joint (none: the UR5e's, or the "
                                                 "survey pose for an MJCF arm)")

    def check(self) -> None:
        if self.base_pos_m[2] <= 0:
            raise ConfigError("arm.base_pos_m[2]", self.base_pos_m[2], "must be > 0 (the pedestal top is above ground)")
        if self.mjcf_path is None and len(self.survey_q_rad) != len(JOINT_NAMES):
            raise ConfigError("arm.survey_q_rad", self.survey_q_rad,
                              f"must hold {len(JOINT_NAMES)} joint angles for the built-in UR5e")
        if self.mjcf_path is not None and not Path(self.mjcf_path).is_file():
            raise ConfigError("arm.mjcf_path", self.mjcf_path, "no such MJCF file")


UR5E_READY_Q = (math.pi, -1.2, 1.9, -0.7, 1.3, 0.0)  # elbow up, wrist in front of the shoulder, facing the tree
MJCF_PREFIX = "arm/"  # an attached MJCF arm's names in the scene: its joint j1 is arm/j1, its site tip arm/tip


def arm_site_names(cfg: ArmConfig) -> tuple[str, str]:
    """(cutter site, camera site) as named in the scene: an MJCF arm's carry MJCF_PREFIX."""
    prefix = MJCF_PREFIX if cfg.mjcf_path is not None else ""
    return prefix + cfg.cutter_site, prefix + cfg.camera_site


@dataclass(frozen=True)
class ArmDescription:
    """The arm as data: its joints (in control order), limits, sites, camera, moving geoms and body chain."""

    joint_names: tuple[str, ...]
    joint_range_rad: tuple[tuple[float, float], ...]
    cutter_site: str
    camera_site: str
    camera_name: str
    moving_geoms: tuple[str, ...]  # the arm's geoms that move with its joints (IK collision avoidance, contacts)
    chain_bodies: tuple[str, ...]  # base to tool, for drawing
    ready_q_rad: tuple[float, ...]
    survey_q_rad: tuple[float, ...]
    # The cut sensor (docs/harvest.md "Sensed cut"): the beam sites in sensor order (each carries a rangefinder
    # along its +z) and, per beam, the distance along it from its origin to the blade tips (the cutter site's
    # plane); () when the arm has none.
    beam_sites: tuple[str, ...] = ()
    beam_tip_range_m: tuple[float, ...] = ()
    beam_across_m: tuple[float, ...] = ()  # each beam's offset from the blade axis across the mouth (cutter site x)

    @property
    def dof(self) -> int:
        return len(self.joint_names)


def describe_arm(cfg: ArmConfig, arm_model: mujoco.MjModel | None = None) -> ArmDescription:
    """The ArmDescription of `cfg`, read from its compiled arm-alone model (every arm, built-in or MJCF, alike)."""
    m = arm_model if arm_model is not None else build_arm_model(cfg)
    obj = mujoco.mjtObj
    joints = tuple(mujoco.mj_id2name(m, obj.mjOBJ_JOINT, j) for j in range(m.njnt)
                   if int(m.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)))
    cutter, camera = arm_site_names(cfg)
    for site, field in ((cutter, "arm.cutter_site"), (camera, "arm.camera_site")):
        if mujoco.mj_name2id(m, obj.mjOBJ_SITE, site) < 0:
            raise ConfigError(field, site, "no such site on the arm")
    jids = [mujoco.mj_name2id(m, obj.mjOBJ_JOINT, j) for j in joints]
    rng = tuple((float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])) if m.jnt_limited[j] else (-math.inf, math.inf)
                for j in jids)
    first = min(int(m.jnt_bodyid[j]) for j in jids)
    moving = {b for b in range(m.nbody) if _descends(m, b, first)}
    geoms = tuple(mujoco.mj_id2name(m, obj.mjOBJ_GEOM, g) for g in range(m.ngeom)
                  if m.geom_bodyid[g] in moving and mujoco.mj_id2name(m, obj.mjOBJ_GEOM, g))
    tool = int(m.site_bodyid[mujoco.mj_name2id(m, obj.mjOBJ_SITE, cutter)])
    chain, b = [], tool
    while b > 0:
        chain.append(mujoco.mj_id2name(m, obj.mjOBJ_BODY, b))
        b = int(m.body_parentid[b])
    survey = tuple(float(x) for x in cfg.survey_q_rad)
    if len(survey) != len(joints):
        raise ConfigError("arm.survey_q_rad", cfg.survey_q_rad, f"must hold one angle per arm joint ({len(joints)})")
    ready = cfg.ready_q_rad if cfg.ready_q_rad is not None else (UR5E_READY_Q if cfg.mjcf_path is None else survey)
    if len(ready) != len(joints):
        raise ConfigError("arm.ready_q_rad", cfg.ready_q_rad, f"must hold one angle per arm joint ({len(joints)})")
    beams, tip_range, across = _describe_beams(m, cfg, cutter)
    return ArmDescription(joints, rng, cutter, camera, CAMERA_NAME, geoms,
                          tuple(n for n in reversed(chain) if n), tuple(float(x) for x in ready), survey,
                          beams, tip_range, across)


def beam_site_names(spec_or_model, cfg: ArmConfig) -> list[str]:
    """The cut sensor's beam sites of the arm of `cfg` in a spec or model (scene names, in site order)."""
    prefix = (MJCF_PREFIX if cfg.mjcf_path is not None else "") + cfg.cut_beam_prefix
    if isinstance(spec_or_model, mujoco.MjModel):
        names = [mujoco.mj_id2name(spec_or_model, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(spec_or_model.nsite)]
    else:
        names = [s.name for s in spec_or_model.sites]
    return [n for n in names if n and n.startswith(prefix)]


def _describe_beams(m: mujoco.MjModel, cfg: ArmConfig, cutter: str
                    ) -> tuple[tuple[str, ...], tuple[float, ...], tuple[float, ...]]:
    """(beam sites, distance along each from its origin to the blade tips' plane, its offset from the blade axis
    across the mouth), at the arm's survey pose; a beam that does not look towards the tips, passes more than 2 cm
    beside them or meets the arm's own geoms is a ConfigError."""
    names = beam_site_names(m, cfg)
    if not names:
        return (), (), ()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    c = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, cutter)
    tip, across_axis = d.site_xpos[c], d.site_xmat[c].reshape(3, 3)[:, 0]
    ranges, across = [], []
    for n in names:
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)
        ray = d.site_xmat[i].reshape(3, 3)[:, 2]
        off = tip - d.site_xpos[i]
        along = float(off @ ray)
        if along <= 0 or np.linalg.norm(off - along * ray) > 0.02:
            raise ConfigError("arm.cut_beam_prefix", n, "must be a site whose +z looks towards the blade tips (the "
                              f"cutter site) and passes within 2 cm of them ({along * 1000:.1f} mm along, "
                              f"{np.linalg.norm(off - along * ray) * 1000:.1f} mm beside)")
        # The ray leaves out its own body's geoms only: another arm geom across it would break it for good.
        hit = np.array([-1], dtype=np.int32)
        dist = mujoco.mj_ray(m, d, d.site_xpos[i], ray, None, 0, int(m.site_bodyid[i]), hit)
        if 0 <= dist <= along + 0.02:
            raise ConfigError("arm.cut_beam_prefix", n, "must be on the body that carries the blades: its ray meets the "
                              f"arm's own geom {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(hit[0]))!r} "
                              f"{dist * 1000:.1f} mm out")
        ranges.append(along)
        across.append(float((d.site_xpos[i] - tip) @ across_axis))
    return tuple(names), tuple(ranges), tuple(across)


def add_beam_sensors(spec: mujoco.MjSpec, cfg: ArmConfig) -> None:
    """A rangefinder (distance only) on every beam site of the arm: -1 when its ray meets nothing. MuJoCo leaves
    out the geoms of the site's own body (the blades and the cutter on the flange) and invisible geoms."""
    for name in beam_site_names(spec, cfg):
        spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_RANGEFINDER, objtype=mujoco.mjtObj.mjOBJ_SITE,
                        objname=name, intprm=[1 << int(mujoco.mjtRayDataField.mjRAYDATA_DIST), 0, 0])


def _descends(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(m.body_parentid[body])
    return False


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]])


def dh_forward(q: np.ndarray) -> np.ndarray:
    """Base-to-flange transform from the DH table (for tests and docs)."""
    T = np.eye(4)
    for k in range(6):
        T = T @ dh_transform(q[k], UR5E_D[k], UR5E_A[k], UR5E_ALPHA[k])
    return T


def _quat_rx(alpha: float) -> list[float]:
    return [math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0]


def add_pedestal(spec: mujoco.MjSpec, cfg: ArmConfig, parent: mujoco.MjsBody | None = None) -> float:
    """The pedestal whose top is cfg.base_pos_m (in `parent`'s frame: the world, or a row's rail carriage at
    the origin); returns the base yaw in rad."""
    bx, by, bz = cfg.base_pos_m
    ped = (spec.worldbody if parent is None else parent).add_body(name="pedestal", pos=[bx, by, 0.0])
    ped.add_geom(name="pedestal_col", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.12, 0.12, bz / 2], pos=[0, 0, bz / 2],
                 rgba=[0.35, 0.35, 0.38, 1], contype=0, conaffinity=0)
    return math.radians(cfg.base_yaw_deg)


def add_arm(spec: mujoco.MjSpec, cfg: ArmConfig, fovy_deg: float, parent: mujoco.MjsBody | None = None) -> None:
    """Add pedestal, arm, cutter, wrist camera and position actuators to spec (the UR5e, or cfg.mjcf_path), on
    `parent` (default the world body; a row's rail carriage, whose frame is the world's at rail position 0)."""
    if cfg.mjcf_path is not None:
        attach_mjcf_arm(spec, cfg, fovy_deg, parent)
        return
    wb = spec.worldbody if parent is None else parent
    bx, by, bz = cfg.base_pos_m
    yaw = add_pedestal(spec, cfg, parent)
    base = wb.add_body(name="arm_base", pos=[bx, by, bz], quat=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    base.add_geom(name="arm_base_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.075, 0.04], pos=[0, 0, 0.04],
                  rgba=[0.6, 0.62, 0.65, 1], contype=0, conaffinity=0, mass=4.0)
    parent = base
    link_rgba = [[0.55, 0.7, 0.85, 1], [0.85, 0.87, 0.9, 1]]
    for k in range(6):
        pos: list[float]
        if k == 0:
            pos, quat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
        else:
            pos, quat = [UR5E_A[k - 1], 0, UR5E_D[k - 1]], _quat_rx(UR5E_ALPHA[k - 1])
        body = parent.add_body(name=f"link{k + 1}", pos=pos, quat=quat, gravcomp=1.0)
        body.add_joint(name=JOINT_NAMES[k], type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                       range=[-JOINT_LIMIT_RAD[k], JOINT_LIMIT_RAD[k]], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       armature=0.1, damping=2.0, actfrcrange=[-MAX_TORQUE_NM[k], MAX_TORQUE_NM[k]],
                       actgravcomp=True)
        r = 0.06 if k < 3 else 0.045
        m_k = UR5E_MASS_KG[k]
        # Joint housing about the hinge axis, and the link tube to the next frame's origin.
        body.add_geom(name=f"link{k + 1}_housing", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, r * 1.1],
                      rgba=link_rgba[0], contype=ARM_CONTYPE, conaffinity=ARM_CONAFFINITY, mass=0.4 * m_k)
        nxt = np.array([UR5E_A[k], 0.0, UR5E_D[k]])
        # The offset is applied after this frame's Rz(theta), i.e. in this body's frame it is Tz(d) Tx(a).
        if np.linalg.norm(nxt) > 1e-6:
            body.add_geom(name=f"link{k + 1}_tube", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                          fromto=[0, 0, 0, nxt[0], 0, nxt[2]], size=[0.8 * r, 0, 0], rgba=link_rgba[1],
                          contype=ARM_CONTYPE, conaffinity=ARM_CONAFFINITY, mass=0.6 * m_k)
        parent = body
    flange = parent.add_body(name="flange", pos=[UR5E_A[5], 0, UR5E_D[5]], quat=_quat_rx(UR5E_ALPHA[5]), gravcomp=1.0)
    # Cutter: two blades along tool +z, the cut happens at the `cutter` site between their tips.
    L = cfg.cutter_length_m
    flange.add_geom(name="cutter_body", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.025, 0.02], pos=[0, 0, 0.02],
                    rgba=[0.2, 0.2, 0.22, 1], contype=ARM_CONTYPE, conaffinity=ARM_CONAFFINITY, mass=0.25)
    for side in (-1, 1):
        flange.add_geom(name=f"cutter_blade{'lr'[side > 0]}", type=mujoco.mjtGeom.mjGEOM_BOX,
                        size=[0.004, 0.0015, (L - 0.04) / 2], pos=[side * 0.006, 0, 0.04 + (L - 0.04) / 2],
                        rgba=[0.75, 0.75, 0.78, 1], contype=ARM_CONTYPE, conaffinity=ARM_CONAFFINITY, mass=0.03)
    flange.add_site(name=CUTTER_SITE, pos=[0, 0, L], size=[0.003, 0, 0], group=4)
    # The cut sensor: beams from inside the mouth along tool +z (the approach) through the blade tips' plane.
    for k, x in enumerate(cfg.cut_beam_x_m):
        flange.add_site(name=f"{cfg.cut_beam_prefix}{k}", pos=[float(x), 0, L - cfg.cut_beam_depth_m],
                        size=[0.0005, 0, 0], group=4)
    # D435i-like camera (90 x 25 x 25 mm, 72 g) looking along tool +z; MuJoCo cameras look along -z.
    cx, cy, cz = cfg.camera_offset_m
    flange.add_geom(name="d435i_case", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.045, 0.0125, 0.0125],
                    pos=[cx, cy, cz - 0.014], rgba=[0.15, 0.15, 0.17, 1], contype=ARM_CONTYPE,
                    conaffinity=ARM_CONAFFINITY, mass=0.072)
    flange.add_camera(name=CAMERA_NAME, pos=[cx, cy, cz], quat=[0, 1, 0, 0], fovy=fovy_deg)
    flange.add_site(name=CAMERA_SITE, pos=[cx, cy, cz], quat=[0, 1, 0, 0], size=[0.003, 0, 0], group=4)
    for k in range(6):
        big = k < 3
        kp = cfg.kp_nm_per_rad[0 if big else 1]
        kv = cfg.kv_nms_per_rad[0 if big else 1]
        spec.add_actuator(name=f"act_{JOINT_NAMES[k]}", target=JOINT_NAMES[k],
                          trntype=mujoco.mjtTrn.mjTRN_JOINT, gaintype=mujoco.mjtGain.mjGAIN_FIXED,
                          biastype=mujoco.mjtBias.mjBIAS_AFFINE, gainprm=[kp] + [0] * 9,
                          biasprm=[0, -kp, -kv] + [0] * 7, ctrlrange=[-JOINT_LIMIT_RAD[k], JOINT_LIMIT_RAD[k]],
                          ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                          forcerange=[-MAX_TORQUE_NM[k], MAX_TORQUE_NM[k]],
                          forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE)
    add_beam_sensors(spec, cfg)


def load_mjcf_arm(path: str | Path, field: str = "arm.mjcf_path") -> tuple[mujoco.MjSpec, list[str]]:
    """(spec, names of its hinge and slide joints in order) of an MJCF arm file; a ConfigError naming `field`
    for a file MuJoCo cannot load."""
    try:
        child = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo's parser raises ValueError with the line, or other errors for bad files
        raise ConfigError(field, str(path), f"is not a loadable MJCF file: {exc}") from None
    joints = [j.name for j in child.joints
              if j.name and j.type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]
    return child, joints


def attach_mjcf_arm(spec: mujoco.MjSpec, cfg: ArmConfig, fovy_deg: float,
                    parent: mujoco.MjsBody | None = None) -> None:
    """Attach the MJCF arm of cfg.mjcf_path on a pedestal at cfg.base_pos_m (yawed by base_yaw_deg) with
    MjSpec.attach, its names prefixed MJCF_PREFIX: its geoms get the arm's contact convention (touch the tree,
    not each other), its bodies gravity compensation, its own actuators are replaced by position servos
    act_<joint> (gains kp/kv[0]), and a MuJoCo camera is added at the camera site."""
    if cfg.mjcf_path is None:
        raise ConfigError("arm.mjcf_path", None, "is needed to attach an MJCF arm")
    child, arm_joints = load_mjcf_arm(cfg.mjcf_path)
    child.compiler.degree = False
    for act in list(child.actuators):
        child.delete(act)
    for geom in child.geoms:
        geom.contype, geom.conaffinity = ARM_CONTYPE, ARM_CONAFFINITY
    for body in child.bodies:  # gravity compensated, as the built-in arm's servos are (a real arm's controller)
        if body.name != "world":
            body.gravcomp = 1.0
    bx, by, bz = cfg.base_pos_m
    yaw = add_pedestal(spec, cfg, parent)
    frame = (spec.worldbody if parent is None else parent).add_frame(
        pos=[bx, by, bz], quat=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    spec.attach(child, frame=frame, prefix=MJCF_PREFIX)
    cutter, camera = arm_site_names(cfg)
    site = spec.site(camera)
    if site is None:
        raise ConfigError("arm.camera_site", cfg.camera_site, f"no such site in {cfg.mjcf_path}")
    if spec.site(cutter) is None:
        raise ConfigError("arm.cutter_site", cfg.cutter_site, f"no such site in {cfg.mjcf_path}")
    site.parent.add_camera(name=CAMERA_NAME, pos=list(site.pos), quat=list(site.quat), fovy=fovy_deg)
    kp, kv = cfg.kp_nm_per_rad[0], cfg.kv_nms_per_rad[0]
    for joint in (spec.joint(MJCF_PREFIX + name) for name in arm_joints):  # the arm's own, not the tree's
        limited = joint.limited == mujoco.mjtLimited.mjLIMITED_TRUE or (
            joint.limited == mujoco.mjtLimited.mjLIMITED_AUTO and joint.range[1] > joint.range[0])
        lo, hi = (joint.range[0], joint.range[1]) if limited else (-2 * math.pi, 2 * math.pi)
        spec.add_actuator(name=f"act_{joint.name}", target=joint.name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                          gainprm=[kp] + [0] * 9, biasprm=[0, -kp, -kv] + [0] * 7, ctrlrange=[lo, hi],
                          ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE)
    add_beam_sensors(spec, cfg)


def build_arm_model(cfg: ArmConfig, fovy_deg: float = 43.0) -> mujoco.MjModel:
    """The pedestal and arm alone, for kinematics and IK (no tree DOFs in the problem)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_arm(spec, cfg, fovy_deg)
    spec.add_key(name="survey", qpos=list(cfg.survey_q_rad), ctrl=list(cfg.survey_q_rad))
    return spec.compile()
