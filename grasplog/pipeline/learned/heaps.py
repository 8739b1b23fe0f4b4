"""The heap pass of the learned segmenter: heaps of small tools segmented again, zoomed.

At the network's input scale (0.8 of a 640-wide frame, output 0.4) a screw is one output
pixel wide and a nut's ring two: a heap of same-colour tools decodes as one or two
instances (the core seeds' ceiling on tools is 0.17, ``benchmarks/segmenter_ceiling.py``;
v10 scores 0.075, and a network with embeddings at that scale 0.08). The heap
pass groups the first pass's instances whose boxes meet into regions, keeps those made
mostly of small tools (:data:`HEAP_KINDS`, by area), crops each (a box of at most
``max_side_px`` frame pixels, so the cost is bounded), runs a network trained on zoomed
heaps on the crop resized ``scale`` times and puts its instances in place of the first
pass's where it finds more of them.

This module holds the geometry (which regions, which crop, what replaces what); the
stage runs the network.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import TypeVar

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.pipeline.learned.inference import RawInstance

__all__ = [
    "HEAP_KINDS",
    "LOOK_OVERLAP",
    "ORIENTATIONS",
    "Heap",
    "find_heaps",
    "in_region",
    "oriented",
    "pool_looks",
    "replace_heaps",
    "shifted",
    "unoriented",
]

T = TypeVar("T")
G = TypeVar("G", bound=np.generic)

#: The orientations a heap look can see its crop in (``segment.heap_orientations``).
ORIENTATIONS = ("lr", "ud", "rot90", "rot180", "rot270", "tr", "atr")

#: Object kinds of the synthetic cell's ``tools`` heaps: a region whose first-pass
#: instances are mostly these (by area) is segmented again, zoomed.
HEAP_KINDS: tuple[str, ...] = ("screw", "nut", "washer", "hex_key", "wrench")

#: First-pass instances whose boxes come within this many frame pixels of each other
#: form one region (a heap's instances need not touch: the first pass leaves gaps).
_JOIN_PX = 8

#: The crop reaches this far (frame pixels) beyond the region.
_MARGIN_PX = 12

#: Pooling two looks at a heap, an instance is dropped when more than this share of it,
#: or of an instance kept before it, lies in that one (a merged pair holds each tool).
LOOK_OVERLAP = 0.3


@dataclass(frozen=True, slots=True, eq=False)
class Heap:
    """One region to segment again.

    Attributes:
        box: (x0, y0, x1, y1) crop in frame pixels, its sides multiples of the pass's
            quantum (the zoomed crop is a multiple of 32 network pixels).
        members: Indices of the first-pass instances it replaces.
        region: H×W mask of the region (the members' masks, joined).
    """

    box: tuple[int, int, int, int]
    members: tuple[int, ...]
    region: npt.NDArray[np.bool_]


def _snap(lo: int, hi: int, quantum: int, limit: int) -> tuple[int, int] | None:
    """[lo, hi) grown to a multiple of ``quantum`` about its centre, inside [0, limit)."""
    size = -(-(hi - lo) // quantum) * quantum
    if size > limit:
        return None
    start = min(max(0, (lo + hi - size) // 2), limit - size)
    return start, start + size


def _groups(boxes: Sequence[tuple[int, int, int, int]]) -> list[list[int]]:
    """Indices of ``boxes`` in groups whose boxes, grown by ``_JOIN_PX``, overlap
    (transitively), each group in index order, groups by their first index."""
    parent = list(range(len(boxes)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, a in enumerate(boxes):
        for j in range(i + 1, len(boxes)):
            b = boxes[j]
            if (
                a[0] - _JOIN_PX < b[2] + _JOIN_PX
                and b[0] - _JOIN_PX < a[2] + _JOIN_PX
                and a[1] - _JOIN_PX < b[3] + _JOIN_PX
                and b[1] - _JOIN_PX < a[3] + _JOIN_PX
            ):
                ri, rj = root(i), root(j)
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)
    out: dict[int, list[int]] = {}
    for i in range(len(boxes)):
        out.setdefault(root(i), []).append(i)
    return list(out.values())


def find_heaps(
    instances: Sequence[RawInstance],
    kinds: Sequence[str],
    *,
    width: int,
    height: int,
    max_side_px: int,
    quantum_px: int,
    min_area_px: int = 0,
    lone_min_area_px: int = 0,
    lone_kinds: Collection[str] | None = None,
) -> list[Heap]:
    """The regions of ``instances`` (first pass) to segment again: groups of instances
    whose boxes overlap (within a few pixels), mostly :data:`HEAP_KINDS` by area
    (``kinds``: the network's kind names), covering at least ``min_area_px`` frame pixels
    together (``lone_min_area_px`` for a group of one instance of ``lone_kinds``, all
    kinds when None; a lone instance of another heap kind needs ``min_area_px`` only: no
    single screw, nut, washer or hex key is that large, so it is a heap the first pass
    saw as one blob), whose box is at most
    ``max_side_px`` on either side; each crop is the box with a margin, its sides
    multiples of ``quantum_px``."""
    if not instances:
        return []
    groups = _groups([inst.bbox_px for inst in instances])
    heaps: list[Heap] = []
    for group in groups:
        area = np.array([instances[i].mask.sum() for i in group], np.float64)
        tools = np.array([kinds[instances[i].kind_index] in HEAP_KINDS for i in group])
        lone = len(group) == 1 and (lone_kinds is None or kinds[instances[group[0]].kind_index] in lone_kinds)
        least = max(min_area_px, lone_min_area_px) if lone else min_area_px
        if area[tools].sum() < 0.5 * area.sum() or area.sum() < least:
            continue
        x0 = min(instances[i].bbox_px[0] for i in group) - _MARGIN_PX
        y0 = min(instances[i].bbox_px[1] for i in group) - _MARGIN_PX
        x1 = max(instances[i].bbox_px[2] for i in group) + _MARGIN_PX
        y1 = max(instances[i].bbox_px[3] for i in group) + _MARGIN_PX
        if max(x1 - x0, y1 - y0) > max_side_px + 2 * _MARGIN_PX:
            continue
        xs_ = _snap(max(0, x0), min(width, x1), quantum_px, width)
        ys_ = _snap(max(0, y0), min(height, y1), quantum_px, height)
        if xs_ is None or ys_ is None:
            continue
        region = np.zeros((height, width), bool)
        for i in group:
            region |= instances[i].mask
        heaps.append(Heap(box=(xs_[0], ys_[0], xs_[1], ys_[1]), members=tuple(group), region=region))
    return heaps


def pool_looks(
    looks: Sequence[Sequence[tuple[RawInstance, T]]], *, max_overlap: float = LOOK_OVERLAP
) -> list[tuple[RawInstance, T]]:
    """The instances of several looks at one crop (each with what goes with it), highest
    score first, each dropped when more than ``max_overlap`` of it or of an instance
    kept before it lies in that one (non-maximum suppression by containment: a look's
    merged pair of tools and the other look's two tools cannot both stay); ties keep
    the earlier look's."""
    order = sorted(
        ((inst, extra) for look in looks for inst, extra in look), key=lambda pair: -pair[0].score
    )  # stable: the first look's first
    kept: list[tuple[RawInstance, T]] = []
    areas: list[int] = []
    for inst, extra in order:
        area = int(inst.mask.sum())
        if area == 0:
            continue
        bx = inst.bbox_px
        clear = True
        for (other, _), other_area in zip(kept, areas, strict=True):
            ob = other.bbox_px
            if bx[0] >= ob[2] or ob[0] >= bx[2] or bx[1] >= ob[3] or ob[1] >= bx[3]:
                continue
            x0, y0, x1, y1 = max(bx[0], ob[0]), max(bx[1], ob[1]), min(bx[2], ob[2]), min(bx[3], ob[3])
            inter = int(np.count_nonzero(inst.mask[y0:y1, x0:x1] & other.mask[y0:y1, x0:x1]))
            if inter > max_overlap * min(area, other_area):
                clear = False
                break
        if clear:
            kept.append((inst, extra))
            areas.append(area)
    return kept


def shifted(
    instances: Sequence[RawInstance], box: tuple[int, int, int, int], width: int, height: int
) -> list[RawInstance]:
    """Instances decoded on the crop ``box`` as instances of the whole frame."""
    x0, y0, x1, y1 = box
    out = []
    for inst in instances:
        mask = np.zeros((height, width), bool)
        mask[y0:y1, x0:x1] = inst.mask
        bx = inst.bbox_px
        out.append(
            RawInstance(
                mask=mask,
                bbox_px=(bx[0] + x0, bx[1] + y0, bx[2] + x0, bx[3] + y0),
                score=inst.score,
                subcategory_index=inst.subcategory_index,
                subcategory_prob=inst.subcategory_prob,
                kind_index=inst.kind_index,
                kind_prob=inst.kind_prob,
                subcategory_probs=inst.subcategory_probs,
            )
        )
    return out


def oriented(image: npt.NDArray[G], orientation: str) -> npt.NDArray[G]:
    """``image`` (h×w or h×w×C) as a look of ``segment.heap_orientations`` sees it
    (contiguous): ``lr`` mirrored left to right, ``ud`` upside down, ``rot90``,
    ``rot180``, ``rot270`` turned that many degrees anticlockwise, ``tr`` mirrored about
    the main diagonal (transposed), ``atr`` about the other one (``rot90``, ``rot270``,
    ``tr`` and ``atr`` swap width and height)."""
    if orientation not in ORIENTATIONS:
        msg = f"a heap look's orientation must be one of {', '.join(ORIENTATIONS)}, got {orientation!r}"
        raise ValueError(msg)
    if orientation.startswith("rot"):
        return np.ascontiguousarray(np.rot90(image, int(orientation[3:]) // 90, axes=(0, 1)))
    if orientation in ("tr", "atr"):
        return np.ascontiguousarray(np.swapaxes(image if orientation == "tr" else image[::-1, ::-1], 0, 1))
    return np.ascontiguousarray(image[:, ::-1] if orientation == "lr" else image[::-1])


def unoriented(
    instances: Sequence[RawInstance], orientation: str, width: int, height: int
) -> list[RawInstance]:
    """Instances decoded on a ``width``×``height`` crop seen with ``orientation`` (see
    :func:`oriented`), as instances of the crop itself: masks and boxes turned back."""
    back = {"rot90": "rot270", "rot270": "rot90"}.get(orientation, orientation)
    out = []
    for inst in instances:
        x0, y0, x1, y1 = inst.bbox_px  # on the oriented crop
        box = {
            "lr": (width - x1, y0, width - x0, y1),
            "ud": (x0, height - y1, x1, height - y0),
            "rot180": (width - x1, height - y1, width - x0, height - y0),
            # rot90: oriented (x, y) = (y, width - 1 - x) of the crop
            "rot90": (width - y1, x0, width - y0, x1),
            # rot270: oriented (x, y) = (height - 1 - y, x) of the crop
            "rot270": (y0, height - x1, y1, height - x0),
            # tr: oriented (x, y) = (y, x); atr: (height - 1 - y, width - 1 - x)
            "tr": (y0, x0, y1, x1),
            "atr": (width - y1, height - x1, width - y0, height - x0),
        }[orientation]
        out.append(dataclasses.replace(inst, mask=oriented(inst.mask, back), bbox_px=box))
    return out


def in_region(heap: Heap, instances: Sequence[RawInstance]) -> list[bool]:
    """Whether each of ``instances`` (frame coordinates) lies mostly (half its pixels or
    more) inside the heap's region grown by the crop margin: a neighbour the crop cut
    does not."""
    kernel = np.ones((2 * _MARGIN_PX + 1, 2 * _MARGIN_PX + 1), np.uint8)
    near = cv2.dilate(heap.region.astype(np.uint8), kernel) > 0
    return [
        bool((area := int(inst.mask.sum())) and int((inst.mask & near).sum()) >= 0.5 * area)
        for inst in instances
    ]


def replace_heaps(
    instances: Sequence[RawInstance],
    heaps: Sequence[Heap],
    zoomed: Sequence[Sequence[RawInstance]],
    *,
    min_score: float = 0.0,
) -> list[RawInstance]:
    """The first pass's instances with each heap's members replaced by the heap pass's
    instances (``zoomed[k]``, frame coordinates) that lie mostly inside the heap's region
    grown by the crop margin (a neighbour the crop cut is left to the first pass), when
    the heap pass finds more instances there than the first pass, counting only those
    scoring ``min_score`` or more (it is there to split heaps; a lone tool keeps the first
    pass's instance and its calibrated score, and a region the heap network only cuts
    into pieces it is unsure of stays the first pass's); highest score first."""
    out: list[RawInstance] = []
    replaced: set[int] = set()
    for heap, found in zip(heaps, zoomed, strict=True):
        inside = [inst for inst, ok in zip(found, in_region(heap, found), strict=True) if ok]
        if sum(inst.score >= min_score for inst in inside) > len(heap.members):
            out.extend(inside)
            replaced.update(heap.members)
    out.extend(inst for i, inst in enumerate(instances) if i not in replaced)
    out.sort(key=lambda inst: -inst.score)
    return out
