"""Export rendered scenes as a dataset: a documented folder layout and COCO JSON.

Layout of ``out_dir`` (``NNNNNN`` is the scene's index, zero-padded to six digits)::

    dataset.json                 manifest: format name and version, categories, scenes
    images/NNNNNN.png            colour image (RGB, 8-bit)
    depth/NNNNNN.png             measured depth, 16-bit, depth-stream pixels, units of
                                 ``depth_scale_m`` (0 = missing)
    depth_clean/NNNNNN.png       noise-free depth in colour pixels, 16-bit, 0.1 mm units
    backgrounds/NNNNNN.png       background plate (the same view with no objects)
    masks/NNNNNN.png             instance ids in colour pixels, 16-bit (0 = background)
    labels/NNNNNN.json           per scene: calibration, objects (class, box, pose, true
                                 depth, occlusion, grasp rectangles), markers
    annotations/instances.json   COCO instance segmentation (with ``coco=True``)

The COCO file has one category per subcategory (DESIGN.md §4; ``supercategory`` is the
category), masks as compressed RLE (``{"size": [h, w], "counts": "..."}``, column-major,
the encoding of the COCO API), ``iscrowd`` 0, boxes as ``[x, y, w, h]``, and each
annotation's grasps and kind under ``"grasplog"``. Every JSON file is written with
sorted keys, so an export is byte-reproducible.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.synthetic import GraspRect, Scene
from grasplog.errors import DatasetError
from grasplog.types import SUBCATEGORIES, SUBCATEGORY_TO_CATEGORY, BoolMask

__all__ = ["COCO_CATEGORIES", "FORMAT_NAME", "FORMAT_VERSION", "decode_rle", "encode_rle", "export_dataset"]

FORMAT_NAME = "grasplog-synthetic"
FORMAT_VERSION = 1
#: COCO categories: one per subcategory, ids from 1 in DESIGN.md §4's order.
COCO_CATEGORIES: tuple[dict[str, Any], ...] = tuple(
    {"id": i + 1, "name": sub, "supercategory": SUBCATEGORY_TO_CATEGORY[sub]}
    for i, sub in enumerate(SUBCATEGORIES)
)
_CATEGORY_ID = {c["name"]: c["id"] for c in COCO_CATEGORIES}
_CLEAN_DEPTH_UNIT_M = 0.0001


def encode_rle(mask: BoolMask) -> dict[str, Any]:
    """COCO compressed RLE of a boolean mask (column-major runs, first run of zeros)."""
    h, w = mask.shape
    flat = np.asarray(mask, dtype=np.uint8).flatten(order="F")
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0] == 1:
        counts = [0, *counts]
    chars = []
    for i, count in enumerate(counts):
        x = int(count) - (int(counts[i - 2]) if i > 2 else 0)
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            chars.append(chr(c + 48))
    return {"size": [int(h), int(w)], "counts": "".join(chars)}


def decode_rle(rle: dict[str, Any]) -> BoolMask:
    """The boolean mask of a COCO compressed (string) or uncompressed (list) RLE."""
    try:
        h, w = (int(v) for v in rle["size"])
        raw = rle["counts"]
    except (KeyError, TypeError, ValueError) as err:
        message = (
            f"expected an RLE with 'size' [h, w] and 'counts', got {rle!r:.80}; pass a COCO segmentation"
        )
        raise DatasetError(message) from err
    counts: list[int] = []
    if isinstance(raw, str):
        p = 0
        while p < len(raw):
            x, k, more = 0, 0, True
            c = 0
            while more:
                c = ord(raw[p]) - 48
                x |= (c & 0x1F) << (5 * k)
                more = bool(c & 0x20)
                p += 1
                k += 1
                if not more and (c & 0x10):
                    x |= -1 << (5 * k)
            if len(counts) > 2:
                x += counts[-2]
            counts.append(x)
    else:
        counts = [int(c) for c in raw]
    if sum(counts) != h * w or any(c < 0 for c in counts):
        message = f"expected RLE counts summing to {h}×{w} = {h * w}, got {sum(counts)}; the RLE is corrupt"
        raise DatasetError(message)
    values = np.zeros(len(counts), dtype=np.uint8)
    values[1::2] = 1
    flat = np.repeat(values, counts)
    return np.asarray(flat.reshape((w, h)).T, dtype=np.bool_)


def _rect_json(rect: GraspRect) -> dict[str, Any]:
    return {
        "center_px": list(rect.center_px),
        "angle_rad": rect.angle_rad,
        "width_px": rect.width_px,
        "jaw_px": rect.jaw_px,
        "width_m": rect.width_m,
        "jaw_m": rect.jaw_m,
        "label": rect.label,
        "point_world_m": list(rect.point_world_m),
        "depth_m": rect.depth_m,
    }


def _intrinsics_json(intr: Any) -> dict[str, Any]:
    return {
        "width": intr.width,
        "height": intr.height,
        "fx": intr.fx,
        "fy": intr.fy,
        "cx": intr.cx,
        "cy": intr.cy,
        "distortion_model": intr.distortion_model,
        "distortion": list(intr.distortion),
        "frame_id": intr.frame_id,
    }


def _matrix(m: npt.NDArray[np.float64] | None) -> list[list[float]] | None:
    return None if m is None else [[float(x) for x in row] for row in np.asarray(m)]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _bbox_xyxy(mask: BoolMask) -> tuple[int, int, int, int] | None:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _labels_json(scene: Scene, index: int) -> dict[str, Any]:
    calib = scene.observation.calibration
    spec = scene.spec
    objects = []
    for t in scene.truth:
        bbox = _bbox_xyxy(t.mask)
        objects.append(
            {
                "instance_id": t.instance_id,
                "kind": t.kind,
                "category": t.category,
                "subcategory": t.subcategory,
                "bbox_px": list(bbox) if bbox else None,
                "area_px": int(t.mask.sum()),
                "true_depth_m": _finite(t.true_depth_m),
                "occluded_fraction": t.occluded_fraction,
                "height_m": t.height_m,
                "base_z_m": t.base_z_m,
                "T_world_from_object": _matrix(t.T_world_from_object),
                "grasps": [_rect_json(g) for g in t.grasps],
            }
        )
    markers = [
        {
            "kind": m.kind,
            "corners_px": m.corners_px.tolist(),
            "corners_world_m": m.corners_world_m.tolist(),
            "T_world_from_object": _matrix(m.T_world_from_object),
        }
        for m in scene.markers
    ]
    return {
        "index": index,
        "stamp_ns": scene.stamp_ns,
        "spec": {
            "camera": spec.camera,
            "width": spec.width,
            "height": spec.height,
            "mount": spec.mount,
            "background": spec.background,
            "lighting": spec.lighting,
            "noise": spec.noise,
            "hole_rate": spec.hole_rate,
            "seed": spec.seed,
        },
        "calibration": {
            "color": _intrinsics_json(calib.color),
            "depth": _intrinsics_json(calib.depth),
            "color_to_depth": _matrix(calib.color_to_depth),
            "depth_scale_m": calib.depth_scale_m,
            "native_depth_unit_m": calib.native_depth_unit_m,
            "mount": calib.mount,
            "T_world_from_camera": _matrix(calib.T_world_from_camera),
            "T_base_from_world": _matrix(calib.T_base_from_world),
            "T_tool0_from_camera": _matrix(calib.T_tool0_from_camera),
        },
        "clean_depth_unit_m": _CLEAN_DEPTH_UNIT_M,
        "objects": objects,
        "markers": markers,
    }


def _write_png(path: Path, image: npt.NDArray[Any]) -> None:
    if image.ndim == 3:
        image = np.ascontiguousarray(image[:, :, ::-1])  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        message = f"expected to encode {path.name} as PNG, got a failure from OpenCV; check the image dtype"
        raise DatasetError(message)
    path.write_bytes(buf.tobytes())


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, sort_keys=True, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def export_dataset(scenes: Iterable[Scene], out_dir: str | Path, *, coco: bool = True) -> Path:
    """Write scenes in the layout of this module's docstring; returns ``out_dir``.

    An existing non-empty ``out_dir`` holding no ``dataset.json`` is refused, so an
    export never mixes with unrelated files.
    """
    root = Path(out_dir)
    if root.exists() and any(root.iterdir()) and not (root / "dataset.json").exists():
        message = (
            f"expected an empty or earlier export folder, got {root} with other files; pick a new folder"
        )
        raise DatasetError(message)
    folders = ("images", "depth", "depth_clean", "backgrounds", "masks", "labels")
    try:
        for name in (*folders, "annotations"):
            (root / name).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        message = (
            f"expected to create the export folders under {root}, got {err}; check the path and permissions"
        )
        raise DatasetError(message) from err
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    manifest_scenes: list[dict[str, Any]] = []
    try:
        for index, scene in enumerate(scenes):
            name = f"{index:06d}"
            _write_png(root / "images" / f"{name}.png", scene.observation.color.rgb())
            if scene.observation.depth is not None and scene.observation.depth.raw.dtype == np.uint16:
                _write_png(root / "depth" / f"{name}.png", scene.observation.depth.raw)
            clean = np.clip(np.round(scene.clean_depth_m / _CLEAN_DEPTH_UNIT_M), 0, 65535).astype(np.uint16)
            _write_png(root / "depth_clean" / f"{name}.png", clean)
            _write_png(root / "backgrounds" / f"{name}.png", scene.background_plate.rgb())
            _write_png(root / "masks" / f"{name}.png", scene.instance_ids)
            _write_json(root / "labels" / f"{name}.json", _labels_json(scene, index))
            h, w = scene.instance_ids.shape
            image_id = index + 1
            images.append({"id": image_id, "file_name": f"images/{name}.png", "width": w, "height": h})
            manifest_scenes.append(
                {"index": index, "name": name, "seed": scene.spec.seed, "objects": len(scene.truth)}
            )
            for t in scene.truth:
                bbox = _bbox_xyxy(t.mask)
                if bbox is None:
                    continue
                x0, y0, x1, y1 = bbox
                annotations.append(
                    {
                        "id": len(annotations) + 1,
                        "image_id": image_id,
                        "category_id": _CATEGORY_ID[t.subcategory],
                        "segmentation": encode_rle(t.mask),
                        "area": int(t.mask.sum()),
                        "bbox": [x0, y0, x1 - x0, y1 - y0],
                        "iscrowd": 0,
                        "grasplog": {
                            "instance_id": t.instance_id,
                            "kind": t.kind,
                            "category": t.category,
                            "grasps": [_rect_json(g) for g in t.grasps],
                        },
                    }
                )
        if coco:
            _write_json(
                root / "annotations" / "instances.json",
                {
                    "info": {"description": "grasplog synthetic scenes", "version": str(FORMAT_VERSION)},
                    "images": images,
                    "annotations": annotations,
                    "categories": list(COCO_CATEGORIES),
                },
            )
        _write_json(
            root / "dataset.json",
            {
                "format": FORMAT_NAME,
                "version": FORMAT_VERSION,
                "categories": list(COCO_CATEGORIES),
                "scenes": manifest_scenes,
            },
        )
    except OSError as err:
        message = f"expected to write the dataset under {root}, got {err}; check free space and permissions"
        raise DatasetError(message) from err
    return root
