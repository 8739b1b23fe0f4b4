"""The frame's table as every stage sees it: the default plane fit and heights above it.

The classical segmenter fits the table plane on its work grid; the shape classifier,
the grasp metric and the learned segmenter's depth channel need the same plane. They
share it through :mod:`grasplog.pipeline.frame_cache`: :func:`default_table_plane` asks
with exactly the classical segmenter's default parameters (:data:`DEFAULT_PLANE_FIT`,
which :class:`~grasplog.pipeline.stages.segment_classical.ClassicalSegmentConfig` uses as
its defaults), so the plane is fitted once per frame whichever stage asks first, and no
stage module imports another.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from grasplog.pipeline import frame_cache
from grasplog.pipeline.tableplane import TablePlane, pixel_rays, plane_heights_m
from grasplog.types import Observation

__all__ = ["DEFAULT_PLANE_FIT", "PLANE_STAGE_INDEX", "PlaneFit", "default_table_plane", "table_heights_m"]

#: Stage index in the plane fit's generator ``default_rng((seed, index))``: segment's (0).
PLANE_STAGE_INDEX: Final = 0


@dataclass(frozen=True, slots=True)
class PlaneFit:
    """How the table plane is fitted (the classical segmenter's defaults).

    Attributes:
        work_width_px: The grid samples the frame every ``round(width / this)`` px.
        inlier_mm: RANSAC inlier distance (mm).
        iterations: RANSAC plane hypotheses.
        samples: Depth points sampled for RANSAC.
        refine_points: At most about this many points refine the plane by least squares.
    """

    work_width_px: int = 320
    inlier_mm: float = 6.0
    iterations: int = 32
    samples: int = 600
    refine_points: int = 3000

    def step(self, width: int) -> int:
        """The grid's sampling step for a frame ``width`` px wide."""
        return max(1, round(width / self.work_width_px))


DEFAULT_PLANE_FIT: Final = PlaneFit()


def default_table_plane(observation: Observation, *, seed: int) -> TablePlane | None:
    """The frame's table plane as the classical segmenter fits it with its default config.

    Computed once per observation (:func:`grasplog.pipeline.frame_cache.work_grid_plane`):
    a cache hit when ``segment.classical`` with its defaults, or another stage asking
    this, already ran on the frame; the same plane either way. None without depth.
    """
    fit = DEFAULT_PLANE_FIT
    return frame_cache.work_grid_plane(
        observation,
        step=fit.step(observation.color.width),
        seed=seed,
        stage_index=PLANE_STAGE_INDEX,
        iterations=fit.iterations,
        inlier_m=fit.inlier_mm / 1000.0,
        max_samples=fit.samples,
        max_refine_points=fit.refine_points,
    )


def table_heights_m(observation: Observation, *, seed: int) -> npt.NDArray[np.float32] | None:
    """Height (m) above the default table plane of every colour pixel, NaN without depth.

    None when the observation has no depth or no plane could be fitted.
    """
    if observation.depth is None:
        return None
    plane = default_table_plane(observation, seed=seed)
    if plane is None:
        return None
    depth_m = frame_cache.color_depth_m(observation)
    height, width = depth_m.shape
    ray_x, ray_y = pixel_rays(observation.calibration.color, height=height, width=width, step=1)
    return plane_heights_m(depth_m, ray_x, ray_y, plane)
