"""Label-grid operations of the classical segmenter: cuts, growth, merges, splits.

Everything here works on the segmenter's work grid: ``labels`` is an int32 image of
piece ids (0 = none), heights are metres above the table (NaN = no depth), colours are
8-bit RGB or OpenCV's 8-bit CIELAB. The functions are pure; none keeps state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.pipeline.masks import bbox_of_mask, label_boxes

__all__ = [
    "depth_cuts",
    "drop_small",
    "gap_cuts",
    "keep_contrasting",
    "lab_float",
    "merge_pieces",
    "plate_distance",
    "plate_foreground",
    "propagate",
    "split_by_cores",
    "table_color_rare",
]

I32 = npt.NDArray[np.int32]
F32 = npt.NDArray[np.float32]
Mask = npt.NDArray[np.bool_]


def _bin_lut() -> npt.NDArray[np.uint16]:
    levels = np.arange(256, dtype=np.uint16)
    return np.ascontiguousarray(
        np.stack([(levels >> 5) * 256, (levels >> 4) * 16, levels >> 4], axis=1)[None]
    )


#: Per channel, each level's share of the (L, a, b) colour-bin index below.
_BIN_LUT = _bin_lut()


def table_color_rare(lab: npt.NDArray[np.uint8], table: Mask, share: float) -> Mask:
    """Pixels whose (L, a, b) bin holds less than ``share`` of the table pixels (smoothed).

    The bin of a pixel is ``(L >> 5)·256 + (a >> 4)·16 + (b >> 4)`` (8×16×16 bins).
    """
    # The bin index by a per-channel look-up and a channel sum (exact small integers).
    idx = np.asarray(cv2.transform(cv2.LUT(np.ascontiguousarray(lab), _BIN_LUT), _ONES_1X3), dtype=np.uint16)
    counts = np.bincount(idx[table], minlength=2048).astype(np.float64).reshape(8, 16, 16)
    total = counts.sum()
    if total <= 0:
        return np.zeros(lab.shape[:2], dtype=np.bool_)
    # Let each bin lend to its neighbours so quantisation does not flag table pixels: the
    # 3×3×3 box sum, one axis at a time (sums of whole counts are exact in any order).
    padded = np.zeros((10, 18, 18), dtype=np.float64)
    padded[1:-1, 1:-1, 1:-1] = counts
    along_b = padded[:, :, :-2] + padded[:, :, 1:-1] + padded[:, :, 2:]
    along_a = along_b[:, :-2] + along_b[:, 1:-1] + along_b[:, 2:]
    smooth = along_a[:-2] + along_a[1:-1] + along_a[2:]
    rare_bins = (smooth / (27.0 * total) < share).reshape(-1)
    return np.asarray(np.take(rare_bins, idx), dtype=np.bool_)


#: Squares of 0..255 as float32 (exact): a look-up table for ``cv2.LUT``.
_SQUARES_F32 = (np.arange(256, dtype=np.float32) ** 2).reshape(1, 256)
_ONES_1X3 = np.ones((1, 3), dtype=np.float32)


def plate_distance(color_rgb: npt.NDArray[np.uint8], plate_rgb: npt.NDArray[np.uint8]) -> F32:
    """The RGB Euclidean distance of every pixel to the plate (levels, float32).

    The squared distance of 8-bit colours is an integer, exact in float32: it is summed
    from a look-up table of squares, so any window of the result equals the result on
    that window.
    """
    diff_sq = cv2.LUT(
        cv2.absdiff(np.ascontiguousarray(color_rgb), np.ascontiguousarray(plate_rgb)), _SQUARES_F32
    )
    return np.asarray(cv2.sqrt(cv2.transform(diff_sq, _ONES_1X3)), dtype=np.float32)


def plate_foreground(
    color_rgb: npt.NDArray[np.uint8],
    plate_rgb: npt.NDArray[np.uint8],
    *,
    threshold: float,
) -> Mask:
    """Pixels whose colour differs from the background plate by more than ``threshold``.

    The distance is the RGB Euclidean distance averaged over 3×3. A cast shadow (the
    plate's colour, only darker: brightness ratio 0.2-0.95 and a chromatic distortion
    under a quarter of the threshold) is not foreground.

    The squares and products of 8-bit levels are exact in float32, so they come from a
    look-up table and ``cv2.multiply`` on the 8-bit images (no float copies of the
    frames); ``cv2.transform`` sums the channels far faster than a numpy reduction. The
    chromatic distortion ``|c − r·p|`` (``r = c·p / (|p|² + 1)``) is expanded as
    ``|c|² − r·(2 c·p − r·|p|²)`` from those exact sums (no three-channel residual): it
    differs from the per-channel formula by far less than a thousandth of a level.
    """
    color = np.ascontiguousarray(color_rgb)
    plate = np.ascontiguousarray(plate_rgb)
    ones = _ONES_1X3
    dist = cv2.blur(plate_distance(color, plate), (3, 3))
    far = dist > np.float32(threshold)
    x0, y0, x1, y1 = bbox_of_mask(far)
    if x1 <= x0:
        return far
    # The shadow test only matters where the distance passes the threshold: work in that
    # box grown by the blur's reach. Inside it the 3×3 means see the same neighbours, and
    # OpenCV sums float32 box windows in double precision, which holds nine float32
    # values of these ranges exactly, so the means do not depend on where the box starts
    # (tests/pipeline/test_fast_paths.py compares with the whole-image formula).
    height, width = far.shape
    x0, y0, x1, y1 = max(0, x0 - 1), max(0, y0 - 1), min(width, x1 + 1), min(height, y1 + 1)
    color, plate = color[y0:y1, x0:x1], plate[y0:y1, x0:x1]
    plate_sq = cv2.transform(cv2.LUT(plate, _SQUARES_F32), ones)
    dot = cv2.transform(cv2.multiply(color, plate, dtype=cv2.CV_32F), ones)
    ratio = dot / (plate_sq + np.float32(1.0))
    # |c − r·p|² = |c|² − r·(2 c·p − r·|p|²), clipped at 0 against rounding.
    resid_sq = cv2.transform(cv2.LUT(color, _SQUARES_F32), ones) - ratio * (dot + dot - ratio * plate_sq)
    distortion = cv2.blur(cv2.sqrt(np.maximum(resid_sq, np.float32(0.0))), (3, 3))
    shadow = (ratio > 0.2) & (ratio < 0.95) & (distortion < np.float32(threshold / 4.0))
    far[y0:y1, x0:x1] &= ~shadow
    return far


def depth_cuts(depth_m: F32, *, jump_m: float, jump_rel: float) -> Mask:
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


def gap_cuts(depth_m: F32, *, jump_m: float, jump_rel: float, window: int) -> Mask:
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


def propagate(labels: I32, allowed: Mask, iterations: int) -> I32:
    """Grow labels into ``allowed`` unlabelled pixels, one pixel per iteration (max label wins).

    Labels reach at most ``iterations`` pixels beyond where they are, so the growth runs
    in the box of the labelled pixels grown by that much (the rest stays as it is).
    """
    if iterations <= 0:
        return labels
    out = labels.astype(np.uint16)
    x0, y0, x1, y1 = _box_of_labels(out)
    if x1 <= x0:
        return out.astype(np.int32)
    rows, cols = labels.shape
    x0, y0 = max(0, x0 - iterations), max(0, y0 - iterations)
    x1, y1 = min(cols, x1 + iterations), min(rows, y1 + iterations)
    lab16 = out[y0:y1, x0:x1]  # a view: the growth writes through to ``out``
    allowed = allowed[y0:y1, x0:x1]
    _grow_in_place(lab16, allowed, iterations)
    return out.astype(np.int32)


_RING3 = np.ones((3, 3), dtype=np.uint8)


def _grow_in_place(lab16: npt.NDArray[np.uint16], allowed: Mask, iterations: int) -> None:
    """:func:`propagate`'s growth, written into ``lab16`` (uint16 labels, 0 = none)."""
    free = allowed & (lab16 == 0)
    if not free.any():
        return
    for _ in range(iterations):
        grown = cv2.dilate(lab16, _RING3)
        take = free & (grown > 0)
        if not take.any():
            break
        np.copyto(lab16, grown, where=take)
        free ^= take  # taken pixels are labelled now


def lab_float(lab: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """OpenCV's 8-bit CIELAB as L in [0, 100] and signed a, b."""
    out = lab.astype(np.float32)
    out[:, :, 0] *= np.float32(100.0 / 255.0)
    out[:, :, 1:] -= np.float32(128.0)
    return out


def _box_of_labels(labels: npt.NDArray[np.integer]) -> tuple[int, int, int, int]:
    """The box of the labelled (non-zero) pixels, as :func:`bbox_of_mask` of ``labels > 0``."""
    rows = np.flatnonzero(labels.any(axis=1))
    if rows.size == 0:
        return (0, 0, 0, 0)
    cols = np.flatnonzero(labels.any(axis=0))
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


@dataclass(frozen=True, slots=True, eq=False)
class _Labelled:
    """What :func:`_merge_once` reads of a label grid that its joins leave as they are.

    ``box``: the labelled pixels' box grown by a pixel (x0, y0, x1, y1); ``on``: the
    labelled pixels' flat indices in that box (row-major); ``channels``: their CIELAB
    colours in :func:`lab_float`'s units (L·(100/255), a − 128, b − 128; float32).
    """

    box: tuple[int, int, int, int]
    on: npt.NDArray[np.intp]
    channels: tuple[F32, F32, F32]


def _labelled(labels: I32, lab: npt.NDArray[np.uint8]) -> _Labelled:
    x0, y0, x1, y1 = _box_of_labels(labels)
    x0, y0 = max(0, x0 - 1), max(0, y0 - 1)
    x1, y1 = min(labels.shape[1], x1 + 1), min(labels.shape[0], y1 + 1)
    on = np.flatnonzero(labels[y0:y1, x0:x1])
    lab_l, lab_a, lab_b = (np.ascontiguousarray(lab[y0:y1, x0:x1, c]).reshape(-1)[on] for c in range(3))
    channels = (
        lab_l.astype(np.float32) * np.float32(100.0 / 255.0),
        lab_a.astype(np.float32) - np.float32(128.0),
        lab_b.astype(np.float32) - np.float32(128.0),
    )
    return _Labelled(box=(x0, y0, x1, y1), on=on, channels=channels)


def _half_widths(labels: I32, edge: Mask, on: npt.NDArray[np.intp], on_labels: I32, n: int) -> list[float]:
    """Each label's largest inscribed radius (px, + 1), pixels next to another label counting as edge.

    Indexed by label (0 for a label not present; label 0 is never judged).
    """
    inner = cv2.distanceTransform(((labels > 0) & ~edge).astype(np.uint8), cv2.DIST_L2, 3) + np.float32(1.0)
    half_width = np.zeros(n + 1, dtype=np.float64)
    np.maximum.at(half_width, on_labels, inner.reshape(-1)[on].astype(np.float64))
    widths: list[float] = half_width.tolist()
    return widths


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def merge_pieces(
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
    one_home: bool = False,
    passes: int = 2,
) -> I32:
    """Apply :func:`_merge_once` until nothing changes (pieces grown by a merge are judged again)."""
    # A merge relabels pieces but never unlabels a pixel: the box of the labelled pixels,
    # which pixels are labelled and their colours stay those of the first pass.
    shared: _Labelled | None = None
    for _ in range(passes):
        labels, joined, shared = _merge_once(
            labels,
            heights_m,
            fg,
            step_m=step_m,
            enclosed_fraction=enclosed_fraction,
            fragment_fraction=fragment_fraction,
            lab=lab,
            color_delta=color_delta,
            end_contact=end_contact,
            one_home=one_home,
            shared=shared,
        )
        # Every join unites two pieces present in the grid, so no join = the same piece count.
        if not joined:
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
    one_home: bool = False,
    shared: _Labelled | None = None,
) -> tuple[I32, bool, _Labelled | None]:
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
    it and differs in colour, so the two stay apart. With ``one_home``, a fragment joins
    the neighbour whose border height is closest to its own and others only when level
    with that one, at the fragment or where they meet (a crumb between two stacked
    bottles would otherwise chain them into one). Unlabelled foreground on a rim (a
    band of missing depth) counts for neither side.

    Only pixels on a piece's outline can meet another label, so the border sums run over
    those (all eight neighbour directions in one pass). Returns the labels, whether
    any pieces were joined and, for the next pass on the returned labels, ``shared``
    (what a join does not change; None when nothing was computed).
    """
    n = int(labels.max())
    if n < 2:
        return labels, False, shared
    full_labels = labels
    if shared is None:
        shared = _labelled(labels, lab)
    # Work inside the box holding every piece (plus a pixel): objects cover a small part of a frame.
    x0, y0, x1, y1 = shared.box
    on, channels = shared.on, shared.channels
    labels = np.ascontiguousarray(labels[y0:y1, x0:x1])
    heights_m = heights_m[y0:y1, x0:x1]
    fg = fg[y0:y1, x0:x1]
    flat = labels.reshape(-1)
    on_labels = flat[on]
    areas = np.bincount(on_labels, minlength=n + 1)  # label 0 is never judged
    safe = np.maximum(areas, 1).astype(np.float64)
    means = np.stack([np.bincount(on_labels, weights=ch, minlength=n + 1) / safe for ch in channels], axis=1)
    # 16 bits hold every label of a work grid (< 65536 pieces); float32 holds 2**24 exactly.
    labels_m: npt.NDArray[np.uint16] | F32 = (
        labels.astype(np.uint16) if n < 65536 else labels.astype(np.float32)
    )
    kernel = np.ones((3, 3), np.uint8)
    # A pixel next to another label (8-neighbours); also the distance transform's edge below.
    edge = cv2.dilate(labels_m, kernel) != cv2.erode(labels_m, kernel)
    fg_flat = np.ascontiguousarray(fg).reshape(-1)
    width = n + 2
    counts_flat = np.zeros((n + 1) * width, dtype=np.float64)
    h_sum_flat = np.zeros_like(counts_flat)
    h_cnt_flat = np.zeros_like(counts_flat)
    rows, cols = labels.shape
    # Labelled outline pixels, row-major: the only ones whose neighbour can differ.
    outline = np.flatnonzero(edge.reshape(-1) & (flat > 0))
    o_row, o_col = np.divmod(outline, cols)
    # Which outline pixels have a neighbour above / below / left / right inside the box.
    has = {
        (0, -1): o_col > 0,
        (0, 1): o_col < cols - 1,
        (-1, 0): o_row > 0,
        (1, 0): o_row < rows - 1,
    }
    # Pair keys (label·(n + 2) + neighbour code + 1) fit in 32 bits for fewer than 46000 labels.
    key_type = np.int32 if n < 46000 else np.int64
    o_label = flat[outline].astype(key_type)
    # Heights (m, 0 where unknown) and their validity at the outline pixels only.
    o_height = np.ascontiguousarray(heights_m).reshape(-1)[outline]
    o_ok = np.isfinite(o_height)
    o_h = np.where(o_ok, o_height, np.float32(0.0)).astype(np.float64)
    # Every (outline pixel, neighbour) pair of the eight directions, gathered at once.
    at_parts, q_parts = [], []
    for sy, sx in ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, -1), (1, -1), (-1, 1)):
        if sy == 0:
            at_d = np.flatnonzero(has[0, sx])
        elif sx == 0:
            at_d = np.flatnonzero(has[sy, 0])
        else:
            at_d = np.flatnonzero(has[sy, 0] & has[0, sx])
        at_parts.append(at_d)
        q_parts.append(outline[at_d] + (sy * cols + sx))
    at = np.concatenate(at_parts)
    q = np.concatenate(q_parts)
    me = o_label[at]
    # Neighbour code: -1 unlabelled foreground (neutral), 0 table, k a piece.
    them = flat[q].astype(key_type)
    them -= fg_flat[q] & (them == 0)
    sel = them != me
    at = at[sel]
    key = (me * width + them)[sel]
    key += 1
    size = counts_flat.size
    counts_flat += np.bincount(key, minlength=size)
    h_sum_flat += np.bincount(key, weights=o_h[at], minlength=size)
    h_cnt_flat += np.bincount(key, weights=o_ok[at].astype(np.float64), minlength=size)
    counts = counts_flat.reshape(n + 1, width)
    h_sum = h_sum_flat.reshape(n + 1, width)
    h_cnt = h_cnt_flat.reshape(n + 1, width)
    rim = counts[:, 1:].sum(axis=1)  # table and pieces, not the neutral band
    # Python numbers for the pair loop (numpy scalars cost more; the arithmetic is the same).
    means_l: list[list[float]] = means.tolist()
    areas_l: list[int] = areas.tolist()
    rim_l: list[float] = rim.tolist()
    half_l: list[float] = []  # each piece's largest inscribed radius, computed when first needed
    parent = list(range(n + 1))
    homes: dict[int, list[tuple[float, int, float]]] = {}
    any_join = False
    # Each neighbouring pair once (a < b), in row-major order of the pair table.
    pair_a, pair_b = np.nonzero(counts[:, 2:])
    pair_b += 1
    once = (pair_a > 0) & (pair_b > pair_a)
    for a, b in zip(pair_a[once].tolist(), pair_b[once].tolist(), strict=True):
        if _find(parent, a) == _find(parent, b):
            continue
        ma, mb = means_l[a], means_l[b]
        d0, d1, d2 = ma[0] - mb[0], ma[1] - mb[1], ma[2] - mb[2]
        joined = color_delta > 0 and math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) < color_delta
        small, big = (a, b) if areas_l[a] <= areas_l[b] else (b, a)
        if not joined and rim_l[small] > 0:
            joined = counts.item(small, big + 1) / rim_l[small] >= enclosed_fraction
        n_ab, n_ba = h_cnt.item(a, b + 1), h_cnt.item(b, a + 1)
        level = (
            abs(h_sum.item(a, b + 1) / n_ab - h_sum.item(b, a + 1) / n_ba)
            if n_ab >= 2 and n_ba >= 2
            else math.inf
        )
        if not joined and areas_l[small] <= fragment_fraction * areas_l[big]:
            # A crumb (a tenth of its neighbour or less) may sit three steps off: a handle.
            joined = level <= step_m * (3.0 if areas_l[small] <= 0.1 * areas_l[big] else 1.0)
            if joined and one_home:
                n_big = h_cnt.item(big, small + 1)
                big_h = h_sum.item(big, small + 1) / n_big if n_big > 0 else math.nan
                homes.setdefault(small, []).append((level, big, big_h))
                continue
        if not joined and level <= step_m:
            # Level pieces meeting end to end, across a short border (a bottle's label band,
            # a knife's blade and handle); side by side they share a long one. Each border
            # pixel counts about three times over the four neighbour directions.
            border_px = counts.item(a, b + 1) / 3.0
            if not half_l:
                half_l = _half_widths(labels, edge, on, on_labels, n)
            width_px = 2.0 * min(half_l[a], half_l[b])
            joined = 0.6 * width_px <= border_px <= end_contact * width_px
        if joined:
            parent[_find(parent, b)] = _find(parent, a)
            any_join = True
    for small, options in sorted(homes.items()):
        options.sort()
        best_h, best = options[0][2], options[0][1]
        for _, big, big_h in options:
            # Neighbours level with the closest one are parts of one object (a fragment
            # bridging a wrench's two pieces), and so are two that meet each other level
            # (a box's top and side faces); one far above or below is another object.
            n_1, n_2 = h_cnt.item(best, big + 1), h_cnt.item(big, best + 1)
            faces = (
                n_1 >= 2
                and n_2 >= 2
                and abs(h_sum.item(best, big + 1) / n_1 - h_sum.item(big, best + 1) / n_2) <= step_m
            )
            if big == best or faces or not abs(big_h - best_h) > step_m:
                if _find(parent, small) != _find(parent, big):
                    any_join = True
                parent[_find(parent, small)] = _find(parent, big)
    if not any_join:
        return full_labels, False, shared
    remap = np.array([_find(parent, i) for i in range(n + 1)], dtype=np.int32)
    # Outside the box every label is 0, which maps to itself.
    out = full_labels.copy()
    out[y0:y1, x0:x1] = remap[labels]
    return out, True, shared


def split_by_cores(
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
    need = max(min_core_px, 1.0)
    rows, cols = labels.shape
    for label, (bx0, by0, bx1, by1) in sorted(label_boxes(labels).items()):
        # Off the grid's edge, a piece is ringed by zeros, so its distance-transform peak
        # is at most (short side + 1) / 2 steps of 0.955 px: a narrower box has no core.
        inside_grid = bx0 >= 1 and by0 >= 1 and bx1 <= cols - 1 and by1 <= rows - 1
        if inside_grid and (min(bx1 - bx0, by1 - by0) + 1) / 2.0 < need:
            continue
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
        # (propagate's steps on the piece's own small box, without its per-call set-up).
        lab16 = core_labels.astype(np.uint16)
        top = max(min_core_px, core_fraction * peak)
        for level in np.linspace(top, 0.0, 10)[1:]:
            _grow_in_place(lab16, inside & (dist >= level), 4 * max(1, round(peak)))
        _grow_in_place(lab16, inside, 4)
        markers = lab16.astype(np.int32)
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


def keep_contrasting(labels: I32, *, high: Mask, lab: npt.NDArray[np.uint8], min_contrast: float) -> I32:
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
    lab_f = lab_float(lab)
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


def drop_small(labels: I32, min_area: int) -> I32:
    """Relabel 1..k in order of first appearance, dropping pieces smaller than ``min_area``.

    When nothing is dropped and the labels already run 1..k, ``labels`` itself is returned.
    """
    n = int(labels.max())
    if n <= 0:
        return labels
    # Every label lies in the box of the labelled pixels; outside it all is 0.
    x0, y0, x1, y1 = _box_of_labels(labels)
    inner = labels[y0:y1, x0:x1]
    counts = np.bincount(inner.reshape(-1), minlength=n + 1)
    keep = counts >= min_area
    keep[0] = False
    if bool(keep[1:].all()):
        return labels
    remap = np.zeros(n + 1, dtype=np.int32)
    remap[np.flatnonzero(keep)] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    out = np.zeros_like(labels)
    out[y0:y1, x0:x1] = remap[inner]
    return out
