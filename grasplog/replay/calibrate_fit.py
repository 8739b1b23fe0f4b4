"""The numerical parts of ``grasplog calibrate``: corner detection and the joint refinement.

Units: metres, pixels; ``T_a_from_b`` 4×4 as everywhere (DESIGN.md §3).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from grasplog.pipeline import geometry as g
from grasplog.types import ColorImage, FloatArray, Matrix4

__all__ = ["detect_square_corners", "pixels_to_world", "refine_jointly"]

_CORNER_SEARCH_PX = 4.0


def detect_square_corners(
    color: ColorImage, approx_px: FloatArray, *, search_px: float = _CORNER_SEARCH_PX
) -> FloatArray | None:
    """Sub-pixel corners of the square near ``approx_px`` (N×2), or None when one drifts away.

    Uses OpenCV's ``cornerSubPix`` on the grey image; a corner that moves more than
    ``search_px`` from its prior, or lands outside the image, fails the detection.
    """
    import cv2

    grey = cv2.cvtColor(np.ascontiguousarray(color.rgb()), cv2.COLOR_RGB2GRAY).astype(np.float32)
    h, w = grey.shape
    prior = np.asarray(approx_px, dtype=np.float32).reshape(-1, 1, 2)
    if (
        not np.isfinite(prior).all()
        or (prior < 3).any()
        or (prior[..., 0] > w - 4).any()
        or (prior[..., 1] > h - 4).any()
    ):
        return None
    half = max(2, round(search_px))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    refined = cv2.cornerSubPix(grey, prior.copy(), (half, half), (-1, -1), criteria)
    out: FloatArray = np.asarray(refined, dtype=np.float64).reshape(-1, 2)
    if float(np.max(np.linalg.norm(out - prior.reshape(-1, 2), axis=1))) > search_px:
        return None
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
