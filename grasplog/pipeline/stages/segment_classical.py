"""segment.classical: instance masks from depth and colour, no model.

The frame is sampled every ``step`` pixels (``work_width_px`` wide). On that grid:

1. the table plane is fitted to the depth (RANSAC, local seeded generator, least squares);
2. what stands higher than ``height_threshold_mm`` above it is foreground; with
   ``color_foreground`` a pixel lying on the plane whose colour is rare on the table
   (a knife blade, a washer) is foreground too;
3. depth discontinuities between neighbours (``depth_jump_mm``) are cut, so that a stacked
   object separates from the one below it; connected pieces are the first instances; a
   piece enclosed by a higher one (the inside of a mug seen over its rim) joins it;
4. each piece whose distance transform has several cores (touching objects with a neck)
   is split by a watershed on the distance transform seeded by those cores;
5. pixels with no depth whose colour is rare on the table are filled into the adjacent
   instance (the depth shadow beside an object);
6. with ``crowd_split`` (default): a fragment joins one object only, not every level
   neighbour (no chains across a stack); the colour bands of one lying bottle (cap,
   label, body) join when together they fill one rotated rectangle end to end; an
   optional cut along steep height slopes (``height_slope_mm`` > 0, off by default);
7. each instance is upsampled to the full frame within its box.

Instances are numbered 1..n by box top-left. The score is ``0.5 + 0.5 ×`` the share of
the mask that is measured above the table (depth support).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError
from grasplog.pipeline import frame_cache
from grasplog.pipeline.crowd import join_bands, split_by_height_edges
from grasplog.pipeline.masks import (
    bbox_of_mask,
    box_holds,
    label_boxes,
    merge_windows,
    ordered_detections,
    upsample_label_box,
)
from grasplog.pipeline.pieces import (
    depth_cuts,
    drop_small,
    gap_cuts,
    keep_contrasting,
    merge_pieces,
    plate_foreground,
    propagate,
    split_by_cores,
    table_color_rare,
)
from grasplog.pipeline.registry import StageContext, register
from grasplog.pipeline.table import DEFAULT_PLANE_FIT, PLANE_STAGE_INDEX
from grasplog.pipeline.tableplane import TablePlane, fit_table_plane, pixel_rays, plane_heights_m
from grasplog.types import Detection, DetectionArray, Observation

__all__ = [
    "ClassicalSegmentConfig",
    "ClassicalSegmenter",
    "TableSegmentation",
    "segment_table_scene",
    "work_step",
]

I32 = npt.NDArray[np.int32]
F32 = npt.NDArray[np.float32]
Mask = npt.NDArray[np.bool_]

#: Stage index of segment in the chain; the RANSAC generator is ``default_rng((seed, 0))``.
_STAGE_INDEX = PLANE_STAGE_INDEX
#: Margin (work px) around the foreground's box in which depth and colour cuts are found.
_CUT_MARGIN_PX = 8


@dataclass(frozen=True)
class ClassicalSegmentConfig:
    """Parameters of the model-free segmenter (lengths in mm at the table, sizes in px)."""

    work_width_px: int = DEFAULT_PLANE_FIT.work_width_px
    """Width the segmenter works at (px); the frame is sampled every round(width / this) px."""
    height_threshold_mm: float = 5.0
    """Minimum height above the table plane of an object pixel (mm)."""
    max_height_mm: float = 600.0
    """Pixels higher than this above the table are not objects (mm)."""
    plane_inlier_mm: float = DEFAULT_PLANE_FIT.inlier_mm
    """RANSAC inlier distance of the table plane (mm)."""
    ransac_iterations: int = DEFAULT_PLANE_FIT.iterations
    """RANSAC plane hypotheses per frame."""
    ransac_samples: int = DEFAULT_PLANE_FIT.samples
    """Depth points sampled for RANSAC (scored against every hypothesis)."""
    plane_refine_points: int = DEFAULT_PLANE_FIT.refine_points
    """At most about this many depth points (a regular subsample) refine the plane by least squares."""
    depth_jump_mm: float = 12.0
    """A depth step larger than this between neighbouring work pixels separates objects (mm)."""
    depth_jump_rel: float = 0.02
    """... or larger than this fraction of the depth, whichever is larger."""
    use_background: bool = True
    """With a background plate, pixels differing from it in colour are object pixels."""
    plate_threshold: float = 50.0
    """Colour distance to the plate (RGB levels, 3×3 mean) above which a pixel is an object's."""
    flat_height_mm: float = 2.5
    """Thin objects: the locally averaged height must exceed this (mm) ..."""
    flat_min_contrast: float = 20.0
    """... and a thin piece's mean colour must differ from its surroundings by this (CIELAB ΔE)."""
    flat_smooth_px: int = 10
    """Averaging window of the height for thin objects (full-res px)."""
    table_color_share: float = 0.0005
    """A colour bin holding less than this share of the table's pixels is 'not table'."""
    hole_fill_px: int = 24
    """Fill missing depth by colour up to this distance from an instance (full-res px)."""
    min_area_px: int = 150
    """Smallest instance kept (full-res px)."""
    core_fraction: float = 0.5
    """A distance-transform core is where the distance is at least this fraction of the peak."""
    min_core_px: float = 6.0
    """A core must be at least this far from the instance's edge to seed a split (full-res px)."""
    split_neck_ratio: float = 0.45
    """A split needs a neck narrower than this fraction of the part's own width."""
    split_min_part: float = 0.25
    """A split part must hold at least this share of the piece it was cut from."""
    merge_enclosed_fraction: float = 0.7
    """A piece whose rim is at least this share of one other piece joins it."""
    merge_end_contact: float = 1.3
    """Level neighbours join when their border is 0.6-this × the narrower one's width (end to end)."""
    color_edges: bool = True
    """Cut pieces along colour edges too (objects meeting without a depth step)."""
    canny_low: int = 60
    """Lower Canny threshold of the colour edges (grey levels)."""
    canny_high: int = 150
    """Upper Canny threshold of the colour edges (grey levels)."""
    merge_fragment_fraction: float = 0.35
    """A piece at most this share of its neighbour's size joins it when their heights agree at the border."""
    merge_color_delta: float = 8.0
    """Neighbouring pieces whose mean colours differ by less than this join (CIELAB ΔE; 0 = never)."""
    max_instances: int = 64
    """At most this many instances (the largest are kept)."""
    height_slope_mm: float = 0.0
    """With ``crowd_split``: a height slope steeper than this (mm per work pixel) cuts a piece (0 = no cut)."""
    crowd_min_part: float = 0.08
    """With ``crowd_split``: a part cut off by slopes must hold this share of its piece."""
    merge_band_fill: float = 0.72
    """With ``crowd_split``: level neighbours filling this share of their joint rotated rectangle,
    meeting across its short side, join (the bands of one lying bottle)."""
    crowd_split: bool = True
    """Crowd handling: a fragment joins one object only, a lying bottle's colour bands join, and the
    optional slope cut (False = the first version, the benchmark's baseline)."""

    def validate(self) -> None:
        """Refuse values no frame could work with."""
        checks = [
            ("work_width_px", self.work_width_px >= 16),
            ("height_threshold_mm", self.height_threshold_mm > 0),
            ("max_height_mm", self.max_height_mm > self.height_threshold_mm),
            ("plane_inlier_mm", self.plane_inlier_mm > 0),
            ("ransac_iterations", self.ransac_iterations >= 1),
            ("ransac_samples", self.ransac_samples >= 3),
            ("plane_refine_points", self.plane_refine_points >= 3),
            ("depth_jump_mm", self.depth_jump_mm > 0),
            ("depth_jump_rel", self.depth_jump_rel >= 0),
            ("plate_threshold", self.plate_threshold > 0),
            ("flat_height_mm", 0 < self.flat_height_mm <= self.height_threshold_mm),
            ("flat_min_contrast", self.flat_min_contrast >= 0),
            ("flat_smooth_px", self.flat_smooth_px >= 1),
            ("table_color_share", 0 <= self.table_color_share < 1),
            ("hole_fill_px", self.hole_fill_px >= 0),
            ("min_area_px", self.min_area_px >= 1),
            ("core_fraction", 0 < self.core_fraction < 1),
            ("min_core_px", self.min_core_px >= 0),
            ("split_min_part", 0 < self.split_min_part < 0.5),
            ("split_neck_ratio", 0 < self.split_neck_ratio <= 1),
            ("merge_enclosed_fraction", 0 < self.merge_enclosed_fraction <= 1),
            ("merge_color_delta", self.merge_color_delta >= 0),
            ("merge_fragment_fraction", 0 <= self.merge_fragment_fraction <= 1),
            ("canny_low", 0 <= self.canny_low <= self.canny_high),
            ("max_instances", self.max_instances >= 1),
            ("height_slope_mm", self.height_slope_mm >= 0),
            ("crowd_min_part", 0 <= self.crowd_min_part < 0.5),
            ("merge_band_fill", 0 < self.merge_band_fill <= 1),
        ]
        bad = [name for name, ok in checks if not ok]
        if bad:
            msg = f"segment (classical) parameter(s) out of range: {', '.join(bad)}; see `grasplog config` for their meaning"
            raise ConfigError(msg)


@dataclass(frozen=True, slots=True, eq=False)
class TableSegmentation:
    """The work-grid result: labels (0 = none), heights (m, NaN = no depth), the plane, the step."""

    labels: I32
    heights_m: F32
    plane: TablePlane | None
    step: int


def _every_step_px(image: npt.NDArray[np.uint8], step: int) -> npt.NDArray[np.uint8]:
    """``image[::step, ::step]`` as a contiguous array.

    When ``step`` divides both sides, nearest-neighbour resizing picks exactly those
    pixels (source x = step·x) and is several times faster than a strided copy.
    """
    height, width = image.shape[:2]
    if step > 1 and height % step == 0 and width % step == 0:
        return np.asarray(
            cv2.resize(image, (width // step, height // step), interpolation=cv2.INTER_NEAREST),
            dtype=np.uint8,
        )
    return np.ascontiguousarray(image[::step, ::step])


def work_step(width: int, config: ClassicalSegmentConfig) -> int:
    """The sampling step of the work grid for a frame ``width`` px wide."""
    return max(1, round(width / config.work_width_px))


def segment_table_scene(
    color_rgb: npt.NDArray[np.uint8],
    depth_m: F32,
    *,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    config: ClassicalSegmentConfig,
    seed: int,
    background_rgb: npt.NDArray[np.uint8] | None = None,
    plane: TablePlane | Literal["fit"] | None = "fit",
) -> TableSegmentation:
    """Labels on the work grid of a colour frame and its depth in colour pixels (m, 0 = missing).

    ``depth_m`` is either full size (H×W like ``color_rgb``) or already sampled on the
    work grid (every :func:`work_step`-th pixel). ``background_rgb`` is the background
    plate (the empty table, same size as the colour), or None. ``plane`` is the table
    plane when the caller already fitted it the way step 1 does (same grid, rays, seed
    and parameters: :func:`grasplog.pipeline.frame_cache.work_grid_plane`), or ``"fit"``.
    """
    from grasplog.types import CameraIntrinsics

    height, width = color_rgb.shape[:2]
    step = work_step(width, config)
    z = np.ascontiguousarray(depth_m if depth_m.shape != (height, width) else depth_m[::step, ::step])
    color = _every_step_px(color_rgb, step)
    plate = None
    if background_rgb is not None and config.use_background and background_rgb.shape == color_rgb.shape:
        plate = _every_step_px(background_rgb, step)
    intr = CameraIntrinsics(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)
    ray_x, ray_y = pixel_rays(intr, height=height, width=width, step=step)
    if isinstance(plane, str):  # "fit"
        plane = fit_table_plane(
            z,
            ray_x,
            ray_y,
            rng=np.random.default_rng((seed, _STAGE_INDEX)),
            iterations=config.ransac_iterations,
            inlier_m=config.plane_inlier_mm / 1000.0,
            max_samples=config.ransac_samples,
            max_refine_points=config.plane_refine_points,
        )
    empty = np.zeros(z.shape, dtype=np.int32)
    if plane is None:
        return TableSegmentation(
            labels=empty, heights_m=np.full(z.shape, np.nan, np.float32), plane=None, step=step
        )
    h = plane_heights_m(z, ray_x, ray_y, plane)
    valid = np.isfinite(h)
    h0 = np.where(valid, h, np.float32(0.0))
    max_h = config.max_height_mm / 1000.0
    high = valid & (h0 > config.height_threshold_mm / 1000.0) & (h0 < max_h)
    # Thin objects: the height averaged over valid neighbours, so noise and quantisation cancel.
    win = max(1, round(config.flat_smooth_px / step)) | 1
    # Only pixels below the height threshold take part, so tall objects do not bleed.
    flat = valid & ~high & (h0 < max_h)
    flat_f = flat.astype(np.float32)
    mean_h = cv2.blur(h0 * flat_f, (win, win)) / np.maximum(cv2.blur(flat_f, (win, win)), np.float32(1e-3))
    low = flat & (mean_h > config.flat_height_mm / 1000.0)
    table = valid & (np.abs(h0) <= config.plane_inlier_mm / 1000.0) & ~low
    lab = np.asarray(cv2.cvtColor(color, cv2.COLOR_RGB2LAB), dtype=np.uint8)
    rare = table_color_rare(lab, table, config.table_color_share)
    open2 = np.ones((2, 2), np.uint8)
    high_raw = high
    high = cv2.morphologyEx(high.astype(np.uint8), cv2.MORPH_OPEN, open2) > 0
    # Thin candidates beside a tall object must also differ in colour from the table,
    # so that a slightly raised rim of table next to a box does not join the box.
    near_high = cv2.dilate(high.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    if plate is not None:
        # A background plate shows every object, however thin, by its colour difference.
        plate_fg = plate_foreground(color, plate, threshold=config.plate_threshold)
        thin = cv2.morphologyEx(plate_fg.astype(np.uint8), cv2.MORPH_OPEN, open2) > 0
    else:
        thin = cv2.morphologyEx((low & (rare | ~near_high)).astype(np.uint8), cv2.MORPH_OPEN, open2) > 0
    fg = high | thin
    # Cuts only matter on foreground pixels: they are found in the foreground's box grown
    # by _CUT_MARGIN_PX (depth steps and gaps see 2 px around a pixel, so they are exactly
    # those of the whole grid there; a Canny edge chain could only differ by leaving the margin).
    cuts = np.zeros(fg.shape, dtype=np.bool_)
    fx0, fy0, fx1, fy1 = bbox_of_mask(fg)
    if fx1 > fx0:
        rows, cols = fg.shape
        fx0, fy0 = max(0, fx0 - _CUT_MARGIN_PX), max(0, fy0 - _CUT_MARGIN_PX)
        fx1, fy1 = min(cols, fx1 + _CUT_MARGIN_PX), min(rows, fy1 + _CUT_MARGIN_PX)
        z_box = z[fy0:fy1, fx0:fx1]
        box_cuts = depth_cuts(z_box, jump_m=config.depth_jump_mm / 1000.0, jump_rel=config.depth_jump_rel)
        box_cuts |= gap_cuts(
            z_box, jump_m=config.depth_jump_mm / 1000.0, jump_rel=config.depth_jump_rel, window=5
        )
        if config.color_edges:
            # Colour edges part objects that meet without a depth step (bottles side by side);
            # the pieces of one object they cut apart are joined again by merge_pieces.
            box_cuts |= (
                cv2.Canny(np.ascontiguousarray(color[fy0:fy1, fx0:fx1]), config.canny_low, config.canny_high)
                > 0
            )
        cuts[fy0:fy1, fx0:fx1] = box_cuts
    _, cc = cv2.connectedComponents((fg & ~cuts).astype(np.uint8), connectivity=4)
    labels: I32 = np.asarray(cc, dtype=np.int32)
    min_area_work = max(1, config.min_area_px // (step * step))
    labels = drop_small(labels, max(2, min_area_work // 8))
    fill = ~valid & rare
    # Grow into what the opening removed and across thin bands of missing depth, so that
    # the pieces of one object touch before they are judged.
    labels = propagate(labels, fg | high_raw | fill, 3)
    labels = merge_pieces(
        labels,
        h,
        fg,
        step_m=config.depth_jump_mm / 1000.0,
        enclosed_fraction=config.merge_enclosed_fraction,
        fragment_fraction=config.merge_fragment_fraction,
        lab=lab,
        color_delta=config.merge_color_delta,
        end_contact=config.merge_end_contact,
        one_home=config.crowd_split,
    )
    if config.crowd_split and config.height_slope_mm > 0:
        labels = split_by_height_edges(
            labels,
            h,
            slope_m_per_px=config.height_slope_mm / 1000.0,
            min_area=max(2, min_area_work // 2),
            min_part=config.crowd_min_part,
        )
    labels = split_by_cores(
        labels,
        core_fraction=config.core_fraction,
        min_core_px=config.min_core_px / step,
        min_part=config.split_min_part,
        neck_ratio=config.split_neck_ratio,
    )
    if plate is None:
        labels = keep_contrasting(labels, high=high, lab=lab, min_contrast=config.flat_min_contrast)
    # Pixels the opening removed (speckle between depth holes) rejoin their instance too.
    labels = propagate(labels, fill | fg | high_raw, max(0, round(config.hole_fill_px / step)))
    if config.crowd_split:
        labels = join_bands(labels, h, step_m=config.depth_jump_mm / 1000.0, fill=config.merge_band_fill)
    labels = drop_small(labels, min_area_work)
    return TableSegmentation(labels=labels, heights_m=h, plane=plane, step=step)


@register("segment", "classical", ClassicalSegmentConfig)
class ClassicalSegmenter:
    """Model-free instances: table plane from depth, height, depth jumps, colour, watershed."""

    name = "classical"

    def __init__(self, config: ClassicalSegmentConfig, context: StageContext) -> None:
        self.config = config
        self.context = context

    def model_info(self) -> tuple[tuple[str, str], ...]:
        """No model: nothing to record."""
        return ()

    def segment(self, observation: Observation) -> DetectionArray:
        """Instances of one observation (full-frame bool masks, boxes, scores, ids 1..n)."""
        from grasplog.pipeline.base import StageSkipped

        if observation.depth is None:
            msg = "the classical segmenter needs depth and this frame has none"
            raise StageSkipped(msg)
        intr = observation.calibration.color
        width, height = observation.color.width, observation.color.height
        step = work_step(width, self.config)
        # The work-grid depth and its table plane are shared with the classifier (frame_cache).
        depth_grid_m = frame_cache.grid_depth_m(observation, step=step)
        plane = frame_cache.work_grid_plane(
            observation,
            step=step,
            seed=self.context.seed,
            stage_index=_STAGE_INDEX,
            iterations=self.config.ransac_iterations,
            inlier_m=self.config.plane_inlier_mm / 1000.0,
            max_samples=self.config.ransac_samples,
            max_refine_points=self.config.plane_refine_points,
        )
        rgb = np.ascontiguousarray(observation.color.rgb())
        result = segment_table_scene(
            rgb,
            depth_grid_m,
            fx=intr.fx * width / intr.width,
            fy=intr.fy * height / intr.height,
            cx=intr.cx * width / intr.width,
            cy=intr.cy * height / intr.height,
            config=self.config,
            seed=self.context.seed,
            background_rgb=None
            if observation.background is None
            else np.ascontiguousarray(observation.background.rgb()),
            plane=plane,
        )
        plate = observation.background
        plate_rgb = None
        if (
            plate is not None
            and self.config.use_background
            and plate.pixels.shape == observation.color.pixels.shape
        ):
            plate_rgb = np.ascontiguousarray(plate.rgb())
        detections = self._detections(
            result,
            width=width,
            height=height,
            color_rgb=rgb,
            plate_rgb=plate_rgb,
        )
        return DetectionArray(
            stamp_ns=observation.stamp_ns,
            width=width,
            height=height,
            detections=detections,
            frame_id=observation.color.frame_id,
        )

    @staticmethod
    def _plate_window(
        crop_box: tuple[int, int, int, int], origin: tuple[int, int], *, step: int, width: int, height: int
    ) -> tuple[int, int, int, int] | None:
        """The frame window (x0, y0, x1, y1) the plate refinement of a mask looks at, or None when empty.

        The mask's box grown by ``step + 2`` px: the refined mask reaches ``step`` px beyond
        the box, and its plate difference needs one more pixel of neighbours (the 3×3
        means) and a pixel of slack.
        """
        bx0, by0, bx1, by1 = crop_box  # the mask's box in its crop (bbox_of_mask)
        if bx1 <= bx0:
            return None
        ox, oy = origin
        g = step + 2
        return (
            max(0, ox + bx0 - g),
            max(0, oy + by0 - g),
            min(width, ox + bx1 + g),
            min(height, oy + by1 + g),
        )

    def _plate_refine(
        self,
        crop: Mask,
        origin: tuple[int, int],
        *,
        crop_box: tuple[int, int, int, int],
        window: tuple[int, int, int, int],
        plate_fg: Mask,
        plate_origin: tuple[int, int],
        step: int,
    ) -> tuple[Mask, tuple[int, int]]:
        """The mask's edge and holes at full resolution from the plate difference.

        The mask is ``crop`` placed at ``origin`` (x0, y0) in the frame (empty elsewhere);
        so is the result. ``plate_fg`` is :func:`plate_foreground` on a frame region
        holding ``window`` (:meth:`_plate_window`), placed at ``plate_origin``.
        """
        x0, y0, x1, y1 = window
        px, py = plate_origin
        fg = plate_fg[y0 - py : y1 - py, x0 - px : x1 - px]
        ox, oy = origin
        bx0, by0, bx1, by1 = crop_box
        # The mask on this window: the crop's part of it (every mask pixel lies in its box).
        sub = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        cx0, cy0 = max(x0, ox + bx0), max(y0, oy + by0)
        cx1, cy1 = min(x1, ox + bx1), min(y1, oy + by1)
        sub[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0] = crop[cy0 - oy : cy1 - oy, cx0 - ox : cx1 - ox]
        grown = cv2.dilate(sub, np.ones((2 * step + 1, 2 * step + 1), np.uint8)) > 0
        new = grown & fg
        if np.count_nonzero(new) < 0.6 * np.count_nonzero(sub):
            return crop, origin
        return new, (x0, y0)

    def _plate_refine_all(
        self,
        pieces: list[tuple[int, float, Mask, tuple[int, int]]],
        *,
        color_rgb: npt.NDArray[np.uint8],
        plate_rgb: npt.NDArray[np.uint8],
        step: int,
    ) -> list[tuple[int, float, Mask, tuple[int, int]]]:
        """Every piece's mask refined by the plate difference (:meth:`_plate_refine`).

        The plate difference is computed once per group of windows whose joint box costs
        no more pixels than the windows apart (overlapping objects: a stack, a crowd).
        Every pixel a refinement uses lies a pixel or more inside its own window, where
        the 3×3 means see the same neighbours in any larger region, so the masks are
        those of one computation per window.
        """
        height, width = color_rgb.shape[:2]
        crop_boxes = [bbox_of_mask(crop) for _, _, crop, _ in pieces]
        windows = [
            self._plate_window(box, origin, step=step, width=width, height=height)
            for box, (_, _, _, origin) in zip(crop_boxes, pieces, strict=True)
        ]
        groups = merge_windows([w for w in windows if w is not None])
        plates: list[tuple[tuple[int, int, int, int], Mask]] = []
        for gx0, gy0, gx1, gy1 in groups:
            fg = plate_foreground(
                np.ascontiguousarray(color_rgb[gy0:gy1, gx0:gx1]),
                np.ascontiguousarray(plate_rgb[gy0:gy1, gx0:gx1]),
                threshold=self.config.plate_threshold,
            )
            plates.append(((gx0, gy0, gx1, gy1), fg))
        out = []
        for (label, support, crop, origin), box, window in zip(pieces, crop_boxes, windows, strict=True):
            if window is None:
                out.append((label, support, crop, origin))
                continue
            (gx0, gy0, _, _), fg = next(p for p in plates if box_holds(p[0], window))
            refined, at = self._plate_refine(
                crop, origin, crop_box=box, window=window, plate_fg=fg, plate_origin=(gx0, gy0), step=step
            )
            out.append((label, support, refined, at))
        return out

    def _detections(
        self,
        result: TableSegmentation,
        *,
        width: int,
        height: int,
        color_rgb: npt.NDArray[np.uint8],
        plate_rgb: npt.NDArray[np.uint8] | None,
    ) -> tuple[Detection, ...]:
        labels, step = result.labels, result.step
        n = int(labels.max())
        if n == 0:
            return ()
        thr = self.config.height_threshold_mm / 1000.0
        heights = result.heights_m  # NaN (no depth) is never above the threshold
        pieces: list[tuple[int, float, Mask, tuple[int, int]]] = []
        for label, (x0, y0, x1, y1) in sorted(label_boxes(labels).items()):
            piece = labels[y0:y1, x0:x1] == label
            support = float(np.count_nonzero(piece & (heights[y0:y1, x0:x1] > thr))) / float(
                np.count_nonzero(piece)
            )
            # Masks are built on their boxes and pasted into a full frame once, at the end.
            crop, origin = upsample_label_box(
                labels, label, box_work=(x0, y0, x1, y1), step=step, width=width, height=height
            )
            pieces.append((label, support, crop, origin))
        if plate_rgb is not None:
            pieces = self._plate_refine_all(pieces, color_rgb=color_rgb, plate_rgb=plate_rgb, step=step)
        dets: list[Detection] = []
        for label, support, crop, origin in pieces:
            area = int(np.count_nonzero(crop))
            if area < self.config.min_area_px:
                continue
            cx0, cy0, cx1, cy1 = bbox_of_mask(crop)
            ox, oy = origin
            mask = np.zeros((height, width), dtype=np.bool_)
            mask[oy + cy0 : oy + cy1, ox + cx0 : ox + cx1] = crop[cy0:cy1, cx0:cx1]
            dets.append(
                Detection(
                    instance_id=label,
                    bbox_px=(ox + cx0, oy + cy0, ox + cx1, oy + cy1),
                    category="columnar",
                    subcategory="plain",
                    score=round(0.5 + 0.5 * support, 6),
                    mask=mask,
                    class_name="",
                )
            )
        if len(dets) > self.config.max_instances:
            dets.sort(key=lambda d: -int(np.count_nonzero(d.mask)))
            dets = dets[: self.config.max_instances]
        return ordered_detections(dets)
