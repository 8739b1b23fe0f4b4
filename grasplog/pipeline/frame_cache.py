"""Per-observation values several stages need: the colour-grid depth map and the table planes.

The classify, depth and grasp stages need the depth resampled onto the colour grid
(:func:`grasplog.pipeline.depthmap.depth_in_color_frame`); the classical segmenter and
the classifier need the depth on the segmenter's work grid and the table plane fitted
there (:func:`work_grid_plane`), the grasp stage a coarser plane (:func:`table_plane`).
Computing them once per observation keeps the chain cheap. The cache is
keyed on the observation *object* (its identity; the entry holds a strong reference, so
the identity cannot be reused while cached) and keeps the last :data:`CACHE_SIZE`
observations. Every cached value is a pure function of the observation (the plane's
RANSAC uses a generator seeded from the given seed), so a hit and a miss give the same
bytes. Observations are treated as immutable: their arrays must not be changed in place
after a stage has seen them.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from grasplog.pipeline.depthmap import depth_in_color_frame, depth_on_color_grid
from grasplog.pipeline.tableplane import TablePlane, fit_table_plane, pixel_rays
from grasplog.types import CameraIntrinsics, Observation

__all__ = [
    "CACHE_SIZE",
    "PLANE_STEP_PX",
    "clear",
    "color_depth_m",
    "grid_depth_m",
    "table_plane",
    "work_grid_plane",
]

#: Observations kept (the frame in flight and the one before it).
CACHE_SIZE: Final = 2
#: Grid step of the table-plane fit (colour pixels).
PLANE_STEP_PX: Final = 16

_LOCK = threading.Lock()
_ENTRIES: OrderedDict[int, tuple[Observation, dict[Any, Any]]] = OrderedDict()


def _entry(observation: Observation) -> dict[Any, Any]:
    key = id(observation)
    found = _ENTRIES.get(key)
    if found is not None and found[0] is observation:
        _ENTRIES.move_to_end(key)
        return found[1]
    values: dict[Any, Any] = {}
    _ENTRIES[key] = (observation, values)
    while len(_ENTRIES) > CACHE_SIZE:
        _ENTRIES.popitem(last=False)
    return values


def clear() -> None:
    """Forget every cached observation."""
    with _LOCK:
        _ENTRIES.clear()


def color_depth_m(observation: Observation) -> npt.NDArray[np.float32]:
    """``depth_in_color_frame(observation)``, computed once per observation; read-only.

    Raises:
        PipelineError: when the observation has no depth frame or a bad affine.
    """
    with _LOCK:
        values = _entry(observation)
        cached = values.get("depth")
    if cached is not None:
        out: npt.NDArray[np.float32] = cached
        return out
    depth = depth_in_color_frame(observation)
    depth.setflags(write=False)
    with _LOCK:
        _entry(observation)["depth"] = depth
    return depth


def table_plane(observation: Observation, *, seed: int, stage_index: int) -> TablePlane | None:
    """The table plane of the observation's depth (RANSAC seeded by ``(seed, stage_index)``).

    Fitted on every :data:`PLANE_STEP_PX`-th colour pixel (the table fills most of the
    frame) with 32 hypotheses, a 6 mm inlier band, 400 samples and at most 1500 points
    refined; None without depth or with fewer than 3 valid points.
    """
    if observation.depth is None:
        return None
    key = ("plane", seed, stage_index)
    with _LOCK:
        values = _entry(observation)
        if key in values:
            hit: TablePlane | None = values[key]
            return hit
    depth = color_depth_m(observation)
    step = PLANE_STEP_PX
    ray_x, ray_y = pixel_rays(
        observation.calibration.color, height=depth.shape[0], width=depth.shape[1], step=step
    )
    plane = fit_table_plane(
        np.ascontiguousarray(depth[::step, ::step]),
        ray_x,
        ray_y,
        rng=np.random.default_rng((seed, stage_index)),
        iterations=32,
        inlier_m=0.006,
        max_samples=400,
        max_refine_points=1500,
    )
    with _LOCK:
        _entry(observation)[key] = plane
    return plane


def grid_depth_m(observation: Observation, *, step: int) -> npt.NDArray[np.float32]:
    """``depth_on_color_grid(observation, step=step)``, computed once per observation and step; read-only.

    Raises:
        PipelineError: when the observation has no depth frame or a bad affine.
    """
    if step <= 1:
        return color_depth_m(observation)
    key = ("grid_depth", step)
    with _LOCK:
        cached = _entry(observation).get(key)
    if cached is not None:
        out: npt.NDArray[np.float32] = cached
        return out
    depth = np.ascontiguousarray(depth_on_color_grid(observation, step=step), dtype=np.float32)
    depth.setflags(write=False)
    with _LOCK:
        _entry(observation)[key] = depth
    return depth


def work_grid_plane(
    observation: Observation,
    *,
    step: int,
    seed: int,
    stage_index: int,
    iterations: int,
    inlier_m: float,
    max_samples: int,
    max_refine_points: int = 6000,
) -> TablePlane | None:
    """The table plane fitted on every ``step``-th colour pixel (:func:`grid_depth_m`), once per frame.

    The classical segmenter's fit: RANSAC with ``default_rng((seed, stage_index))``,
    ``iterations`` hypotheses, ``inlier_m`` band and ``max_samples`` samples, then least
    squares on at most about ``max_refine_points`` points (see :func:`~grasplog.pipeline.tableplane.fit_table_plane`), with the colour
    intrinsics scaled to the image. Every stage asking with the same arguments gets the
    same plane; None without depth or with fewer than 3 valid points.
    """
    if observation.depth is None:
        return None
    key = ("work_plane", step, seed, stage_index, iterations, inlier_m, max_samples, max_refine_points)
    with _LOCK:
        values = _entry(observation)
        if key in values:
            hit: TablePlane | None = values[key]
            return hit
    depth = grid_depth_m(observation, step=step)
    intr = observation.calibration.color
    width, height = observation.color.width, observation.color.height
    scaled = CameraIntrinsics(
        width=width,
        height=height,
        fx=intr.fx * width / intr.width,
        fy=intr.fy * height / intr.height,
        cx=intr.cx * width / intr.width,
        cy=intr.cy * height / intr.height,
    )
    ray_x, ray_y = pixel_rays(scaled, height=height, width=width, step=step)
    plane = fit_table_plane(
        depth,
        ray_x,
        ray_y,
        rng=np.random.default_rng((seed, stage_index)),
        iterations=iterations,
        inlier_m=inlier_m,
        max_samples=max_samples,
        max_refine_points=max_refine_points,
    )
    with _LOCK:
        _entry(observation)[key] = plane
    return plane
