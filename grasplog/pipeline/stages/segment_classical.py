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
6. each instance is upsampled to the full frame within its box.

Instances are numbered 1..n by box top-left. The score is ``0.5 + 0.5 ×`` the share of
the mask that is measured above the table (depth support).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError
from grasplog.pipeline.depthmap import depth_in_color_frame
from grasplog.pipeline.masks import bbox_of_mask, label_boxes, ordered_detections, upsample_label_crop
from grasplog.pipeline.registry import StageContext, register
from grasplog.pipeline.tableplane import TablePlane, fit_table_plane, pixel_rays, plane_heights_m
from grasplog.types import Detection, DetectionArray, Observation

__all__ = [
    "ClassicalSegmentConfig",
    "ClassicalSegmenter",
    "TableSegmentation",
    "plate_foreground",
    "segment_table_scene",
]

I32 = npt.NDArray[np.int32]
F32 = npt.NDArray[np.float32]
Mask = npt.NDArray[np.bool_]

#: Stage index of segment in the chain; the RANSAC generator is ``default_rng((seed, 0))``.
_STAGE_INDEX = 0


@dataclass(frozen=True)
class ClassicalSegmentConfig:
    """Parameters of the model-free segmenter (lengths in mm at the table, sizes in px)."""

    work_width_px: int = 320
    """Width the segmenter works at (px); the frame is sampled every round(width / this) px."""
    height_threshold_mm: float = 5.0
    """Minimum height above the table plane of an object pixel (mm)."""
    max_height_mm: float = 600.0
    """Pixels higher than this above the table are not objects (mm)."""
    plane_inlier_mm: float = 6.0
    """RANSAC inlier distance of the table plane (mm)."""
    ransac_iterations: int = 64
    """RANSAC plane hypotheses per frame."""
    ransac_samples: int = 1200
    """Depth points sampled for RANSAC (the least-squares refinement uses all)."""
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

    def validate(self) -> None:
        """Refuse values no frame could work with."""
        checks = [
            ("work_width_px", self.work_width_px >= 16),
            ("height_threshold_mm", self.height_threshold_mm > 0),
            ("max_height_mm", self.max_height_mm > self.height_threshold_mm),
            ("plane_inlier_mm", self.plane_inlier_mm > 0),
            ("ransac_iterations", self.ransac_iterations >= 1),
            ("ransac_samples", self.ransac_samples >= 3),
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


def _table_color_rare(lab: npt.NDArray[np.uint8], table: Mask, share: float) -> Mask:
    """Pixels whose (L, a, b) bin holds less than ``share`` of the table pixels (smoothed)."""
    idx = (
        (lab[:, :, 0].astype(np.int32) >> 5) * 256
        + (lab[:, :, 1].astype(np.int32) >> 4) * 16
        + (lab[:, :, 2].astype(np.int32) >> 4)
    )
    counts = np.bincount(idx[table], minlength=2048).astype(np.float64).reshape(8, 16, 16)
    total = counts.sum()
    if total <= 0:
        return np.zeros(lab.shape[:2], dtype=np.bool_)
    # Let each bin lend to its neighbours so quantisation does not flag table pixels.
    padded = np.pad(counts, 1)
    smooth = np.zeros_like(counts)
    for dl in range(3):
        for da in range(3):
            for db in range(3):
                smooth += padded[dl : dl + 8, da : da + 16, db : db + 16]
    rare_bins = (smooth / (27.0 * total) < share).reshape(-1)
    return np.asarray(rare_bins[idx], dtype=np.bool_)


def plate_foreground(
    color_rgb: npt.NDArray[np.uint8], plate_rgb: npt.NDArray[np.uint8], *, threshold: float
) -> Mask:
    """Pixels whose colour differs from the background plate by more than ``threshold``.

    The distance is the RGB Euclidean distance averaged over 3×3. A cast shadow (the
    plate's colour, only darker: brightness ratio 0.2-0.95 and a chromatic distortion
    under a quarter of the threshold) is not foreground.
    """
    img = color_rgb.astype(np.float32)
    bg = plate_rgb.astype(np.float32)
    ones = np.ones((1, 3), dtype=np.float32)
    diff = img - bg
    # cv2.transform sums the channels far faster than a numpy reduction over the last axis.
    dist = cv2.blur(cv2.sqrt(cv2.transform(diff * diff, ones)), (3, 3))
    bb = cv2.transform(bg * bg, ones) + np.float32(1.0)
    ratio = cv2.transform(img * bg, ones) / bb
    resid = img - ratio[:, :, None] * bg
    distortion = cv2.blur(cv2.sqrt(cv2.transform(resid * resid, ones)), (3, 3))
    shadow = (ratio > 0.2) & (ratio < 0.95) & (distortion < np.float32(threshold / 4.0))
    return np.asarray((dist > np.float32(threshold)) & ~shadow, dtype=np.bool_)


def _depth_cuts(depth_m: F32, *, jump_m: float, jump_rel: float) -> Mask:
    """The farther pixel of every neighbouring pair whose depths differ by a jump (0 = missing)."""
    cuts = np.zeros(depth_m.shape, dtype=np.bool_)
    limit = np.maximum(np.float32(jump_m), np.float32(jump_rel) * depth_m)
    missing = depth_m <= 0
    # Across a missing pixel there is no step to see.
    for axis in (0, 1):
        if axis == 0:
            a, b, lim = depth_m[:-1, :], depth_m[1:, :], limit[:-1, :]
            gap = missing[:-1, :] | missing[1:, :]
        else:
            a, b, lim = depth_m[:, :-1], depth_m[:, 1:], limit[:, :-1]
            gap = missing[:, :-1] | missing[:, 1:]
        diff = a - b
        a_far = (diff > lim) & ~gap
        b_far = (diff < -lim) & ~gap
        if axis == 0:
            cuts[:-1, :] |= a_far
            cuts[1:, :] |= b_far
        else:
            cuts[:, :-1] |= a_far
            cuts[:, 1:] |= b_far
    return cuts


def _gap_cuts(depth_m: F32, *, jump_m: float, jump_rel: float, window: int) -> Mask:
    """Missing pixels lying between a near and a far surface (the sensor drops depth at a jump).

    Without this, a band of missing depth along a step would join the objects on either
    side of it whenever the colour marks both as foreground.
    """
    valid = depth_m > 0
    kernel = np.ones((window, window), dtype=np.uint8)
    near = cv2.erode(np.where(valid, depth_m, np.float32(1e6)).astype(np.float32), kernel)
    far = cv2.dilate(np.where(valid, depth_m, np.float32(0.0)).astype(np.float32), kernel)
    seen = far > 0
    limit = np.maximum(np.float32(jump_m), np.float32(jump_rel) * near)
    return np.asarray(~valid & seen & (far - near > limit), dtype=np.bool_)


def _propagate(labels: I32, allowed: Mask, iterations: int) -> I32:
    """Grow labels into ``allowed`` unlabelled pixels, one pixel per iteration (max label wins)."""
    if iterations <= 0:
        return labels
    lab16 = labels.astype(np.uint16)
    kernel = np.ones((3, 3), dtype=np.uint8)
    for _ in range(iterations):
        grown = cv2.dilate(lab16, kernel)
        take = allowed & (lab16 == 0) & (grown > 0)
        if not np.any(take):
            break
        lab16[take] = grown[take]
    return lab16.astype(np.int32)


def _lab_float(lab: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """OpenCV's 8-bit CIELAB as L in [0, 100] and signed a, b."""
    out = lab.astype(np.float32)
    out[:, :, 0] *= np.float32(100.0 / 255.0)
    out[:, :, 1:] -= np.float32(128.0)
    return out


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _merge_pieces(
    labels: I32,
    heights_m: F32,
    fg: Mask,
    *,
    step_m: float,
    enclosed_fraction: float,
    fragment_fraction: float,
    lab: npt.NDArray[np.uint8],
    color_delta: float,
    end_contact: float,
    passes: int = 2,
) -> I32:
    """Apply :func:`_merge_once` until nothing changes (pieces grown by a merge are judged again)."""
    for _ in range(passes):
        n_before = len(np.unique(labels))
        labels = _merge_once(
            labels,
            heights_m,
            fg,
            step_m=step_m,
            enclosed_fraction=enclosed_fraction,
            fragment_fraction=fragment_fraction,
            lab=lab,
            color_delta=color_delta,
            end_contact=end_contact,
        )
        if len(np.unique(labels)) == n_before:
            break
    return labels


def _merge_once(
    labels: I32,
    heights_m: F32,
    fg: Mask,
    *,
    step_m: float,
    enclosed_fraction: float,
    fragment_fraction: float,
    lab: npt.NDArray[np.uint8],
    color_delta: float,
    end_contact: float,
) -> I32:
    """Join pieces that are one object broken by missing depth or seen over its own rim.

    Pieces are judged by the pixels along their common border (8-neighbours). A piece
    at most ``fragment_fraction`` the size of a neighbour joins it when their mean
    heights along the border differ by at most ``step_m`` (a fragment cut off by missing
    depth: a screwdriver's ferrule, a bit of a bottle's label; a crumb a tenth the size
    of its neighbour or less, three times as far: a mug's handle); a piece whose rim is at
    least ``enclosed_fraction`` one larger piece joins it (the inside of a mug, a
    bottle's cap ringed by its shoulder); neighbours whose mean colours differ by less
    than ``color_delta`` (CIELAB ΔE) join whatever their heights (a mug's inside seen over
    its rim, in the mug's own colour); level neighbours meeting end to end across a
    border 0.6 to ``end_contact`` times as long as the narrower piece is wide join (a bottle's label band). A stacked object stands far above the one below
    it and differs in colour, so the two stay apart. Unlabelled foreground on a rim (a
    band of missing depth) counts for neither side. The cost is a few whole-grid passes.
    """
    n = int(labels.max())
    if n < 2:
        return labels
    lab_f = _lab_float(lab)
    flat = labels.reshape(-1)
    areas = np.bincount(flat, minlength=n + 1)
    safe = np.maximum(areas, 1).astype(np.float64)
    means = np.stack(
        [np.bincount(flat, weights=lab_f[:, :, c].reshape(-1), minlength=n + 1) / safe for c in range(3)],
        axis=1,
    )
    # Neighbour code: -1 unlabelled foreground (neutral), 0 table, k a piece.
    code = np.where(labels > 0, labels, np.where(fg, -1, 0)).astype(np.int64)
    h = np.where(np.isfinite(heights_m), heights_m, np.float32(0.0)).astype(np.float64)
    h_ok = np.isfinite(heights_m)
    width = n + 2
    counts = np.zeros((n + 1) * width, dtype=np.float64)
    h_sum = np.zeros_like(counts)
    h_cnt = np.zeros_like(counts)
    rows, cols = labels.shape
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ys_a = slice(0, rows - dy)
        ys_b = slice(dy, rows)
        xs_a = slice(max(0, -dx), cols - max(0, dx))
        xs_b = slice(max(0, dx), cols - max(0, -dx))
        for (ya, xa), (yb, xb) in (((ys_a, xs_a), (ys_b, xs_b)), ((ys_b, xs_b), (ys_a, xs_a))):
            me = code[ya, xa]
            them = code[yb, xb]
            edge = (me > 0) & (them != me)
            key = me[edge] * width + (them[edge] + 1)
            counts += np.bincount(key, minlength=counts.size)
            ok = h_ok[ya, xa][edge]
            h_sum += np.bincount(key, weights=np.where(ok, h[ya, xa][edge], 0.0), minlength=counts.size)
            h_cnt += np.bincount(key, weights=ok.astype(np.float64), minlength=counts.size)
    counts = counts.reshape(n + 1, width)
    h_sum = h_sum.reshape(n + 1, width)
    h_cnt = h_cnt.reshape(n + 1, width)
    rim = counts[:, 1:].sum(axis=1)  # table and pieces, not the neutral band
    # Each piece's largest inscribed radius: pixels next to another label count as edge.
    edge = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)) != cv2.erode(
        labels.astype(np.float32), np.ones((3, 3), np.uint8)
    )
    inner = cv2.distanceTransform(((labels > 0) & ~edge).astype(np.uint8), cv2.DIST_L2, 3) + np.float32(1.0)
    half_width = np.zeros(n + 1, dtype=np.float64)
    np.maximum.at(half_width, flat, inner.reshape(-1).astype(np.float64))
    parent = list(range(n + 1))
    for a_label, b_col in zip(*np.nonzero(counts[:, 2:]), strict=True):
        a, b = int(a_label), int(b_col) + 1
        if a == 0 or b <= a or _find(parent, a) == _find(parent, b):
            continue
        delta = means[a] - means[b]
        joined = color_delta > 0 and float(np.sqrt((delta * delta).sum())) < color_delta
        small, big = (a, b) if areas[a] <= areas[b] else (b, a)
        if not joined and rim[small] > 0:
            joined = counts[small, big + 1] / rim[small] >= enclosed_fraction
        n_ab, n_ba = h_cnt[a, b + 1], h_cnt[b, a + 1]
        level = abs(h_sum[a, b + 1] / n_ab - h_sum[b, a + 1] / n_ba) if n_ab >= 2 and n_ba >= 2 else np.inf
        if not joined and areas[small] <= fragment_fraction * areas[big]:
            # A crumb (a tenth of its neighbour or less) may sit three steps off: a handle.
            joined = level <= step_m * (3.0 if areas[small] <= 0.1 * areas[big] else 1.0)
        if not joined and level <= step_m:
            # Level pieces meeting end to end, across a short border (a bottle's label band,
            # a knife's blade and handle); side by side they share a long one. Each border
            # pixel counts about three times over the four neighbour directions.
            border_px = counts[a, b + 1] / 3.0
            width_px = 2.0 * float(min(half_width[a], half_width[b]))
            joined = 0.6 * width_px <= border_px <= end_contact * width_px
        if joined:
            parent[_find(parent, b)] = _find(parent, a)
    remap = np.array([_find(parent, i) for i in range(n + 1)], dtype=np.int32)
    return remap[labels]


def _split_by_cores(
    labels: I32,
    *,
    core_fraction: float,
    min_core_px: float,
    min_part: float,
    neck_ratio: float,
) -> I32:
    """Split every piece with several distance-transform cores by a watershed on the distance.

    Only regions holding at least ``min_part`` of the piece become instances; smaller
    ones (a spanner's head, a hex key's short arm) stay with the first large region, and
    so does a region joined to the rest by a neck at least ``neck_ratio`` as wide as
    the region itself.
    """
    out = labels.copy()
    next_label = int(labels.max()) + 1
    for label, (bx0, by0, bx1, by1) in sorted(label_boxes(labels).items()):
        x0, y0 = max(0, bx0 - 1), max(0, by0 - 1)
        x1, y1 = min(labels.shape[1], bx1 + 1), min(labels.shape[0], by1 + 1)
        sub = (labels[y0:y1, x0:x1] == label).astype(np.uint8)
        dist = cv2.distanceTransform(sub, cv2.DIST_L2, 3)
        peak = float(dist.max())
        if peak < max(min_core_px, 1.0):
            continue
        cores = (dist >= max(min_core_px, core_fraction * peak)).astype(np.uint8)
        n_cores, core_labels = cv2.connectedComponents(cores, connectivity=8)
        if n_cores <= 2:  # background + one core
            continue
        inside = sub.astype(np.bool_)
        # Flood down the distance transform level by level (a watershed on it): the
        # fronts of two cores meet along the neck between them.
        grown = core_labels.astype(np.int32)
        top = max(min_core_px, core_fraction * peak)
        for level in np.linspace(top, 0.0, 10)[1:]:
            grown = _propagate(grown, inside & (dist >= level), 4 * max(1, round(peak)))
        grown = _propagate(grown, inside, 4)
        markers = grown
        region = out[y0:y1, x0:x1]
        ring3 = np.ones((3, 3), dtype=np.uint8)
        areas = np.bincount(markers[inside].reshape(-1), minlength=n_cores + 1)
        total = float(np.count_nonzero(inside))
        big = [k for k in range(1, n_cores) if areas[k] >= min_part * total]
        # A second object meets the first at a neck narrower than both: two touching
        # discs do, a mug's opening and its body (seen obliquely) do not.
        narrow = []
        for k in big:
            region_k = markers == k
            rest = inside & (markers > 0) & (markers != k)
            touching = region_k & (cv2.dilate(rest.astype(np.uint8), ring3) > 0)
            neck = float(dist[touching].max()) if np.any(touching) else 0.0
            if neck < neck_ratio * float(dist[region_k].max()):
                narrow.append(k)
        big = [k for k in big if k in narrow or k == big[0]] if len(narrow) >= 1 else big[:1]
        if len(big) < 2:
            continue  # a knob or a head, not a second object
        for k in range(1, n_cores):
            if k == big[0] or k not in big:
                continue
            region[inside & (markers == k)] = next_label
            next_label += 1
    return out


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
) -> TableSegmentation:
    """Labels on the work grid of a colour frame and its depth in colour pixels (m, 0 = missing).

    ``background_rgb`` is the background plate (the empty table, same size), or None.
    """
    from grasplog.types import CameraIntrinsics

    height, width = depth_m.shape
    step = max(1, round(width / config.work_width_px))
    z = np.ascontiguousarray(depth_m[::step, ::step])
    color = np.ascontiguousarray(color_rgb[::step, ::step])
    plate = None
    if background_rgb is not None and config.use_background and background_rgb.shape == color_rgb.shape:
        plate = np.ascontiguousarray(background_rgb[::step, ::step])
    intr = CameraIntrinsics(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)
    ray_x, ray_y = pixel_rays(intr, height=height, width=width, step=step)
    rng = np.random.default_rng((seed, _STAGE_INDEX))
    plane = fit_table_plane(
        z,
        ray_x,
        ray_y,
        rng=rng,
        iterations=config.ransac_iterations,
        inlier_m=config.plane_inlier_mm / 1000.0,
        max_samples=config.ransac_samples,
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
    rare = _table_color_rare(lab, table, config.table_color_share)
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
    cuts = _depth_cuts(z, jump_m=config.depth_jump_mm / 1000.0, jump_rel=config.depth_jump_rel)
    cuts |= _gap_cuts(z, jump_m=config.depth_jump_mm / 1000.0, jump_rel=config.depth_jump_rel, window=5)
    if config.color_edges:
        # Colour edges part objects that meet without a depth step (bottles side by side);
        # the pieces of one object they cut apart are joined again by _merge_pieces.
        cuts |= cv2.Canny(color, config.canny_low, config.canny_high) > 0
    _, cc = cv2.connectedComponents((fg & ~cuts).astype(np.uint8), connectivity=4)
    labels: I32 = np.asarray(cc, dtype=np.int32)
    min_area_work = max(1, config.min_area_px // (step * step))
    labels = _drop_small(labels, max(2, min_area_work // 8))
    fill = ~valid & rare
    # Grow into what the opening removed and across thin bands of missing depth, so that
    # the pieces of one object touch before they are judged.
    labels = _propagate(labels, fg | high_raw | fill, 3)
    labels = _merge_pieces(
        labels,
        h,
        fg,
        step_m=config.depth_jump_mm / 1000.0,
        enclosed_fraction=config.merge_enclosed_fraction,
        fragment_fraction=config.merge_fragment_fraction,
        lab=lab,
        color_delta=config.merge_color_delta,
        end_contact=config.merge_end_contact,
    )
    labels = _split_by_cores(
        labels,
        core_fraction=config.core_fraction,
        min_core_px=config.min_core_px / step,
        min_part=config.split_min_part,
        neck_ratio=config.split_neck_ratio,
    )
    if plate is None:
        labels = _keep_objects(labels, high=high, lab=lab, min_contrast=config.flat_min_contrast)
    # Pixels the opening removed (speckle between depth holes) rejoin their instance too.
    labels = _propagate(labels, fill | fg | high_raw, max(0, round(config.hole_fill_px / step)))
    labels = _drop_small(labels, min_area_work)
    return TableSegmentation(labels=labels, heights_m=h, plane=plane, step=step)


def _keep_objects(labels: I32, *, high: Mask, lab: npt.NDArray[np.uint8], min_contrast: float) -> I32:
    """Drop thin pieces (mostly below the height threshold) whose colour matches their surroundings.

    A thin piece is kept when its mean CIELAB colour differs from the ring around it by
    ``min_contrast`` (ΔE, OpenCV's 8-bit Lab scaled back): a washer or a ruler, not a
    warped table board or a sheet of paper's shadow.
    """
    n = int(labels.max())
    if n == 0:
        return labels
    counts = np.bincount(labels.reshape(-1), minlength=n + 1)
    high_counts = np.bincount(labels[high], minlength=n + 1)
    boxes = label_boxes(labels)
    out = labels.copy()
    kernel = np.ones((3, 3), dtype=np.uint8)
    lab_f = _lab_float(lab)
    for label in range(1, n + 1):
        if counts[label] == 0 or high_counts[label] >= 0.3 * counts[label]:
            continue
        x0, y0, x1, y1 = boxes[label]
        x0, y0 = max(0, x0 - 4), max(0, y0 - 4)
        x1, y1 = min(labels.shape[1], x1 + 4), min(labels.shape[0], y1 + 4)
        sub = labels[y0:y1, x0:x1] == label
        ring = (
            (cv2.dilate(sub.astype(np.uint8), kernel, iterations=3) > 0) & ~sub & (labels[y0:y1, x0:x1] == 0)
        )
        if not np.any(ring):
            continue
        region = lab_f[y0:y1, x0:x1]
        delta = region[sub].mean(axis=0) - region[ring].mean(axis=0)
        if float(np.sqrt((delta * delta).sum())) < min_contrast:
            region_out = out[y0:y1, x0:x1]
            region_out[sub] = 0
    return out


def _drop_small(labels: I32, min_area: int) -> I32:
    """Relabel 1..k in order of first appearance, dropping pieces smaller than ``min_area``."""
    n = int(labels.max())
    if n == 0:
        return labels
    counts = np.bincount(labels.reshape(-1), minlength=n + 1)
    keep = counts >= min_area
    keep[0] = False
    remap = np.zeros(n + 1, dtype=np.int32)
    remap[np.flatnonzero(keep)] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    return remap[labels]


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
        depth_m = depth_in_color_frame(observation)
        intr = observation.calibration.color
        width, height = observation.color.width, observation.color.height
        result = segment_table_scene(
            np.ascontiguousarray(observation.color.rgb()),
            depth_m,
            fx=intr.fx * width / intr.width,
            fy=intr.fy * height / intr.height,
            cx=intr.cx * width / intr.width,
            cy=intr.cy * height / intr.height,
            config=self.config,
            seed=self.context.seed,
            background_rgb=None
            if observation.background is None
            else np.ascontiguousarray(observation.background.rgb()),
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
            color_rgb=np.ascontiguousarray(observation.color.rgb()),
            plate_rgb=plate_rgb,
        )
        return DetectionArray(
            stamp_ns=observation.stamp_ns,
            width=width,
            height=height,
            detections=detections,
            frame_id=observation.color.frame_id,
        )

    def _plate_refine(
        self, mask: Mask, *, color_rgb: npt.NDArray[np.uint8], plate_rgb: npt.NDArray[np.uint8], step: int
    ) -> Mask:
        """The mask's edge and holes at full resolution from the plate difference."""
        height, width = mask.shape
        x0, y0, x1, y1 = bbox_of_mask(mask)
        g = step + 2
        x0, y0, x1, y1 = max(0, x0 - g), max(0, y0 - g), min(width, x1 + g), min(height, y1 + g)
        fg = plate_foreground(
            np.ascontiguousarray(color_rgb[y0:y1, x0:x1]),
            np.ascontiguousarray(plate_rgb[y0:y1, x0:x1]),
            threshold=self.config.plate_threshold,
        )
        sub = mask[y0:y1, x0:x1].astype(np.uint8)
        grown = cv2.dilate(sub, np.ones((2 * step + 1, 2 * step + 1), np.uint8)) > 0
        new = grown & fg
        if np.count_nonzero(new) < 0.6 * np.count_nonzero(sub):
            return mask
        out = np.zeros_like(mask)
        out[y0:y1, x0:x1] = new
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
        h0 = np.nan_to_num(result.heights_m, nan=-1.0)
        dets: list[Detection] = []
        for label, (x0, y0, x1, y1) in sorted(label_boxes(labels).items()):
            piece = labels[y0:y1, x0:x1] == label
            support = float(np.count_nonzero(piece & (h0[y0:y1, x0:x1] > thr))) / float(
                np.count_nonzero(piece)
            )
            mask = upsample_label_crop(
                labels, label, box_work=(x0, y0, x1, y1), step=step, width=width, height=height
            )
            if plate_rgb is not None:
                mask = self._plate_refine(mask, color_rgb=color_rgb, plate_rgb=plate_rgb, step=step)
            area = int(np.count_nonzero(mask))
            if area < self.config.min_area_px:
                continue
            dets.append(
                Detection(
                    instance_id=label,
                    bbox_px=bbox_of_mask(mask),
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
