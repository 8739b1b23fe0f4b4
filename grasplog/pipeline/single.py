"""``grasplog plan``: the pipeline on one frame read from files, as RESULT.json and an overlay.

RESULT.json::

    {"objects": [{"id", "category", "subcategory", "score", "bbox_px": [x0, y0, x1, y1],
                  "mask_area_px", "depth_m",
                  "grasp": {"center_px": [u, v], "angle_rad", "width_m",
                            "position_camera_m": [x, y, z], "feasible"}}],
     "target_id": ..., "skipped": {"stage": "reason", ...}}

Boxes and areas are those of the refined masks (what depth and grasp worked on);
``depth_m`` is the object's distance along the optical axis by the configured
imputation method (null when no pixel has depth); ``angle_rad`` is the closing axis
(DESIGN.md §3); ``position_camera_m`` is the grasp centre back-projected at the grasp's
depth (seed 000 eqs. 14-16), also when locate is skipped for want of extrinsics.
``grasp`` is null for an object without a grasp; ``target_id`` is 0 when there is none.
``skipped`` names every stage that did not run and why.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import InputError
from grasplog.pipeline.camera_file import load_frame
from grasplog.pipeline.config import PipelineConfig
from grasplog.pipeline.core import Pipeline
from grasplog.pipeline.masks import bbox_of_mask
from grasplog.types import CameraIntrinsics, Grasp, Observation, PipelineOutput

__all__ = ["draw_overlay", "plan_frame", "result_dict"]

_PALETTE = (
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
)


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _position_camera_m(grasp: Grasp, intrinsics: CameraIntrinsics) -> list[float] | None:
    if grasp.pose_camera is not None:
        return [float(v) for v in grasp.pose_camera.position_m]
    z = grasp.depth_m
    if not math.isfinite(z) or z <= 0:
        return None
    from grasplog.pipeline.geometry import back_project

    point = back_project([grasp.center_px], z, intrinsics)[0]
    return [float(point[0]), float(point[1]), float(point[2])]


def result_dict(observation: Observation, output: PipelineOutput) -> dict[str, Any]:
    """The RESULT.json content of one pipeline run (see the module doc)."""
    intr = observation.calibration.color
    ids = output.refined.ids if output.refined is not None else None
    depth_by_id = {}
    if output.object_depths is not None:
        depth_by_id = {o.instance_id: o.depth_m for o in output.object_depths.objects}
    grasp_by_id: dict[int, Grasp] = {}
    if output.candidates is not None:
        grasp_by_id = {g.instance_id: g for g in output.candidates.grasps}
    objects: list[dict[str, Any]] = []
    detections = output.detections.detections if output.detections is not None else ()
    for det in detections:
        mask = ids == det.instance_id if ids is not None else det.mask
        grasp = grasp_by_id.get(det.instance_id)
        grasp_json: dict[str, Any] | None = None
        if grasp is not None:
            grasp_json = {
                "center_px": [float(grasp.center_px[0]), float(grasp.center_px[1])],
                "angle_rad": float(grasp.angle_rad),
                "width_m": _finite_or_none(grasp.width_m),
                "position_camera_m": _position_camera_m(grasp, intr),
                "feasible": bool(grasp.feasible),
            }
        objects.append(
            {
                "id": det.instance_id,
                "category": det.category,
                "subcategory": det.subcategory,
                "score": float(det.score),
                "bbox_px": list(bbox_of_mask(mask)),
                "mask_area_px": int(np.count_nonzero(mask)),
                "depth_m": _finite_or_none(depth_by_id.get(det.instance_id, math.nan)),
                "grasp": grasp_json,
            }
        )
    if output.target is not None:
        target_id = output.target.instance_id
    elif output.candidates is not None:
        target_id = output.candidates.target_id
    elif output.object_depths is not None:
        target_id = output.object_depths.target_id
    else:
        target_id = 0
    skipped = {slot: reason for slot, status, reason in output.status if status == "skipped"}
    return {"objects": objects, "target_id": int(target_id), "skipped": skipped}


def _grasp_corners(grasp: Grasp, *, jaw_px: float) -> npt.NDArray[np.int32]:
    """The grasp rectangle: length = opening along the closing axis, height = jaw width (px)."""
    length = max(grasp.width_px, 4.0)
    rect = (
        (grasp.center_px[0], grasp.center_px[1]),
        (length, max(jaw_px, 3.0)),
        math.degrees(grasp.angle_rad),
    )
    return np.asarray(np.round(cv2.boxPoints(rect)), dtype=np.int32)


def draw_overlay(observation: Observation, output: PipelineOutput) -> npt.NDArray[np.uint8]:
    """The colour frame (RGB) with masks, boxes, classes, grasp rectangles and the target."""
    image = observation.color.rgb().astype(np.float32)
    ids = output.refined.ids if output.refined is not None else None
    detections = output.detections.detections if output.detections is not None else ()
    for det in detections:
        colour = np.array(_PALETTE[(det.instance_id - 1) % len(_PALETTE)], dtype=np.float32)
        mask = ids == det.instance_id if ids is not None else det.mask
        image[mask] = 0.55 * image[mask] + 0.45 * colour
    canvas = np.ascontiguousarray(np.clip(image, 0, 255).astype(np.uint8))
    target_id = output.target.instance_id if output.target is not None else 0
    if target_id == 0 and output.candidates is not None:
        target_id = output.candidates.target_id
    fx = observation.calibration.color.fx
    for det in detections:
        colour_t = _PALETTE[(det.instance_id - 1) % len(_PALETTE)]
        x0, y0, x1, y1 = det.bbox_px
        cv2.rectangle(canvas, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), colour_t, 1)
        label = f"{det.instance_id} {det.category}/{det.subcategory}"
        cv2.putText(
            canvas, label, (x0, max(10, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour_t, 1, cv2.LINE_AA
        )
    grasps = output.candidates.grasps if output.candidates is not None else ()
    for grasp in grasps:
        is_target = grasp.instance_id == target_id
        jaw_px = (
            grasp.jaw_m * fx / grasp.depth_m if math.isfinite(grasp.depth_m) and grasp.depth_m > 0 else 8.0
        )
        corners = _grasp_corners(grasp, jaw_px=jaw_px)
        colour_g = (255, 0, 0) if is_target else ((0, 255, 0) if grasp.feasible else (255, 160, 0))
        cv2.polylines(canvas, [corners], isClosed=True, color=colour_g, thickness=2 if is_target else 1)
        centre = (round(grasp.center_px[0]), round(grasp.center_px[1]))
        if is_target:
            cv2.drawMarker(canvas, centre, (255, 0, 0), cv2.MARKER_CROSS, 16, 2)
            cv2.circle(canvas, centre, 10, (255, 0, 0), 2)
        else:
            cv2.circle(canvas, centre, 3, colour_g, -1)
    return canvas


def _write_text(path: str, text: str) -> None:
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as err:
        msg = f"cannot write {path}: {err.strerror}; choose a writable path for --out"
        raise InputError(msg) from err


def plan_frame(
    *,
    rgb_path: str,
    depth_path: str,
    camera_path: str,
    config: PipelineConfig,
    out_json: str | None = None,
    overlay_png: str | None = None,
) -> dict[str, Any]:
    """Run the pipeline on one frame; write RESULT.json and the overlay when asked; return the result."""
    observation = load_frame(rgb_path=rgb_path, depth_path=depth_path, camera_path=camera_path)
    output = Pipeline(config).run(observation)
    result = result_dict(observation, output)
    if out_json is not None:
        _write_text(out_json, json.dumps(result, indent=2, allow_nan=False) + "\n")
    if overlay_png is not None:
        canvas = draw_overlay(observation, output)
        ok = False
        try:
            ok = bool(cv2.imwrite(overlay_png, np.ascontiguousarray(canvas[:, :, ::-1])))
        except cv2.error:
            ok = False
        if not ok:
            msg = f"cannot write the overlay {overlay_png}; give a writable path ending in .png"
            raise InputError(msg)
    return result
