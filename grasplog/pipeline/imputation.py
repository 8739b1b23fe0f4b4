"""Per-object depth from a depth map on the colour grid, by every imputation method.

Seed 002 (eqs. 5-14) fills the missing (zero) depth pixels of an object's mask and then
averages over the whole mask:

- ``skip``: the zeros stay zeros and are averaged with the rest (eqs. 5, 11);
- ``delete``: the zeros are dropped, the valid pixels averaged (eq. 12);
- ``mean`` / ``median`` / ``mode``: each zero is replaced by that statistic of the valid
  pixels, then every pixel is averaged (eqs. 6-8, 11). Filling with the mean leaves the
  mean of the valid pixels, so ``mean`` equals ``delete`` (seed 002 Table 5).

Beyond the seed, six estimators that never let a hole pull the value (DESIGN.md §8:
a median including the holes gives 499 mm where the truth is 548 mm):

- ``valid_median``: median of the valid pixels;
- ``eroded_median``: median of the valid pixels of the mask eroded by ``erode_px``, so
  that mixed pixels on the silhouette (background, occluders) do not count;
- ``trimmed_mean``: mean of the valid pixels between the ``trim_fraction`` and
  ``1 - trim_fraction`` quantiles;
- ``plane_fit``: a robust plane ``z = a·u + b·v + c`` fitted to the eroded interior,
  evaluated at the mask's centroid: the depth of the object's top surface at its centre;
- ``nearest_fill``: every hole takes the depth of the nearest valid pixel of the mask
  (an imputation that follows steps, rims and curved sides), then the mask is averaged
  (on a regular sample of at most about ``fill_max_pixels`` pixels);
- ``surface_fill``: every hole takes the value of a robust quadratic surface
  ``z(u, v)`` fitted to the valid pixels, then the mask is averaged: the mean distance
  over the object's visible surface, with the holes filled by its local shape.

All depths are metres along the optical axis; pixels are colour-image pixels.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError, PipelineError
from grasplog.pipeline.order_stats import median, sorted_quantile
from grasplog.types import BoolMask, FloatArray, ObjectDepth

__all__ = [
    "EXTRA_METHODS",
    "METHODS",
    "SEED_METHODS",
    "ImputationMethod",
    "ImputationParams",
    "mode_value",
    "nearest_object",
    "object_depth_estimates",
    "seed_estimates",
]

ImputationMethod = Literal[
    "skip",
    "delete",
    "mean",
    "median",
    "mode",
    "valid_median",
    "eroded_median",
    "trimmed_mean",
    "plane_fit",
    "nearest_fill",
    "surface_fill",
]
#: The five methods of seed 002 Table 5, in its column order.
SEED_METHODS: Final[tuple[ImputationMethod, ...]] = ("skip", "delete", "mean", "median", "mode")
#: The methods of grasplog's own design, which ignore the holes.
EXTRA_METHODS: Final[tuple[ImputationMethod, ...]] = (
    "valid_median",
    "eroded_median",
    "trimmed_mean",
    "plane_fit",
    "nearest_fill",
    "surface_fill",
)
#: Every method, in the fixed order of ``ObjectDepth.methods``.
METHODS: Final[tuple[ImputationMethod, ...]] = SEED_METHODS + EXTRA_METHODS


@dataclass(frozen=True, slots=True)
class ImputationParams:
    """Parameters of the estimators (metres and pixels)."""

    mode_bin_m: float = 0.001
    """Bin width of the mode on float depths (m); bins are centred on its multiples."""
    erode_px: int = 3
    """Erosion radius of the mask interior used by eroded_median and plane_fit (px)."""
    trim_fraction: float = 0.1
    """Share of the valid values cut from each end by trimmed_mean (0 ≤ t < 0.5)."""
    plane_inlier_m: float = 0.004
    """Smallest residual band of the plane fit's inliers (m); widened to 3 × the MAD."""
    plane_max_points: int = 1000
    """Most pixels the plane and surface fits use (a regular stride subsample)."""
    fit_iterations: int = 2
    """Least-squares passes of the robust plane and surface fits (each after the first refits the inliers)."""
    fill_max_pixels: int = 4000
    """nearest_fill works on every k-th row and column of a mask larger than this (px)."""

    def validate(self) -> None:
        """Raise ConfigError when a parameter is outside its range."""
        problems = []
        if not self.mode_bin_m > 0:
            problems.append(f"mode_bin_m must be > 0 m, got {self.mode_bin_m}")
        if self.erode_px < 0:
            problems.append(f"erode_px must be >= 0, got {self.erode_px}")
        if not 0.0 <= self.trim_fraction < 0.5:
            problems.append(f"trim_fraction must be in [0, 0.5), got {self.trim_fraction}")
        if not self.plane_inlier_m > 0:
            problems.append(f"plane_inlier_m must be > 0 m, got {self.plane_inlier_m}")
        if self.plane_max_points < 3:
            problems.append(f"plane_max_points must be >= 3, got {self.plane_max_points}")
        if self.fit_iterations < 1:
            problems.append(f"fit_iterations must be >= 1, got {self.fit_iterations}")
        if self.fill_max_pixels < 1:
            problems.append(f"fill_max_pixels must be >= 1, got {self.fill_max_pixels}")
        if problems:
            msg = "invalid depth imputation parameters: " + "; ".join(problems) + "; fix them in [depth]"
            raise ConfigError(msg)


def mode_value(valid_m: FloatArray, *, bin_m: float) -> float:
    """The most frequent depth (m) of ``valid_m`` on bins of ``bin_m`` centred on its multiples.

    Ties go to the nearest (smallest) depth, so the result is deterministic. NaN when
    ``valid_m`` is empty.
    """
    if valid_m.size == 0:
        return math.nan
    bins = np.rint(valid_m / bin_m).astype(np.int64)
    low = int(bins.min())
    counts = np.bincount(bins - low)
    return float((int(np.argmax(counts)) + low) * bin_m)


def seed_estimates(values_m: FloatArray, *, mode_bin_m: float) -> dict[ImputationMethod, float]:
    """The five methods of seed 002 on one object's mask values (m; 0 = missing).

    ``values_m`` holds every pixel of the mask, holes included. Every method is NaN
    when the mask has no valid pixel.
    """
    values = np.asarray(values_m, dtype=np.float64)
    valid = values[values > 0]
    if valid.size == 0:
        return dict.fromkeys(SEED_METHODS, math.nan)
    return _seed_from(valid, np.sort(valid), n_total=values.size, mode_bin_m=mode_bin_m)


def _sorted_median(ordered: FloatArray) -> float:
    """The median of an ascending array (as ``np.median``: the mean of the two middle values)."""
    n = ordered.size
    mid = n // 2
    if n % 2:
        return float(ordered[mid])
    return float(np.mean(ordered[mid - 1 : mid + 1]))


def _seed_from(
    valid: FloatArray, ordered: FloatArray, *, n_total: int, mode_bin_m: float
) -> dict[ImputationMethod, float]:
    """Seed 002's five methods from the valid values (row-major) and the same values sorted."""
    fills = {
        "mean": float(valid.mean()),
        "median": _sorted_median(ordered),
        "mode": mode_value(ordered, bin_m=mode_bin_m),
    }
    holes = n_total - valid.size  # eq. 11's denominator is n_i + z_i = n_total
    valid_sum = float(valid.sum())
    out: dict[ImputationMethod, float] = {
        "skip": valid_sum / n_total,  # eqs. 5, 11: zeros averaged in
        "delete": valid_sum / valid.size,  # eq. 12
    }
    for name in ("mean", "median", "mode"):
        # eqs. 6-8 then 11: every hole takes the fill value, then the whole mask is averaged.
        out[name] = (valid_sum + holes * fills[name]) / n_total
    return out


@functools.lru_cache(maxsize=8)
def _ellipse(radius_px: int) -> npt.NDArray[np.uint8]:
    """The elliptic structuring element of radius ``radius_px`` (read-only, shared)."""
    kernel = np.asarray(
        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1)), dtype=np.uint8
    )
    kernel.setflags(write=False)
    return kernel


def _erode(mask_u8: npt.NDArray[np.uint8], radius_px: int) -> npt.NDArray[np.uint8]:
    if radius_px == 0:
        return mask_u8
    out = cv2.erode(mask_u8, _ellipse(radius_px), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return np.asarray(out, dtype=np.uint8)


def _least_squares(design: FloatArray, target: FloatArray) -> FloatArray:
    """Least squares by the normal equations, summed with einsum (no BLAS threads, no LAPACK SVD).

    The designs here have ≤ 6 well-scaled columns, so the normal equations are accurate.
    """
    gram = np.einsum("ij,ik->jk", design, design)
    rhs = np.einsum("ij,i->j", design, target)
    try:
        return np.asarray(np.linalg.solve(gram, rhs), dtype=np.float64)
    except np.linalg.LinAlgError:
        solution, *_ = np.linalg.lstsq(design, target, rcond=None)
        return np.asarray(solution, dtype=np.float64)


def _plane_at(
    u: FloatArray, v: FloatArray, z: FloatArray, *, at_uv: tuple[float, float], params: ImputationParams
) -> float:
    """Robust plane fit z = a·(u - u0) + b·(v - v0) + c; returns c (m)."""
    if z.size > params.plane_max_points:
        stride = -(-z.size // params.plane_max_points)
        u, v, z = u[::stride], v[::stride], z[::stride]
    if z.size < 3:
        return float(median(z)) if z.size else math.nan
    u0, v0 = at_uv
    design = np.column_stack((u - u0, v - v0, np.ones_like(z)))
    keep = np.ones(z.size, dtype=bool)
    coeffs: FloatArray | None = None  # the median of z when no fit runs (computed only then)
    for i in range(params.fit_iterations):
        if int(keep.sum()) < 3:
            break
        # The first fit keeps every point: the arrays themselves, not copies (the same values).
        coeffs = (
            _least_squares(design, np.ascontiguousarray(z))
            if i == 0
            else _least_squares(design[keep], z[keep])
        )
        residual = np.abs(design @ coeffs - z)
        mad = float(median(residual[keep]))
        band = max(params.plane_inlier_m, 3.0 * 1.4826 * mad)
        new_keep = residual <= band
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    if coeffs is None:
        return float(median(z))
    return float(coeffs[2])


def _surface_fill(
    u: FloatArray,
    v: FloatArray,
    z: FloatArray,
    hole_u: FloatArray,
    hole_v: FloatArray,
    *,
    params: ImputationParams,
) -> float:
    """Mean over the mask with holes filled by a robust quadratic fit to the valid pixels (m)."""
    n_total = z.size + hole_u.size
    if hole_u.size == 0:
        return float(z.mean())
    u0, v0 = float(u.mean()), float(v.mean())
    scale = max(1.0, float(np.ptp(u)), float(np.ptp(v)))

    def design(uu: FloatArray, vv: FloatArray) -> FloatArray:
        du, dv = (uu - u0) / scale, (vv - v0) / scale
        return np.column_stack((np.ones_like(du), du, dv, du * du, du * dv, dv * dv))

    stride = max(1, -(-z.size // params.plane_max_points))
    fu, fv, fz = u[::stride], v[::stride], z[::stride]
    if fz.size < 12:
        return (float(z.sum()) + float(median(z)) * hole_u.size) / n_total
    a = design(fu, fv)
    keep = np.ones(fz.size, dtype=bool)
    coeffs: FloatArray = np.zeros(6)
    for i in range(params.fit_iterations):
        # The first fit keeps every point: the arrays themselves, not copies (the same values).
        coeffs = _least_squares(a, np.ascontiguousarray(fz)) if i == 0 else _least_squares(a[keep], fz[keep])
        residual = np.abs(a @ coeffs - fz)
        band = max(params.plane_inlier_m, 3.0 * 1.4826 * float(median(residual[keep])))
        new_keep = residual <= band
        if int(new_keep.sum()) < 12 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    # The holes' sum from a regular subsample of them (a smooth fit varies slowly).
    hole_stride = max(1, -(-hole_u.size // params.plane_max_points))
    filled = design(hole_u[::hole_stride], hole_v[::hole_stride]) @ coeffs
    # A fit is only trusted inside the range it was fitted on.
    low, high = float(fz[keep].min()), float(fz[keep].max())
    hole_sum = float(np.clip(filled, low, high).mean()) * hole_u.size
    return (float(z.sum()) + hole_sum) / n_total


def _nearest_fill(mask_crop: BoolMask, depth_crop: npt.NDArray[np.float32], *, max_pixels: int) -> float:
    """Mean over the mask with every hole given the depth of its nearest valid mask pixel (m).

    A mask of more than ``max_pixels`` pixels is sampled every k-th row and column first
    (the distance transform is the estimator's cost; the mean of a regular sample is the
    mean of the whole to far below a millimetre).
    """
    n_mask = int(np.count_nonzero(mask_crop))
    step = max(1, math.ceil(math.sqrt(n_mask / max_pixels)))
    if step > 1:
        mask_crop, depth_crop = mask_crop[::step, ::step], depth_crop[::step, ::step]
    valid = mask_crop & (depth_crop > 0)
    if not valid.any():  # the sample missed every valid pixel: a mean over the valid ones
        return math.nan
    holes = mask_crop & ~valid
    values = depth_crop[valid].astype(np.float64)
    if not holes.any():
        return float(values.mean())
    source = (~valid).view(np.uint8)  # 0 at valid pixels, 1 elsewhere
    _, labels = cv2.distanceTransformWithLabels(source, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    # Labels number the zero (valid) pixels from 1 in row-major order, as np.nonzero does.
    filled = values[np.asarray(labels)[holes] - 1]
    return (float(values.sum()) + float(filled.sum())) / float(values.size + holes.sum())


def object_depth_estimates(
    *,
    depth_m: npt.NDArray[np.float32],
    mask: BoolMask,
    bbox_px: tuple[int, int, int, int] | None = None,
    params: ImputationParams = ImputationParams(),
) -> tuple[tuple[tuple[ImputationMethod, float], ...], float]:
    """Every method's depth (m) of one object, in :data:`METHODS` order, and its valid share.

    Args:
        depth_m: Depth on the colour grid (m, H×W, 0 = missing), e.g. from
            :func:`grasplog.pipeline.depthmap.depth_in_color_frame`.
        mask: The object's H×W mask on the same grid.
        bbox_px: ``(x0, y0, x1, y1)`` enclosing the mask (x1, y1 exclusive), to work on a
            crop; the whole image when None.
        params: Estimator parameters.

    Returns:
        ``((method, depth_m), ...)`` with NaN where a method has no valid pixel, and the
        share of mask pixels holding a measured depth (0 for an empty mask).
    """
    if depth_m.shape != mask.shape:
        msg = (
            f"the depth map ({depth_m.shape}) and the mask ({mask.shape}) must share the colour grid; "
            "map depth with depth_in_color_frame first"
        )
        raise PipelineError(msg)
    height, width = mask.shape
    x0, y0, x1, y1 = bbox_px if bbox_px is not None else (0, 0, width, height)
    x0, y0 = max(0, int(x0)), max(0, int(y0))
    x1, y1 = min(width, int(x1)), min(height, int(y1))
    nan_result = tuple((name, math.nan) for name in METHODS)
    if x1 <= x0 or y1 <= y0:
        return nan_result, 0.0
    mask_crop = mask[y0:y1, x0:x1]
    if mask_crop.dtype != np.bool_:
        mask_crop = mask_crop != 0
    depth_crop = depth_m[y0:y1, x0:x1]
    rows, cols = np.nonzero(mask_crop)  # row-major, as every index below
    if rows.size == 0:
        return nan_result, 0.0
    values = depth_crop[mask_crop].astype(np.float64)  # row-major, as rows and cols
    valid_mask = values > 0
    valid = values[valid_mask]
    n_valid = valid.size
    valid_fraction = n_valid / values.size
    if n_valid == 0:
        return nan_result, valid_fraction
    # One sort serves every order statistic: the medians, the mode's bins, the trim.
    ordered = np.sort(valid)
    estimates = _seed_from(valid, ordered, n_total=values.size, mode_bin_m=params.mode_bin_m)
    estimates["valid_median"] = _sorted_median(ordered)
    if params.trim_fraction > 0 and n_valid > 2:
        low = sorted_quantile(ordered, params.trim_fraction)
        high = sorted_quantile(ordered, 1.0 - params.trim_fraction)
        start = int(np.searchsorted(ordered, low, side="left"))
        stop = int(np.searchsorted(ordered, high, side="right"))
        estimates["trimmed_mean"] = (
            float(ordered[start:stop].mean()) if stop > start else estimates["valid_median"]
        )
    else:
        estimates["trimmed_mean"] = float(valid.mean())
    u_all, v_all = cols.astype(np.float64), rows.astype(np.float64)
    centroid = (float(u_all.mean()), float(v_all.mean()))

    # The eroded interior (the border counts as outside); a mask thinner than the
    # erosion falls back to the whole mask.
    interior = _erode(np.ascontiguousarray(mask_crop).view(np.uint8), params.erode_px)
    inside = (interior[mask_crop] > 0) & valid_mask
    if not inside.any():
        inside = valid_mask
    z_inside = values[inside]
    estimates["eroded_median"] = float(median(z_inside))
    estimates["plane_fit"] = _plane_at(u_all[inside], v_all[inside], z_inside, at_uv=centroid, params=params)
    estimates["nearest_fill"] = _nearest_fill(mask_crop, depth_crop, max_pixels=params.fill_max_pixels)
    if not math.isfinite(estimates["nearest_fill"]):
        estimates["nearest_fill"] = _nearest_fill(mask_crop, depth_crop, max_pixels=values.size)
    holes = ~valid_mask
    estimates["surface_fill"] = _surface_fill(
        u_all[valid_mask], v_all[valid_mask], valid, u_all[holes], v_all[holes], params=params
    )
    return tuple((name, estimates[name]) for name in METHODS), valid_fraction


def nearest_object(objects: Sequence[ObjectDepth]) -> int:
    """The target of seed 002 eqs. 4 and 13: the object of smallest chosen depth.

    Objects whose depth is NaN or not positive are never the target; ties go to the
    smaller instance id. Returns 0 when no object has a depth.
    """
    best_id, best_depth = 0, math.inf
    for obj in objects:
        depth = obj.depth_m
        if not (math.isfinite(depth) and depth > 0):
            continue
        if depth < best_depth or (depth == best_depth and obj.instance_id < best_id):
            best_id, best_depth = obj.instance_id, depth
    return best_id
