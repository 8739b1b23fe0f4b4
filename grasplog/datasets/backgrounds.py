"""Table finishes, generated in table coordinates and seen through the camera.

A texture is drawn on a grid in the world's table plane (a few millimetres per texel)
and warped into the image by the plane's homography, so that the same table looks the
same from every camera pose, and the background plate matches the scene's table.
Albedo images are float32 RGB in [0, 1].
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.noise import approx_normal, smooth_noise
from grasplog.datasets.spec import Background
from grasplog.types import FloatArray, Matrix4

__all__ = ["table_albedo"]

F32Image = npt.NDArray[np.float32]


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
    rings = 0.5 + 0.5 * np.sin(
        (across + warp + 0.002 * np.sin(along * 9.0)) * np.float32(2 * math.pi / period_m)
    )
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


_CLUTTER_COLORS = (
    (0.95, 0.95, 0.93),
    (0.97, 0.90, 0.35),
    (0.95, 0.55, 0.70),
    (0.70, 0.58, 0.42),
    (0.55, 0.80, 0.95),
)


def _draw_clutter(
    img: F32Image, *, rng: np.random.Generator, H_image_from_table: FloatArray, view_xy: FloatArray
) -> None:
    """Flat papers, sticky notes with 'text' and stains on the table, drawn in image space."""
    h, w = img.shape[:2]
    lo, hi = view_xy.min(axis=0), view_xy.max(axis=0)

    def to_px(pts_m: FloatArray) -> npt.NDArray[np.int32]:
        homo = np.concatenate([pts_m, np.ones((len(pts_m), 1))], axis=1) @ H_image_from_table.T
        return np.round(homo[:, :2] / homo[:, 2:3] * 16).astype(np.int32)

    for _ in range(int(rng.integers(4, 11))):
        center = rng.uniform(lo, hi)
        size = np.array([rng.uniform(0.03, 0.21), rng.uniform(0.03, 0.15)])
        angle = float(rng.uniform(0, math.pi))
        ax = np.array([math.cos(angle), math.sin(angle)])
        ay = np.array([-ax[1], ax[0]])
        corners = np.array(
            [
                center + sx * size[0] / 2 * ax + sy * size[1] / 2 * ay
                for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
            ]
        )
        colour = _CLUTTER_COLORS[int(rng.integers(len(_CLUTTER_COLORS)))]
        cv2.fillPoly(img, [to_px(corners)], colour, cv2.LINE_AA, 4)
        if colour[0] > 0.9 and colour[2] > 0.9:  # paper: lines of "text" every 8 mm
            for row in range(1, int(size[1] / 0.008)):
                offset = -size[1] / 2 + row * 0.008
                start = center - 0.42 * size[0] * ax + offset * ay
                stop = start + float(rng.uniform(0.2, 0.84)) * size[0] * ax
                seg = to_px(np.stack([start, stop]))
                cv2.line(
                    img, tuple(seg[0].tolist()), tuple(seg[1].tolist()), (0.2, 0.2, 0.25), 1, cv2.LINE_AA, 4
                )
    n_stains = int(rng.integers(0, 4))
    if n_stains:
        stain = np.zeros((h, w), dtype=np.float32)
        for _ in range(n_stains):
            center = rng.uniform(lo, hi)
            radius = rng.uniform(0.01, 0.04, size=2)
            t = np.linspace(0, 2 * math.pi, 24, endpoint=False)
            ring = np.stack([center[0] + radius[0] * np.cos(t), center[1] + radius[1] * np.sin(t)], axis=1)
            cv2.fillPoly(stain, [to_px(ring)], 1.0, cv2.LINE_AA, 4)
        stain = np.asarray(cv2.GaussianBlur(stain, (0, 0), 3.0), dtype=np.float32)
        img *= (1.0 - 0.25 * stain)[:, :, None]


#: Tables per finish in the texture bank; a scene picks one and a random pose of it.
TEXTURE_BANK_SIZE = 12
_TEXEL_M = 0.0012
_PATCH_M = (1.2, 0.96)
_FINISH_CODE = {"wood": 1, "plain": 2, "black": 3, "cloth": 4, "mat": 5}


@functools.lru_cache(maxsize=16)
def _texture(finish: str, index: int) -> npt.NDArray[np.uint8]:
    """Table texture ``index`` of a finish (uint8 RGB, 1.2 mm texels); cached, read-only."""
    rng = np.random.default_rng([_FINISH_CODE[finish], index, 0x7AB1E])
    h, w = round(_PATCH_M[1] / _TEXEL_M), round(_PATCH_M[0] / _TEXEL_M)
    if finish == "wood":
        tex = _wood(rng, h, w, _TEXEL_M)
    elif finish in ("plain", "black"):
        tex = _plain(rng, h, w, _TEXEL_M, dark=finish == "black")
    elif finish == "cloth":
        tex = _cloth(rng, h, w, _TEXEL_M)
    else:
        tex = _mat(rng, h, w, _TEXEL_M)
    out = np.asarray(cv2.convertScaleAbs(tex, alpha=255.0), dtype=np.uint8)
    out.setflags(write=False)
    return out


def table_albedo(
    background: Background,
    *,
    rng: np.random.Generator,
    K: FloatArray,
    T_camera_from_world: Matrix4,
    width: int,
    height: int,
) -> F32Image:
    """The table's albedo as seen in a ``width``×``height`` image with matrix ``K`` (float32 RGB).

    The table is one of ``TEXTURE_BANK_SIZE`` textures of its finish, rotated and
    shifted at random; ``clutter`` adds flat papers, notes and stains to wood or plain.
    """
    H_image_from_table = K @ T_camera_from_world[:3, [0, 1, 3]]
    H_table_from_image = np.linalg.inv(H_image_from_table)
    probe = np.array(
        [
            [0, 0, 1],
            [width - 1, 0, 1],
            [0, height - 1, 1],
            [width - 1, height - 1, 1],
            [width / 2, height / 2, 1],
        ],
        float,
    )
    xy = probe @ H_table_from_image.T
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = xy[:, :2] / xy[:, 2:3]
    xy = np.clip(np.nan_to_num(xy, nan=0.0), -2.0, 2.0)
    finish = background
    if background == "clutter":
        finish = "wood" if rng.random() < 0.6 else "plain"
    tex = _texture(finish, int(rng.integers(TEXTURE_BANK_SIZE)))
    theta = float(rng.uniform(0, 2 * math.pi))
    c, s = math.cos(theta), math.sin(theta)
    tex_h, tex_w = tex.shape[:2]
    target = np.array([tex_w / 2, tex_h / 2]) + rng.uniform(-0.15, 0.15, size=2) * np.array([tex_w, tex_h])
    center = xy[4]
    k = 1.0 / _TEXEL_M
    A = np.array(
        [
            [k * c, -k * s, target[0] - k * (c * center[0] - s * center[1])],
            [k * s, k * c, target[1] - k * (s * center[0] + c * center[1])],
            [0.0, 0.0, 1.0],
        ]
    )
    warped = cv2.warpPerspective(
        tex,
        A @ H_table_from_image,
        (width, height),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )
    out = np.asarray(warped, dtype=np.float32) * np.float32(1.0 / 255.0)
    if background == "clutter":
        _draw_clutter(out, rng=rng, H_image_from_table=H_image_from_table, view_xy=xy[:4])
    return out
