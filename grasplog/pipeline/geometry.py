"""Camera and rigid-body geometry: pinhole model, transforms, PnP, world → base fits.

Conventions (DESIGN.md §3): metres and radians; ``T_a_from_b`` is a 4×4 float64
matrix with ``T_a_from_b @ p_b = p_a``; quaternions are ``(x, y, z, w)``. Pixel
coordinates ``(u, v)`` follow OpenCV: origin at the top-left pixel's centre, +u
right, +v down.

Seed references: pinhole projection and back-projection are seed 000 eqs. 10-16
(seed 002 eq. 23); the PnP calibration is seed 000 eqs. 17-27; the planar
world → arm map is seed 000 eq. 28; the full SE(3) fit is Kabsch/Umeyama.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from grasplog.errors import CalibrationError, InputError
from grasplog.rosmsg import quat_from_matrix as _quat_from_matrix
from grasplog.types import CameraIntrinsics, FloatArray, Matrix4, Pose

__all__ = [
    "PlanarMap",
    "PnPMethod",
    "PnPResult",
    "RigidFit",
    "back_project",
    "chain",
    "fit_planar_map",
    "fit_rigid_transform",
    "invert_transform",
    "make_transform",
    "matrix_from_pose",
    "matrix_from_quat",
    "pose_from_matrix",
    "project",
    "quat_from_matrix",
    "ray_plane_intersection",
    "rotation_about_axis",
    "solve_pnp",
    "transform_points",
    "undistort_pixels",
]

PnPMethod = Literal["sqpnp", "iterative"]

ArrayLike = npt.ArrayLike


def _points(values: ArrayLike, dim: int, what: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr.reshape(1, dim)
    if arr.ndim != 2 or arr.shape[1] != dim:
        msg = f"{what} must be an N×{dim} array, got shape {arr.shape}; stack the points row by row"
        raise InputError(msg)
    return arr


# --------------------------------------------------------------------------- rigid transforms


def make_transform(rotation: ArrayLike, translation_m: ArrayLike) -> Matrix4:
    """The 4×4 transform with rotation ``R`` (3×3) and translation ``t`` (m)."""
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    t = np.asarray(translation_m, dtype=np.float64).reshape(3)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def invert_transform(T_a_from_b: ArrayLike) -> Matrix4:
    """``T_b_from_a`` from ``T_a_from_b`` (uses Rᵀ, exact for rigid transforms)."""
    m = np.asarray(T_a_from_b, dtype=np.float64).reshape(4, 4)
    r = m[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ m[:3, 3]
    return out


def chain(*transforms: ArrayLike) -> Matrix4:
    """The product ``T_1 @ T_2 @ ...`` (seed 002 eq. 24: ``bTw = bTg · gTc · cTw``)."""
    out = np.eye(4)
    for t in transforms:
        out = out @ np.asarray(t, dtype=np.float64).reshape(4, 4)
    return out


def transform_points(T_a_from_b: ArrayLike, points_b: ArrayLike) -> FloatArray:
    """Points (N×3, frame b) mapped to frame a; a single point gives a 1×3 array."""
    m = np.asarray(T_a_from_b, dtype=np.float64).reshape(4, 4)
    p = _points(points_b, 3, "points")
    out: FloatArray = p @ m[:3, :3].T + m[:3, 3]
    return out


def rotation_about_axis(axis: ArrayLike, angle_rad: float) -> FloatArray:
    """The 3×3 rotation of ``angle_rad`` about ``axis`` (Rodrigues' formula)."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(a))
    if norm == 0.0:
        msg = "a rotation axis must be non-zero, got (0, 0, 0)"
        raise InputError(msg)
    x, y, z = a / norm
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    out: FloatArray = np.eye(3) + s * k + (1 - c) * (k @ k)
    return out


# --------------------------------------------------------------------------- quaternions


def quat_from_matrix(rotation: ArrayLike) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation (3×3, or the top-left of a 4×4), w ≥ 0."""
    return _quat_from_matrix(rotation)


def matrix_from_quat(quat_xyzw: Sequence[float]) -> FloatArray:
    """The 3×3 rotation of a quaternion ``(x, y, z, w)`` (normalised first)."""
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(4)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm == 0.0:
        msg = f"a quaternion must be finite and non-zero, got {tuple(q.tolist())}"
        raise InputError(msg)
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def pose_from_matrix(T_frame_from_child: ArrayLike, *, frame_id: str) -> Pose:
    """The :class:`Pose` of a child frame given ``T_frame_from_child``."""
    m = np.asarray(T_frame_from_child, dtype=np.float64).reshape(4, 4)
    return Pose(
        position_m=(float(m[0, 3]), float(m[1, 3]), float(m[2, 3])),
        orientation_xyzw=quat_from_matrix(m),
        frame_id=frame_id,
    )


def matrix_from_pose(pose: Pose) -> Matrix4:
    """``T_frame_from_child`` of a :class:`Pose`."""
    return make_transform(matrix_from_quat(pose.orientation_xyzw), pose.position_m)


# --------------------------------------------------------------------------- pinhole camera


def undistort_pixels(pixels_uv: ArrayLike, intrinsics: CameraIntrinsics) -> FloatArray:
    """Pixels (N×2) with the lens distortion of ``intrinsics`` removed (no-op without one)."""
    uv = _points(pixels_uv, 2, "pixels")
    if not intrinsics.distortion or not any(intrinsics.distortion):
        return uv
    import cv2

    k = intrinsics.K()
    dist = np.asarray(intrinsics.distortion, dtype=np.float64)
    try:
        out = cv2.undistortPoints(uv.reshape(-1, 1, 2), k, dist, P=k)
    except cv2.error as err:
        msg = f"OpenCV could not undistort with the {intrinsics.distortion_model} coefficients {intrinsics.distortion}: {err}"
        raise CalibrationError(msg) from err
    result: FloatArray = np.asarray(out, dtype=np.float64).reshape(-1, 2)
    return result


def back_project(
    pixels_uv: ArrayLike,
    depth_m: ArrayLike,
    intrinsics: CameraIntrinsics,
    *,
    undistort: bool = True,
) -> FloatArray:
    """Camera-frame points (N×3, m) of pixels at optical-axis depths (seed 000 eqs. 14-16).

    ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy``, ``Z = depth``. ``depth_m`` is one
    value per pixel (or one for all). Distortion is removed first when
    ``undistort`` is set and the intrinsics carry coefficients.
    """
    uv = undistort_pixels(pixels_uv, intrinsics) if undistort else _points(pixels_uv, 2, "pixels")
    z = np.broadcast_to(np.asarray(depth_m, dtype=np.float64).reshape(-1), (uv.shape[0],))
    x = (uv[:, 0] - intrinsics.cx) * z / intrinsics.fx
    y = (uv[:, 1] - intrinsics.cy) * z / intrinsics.fy
    out: FloatArray = np.stack([x, y, z], axis=1)
    return out


def project(points_camera_m: ArrayLike, intrinsics: CameraIntrinsics, *, distort: bool = True) -> FloatArray:
    """Pixels (N×2) of camera-frame points (seed 000 eqs. 10-12); NaN behind the camera."""
    p = _points(points_camera_m, 3, "points")
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xn = np.where(z > 0, p[:, 0] / z, np.nan)
        yn = np.where(z > 0, p[:, 1] / z, np.nan)
    if distort and intrinsics.distortion and any(intrinsics.distortion):
        xn, yn = _distort_normalised(xn, yn, intrinsics.distortion)
    out: FloatArray = np.stack(
        [intrinsics.fx * xn + intrinsics.cx, intrinsics.fy * yn + intrinsics.cy], axis=1
    )
    return out


def _distort_normalised(
    x: FloatArray, y: FloatArray, coeffs: Sequence[float]
) -> tuple[FloatArray, FloatArray]:
    """Brown-Conrady (plumb_bob: k1, k2, p1, p2, k3) applied to normalised coordinates."""
    k = [*coeffs, 0.0, 0.0, 0.0, 0.0, 0.0][:5]
    k1, k2, p1, p2, k3 = (float(c) for c in k)
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def ray_plane_intersection(
    pixels_uv: ArrayLike,
    intrinsics: CameraIntrinsics,
    *,
    plane_point_camera_m: ArrayLike,
    plane_normal_camera: ArrayLike,
    undistort: bool = True,
) -> FloatArray:
    """Where the viewing rays of pixels meet a plane (camera frame, N×3, NaN if parallel).

    Used to map a pixel to the table (or to a plane through the grasp point) when
    no depth is measured there.
    """
    uv = undistort_pixels(pixels_uv, intrinsics) if undistort else _points(pixels_uv, 2, "pixels")
    rays = np.stack(
        [
            (uv[:, 0] - intrinsics.cx) / intrinsics.fx,
            (uv[:, 1] - intrinsics.cy) / intrinsics.fy,
            np.ones(len(uv)),
        ],
        axis=1,
    )
    n = np.asarray(plane_normal_camera, dtype=np.float64).reshape(3)
    p0 = np.asarray(plane_point_camera_m, dtype=np.float64).reshape(3)
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(np.abs(denom) > 1e-12, float(n @ p0) / denom, np.nan)
    t = np.where(t > 0, t, np.nan)
    out: FloatArray = rays * t[:, None]
    return out


# --------------------------------------------------------------------------- PnP


@dataclass(frozen=True, slots=True, eq=False)
class PnPResult:
    """A PnP solution (seed 000 eqs. 17-27).

    Attributes:
        T_camera_from_world: Maps world points into the camera frame (``cTw``).
        errors_px: Per-point reprojection error (px).
        method: The OpenCV solver used.
    """

    T_camera_from_world: Matrix4
    errors_px: FloatArray
    method: PnPMethod

    @property
    def T_world_from_camera(self) -> Matrix4:  # noqa: N802
        return invert_transform(self.T_camera_from_world)

    @property
    def rms_px(self) -> float:
        """Root-mean-square reprojection error (px)."""
        return float(np.sqrt(np.mean(self.errors_px**2)))

    @property
    def max_px(self) -> float:
        return float(np.max(self.errors_px))


def solve_pnp(
    world_points_m: ArrayLike,
    pixels_uv: ArrayLike,
    intrinsics: CameraIntrinsics,
    *,
    method: PnPMethod = "sqpnp",
    refine: bool = True,
) -> PnPResult:
    """The camera pose from n ≥ 4 world ↔ pixel correspondences, with its reprojection error.

    ``sqpnp`` is globally optimal and fast (16 µs for 6 points here); ``iterative``
    is OpenCV's Levenberg-Marquardt from a DLT/homography start. Either is refined
    by Levenberg-Marquardt when ``refine`` is set. Distortion of ``intrinsics`` is
    modelled.
    """
    import cv2

    obj = _points(world_points_m, 3, "world points")
    img = _points(pixels_uv, 2, "pixels")
    if obj.shape[0] != img.shape[0]:
        msg = (
            f"PnP needs one pixel per world point, got {obj.shape[0]} world points and {img.shape[0]} pixels"
        )
        raise CalibrationError(msg)
    if obj.shape[0] < 4:
        msg = f"PnP needs at least 4 correspondences, got {obj.shape[0]}; mark more points of the calibration square"
        raise CalibrationError(msg)
    if not (np.isfinite(obj).all() and np.isfinite(img).all()):
        msg = "PnP correspondences hold NaN or Inf; drop the points that were not measured"
        raise CalibrationError(msg)
    k = intrinsics.K()
    dist = np.asarray(intrinsics.distortion or (), dtype=np.float64)
    flag = cv2.SOLVEPNP_SQPNP if method == "sqpnp" else cv2.SOLVEPNP_ITERATIVE
    try:
        ok, rvec, tvec = cv2.solvePnP(obj.reshape(-1, 1, 3), img.reshape(-1, 1, 2), k, dist, flags=flag)
        if ok and refine:
            rvec, tvec = cv2.solvePnPRefineLM(
                obj.reshape(-1, 1, 3), img.reshape(-1, 1, 2), k, dist, rvec, tvec
            )
    except cv2.error as err:
        msg = f"OpenCV's solvePnP ({method}) failed on {obj.shape[0]} points: {err}; check that the points are not all collinear"
        raise CalibrationError(msg) from err
    if not ok:
        msg = f"solvePnP ({method}) found no pose for {obj.shape[0]} points; check the correspondences"
        raise CalibrationError(msg)
    rot, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))
    T_camera_from_world = make_transform(rot, np.asarray(tvec, dtype=np.float64).reshape(3))
    reproj = project(transform_points(T_camera_from_world, obj), intrinsics)
    errors = np.linalg.norm(reproj - img, axis=1)
    return PnPResult(T_camera_from_world=T_camera_from_world, errors_px=errors, method=method)


# --------------------------------------------------------------------------- world → base fits


@dataclass(frozen=True, slots=True, eq=False)
class PlanarMap:
    """Seed 000 eq. 28: ``[x_base, y_base] = R [x_world, y_world] + T`` on the table.

    Attributes:
        R: 2×2 matrix (a rotation when fitted rigidly, else a general linear map).
        T_m: 2-vector translation (m).
        z_offset_m: Mean ``z_base - z_world`` of the fitted points (m).
        errors_m: Per-point planar residual (m) of the fit.
    """

    R: FloatArray
    T_m: FloatArray
    z_offset_m: float
    errors_m: FloatArray

    def apply(self, points_world_m: ArrayLike) -> FloatArray:
        """Base-frame points (N×3) of world points: planar map plus the z offset."""
        p = _points(points_world_m, 3, "points")
        xy = p[:, :2] @ self.R.T + self.T_m
        out: FloatArray = np.column_stack([xy, p[:, 2] + self.z_offset_m])
        return out

    def T_base_from_world(self) -> Matrix4:  # noqa: N802
        """The map lifted to SE(3), assuming the table is parallel to the base's xy plane.

        A non-rigid ``R`` is replaced by its nearest rotation (polar decomposition).
        """
        u, _, vt = np.linalg.svd(self.R)
        r2 = u @ vt
        if np.linalg.det(r2) < 0:
            u[:, -1] *= -1
            r2 = u @ vt
        rot = np.eye(3)
        rot[:2, :2] = r2
        return make_transform(rot, [self.T_m[0], self.T_m[1], self.z_offset_m])


def fit_planar_map(world_m: ArrayLike, base_m: ArrayLike, *, rigid: bool = True) -> PlanarMap:
    """Fit seed 000 eq. 28 to measured pairs (N×3 or N×2 each; N ≥ 2 rigid, ≥ 3 affine).

    ``rigid`` fits a rotation and translation (2-D Kabsch), otherwise a general 2-D
    affine map by least squares.
    """
    w = np.asarray(world_m, dtype=np.float64)
    b = np.asarray(base_m, dtype=np.float64)
    if w.ndim != 2 or b.ndim != 2 or w.shape[0] != b.shape[0] or w.shape[1] < 2 or b.shape[1] < 2:
        msg = f"a planar fit needs two N×2 or N×3 arrays of equal length, got {w.shape} and {b.shape}"
        raise CalibrationError(msg)
    need = 2 if rigid else 3
    if w.shape[0] < need:
        msg = f"a {'rigid' if rigid else 'affine'} planar fit needs at least {need} points, got {w.shape[0]}"
        raise CalibrationError(msg)
    wxy, bxy = w[:, :2], b[:, :2]
    if rigid:
        cw, cb = wxy.mean(axis=0), bxy.mean(axis=0)
        h = (wxy - cw).T @ (bxy - cb)
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        r = vt.T @ np.diag([1.0, d]) @ u.T
        t = cb - r @ cw
    else:
        a = np.column_stack([wxy, np.ones(len(wxy))])
        sol, *_ = np.linalg.lstsq(a, bxy, rcond=None)
        r = sol[:2].T
        t = sol[2]
    z_offset = float(np.mean(b[:, 2] - w[:, 2])) if w.shape[1] >= 3 and b.shape[1] >= 3 else 0.0
    errors = np.linalg.norm(wxy @ r.T + t - bxy, axis=1)
    return PlanarMap(R=r, T_m=t, z_offset_m=z_offset, errors_m=errors)


@dataclass(frozen=True, slots=True, eq=False)
class RigidFit:
    """A full SE(3) (optionally similarity) fit ``T_dst_from_src`` with per-point residuals (m)."""

    T_dst_from_src: Matrix4
    scale: float
    errors_m: FloatArray

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.errors_m**2)))


def fit_rigid_transform(src_m: ArrayLike, dst_m: ArrayLike, *, with_scale: bool = False) -> RigidFit:
    """Kabsch (or Umeyama with ``with_scale``) fit of ``dst ≈ s R src + t`` over N ≥ 3 points.

    The points must not all be collinear; planar sets (the table) are fine.
    """
    s = _points(src_m, 3, "source points")
    d = _points(dst_m, 3, "destination points")
    if s.shape != d.shape:
        msg = f"a rigid fit needs equal point counts, got {s.shape[0]} and {d.shape[0]}"
        raise CalibrationError(msg)
    if s.shape[0] < 3:
        msg = f"a rigid fit needs at least 3 non-collinear points, got {s.shape[0]}"
        raise CalibrationError(msg)
    cs, cd = s.mean(axis=0), d.mean(axis=0)
    xs, xd = s - cs, d - cd
    cov = xd.T @ xs / len(s)
    u, sig, vt = np.linalg.svd(cov)
    if sig[1] < 1e-12 * max(sig[0], 1e-300):
        msg = "a rigid fit needs non-collinear points; the given points lie on a line"
        raise CalibrationError(msg)
    e = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        e[2, 2] = -1.0
    rot = u @ e @ vt
    scale = float(np.trace(np.diag(sig) @ e) / np.mean(np.sum(xs**2, axis=1))) if with_scale else 1.0
    t = cd - scale * rot @ cs
    m = make_transform(scale * rot, t)
    errors = np.linalg.norm(s @ m[:3, :3].T + t - d, axis=1)
    return RigidFit(T_dst_from_src=m, scale=scale, errors_m=errors)
