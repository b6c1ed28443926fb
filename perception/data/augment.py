"""Label-synchronised augmentation: the YOLO training pipeline and the paper's field set, one probability each.

`augment(sample, config, rng)` applies, in this order, each step whose probability fires:
mosaic, random affine, rotation, horizontal flip, occlusion, HSV jitter, brightness, fog, rain,
Gaussian blur, Gaussian noise. Geometric steps move boxes, keypoints and visibility with the
pixels (geometry.py); photometric steps leave labels untouched. The same Generator state gives
the same output.

The mosaic, as the reference trainer builds it, lays four whole images on a canvas
`mosaic_canvas_scale` (2) times the output size around a random split point in its central half;
the random affine then maps the canvas centre to the output centre, so it crops and scales the
canvas to the output (`out_wh`, e.g. a 320 x 320 training square). With scale 1 the canvas is the
size of one image and shows one quadrant-sized part of each (the earlier pipeline). A sample that
is not the output size (no mosaic) is centred on it by the same affine (a letterbox when scale 1).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perception.checks import Checked, Number, declared, fraction, integer, non_negative, spec
from perception.data import photometric
from perception.data.geometry import BoxFilter, affine_matrix, flip_sample, mosaic_samples, rotation_about, warp_sample
from perception.data.occlusion import occlude, random_rects
from perception.data.sample import Sample
from perception.errors import ConfigError


@dataclass(frozen=True)
class AugmentConfig(Checked):
    """Probabilities and ranges of every augmentation; YOLO steps default to Ultralytics' hyper-parameters.

    Horizontal flip serves both Ultralytics' `fliplr` and the paper's mirror flip.
    """

    # YOLO pipeline
    mosaic_probability: float = spec(1.0, fraction(), "mosaic probability")
    mosaic_canvas_scale: float = spec(2.0, Number(1.0, 4.0),
                                      "canvas = this x the output size (reference: 2; 1 = one-image canvas)")
    affine_probability: float = spec(1.0, fraction(), "affine probability")
    affine_degrees: float = spec(0.0, Number(0.0, 180.0, unit="deg"), "affine degrees")
    affine_translate_fraction: float = spec(0.1, fraction(), "affine translate fraction")
    affine_scale_fraction: float = spec(0.5, Number(0.0, 1.0, hi_open=True), "affine scale fraction")
    affine_shear_degrees: float = spec(0.0, Number(0.0, 90.0, hi_open=True, unit="deg"), "affine shear degrees")
    flip_probability: float = spec(0.5, fraction(), "flip probability")
    hsv_probability: float = spec(1.0, fraction(), "hsv probability")
    hsv_hue_fraction: float = spec(0.015, fraction(), "hsv hue fraction")
    hsv_saturation_fraction: float = spec(0.7, fraction(), "hsv saturation fraction")
    hsv_value_fraction: float = spec(0.4, fraction(), "hsv value fraction")
    # the paper's field set
    rotation_probability: float = spec(0.1, fraction(), "rotation probability")
    rotation_degrees: float = spec(30.0, Number(0.0, 180.0, unit="deg"), "rotation degrees")
    occlusion_probability: float = spec(0.1, fraction(), "occlusion probability")
    occlusion_count_max: int = spec(3, integer(1, 1000), "occlusion count max")
    occlusion_size_min_fraction: float = spec(0.05, fraction(), "occlusion size min fraction")
    occlusion_size_max_fraction: float = spec(0.25, fraction(), "occlusion size max fraction")
    brightness_probability: float = spec(0.1, fraction(), "brightness probability")
    brightness_gain_min: float = spec(0.5, non_negative(), "brightness gain min")
    brightness_gain_max: float = spec(1.5, non_negative(), "brightness gain max")
    fog_probability: float = spec(0.1, fraction(), "fog probability")
    fog_density_min: float = spec(0.2, non_negative(), "fog density min")
    fog_density_max: float = spec(0.6, non_negative(), "fog density max")
    rain_probability: float = spec(0.1, fraction(), "rain probability")
    rain_streak_count: int = spec(150, integer(1, 100_000), "rain streak count")
    rain_length_px: float = spec(15.0, non_negative("px"), "rain length px")
    rain_slant_degrees: float = spec(15.0, Number(0.0, 90.0, unit="deg"), "rain slant degrees")
    rain_opacity: float = spec(0.6, fraction(), "rain opacity")
    blur_probability: float = spec(0.1, fraction(), "blur probability")
    blur_sigma_px_min: float = spec(0.5, non_negative("px"), "blur sigma px min")
    blur_sigma_px_max: float = spec(2.0, non_negative("px"), "blur sigma px max")
    noise_probability: float = spec(0.1, fraction(), "noise probability")
    noise_sigma_levels_min: float = spec(3.0, non_negative(), "noise sigma levels min")
    noise_sigma_levels_max: float = spec(15.0, non_negative(), "noise sigma levels max")
    # which transformed shoots are kept
    min_box_side_px: float = spec(2.0, non_negative("px"), "min box side px")
    min_area_kept_fraction: float = spec(0.1, fraction(), "min area kept fraction")

    def check(self) -> None:
        """Each (min, max) pair in order."""
        for low, high in (
            ("occlusion_size_min_fraction", "occlusion_size_max_fraction"),
            ("brightness_gain_min", "brightness_gain_max"),
            ("fog_density_min", "fog_density_max"),
            ("blur_sigma_px_min", "blur_sigma_px_max"),
            ("noise_sigma_levels_min", "noise_sigma_levels_max"),
        ):
            if getattr(self, low) > getattr(self, high):
                raise ConfigError(low, getattr(self, low), f"must be <= {high}={getattr(self, high)!r}")

    @classmethod
    def disabled(cls, **overrides: float) -> AugmentConfig:
        """A config with every probability 0, then `overrides` (e.g. rain_probability=1.0)."""
        zero = {f.name: 0.0 for f in dataclasses.fields(cls) if f.name.endswith("_probability")}
        return cls(**{**zero, **overrides})  # type: ignore[arg-type]  # every field named is a float

    @property
    def box_filter(self) -> BoxFilter:
        """The rule that drops degenerate transformed boxes."""
        return BoxFilter(self.min_box_side_px, self.min_area_kept_fraction)


FIELD_SET: tuple[str, ...] = ("rotation", "occlusion", "brightness", "fog", "rain", "blur", "noise")  # the paper's


def field_set_off() -> dict[str, float]:
    """AugmentConfig overrides that turn the paper's field set off (the reference trainer's pipeline)."""
    return {f"{name}_probability": 0.0 for name in FIELD_SET}


def parse_overrides(items: Sequence[str]) -> dict[str, float | int]:
    """'name=value' strings -> AugmentConfig overrides, each value parsed and checked by the field's declaration."""
    names = [f.name for f in dataclasses.fields(AugmentConfig)]
    out: dict[str, float | int] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in names:
            raise ConfigError("augment", item, "must be NAME=VALUE with NAME one of " + ", ".join(names))
        check = declared(AugmentConfig, name)[0]
        try:
            value = check.parse(text.strip())
        except argparse.ArgumentTypeError:
            raise ConfigError(f"augment.{name}", text, f"must be {check.describe()}") from None
        out[name] = check.check(f"augment.{name}", value)
    AugmentConfig(**out)  # type: ignore[arg-type]  # the cross-field rules (min <= max); values checked above
    return out


def _mosaic(sample: Sample, others: Sequence[Sample], c: AugmentConfig, rng: np.random.Generator,
            out_wh: tuple[int, int]) -> Sample:
    """Mosaic on a canvas mosaic_canvas_scale x out_wh, with three samples drawn from `others` (or the sample itself)."""
    pool = list(others) if others else [sample]
    a, b, d = (pool[int(i)] for i in rng.integers(0, len(pool), size=3))
    w, h = round(c.mosaic_canvas_scale * out_wh[0]), round(c.mosaic_canvas_scale * out_wh[1])
    cx = int(rng.integers(w // 4, max(3 * w // 4, w // 4 + 1)))
    cy = int(rng.integers(h // 4, max(3 * h // 4, h // 4 + 1)))
    return mosaic_samples((sample, a, b, d), cx, cy, c.box_filter, (w, h))


def _affine(sample: Sample, c: AugmentConfig, rng: np.random.Generator, out_wh: tuple[int, int]) -> Sample:
    """Random rotation, scale, shear and translation, the sample's centre to out_wh's (Ultralytics' RandomPerspective)."""
    angle = rng.uniform(-c.affine_degrees, c.affine_degrees)
    scale = rng.uniform(1 - c.affine_scale_fraction, 1 + c.affine_scale_fraction)
    shear_x, shear_y = rng.uniform(-c.affine_shear_degrees, c.affine_shear_degrees, size=2)
    tx, ty = rng.uniform(-c.affine_translate_fraction, c.affine_translate_fraction, size=2)
    w, h = out_wh
    matrix = affine_matrix(sample.width, sample.height, angle, scale, shear_x, shear_y, tx * w, ty * h, out_wh)
    return warp_sample(sample, matrix, c.box_filter, out_wh)


def _centre(sample: Sample, c: AugmentConfig, out_wh: tuple[int, int]) -> Sample:
    """The sample's centre on out_wh's, unscaled: a centre crop of a larger canvas or a letterbox of a smaller image."""
    if (sample.width, sample.height) == out_wh:
        return sample
    matrix = affine_matrix(sample.width, sample.height, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, out_wh)
    return warp_sample(sample, matrix, c.box_filter, out_wh)


def _rotation(sample: Sample, c: AugmentConfig, rng: np.random.Generator) -> Sample:
    """Rotation about the image centre by a uniform angle in +-rotation_degrees, same canvas."""
    angle = rng.uniform(-c.rotation_degrees, c.rotation_degrees)
    matrix = rotation_about(angle, 1.0, (sample.width - 1) / 2.0, (sample.height - 1) / 2.0)
    return warp_sample(sample, matrix, c.box_filter)


def _pixels(sample: Sample, image: np.ndarray) -> Sample:
    """The sample with new pixels and the same labels."""
    return Sample(image, sample.instances, sample.file_name)


def augment(sample: Sample, config: AugmentConfig, rng: np.random.Generator, others: Sequence[Sample] = (),
            out_wh: tuple[int, int] | None = None) -> Sample:
    """One augmented copy of `sample`, out_wh (default its own size) pixels; `others` feeds the mosaic's extra tiles."""
    c = config
    s = sample
    out_wh = out_wh or (sample.width, sample.height)
    if rng.random() < c.mosaic_probability:
        s = _mosaic(s, others, c, rng, out_wh)
    if rng.random() < c.affine_probability:
        s = _affine(s, c, rng, out_wh)
    else:
        s = _centre(s, c, out_wh)
    if rng.random() < c.rotation_probability:
        s = _rotation(s, c, rng)
    if rng.random() < c.flip_probability:
        s = flip_sample(s, c.box_filter)
    if rng.random() < c.occlusion_probability:
        rects = random_rects(rng, s.width, s.height, c.occlusion_count_max, c.occlusion_size_min_fraction,
                             c.occlusion_size_max_fraction)
        s = occlude(s, rects)
    if rng.random() < c.hsv_probability:
        gains = rng.uniform(-1, 1, 3) * [c.hsv_hue_fraction, c.hsv_saturation_fraction, c.hsv_value_fraction] + 1
        s = _pixels(s, photometric.hsv_jitter(s.image, tuple(gains)))
    if rng.random() < c.brightness_probability:
        s = _pixels(s, photometric.scale_brightness(s.image, rng.uniform(c.brightness_gain_min, c.brightness_gain_max)))
    if rng.random() < c.fog_probability:
        s = _pixels(s, photometric.add_fog(s.image, rng.uniform(c.fog_density_min, c.fog_density_max), rng))
    if rng.random() < c.rain_probability:
        image = photometric.add_rain(s.image, c.rain_streak_count, c.rain_length_px, c.rain_slant_degrees,
                                     c.rain_opacity, rng)
        s = _pixels(s, image)
    if rng.random() < c.blur_probability:
        s = _pixels(s, photometric.gaussian_blur(s.image, rng.uniform(c.blur_sigma_px_min, c.blur_sigma_px_max)))
    if rng.random() < c.noise_probability:
        sigma = rng.uniform(c.noise_sigma_levels_min, c.noise_sigma_levels_max)
        s = _pixels(s, photometric.gaussian_noise(s.image, sigma, rng))
    return s
