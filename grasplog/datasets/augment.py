"""Data augmentation of labelled images (seed 000 §II.A), labels kept consistent.

Seed 000 grows its training set by rotation, scale, brightness, sharpening, noise and
flips, and by replacing the background of an object photo through compositing,
I = αF + (1 − α)B (its eq. 1). Every function here takes a :class:`LabeledImage` (the
colour image, its instance-id mask, optional depth registered to the colour pixels,
and grasp rectangles) and returns a new one whose masks and grasp rectangles are
transformed with the pixels: a geometric transform maps each rectangle's centre
through the same affine map and its closing axis and widths through its linear part.
Randomness only comes from the ``rng`` a caller passes in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.synthetic import GraspRect, Scene
from grasplog.errors import DatasetError
from grasplog.types import Category, FloatArray, Subcategory, UInt8Image, UInt16Image, normalize_angle_rad

__all__ = [
    "AugmentConfig",
    "LabeledGrasp",
    "LabeledImage",
    "add_noise",
    "adjust_brightness",
    "affine",
    "composite",
    "flip",
    "from_scene",
    "random_augment",
    "replace_background",
    "rotate",
    "scale",
    "sharpen",
]


@dataclass(frozen=True, slots=True)
class LabeledGrasp:
    """A grasp rectangle of one instance."""

    instance_id: int
    rect: GraspRect


@dataclass(frozen=True, slots=True, eq=False)
class LabeledImage:
    """A training sample: pixels and their labels in one image frame.

    Attributes:
        rgb: H×W×3 uint8 colour.
        instance_ids: H×W uint16, 0 = background, k = instance k.
        grasps: Grasp rectangles by instance.
        classes: ``(instance_id, kind, category, subcategory)`` of every instance.
        depth_m: Depth registered to the colour pixels (float32 m, 0 = missing), or None.
        alpha: Foreground matte in [0, 1] (float32), or None (then the instance mask).
    """

    rgb: UInt8Image
    instance_ids: UInt16Image
    grasps: tuple[LabeledGrasp, ...] = ()
    classes: tuple[tuple[int, str, Category, Subcategory], ...] = ()
    depth_m: npt.NDArray[np.float32] | None = None
    alpha: npt.NDArray[np.float32] | None = None

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    def mask(self, instance_id: int) -> npt.NDArray[np.bool_]:
        """The visible mask of one instance."""
        return np.asarray(self.instance_ids == instance_id)


def from_scene(scene: Scene, *, depth: str = "clean") -> LabeledImage:
    """A :class:`LabeledImage` of a rendered scene; ``depth`` is ``clean``, ``measured`` or ``none``.

    Measured depth is resampled from the depth stream into colour pixels through the
    calibration's colour → depth affine (nearest pixel).
    """
    if depth not in ("clean", "measured", "none"):
        message = f"expected depth 'clean', 'measured' or 'none', got {depth!r}; pass one of those"
        raise DatasetError(message)
    depth_m: npt.NDArray[np.float32] | None = None
    if depth == "clean":
        depth_m = scene.clean_depth_m
    elif depth == "measured" and scene.observation.depth is not None:
        A = scene.observation.calibration.color_to_depth
        h, w = scene.instance_ids.shape
        warped = cv2.warpAffine(
            scene.observation.depth.depth_m(),
            A,
            (w, h),
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
            borderValue=0.0,
        )
        depth_m = np.asarray(warped, dtype=np.float32)
    grasps = tuple(LabeledGrasp(t.instance_id, g) for t in scene.truth for g in t.grasps)
    classes = tuple((t.instance_id, t.kind, t.category, t.subcategory) for t in scene.truth)
    return LabeledImage(
        rgb=scene.observation.color.rgb(),
        instance_ids=scene.instance_ids,
        grasps=grasps,
        classes=classes,
        depth_m=depth_m,
    )


# --------------------------------------------------------------------------- geometry


def _map_rect(rect: GraspRect, M: FloatArray) -> GraspRect:
    L = M[:, :2]
    center = L @ np.array(rect.center_px) + M[:, 2]
    axis = np.array([math.cos(rect.angle_rad), math.sin(rect.angle_rad)])
    across = np.array([-axis[1], axis[0]])
    axis_out = L @ axis
    return replace(
        rect,
        center_px=(float(center[0]), float(center[1])),
        angle_rad=normalize_angle_rad(math.atan2(axis_out[1], axis_out[0])),
        width_px=rect.width_px * float(np.linalg.norm(axis_out)),
        jaw_px=rect.jaw_px * float(np.linalg.norm(L @ across)),
    )


def affine(sample: LabeledImage, M: FloatArray, *, border: str = "reflect") -> LabeledImage:
    """Apply the 2×3 pixel map ``M`` (source → destination) to pixels, masks and grasps.

    Colour is resampled bilinearly (``border`` ``reflect`` or ``black``); masks, depth
    and matte by nearest pixel with empty borders. Grasps whose centre leaves the image
    or whose instance disappears are dropped, as are the classes of vanished instances.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (2, 3) or not np.all(np.isfinite(M)):
        message = f"expected a finite 2×3 affine matrix, got shape {M.shape}; pass cv2-style [[a, b, tx], [c, d, ty]]"
        raise DatasetError(message)
    size = (sample.width, sample.height)
    mode = cv2.BORDER_REFLECT_101 if border == "reflect" else cv2.BORDER_CONSTANT
    rgb = np.asarray(
        cv2.warpAffine(sample.rgb, M, size, flags=cv2.INTER_LINEAR, borderMode=mode), dtype=np.uint8
    )
    nearest = {"flags": cv2.INTER_NEAREST, "borderMode": cv2.BORDER_CONSTANT, "borderValue": 0}
    ids = np.asarray(cv2.warpAffine(sample.instance_ids, M, size, **nearest), dtype=np.uint16)  # type: ignore[call-overload]
    depth = None
    if sample.depth_m is not None:
        depth = np.asarray(cv2.warpAffine(sample.depth_m, M, size, **nearest), dtype=np.float32)  # type: ignore[call-overload]
    alpha = None
    if sample.alpha is not None:
        alpha = np.asarray(
            cv2.warpAffine(sample.alpha, M, size, flags=cv2.INTER_LINEAR, borderValue=0.0), dtype=np.float32
        )
    present = set(np.unique(ids).tolist())
    grasps = []
    for g in sample.grasps:
        rect = _map_rect(g.rect, M)
        u, v = rect.center_px
        if g.instance_id in present and 0 <= u <= sample.width - 1 and 0 <= v <= sample.height - 1:
            grasps.append(LabeledGrasp(g.instance_id, rect))
    classes = tuple(c for c in sample.classes if c[0] in present)
    return LabeledImage(rgb, ids, tuple(grasps), classes, depth, alpha)


def rotate(
    sample: LabeledImage,
    *,
    angle_rad: float,
    center_px: tuple[float, float] | None = None,
    factor: float = 1.0,
) -> LabeledImage:
    """Rotate by ``angle_rad`` from +u towards +v (clockwise on screen) about ``center_px``, scaling by ``factor``."""
    cu, cv_ = center_px if center_px is not None else ((sample.width - 1) / 2, (sample.height - 1) / 2)
    c, s = math.cos(angle_rad) * factor, math.sin(angle_rad) * factor
    M = np.array([[c, -s, cu - c * cu + s * cv_], [s, c, cv_ - s * cu - c * cv_]])
    return affine(sample, M)


def scale(sample: LabeledImage, *, factor: float) -> LabeledImage:
    """Zoom about the image centre by ``factor`` (> 1 magnifies), same image size."""
    if not (math.isfinite(factor) and factor > 0):
        message = f"expected a positive scale factor, got {factor}; pass e.g. 0.8 or 1.25"
        raise DatasetError(message)
    return rotate(sample, angle_rad=0.0, factor=factor)


def flip(sample: LabeledImage, *, horizontal: bool = True) -> LabeledImage:
    """Mirror left-right (``horizontal``) or top-bottom."""
    if horizontal:
        M = np.array([[-1.0, 0.0, sample.width - 1.0], [0.0, 1.0, 0.0]])
    else:
        M = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, sample.height - 1.0]])
    return affine(sample, M)


# --------------------------------------------------------------------------- photometric


def adjust_brightness(sample: LabeledImage, *, gain: float, offset: float = 0.0) -> LabeledImage:
    """I' = gain · I + offset (8-bit levels), saturated."""
    rgb = cv2.convertScaleAbs(sample.rgb.astype(np.float32) * np.float32(gain) + np.float32(offset))
    return replace(sample, rgb=np.asarray(rgb, dtype=np.uint8))


def sharpen(sample: LabeledImage, *, amount: float = 1.0, sigma_px: float = 1.5) -> LabeledImage:
    """Unsharp mask: I' = I + amount · (I − G_σ * I)."""
    blurred = cv2.GaussianBlur(sample.rgb, (0, 0), sigma_px)
    rgb = cv2.addWeighted(sample.rgb, 1.0 + amount, blurred, -amount, 0.0)
    return replace(sample, rgb=np.asarray(rgb, dtype=np.uint8))


def add_noise(sample: LabeledImage, *, sigma: float, rng: np.random.Generator) -> LabeledImage:
    """Add zero-mean Gaussian noise of ``sigma`` 8-bit levels."""
    noise = rng.standard_normal(sample.rgb.shape, dtype=np.float32) * np.float32(sigma)
    rgb = np.clip(sample.rgb.astype(np.float32) + noise + 0.5, 0, 255).astype(np.uint8)
    return replace(sample, rgb=rgb)


def composite(
    foreground: UInt8Image, background: UInt8Image, alpha: npt.NDArray[np.float32] | npt.NDArray[np.bool_]
) -> UInt8Image:
    """I = αF + (1 − α)B (seed 000 eq. 1), per pixel, α in [0, 1]."""
    if foreground.shape != background.shape or alpha.shape != foreground.shape[:2]:
        message = (
            f"expected foreground, background and alpha of one size, got {foreground.shape}, "
            f"{background.shape} and {alpha.shape}; resize the background first"
        )
        raise DatasetError(message)
    a = alpha.astype(np.float32)[:, :, None]
    out = a * foreground.astype(np.float32) + (1.0 - a) * background.astype(np.float32)
    return np.asarray(np.clip(out + 0.5, 0, 255).astype(np.uint8), dtype=np.uint8)


def replace_background(
    sample: LabeledImage, background_rgb: UInt8Image, *, feather_px: float = 0.8
) -> LabeledImage:
    """Put the objects on another background by compositing (seed 000 eq. 1).

    α is the sample's matte, or its instance mask softened by ``feather_px`` at the
    edges. A background of another size is resized to the sample's.
    """
    if background_rgb.ndim != 3 or background_rgb.shape[2] != 3:
        message = f"expected an H×W×3 background, got shape {background_rgb.shape}; pass an RGB image"
        raise DatasetError(message)
    bg = background_rgb
    if bg.shape[:2] != sample.rgb.shape[:2]:
        bg = np.asarray(
            cv2.resize(bg, (sample.width, sample.height), interpolation=cv2.INTER_AREA), dtype=np.uint8
        )
    if sample.alpha is not None:
        alpha = sample.alpha
    else:
        alpha = (sample.instance_ids > 0).astype(np.float32)
        if feather_px > 0:
            soft = np.asarray(cv2.GaussianBlur(alpha, (0, 0), feather_px), dtype=np.float32)
            alpha = np.maximum(alpha, soft)  # never eat into an object's own pixels
    return replace(sample, rgb=composite(sample.rgb, bg, alpha))


# --------------------------------------------------------------------------- random


@dataclass(frozen=True, slots=True)
class AugmentConfig:
    """Ranges of :func:`random_augment` (seed 000 §II.A's six effects plus backgrounds).

    Each effect is applied with its probability ``p_*``; angles in radians.
    """

    p_rotate: float = 0.7
    max_rotation_rad: float = math.pi
    p_scale: float = 0.5
    scale_range: tuple[float, float] = (0.8, 1.25)
    p_brightness: float = 0.7
    gain_range: tuple[float, float] = (0.6, 1.4)
    offset_range: tuple[float, float] = (-20.0, 20.0)
    p_sharpen: float = 0.3
    sharpen_range: tuple[float, float] = (0.3, 1.5)
    p_noise: float = 0.5
    noise_sigma_range: tuple[float, float] = (1.0, 10.0)
    p_flip: float = 0.5
    p_background: float = 0.0


def random_augment(
    sample: LabeledImage,
    *,
    rng: np.random.Generator,
    config: AugmentConfig | None = None,
    backgrounds: tuple[UInt8Image, ...] = (),
) -> LabeledImage:
    """A random combination of the effects (geometry first, then background, then photometry)."""
    cfg = config if config is not None else AugmentConfig()
    out = sample
    if rng.random() < cfg.p_flip:
        out = flip(out, horizontal=bool(rng.random() < 0.5))
    angle = (
        float(rng.uniform(-cfg.max_rotation_rad, cfg.max_rotation_rad))
        if rng.random() < cfg.p_rotate
        else 0.0
    )
    factor = float(rng.uniform(*cfg.scale_range)) if rng.random() < cfg.p_scale else 1.0
    if angle != 0.0 or factor != 1.0:
        out = rotate(out, angle_rad=angle, factor=factor)
    if backgrounds and rng.random() < cfg.p_background:
        out = replace_background(out, backgrounds[int(rng.integers(len(backgrounds)))])
    if rng.random() < cfg.p_brightness:
        out = adjust_brightness(
            out, gain=float(rng.uniform(*cfg.gain_range)), offset=float(rng.uniform(*cfg.offset_range))
        )
    if rng.random() < cfg.p_sharpen:
        out = sharpen(out, amount=float(rng.uniform(*cfg.sharpen_range)))
    if rng.random() < cfg.p_noise:
        out = add_noise(out, sigma=float(rng.uniform(*cfg.noise_sigma_range)), rng=rng)
    return out
