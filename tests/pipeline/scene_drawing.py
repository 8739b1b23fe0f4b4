"""Top-down table scenes drawn with OpenCV, for segmenter, classifier and refiner tests.

The camera looks straight down at a table 0.6 m away with fx = fy = 600 px, so one pixel
is one millimetre on the table. Every object is a flat-topped prism: a mask drawn in
pixels, a top height above the table (m) and a colour. Depth is 16-bit millimetres with
seeded noise; the colour has a seeded wood-like texture. A background plate (the table
without objects) comes with every scene.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.types import CameraCalibration, CameraIntrinsics, ColorImage, DepthImage, Observation

WIDTH, HEIGHT = 640, 480
TABLE_M = 0.6
INTRINSICS = CameraIntrinsics(width=WIDTH, height=HEIGHT, fx=600.0, fy=600.0, cx=319.5, cy=239.5)

Draw = Callable[[npt.NDArray[np.uint8]], None]


@dataclass(frozen=True)
class Prism:
    """One drawn object: ``draw(canvas)`` paints 1 where the object is."""

    draw: Draw
    height_m: float
    color: tuple[int, int, int]


def mask_of(draw: Draw) -> npt.NDArray[np.bool_]:
    canvas = np.zeros((HEIGHT, WIDTH), dtype=np.uint8)
    draw(canvas)
    return canvas > 0


def table_rgb(seed: int) -> npt.NDArray[np.uint8]:
    rng = np.random.default_rng(seed)
    grain = cv2.resize(rng.standard_normal((12, 160)).astype(np.float32), (WIDTH, HEIGHT))
    base = np.array([150.0, 105.0, 65.0], dtype=np.float32)
    img = base[None, None, :] * (1.0 + 0.08 * grain[:, :, None])
    img += rng.normal(0.0, 2.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def draw_scene(
    prisms: Sequence[Prism],
    *,
    seed: int = 0,
    noise_m: float = 0.0005,
    hole_fraction: float = 0.0,
    background: bool = True,
) -> tuple[Observation, list[npt.NDArray[np.bool_]]]:
    """The observation of ``prisms`` (later ones on top) and each one's visible mask."""
    rng = np.random.default_rng(seed + 1)
    plate = table_rgb(seed)
    rgb = plate.copy()
    depth_m = np.full((HEIGHT, WIDTH), TABLE_M, dtype=np.float32)
    owner = np.zeros((HEIGHT, WIDTH), dtype=np.int32)
    for i, prism in enumerate(prisms, start=1):
        mask = mask_of(prism.draw)
        rgb[mask] = np.array(prism.color, dtype=np.uint8)
        depth_m[mask] = np.float32(TABLE_M - prism.height_m)
        owner[mask] = i
    depth_m = depth_m + rng.normal(0.0, noise_m, depth_m.shape).astype(np.float32)
    raw = np.round(depth_m * 1000.0).astype(np.uint16)
    if hole_fraction > 0:
        raw[rng.random(raw.shape) < hole_fraction] = 0
    calib = CameraCalibration(color=INTRINSICS, depth=INTRINSICS)
    obs = Observation(
        color=ColorImage(stamp_ns=1_000, pixels=rgb),
        depth=DepthImage(stamp_ns=1_000, raw=raw),
        calibration=calib,
        background=ColorImage(stamp_ns=0, pixels=plate) if background else None,
    )
    return obs, [owner == i for i in range(1, len(prisms) + 1)]


def rect(cx: float, cy: float, length: float, width: float, angle_deg: float) -> Draw:
    def draw(canvas: npt.NDArray[np.uint8]) -> None:
        box = cv2.boxPoints(((cx, cy), (length, width), angle_deg))
        cv2.fillPoly(canvas, [np.round(box).astype(np.int32)], 1)

    return draw


def disc(cx: int, cy: int, radius: int, hole: int = 0) -> Draw:
    def draw(canvas: npt.NDArray[np.uint8]) -> None:
        cv2.circle(canvas, (cx, cy), radius, 1, -1)
        if hole:
            cv2.circle(canvas, (cx, cy), hole, 0, -1)

    return draw


def union(*draws: Draw) -> Draw:
    def draw(canvas: npt.NDArray[np.uint8]) -> None:
        for d in draws:
            d(canvas)

    return draw


def iou(a: npt.NDArray[np.bool_], b: npt.NDArray[np.bool_]) -> float:
    union_px = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b)) / union_px if union_px else 0.0
