"""Table finishes, generated in table coordinates and seen through the camera.

A texture is drawn on a grid in the world's table plane (a few millimetres per texel)
and warped into the image by the plane's homography, so that the same table looks the
same from every camera pose, and the background plate matches the scene's table.
Albedo images are float32 RGB in [0, 1].
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.noise import approx_normal, smooth_noise
from grasplog.datasets.spec import Background
from grasplog.types import FloatArray, Matrix4

__all__ = ["table_albedo"]

F32Image = npt.NDArray[np.float32]
_MAX_TEXELS = 1400


def _lowfreq(rng: np.random.Generator, h: int, w: int, cell_px: float) -> F32Image:
    """Smooth noise, zero mean, roughly unit amplitude, features about ``cell_px`` wide."""
    return smooth_noise(rng, h, w, cell_px, normalize=False)


def _grid_m(h: int, w: int, res_m: float) -> tuple[F32Image, F32Image]:
    y = (np.arange(h, dtype=np.float32) * np.float32(res_m))[:, None]
    x = (np.arange(w, dtype=np.float32) * np.float32(res_m))[None, :]
    return np.broadcast_to(x, (h, w)), np.broadcast_to(y, (h, w))


def _tint(base: tuple[float, float, float], value: F32Image) -> F32Image:
    out = np.empty((*value.shape, 3), dtype=np.float32)
    for channel in range(3):
        out[:, :, channel] = value * np.float32(base[channel])
    return out


def _wood(rng: np.random.Generator, h: int, w: int, res_m: float) -> F32Image:
    palettes = ((0.62, 0.44, 0.28), (0.45, 0.30, 0.19), (0.74, 0.58, 0.40), (0.55, 0.36, 0.22))
    base = palettes[int(rng.integers(len(palettes)))]
    theta = float(rng.uniform(-0.3, 0.3)) + (math.pi / 2 if rng.random() < 0.5 else 0.0)
    x, y = _grid_m(h, w, res_m)
    across = -math.sin(theta) * x + math.cos(theta) * y
    along = math.cos(theta) * x + math.sin(theta) * y
    warp = _lowfreq(rng, h, w, 0.05 / res_m) * np.float32(0.006)
    period_m = float(rng.uniform(0.004, 0.009))
    rings = 0.5 + 0.5 * np.sin((across + warp + 0.002 * np.sin(along * 9.0)) * np.float32(2 * math.pi / period_m))
    value = 0.84 + 0.16 * rings**3 + 0.05 * _lowfreq(rng, h, w, 0.02 / res_m)
    plank_m = float(rng.uniform(0.10, 0.20))
    seam = np.abs(((across + 1.0) % plank_m) - plank_m / 2) > plank_m / 2 - 0.0012
    value = np.where(seam, value * 0.55, value)
    value += np.float32(0.015) * approx_normal(rng, (h, w))
    return _tint(base, value.astype(np.float32))


def _plain(rng: np.random.Generator, h: int, w: int, res_m: float, *, dark: bool) -> F32Image:
    if dark:
        level = float(rng.uniform(0.07, 0.13))
        base = (level, level, level * 1.05)
    else:
        palettes = ((0.80, 0.80, 0.78), (0.86, 0.83, 0.76), (0.70, 0.72, 0.74), (0.90, 0.90, 0.90))
        base = palettes[int(rng.integers(len(palettes)))]
    value = 1.0 + 0.04 * _lowfreq(rng, h, w, 0.15 / res_m) + np.float32(0.01) * approx_normal(rng, (h, w))
    return _tint(base, value.astype(np.float32))


def _cloth(rng: np.random.Generator, h: int, w: int, res_m: float) -> F32Image:
    palettes = ((0.25, 0.33, 0.55), (0.45, 0.45, 0.47), (0.30, 0.45, 0.33), (0.55, 0.25, 0.22))
    base = palettes[int(rng.integers(len(palettes)))]
    x, y = _grid_m(h, w, res_m)
    pitch_m = max(float(rng.uniform(0.002, 0.004)), 2.5 * res_m)
    k = np.float32(2 * math.pi / pitch_m)
    weave = np.sin(x * k) * np.sin(y * k)
    folds = _lowfreq(rng, h, w, 0.08 / res_m)
    value = 0.88 + 0.08 * weave + 0.06 * folds + np.float32(0.02) * approx_normal(rng, (h, w))
    return _tint(base, value.astype(np.float32))


def _mat(rng: np.random.Generator, h: int, w: int, res_m: float) -> F32Image:
    base = (0.16, 0.42, 0.30) if rng.random() < 0.7 else (0.15, 0.22, 0.40)
    value = 1.0 + 0.03 * _lowfreq(rng, h, w, 0.1 / res_m)
    img = _tint(base, value.astype(np.float32))
    x, y = _grid_m(h, w, res_m)
    offset = rng.uniform(0, 0.01, size=2).astype(np.float32)
    half_line = np.float32(max(0.0004, res_m * 0.6))
    for step_m, strength in ((0.01, 0.35), (0.05, 0.6)):
        s = np.float32(step_m)
        near_x = np.abs(((x + offset[0]) % s) - s / 2) > s / 2 - half_line
        near_y = np.abs(((y + offset[1]) % s) - s / 2) > s / 2 - half_line
        line = near_x | near_y
        img[line] = img[line] * (1 - strength) + np.float32(0.85 * strength)
    return img


def _clutter(rng: np.random.Generator, h: int, w: int, res_m: float) -> F32Image:
    img = _wood(rng, h, w, res_m) if rng.random() < 0.6 else _plain(rng, h, w, res_m, dark=False)
    colours = ((0.95, 0.95, 0.93), (0.97, 0.90, 0.35), (0.95, 0.55, 0.70), (0.70, 0.58, 0.42), (0.55, 0.80, 0.95))
    for _ in range(int(rng.integers(4, 11))):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        sw, sh = rng.uniform(0.03, 0.21) / res_m, rng.uniform(0.03, 0.15) / res_m
        angle = rng.uniform(0, 180)
        box = cv2.boxPoints(((float(cx), float(cy)), (float(sw), float(sh)), float(angle)))
        colour = colours[int(rng.integers(len(colours)))]
        cv2.fillPoly(img, [np.round(box).astype(np.int32)], colour)
        if colour[0] > 0.9 and colour[2] > 0.9:  # paper: draw lines of "text"
            for row in range(1, int(sh * res_m / 0.008)):
                t = row * 0.008 / res_m / sh - 0.5
                a = np.radians(angle)
                u = np.array([math.cos(a), math.sin(a)]) * sw * 0.4
                vdir = np.array([-math.sin(a), math.cos(a)]) * sh * t
                p0 = np.array([cx, cy]) + vdir - u
                p1 = np.array([cx, cy]) + vdir + u * rng.uniform(0.2, 1.0)
                thickness = max(1, round(0.0015 / res_m))
                cv2.line(img, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)), (0.2, 0.2, 0.25), thickness)
    for _ in range(int(rng.integers(0, 4))):  # stains
        stain = np.zeros((h, w), dtype=np.float32)
        centre = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        axes = (int(rng.uniform(0.01, 0.04) / res_m), int(rng.uniform(0.01, 0.04) / res_m))
        cv2.ellipse(stain, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1.0, -1)
        stain = cv2.GaussianBlur(stain, (0, 0), 0.004 / res_m)
        img *= (1.0 - 0.25 * stain)[:, :, None]
    return img


def table_albedo(
    background: Background,
    *,
    rng: np.random.Generator,
    K: FloatArray,
    T_camera_from_world: Matrix4,
    width: int,
    height: int,
) -> F32Image:
    """The table's albedo as seen in a ``width``×``height`` image with matrix ``K`` (float32 RGB)."""
    H_image_from_table = K @ T_camera_from_world[:3, [0, 1, 3]]
    H_table_from_image = np.linalg.inv(H_image_from_table)
    corners = np.array([[0, 0, 1], [width - 1, 0, 1], [0, height - 1, 1], [width - 1, height - 1, 1]], float)
    xy = corners @ H_table_from_image.T
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = xy[:, :2] / xy[:, 2:3]
    xy = np.clip(np.nan_to_num(xy, nan=0.0), -2.0, 2.0)
    x0, y0 = xy.min(axis=0) - 0.01
    x1, y1 = xy.max(axis=0) + 0.01
    depth_m = float(np.linalg.norm(T_camera_from_world[:3, 3]))
    res_m = max(0.0006, 1.2 * depth_m / float(K[0, 0]))
    res_m = max(res_m, float(max(x1 - x0, y1 - y0)) / _MAX_TEXELS)
    tex_w = max(2, int(math.ceil((x1 - x0) / res_m)))
    tex_h = max(2, int(math.ceil((y1 - y0) / res_m)))
    if background == "wood":
        tex = _wood(rng, tex_h, tex_w, res_m)
    elif background == "plain":
        tex = _plain(rng, tex_h, tex_w, res_m, dark=False)
    elif background == "black":
        tex = _plain(rng, tex_h, tex_w, res_m, dark=True)
    elif background == "cloth":
        tex = _cloth(rng, tex_h, tex_w, res_m)
    elif background == "mat":
        tex = _mat(rng, tex_h, tex_w, res_m)
    else:
        tex = _clutter(rng, tex_h, tex_w, res_m)
    A = np.array([[1 / res_m, 0, -x0 / res_m], [0, 1 / res_m, -y0 / res_m], [0, 0, 1]])
    M = A @ H_table_from_image
    out = cv2.warpPerspective(
        np.clip(tex, 0.0, 1.0),
        M,
        (width, height),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )
    return np.asarray(out, dtype=np.float32)
