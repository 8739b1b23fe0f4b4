"""refine.morphology: background-plate matting, binarisation and morphology (seed 000 eqs. 1-7).

With a background plate ``B`` (an image of the empty table), seed 000 eq. 1 writes the
frame as ``I = α·F + (1 − α)·B``. Taking every object colour ``F`` to differ from the plate
by at least ``matte_full_difference`` grey levels, ``α = min(1, ‖I − B‖ / matte_full_difference)``;
the matte is binarised at ``alpha_threshold`` and limited to the mask grown by
``matte_margin_px`` (so a matte repairs an edge, never invents an object). Then, in order:
erosion (eq. 4), dilation (eq. 5), opening (eq. 6) and closing (eq. 7), each skipped at
size 0. A mask only grows into pixels no other instance claimed, so masks stay disjoint,
and only its largest connected part is kept when ``keep_largest``. Instance ids, classes
and scores are kept; boxes follow the masks. A mask the refinement would empty is kept
as it came.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError
from grasplog.pipeline.masks import bbox_of_mask, crop_box, replace_masks, tight_box_within
from grasplog.pipeline.pieces import plate_distance
from grasplog.pipeline.registry import StageContext, register
from grasplog.types import BoolMask, DetectionArray, Observation

__all__ = ["MorphologyRefineConfig", "MorphologyRefiner", "background_alpha", "refine_mask"]

KernelShape = Literal["ellipse", "rect", "cross"]

_SHAPES = {"ellipse": cv2.MORPH_ELLIPSE, "rect": cv2.MORPH_RECT, "cross": cv2.MORPH_CROSS}


@dataclass(frozen=True)
class MorphologyRefineConfig:
    """Matting and morphology parameters (kernel sizes in px; 0 skips an operation)."""

    matting: bool = True
    """Matte against the background plate when the observation has one."""
    matte_full_difference: float = 40.0
    """Colour distance to the plate (RGB grey levels) at which alpha reaches 1."""
    alpha_threshold: float = 0.5
    """Binarisation threshold of the matte's alpha."""
    matte_margin_px: int = 6
    """The matte may add pixels up to this far outside the mask (px)."""
    erode_px: int = 0
    """Erosion kernel size (eq. 4), px; 0 = none."""
    dilate_px: int = 0
    """Dilation kernel size (eq. 5), px; 0 = none."""
    kernel_px: int = 5
    """Opening (eq. 6) and closing (eq. 7) kernel size, px; 0 = neither."""
    open: bool = True
    """Apply the opening (removes specks and thin bridges)."""
    close: bool = True
    """Apply the closing (fills cracks and pinholes)."""
    kernel_shape: KernelShape = "ellipse"
    """Structuring element: ellipse, rect or cross."""
    keep_largest: bool = True
    """Keep only the largest connected part of each mask."""

    def validate(self) -> None:
        """Refuse negative kernels and thresholds outside (0, 1)."""
        bad = [
            name
            for name, ok in (
                ("matte_full_difference", self.matte_full_difference > 0),
                ("alpha_threshold", 0 < self.alpha_threshold < 1),
                ("matte_margin_px", self.matte_margin_px >= 0),
                ("erode_px", self.erode_px >= 0),
                ("dilate_px", self.dilate_px >= 0),
                ("kernel_px", self.kernel_px >= 0),
            )
            if not ok
        ]
        if bad:
            msg = f"refine (morphology) parameter(s) out of range: {', '.join(bad)}; see `grasplog config`"
            raise ConfigError(msg)


def background_alpha(
    image_rgb: npt.NDArray[np.uint8], background_rgb: npt.NDArray[np.uint8], *, full_difference: float
) -> npt.NDArray[np.float32]:
    """Seed 000 eq. 1 solved for α: ``min(1, ‖I − B‖ / full_difference)`` per pixel, float32.

    The distance is :func:`grasplog.pipeline.pieces.plate_distance` (squares of 8-bit
    differences are exact in float32): the same values as float arithmetic on the
    difference, without float copies of both images.
    """
    return _alpha(plate_distance(image_rgb, background_rgb), full_difference)


def _alpha(distance: npt.NDArray[np.float32], full_difference: float) -> npt.NDArray[np.float32]:
    """``min(1, distance / full_difference)`` in float32."""
    return np.asarray(np.minimum(distance / np.float32(full_difference), np.float32(1.0)), dtype=np.float32)


@functools.lru_cache(maxsize=16)
def _kernel(size: int, shape: KernelShape) -> npt.NDArray[np.uint8]:
    """The structuring element (read-only, shared between calls)."""
    kernel = np.asarray(cv2.getStructuringElement(_SHAPES[shape], (size, size)), dtype=np.uint8)
    kernel.setflags(write=False)
    return kernel


def refine_mask(mask_u8: npt.NDArray[np.uint8], config: MorphologyRefineConfig) -> npt.NDArray[np.uint8]:
    """Erosion, dilation, opening, closing (eqs. 4-7) and the largest part, on a 0/1 mask."""
    out: npt.NDArray[np.uint8] = mask_u8
    if config.erode_px > 0:
        out = np.asarray(cv2.erode(out, _kernel(config.erode_px, config.kernel_shape)), dtype=np.uint8)
    if config.dilate_px > 0:
        out = np.asarray(cv2.dilate(out, _kernel(config.dilate_px, config.kernel_shape)), dtype=np.uint8)
    if config.kernel_px > 0:
        k = _kernel(config.kernel_px, config.kernel_shape)
        if config.open:
            out = np.asarray(cv2.morphologyEx(out, cv2.MORPH_OPEN, k), dtype=np.uint8)
        if config.close:
            out = np.asarray(cv2.morphologyEx(out, cv2.MORPH_CLOSE, k), dtype=np.uint8)
    if config.keep_largest and np.any(out):
        n, labels, stats, _ = cv2.connectedComponentsWithStats(out, connectivity=8)
        if n > 2:
            largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            out = (labels == largest).astype(np.uint8)
    return np.asarray(out, dtype=np.uint8)


@register("refine", "morphology", MorphologyRefineConfig)
class MorphologyRefiner:
    """Background matting, binarisation and morphology (seed 000 eqs. 1-7)."""

    def __init__(self, config: MorphologyRefineConfig, context: StageContext) -> None:
        self.config = config
        self.context = context

    def __call__(self, observation: Observation, detections: DetectionArray) -> DetectionArray:
        """The detections with refined masks; ids, classes and scores unchanged."""
        cfg = self.config
        width, height = detections.width, detections.height
        # Every mask is handled inside its box (found within the detection's box when that
        # holds it): only the full-frame outputs are frame-sized.
        boxes = [tight_box_within(det.mask, det.bbox_px) for det in detections.detections]
        claimed = np.zeros((height, width), dtype=np.int32)
        for det, (bx0, by0, bx1, by1) in zip(detections.detections, boxes, strict=True):
            claimed[by0:by1, bx0:bx1][det.mask[by0:by1, bx0:bx1]] = det.instance_id
        taken = np.zeros((height, width), dtype=np.bool_)
        image = observation.color.rgb()
        plate = observation.background
        use_matte = (
            cfg.matting
            and plate is not None
            and plate.pixels.shape == observation.color.pixels.shape
            and image.shape[:2] == (height, width)
        )
        plate_rgb = plate.rgb() if use_matte and plate is not None else None
        grow = max(cfg.dilate_px, cfg.kernel_px, cfg.matte_margin_px if use_matte else 0) + 2
        masks: list[BoolMask] = []
        out_boxes: list[tuple[int, int, int, int]] = []
        for det, box in zip(detections.detections, boxes, strict=True):
            bx0, by0, bx1, by1 = box
            if bx1 <= bx0:
                masks.append(det.mask)
                out_boxes.append(box)
                continue
            taken[by0:by1, bx0:bx1] |= det.mask[by0:by1, bx0:bx1]
            x0, y0, x1, y1 = crop_box(box, margin_px=grow, width=width, height=height)
            mask_crop = det.mask[y0:y1, x0:x1]
            sub = mask_crop.astype(np.uint8)
            claimed_crop = claimed[y0:y1, x0:x1]
            free = (claimed_crop == 0) | (claimed_crop == det.instance_id)
            free &= ~taken[y0:y1, x0:x1] | mask_crop
            if plate_rgb is not None:
                alpha = background_alpha(
                    image[y0:y1, x0:x1], plate_rgb[y0:y1, x0:x1], full_difference=cfg.matte_full_difference
                )
                near = cv2.dilate(sub, _kernel(2 * cfg.matte_margin_px + 1, "ellipse")) > 0
                matte = (alpha >= np.float32(cfg.alpha_threshold)) & near & free
                if np.count_nonzero(matte) >= 0.5 * np.count_nonzero(sub):
                    sub = matte.astype(np.uint8)
            refined = refine_mask(np.ascontiguousarray(sub), cfg).astype(np.bool_) & free
            rx0, ry0, rx1, ry1 = bbox_of_mask(refined)
            if rx1 <= rx0:
                masks.append(det.mask)
                out_boxes.append(box)
                continue
            full = np.zeros((height, width), dtype=np.bool_)
            full[y0:y1, x0:x1] = refined
            # What this instance took is no longer free for the next ones.
            taken[y0:y1, x0:x1] |= refined
            masks.append(full)
            out_boxes.append((x0 + rx0, y0 + ry0, x0 + rx1, y0 + ry1))
        return replace_masks(detections, masks, boxes=out_boxes)
