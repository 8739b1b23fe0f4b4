"""Pre- and post-processing of the learned segmenter: frame → network input → instances.

Pre-processing resizes the colour frame to the network's input width (area filter) and
the depth on the colour grid with nearest neighbour (missing depth stays missing), and
builds five channels: RGB in [-0.5, 0.5], height above the table / ``spec.depth_scale_m``
(clipped to [-1, 4]), and a depth-valid flag. The height is the one above the fitted
table plane (``spec.depth_feature == "plane"``, given as ``height_m``), or the median
valid depth minus the depth (``"median"``, segmenter-v2/-v3, and the fallback when no
plane was found).

Decoding (bottom-up, Panoptic-DeepLab style) works at the network's output resolution:
centre peaks are local maxima of the centre heatmap above ``center_threshold``; every
foreground pixel votes for a centre with its predicted offset and joins the nearest
peak; the instance's classes are the mean softmax over its pixels; its score is
peak height × class confidence. With a core head (``grouping="core"``) the seeds are
instead the connected regions where the distance-to-edge channel exceeds
``core_threshold``, every foreground pixel joins its nearest seed, and the score is the
seed's peak core probability × its mean foreground probability × class confidence.
Instance labels are then upsampled to the frame (nearest) and cut by the bilinearly
upsampled foreground probability (the fine branch's, at the input resolution, when the
network has one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812 - the conventional alias
from scipy.ndimage import find_objects

from grasplog.errors import ModelError
from grasplog.pipeline.learned.embedding import merge_by_embedding, split_by_embedding
from grasplog.pipeline.learned.model import ModelSpec, split_outputs

__all__ = [
    "DecodeParams",
    "RawInstance",
    "decode_outputs",
    "input_size",
    "prepare_input",
]


@dataclass(frozen=True, slots=True)
class DecodeParams:
    """Thresholds of instance decoding.

    Attributes:
        fg_threshold: Foreground probability above which a pixel belongs to an object.
        center_threshold: Smallest centre-heatmap peak that starts an instance.
        nms_kernel_px: Peak suppression window (output pixels).
        max_instances: At most this many peaks, highest first.
        min_area_px: Instances smaller than this (frame pixels) are dropped.
        vote_weight: Weight of the offset-vote density in the centre map (0 = the heatmap
            alone): every foreground pixel votes at pixel + offset, the votes are blurred
            (σ 1.5 output px) and normalised so that a compact object's centre scores ~1.
        grouping: ``centers``: every foreground pixel joins the peak its vote is nearest
            to; ``components``: connected foreground regions are the instances, split only
            where their pixels vote for different peaks; ``core``: connected regions of
            the distance-to-edge channel above ``core_threshold`` are the seeds and every
            foreground pixel joins the nearest one (core heads only).
        merge_fraction: With ``components``, pieces below this share of their region
            rejoin its largest piece.
        core_threshold: With ``core``, the core probability a seed pixel exceeds.
        min_seed_px: With ``core``, seeds smaller than this (output pixels) are ignored.
        seam_core: With ``core``, two neighbouring instances merge when the mean core
            probability along their shared seam reaches this (0 = never merge). Between
            two objects the seam is both objects' edge, where the core is ~0; inside one
            object that the threshold cut into several seeds (scissors, wrenches, long
            thin tools) the seam crosses the body, where it is not.
        vote_merge_px: With ``core``, two neighbouring instances also merge when their
            pixels' mean votes for the object centre (pixel + offset) lie within this many
            frame pixels of each other (0 = never): the pieces of one object vote for one
            centre, two touching objects for two.
        vote_merge_seam: With ``vote_merge_px``, the mean core probability the two
            instances' seam must reach for them to merge by votes (0 = any seam): the
            seam inside one object that the threshold cut runs through its body, where
            the core is not ~0, while two crossing objects (whose centres coincide) meet
            at an edge.
        grow_votes_px: With ``core`` (0 = off), after the nearest-seed growth, a pixel
            moves to the seed whose centre (its pixels' mean vote) lies this many frame
            pixels nearer to the pixel's own vote than the centre of the seed it grew
            into (within one foreground region): a piece of a covered object with no
            seed of its own votes for its object's centre, not for the nearest seed's.
        vote_into: With ``core``, an instance whose pixels' mean vote lands on another
            instance merges into it if it does not touch it or is at most
            1/``vote_into_ratio`` of its area (a piece of a box's side cut off from the box
            still votes for the box's centre).
        vote_into_ratio: With ``vote_into``, how many times larger than a touching piece
            the instance it votes into must be for the piece to merge into it.
        split_kinds: With ``core`` (0 = off), a seed holds pixels of one most likely
            object kind only; pixels whose kind probability is below this form a group
            of their own. A nut touching a hex key has one connected core when both are
            one or two output pixels wide, but the kind head tells them apart.
        embed_split: With ``core`` and an embedding branch (0 = off), the embedding
            distance within which pixels cluster: an instance whose pixels form two
            clusters of at least ``min_area_px`` becomes two
            (:func:`~grasplog.pipeline.learned.embedding.split_by_embedding`).
        embed_merge: With ``core`` and an embedding branch (0 = off), two instances of one
            foreground region whose mean embeddings lie within this distance merge (the
            pieces of a covered tool either side of the tool on top).
        embed_merge_gap_px: With ``embed_merge``, only instances whose pixels come within
            this many frame pixels of each other merge (0 = anywhere in the region).
    """

    fg_threshold: float = 0.5
    center_threshold: float = 0.3
    nms_kernel_px: int = 5
    max_instances: int = 48
    min_area_px: int = 80
    vote_weight: float = 0.0
    grouping: Literal["centers", "components", "core"] = "centers"
    merge_fraction: float = 0.2
    core_threshold: float = 0.5
    min_seed_px: int = 2
    seam_core: float = 0.0
    vote_merge_px: float = 0.0
    vote_merge_seam: float = 0.0
    grow_votes_px: float = 0.0
    vote_into: bool = False
    vote_into_ratio: float = 4.0
    split_kinds: float = 0.0
    embed_split: float = 0.0
    embed_merge: float = 0.0
    embed_merge_gap_px: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class RawInstance:
    """One decoded instance at frame resolution (before it becomes a Detection)."""

    mask: npt.NDArray[np.bool_]
    bbox_px: tuple[int, int, int, int]
    score: float
    subcategory_index: int
    subcategory_prob: float
    kind_index: int
    kind_prob: float
    subcategory_probs: tuple[float, ...] = ()
    """Mean softmax of every subcategory (``spec.subcategories`` order)."""


def input_size(spec: ModelSpec, width: int, height: int) -> tuple[int, int]:
    """Network input (width, height) for a frame: ``spec.input_width`` wide, aspect kept."""
    in_w = spec.input_width
    in_h = max(32, round(height * in_w / width))
    return in_w, in_h


def prepare_input(
    spec: ModelSpec,
    rgb: npt.NDArray[np.uint8],
    depth_m: npt.NDArray[np.float32] | None,
    *,
    height_m: npt.NDArray[np.float32] | None = None,
    size: tuple[int, int] | None = None,
) -> npt.NDArray[np.float32]:
    """The 5×h×w float32 network input of one frame.

    Args:
        spec: The network spec (input width, depth feature and scale).
        rgb: H×W×3 uint8 colour.
        depth_m: H×W depth on the colour grid (m, 0 = missing), or None.
        height_m: H×W height above the table plane (m, NaN = missing), used when
            ``spec.depth_feature == "plane"``; None falls back to the median feature.
        size: (width, height) of the input, both multiples of 32, instead of
            ``spec.input_width`` wide with the frame's aspect (a training crop already at
            scale, a zoomed crop of the heap pass).
    """
    height, width = rgb.shape[:2]
    in_w, in_h = input_size(spec, width, height) if size is None else size
    small = cv2.resize(rgb, (in_w, in_h), interpolation=cv2.INTER_AREA)
    out = np.empty((5, in_h, in_w), dtype=np.float32)
    np.multiply(np.moveaxis(small, 2, 0), np.float32(1.0 / 255.0), out=out[:3], casting="unsafe")
    out[:3] -= np.float32(0.5)
    if depth_m is None:
        out[3:] = 0.0
        return out
    if spec.depth_feature == "plane" and height_m is not None:
        hm = cv2.resize(
            height_m.astype(np.float32, copy=False), (in_w, in_h), interpolation=cv2.INTER_NEAREST
        )
        valid = np.isfinite(hm)
        height_rel = np.clip(np.where(valid, hm, 0.0) / np.float32(spec.depth_scale_m), -1.0, 4.0)
        out[3] = np.where(valid, height_rel, np.float32(0.0))
        out[4] = valid
        return out
    d = cv2.resize(depth_m.astype(np.float32, copy=False), (in_w, in_h), interpolation=cv2.INTER_NEAREST)
    valid = d > 0
    if not valid.any():
        out[3:] = 0.0
        return out
    table_m = np.float32(np.median(d[valid]))
    height_rel = np.clip((table_m - d) / np.float32(spec.depth_scale_m), -1.0, 4.0)
    out[3] = np.where(valid, height_rel, np.float32(0.0))
    out[4] = valid
    return out


def _vote_density(fg: torch.Tensor, vote_y: torch.Tensor, vote_x: torch.Tensor) -> torch.Tensor:
    """Blurred density of foreground votes (h×w), ~1 at the centre of a compact object."""
    h, w = fg.shape
    weight = fg.reshape(-1)
    iy = torch.round(vote_y).long()
    ix = torch.round(vote_x).long()
    inside = (iy >= 0) & (iy < h) & (ix >= 0) & (ix < w) & (weight > 0.5)
    counts = torch.zeros(h * w, dtype=torch.float32)
    counts.index_add_(0, (iy * w + ix)[inside], weight[inside])
    g = torch.exp(-(torch.arange(-4, 5, dtype=torch.float32) ** 2) / (2 * 1.5**2))
    g = g / g.sum()
    img = counts.reshape(1, 1, h, w)
    img = F.conv2d(img, g.reshape(1, 1, 1, 9), padding=(0, 4))
    img = F.conv2d(img, g.reshape(1, 1, 9, 1), padding=(4, 0))
    # a compact blob of votes from an object of ~40 output pixels peaks near 40 * 0.07
    return (img[0, 0] / 3.0).clamp(max=1.0)


def _nearest_peak(
    peaks: torch.Tensor, vote_y: torch.Tensor, vote_x: torch.Tensor, h: int, w: int
) -> torch.Tensor:
    """h×w index of the peak nearest to every pixel's vote."""
    cy = peaks[:, 0].float()
    cx = peaks[:, 1].float()
    dist = (vote_y[:, None] - cy[None, :]) ** 2 + (vote_x[:, None] - cx[None, :]) ** 2
    return torch.argmin(dist, dim=1).reshape(h, w)


def _component_labels(
    fg_pixels: torch.Tensor,
    peaks: torch.Tensor,
    vote_y: torch.Tensor,
    vote_x: torch.Tensor,
    merge_fraction: float,
) -> torch.Tensor:
    """Instances = foreground components, split where their pixels vote for different peaks.

    A piece holding less than ``merge_fraction`` of its component joins the component's
    largest piece, so a weak second peak never shaves a sliver off an object.
    """
    h, w = fg_pixels.shape
    n_cc, cc = cv2.connectedComponents(fg_pixels.numpy().astype(np.uint8), connectivity=8)
    cc_t = torch.from_numpy(cc.astype(np.int64))
    if peaks.shape[0] == 0:
        return cc_t
    nearest = _nearest_peak(peaks, vote_y, vote_x, h, w)
    n_peaks = peaks.shape[0]
    pair = torch.where(cc_t > 0, cc_t * (n_peaks + 1) + nearest + 1, 0).reshape(-1)
    keys, inverse, counts = torch.unique(pair, return_inverse=True, return_counts=True)
    # piece index -> its component; merge small pieces into the largest of the component
    piece_cc = keys // (n_peaks + 1)
    cc_area = torch.bincount(cc_t.reshape(-1), minlength=n_cc)
    target = torch.arange(keys.numel())
    for c in range(1, n_cc):
        members = torch.nonzero(piece_cc == c)[:, 0]
        if members.numel() <= 1:
            continue
        largest = members[torch.argmax(counts[members])]
        small = members[counts[members] < merge_fraction * cc_area[c]]
        target[small] = largest
    relabel = torch.zeros(keys.numel(), dtype=torch.long)
    kept = torch.unique(target[keys > 0])
    relabel[kept] = torch.arange(1, kept.numel() + 1)
    return relabel[target[inverse]].reshape(h, w)


def _seed_components(
    seeds: npt.NDArray[np.uint8], kind_map: npt.NDArray[np.int64] | None
) -> tuple[int, npt.NDArray[np.int32], npt.NDArray[np.int64]]:
    """Connected seed regions (count incl. background, h×w labels, areas); with a
    ``kind_map`` (h×w kind index, -1 = not confident) a region holds one kind only."""
    if kind_map is None:
        n_cc, cc, stats, _ = cv2.connectedComponentsWithStats(seeds, connectivity=8)
        return n_cc, cc.astype(np.int32, copy=False), stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    labels = np.zeros(seeds.shape, np.int32)
    n = 1
    on = seeds > 0
    # unconfident seed pixels (-1) form regions of their own, as one more "kind"
    for k in np.unique(kind_map[on]).tolist():
        n_k, cc = cv2.connectedComponents((on & (kind_map == k)).astype(np.uint8), connectivity=8)
        inside = cc > 0
        labels[inside] = cc[inside] + (n - 1)
        n += n_k - 1
    return n, labels, np.bincount(labels.reshape(-1), minlength=n).astype(np.int64)


def _core_labels(
    fg_pixels: npt.NDArray[np.bool_],
    core: npt.NDArray[np.float32],
    params: DecodeParams,
    *,
    votes: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]] | None = None,
    vote_merge: float = 0.0,
    grow_votes: float = 0.0,
    kind_map: npt.NDArray[np.int64] | None = None,
    embed: npt.NDArray[np.float32] | None = None,
    embed_min_px: int = 1,
    embed_gap: int = 0,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.float32]]:
    """Instance labels (h×w, 0 = none) grown from core seeds, and each seed's peak core value.

    ``vote_merge`` and ``grow_votes`` are in label pixels (see :class:`DecodeParams`);
    ``embed`` (E×h×w) is the embedding ``params.embed_split`` and ``params.embed_merge``
    group by, ``embed_min_px`` the smallest instance a split makes and ``embed_gap`` the
    farthest two instances a merge joins (label pixels, 0 = any)."""
    seeds = ((core > params.core_threshold) & fg_pixels).astype(np.uint8)
    n_cc, cc, area = _seed_components(seeds, kind_map)
    keep = np.zeros(n_cc, np.int32)
    big = [c for c in range(1, n_cc) if area[c] >= params.min_seed_px]
    keep[big] = np.arange(1, len(big) + 1, dtype=np.int32)
    seed_labels = keep[cc]
    peak = np.zeros(len(big) + 1, np.float32)
    if not big:
        return np.zeros(fg_pixels.shape, np.int32), peak[1:]
    np.maximum.at(peak, seed_labels.reshape(-1), core.reshape(-1))
    # every other pixel takes the label of its nearest seed pixel (Voronoi over the seeds)
    _, voronoi = cv2.distanceTransformWithLabels(
        (seed_labels == 0).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    to_label = np.zeros(int(voronoi.max()) + 1, np.int32)
    seed_mask = seed_labels > 0
    to_label[voronoi[seed_mask]] = seed_labels[seed_mask]
    labels = np.where(fg_pixels | seed_mask, to_label[voronoi], 0).astype(np.int32)
    # a pixel joins its nearest seed only through the foreground: a foreground region
    # holding no seed (a strip of near table, a shadow) is not pulled into an object
    _, regions = cv2.connectedComponents((fg_pixels | seed_mask).astype(np.uint8), connectivity=8)
    seed_region = np.zeros(len(big) + 1, np.int32)
    seed_region[seed_labels[seed_mask]] = regions[seed_mask]
    labels[regions != seed_region[labels]] = 0
    if votes is not None and grow_votes > 0:
        labels = _regrow_by_votes(labels, seed_labels, regions, seed_region, votes, margin=grow_votes)
    by_votes = votes is not None and (vote_merge > 0 or params.vote_into)
    if (params.seam_core > 0 or by_votes) and len(big) > 1:
        labels, peak = _merge_seams(
            labels,
            core,
            peak,
            params.seam_core,
            votes=votes,
            vote_merge=vote_merge,
            vote_merge_seam=params.vote_merge_seam,
            vote_into=params.vote_into,
            vote_into_ratio=params.vote_into_ratio,
        )
    if embed is not None and params.embed_split > 0:
        labels, peak = split_by_embedding(
            labels, peak, embed, core, threshold=params.embed_split, min_px=embed_min_px
        )
    if embed is not None and params.embed_merge > 0:
        lo, hi = merge_by_embedding(
            labels, embed, np.asarray(regions, np.int32), threshold=params.embed_merge, max_gap_px=embed_gap
        )
        labels, peak = _merge_pairs(labels, peak, lo, hi)
    return labels, peak[1:]


def _regrow_by_votes(
    labels: npt.NDArray[np.int32],
    seed_labels: npt.NDArray[np.int32],
    regions: npt.NDArray[Any],
    seed_region: npt.NDArray[np.int32],
    votes: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]],
    *,
    margin: float,
) -> npt.NDArray[np.int32]:
    """Move each grown (non-seed) pixel to the seed of its foreground region whose centre
    (mean vote of the seed's pixels) is at least ``margin`` nearer to the pixel's vote
    than the centre of the seed it grew into."""
    n = len(seed_region) - 1
    seed_mask = seed_labels > 0
    owner = seed_labels[seed_mask]
    count = np.maximum(np.bincount(owner, minlength=n + 1), 1)
    cy = np.bincount(owner, weights=votes[0][seed_mask], minlength=n + 1) / count
    cx = np.bincount(owner, weights=votes[1][seed_mask], minlength=n + 1) / count
    # only regions with two seeds or more have a choice
    shared = np.bincount(seed_region[1:], minlength=int(regions.max()) + 1) >= 2
    ys, xs = np.nonzero((labels > 0) & ~seed_mask & shared[regions])
    if ys.size == 0:
        return labels
    dist = np.hypot(votes[0][ys, xs][:, None] - cy[None, 1:], votes[1][ys, xs][:, None] - cx[None, 1:])
    dist[regions[ys, xs][:, None] != seed_region[None, 1:]] = np.inf
    best = np.argmin(dist, axis=1)
    rows = np.arange(ys.size)
    move = dist[rows, best] + margin < dist[rows, labels[ys, xs] - 1]
    out = labels.copy()
    out[ys[move], xs[move]] = (best[move] + 1).astype(np.int32)
    return out


def _seam_pairs(
    labels: npt.NDArray[np.int32], core: npt.NDArray[np.float32], n: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Neighbouring label pairs (lo < hi) and the mean core along each pair's seam.

    A seam is the set of 4-neighbour pixel pairs with two different labels; each pixel
    pair scores the smaller of its two core values.
    """
    keys: list[npt.NDArray[np.int64]] = []
    values: list[npt.NDArray[np.float32]] = []
    for a, b, ca, cb in (
        (labels[:, :-1], labels[:, 1:], core[:, :-1], core[:, 1:]),
        (labels[:-1, :], labels[1:, :], core[:-1, :], core[1:, :]),
    ):
        seam = (a > 0) & (b > 0) & (a != b)
        lo = np.minimum(a[seam], b[seam]).astype(np.int64)
        hi = np.maximum(a[seam], b[seam]).astype(np.int64)
        keys.append(lo * (n + 1) + hi)
        values.append(np.minimum(ca[seam], cb[seam]))
    key = np.concatenate(keys)
    if key.size == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, np.zeros(0, np.float64)
    pairs, inverse = np.unique(key, return_inverse=True)
    mean = np.bincount(inverse, weights=np.concatenate(values).astype(np.float64)) / np.bincount(inverse)
    return pairs // (n + 1), pairs % (n + 1), mean


def _merge_pairs(
    labels: npt.NDArray[np.int32],
    peak: npt.NDArray[np.float32],
    lo: npt.NDArray[np.int64],
    hi: npt.NDArray[np.int64],
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.float32]]:
    """Merge the label pairs ``(lo[i], hi[i])``, transitively (union-find, in label order,
    so the result does not depend on pair order). ``peak`` (index 0 unused) becomes each
    merged instance's largest seed peak; labels are renumbered 1..n."""
    n = len(peak) - 1
    if lo.size == 0:
        return labels, peak
    parent = np.arange(n + 1)

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = int(parent[i])
        return i

    for a, b in zip(lo.tolist(), hi.tolist(), strict=True):
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(i) for i in range(n + 1)])
    kept = np.unique(roots[1:])
    renumber = np.zeros(n + 1, np.int32)
    renumber[kept] = np.arange(1, kept.size + 1, dtype=np.int32)
    merged_peak = np.zeros(kept.size + 1, np.float32)
    np.maximum.at(merged_peak, renumber[roots[1:]], peak[1:])
    return renumber[roots][labels], merged_peak


def _merge_seams(
    labels: npt.NDArray[np.int32],
    core: npt.NDArray[np.float32],
    peak: npt.NDArray[np.float32],
    seam_core: float,
    *,
    votes: tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]] | None = None,
    vote_merge: float = 0.0,
    vote_merge_seam: float = 0.0,
    vote_into: bool = False,
    vote_into_ratio: float = 4.0,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.float32]]:
    """Merge neighbouring labels whose shared seam has a mean core of at least
    ``seam_core`` (0 = not by seam), or whose pixels' mean votes (``votes``: h×w vote
    rows and columns) lie within ``vote_merge`` output pixels of each other (0 = not by
    votes), and with ``vote_into`` any label whose mean vote lands on another label.
    ``peak`` (index 0 unused) becomes each merged instance's largest seed peak."""
    n = len(peak) - 1
    lo, hi, mean = _seam_pairs(labels, core, n)
    merge = np.zeros(lo.size, bool)
    if seam_core > 0:
        merge |= mean >= seam_core
    if votes is None or (vote_merge <= 0 and not vote_into):
        return _merge_pairs(labels, peak, lo[merge], hi[merge])
    flat = labels.reshape(-1)
    count = np.maximum(np.bincount(flat, minlength=n + 1), 1)
    vy = np.bincount(flat, weights=votes[0].reshape(-1), minlength=n + 1) / count
    vx = np.bincount(flat, weights=votes[1].reshape(-1), minlength=n + 1) / count
    if vote_merge > 0:
        merge |= (np.hypot(vy[lo] - vy[hi], vx[lo] - vx[hi]) <= vote_merge) & (mean >= vote_merge_seam)
    if vote_into:
        # a piece whose pixels, on average, point into another instance is part of it
        # when it is apart from it or much smaller (two touching bottles of one size
        # are left to vote_merge_px)
        h, w = labels.shape
        own = np.arange(1, n + 1)
        rows = np.clip(np.rint(vy[1:]), 0, h - 1).astype(np.int64)
        cols = np.clip(np.rint(vx[1:]), 0, w - 1).astype(np.int64)
        into = labels[rows, cols].astype(np.int64)
        a, b = np.minimum(own, into), np.maximum(own, into)
        touching = np.isin(a * (n + 1) + b, lo * (n + 1) + hi)
        much_bigger = count[into] >= vote_into_ratio * count[own]
        other = (into > 0) & (into != own) & (~touching | much_bigger)
        lo = np.concatenate([lo[merge], a[other]])
        hi = np.concatenate([hi[merge], b[other]])
        return _merge_pairs(labels, peak, lo, hi)
    return _merge_pairs(labels, peak, lo[merge], hi[merge])


def _peaks(heat: torch.Tensor, params: DecodeParams) -> torch.Tensor:
    """(K, 2) integer (y, x) of the centre peaks, highest first."""
    k = params.nms_kernel_px
    pooled = F.max_pool2d(heat[None, None], kernel_size=k, stride=1, padding=k // 2)[0, 0]
    keep = (heat == pooled) & (heat > params.center_threshold)
    ys, xs = torch.nonzero(keep, as_tuple=True)
    if ys.numel() == 0:
        return torch.zeros((0, 2), dtype=torch.long)
    values = heat[ys, xs]
    order = torch.argsort(values, descending=True, stable=True)[: params.max_instances]
    return torch.stack([ys[order], xs[order]], dim=1)


def _split_pixel_major(spec: ModelSpec, raw: torch.Tensor) -> dict[str, torch.Tensor]:
    """:func:`split_outputs` of one frame without transposing the whole output.

    The network runs channels-last, so its output is pixel-major in memory; softmax over
    its channel axis, or converting all of it to NCHW, costs 2-5 ms per frame at 256×192.
    The maps stay strided views (the element-wise ops that read them write fresh tensors)
    and ``pixels`` holds the pixel-major (h·w × C) rows, from which only the labelled
    pixels' class logits are gathered.
    """
    nhwc = raw[0].float().permute(1, 2, 0)  # a view; contiguous when raw is channels-last
    h, w, c = nhwc.shape
    out = split_outputs(spec, nhwc.permute(2, 0, 1)[None])
    out["pixels"] = nhwc.reshape(h * w, c)
    return out


def _class_means(
    logits: npt.NDArray[np.float32], flat: npt.NDArray[np.int64], n: int, denom: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Mean softmax (n × classes) over each instance's pixels (``logits``: pixels × classes)."""
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    e /= e.sum(axis=1, keepdims=True)
    sums = np.stack([np.bincount(flat, weights=col, minlength=n + 1)[1:] for col in e.T], axis=1)
    return np.asarray(sums / denom[:, None])


def _upsample(maps: npt.NDArray[Any], scale: int) -> npt.NDArray[Any]:
    """C×h×w maps repeated ``scale``×``scale`` (nearest neighbour)."""
    if scale == 1:
        return maps
    return np.repeat(np.repeat(maps, scale, axis=1), scale, axis=2)


def decode_outputs(
    spec: ModelSpec,
    raw: torch.Tensor,
    *,
    frame_width: int,
    frame_height: int,
    params: DecodeParams,
) -> list[RawInstance]:
    """Instances of one frame from the network output ``raw`` (1×C×h×w), highest score first."""
    out = _split_pixel_major(spec, raw)
    fg = torch.sigmoid(out["fg"][0, 0])
    h, w = fg.shape
    if params.grouping == "core":
        if "core" not in out:
            msg = "grouping 'core' needs a network with a core head (ModelSpec.head = 'core'); use grouping 'centers' with these weights"
            raise ModelError(msg)
        # instances grow at the finest resolution that has a core: the fine branch's
        # (scale 2: the network input) or the output's (scale 1)
        scale = 2 if "fine_core" in out else 1
        core = torch.sigmoid(out["fine_core" if scale == 2 else "core"][0, 0]).numpy()
        fg_l = torch.sigmoid(out["fine_fg"][0, 0]) if scale == 2 else fg
        lh, lw = core.shape
        votes = None
        vote_merge = params.vote_merge_px * lw / frame_width  # frame pixels -> label pixels
        grow_votes = params.grow_votes_px * lw / frame_width
        if vote_merge > 0 or params.vote_into or grow_votes > 0:
            shift = _upsample(out["offset"][0].numpy() * np.float32(spec.offset_scale * scale), scale)
            votes = (
                (np.arange(lh, dtype=np.float32)[:, None] + shift[1, :lh, :lw]).astype(np.float32),
                (np.arange(lw, dtype=np.float32)[None, :] + shift[0, :lh, :lw]).astype(np.float32),
            )
        kind_map = None
        if params.split_kinds > 0:
            prob = torch.softmax(out["kind"][0].float(), dim=0)
            best, index = prob.max(dim=0)
            kind_map = torch.where(best >= params.split_kinds, index, -1).numpy().astype(np.int64)
            kind_map = _upsample(kind_map[None], scale)[0, :lh, :lw]
        embed = None
        if params.embed_split > 0 or params.embed_merge > 0:
            if "embed" not in out:
                msg = "segment.embed_split and segment.embed_merge need weights with an embedding branch (grasplog train segmenter --embed-channels N); set them to 0 with these weights"
                raise ModelError(msg)
            embed = _upsample(np.ascontiguousarray(out["embed"][0].numpy()), scale)[:, :lh, :lw]
        labels_np, core_peak = _core_labels(
            (fg_l > params.fg_threshold).numpy(),
            core,
            params if scale == 1 else replace(params, min_seed_px=params.min_seed_px * scale * scale),
            votes=votes,
            vote_merge=vote_merge,
            grow_votes=grow_votes,
            kind_map=kind_map,
            embed=embed,
            embed_min_px=max(1, math.ceil(params.min_area_px * lh * lw / (frame_width * frame_height))),
            embed_gap=math.ceil(params.embed_merge_gap_px * lw / frame_width),
        )
        return _instances(
            spec,
            out,
            fg_l,
            torch.from_numpy(labels_np.astype(np.int64)),
            None,
            frame_width=frame_width,
            frame_height=frame_height,
            params=params,
            core_peak=core_peak,
        )
    heat = torch.sigmoid(out["center"][0, 0])
    ys = torch.arange(h, dtype=torch.float32)[:, None].expand(h, w)
    xs = torch.arange(w, dtype=torch.float32)[None, :].expand(h, w)
    offset = out["offset"][0] * spec.offset_scale
    vote_y = (ys + offset[1]).reshape(-1)
    vote_x = (xs + offset[0]).reshape(-1)
    if params.vote_weight > 0:
        heat = (heat + params.vote_weight * _vote_density(fg, vote_y, vote_x)) / (1.0 + params.vote_weight)
    peaks = _peaks(heat, params)
    fg_pixels = fg > params.fg_threshold
    if params.grouping == "centers":
        if peaks.shape[0] == 0:
            return []
        labels = torch.where(fg_pixels, _nearest_peak(peaks, vote_y, vote_x, h, w) + 1, 0)
    else:
        labels = _component_labels(fg_pixels, peaks, vote_y, vote_x, params.merge_fraction)
    return _instances(
        spec,
        out,
        fg,
        labels,
        heat[peaks[:, 0], peaks[:, 1]] if params.grouping == "centers" else None,
        frame_width=frame_width,
        frame_height=frame_height,
        params=params,
        core_peak=None,
    )


def _instances(
    spec: ModelSpec,
    out: dict[str, torch.Tensor],
    fg: torch.Tensor,
    labels: torch.Tensor,
    peak_heat: torch.Tensor | None,
    *,
    frame_width: int,
    frame_height: int,
    params: DecodeParams,
    core_peak: npt.NDArray[np.float32] | None,
) -> list[RawInstance]:
    """Masks, boxes, classes and scores of labelled instances (labels and ``fg`` h×w at the
    output resolution or at twice it, the fine branch's; 0 = none)."""
    h, w = fg.shape
    out_h, out_w = out["fg"].shape[-2:]
    scale = h // out_h
    flat = labels.reshape(-1)
    n = int(flat.max())
    if n == 0:
        return []
    flat_np = flat.numpy()
    area = np.bincount(flat_np, minlength=n + 1)[1:].astype(np.float64)
    denom = np.maximum(area, 1.0)
    labelled = np.flatnonzero(flat_np)
    coarse = (labelled // w // scale) * out_w + (labelled % w) // scale  # the output pixel under each
    rows = out["pixels"].numpy()[coarse]  # labelled pixels × channels
    first = 4 + int(spec.has_core)
    n_sub = len(spec.subcategories)
    sub_mean = _class_means(rows[:, first : first + n_sub], flat_np[labelled], n, denom)
    kind_mean = _class_means(
        rows[:, first + n_sub : first + n_sub + len(spec.kinds)], flat_np[labelled], n, denom
    )
    confidence: npt.NDArray[np.float64]
    if peak_heat is not None:
        confidence = peak_heat.numpy().astype(np.float64)
    else:  # mean foreground probability of the instance
        fg_flat = fg.reshape(-1).numpy().astype(np.float64)
        confidence = np.bincount(flat_np, weights=fg_flat, minlength=n + 1)[1:] / denom
        if core_peak is not None:
            confidence = confidence * core_peak

    label_np = labels.numpy().astype(np.uint16)
    grown = cv2.dilate(label_np, np.ones((3, 3), np.uint8))
    label_np = np.where(label_np > 0, label_np, grown)
    label_full = cv2.resize(label_np, (frame_width, frame_height), interpolation=cv2.INTER_NEAREST)
    # masks are cut by the finest foreground the network has
    fg_cut = torch.sigmoid(out["fine_fg"][0, 0]).numpy() if "fine_fg" in out else fg.numpy()
    fg_full = cv2.resize(fg_cut, (frame_width, frame_height), interpolation=cv2.INTER_LINEAR)
    fg_full_mask = fg_full > params.fg_threshold
    sy = frame_height / h
    sx = frame_width / w
    min_area_out = params.min_area_px / (sx * sy)
    instances: list[RawInstance] = []
    boxes = find_objects(label_np, max_label=n)
    for k in range(n):
        box = boxes[k]
        if float(area[k]) < min_area_out or box is None:
            continue
        rows, cols = box
        y0 = max(0, int(rows.start * sy) - 2)
        y1 = min(frame_height, int(rows.stop * sy) + 2)
        x0 = max(0, int(cols.start * sx) - 2)
        x1 = min(frame_width, int(cols.stop * sx) + 2)
        crop = (label_full[y0:y1, x0:x1] == k + 1) & fg_full_mask[y0:y1, x0:x1]
        if int(crop.sum()) < params.min_area_px:
            continue
        crop_rows = np.nonzero(crop.any(axis=1))[0]
        crop_cols = np.nonzero(crop.any(axis=0))[0]
        mask = np.zeros((frame_height, frame_width), dtype=np.bool_)
        mask[y0:y1, x0:x1] = crop
        bbox = (
            x0 + int(crop_cols[0]),
            y0 + int(crop_rows[0]),
            x0 + int(crop_cols[-1]) + 1,
            y0 + int(crop_rows[-1]) + 1,
        )
        sub_i = int(np.argmax(sub_mean[k]))
        kind_i = int(np.argmax(kind_mean[k]))
        sub_p, kind_p = sub_mean[k, sub_i], kind_mean[k, kind_i]
        instances.append(
            RawInstance(
                mask=mask,
                bbox_px=bbox,
                score=float(confidence[k]) * float(sub_p),
                subcategory_index=int(sub_i),
                subcategory_prob=float(sub_p),
                kind_index=int(kind_i),
                kind_prob=float(kind_p),
                subcategory_probs=tuple(float(p) for p in sub_mean[k]),
            )
        )
    instances.sort(key=lambda inst: -inst.score)
    return instances
