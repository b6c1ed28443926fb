"""Textures, materials, sky and lights: procedural appearance added to an MjSpec.

Buffer textures cannot be written to XML by MuJoCo, so `save_textures` swaps each buffer for a
PNG file next to the saved scene.xml (see docs/recording-format.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import mujoco
import numpy as np

from perception.checks import Checked, Flag, fraction, integer, pair, spec
from sim import textures


@dataclass(frozen=True)
class LightingConfig(Checked):
    """Sun (directional light) and sky randomisation ranges; one draw per scene seed."""

    PREFIX = "lighting"
    sun_elevation_deg: tuple[float, float] = spec((25.0, 70.0), pair(0.0, 90.0, "deg"), "sun elevation range")
    sun_azimuth_deg: tuple[float, float] = spec((-180.0, 180.0), pair(-360.0, 360.0, "deg"), "sun azimuth range")
    sun_intensity: tuple[float, float] = spec((0.55, 0.95), pair(0.0, 2.0), "sun diffuse intensity range")
    ambient: tuple[float, float] = spec((0.20, 0.35), pair(0.0, 1.0), "ambient light range")
    headlight: float = spec(0.25, fraction(), "headlight (camera-borne fill light) intensity")
    shadows: bool = spec(True, Flag(), "render shadows")
    shadow_size_px: int = spec(1024, integer(1, 16384, "px"), "shadow map side")


N_YOUNG, N_MATURE, N_BUD = 4, 3, 2


def _add_texture(spec: mujoco.MjSpec, name: str, rgb: np.ndarray) -> None:
    """Add a 2D RGB buffer texture."""
    h, w, _ = rgb.shape
    tex = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
    tex.data = np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()


def _add_material(spec: mujoco.MjSpec, name: str, texture: str, rgba=(1, 1, 1, 1), specular=0.1,
                  shininess=0.2, texrepeat=(1, 1), texuniform=False) -> None:
    """Add a material whose RGB role is the given texture."""
    mat = spec.add_material(name=name, rgba=list(rgba), specular=specular, shininess=shininess,
                            texrepeat=list(texrepeat), texuniform=texuniform)
    roles = [""] * mujoco.mjtTextureRole.mjNTEXROLE
    roles[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture
    mat.textures = roles


def add_materials(spec: mujoco.MjSpec, rng: np.random.Generator) -> dict[str, list[str]]:
    """Create every texture and material; returns material names by role."""
    names: dict[str, list[str]] = {"young": [], "mature": [], "bud": []}
    for i in range(N_YOUNG):
        _add_texture(spec, f"tex_young{i}", textures.leaf(rng, young=True))
        _add_material(spec, f"mat_young{i}", f"tex_young{i}", specular=0.15, shininess=0.3)
        names["young"].append(f"mat_young{i}")
    for i in range(N_MATURE):
        _add_texture(spec, f"tex_mature{i}", textures.leaf(rng, young=False))
        _add_material(spec, f"mat_mature{i}", f"tex_mature{i}", specular=0.35, shininess=0.5)
        names["mature"].append(f"mat_mature{i}")
    for i in range(N_BUD):
        _add_texture(spec, f"tex_bud{i}", textures.bud(rng))
        _add_material(spec, f"mat_bud{i}", f"tex_bud{i}", specular=0.5, shininess=0.6)
        names["bud"].append(f"mat_bud{i}")
    _add_texture(spec, "tex_bark", textures.bark(rng))
    _add_material(spec, "mat_bark", "tex_bark", specular=0.05, texrepeat=(2, 6))
    _add_material(spec, "mat_twig", "tex_bark", rgba=(0.75, 0.85, 0.6, 1), specular=0.05, texrepeat=(1, 4))
    _add_texture(spec, "tex_soil", textures.soil(rng))
    _add_material(spec, "mat_soil", "tex_soil", specular=0.0, texrepeat=(6, 6), texuniform=True)
    _add_texture(spec, "tex_foliage", textures.foliage(rng))
    _add_material(spec, "mat_foliage", "tex_foliage", specular=0.05, texrepeat=(3, 3))
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=(np.array([0.55, 0.70, 0.88]) + rng.normal(0, 0.04, 3)).clip(0, 1).tolist(),
                     rgb2=(np.array([0.92, 0.94, 0.96]) - np.abs(rng.normal(0, 0.05, 3))).clip(0, 1).tolist(),
                     width=64, height=64)
    return names


def add_lights(spec: mujoco.MjSpec, cfg: LightingConfig, rng: np.random.Generator) -> dict[str, float]:
    """Add the sun and set ambient/headlight; returns the drawn values."""
    el = math.radians(rng.uniform(*cfg.sun_elevation_deg))
    az = math.radians(rng.uniform(*cfg.sun_azimuth_deg))
    intensity = float(rng.uniform(*cfg.sun_intensity))
    ambient = float(rng.uniform(*cfg.ambient))
    d = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    spec.worldbody.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=(-4 * d + [0, 0, 1.5]).tolist(),
                             dir=d.tolist(), diffuse=[intensity, intensity * 0.97, intensity * 0.9],
                             specular=[0.3, 0.3, 0.3], castshadow=cfg.shadows)
    g = spec.visual.headlight
    g.ambient = [ambient, ambient, ambient]
    g.diffuse = [cfg.headlight] * 3
    g.specular = [0.05] * 3
    spec.visual.quality.shadowsize = cfg.shadow_size_px
    spec.visual.quality.offsamples = 0  # MSAA off: the biggest speed-up in software GL
    return {"sun_elevation_deg": math.degrees(el), "sun_azimuth_deg": math.degrees(az),
            "sun_intensity": intensity, "ambient": ambient}


def save_textures(spec: mujoco.MjSpec, folder: Path) -> None:
    """Replace every buffer texture of spec by a PNG under folder (so spec.to_xml works)."""
    folder.mkdir(parents=True, exist_ok=True)
    for tex in spec.textures:
        if not tex.data:
            continue
        h, w, c = tex.height, tex.width, tex.nchannel
        rgb = np.frombuffer(tex.data, dtype=np.uint8).reshape(h, w, c)
        path = folder / f"{tex.name}.png"
        cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        tex.data = b""
        tex.file = f"{folder.name}/{tex.name}.png"
        tex.width = tex.height = 0
