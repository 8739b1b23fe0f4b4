"""The depth stage ``depth.imputation``: per-object depth by every method, nearest target.

Depth is first resampled onto the colour grid through the calibration's colour → depth
affine (seed 002 eq. 2, :func:`grasplog.pipeline.depthmap.depth_in_color_frame`, once per
observation: :func:`grasplog.pipeline.frame_cache.color_depth_m`); then
every object's mask is scored by all the methods of :mod:`grasplog.pipeline.imputation`
(kept in ``ObjectDepth.methods`` in :data:`~grasplog.pipeline.imputation.METHODS` order),
the configured one is the object's ``depth_m``, and the nearest object is the target
(seed 002 eqs. 4, 13).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.frame_cache import color_depth_m
from grasplog.pipeline.imputation import (
    METHODS,
    ImputationMethod,
    ImputationParams,
    nearest_object,
    object_depth_estimates,
)
from grasplog.pipeline.registry import StageContext, register
from grasplog.types import DetectionArray, ObjectDepth, ObjectDepthArray, Observation

__all__ = ["ImputationDepthConfig", "ImputationDepthStage", "object_depths_from_map"]


@dataclass(frozen=True, slots=True)
class ImputationDepthConfig:
    """Parameters of ``depth.imputation``."""

    method: ImputationMethod = "valid_median"
    """Method whose value is each object's depth_m: skip, delete, mean, median, mode (seed 002), valid_median, eroded_median, trimmed_mean, plane_fit, nearest_fill, surface_fill."""
    mode_bin_m: float = 0.001
    """Bin width of the mode on float depths (m)."""
    erode_px: int = 3
    """Erosion radius of the mask interior for eroded_median and plane_fit (px)."""
    trim_fraction: float = 0.1
    """Share of valid depths cut from each end by trimmed_mean."""
    plane_inlier_m: float = 0.004
    """Smallest inlier band of the robust fits of plane_fit and surface_fill (m)."""
    plane_max_points: int = 1000
    """Most pixels plane_fit and surface_fill fit to (a regular subsample)."""
    fit_iterations: int = 2
    """Least-squares passes of the robust fits of plane_fit and surface_fill."""
    fill_max_pixels: int = 4000
    """nearest_fill works on every k-th row and column of a mask larger than this (px)."""

    def params(self) -> ImputationParams:
        """The estimator parameters of this config."""
        return ImputationParams(
            mode_bin_m=self.mode_bin_m,
            erode_px=self.erode_px,
            trim_fraction=self.trim_fraction,
            plane_inlier_m=self.plane_inlier_m,
            plane_max_points=self.plane_max_points,
            fit_iterations=self.fit_iterations,
            fill_max_pixels=self.fill_max_pixels,
        )

    def validate(self) -> None:
        """Raise ConfigError when a parameter is out of range."""
        if self.method not in METHODS:
            msg = f"depth.method must be one of {', '.join(METHODS)}, got {self.method!r}"
            raise ConfigError(msg)
        self.params().validate()


def object_depths_from_map(
    *,
    depth_m: npt.NDArray[np.float32],
    detections: DetectionArray,
    method: ImputationMethod,
    params: ImputationParams,
) -> ObjectDepthArray:
    """Every detection's depth by every method on a colour-grid depth map (m, 0 = missing)."""
    objects = []
    for det in detections.detections:
        estimates, valid_fraction = object_depth_estimates(
            depth_m=depth_m, mask=det.mask, bbox_px=det.bbox_px, params=params
        )
        chosen = dict(estimates)[method]
        objects.append(
            ObjectDepth(
                instance_id=det.instance_id,
                methods=tuple((name, float(value)) for name, value in estimates),
                chosen_method=method,
                depth_m=float(chosen),
                valid_fraction=valid_fraction,
            )
        )
    return ObjectDepthArray(
        stamp_ns=detections.stamp_ns,
        objects=tuple(objects),
        target_id=nearest_object(objects),
        frame_id=detections.frame_id,
    )


@register("depth", "imputation", ImputationDepthConfig)
class ImputationDepthStage:
    """Per-object depth by seed 002's five imputation methods and six hole-free ones; nearest object is the target."""

    def __init__(self, config: ImputationDepthConfig, context: StageContext) -> None:
        self.config = config
        self.context = context
        self._params = config.params()

    def __call__(self, observation: Observation, detections: DetectionArray) -> ObjectDepthArray:
        if observation.depth is None:
            msg = "the frame has no depth image"
            raise StageSkipped(msg)
        depth_m = color_depth_m(observation)
        return object_depths_from_map(
            depth_m=depth_m, detections=detections, method=self.config.method, params=self._params
        )
