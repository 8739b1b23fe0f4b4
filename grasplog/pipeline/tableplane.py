"""The table plane from depth: RANSAC with a local seeded generator, then least squares.

Heights are signed distances to the plane in metres, positive on the camera's side, so
that an object standing on the table has positive height wherever depth is measured.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from grasplog.types import CameraIntrinsics

__all__ = [
    "TablePlane",
    "fit_plane_lsq",
    "fit_table_plane",
    "pixel_rays",
    "plane_heights_m",
    "signed_distances_m",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TablePlane:
    """The plane ``normal · p + offset_m = 0`` in the camera optical frame.

    ``normal`` is a unit vector pointing to the camera's side (``offset_m`` > 0 is the
    camera's distance to the plane); ``inlier_fraction`` is the share of the sampled
    points within the inlier distance.
    """

    normal: tuple[float, float, float]
    offset_m: float
    inlier_fraction: float


def pixel_rays(intrinsics: CameraIntrinsics, *, height: int, width: int, step: int) -> tuple[F32, F32]:
    """Normalised ray coordinates ``((u - cx) / fx, (v - cy) / fy)`` of a pixel grid.

    The grid samples every ``step``-th pixel of the full ``width``×``height`` image
    starting at (0, 0); both arrays are ``(ceil(height/step), ceil(width/step))``. They
    depend on the camera only, so they are computed once per camera and grid and
    returned read-only.
    """
    return _pixel_rays(
        fx=float(intrinsics.fx),
        fy=float(intrinsics.fy),
        cx=float(intrinsics.cx),
        cy=float(intrinsics.cy),
        height=height,
        width=width,
        step=step,
    )


@functools.lru_cache(maxsize=16)
def _pixel_rays(
    *, fx: float, fy: float, cx: float, cy: float, height: int, width: int, step: int
) -> tuple[F32, F32]:
    us = (np.arange(0, width, step, dtype=np.float64) - cx) / fx
    vs = (np.arange(0, height, step, dtype=np.float64) - cy) / fy
    ray_x = np.broadcast_to(us[None, :], (vs.size, us.size)).astype(np.float32)
    ray_y = np.broadcast_to(vs[:, None], (vs.size, us.size)).astype(np.float32)
    ray_x.setflags(write=False)
    ray_y.setflags(write=False)
    return ray_x, ray_y


def _points(depth_m: F32, ray_x: F32, ray_y: F32, where: npt.NDArray[np.bool_]) -> F64:
    z = depth_m[where].astype(np.float64)
    return np.stack([ray_x[where] * z, ray_y[where] * z, z], axis=1)


def signed_distances_m(points: F64, normal: F64, offset: float) -> F64:
    """``normal · p + offset`` for every row of an N×3 array.

    Written out per coordinate: a matrix product would call BLAS, whose thread pool is
    not pinned by the pipeline and costs more than it saves on a busy machine.
    """
    out: F64 = points[:, 0] * normal[0] + points[:, 1] * normal[1] + points[:, 2] * normal[2] + offset
    return out


def fit_plane_lsq(points: F64) -> tuple[F64, float]:
    """The least-squares plane (unit normal, offset) of N ≥ 3 points (no BLAS, see above)."""
    centre = points.mean(axis=0)
    c = points - centre
    x, y, z = c[:, 0], c[:, 1], c[:, 2]
    cov = np.array(
        [
            [float((x * x).sum()), float((x * y).sum()), float((x * z).sum())],
            [float((x * y).sum()), float((y * y).sum()), float((y * z).sum())],
            [float((x * z).sum()), float((y * z).sum()), float((z * z).sum())],
        ]
    )
    _, vecs = np.linalg.eigh(cov)
    normal = np.ascontiguousarray(vecs[:, 0])
    return normal, float(-(normal[0] * centre[0] + normal[1] * centre[1] + normal[2] * centre[2]))


def _refine(points: F64, normal: F64, offset: float, inlier_m: float) -> tuple[F64, float]:
    """Least-squares plane through the inliers of (normal, offset), twice."""
    for _ in range(2):
        inliers = points[np.abs(signed_distances_m(points, normal, offset)) <= inlier_m]
        if inliers.shape[0] < 3:
            break
        new_normal, new_offset = fit_plane_lsq(inliers)
        if new_normal @ normal < 0:
            new_normal, new_offset = -new_normal, -new_offset
        normal, offset = new_normal, new_offset
    return normal, offset


def fit_table_plane(
    depth_m: F32,
    ray_x: F32,
    ray_y: F32,
    *,
    rng: np.random.Generator,
    iterations: int,
    inlier_m: float,
    max_samples: int,
    behind_penalty: float = 2.0,
    max_refine_points: int = 6000,
) -> TablePlane | None:
    """The supporting plane of a depth grid (0 = missing), or None with < 3 valid points.

    RANSAC samples ``max_samples`` points of a regular subsample holding at most about
    ``max_refine_points`` points, which the least-squares refinement uses.

    RANSAC scores each candidate by its inliers minus ``behind_penalty`` times the points
    lying more than three inlier distances behind it (farther from the camera): a table
    has almost nothing behind it, while the top or the face of an object on it has the
    table behind. The winner is refined by least squares on its inliers.
    """
    valid = depth_m > 0
    n_valid = int(np.count_nonzero(valid))
    if n_valid < 3:
        return None
    # A regular subsample for the least-squares refinement keeps its cost bounded.
    stride = 1
    while n_valid // (stride * stride) > max_refine_points and stride < 16:
        stride += 1
    sub_valid = valid[::stride, ::stride]
    points_all = _points(
        depth_m[::stride, ::stride], ray_x[::stride, ::stride], ray_y[::stride, ::stride], sub_valid
    )
    if points_all.shape[0] < 3:
        return None
    if points_all.shape[0] > max_samples:
        sample = points_all[np.sort(rng.choice(points_all.shape[0], size=max_samples, replace=False))]
    else:
        sample = points_all
    triples = rng.integers(0, sample.shape[0], size=(iterations, 3))
    a, b, c = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not np.any(good):
        return None
    normals = normals[good] / norms[good, None]
    a = a[good]
    offsets = -np.einsum("ij,ij->i", normals, a)
    # Orient every normal towards the camera (the origin): offset > 0.
    flip = offsets < 0
    normals[flip] *= -1.0
    offsets[flip] *= -1.0
    signed = (
        sample[:, 0:1] * normals[None, :, 0]
        + sample[:, 1:2] * normals[None, :, 1]
        + sample[:, 2:3] * normals[None, :, 2]
        + offsets[None, :]
    )
    inliers = np.count_nonzero(np.abs(signed) <= inlier_m, axis=0)
    behind = np.count_nonzero(signed < -3.0 * inlier_m, axis=0)
    score = inliers.astype(np.float64) - behind_penalty * behind
    best = int(np.argmax(score))
    normal, offset = _refine(points_all, normals[best], float(offsets[best]), inlier_m)
    if offset < 0:
        normal, offset = -normal, -offset
    fraction = float(np.count_nonzero(np.abs(signed_distances_m(sample, normal, offset)) <= inlier_m))
    fraction /= sample.shape[0]
    return TablePlane(
        normal=(float(normal[0]), float(normal[1]), float(normal[2])),
        offset_m=float(offset),
        inlier_fraction=fraction,
    )


def plane_heights_m(depth_m: F32, ray_x: F32, ray_y: F32, plane: TablePlane) -> F32:
    """Signed height above ``plane`` (m) of every grid pixel; NaN where depth is missing."""
    nx, ny, nz = (np.float32(v) for v in plane.normal)
    # (ray_x·nx + ray_y·ny + nz)·depth + offset, in place (the same roundings, fewer copies).
    heights: F32 = ray_x * nx
    heights += ray_y * ny
    heights += nz
    heights *= depth_m
    heights += np.float32(plane.offset_m)
    heights[~(depth_m > 0)] = np.float32(np.nan)
    return heights
