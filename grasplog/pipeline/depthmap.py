"""Depth resampled onto the colour image grid (seed 002 eq. 2).

The calibration's ``color_to_depth`` is the 2×3 affine ``[[R00, R01, T_X], [R10, R11, T_Y]]``
that maps a colour pixel ``(I_X, I_Y, 1)`` to a depth pixel ``(d_x, d_y)``. Every colour
pixel takes the depth of the depth pixel it maps to (nearest neighbour: depth values are
never blended across an object's edge).
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import PipelineError
from grasplog.types import Observation

__all__ = ["depth_in_color_frame", "depth_on_color_grid", "is_identity_affine"]

_IDENTITY = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def is_identity_affine(color_to_depth: npt.NDArray[np.float64]) -> bool:
    """True when the colour → depth affine maps every pixel onto itself."""
    return bool(np.array_equal(np.asarray(color_to_depth, dtype=np.float64), _IDENTITY))


def _checked(observation: Observation) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]:
    depth = observation.depth
    if depth is None:
        msg = (
            f"the frame stamped {observation.stamp_ns} ns has no depth image; "
            "record depth or choose stages that do not need it"
        )
        raise PipelineError(msg)
    affine = np.asarray(observation.calibration.color_to_depth, dtype=np.float64)
    if affine.shape != (2, 3) or not np.all(np.isfinite(affine)):
        msg = (
            f"calibration.color_to_depth must be a finite 2×3 affine [[a, b, tx], [c, d, ty]], "
            f"got shape {affine.shape}; fix the calibration"
        )
        raise PipelineError(msg)
    return depth.depth_m(), affine


def depth_on_color_grid(observation: Observation, *, step: int) -> npt.NDArray[np.float32]:
    """Depth (m, 0 = missing) at every ``step``-th colour pixel from (0, 0).

    The same values as ``depth_in_color_frame(observation)[::step, ::step]``, at a
    ``step``² smaller cost.
    """
    if step <= 1:
        return depth_in_color_frame(observation)
    depth_m, affine = _checked(observation)
    height, width = observation.color.height, observation.color.width
    out_h, out_w = -(-height // step), -(-width // step)
    if depth_m.shape == (height, width) and is_identity_affine(affine):
        return np.ascontiguousarray(depth_m[::step, ::step], dtype=np.float32)
    grid_affine = affine @ np.diag([float(step), float(step), 1.0])
    out = cv2.warpAffine(
        depth_m,
        grid_affine,
        (out_w, out_h),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )
    return np.asarray(out, dtype=np.float32)


def depth_in_color_frame(observation: Observation) -> npt.NDArray[np.float32]:
    """The observation's depth in metres on the colour grid: float32, H×W of the colour image.

    Missing depth (0 or NaN in the sensor image, or a colour pixel that maps outside the
    depth image) is 0. The result is a new array; it never aliases the observation's.

    Raises:
        PipelineError: when the observation has no depth frame or the affine is not 2×3.
    """
    depth_m, affine = _checked(observation)
    height, width = observation.color.height, observation.color.width
    if depth_m.shape == (height, width) and is_identity_affine(affine):
        return np.array(depth_m, dtype=np.float32, copy=True)
    # WARP_INVERSE_MAP: dst(u, v) = src(affine @ (u, v, 1)), i.e. colour pixel → depth pixel.
    out = cv2.warpAffine(
        depth_m,
        affine,
        (width, height),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )
    return np.asarray(out, dtype=np.float32)
