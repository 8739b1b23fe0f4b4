"""A small z-buffer rasteriser for prisms and cylinders seen through a pinhole camera.

Each prism becomes planar faces: two caps (the outline, with its hole cut out) and one
quad per outline or hole edge. A planar face is filled with ``cv2.fillPoly`` (1/16 px
vertex precision) inside its bounding box and its depth is exact per pixel: for a plane
n·p = d in the camera frame, the depth along the optical axis at pixel (u, v) is
z = d / (n · ((u - cx)/fx, (v - cy)/fy, 1)).

When an outline (or hole) is a regular polygon of ≥ 8 vertices, its side is drawn as
the true cylinder instead of quads: every pixel's ray is intersected with the cylinder
(the near root for an outer side, the far root for the wall of a hole) and kept where
the hit lies between the caps. Cylinders are thereby exact and cheap (one pass per
side instead of one per facet). Back faces are culled; the z-buffer resolves occlusion
and stacking. The table is the plane z = 0 of the world frame, behind everything.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.shapes import Prism
from grasplog.types import FloatArray, Matrix4

__all__ = ["FaceSet", "Raster", "build_faces", "project_points", "rasterize", "table_depth"]

_SHIFT = 4
_SUBPIXEL = float(1 << _SHIFT)
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True, eq=False)
class FaceSet:
    """Every surface of a scene (world frame, m): quads, then caps, then cylinder sides.

    Surface ``i`` has label ``labels[i]`` (1…n objects, then markers) and part index
    ``parts[i]``; planar ones have an outward unit normal ``normals[i]`` through
    ``centers[i]``. Cylinder ``j`` (surface ``n_quads + n_caps + j``) has its axis
    through ``axis_points`` along the unit ``axis_dirs``, radius ``radii[j]``, extent
    ``[s0[j], s1[j]]`` along the axis, and ``smooth`` +1 for an outer side, -1 for the
    wall of a hole (0 for planar surfaces); ``hulls[j]`` bounds it (world points).
    """

    quads: FloatArray
    caps: tuple[FloatArray, ...]
    cap_holes: tuple[FloatArray | None, ...]
    hulls: tuple[FloatArray, ...]
    radii: FloatArray
    s0: FloatArray
    s1: FloatArray
    normals: FloatArray
    centers: FloatArray
    labels: IntArray
    parts: IntArray
    smooth: npt.NDArray[np.int8]
    axis_points: FloatArray
    axis_dirs: FloatArray

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def n_planar(self) -> int:
        """Quads and caps."""
        return len(self.quads) + len(self.caps)

    def subset_labels(self, keep: npt.NDArray[np.bool_]) -> tuple[FaceSet, IntArray]:
        """The surfaces whose label is in ``keep`` (a bool per label) and their indices here."""
        return self.subset(keep[self.labels])

    def subset(self, keep: npt.NDArray[np.bool_]) -> tuple[FaceSet, IntArray]:
        """The surfaces where ``keep`` (a bool per surface) holds, and their indices here."""
        n_quads, n_planar = len(self.quads), self.n_planar
        idx = np.flatnonzero(keep)
        q = idx[idx < n_quads]
        c = idx[(idx >= n_quads) & (idx < n_planar)] - n_quads
        y = idx[idx >= n_planar] - n_planar
        subset = FaceSet(
            quads=self.quads[q],
            caps=tuple(self.caps[i] for i in c),
            cap_holes=tuple(self.cap_holes[i] for i in c),
            hulls=tuple(self.hulls[i] for i in y),
            radii=self.radii[y],
            s0=self.s0[y],
            s1=self.s1[y],
            normals=self.normals[idx],
            centers=self.centers[idx],
            labels=self.labels[idx],
            parts=self.parts[idx],
            smooth=self.smooth[idx],
            axis_points=self.axis_points[idx],
            axis_dirs=self.axis_dirs[idx],
        )
        return subset, idx


@dataclass(frozen=True, slots=True, eq=False)
class Raster:
    """The rasteriser's output on its canvas.

    Attributes:
        depth_m: Depth along the optical axis (float32; +inf where nothing was hit).
        labels: Instance label of the surface seen (0 = table).
        face: Index into the face set of the surface seen (-1 = table).
        amodal: Per label, the pixels its surfaces cover before the depth test.
    """

    depth_m: npt.NDArray[np.float32]
    labels: npt.NDArray[np.uint16]
    face: npt.NDArray[np.int32]
    amodal: dict[int, npt.NDArray[np.bool_]]


def _round_center(loop: FloatArray) -> tuple[tuple[float, float], float] | None:
    """Centre and circumradius of a polygon whose ≥ 8 vertices lie on one circle, else None."""
    if len(loop) < 8:
        return None
    center = loop.mean(axis=0)
    radii = np.linalg.norm(loop - center, axis=1)
    if radii.max() - radii.min() > 1e-6 * radii.max():
        return None
    return (float(center[0]), float(center[1])), float(radii.mean())


_CAP_SIDES = 96


def _cap_loop(loop: FloatArray, *, outside: bool) -> FloatArray:
    """A cap's outline: round loops become a fine polygon around (or inside) the true circle."""
    round_ = _round_center(loop)
    if round_ is None:
        return loop
    (cx, cy), radius = round_
    n = max(_CAP_SIDES, len(loop))
    r = radius / math.cos(math.pi / n) if outside else radius
    phase = math.atan2(loop[0, 1] - cy, loop[0, 0] - cx)
    angles = phase + np.arange(n) * (2.0 * math.pi / n)
    return np.stack([cx + r * np.cos(angles), cy + r * np.sin(angles)], axis=1)


@dataclass(frozen=True, slots=True, eq=False)
class _LocalPrism:
    """A prism's surfaces in its own frame, computed once per prism (models are cached)."""

    quads: FloatArray
    quad_normals: FloatArray
    caps: tuple[tuple[FloatArray, FloatArray | None, FloatArray], ...]
    cylinders: tuple[tuple[FloatArray, FloatArray, FloatArray, float, float, float, int], ...]


def _local_side(
    prism: Prism, loop: FloatArray, outward: float
) -> tuple[FloatArray, FloatArray] | tuple[FloatArray, FloatArray, FloatArray, float, float, float, int]:
    round_ = _round_center(loop)
    if round_ is not None:
        (cx, cy), radius = round_
        # Bound the true circle (outside the inscribed polygon) for the candidate pixels.
        grow = 1.0 / math.cos(math.pi / len(loop))
        ring = (loop - (cx, cy)) * grow + (cx, cy)
        hull = np.concatenate(
            [
                np.concatenate([ring, np.full((len(ring), 1), prism.z0)], axis=1),
                np.concatenate([ring, np.full((len(ring), 1), prism.z1)], axis=1),
            ]
        )
        return (
            hull,
            np.array([cx, cy, 0.0]),
            np.array([0.0, 0.0, 1.0]),
            radius,
            prism.z0,
            prism.z1,
            int(outward),
        )
    nxt = np.roll(loop, -1, axis=0)
    edge = nxt - loop
    n_xy = outward * np.stack([edge[:, 1], -edge[:, 0]], axis=1)
    length = np.linalg.norm(n_xy, axis=1)
    ok = length > 0
    n = len(loop)
    z0 = np.full((n, 1), prism.z0)
    z1 = np.full((n, 1), prism.z1)
    quads = np.stack(
        [
            np.concatenate([loop, z0], axis=1),
            np.concatenate([nxt, z0], axis=1),
            np.concatenate([nxt, z1], axis=1),
            np.concatenate([loop, z1], axis=1),
        ],
        axis=1,
    )[ok]
    normals = np.concatenate([n_xy[ok] / length[ok, None], np.zeros((int(ok.sum()), 1))], axis=1)
    return quads, normals


@functools.lru_cache(maxsize=4096)
def _local_prism(prism: Prism) -> _LocalPrism:
    quads, normals = [], []
    cylinders = []
    loops = [(prism.outline, 1.0)] if prism.hole is None else [(prism.outline, 1.0), (prism.hole, -1.0)]
    for loop, outward in loops:
        side = _local_side(prism, loop, outward)
        if len(side) == 2:
            quads.append(side[0])
            normals.append(side[1])
        else:
            cylinders.append(side)
    outline = _cap_loop(prism.outline, outside=True)
    hole_loop = None if prism.hole is None else _cap_loop(prism.hole, outside=False)
    caps = []
    for z, sign, order in ((prism.z1, 1.0, slice(None)), (prism.z0, -1.0, slice(None, None, -1))):
        pts = np.concatenate([outline[order], np.full((len(outline), 1), z)], axis=1)
        hole = None
        if hole_loop is not None:
            hole = np.concatenate([hole_loop[order], np.full((len(hole_loop), 1), z)], axis=1)
        caps.append((pts, hole, np.array([0.0, 0.0, sign])))
    return _LocalPrism(
        quads=np.concatenate(quads) if quads else np.zeros((0, 4, 3)),
        quad_normals=np.concatenate(normals) if normals else np.zeros((0, 3)),
        caps=tuple(caps),
        cylinders=tuple(cylinders),
    )


class _Builder:
    def __init__(self) -> None:
        self.quads: list[FloatArray] = []
        self.q_normals: list[FloatArray] = []
        self.q_labels: list[int] = []
        self.q_parts: list[int] = []
        self.caps: list[FloatArray] = []
        self.holes: list[FloatArray | None] = []
        self.c_normals: list[FloatArray] = []
        self.c_labels: list[int] = []
        self.c_parts: list[int] = []
        self.hulls: list[FloatArray] = []
        self.cyl: list[tuple[FloatArray, FloatArray, float, float, float, int, int, int]] = []

    def add(self, prism: Prism, T: Matrix4, label: int, part: int) -> None:
        local = _local_prism(prism)
        R, t = T[:3, :3], T[:3, 3]
        n_q = len(local.quads)
        if n_q:
            self.quads.append(local.quads @ R.T + t)
            self.q_normals.append(local.quad_normals @ R.T)
            self.q_labels.extend([label] * n_q)
            self.q_parts.extend([part] * n_q)
        for hull, axis_point, axis_dir, radius, s0, s1, sign in local.cylinders:
            self.hulls.append(hull @ R.T + t)
            self.cyl.append((R @ axis_point + t, R @ axis_dir, radius, s0, s1, sign, label, part))
        for pts, hole, normal in local.caps:
            self.caps.append(pts @ R.T + t)
            self.holes.append(None if hole is None else hole @ R.T + t)
            self.c_normals.append(R @ normal)
            self.c_labels.append(label)
            self.c_parts.append(part)

    def build(self) -> FaceSet:
        quads = np.concatenate(self.quads) if self.quads else np.zeros((0, 4, 3))
        n_q, n_c, n_y = len(quads), len(self.caps), len(self.cyl)
        normals = np.zeros((n_q + n_c + n_y, 3))
        centers = np.zeros((n_q + n_c + n_y, 3))
        if n_q:
            normals[:n_q] = np.concatenate(self.q_normals)
            centers[:n_q] = quads.mean(axis=1)
        for j, cap in enumerate(self.caps):
            normals[n_q + j] = self.c_normals[j]
            centers[n_q + j] = cap.mean(axis=0)
        smooth = np.zeros(n_q + n_c + n_y, np.int8)
        axis_points = np.zeros((n_q + n_c + n_y, 3))
        axis_dirs = np.zeros((n_q + n_c + n_y, 3))
        y_labels, y_parts = [], []
        for j, (a, d, _r, s0, s1, sign, label, part) in enumerate(self.cyl):
            k = n_q + n_c + j
            smooth[k] = sign
            axis_points[k], axis_dirs[k] = a, d
            centers[k] = a + d * (s0 + s1) / 2
            y_labels.append(label)
            y_parts.append(part)
        return FaceSet(
            quads=quads,
            caps=tuple(self.caps),
            cap_holes=tuple(self.holes),
            hulls=tuple(self.hulls),
            radii=np.array([c[2] for c in self.cyl], dtype=np.float64),
            s0=np.array([c[3] for c in self.cyl], dtype=np.float64),
            s1=np.array([c[4] for c in self.cyl], dtype=np.float64),
            normals=normals,
            centers=centers,
            labels=np.array([*self.q_labels, *self.c_labels, *y_labels], dtype=np.int64),
            parts=np.array([*self.q_parts, *self.c_parts, *y_parts], dtype=np.int64),
            smooth=smooth,
            axis_points=axis_points,
            axis_dirs=axis_dirs,
        )


def build_faces(items: list[tuple[Prism, Matrix4, int, int]]) -> FaceSet:
    """Surfaces of every ``(prism, T_world_from_part, label, part index)``."""
    builder = _Builder()
    for prism, T, label, part in items:
        builder.add(prism, T, label, part)
    return builder.build()


def project_points(points_cam_m: FloatArray, K: FloatArray) -> FloatArray:
    """Pixel coordinates (…×2) of camera-frame points (…×3, z > 0)."""
    uv = points_cam_m[..., :2] / points_cam_m[..., 2:3]
    return np.asarray(uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]]), dtype=np.float64)


def table_depth(
    *, K: FloatArray, T_camera_from_world: Matrix4, width: int, height: int
) -> npt.NDArray[np.float32]:
    """Depth (m, float32) of the table plane z = 0 at every pixel (+inf above the horizon)."""
    n_cam = T_camera_from_world[:3, 2]  # world +z in the camera frame
    d = float(n_cam @ T_camera_from_world[:3, 3])  # n·p for the world origin
    z = _plane_depth(_plane_coefficients(n_cam, K), d, u0=0, v0=0, w=width, h=height)
    z[~(z > 0)] = np.inf
    return z


def _plane_coefficients(n_cam: FloatArray, K: FloatArray) -> tuple[float, float, float]:
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    a, b = n_cam[0] / fx, n_cam[1] / fy
    return float(a), float(b), float(n_cam[2] - a * cx - b * cy)


def _plane_depth(
    abc: tuple[float, float, float], d: float, *, u0: int, v0: int, w: int, h: int
) -> npt.NDArray[np.float32]:
    a, b, c = abc
    u = np.arange(u0, u0 + w, dtype=np.float32) * np.float32(a)
    v = np.arange(v0, v0 + h, dtype=np.float32) * np.float32(b) + np.float32(c)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(np.float32(d) / (v[:, None] + u[None, :]), dtype=np.float32)


def _cylinder_depth(
    *,
    a_cam: FloatArray,
    d_cam: FloatArray,
    radius: float,
    s0: float,
    s1: float,
    far: bool,
    xn: npt.NDArray[np.float32],
    yn: npt.NDArray[np.float32],
) -> npt.NDArray[np.float32]:
    """Depth of the ray-cylinder hit for rays (xn, yn, 1) (any shape); +inf where none.

    Ray p(t) = t·r with r = (xn, yn, 1), so t is the depth. With x⊥ the part of x across
    the unit axis d and a⊥ the axis point's, |t·r⊥ - a⊥|² = R² reads A t² - 2 B t + C = 0
    with A = |r|² - (r·d)², B = r·a⊥ and C = |a⊥|² - R²; the hit's position along the
    axis is s = t (r·d) - a·d.
    """
    f32 = np.float32
    a_dot_d = float(a_cam @ d_cam)
    a_perp = a_cam - a_dot_d * d_cam
    rd = f32(d_cam[0]) * xn + f32(d_cam[1]) * yn + f32(d_cam[2])
    A = xn * xn + yn * yn + f32(1.0) - rd * rd
    B = f32(a_perp[0]) * xn + f32(a_perp[1]) * yn + f32(a_perp[2])
    C = f32(float(a_perp @ a_perp) - radius * radius)
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(B * B - A * C)  # NaN where the ray misses: every comparison below is False
        t = (B + root) if far else (B - root)
        t /= A
        s = t * rd
    s -= f32(a_dot_d)
    t[~((s >= f32(s0)) & (s <= f32(s1)))] = np.inf
    return np.asarray(t, dtype=np.float32)


def rasterize(
    faces: FaceSet,
    *,
    K: FloatArray,
    T_camera_from_world: Matrix4,
    width: int,
    height: int,
    depth_only: bool = False,
) -> Raster:
    """Z-buffer the surfaces over the table on a ``width``×``height`` canvas with matrix ``K``.

    ``depth_only`` skips labels, surface indices and amodal masks (a shadow map).
    """
    table = table_depth(K=K, T_camera_from_world=T_camera_from_world, width=width, height=height)
    depth = table.copy()
    labels = np.zeros((height, width), dtype=np.uint16)
    face_idx = np.full((height, width), -1, dtype=np.int32)
    amodal: dict[int, npt.NDArray[np.bool_]] = {}
    if len(faces) == 0:
        return Raster(depth_m=depth, labels=labels, face=face_idx, amodal=amodal)
    R, t = T_camera_from_world[:3, :3], T_camera_from_world[:3, 3]
    n_cam = faces.normals @ R.T
    c_cam = faces.centers @ R.T + t
    d_all = np.sum(n_cam * c_cam, axis=1)
    front = d_all < -1e-12
    n_quads, n_planar = len(faces.quads), faces.n_planar

    # Each job: (surface index, outline uv, hole uv, cylinder index or -1).
    jobs: list[tuple[int, FloatArray, FloatArray | None, int]] = []
    if n_quads:
        q_cam = faces.quads @ R.T + t
        q_ok = front[:n_quads] & np.all(q_cam[:, :, 2] > 1e-3, axis=1)
        q_uv = project_points(q_cam, K)
        jobs.extend((i, q_uv[i], None, -1) for i in np.flatnonzero(q_ok).tolist())
    for j, (cap, hole) in enumerate(zip(faces.caps, faces.cap_holes, strict=True)):
        i = n_quads + j
        cap_cam = cap @ R.T + t
        if not front[i] or np.any(cap_cam[:, 2] <= 1e-3):
            continue
        hole_uv = None if hole is None else project_points(hole @ R.T + t, K)
        jobs.append((i, project_points(cap_cam, K), hole_uv, -1))
    for j, hull in enumerate(faces.hulls):
        hull_cam = hull @ R.T + t
        if np.any(hull_cam[:, 2] <= 1e-3):
            continue
        uv = project_points(hull_cam, K)
        jobs.append(
            (n_planar + j, uv[cv2.convexHull(uv.astype(np.float32), returnPoints=False).ravel()], None, j)
        )

    a_all = n_cam[:, 0] / K[0, 0]
    b_all = n_cam[:, 1] / K[1, 1]
    c_all = n_cam[:, 2] - a_all * K[0, 2] - b_all * K[1, 2]
    face_labels = faces.labels.tolist()
    xn_all = ((np.arange(width, dtype=np.float64) - K[0, 2]) / K[0, 0]).astype(np.float32)
    yn_all = ((np.arange(height, dtype=np.float64) - K[1, 2]) / K[1, 1]).astype(np.float32)
    # Boxes of every job, then jobs grouped by label: each object is z-buffered on its own
    # box first and merged into the frame once.
    boxes = []
    for job in jobs:
        uv = job[1]
        lo = np.floor(uv.min(axis=0))
        hi = np.ceil(uv.max(axis=0))
        u_lo, v_lo = max(int(lo[0]), 0), max(int(lo[1]), 0)
        u_hi, v_hi = min(int(hi[0]) + 1, width), min(int(hi[1]) + 1, height)
        boxes.append((u_lo, v_lo, u_hi, v_hi))
    by_label: dict[int, list[int]] = {}
    for k, job in enumerate(jobs):
        u_lo, v_lo, u_hi, v_hi = boxes[k]
        if u_hi > u_lo and v_hi > v_lo:
            by_label.setdefault(face_labels[job[0]], []).append(k)
    for label, members in by_label.items():
        U0 = min(boxes[k][0] for k in members)
        V0 = min(boxes[k][1] for k in members)
        U1 = max(boxes[k][2] for k in members)
        V1 = max(boxes[k][3] for k in members)
        z_obj = np.full((V1 - V0, U1 - U0), np.inf, dtype=np.float32)
        f_obj = np.full((V1 - V0, U1 - U0), -1, dtype=np.int32)
        for k in members:
            i, uv, hole_uv, cyl = jobs[k]
            u_lo, v_lo, u_hi, v_hi = boxes[k]
            w, h = u_hi - u_lo, v_hi - v_lo
            mask = np.zeros((h, w), dtype=np.uint8)
            origin = np.array([u_lo, v_lo], dtype=np.float64)
            cv2.fillPoly(mask, [np.round((uv - origin) * _SUBPIXEL).astype(np.int32)], 1, cv2.LINE_8, _SHIFT)
            if hole_uv is not None:
                hole_px = np.round((hole_uv - origin) * _SUBPIXEL).astype(np.int32)
                cv2.fillPoly(mask, [hole_px], 0, cv2.LINE_8, _SHIFT)
            inside = mask.view(np.bool_)
            if cyl < 0:
                z = _plane_depth((a_all[i], b_all[i], c_all[i]), float(d_all[i]), u0=u_lo, v0=v_lo, w=w, h=h)
            else:
                # Only the pixels inside the bound: a lying cylinder fills little of its box.
                rows, cols = np.nonzero(inside)
                z = np.full((h, w), np.inf, dtype=np.float32)
                z[rows, cols] = _cylinder_depth(
                    a_cam=R @ faces.axis_points[i] + t,
                    d_cam=R @ faces.axis_dirs[i],
                    radius=float(faces.radii[cyl]),
                    s0=float(faces.s0[cyl]),
                    s1=float(faces.s1[cyl]),
                    far=faces.smooth[i] < 0,
                    xn=xn_all[cols + u_lo],
                    yn=yn_all[rows + v_lo],
                )
            box = (slice(v_lo - V0, v_hi - V0), slice(u_lo - U0, u_hi - U0))
            z_view = z_obj[box]
            upd = inside & (z > 0) & (z < z_view)
            np.copyto(z_view, z, where=upd)
            if not depth_only:
                np.copyto(f_obj[box], np.int32(i), where=upd)
        zbuf = depth[V0:V1, U0:U1]
        if depth_only:
            np.minimum(zbuf, z_obj, out=zbuf)
            continue
        # Fill-rule pixels just outside a face extrapolate its plane: below the table they are not the face.
        seen = z_obj < table[V0:V1, U0:U1]
        amo = np.zeros((height, width), dtype=np.bool_)
        amo[V0:V1, U0:U1] = seen
        amodal[label] = amo
        win = seen & (z_obj < zbuf)
        np.copyto(zbuf, z_obj, where=win)
        np.copyto(labels[V0:V1, U0:U1], np.uint16(label), where=win)
        np.copyto(face_idx[V0:V1, U0:U1], f_obj, where=win)
    return Raster(depth_m=depth, labels=labels, face=face_idx, amodal=amodal)
