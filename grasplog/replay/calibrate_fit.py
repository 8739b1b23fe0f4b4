"""The numerical parts of ``grasplog calibrate``: corner detection and the joint refinement.

Units: metres, pixels; ``T_a_from_b`` 4×4 as everywhere (DESIGN.md §3).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from grasplog.pipeline import geometry as g
from grasplog.types import ColorImage, FloatArray, Matrix4

__all__ = ["detect_square_corners", "pixels_to_world", "refine_jointly"]

_CORNER_SEARCH_PX = 4.0


def _edge_line(
    grey: npt.NDArray[np.float32], a: FloatArray, b: FloatArray, search_px: float
) -> FloatArray | None:
    """The line (point, unit direction) of the straight edge running from near ``a`` to near ``b``.

    Intensity profiles across the edge (±``search_px`` + 2 px) are sampled at many
    points between 15 % and 85 % of its length; each gives an edge point from the area
    under its normalised profile, and a least-squares line through them (outliers
    dropped once) is returned as a 2×2 array ``[point, direction]``. Averaging along the
    edge makes the result sub-pixel where a corner detector is biased.
    """
    import cv2

    length = float(np.linalg.norm(b - a))
    if length < 12.0:
        return None
    t = (b - a) / length
    n = np.array([-t[1], t[0]])
    along = np.linspace(0.15 * length, 0.85 * length, max(8, int(length / 2)))
    across = np.arange(-(search_px + 2), search_px + 2 + 1e-9, 0.25)
    pts = a[None, None, :] + along[:, None, None] * t + across[None, :, None] * n
    prof = cv2.remap(
        grey, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR
    ).astype(np.float64)
    # Normalise each profile to run 0 → 1 across the edge (ends averaged over 1 px) and
    # take the edge where the area under it says: e = end - ∫ q. Unlike a 50 % crossing
    # of the interpolated profile this is unbiased for area-sampled (anti-aliased) edges.
    start, end = prof[:, :4].mean(axis=1), prof[:, -4:].mean(axis=1)
    contrast = np.abs(end - start)
    q = np.clip((prof - start[:, None]) / np.where(contrast > 0, end - start, 1.0)[:, None], 0.0, 1.0)
    offsets = across[-1] - np.trapezoid(q, across, axis=1)
    good = (contrast >= 20.0) & (np.abs(offsets) <= search_px)
    edge = [a + along[k] * t + offsets[k] * n for k in np.flatnonzero(good)]
    if len(edge) < 6:
        return None
    e = np.asarray(edge)
    for _ in range(2):
        centre_pt = e.mean(axis=0)
        _, _, vt = np.linalg.svd(e - centre_pt)
        direction, normal = vt[0], vt[1]
        residual = np.abs((e - centre_pt) @ normal)
        keep = residual < max(3 * float(np.median(residual)), 0.3)
        if keep.all() or keep.sum() < 6:
            break
        e = e[keep]
    out: FloatArray = np.stack([centre_pt, direction])
    return out


def _intersect(l1: FloatArray, l2: FloatArray) -> FloatArray | None:
    (p1, d1), (p2, d2) = l1, l2
    m = np.column_stack([d1, -d2])
    if abs(float(np.linalg.det(m))) < 1e-6:
        return None
    s, _ = np.linalg.solve(m, p2 - p1)
    out: FloatArray = p1 + s * d1
    return out


def detect_square_corners(
    color: ColorImage, approx_px: FloatArray, *, search_px: float = _CORNER_SEARCH_PX
) -> FloatArray | None:
    """Sub-pixel corners (4×2, px) of the square whose corners are roughly ``approx_px``.

    ``approx_px`` lists the 4 corners in order around the square (e.g. projected from a
    first PnP). Each side is located as a straight edge (see :func:`_edge_line`) and
    adjacent sides are intersected. None when a side is not found or a corner moves
    more than ``search_px`` from its prior.
    """
    import cv2

    prior = np.asarray(approx_px, dtype=np.float64).reshape(-1, 2)
    grey = cv2.cvtColor(np.ascontiguousarray(color.rgb()), cv2.COLOR_RGB2GRAY).astype(np.float32)
    h, w = grey.shape
    margin = 2 * search_px + 2
    if (
        prior.shape != (4, 2)
        or not np.isfinite(prior).all()
        or (prior < margin).any()
        or (prior[:, 0] > w - 1 - margin).any()
        or (prior[:, 1] > h - 1 - margin).any()
    ):
        return None
    lines = [_edge_line(grey, prior[i], prior[(i + 1) % 4], search_px) for i in range(4)]
    corners = []
    for i in range(4):
        before, after = lines[i - 1], lines[i]
        if before is None or after is None:
            return None
        corner = _intersect(before, after)
        if corner is None or float(np.linalg.norm(corner - prior[i])) > search_px:
            return None
        corners.append(corner)
    out: FloatArray = np.asarray(corners)
    return out


def pixels_to_world(uv: FloatArray, heights: FloatArray, T_cw: Matrix4, intr: Any) -> FloatArray:
    """Pixels on the planes z_world = height (one per pixel), in the world frame."""
    T_wc = g.invert_transform(T_cw)
    normal_c = T_cw[:3, :3] @ np.array([0.0, 0.0, 1.0])
    out = np.empty((len(uv), 3))
    for i, (p, h) in enumerate(zip(uv, heights, strict=True)):
        point_c = g.transform_points(T_cw, [[0.0, 0.0, float(h)]])[0]
        hit = g.ray_plane_intersection([p], intr, plane_point_camera_m=point_c, plane_normal_camera=normal_c)
        out[i] = g.transform_points(T_wc, hit)[0]
    return out


def _perturb(T: Matrix4, d: FloatArray) -> Matrix4:
    angle = float(np.linalg.norm(d[:3]))
    rot = g.rotation_about_axis(d[:3], angle) if angle > 0 else np.eye(3)
    return g.make_transform(rot @ T[:3, :3], T[:3, 3] + d[3:])


def refine_jointly(
    T_cw: Matrix4,
    T_bw: Matrix4,
    *,
    marked_uv: FloatArray,
    marked_world: FloatArray,
    touched_uv: FloatArray,
    touched_base: FloatArray,
    heights: FloatArray,
    intr: Any,
    sigma_px: float,
    sigma_m: float,
    iterations: int = 40,
) -> tuple[Matrix4, Matrix4]:
    """Camera → world and world → base refined together (Levenberg-Marquardt).

    Residuals, each over its expected noise: the marked points' reprojection (px), the
    touched points' reprojection through base → world → camera (px, the measurement
    error seen at the point's range added), and the touched points' height above the
    square's face (m). The seed's PnP constrains range and tilt from a 6 cm square only;
    the touched points spread over the table pin them down.
    """

    def residuals(x: FloatArray) -> FloatArray:
        Tc, Tb = _perturb(T_cw, x[:6]), _perturb(T_bw, x[6:])
        r1 = (g.project(g.transform_points(Tc, marked_world), intr) - marked_uv).ravel() / sigma_px
        pw = g.transform_points(g.invert_transform(Tb), touched_base)
        pc = g.transform_points(Tc, pw)
        sigma = np.sqrt(sigma_px**2 + (intr.fx * sigma_m / np.maximum(pc[:, 2], 1e-3)) ** 2)
        r2 = ((g.project(pc, intr) - touched_uv) / sigma[:, None]).ravel()
        r3 = (pw[:, 2] - heights) / sigma_m
        out: FloatArray = np.nan_to_num(np.concatenate([r1, r2, r3]), nan=1e6)
        return out

    x = np.zeros(12)
    r = residuals(x)
    cost = float(r @ r)
    lam = 1e-3
    eps = 1e-7
    for _ in range(iterations):
        J = np.empty((r.size, 12))
        for k in range(12):
            step = np.zeros(12)
            step[k] = eps
            J[:, k] = (residuals(x + step) - r) / eps
        JtJ = J.T @ J
        grad = J.T @ r
        improved = False
        for _ in range(10):
            dx = np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ) + 1e-12), -grad)
            r_new = residuals(x + dx)
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                x, r, cost = x + dx, r_new, cost_new
                lam = max(lam / 3, 1e-9)
                improved = True
                break
            lam *= 5
        if not improved or float(np.max(np.abs(dx))) < 1e-10:
            break
    return _perturb(T_cw, x[:6]), _perturb(T_bw, x[6:])
