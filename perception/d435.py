"""Intel RealSense D435 / D435i facts the simulator emulates and perception assumes when a source does not say.

Colour intrinsics per resolution as D435i units report them, the depth imager's focal length at the same
resolution (the stereo noise model and the SDK's disparity transform use it, not the colour focal), the
datasheet's minimum Z at the default disparity shift, the 50 mm stereo baseline, the SDK's default depth
units and the stereo matcher's subpixel RMS (Intel's s). The one place these numbers live
(/work/shared/design/depth-camera.md).
"""

from __future__ import annotations

MODES: dict[str, dict[str, float]] = {
    "640x480": {"fx": 606.5, "fy": 606.1, "ppx": 321.2, "ppy": 240.7, "depth_focal_px": 383.0, "min_z_m": 0.175},
    "848x480": {"fx": 608.4, "fy": 608.0, "ppx": 425.3, "ppy": 240.4, "depth_focal_px": 425.0, "min_z_m": 0.195},
}
DEFAULT_RESOLUTION = "640x480"
BASELINE_M = 0.050
DEPTH_UNITS_M = 0.001
SUBPIXEL_PX = 0.08
FPS = 90
DEPTH_FOCAL_PX = MODES[DEFAULT_RESOLUTION]["depth_focal_px"]
COLOR_DISTORTION_MODEL = "inverse_brown_conrady"  # what the D435i's colour stream reports
