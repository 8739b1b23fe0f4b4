"""Metric gripper openings from an object's 3-D points on the table plane.

A camera looking obliquely at a box sees its front face wide in the image while the box
is thin along the line of sight: an image-plane width × depth / f overstates the
opening. Here the object's measured depth pixels are back-projected into the camera
frame (seed 000 eqs. 14-16), their height above the table plane is taken, and the points
standing on the table are projected onto the plane: the object's *footprint*, in metres,
in a 2-D basis of the plane. A top-down grasp closes along a direction of that plane.

- :func:`object_footprint` builds the footprint of one mask;
- :func:`plane_direction` maps an image closing axis through a grasp centre onto the plane;
- :func:`band_extent_m` is the opening along a plane direction within the jaws' band;
- :func:`narrowest_direction` is the direction needing the smallest opening (seed 002's
  rotation search on the footprint's hull, in metres);
- :func:`image_angle_rad` maps a plane direction back to the image's closing axis;
- :func:`top_center_px` is a depth-aware grasp centre: on the axis of the object's top,
  a set distance below it (a standing bottle is held near its top, not at the middle of
  its silhouette).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.pipeline.rotation_search import rotation_search
from grasplog.pipeline.tableplane import TablePlane
from grasplog.types import BoolMask, CameraIntrinsics, FloatArray, normalize_angle_rad

__all__ = [
    "Footprint",
    "band_extent_m",
    "image_angle_rad",
    "narrowest_direction",
    "object_footprint",
    "plane_direction",
    "plane_point",
    "silhouette_pad_m",
    "top_center_px",
]


@dataclass(frozen=True, slots=True, eq=False)
class Footprint:
    """An object's 3-D points standing on the table, projected onto the table plane.

    Attributes:
        points_m: (N, 2) plane coordinates (m) in the basis ``basis``.
        basis: (2, 3) orthonormal rows spanning the plane, camera optical frame.
        normal: Unit plane normal, towards the camera.
        offset_m: Plane offset (``normal · p + offset_m = 0`` on the plane).
        top_m: (N,) heights of the points above the plane (m).
        points_camera_m: (N, 3) the points themselves (camera frame, m).
        hull_m: (M, 2) convex hull of ``points_m``, counter-clockwise: the solid's footprint
            as far as the camera sees it (the hidden far side of a box is closed by it).
        eroded_px: The erosion radius the mask was shrunk by (px): extents measured on the
            points miss about ``2 · eroded_px + 1`` pixels of the silhouette (see
            :func:`silhouette_pad_m`).
    """

    points_m: FloatArray
    basis: FloatArray
    normal: FloatArray
    offset_m: float
    top_m: FloatArray
    points_camera_m: FloatArray
    hull_m: FloatArray
    eroded_px: int = 0


def _basis(normal: FloatArray) -> FloatArray:
    # The camera's +x projected onto the plane is the first axis (any fixed choice works).
    nx, ny, nz = float(normal[0]), float(normal[1]), float(normal[2])
    hx, hy, hz = (1.0, 0.0, 0.0) if abs(nx) < 0.9 else (0.0, 1.0, 0.0)
    dot = hx * nx + hy * ny + hz * nz
    ax, ay, az = hx - dot * nx, hy - dot * ny, hz - dot * nz
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax / norm, ay / norm, az / norm
    # e2 = normal × e1 (written out: np.cross costs more than the rest of the footprint).
    return np.array([[ax, ay, az], [ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax]])


def object_footprint(
    *,
    depth_m: npt.NDArray[np.float32],
    mask: BoolMask,
    bbox_px: tuple[int, int, int, int],
    intrinsics: CameraIntrinsics,
    plane: TablePlane,
    min_height_m: float = 0.004,
    erode_px: int = 2,
    max_points: int = 1500,
    min_points: int = 30,
) -> Footprint | None:
    """The footprint of one object, or None with fewer than ``min_points`` points above the table.

    Args:
        depth_m: Depth on the colour grid (m, 0 = missing).
        mask: The object's mask on the same grid; ``bbox_px`` (x0, y0, x1, y1) encloses it.
        intrinsics: Colour intrinsics (distortion is ignored: the error is far below a jaw's).
        plane: The table plane in the camera frame.
        min_height_m: Points lower than this above the table are the table, not the object.
        erode_px: The mask is eroded by this radius first: silhouette pixels mix the
            object's depth with the background's ("flying pixels").
        max_points: About this many points at most are kept (every k-th row and column).
    """
    height, width = mask.shape
    x0, y0 = max(0, int(bbox_px[0])), max(0, int(bbox_px[1]))
    x1, y1 = min(width, int(bbox_px[2])), min(height, int(bbox_px[3]))
    if x1 <= x0 or y1 <= y0:
        return None
    crop = np.ascontiguousarray(mask[y0:y1, x0:x1], dtype=np.uint8)
    if erode_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode_px + 1, 2 * erode_px + 1))
        eroded = np.asarray(
            cv2.erode(crop, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0), dtype=np.uint8
        )
        if np.count_nonzero(eroded) >= min_points:
            crop = eroded
        else:
            erode_px = 0
    depth_crop = depth_m[y0:y1, x0:x1]
    measured = (crop > 0) & (depth_crop > 0)
    # A regular grid subsample of at most about max_points pixels (every step-th row and column).
    step = max(1, math.ceil(math.sqrt(np.count_nonzero(measured) / max_points)))
    rows, cols = np.nonzero(measured[::step, ::step])
    if rows.size < min_points:
        return None
    rows, cols = rows * step, cols * step
    z = depth_crop[rows, cols].astype(np.float64)
    x = (cols + x0 - intrinsics.cx) * z / intrinsics.fx
    y = (rows + y0 - intrinsics.cy) * z / intrinsics.fy
    normal = np.asarray(plane.normal, dtype=np.float64)
    heights = x * normal[0] + y * normal[1] + z * normal[2] + plane.offset_m
    keep = heights >= min_height_m
    if int(np.count_nonzero(keep)) < min_points:
        return None
    points = np.stack([x[keep], y[keep], z[keep]], axis=1)
    basis = _basis(normal)
    flat = np.stack(
        [
            points[:, 0] * basis[0, 0] + points[:, 1] * basis[0, 1] + points[:, 2] * basis[0, 2],
            points[:, 0] * basis[1, 0] + points[:, 1] * basis[1, 1] + points[:, 2] * basis[1, 2],
        ],
        axis=1,
    )
    return Footprint(
        points_m=flat,
        basis=basis,
        normal=normal,
        offset_m=float(plane.offset_m),
        top_m=heights[keep],
        points_camera_m=points,
        hull_m=cv2.convexHull(flat.astype(np.float32)).reshape(-1, 2).astype(np.float64),
        eroded_px=max(0, erode_px),
    )


def silhouette_pad_m(footprint: Footprint, intrinsics: CameraIntrinsics, *, depth_m: float) -> float:
    """What an extent between pixel centres of the eroded mask misses of the silhouette (m).

    Erosion takes ``eroded_px`` pixels off each side, and an extent between the outermost
    pixel centres misses half a pixel on each side (a pixel is a unit square, as in
    :func:`grasplog.pipeline.grasp_rules.opening_along`): ``(2 · eroded_px + 1)`` pixels
    at the object's depth.
    """
    f_mean = (intrinsics.fx + intrinsics.fy) / 2.0
    return (2 * footprint.eroded_px + 1) * depth_m / f_mean


def _ray(intrinsics: CameraIntrinsics, u: float, v: float) -> FloatArray:
    return np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0])


def plane_point(
    footprint: Footprint, intrinsics: CameraIntrinsics, *, center_px: tuple[float, float], depth_m: float
) -> FloatArray:
    """Plane coordinates (m) of the grasp centre: its pixel back-projected at ``depth_m``."""
    point = _ray(intrinsics, *center_px) * depth_m
    out: FloatArray = footprint.basis @ point
    return out


def plane_direction(
    footprint: Footprint,
    intrinsics: CameraIntrinsics,
    *,
    center_px: tuple[float, float],
    depth_m: float,
    angle_rad: float,
) -> FloatArray:
    """Unit plane direction (2-vector) of the image closing axis ``angle_rad`` through ``center_px``.

    The axis is the image line through the centre; both its points one pixel either side
    are back-projected at ``depth_m`` and their difference is projected onto the plane.
    """
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    ahead = _ray(intrinsics, center_px[0] + c, center_px[1] + s)
    behind = _ray(intrinsics, center_px[0] - c, center_px[1] - s)
    flat = footprint.basis @ ((ahead - behind) * depth_m)
    norm = float(np.hypot(flat[0], flat[1]))
    if norm < 1e-12:
        return np.array([1.0, 0.0])
    out: FloatArray = flat / norm
    return out


def band_extent_m(
    footprint: Footprint,
    *,
    center_m: FloatArray,
    direction: FloatArray,
    jaw_m: float,
) -> float | None:
    """Opening (m) along ``direction`` of the footprint's hull within the jaws' band.

    The band is the strip ``|offset across the direction from center_m| ≤ jaw_m / 2``;
    the opening is the extent along the direction of the hull clipped to that strip (the
    jaws close on the solid, whose far side the hull closes). None when the strip misses
    the hull.
    """
    rel = footprint.hull_m - center_m
    along = rel[:, 0] * direction[0] + rel[:, 1] * direction[1]
    across = rel[:, 1] * direction[0] - rel[:, 0] * direction[1]
    half = jaw_m / 2.0
    kept = [along[np.abs(across) <= half]]
    # The next vertex of each (the hull is closed: the last one's next is the first).
    nxt_along = np.concatenate((along[1:], along[:1]))
    nxt_across = np.concatenate((across[1:], across[:1]))
    for bound in (-half, half):
        a, b = across - bound, nxt_across - bound
        crossing = a * b < 0
        if crossing.any():
            t = a[crossing] / (a[crossing] - b[crossing])
            kept.append(along[crossing] + t * (nxt_along[crossing] - along[crossing]))
    values = np.concatenate(kept)
    if values.size == 0:
        return None
    return float(values.max() - values.min())


def narrowest_direction(
    footprint: Footprint, *, step_deg: float = 1.0
) -> tuple[FloatArray, float, FloatArray]:
    """The plane direction needing the smallest opening: (unit direction, opening m, box centre m).

    Seed 002's rotation search (eqs. 17-22) on the footprint's convex hull, in metres.
    """
    found = rotation_search(footprint.hull_m, step_deg=step_deg, pixel_extent=False)
    direction = np.array([math.cos(found.angle_rad), math.sin(found.angle_rad)])
    return direction, float(found.width_px), np.array(found.box_center_px)


def image_angle_rad(
    footprint: Footprint,
    intrinsics: CameraIntrinsics,
    *,
    center_px: tuple[float, float],
    depth_m: float,
    direction: FloatArray,
) -> float:
    """The image closing axis (rad, [-π/2, π/2)) of a plane direction through ``center_px``."""
    point = _ray(intrinsics, *center_px) * depth_m
    step = 0.01 * (direction[0] * footprint.basis[0] + direction[1] * footprint.basis[1])
    ahead, behind = point + step, point - step
    du = intrinsics.fx * (ahead[0] / ahead[2] - behind[0] / behind[2])
    dv = intrinsics.fy * (ahead[1] / ahead[2] - behind[1] / behind[2])
    return normalize_angle_rad(math.atan2(dv, du))


def top_center_px(
    footprint: Footprint,
    intrinsics: CameraIntrinsics,
    *,
    below_top_m: float,
) -> tuple[tuple[float, float], FloatArray] | None:
    """The image pixel of the grasp point ``below_top_m`` under the object's top, on its axis.

    The axis is the centre of the footprint hull's narrowest box (a standing bottle's
    circle, a box's rectangle); the top is the 99th percentile of the points' heights (a
    stray pixel does not count). The point on the axis at ``top - below_top_m`` above the
    table is projected into the image (pinhole, no distortion). Returns that pixel and the
    axis's plane coordinates (m); None when the point falls behind the camera.
    """
    top = float(np.quantile(footprint.top_m, 0.99))
    _, _, axis = narrowest_direction(footprint)
    height = max(0.0, top - below_top_m)
    point = axis[0] * footprint.basis[0] + axis[1] * footprint.basis[1]
    point = point + (height - footprint.offset_m) * footprint.normal
    if point[2] <= 1e-6:
        return None
    pixel = (
        float(intrinsics.fx * point[0] / point[2] + intrinsics.cx),
        float(intrinsics.fy * point[1] / point[2] + intrinsics.cy),
    )
    return pixel, np.asarray(axis, dtype=np.float64)
