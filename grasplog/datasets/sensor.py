"""Sensor models: what the depth and colour sensors make of the clean render.

Depth (metres → uint16 in the preset's ``depth_scale_m``):

1. the clean depth is resampled from the render canvas into the depth stream through
   the inverse colour → depth affine (exact: both streams share one optical centre);
2. Gaussian noise with σ = ``noise`` · σ₁ · z² (σ₁ the preset's σ at 1 m), half of it
   spatially correlated (a wobbly surface rather than white speckle);
3. ``noise`` > 0 also drops pixels where the depth jumps (object edges, flying pixels)
   and the occlusion shadow on the far side of near surfaces, where the emitter or the
   second imager (``occlusion_baseline_m``) cannot see what the depth camera sees;
4. ``hole_rate`` > 0 cuts smooth blobs out of surfaces that reflect or transmit the
   emitter's light: each pixel is lost with a probability that grows with its part's
   ``depth_loss`` (bottles, blades, polished steel) and is small on the table;
5. the band along the depth image's edges where nothing is measured (seed 002 Fig. 7);
6. quantisation to the native unit, then to the output unit, 0 = missing.

Colour: lens blur (anti-aliasing), shot and read noise scaled by ``noise``, 8-bit.
"""

from __future__ import annotations

from statistics import NormalDist

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.camera import CameraPreset
from grasplog.datasets.noise import random_bytes, smooth_noise, triangular_noise
from grasplog.types import FloatArray, UInt8Image

__all__ = ["DepthStreams", "finish_color", "simulate_depth"]

F32Image = npt.NDArray[np.float32]

#: Baseline of the occlusion shadow per preset name (m): a D435's stereo pair is 50 mm
#: apart; an L515's emitter and receiver about 15 mm.
_OCCLUSION_BASELINE_M = {"d435": 0.05, "l515": 0.015}
_NORMAL = NormalDist()


class DepthStreams:
    """The depth stream's clean and measured images (both in the depth image's pixels)."""

    __slots__ = ("clean_m", "raw")

    def __init__(self, *, clean_m: F32Image, raw: npt.NDArray[np.uint16]) -> None:
        self.clean_m = clean_m
        self.raw = raw


def simulate_depth(
    *,
    canvas_depth_m: F32Image,
    canvas_loss: npt.NDArray[np.uint8],
    depth_from_canvas: FloatArray,
    preset: CameraPreset,
    noise: float,
    hole_rate: float,
    rng: np.random.Generator,
) -> DepthStreams:
    """Measured depth (uint16, ``preset.depth_scale_m`` units) from the clean canvas depth.

    ``canvas_depth_m`` holds 0 where nothing was hit; ``depth_from_canvas`` is the 2×3
    affine mapping depth pixels to canvas pixels; ``canvas_loss`` the depth-loss
    susceptibility of the surface seen at each canvas pixel (0 … 255 for 0 … 1).
    """
    dw, dh = preset.depth.width, preset.depth.height
    flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
    clean = np.asarray(
        cv2.warpAffine(canvas_depth_m, depth_from_canvas, (dw, dh), flags=flags, borderValue=0.0),
        dtype=np.float32,
    )
    loss_u8 = np.asarray(
        cv2.warpAffine(canvas_loss, depth_from_canvas, (dw, dh), flags=flags, borderValue=0), dtype=np.uint8
    )
    valid = clean > 0
    z = clean
    if noise > 0:
        sigma = np.float32(noise * preset.noise_sigma_m_at_1m * 0.7) * clean * clean
        z = clean + sigma * (triangular_noise(rng, (dh, dw)) + smooth_noise(rng, dh, dw, 24.0))
        # Depth jumps: lost at the edge, and at random one pixel further.
        kernel = np.ones((3, 3), np.uint8)
        jump = cv2.dilate(clean, kernel) - cv2.erode(clean, kernel)
        edge = (jump > np.maximum(np.float32(0.005), np.float32(0.02) * clean)).view(np.uint8)
        wide = cv2.dilate(edge, kernel)
        coin = random_bytes(rng, 2 * dh * dw).reshape(2, dh, dw)
        lost = edge.view(np.bool_) & (coin[0] < np.uint8(min(255, round(217 * noise))))
        lost |= wide.view(np.bool_) & (coin[1] < np.uint8(min(153, round(89 * noise))))
        # Occlusion shadow: a second viewpoint displaced by the baseline along +x sees
        # pixel u at u - b·fx/z; a pixel is hidden when a nearer one to its right lands left of it.
        baseline = _OCCLUSION_BASELINE_M.get(preset.name, 0.02)
        u = np.arange(dw, dtype=np.float32)[None, :]
        with np.errstate(divide="ignore"):
            u_other = u - np.float32(baseline * preset.depth.fx) / clean
        u_other[~valid] = np.inf
        right_min = np.minimum.accumulate(u_other[:, :0:-1], axis=1)[:, ::-1]
        lost[:, :-1] |= u_other[:, :-1] > right_min + np.float32(0.5)
        valid &= ~lost
        # Flying pixels: some surviving edge pixels mix the near and far surfaces.
        flying = edge.view(np.bool_) & valid & (coin[1] >= np.uint8(200))
        z = np.where(flying, cv2.blur(clean, (3, 3)), z)
    if hole_rate > 0:
        field = smooth_noise(rng, dh, dw, 10.0)
        # Lose a pixel where the unit Gaussian field is below Φ⁻¹(p), p = 2·hole_rate·loss:
        # thresholds from a table of 256 loss levels.
        levels = np.clip(2.0 * hole_rate * (np.arange(256) + 0.5) / 256.0, 1e-6, 0.97)
        table = np.array([_NORMAL.inv_cdf(float(p)) for p in levels], dtype=np.float32)
        holes = field < cv2.LUT(loss_u8, table)
        speckle_idx = rng.integers(0, dh * dw, size=int(0.02 * hole_rate * dh * dw))
        holes.flat[speckle_idx] = True
        valid &= ~holes
    left, top, right, bottom = preset.invalid_band_px
    valid[:, :left] = False
    valid[:top, :] = False
    if right:
        valid[:, dw - right :] = False
    if bottom:
        valid[dh - bottom :, :] = False
    unit, scale = preset.native_depth_unit_m, preset.depth_scale_m
    if abs(unit - scale) < 1e-12:
        raw_f = np.rint(z * np.float32(1.0 / scale))
    else:
        raw_f = np.rint(np.rint(z * np.float32(1.0 / unit)) * np.float32(unit / scale))
    raw_f[~valid] = 0
    raw = np.clip(raw_f, 0, 65535).astype(np.uint16)
    return DepthStreams(clean_m=clean, raw=raw)


def finish_color(
    linear_rgb: F32Image, *, noise: float, rng: np.random.Generator, blur_px: float = 0.7
) -> UInt8Image:
    """8-bit RGB from a float image in [0, 1]: lens blur, shot + read noise, clipping.

    The noise's standard deviation is ``noise`` · (1 + 3·√(level)) in 8-bit steps
    (read noise plus shot noise growing with brightness).
    """
    img8 = np.asarray(cv2.convertScaleAbs(linear_rgb, alpha=255.0), dtype=np.uint8)
    if blur_px > 0:
        img8 = np.asarray(cv2.GaussianBlur(img8, (3, 3), blur_px), dtype=np.uint8)
    if noise <= 0:
        return img8
    # Triangular noise from two uniform bytes: a - b ∈ [-255, 255], standard deviation 104.2.
    raw = random_bytes(rng, 2 * img8.size).reshape((2, *img8.shape))
    tri = cv2.subtract(raw[0], raw[1], dtype=cv2.CV_16S)
    levels = np.arange(256, dtype=np.float64) / 255.0
    sigma16 = np.clip(np.round(16.0 * noise * (1.0 + 3.0 * np.sqrt(levels))), 0, 120).astype(np.uint8)
    sigma = cv2.LUT(img8, sigma16)
    delta = cv2.multiply(tri, sigma, scale=1.0 / (104.2 * 16.0), dtype=cv2.CV_16S)
    return np.asarray(cv2.add(img8, delta, dtype=cv2.CV_8U), dtype=np.uint8)
