"""Camera presets of the synthetic cell: colour and depth intrinsics and their mapping.

Both streams of a preset share one optical centre; the depth stream differs from the
colour one by its intrinsics and a small roll about the optical axis. The colour → depth
pixel mapping is then exactly the affine map of seed 002 eq. 2,

    [d_x, d_y]ᵀ = [[R00, R01, T_X], [R10, R11, T_Y]] · [I_X, I_Y, 1]ᵀ,

and a point's depth (its z in the optical frame) is the same in both streams. The depth
field of view does not cover the colour one exactly, so colour pixels near the edges map
outside the depth image or into the band along the depth image's edges where the sensor
reports nothing (``invalid_band_px``; seed 002 Fig. 7; a D435's wide left band is where
only one of its stereo imagers sees the scene).

Pixel centres are at integer coordinates (OpenCV convention): the first pixel's centre is
u = 0, so a centred principal point is ``(width - 1) / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from grasplog.errors import DatasetError
from grasplog.types import CameraIntrinsics, FloatArray

__all__ = ["CAMERA_PRESETS", "CameraPreset", "StreamModel"]


@dataclass(frozen=True, slots=True)
class StreamModel:
    """One stream's pinhole model at a given resolution (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def scaled(self, factor: float, *, width: int, height: int) -> StreamModel:
        """The stream resampled by ``factor`` and centre-cropped to ``width``×``height``."""
        full_w = self.width * factor
        full_h = self.height * factor
        crop_u = (full_w - width) / 2.0
        crop_v = (full_h - height) / 2.0
        return StreamModel(
            width=width,
            height=height,
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5 - crop_u,
            cy=(self.cy + 0.5) * factor - 0.5 - crop_v,
        )

    def intrinsics(self, *, frame_id: str) -> CameraIntrinsics:
        """As the shared :class:`grasplog.types.CameraIntrinsics` (no distortion)."""
        return CameraIntrinsics(
            width=self.width,
            height=self.height,
            fx=self.fx,
            fy=self.fy,
            cx=self.cx,
            cy=self.cy,
            distortion=(0.0, 0.0, 0.0, 0.0, 0.0),
            distortion_model="plumb_bob",
            frame_id=frame_id,
        )

    def K(self) -> FloatArray:  # noqa: N802 - the conventional name of the matrix
        """The 3×3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True)
class CameraPreset:
    """A colour + depth camera shaped like a real one.

    Attributes:
        name: Preset name (``l515``, ``d435``).
        color: Colour stream at this preset's resolution.
        depth: Depth stream at this preset's resolution.
        depth_roll_rad: Roll of the depth stream about the shared optical axis.
        invalid_band_px: Depth pixels along (left, top, right, bottom) edges where the
            sensor measures nothing, at this preset's depth resolution.
        native_depth_unit_m: The sensor's own depth quantum (L515: 0.25 mm).
        depth_scale_m: Metres per unit of the 16UC1 depth image (REP 118: millimetres).
        noise_sigma_m_at_1m: Depth noise standard deviation at 1 m (grows with z²).
    """

    name: str
    color: StreamModel
    depth: StreamModel
    depth_roll_rad: float = 0.0
    invalid_band_px: tuple[int, int, int, int] = (0, 0, 0, 0)
    native_depth_unit_m: float = 0.001
    depth_scale_m: float = 0.001
    noise_sigma_m_at_1m: float = 0.004

    @property
    def width(self) -> int:
        """Colour image width (px)."""
        return self.color.width

    @property
    def height(self) -> int:
        """Colour image height (px)."""
        return self.color.height

    def scaled(
        self, width: int, height: int, *, depth_width: int | None = None, depth_height: int | None = None
    ) -> CameraPreset:
        """The preset at another colour resolution (and optionally depth resolution).

        The colour stream is resampled to keep square pixels and centre-cropped when the
        aspect ratio changes. The depth stream keeps its own aspect ratio and is resampled
        by ``width / colour width`` unless ``depth_width``/``depth_height`` are given.
        """
        if width < 8 or height < 8:
            message = f"expected a resolution of at least 8×8 px, got {width}×{height}; pass a larger size"
            raise DatasetError(message)
        factor = max(width / self.color.width, height / self.color.height)
        color = self.color.scaled(factor, width=width, height=height)
        d_factor = width / self.color.width
        d_w = depth_width if depth_width is not None else max(8, round(self.depth.width * d_factor))
        d_h = depth_height if depth_height is not None else max(8, round(self.depth.height * d_factor))
        d_scale = max(d_w / self.depth.width, d_h / self.depth.height)
        depth = self.depth.scaled(d_scale, width=d_w, height=d_h)
        band = tuple(round(b * d_scale) for b in self.invalid_band_px)
        return replace(self, color=color, depth=depth, invalid_band_px=(band[0], band[1], band[2], band[3]))

    def color_to_depth(self) -> FloatArray:
        """The 2×3 affine of seed 002 eq. 2 mapping colour pixels to depth pixels."""
        c, s = math.cos(self.depth_roll_rad), math.sin(self.depth_roll_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        H = self.depth.K() @ R @ np.linalg.inv(self.color.K())
        return np.asarray(H[:2, :] / H[2, 2], dtype=np.float64)

    def R_depth_from_color(self) -> FloatArray:  # noqa: N802
        """Rotation from the colour optical frame to the depth optical frame (a roll)."""
        c, s = math.cos(self.depth_roll_rad), math.sin(self.depth_roll_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _fx_for_hfov(width: int, hfov_deg: float) -> float:
    return (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


#: Presets by name. ``l515``: colour 1280×720 (≈70°×43°), depth 640×480 (≈69°×55°) in
#: 0.25 mm native units; the colour view's left and right edges fall outside the depth
#: view. ``d435``: colour 640×480 (≈55°×42°), depth 640×480 covering slightly more but
#: with the stereo band of ≈36 px on the left where no depth is measured.
CAMERA_PRESETS: dict[str, CameraPreset] = {
    "l515": CameraPreset(
        name="l515",
        color=StreamModel(
            1280, 720, _fx_for_hfov(1280, 70.8), _fx_for_hfov(1280, 70.8), 639.5 + 2.0, 359.5 - 1.5
        ),
        depth=StreamModel(
            640, 480, _fx_for_hfov(640, 69.4), _fx_for_hfov(640, 69.4), 319.5 + 3.0, 239.5 - 2.0
        ),
        depth_roll_rad=math.radians(0.25),
        invalid_band_px=(4, 3, 6, 3),
        native_depth_unit_m=0.00025,
        depth_scale_m=0.001,
        noise_sigma_m_at_1m=0.0025,
    ),
    "d435": CameraPreset(
        name="d435",
        color=StreamModel(640, 480, 615.0, 615.0, 319.5 + 1.5, 239.5 + 1.0),
        depth=StreamModel(640, 480, 600.0, 600.0, 319.5 - 6.0, 239.5 + 2.0),
        depth_roll_rad=math.radians(-0.2),
        invalid_band_px=(36, 2, 3, 2),
        native_depth_unit_m=0.001,
        depth_scale_m=0.001,
        noise_sigma_m_at_1m=0.005,
    ),
}
