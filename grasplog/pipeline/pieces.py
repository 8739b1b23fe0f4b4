"""Label-grid operations of the classical segmenter: cuts, growth, merges, splits.

Everything here works on the segmenter's work grid: ``labels`` is an int32 image of
piece ids (0 = none), heights are metres above the table (NaN = no depth), colours are
8-bit RGB or OpenCV's 8-bit CIELAB. The functions are pure; none keeps state.
"""

from __future__ import annotations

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
    "plate_foreground",
    "propagate",
    "split_by_cores",
    "table_color_rare",
]

I32 = npt.NDArray[np.int32]
F32 = npt.NDArray[np.float32]
Mask = npt.NDArray[np.bool_]


def table_color_rare(lab: npt.NDArray[np.uint8], table: Mask, share: float) -> Mask:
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


def lab_float(lab: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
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
    lab_f = lab_float(lab)
    for _ in range(passes):
        n_before = int(np.count_nonzero(np.bincount(labels.reshape(-1))[1:]))
        labels = _merge_once(
            labels,
            heights_m,
            fg,
            step_m=step_m,
            enclosed_fraction=enclosed_fraction,
            fragment_fraction=fragment_fraction,
            lab_f=lab_f,
            color_delta=color_delta,
            end_contact=end_contact,
            one_home=one_home,
        )
        if int(np.count_nonzero(np.bincount(labels.reshape(-1))[1:])) == n_before:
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
    lab_f: npt.NDArray[np.float32],
    color_delta: float,
    end_contact: float,
    one_home: bool = False,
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
    it and differs in colour, so the two stay apart. With ``one_home``, a fragment joins
    the neighbour whose border height is closest to its own and others only when level
    with that one, at the fragment or where they meet (a crumb between two stacked
    bottles would otherwise chain them into one). Unlabelled foreground on a rim (a
    band of missing depth) counts for neither side. The cost is a few whole-grid passes.
    """
    n = int(labels.max())
    if n < 2:
        return labels
    full_labels = labels
    # Work inside the box holding every piece (plus a pixel): objects cover a small part of a frame.
    x0, y0, x1, y1 = bbox_of_mask(labels > 0)
    x0, y0 = max(0, x0 - 1), max(0, y0 - 1)
    x1, y1 = min(labels.shape[1], x1 + 1), min(labels.shape[0], y1 + 1)
    labels = np.ascontiguousarray(labels[y0:y1, x0:x1])
    heights_m = heights_m[y0:y1, x0:x1]
    fg = fg[y0:y1, x0:x1]
    lab_f = lab_f[y0:y1, x0:x1]
    flat = labels.reshape(-1)
    areas = np.bincount(flat, minlength=n + 1)
    safe = np.maximum(areas, 1).astype(np.float64)
    means = np.stack(
        [
            np.bincount(flat, weights=np.ascontiguousarray(lab_f[:, :, c]).reshape(-1), minlength=n + 1)
            / safe
            for c in range(3)
        ],
        axis=1,
    )
    # Neighbour code: -1 unlabelled foreground (neutral), 0 table, k a piece.
    code = np.where(labels > 0, labels, np.where(fg, -1, 0)).astype(np.int64)
    h = np.where(np.isfinite(heights_m), heights_m, np.float32(0.0)).astype(np.float64)
    h_ok = np.isfinite(heights_m)
    width = n + 2
    counts_flat = np.zeros((n + 1) * width, dtype=np.float64)
    h_sum_flat = np.zeros_like(counts_flat)
    h_cnt_flat = np.zeros_like(counts_flat)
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
            size = counts_flat.size
            counts_flat += np.bincount(key, minlength=size)
            ok = h_ok[ya, xa][edge]
            h_sum_flat += np.bincount(key, weights=np.where(ok, h[ya, xa][edge], 0.0), minlength=size)
            h_cnt_flat += np.bincount(key, weights=ok.astype(np.float64), minlength=size)
    counts = counts_flat.reshape(n + 1, width)
    h_sum = h_sum_flat.reshape(n + 1, width)
    h_cnt = h_cnt_flat.reshape(n + 1, width)
    rim = counts[:, 1:].sum(axis=1)  # table and pieces, not the neutral band
    # Each piece's largest inscribed radius: pixels next to another label count as edge.
    edge = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)) != cv2.erode(
        labels.astype(np.float32), np.ones((3, 3), np.uint8)
    )
    inner = cv2.distanceTransform(((labels > 0) & ~edge).astype(np.uint8), cv2.DIST_L2, 3) + np.float32(1.0)
    half_width = np.zeros(n + 1, dtype=np.float64)
    np.maximum.at(half_width, flat, inner.reshape(-1).astype(np.float64))
    parent = list(range(n + 1))
    homes: dict[int, list[tuple[float, int, float]]] = {}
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
            if joined and one_home:
                n_big = h_cnt[big, small + 1]
                big_h = h_sum[big, small + 1] / n_big if n_big > 0 else np.nan
                homes.setdefault(small, []).append((float(level), big, float(big_h)))
                continue
        if not joined and level <= step_m:
            # Level pieces meeting end to end, across a short border (a bottle's label band,
            # a knife's blade and handle); side by side they share a long one. Each border
            # pixel counts about three times over the four neighbour directions.
            border_px = counts[a, b + 1] / 3.0
            width_px = 2.0 * float(min(half_width[a], half_width[b]))
            joined = 0.6 * width_px <= border_px <= end_contact * width_px
        if joined:
            parent[_find(parent, b)] = _find(parent, a)
    for small, options in sorted(homes.items()):
        options.sort()
        best_h, best = options[0][2], options[0][1]
        for _, big, big_h in options:
            # Neighbours level with the closest one are parts of one object (a fragment
            # bridging a wrench's two pieces), and so are two that meet each other level
            # (a box's top and side faces); one far above or below is another object.
            n_1, n_2 = h_cnt[best, big + 1], h_cnt[big, best + 1]
            faces = (
                n_1 >= 2
                and n_2 >= 2
                and abs(h_sum[best, big + 1] / n_1 - h_sum[big, best + 1] / n_2) <= step_m
            )
            if big == best or faces or not abs(big_h - best_h) > step_m:
                parent[_find(parent, small)] = _find(parent, big)
    remap = np.array([_find(parent, i) for i in range(n + 1)], dtype=np.int32)
    return remap[full_labels]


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
            grown = propagate(grown, inside & (dist >= level), 4 * max(1, round(peak)))
        grown = propagate(grown, inside, 4)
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
