"""Training targets (the inverse of decoding) and the training loss.

Targets live at the network's output resolution (half the input): foreground, a
Gaussian centre heatmap (σ = ``sigma_px`` output pixels, exactly 1 at each instance's
centroid pixel), the offset from each object pixel to its centroid (output pixels /
``spec.offset_scale``), per-pixel class indices (-100 = ignored background) and, for
core heads, the distance to the object's edge divided by the object's largest one
(computed on each instance's own visible mask, so touching and overlapping objects are
separated by a valley of low values).

The loss sums binary cross-entropy on foreground, CenterNet's penalty-reduced focal loss
on the heatmap, L1 on the offsets of object pixels, cross-entropy on both class heads
over object pixels and, for core heads, binary cross-entropy on the soft core target
(object pixels weighted ``CORE_OBJECT_WEIGHT`` against background pixels) plus a soft
Dice term on the foreground, which keeps small objects from fading into the background.

With an embedding branch (``spec.embed_channels``) the loss adds the discriminative loss
of De Brabandere et al. (2017) on the instance ids: each object's pixel embeddings are
pulled to within ``EMBED_PULL_MARGIN`` of their mean, every two objects' means of one
sample are pushed ``2·EMBED_PUSH_MARGIN`` apart, and the means are kept near the origin.

With ``contact_core`` the core target is also 0 on the contact band: an object's pixels
next to another object's, on the farther (occluded) object's side. The normalised
distance to the edge is ~1 everywhere on an object one or two output pixels wide (a hex
key, a screw, a nut's ring), so two such objects that touch have one connected core and
decode as one instance; a valley at every contact gives each its own seed. One side is
enough (the two cores are then never 8-adjacent), and it is the occluded side so that
the object on top keeps one connected core across the one it lies on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812 - the conventional alias

from grasplog.pipeline.learned.model import ModelSpec, split_outputs

__all__ = [
    "BALANCE_AREA_PX",
    "BALANCE_MAX",
    "BOUNDARY_WEIGHT",
    "CONTACT_WEIGHT",
    "CORE_OBJECT_WEIGHT",
    "IGNORE_INDEX",
    "LossParts",
    "Targets",
    "contact_band",
    "discriminative_loss",
    "encode_targets",
    "ideal_output",
    "segmenter_loss",
    "stack_targets",
]

#: Class index of pixels the class heads are not trained on.
IGNORE_INDEX = -100

#: Weight of object pixels against background pixels in the core loss.
CORE_OBJECT_WEIGHT = 4.0

#: Instance weighting (``segmenter_loss(balanced=True)``): an object of area A output
#: pixels weighs ``clip(sqrt(BALANCE_AREA_PX / A), 1, BALANCE_MAX)`` per pixel, so a nut
#: (~30 output px) counts ~6× a bottle's pixel; pixels on an instance boundary (either
#: side) weigh ``BOUNDARY_WEIGHT`` times more, since small objects are mostly boundary.
BALANCE_AREA_PX = 1024.0
BALANCE_MAX = 6.0
BOUNDARY_WEIGHT = 2.0

#: The discriminative loss (embedding branch): pixels farther than the pull margin from
#: their object's mean embedding are pulled in; two objects' means nearer than twice the
#: push margin are pushed apart (the paper's δv and δd); the regulariser's weight.
EMBED_PULL_MARGIN = 0.5
EMBED_PUSH_MARGIN = 1.5
EMBED_REG_WEIGHT = 0.001

#: With ``contact_core``, pixels of the contact band weigh this many times more (on top
#: of the boundary weight): they are a few per contact, and the valley they carry is
#: what separates two touching thin objects.
CONTACT_WEIGHT = 4.0


@dataclass(frozen=True, slots=True, eq=False)
class Targets:
    """Numpy targets of one sample (h×w at output resolution)."""

    fg: npt.NDArray[np.float32]
    heat: npt.NDArray[np.float32]
    offset: npt.NDArray[np.float32]
    subcategory: npt.NDArray[np.int64]
    kind: npt.NDArray[np.int64]
    core: npt.NDArray[np.float32]
    weight: npt.NDArray[np.float32]
    fine_fg: npt.NDArray[np.float32] | None = None
    fine_core: npt.NDArray[np.float32] | None = None
    fine_core_weight: npt.NDArray[np.float32] | None = None
    instance: npt.NDArray[np.int64] | None = None
    """Instance ids (0 = background), for the embedding branch's loss."""


def _core_target(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.float32]:
    """Distance to the mask's edge (L2, pixels) / its maximum, over the mask's bounding box."""
    rows, cols = np.nonzero(mask)
    y0, y1 = max(0, int(rows.min()) - 1), int(rows.max()) + 2
    x0, x1 = max(0, int(cols.min()) - 1), int(cols.max()) + 2
    box = mask[y0:y1, x0:x1].astype(np.uint8)
    dist = cv2.distanceTransform(np.pad(box, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    peak = float(dist.max())
    out = np.zeros(mask.shape, np.float32)
    out[y0:y1, x0:x1] = dist / np.float32(max(peak, 1.0))
    return out


def contact_band(
    labels: npt.NDArray[np.uint8], depth_mm: npt.NDArray[np.integer] | None = None
) -> npt.NDArray[np.bool_]:
    """Pixels of an instance whose 8-neighbourhood holds another instance (not background),
    kept on one side of each contact: the instance farther from the camera there (the
    larger median ``depth_mm`` over the pair's band pixels; missing depth, 0, is ignored),
    or, when that is not known or equal, the one with the larger id.

    Args:
        labels: h×w instance ids, 0 = background.
        depth_mm: h×w depth (mm, 0 = missing) on the same grid, or None.
    """
    kernel = np.ones((3, 3), np.uint8)
    neighbour_max = cv2.dilate(labels, kernel)
    neighbour_min = cv2.erode(np.where(labels == 0, np.uint8(255), labels), kernel)
    obj = labels > 0
    # the other instance in the neighbourhood (the larger id if there are two others)
    other = np.where(
        neighbour_max != labels, neighbour_max, np.where(neighbour_min != labels, neighbour_min, 0)
    )
    band: npt.NDArray[np.bool_] = obj & (other > 0) & (other != 255)
    if not band.any():
        return band
    a = labels[band].astype(np.int64)
    b = other[band].astype(np.int64)
    key = a * 256 + b
    keep = a > b  # fallback: the larger id's side
    if depth_mm is not None:
        d = depth_mm[band].astype(np.float64)
        for k in np.unique(key):
            ia, ib = int(k // 256), int(k % 256)
            mine = (key == k) & (d > 0)
            theirs = (key == ib * 256 + ia) & (d > 0)
            if mine.any() and theirs.any():
                dm, dt = float(np.median(d[mine])), float(np.median(d[theirs]))
                if dm != dt:
                    keep[key == k] = dm > dt
    out = np.zeros(labels.shape, bool)
    rows, cols = np.nonzero(band)
    out[rows[keep], cols[keep]] = True
    return out


def _cut_contacts(
    core: npt.NDArray[np.float32], labels: npt.NDArray[np.uint8], depth_mm: npt.NDArray[np.integer] | None
) -> npt.NDArray[np.bool_]:
    """Zero ``core`` (in place) on the :func:`contact_band` of ``labels``; returns the band."""
    band = contact_band(labels, depth_mm)
    core[band] = 0.0
    return band


def encode_targets(
    spec: ModelSpec,
    ids: npt.NDArray[np.integer],
    classes: dict[int, tuple[int, int]],
    *,
    sigma_px: float = 2.0,
    fine_ids: npt.NDArray[np.integer] | None = None,
    contact_core: bool = False,
    depth_mm: npt.NDArray[np.integer] | None = None,
    fine_depth_mm: npt.NDArray[np.integer] | None = None,
) -> Targets:
    """Targets from an instance-id image at output resolution.

    Args:
        spec: The network spec (offset scale).
        ids: h×w instance ids, 0 = background.
        classes: instance id → (subcategory index, kind index); ids missing here are
            treated as background.
        sigma_px: Heatmap Gaussian σ in output pixels.
        fine_ids: The instance ids at twice the output resolution (the network input),
            for the fine foreground target of networks with a fine branch.
        contact_core: Set the core target to 0 on the :func:`contact_band` (core heads).
        depth_mm: h×w depth (mm, 0 = missing), which side of a contact is occluded.
        fine_depth_mm: The depth at the fine resolution, for the fine core's contact band.
    """
    h, w = ids.shape
    fg = np.zeros((h, w), np.float32)
    heat = np.zeros((h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    sub = np.full((h, w), IGNORE_INDEX, np.int64)
    kind = np.full((h, w), IGNORE_INDEX, np.int64)
    core = np.zeros((h, w), np.float32)
    weight = np.ones((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for instance_id, (sub_i, kind_i) in sorted(classes.items()):
        mask = ids == instance_id
        if not mask.any():
            continue
        rows, cols = np.nonzero(mask)
        cy = float(rows.mean())
        cx = float(cols.mean())
        fg[mask] = 1.0
        weight[mask] = np.float32(min(BALANCE_MAX, max(1.0, (BALANCE_AREA_PX / rows.size) ** 0.5)))
        sub[mask] = sub_i
        kind[mask] = kind_i
        if spec.has_core:
            np.maximum(core, _core_target(mask), out=core)
        offset[0][mask] = (cx - cols) / spec.offset_scale
        offset[1][mask] = (cy - rows) / spec.offset_scale
        r = int(np.ceil(3 * sigma_px))
        iy, ix = round(cy), round(cx)
        y0, y1 = max(0, iy - r), min(h, iy + r + 1)
        x0, x1 = max(0, ix - r), min(w, ix + r + 1)
        g = np.exp(
            -((yy[y0:y1, x0:x1] - iy) ** 2 + (xx[y0:y1, x0:x1] - ix) ** 2) / np.float32(2 * sigma_px**2)
        )
        np.maximum(heat[y0:y1, x0:x1], g, out=heat[y0:y1, x0:x1])
    labels = np.where(np.isin(ids, list(classes)), ids, 0).astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    boundary = cv2.dilate(labels, kernel) != cv2.erode(labels, kernel)
    weight[boundary] *= np.float32(BOUNDARY_WEIGHT)
    if contact_core and spec.has_core:
        weight[_cut_contacts(core, labels, depth_mm)] *= np.float32(CONTACT_WEIGHT)
    fine_fg = None
    if spec.has_fine:
        if fine_ids is None or fine_ids.shape != (2 * h, 2 * w):
            got = None if fine_ids is None else fine_ids.shape
            msg = f"a network with a fine branch needs fine_ids of shape {(2 * h, 2 * w)}, got {got}"
            raise ValueError(msg)
        fine_fg = np.isin(fine_ids, list(classes)).astype(np.float32)
    fine_core = fine_core_weight = None
    if spec.fine_core and fine_ids is not None:
        fine_labels = np.where(np.isin(fine_ids, list(classes)), fine_ids, 0).astype(np.uint8)
        fine_core = np.zeros(fine_labels.shape, np.float32)
        for instance_id in sorted(classes):
            mask = fine_labels == instance_id
            if mask.any():
                np.maximum(fine_core, _core_target(mask), out=fine_core)
        fine_core_weight = np.ones(fine_labels.shape, np.float32)
        if contact_core:
            fine_core_weight[_cut_contacts(fine_core, fine_labels, fine_depth_mm)] = np.float32(
                CONTACT_WEIGHT
            )
    return Targets(
        fg=fg,
        heat=heat,
        offset=offset,
        subcategory=sub,
        kind=kind,
        core=core,
        weight=weight,
        fine_fg=fine_fg,
        fine_core=fine_core,
        fine_core_weight=fine_core_weight,
        instance=labels.astype(np.int64) if spec.has_embed else None,
    )


def ideal_output(spec: ModelSpec, targets: Targets) -> torch.Tensor:
    """The network output (1×C×h×w logits) that decodes to ``targets``: what training
    aims at. Decoding it gives the ceiling of a decoding for a representation, the
    figure no network trained on these targets can beat (``benchmarks/segmenter_ceiling.py``).

    Foreground is ±8 (hard), heatmap and core are the logits of their soft targets
    (clipped to [1e-4, 1 - 1e-4]), offsets are the targets, the class heads are 6 on the
    labelled class and 0 elsewhere, the embedding of the k-th instance (in id order) is
    ``2·EMBED_PUSH_MARGIN·(1 + k // E)`` along axis ``k mod E`` (any two at least twice
    the push margin apart); with a fine branch its maps are folded in like the
    network's (space-to-depth by 2).
    """
    h, w = targets.fg.shape
    out = np.zeros((spec.out_channels - 4 * spec.fine_outputs, h, w), np.float32)
    out[0] = np.where(targets.fg > 0, 8.0, -8.0)
    out[1] = _logit(targets.heat)
    out[2:4] = targets.offset
    first = 4
    if spec.has_core:
        out[4] = _logit(targets.core)
        first = 5
    n_sub = len(spec.subcategories)
    for index_map, base in ((targets.subcategory, first), (targets.kind, first + n_sub)):
        rows, cols = np.nonzero(index_map >= 0)
        out[base + index_map[rows, cols], rows, cols] = 6.0
    if spec.has_embed:
        if targets.instance is None:
            msg = "ideal_output needs the instance ids of a network with an embedding branch: encode them with its spec"
            raise ValueError(msg)
        base = first + n_sub + len(spec.kinds)
        for k, instance_id in enumerate(np.unique(targets.instance[targets.instance > 0]).tolist()):
            axis, ring = k % spec.embed_channels, k // spec.embed_channels
            out[base + axis][targets.instance == instance_id] = 2.0 * EMBED_PUSH_MARGIN * (1 + ring)
    result = torch.from_numpy(out)[None]
    if spec.has_fine:
        if targets.fine_fg is None or (spec.fine_core and targets.fine_core is None):
            msg = "ideal_output needs the fine targets of a network with a fine branch: encode them with fine_ids"
            raise ValueError(msg)
        maps = [np.where(targets.fine_fg > 0, 8.0, -8.0).astype(np.float32)]
        if spec.fine_core and targets.fine_core is not None:
            maps.append(_logit(targets.fine_core))
        folded = F.pixel_unshuffle(torch.from_numpy(np.stack(maps))[None], 2)
        result = torch.cat([result, folded], dim=1)
    return result


def _logit(p: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    q = np.clip(p, np.float32(1e-4), np.float32(1 - 1e-4))
    out: npt.NDArray[np.float32] = np.log(q / (1 - q)).astype(np.float32)
    return out


def stack_targets(targets: Sequence[Targets]) -> dict[str, torch.Tensor]:
    """A batch of targets as tensors (N×1×h×w, N×2×h×w, N×h×w)."""
    extra: dict[str, torch.Tensor] = {}
    for name in ("fine_fg", "fine_core", "fine_core_weight"):
        maps = [getattr(t, name) for t in targets if getattr(t, name) is not None]
        if maps and len(maps) == len(targets):
            extra[name] = torch.from_numpy(np.stack(maps))[:, None]
    instances = [t.instance for t in targets if t.instance is not None]
    if instances and len(instances) == len(targets):
        extra["instance"] = torch.from_numpy(np.stack(instances))
    return {
        "fg": torch.from_numpy(np.stack([t.fg for t in targets]))[:, None],
        "heat": torch.from_numpy(np.stack([t.heat for t in targets]))[:, None],
        "offset": torch.from_numpy(np.stack([t.offset for t in targets])),
        "subcategory": torch.from_numpy(np.stack([t.subcategory for t in targets])),
        "kind": torch.from_numpy(np.stack([t.kind for t in targets])),
        "core": torch.from_numpy(np.stack([t.core for t in targets]))[:, None],
        "weight": torch.from_numpy(np.stack([t.weight for t in targets]))[:, None],
        **extra,
    }


@dataclass(frozen=True, slots=True)
class LossParts:
    """The loss terms of one batch (floats, for the metrics log)."""

    total: float
    fg: float
    center: float
    offset: float
    subcategory: float
    kind: float
    core: float
    embed: float = 0.0


def _focal(logit: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    pred = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = target >= 0.999
    pos_loss = -(torch.log(pred) * (1 - pred) ** 2)[pos].sum()
    neg_loss = -(torch.log(1 - pred) * pred**2 * (1 - target) ** 4)[~pos].sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1)


def _bce(logit: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """Binary cross-entropy with logits: the plain mean, or weighted per pixel and normalised."""
    if weight is None:
        return F.binary_cross_entropy_with_logits(logit, target)
    return F.binary_cross_entropy_with_logits(logit, target, weight=weight, reduction="sum") / weight.sum()


def _soft_dice(logit: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of 1 - soft Dice (N×1×h×w); +1 smoothing on both sides."""
    prob = torch.sigmoid(logit)
    inter = (prob * target).sum(dim=(1, 2, 3))
    dice = 1.0 - (2.0 * inter + 1.0) / (prob.sum(dim=(1, 2, 3)) + target.sum(dim=(1, 2, 3)) + 1.0)
    return dice.mean()


def _weighted_ce(logits: torch.Tensor, target: torch.Tensor, pixel_weight: torch.Tensor) -> torch.Tensor:
    """Cross-entropy over labelled pixels, each weighted by ``pixel_weight`` (N×h×w)."""
    ce = F.cross_entropy(logits, target, ignore_index=IGNORE_INDEX, reduction="none")
    w = pixel_weight * (target != IGNORE_INDEX)
    return (ce * w).sum() / w.sum().clamp(min=1e-6)


def _near_pairs(
    ids: torch.Tensor, on: torch.Tensor, index: torch.Tensor, n: int, radius_px: int
) -> torch.Tensor:
    """n×n bool: objects ``a`` and ``b`` (``index``: the object of each pixel ``on``) whose
    masks come within ``radius_px`` output pixels of each other (Chebyshev distance)."""
    h, w = ids.shape
    onehot = torch.zeros(n, h * w, dtype=torch.float32)
    onehot[index, torch.nonzero(on)[:, 0]] = 1.0
    k = 2 * radius_px + 1  # a square max, as a row max then a column max (2k, not k², per pixel)
    rows = F.max_pool2d(onehot.reshape(n, 1, h, w), (1, k), stride=1, padding=(0, radius_px))
    grown = F.max_pool2d(rows, (k, 1), stride=1, padding=(radius_px, 0))
    touching: torch.Tensor = (grown.reshape(n, -1) @ onehot.T) > 0
    return touching


def discriminative_loss(
    embed: torch.Tensor, instance: torch.Tensor, *, push_radius_px: int = 0
) -> torch.Tensor:
    """De Brabandere et al.'s discriminative loss of embeddings ``embed`` (N×E×h×w) for
    instance ids ``instance`` (N×h×w, 0 = background, not trained), averaged over the
    samples that hold an object: pull (each object's pixels to within
    :data:`EMBED_PULL_MARGIN` of its mean, the mean over its pixels, then over objects),
    push (two objects' means to ``2·EMBED_PUSH_MARGIN`` apart, the mean over pairs) and
    a small pull of the means to the origin.

    ``push_radius_px`` > 0 pushes only the pairs whose masks come within that many output
    pixels of each other (a local push: the decoding only ever tells apart objects that
    touch, or the pieces of a covered tool from their near neighbours; two tools far
    apart need not differ, which leaves the small network's embedding to the neighbours
    it must separate). 0 pushes every pair (segmenter-v13, heap-v1, heap-v2)."""
    total = embed.new_zeros(())
    used = 0
    for e, ids in zip(embed, instance, strict=True):
        flat_ids = ids.reshape(-1)
        on = flat_ids > 0
        if not bool(on.any()):
            continue
        _, index = torch.unique(flat_ids[on], return_inverse=True)
        n = int(index.max()) + 1
        x = e.reshape(e.shape[0], -1)[:, on].T  # pixels × E
        count = torch.bincount(index, minlength=n).to(x.dtype)
        means = torch.zeros(n, x.shape[1], dtype=x.dtype).index_add_(0, index, x) / count[:, None]
        dist = torch.sqrt(((x - means[index]) ** 2).sum(dim=1) + 1e-12)  # finite gradient at 0
        hinge = torch.clamp(dist - EMBED_PULL_MARGIN, min=0.0) ** 2
        pull = (torch.zeros(n, dtype=x.dtype).index_add_(0, index, hinge) / count).mean()
        loss = pull + EMBED_REG_WEIGHT * torch.linalg.vector_norm(means, dim=1).mean()
        if n > 1:
            a, b = torch.triu_indices(n, n, offset=1)
            if push_radius_px > 0:
                near = _near_pairs(ids, on, index, n, push_radius_px)[a, b]
                a, b = a[near], b[near]
            if a.numel() > 0:
                gap = torch.sqrt(((means[a] - means[b]) ** 2).sum(dim=1) + 1e-12)
                loss = loss + (torch.clamp(2.0 * EMBED_PUSH_MARGIN - gap, min=0.0) ** 2).mean()
        total = total + loss
        used += 1
    return total / max(used, 1)


def segmenter_loss(
    spec: ModelSpec,
    raw: torch.Tensor,
    batch: dict[str, torch.Tensor],
    *,
    balanced: bool = False,
    balance_classes: bool = True,
    center_weight: float = 1.0,
    embed_weight: float = 1.0,
    embed_push_px: int = 0,
) -> tuple[torch.Tensor, LossParts]:
    """The training loss of network output ``raw`` against stacked targets.

    ``balanced`` weighs the foreground, class and core terms per pixel by ``batch["weight"]``
    (instance weighting and boundary emphasis, see :data:`BALANCE_AREA_PX`); otherwise
    every pixel counts the same (segmenter-v2 and -v3). ``balance_classes=False`` keeps
    the class terms unweighted under ``balanced`` (segmenter-v5's weighted class loss
    traded big objects' classes for the small tools'). ``center_weight`` multiplies the
    centre heatmap and offset terms (the centre representation's, which core heads only
    learn on the side); ``embed_weight`` the embedding term (networks with an embedding
    branch; ``LossParts.embed`` stays unweighted); ``embed_push_px`` is its push radius
    (:func:`discriminative_loss`'s ``push_radius_px``, 0 = every pair).
    """
    out = split_outputs(spec, raw)
    pixel_w = batch["weight"] if balanced else None
    fg_loss = _bce(out["fg"], batch["fg"], pixel_w)
    center_loss = _focal(out["center"], batch["heat"])
    weight = batch["fg"]
    offset_loss = (torch.abs(out["offset"] - batch["offset"]) * weight).sum() / weight.sum().clamp(min=1)
    has_fg = bool((batch["subcategory"] != IGNORE_INDEX).any())
    if has_fg and pixel_w is not None and balance_classes:
        sub_loss = _weighted_ce(out["subcategory"], batch["subcategory"], pixel_w[:, 0])
        kind_loss = _weighted_ce(out["kind"], batch["kind"], pixel_w[:, 0])
    elif has_fg:
        sub_loss = F.cross_entropy(out["subcategory"], batch["subcategory"], ignore_index=IGNORE_INDEX)
        kind_loss = F.cross_entropy(out["kind"], batch["kind"], ignore_index=IGNORE_INDEX)
    else:
        sub_loss = out["subcategory"].sum() * 0.0
        kind_loss = out["kind"].sum() * 0.0
    # the core head decodes from the core channel: its offsets are an auxiliary task
    offset_weight = 1.0 if spec.has_core else 4.0
    # summed in the order of runs before center_weight existed (float addition is not
    # associative: at weight 1 the weights file keeps its bytes)
    total = (
        fg_loss
        + center_weight * center_loss
        + center_weight * offset_weight * offset_loss
        + 0.5 * (sub_loss + kind_loss)
    )
    if spec.has_core:
        # soft Dice on the foreground: BCE alone lets small objects (a few % of the pixels) fade
        dice = _soft_dice(out["fg"], batch["fg"])
        fg_loss = fg_loss + dice
        total = total + dice
        core_weight = 1.0 + (CORE_OBJECT_WEIGHT - 1.0) * weight
        if pixel_w is not None:
            core_weight = core_weight * pixel_w
        core_loss = _bce(out["core"], batch["core"], core_weight)
        total = total + 2.0 * core_loss
    else:
        core_loss = total.new_zeros(())
    if spec.has_fine:
        # the fine foreground: BCE (weighted like the coarse one, weights repeated 2×2) + Dice
        fine_w = None if pixel_w is None else F.interpolate(pixel_w, scale_factor=2.0, mode="nearest")
        fine_loss = _bce(out["fine_fg"], batch["fine_fg"], fine_w) + _soft_dice(
            out["fine_fg"], batch["fine_fg"]
        )
        fg_loss = fg_loss + fine_loss
        total = total + fine_loss
        if spec.fine_core:
            # the fine core, weighted like the coarse one (contact band pixels more)
            fine_core_w = (1.0 + (CORE_OBJECT_WEIGHT - 1.0) * batch["fine_fg"]) * batch["fine_core_weight"]
            if fine_w is not None:
                fine_core_w = fine_core_w * fine_w
            fine_core_loss = _bce(out["fine_core"], batch["fine_core"], fine_core_w)
            core_loss = core_loss + fine_core_loss
            total = total + 2.0 * fine_core_loss
    embed_loss = None
    if spec.has_embed:
        if "instance" not in batch:
            msg = "a network with an embedding branch needs the instance ids in its targets (encode_targets with its spec)"
            raise ValueError(msg)
        embed_loss = discriminative_loss(out["embed"], batch["instance"], push_radius_px=embed_push_px)
        total = total + embed_weight * embed_loss  # x 1.0 is exact: weight-1 runs keep their bytes
    parts = LossParts(
        total=float(total.detach()),
        fg=float(fg_loss.detach()),
        center=float(center_loss.detach()),
        offset=float(offset_loss.detach()),
        subcategory=float(sub_loss.detach()),
        kind=float(kind_loss.detach()),
        core=float(core_loss.detach()),
        embed=0.0 if embed_loss is None else float(embed_loss.detach()),
    )
    return total, parts
