"""A small z-buffer rasteriser for prisms seen through a pinhole camera.

Each prism becomes planar faces: two caps (the outline, with its hole cut out) and one
quad per outline or hole edge. A face is filled with ``cv2.fillPoly`` (1/16 px vertex
precision) inside its bounding box and its depth is exact per pixel: for a plane
n·p = d in the camera frame, the depth along the optical axis at pixel (u, v) is
z = d / (n · ((u - cx)/fx, (v - cy)/fy, 1)). Back faces are culled; the z-buffer
resolves occlusion and stacking. The table is the plane z = 0 of the world frame,
behind everything. Projection, culling and bounding boxes are computed for all quads
at once; only the fill and depth test run per face.
"""

from __future__ import annotations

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
    """Every face of a scene (world frame, m): quads first, then caps.

    Face ``i`` has outward unit normal ``normals[i]``, centre ``centers[i]``, instance
    label ``labels[i]`` (1…n objects, then markers) and part index ``parts[i]``.
    """

    quads: FloatArray
    caps: tuple[FloatArray, ...]
    cap_holes: tuple[FloatArray | None, ...]
    normals: FloatArray
    centers: FloatArray
    labels: IntArray
    parts: IntArray

    def __len__(self) -> int:
        return len(self.labels)

    def subset_labels(self, keep: npt.NDArray[np.bool_]) -> tuple[FaceSet, IntArray]:
        """The faces whose label is in ``keep`` (a bool per label) and their indices here."""
        n_quads = len(self.quads)
        idx = np.flatnonzero(keep[self.labels])
        q = idx[idx < n_quads]
        c = idx[idx >= n_quads] - n_quads
        subset = FaceSet(
            quads=self.quads[q],
            caps=tuple(self.caps[i] for i in c),
            cap_holes=tuple(self.cap_holes[i] for i in c),
            normals=self.normals[idx],
            centers=self.centers[idx],
            labels=self.labels[idx],
            parts=self.parts[idx],
        )
        return subset, idx


@dataclass(frozen=True, slots=True, eq=False)
class Raster:
    """The rasteriser's output on its canvas.

    Attributes:
        depth_m: Depth along the optical axis (float32; +inf where nothing was hit).
        labels: Instance label of the surface seen (0 = table).
        face: Index into the face set of the face seen (-1 = table).
        amodal: Per label, the pixels its faces cover before the depth test.
    """

    depth_m: npt.NDArray[np.float32]
    labels: npt.NDArray[np.uint16]
    face: npt.NDArray[np.int32]
    amodal: dict[int, npt.NDArray[np.bool_]]


def build_faces(items: list[tuple[Prism, Matrix4, int, int]]) -> FaceSet:
    """Faces of every ``(prism, T_world_from_part, label, part index)``."""
    quads, q_normals, q_labels, q_parts = [], [], [], []
    caps: list[FloatArray] = []
    holes: list[FloatArray | None] = []
    c_normals, c_labels, c_parts = [], [], []
    for prism, T, label, part in items:
        R, t = T[:3, :3], T[:3, 3]
        loops: list[tuple[FloatArray, float]] = [(prism.outline, 1.0)]
        if prism.hole is not None:
            loops.append((prism.hole, -1.0))
        for loop, outward in loops:
            nxt = np.roll(loop, -1, axis=0)
            edge = nxt - loop
            n_xy = outward * np.stack([edge[:, 1], -edge[:, 0]], axis=1)
            length = np.linalg.norm(n_xy, axis=1)
            ok = length > 0
            n = len(loop)
            z0 = np.full((n, 1), prism.z0)
            z1 = np.full((n, 1), prism.z1)
            local = np.stack(
                [
                    np.concatenate([loop, z0], axis=1),
                    np.concatenate([nxt, z0], axis=1),
                    np.concatenate([nxt, z1], axis=1),
                    np.concatenate([loop, z1], axis=1),
                ],
                axis=1,
            )[ok]
            quads.append(local @ R.T + t)
            normal = np.concatenate([n_xy[ok] / length[ok, None], np.zeros((int(ok.sum()), 1))], axis=1)
            q_normals.append(normal @ R.T)
            q_labels.append(np.full(int(ok.sum()), label))
            q_parts.append(np.full(int(ok.sum()), part))
        for z, sign, order in ((prism.z1, 1.0, slice(None)), (prism.z0, -1.0, slice(None, None, -1))):
            pts = (
                np.concatenate([prism.outline[order], np.full((len(prism.outline), 1), z)], axis=1) @ R.T + t
            )
            caps.append(pts)
            if prism.hole is None:
                holes.append(None)
            else:
                hole = np.concatenate([prism.hole[order], np.full((len(prism.hole), 1), z)], axis=1)
                holes.append(hole @ R.T + t)
            c_normals.append(sign * R[:, 2])
            c_labels.append(label)
            c_parts.append(part)
    quad_arr = np.concatenate(quads) if quads else np.zeros((0, 4, 3))
    normals = np.concatenate([*q_normals, np.array(c_normals).reshape(-1, 3)]) if quads else np.zeros((0, 3))
    centers = np.concatenate([quad_arr.mean(axis=1), np.array([c.mean(axis=0) for c in caps]).reshape(-1, 3)])
    labels = (
        np.concatenate([*q_labels, np.array(c_labels, dtype=np.int64)]).astype(np.int64)
        if quads
        else np.zeros(0, np.int64)
    )
    parts = (
        np.concatenate([*q_parts, np.array(c_parts, dtype=np.int64)]).astype(np.int64)
        if quads
        else np.zeros(0, np.int64)
    )
    return FaceSet(quad_arr, tuple(caps), tuple(holes), normals, centers, labels, parts)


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


def rasterize(
    faces: FaceSet, *, K: FloatArray, T_camera_from_world: Matrix4, width: int, height: int
) -> Raster:
    """Z-buffer the faces over the table on a ``width``×``height`` canvas with matrix ``K``."""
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
    n_quads = len(faces.quads)

    # Quads: project and box them all at once.
    polys: list[tuple[int, npt.NDArray[np.float64], npt.NDArray[np.float64] | None]] = []
    if n_quads:
        q_cam = faces.quads @ R.T + t
        q_ok = front[:n_quads] & np.all(q_cam[:, :, 2] > 1e-3, axis=1)
        q_uv = project_points(q_cam, K)
        polys.extend((i, q_uv[i], None) for i in np.flatnonzero(q_ok).tolist())
    for j, (cap, hole) in enumerate(zip(faces.caps, faces.cap_holes, strict=True)):
        i = n_quads + j
        if not front[i]:
            continue
        cap_cam = cap @ R.T + t
        if np.any(cap_cam[:, 2] <= 1e-3):
            continue
        hole_uv = None if hole is None else project_points(hole @ R.T + t, K)
        polys.append((i, project_points(cap_cam, K), hole_uv))

    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    a_all = n_cam[:, 0] / fx
    b_all = n_cam[:, 1] / fy
    c_all = n_cam[:, 2] - a_all * cx - b_all * cy
    face_labels = faces.labels.tolist()
    for i, uv, hole_uv in polys:
        lo = np.floor(uv.min(axis=0)).astype(np.int64)
        hi = np.ceil(uv.max(axis=0)).astype(np.int64) + 1
        u_lo, v_lo = max(int(lo[0]), 0), max(int(lo[1]), 0)
        u_hi, v_hi = min(int(hi[0]), width), min(int(hi[1]), height)
        if u_hi <= u_lo or v_hi <= v_lo:
            continue
        w, h = u_hi - u_lo, v_hi - v_lo
        mask = np.zeros((h, w), dtype=np.uint8)
        origin = np.array([u_lo, v_lo], dtype=np.float64)
        cv2.fillPoly(mask, [np.round((uv - origin) * _SUBPIXEL).astype(np.int32)], 1, cv2.LINE_8, _SHIFT)
        if hole_uv is not None:
            cv2.fillPoly(
                mask, [np.round((hole_uv - origin) * _SUBPIXEL).astype(np.int32)], 0, cv2.LINE_8, _SHIFT
            )
        inside = mask.view(np.bool_)
        z = _plane_depth((a_all[i], b_all[i], c_all[i]), float(d_all[i]), u0=u_lo, v0=v_lo, w=w, h=h)
        zbuf = depth[v_lo:v_hi, u_lo:u_hi]
        # Fill-rule pixels just outside a face extrapolate its plane: below the table they are not the face.
        inside &= (z > 0) & (z < table[v_lo:v_hi, u_lo:u_hi])
        win = inside & (z < zbuf)
        label = face_labels[i]
        amo = amodal.get(label)
        if amo is None:
            amo = np.zeros((height, width), dtype=np.bool_)
            amodal[label] = amo
        amo_view = amo[v_lo:v_hi, u_lo:u_hi]
        np.logical_or(amo_view, inside, out=amo_view)
        np.copyto(zbuf, z, where=win)
        np.copyto(labels[v_lo:v_hi, u_lo:u_hi], np.uint16(label), where=win)
        np.copyto(face_idx[v_lo:v_hi, u_lo:u_hi], np.int32(i), where=win)
    return Raster(depth_m=depth, labels=labels, face=face_idx, amodal=amodal)
