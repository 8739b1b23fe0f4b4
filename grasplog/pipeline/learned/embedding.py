"""Instance grouping by pixel embeddings (networks with an embedding branch).

The embedding branch is trained with the discriminative loss
(:func:`grasplog.pipeline.learned.targets.discriminative_loss`): an object's pixels lie
within ``EMBED_PULL_MARGIN`` (0.5) of their mean, two objects' means at least
``2·EMBED_PUSH_MARGIN`` (3.0) apart. Two steps use it after the core decoding:

- :func:`split_by_embedding`: the pixels of one decoded instance are clustered by
  embedding (seeded in order of falling core probability, each cluster the pixels within
  ``threshold`` of its mean, mean-shift style); an instance with two clusters of at least
  ``min_px`` pixels becomes two instances (a heap of same-colour tools, where the core
  gives one seed to several tools crossing or touching);
- :func:`merge_by_embedding`: two instances of one foreground region whose mean
  embeddings lie within ``threshold`` become one (the uncovered pieces of a covered tool,
  which are not adjacent to each other).

Everything is numpy on the label grid, deterministic, in label order.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["merge_by_embedding", "split_by_embedding"]

#: Mean-shift refinements of each cluster's centre.
_CENTRE_STEPS = 3


def _clusters(
    x: npt.NDArray[np.float32], order: npt.NDArray[np.int64], threshold: float, min_px: int = 1
) -> npt.NDArray[np.int64]:
    """Cluster index per row of ``x`` (n×E): seeds in ``order``, each cluster the free rows
    within ``threshold`` of its mean-shifted centre. Once fewer than ``min_px`` rows are
    free, none of them can join a cluster of ``min_px`` or more: they form one last
    cluster together (the caller sends every cluster under ``min_px`` to the nearest big
    one, so this changes nothing but the time the noisy leftovers took one by one)."""
    n = x.shape[0]
    cluster = np.full(n, -1, np.int64)
    t2 = np.float32(threshold * threshold)
    k = 0
    free = np.arange(n)  # rows not yet in a cluster, ascending: distances only for them
    for seed in order.tolist():
        if free.size < min_px:
            cluster[free] = k
            break
        if cluster[seed] >= 0:
            continue
        xf = x[free]
        centre = x[seed]
        for _ in range(_CENTRE_STEPS):
            near = np.sum((xf - centre) ** 2, axis=1) < t2
            if not near.any():
                break
            centre = xf[near].mean(axis=0)
        near = np.sum((xf - centre) ** 2, axis=1) < t2
        cluster[free[near]] = k
        cluster[seed] = k
        k += 1
        free = free[cluster[free] < 0]
    return cluster


def split_by_embedding(
    labels: npt.NDArray[np.int32],
    peak: npt.NDArray[np.float32],
    embed: npt.NDArray[np.float32],
    core: npt.NDArray[np.float32],
    *,
    threshold: float,
    min_px: int,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.float32]]:
    """Split instances whose pixels form two or more embedding clusters of ``min_px``
    pixels or more; smaller clusters join the nearest big one (by embedding).

    Args:
        labels: h×w instance labels, 0 = none.
        peak: Seed peak core per label (index 0 unused); split-off instances take the
            largest core over their pixels.
        embed: E×h×w pixel embeddings on the label grid.
        core: h×w core probability (the clusters' seed order).
        threshold: Embedding distance within which a pixel joins a cluster.
        min_px: The smallest cluster (label pixels) that becomes an instance.
    """
    flat = labels.reshape(-1)
    n = int(flat.max()) if flat.size else 0
    if n == 0:
        return labels, peak
    e = embed.reshape(embed.shape[0], -1)
    core_flat = core.reshape(-1)
    order = np.argsort(flat, kind="stable")
    bounds = np.searchsorted(flat[order], np.arange(n + 2))
    out = flat.copy()
    peaks = [float(p) for p in peak]
    for label in range(1, n + 1):
        idx = order[bounds[label] : bounds[label + 1]]
        if idx.size < 2 * min_px:
            continue
        x = np.ascontiguousarray(e[:, idx].T)
        cluster = _clusters(x, np.argsort(-core_flat[idx], kind="stable"), threshold, min_px)
        size = np.bincount(cluster)
        big = np.flatnonzero(size >= min_px)
        if big.size < 2:
            continue
        means = np.stack([x[cluster == c].mean(axis=0) for c in big.tolist()])
        nearest = np.argmin(((x[:, None, :] - means[None]) ** 2).sum(axis=2), axis=1)
        part = np.where(np.isin(cluster, big), np.searchsorted(big, cluster), nearest)
        for j in range(1, big.size):
            pixels = idx[part == j]
            new = len(peaks)
            out[pixels] = new
            peaks.append(float(core_flat[pixels].max()))
        peaks[label] = float(core_flat[idx[part == 0]].max())
    return out.reshape(labels.shape).astype(np.int32), np.asarray(peaks, np.float32)


def merge_by_embedding(
    labels: npt.NDArray[np.int32],
    embed: npt.NDArray[np.float32],
    regions: npt.NDArray[np.int32],
    *,
    threshold: float,
    max_gap_px: int = 0,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Label pairs (lo < hi) of one foreground region (``regions``: h×w region ids) whose
    mean embeddings lie within ``threshold`` of each other and, with ``max_gap_px`` > 0,
    whose pixels come within that many label pixels of each other (Chebyshev distance):
    the pieces of a covered tool lie either side of the tool on top, while two tools far
    apart in one heap may share an embedding the network never had to tell apart."""
    flat = labels.reshape(-1)
    n = int(flat.max()) if flat.size else 0
    empty = np.zeros(0, np.int64)
    if n < 2:
        return empty, empty
    count = np.maximum(np.bincount(flat, minlength=n + 1), 1).astype(np.float64)
    e = embed.reshape(embed.shape[0], -1).astype(np.float64)
    means = np.stack([np.bincount(flat, weights=row, minlength=n + 1) / count for row in e], axis=1)
    region = np.zeros(n + 1, np.int64)
    region[flat] = regions.reshape(-1)
    lo, hi = np.triu_indices(n, k=1)
    lo, hi = lo + 1, hi + 1
    dist = np.sqrt(((means[lo] - means[hi]) ** 2).sum(axis=1))
    keep = (region[lo] == region[hi]) & (dist < threshold)
    lo, hi = lo[keep].astype(np.int64), hi[keep].astype(np.int64)
    if max_gap_px > 0 and lo.size:
        near = np.array(
            [_within(labels, a, b, max_gap_px) for a, b in zip(lo.tolist(), hi.tolist(), strict=True)], bool
        )
        lo, hi = lo[near], hi[near]
    return lo, hi


def _within(labels: npt.NDArray[np.int32], a: int, b: int, gap_px: int) -> bool:
    """Whether a pixel of label ``b`` lies within ``gap_px`` (Chebyshev) of one of ``a``."""
    ys, xs = np.nonzero(labels == a)
    h, w = labels.shape
    y0, y1 = max(0, int(ys.min()) - gap_px), min(h, int(ys.max()) + gap_px + 1)
    x0, x1 = max(0, int(xs.min()) - gap_px), min(w, int(xs.max()) + gap_px + 1)
    window = labels[y0:y1, x0:x1]
    if not (window == b).any():
        return False
    grown = cv2.dilate((window == a).astype(np.uint8), np.ones((2 * gap_px + 1, 2 * gap_px + 1), np.uint8))
    return bool((grown.astype(bool) & (window == b)).any())
