"""The grasp stage ``grasp.rules``: per-category grasp centre, closing axis and opening.

Each object's category picks its seed 000 rule (:mod:`grasplog.pipeline.grasp_rules`);
the angle comes from that rule or, configured per category or globally, from seed 002's
rotation search. With ``visible_body`` a long or plain columnar object's centre whose
jaws would not close on its full-width visible body (the object is partly hidden: a
bottle crossed by another) moves to its longest visible full-width run
(:func:`grasplog.pipeline.grasp_rules.visible_body_center`, rule suffix ``+visible``).
With ``curvature_axis`` a plain columnar object's closing axis first turns to its
depth's strongest curvature when the rule's axis is far from it (a lying bottle's short
visible piece, whose outline's edges are its cuts;
:func:`grasplog.pipeline.grasp_rules.curvature_axis`, rule suffix ``+curvature``).
The opening in metres is measured on the object's 3-D points
(``opening = "metric"``, :mod:`grasplog.pipeline.grasp_metric`): the points standing on
the table plane, projected onto it, within the jaws' band along the closing axis. When
the rule leaves the axis free (a plain columnar object, a rotation-search fallback) and
its axis needs more than the gripper opens, the axis of the smallest metric opening is
taken instead (a box seen obliquely is wide in the image but thin along the line of
sight); with ``handle_fallback`` a columnar object still too wide is tried at its
handle. With ``columnar_center = "top"`` a standing columnar object (taller than
``top_min_aspect`` × its footprint's length: a bottle) is held on its axis
``below_top_mm`` under its top instead of at its silhouette's middle (seen obliquely,
the silhouette's middle is far down the bottle). Without a table plane or enough points
above it, the opening follows from the pinhole model at the object's depth (``opening =
"pinhole"`` always does). A grasp wider than the gripper's opening limit is kept with
``feasible=False``. The candidates' ``target_id`` is the depth stage's target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import ConfigError
from grasplog.pipeline.frame_cache import color_depth_m
from grasplog.pipeline.grasp_metric import (
    Footprint,
    band_extent_m,
    image_angle_rad,
    narrowest_direction,
    object_footprint,
    plane_direction,
    plane_point,
    silhouette_pad_m,
    top_center_px,
)
from grasplog.pipeline.grasp_rules import (
    BladeGraspPart,
    ObjectView,
    RuleGrasp,
    blade_quadrant,
    circle_inner_contour,
    curvature_axis,
    long_lsd,
    mug_handle,
    object_view,
    opening_along,
    rotation_search_rule,
    visible_body_center,
)
from grasplog.pipeline.registry import StageContext, register
from grasplog.pipeline.table import default_table_plane
from grasplog.pipeline.tableplane import TablePlane
from grasplog.types import (
    CameraIntrinsics,
    Detection,
    DetectionArray,
    Grasp,
    GraspArray,
    ObjectDepthArray,
    Observation,
)

__all__ = ["RulesGraspConfig", "RulesGraspStage", "metres_per_pixel"]

AngleMethod = Literal["rules", "rotation_search"]
CategoryAngle = Literal["global", "rules", "rotation_search"]
OpeningMethod = Literal["metric", "pinhole"]
ColumnarCenter = Literal["rule", "top"]


@dataclass(frozen=True, slots=True)
class RulesGraspConfig:
    """Parameters of ``grasp.rules``."""

    angle_method: AngleMethod = "rules"
    """Where the closing axis comes from for every category: rules (seed 000) or rotation_search (seed 002)."""
    long_angle: CategoryAngle = "global"
    """Angle method for long objects (global = angle_method)."""
    circle_angle: CategoryAngle = "global"
    """Angle method for circle objects (global = angle_method)."""
    columnar_angle: CategoryAngle = "global"
    """Angle method for columnar objects (global = angle_method)."""
    blade_angle: CategoryAngle = "global"
    """Angle method for blade objects (global = angle_method)."""
    jaw_m: float = 0.02
    """Jaw width (m): the grasp rectangle's height."""
    max_opening_m: float = 0.08
    """Gripper opening limit (m); wider grasps are kept and marked infeasible (seed 000: 80 mm)."""
    rotation_step_deg: float = 1.0
    """Turn step of the rotation search (deg); seed 002 uses 1°."""
    crop_margin_px: int = 4
    """Margin around each object's box when cropping it for the rules (px)."""
    lsd_scale: float = 0.5
    """Scale LSD works at (OpenCV's default is 0.8; 0.5 costs half as much, same Cornell success on bench-v1)."""
    lsd_min_length_ratio: float = 0.3
    """LSD rules need a segment at least this share of the object's diagonal, else fall back."""
    mug_body_kernel_ratio: float = 0.5
    """Radius of the opening that removes a mug's handle, as a share of the mask's largest inscribed radius."""
    handle_colour: bool = True
    """A mug's handle is only its pixels coloured more like the mug than like the table around it (a mask that fills the loop's hole would centre the grasp in the hole)."""
    blade_grasp_part: BladeGraspPart = "wider"
    """Which half of a blade object is its grasp part: wider or narrower."""
    blade_part_width_ratio: float = 0.6
    """The grasp part is the run of slices at least this share of its half's widest slice."""
    opening: OpeningMethod = "metric"
    """How the opening is measured: metric (the object's 3-D points on the table plane) or pinhole (image width × z / f)."""
    free_axis_narrowest: bool = True
    """With metric openings: a free-axis rule (plain columnar, rotation search) too wide for the gripper takes the narrowest axis."""
    handle_fallback: bool = False
    """With metric openings: a columnar object too wide for the gripper is grasped at its handle when one is found (off: on bench-v1 it finds lying bottles' necks)."""
    columnar_center: ColumnarCenter = "top"
    """Grasp centre of a plain columnar object: rule (the silhouette's) or top (on its top's axis, below_top_mm under the top; needs metric openings)."""
    below_top_mm: float = 45.0
    """With columnar_center = top: how far under the object's top the fingertips close (mm)."""
    top_min_aspect: float = 1.5
    """With columnar_center = top: only objects at least this many times taller than their footprint is long (standing bottles)."""
    min_height_mm: float = 4.0
    """Metric openings: object points lower than this above the table plane are ignored (mm)."""
    footprint_erode_px: int = 2
    """Metric openings: the mask is eroded by this radius before back-projection (mixed silhouette depths) (px)."""
    visible_body: bool = True
    """Long and plain columnar objects: a centre not on the full-width visible body moves to its longest visible run (partly hidden objects)."""
    visible_full_ratio: float = 0.85
    """With visible_body: a slice along the body is full when it holds this share of the body's width."""
    curvature_axis: bool = True
    """Plain columnar objects with rule angles: the closing axis turns to the depth's strongest curvature when the rule's is far from it (a lying bottle's short visible piece)."""
    curvature_max_ratio: float = 0.3
    """With curvature_axis: the weaker curvature is at most this share of the stronger (a cylinder, not a cap or box)."""
    curvature_min_turn_deg: float = 45.0
    """With curvature_axis: only a rule's axis at least this far from the curvature's is turned (deg)."""

    def validate(self) -> None:
        """Raise ConfigError when a parameter is out of range."""
        problems = []
        if not self.jaw_m > 0:
            problems.append(f"jaw_m must be > 0 m, got {self.jaw_m}")
        if not self.max_opening_m > 0:
            problems.append(f"max_opening_m must be > 0 m, got {self.max_opening_m}")
        if not 0 < self.rotation_step_deg <= 90:
            problems.append(f"rotation_step_deg must be in (0, 90], got {self.rotation_step_deg}")
        if self.crop_margin_px < 1:
            problems.append(f"crop_margin_px must be >= 1, got {self.crop_margin_px}")
        if not 0 < self.lsd_scale <= 1:
            problems.append(f"lsd_scale must be in (0, 1], got {self.lsd_scale}")
        if not 0 <= self.lsd_min_length_ratio <= 1:
            problems.append(f"lsd_min_length_ratio must be in [0, 1], got {self.lsd_min_length_ratio}")
        if not 0 < self.mug_body_kernel_ratio < 1:
            problems.append(f"mug_body_kernel_ratio must be in (0, 1), got {self.mug_body_kernel_ratio}")
        if not 0 < self.blade_part_width_ratio <= 1:
            problems.append(f"blade_part_width_ratio must be in (0, 1], got {self.blade_part_width_ratio}")
        if self.opening not in ("metric", "pinhole"):
            problems.append(f"opening must be metric or pinhole, got {self.opening!r}")
        if self.columnar_center not in ("rule", "top"):
            problems.append(f"columnar_center must be rule or top, got {self.columnar_center!r}")
        if not self.top_min_aspect >= 0:
            problems.append(f"top_min_aspect must be >= 0, got {self.top_min_aspect}")
        if not self.below_top_mm >= 0:
            problems.append(f"below_top_mm must be >= 0 mm, got {self.below_top_mm}")
        if not self.min_height_mm >= 0:
            problems.append(f"min_height_mm must be >= 0 mm, got {self.min_height_mm}")
        if not 0 < self.visible_full_ratio <= 1:
            problems.append(f"visible_full_ratio must be in (0, 1], got {self.visible_full_ratio}")
        if not 0 < self.curvature_max_ratio < 1:
            problems.append(f"curvature_max_ratio must be in (0, 1), got {self.curvature_max_ratio}")
        if not 0 <= self.curvature_min_turn_deg <= 90:
            problems.append(
                f"curvature_min_turn_deg must be in [0, 90] deg, got {self.curvature_min_turn_deg}"
            )
        if self.footprint_erode_px < 0:
            problems.append(f"footprint_erode_px must be >= 0, got {self.footprint_erode_px}")
        if problems:
            msg = "invalid [grasp] parameters: " + "; ".join(problems)
            raise ConfigError(msg)

    def angle_for(self, category: str) -> AngleMethod:
        """The angle method of one category."""
        chosen: CategoryAngle = getattr(self, f"{category}_angle", "global")
        return self.angle_method if chosen == "global" else chosen


def metres_per_pixel(intrinsics: CameraIntrinsics, *, depth_m: float, angle_rad: float) -> float:
    """Metres spanned by one pixel along ``angle_rad`` at ``depth_m`` (pinhole: z / f)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return depth_m * math.hypot(c / intrinsics.fx, s / intrinsics.fy)


def _standing(footprint: Footprint, *, min_aspect: float) -> bool:
    """True when the object is at least ``min_aspect`` times taller than its footprint is long."""
    top = float(np.quantile(footprint.top_m, 0.99))
    _, _, box = narrowest_direction(footprint)
    reach = float(
        np.max(np.hypot(*(footprint.hull_m - box).T))
    )  # half the footprint's longest extent, at least
    return top >= min_aspect * 2.0 * reach


@register("grasp", "rules", RulesGraspConfig)
class RulesGraspStage:
    """Seed 000's per-category grasp rules with seed 002's rotation-search angle; infeasible grasps kept."""

    def __init__(self, config: RulesGraspConfig, context: StageContext) -> None:
        self.config = config
        self.context = context
        self._lsd: Any = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, config.lsd_scale)

    def rule_grasp(
        self, view: ObjectView, det: Detection, *, depth_m: npt.NDArray[np.float32] | None = None
    ) -> RuleGrasp:
        """The grasp of one object's view by its category's rule (image pixels).

        ``depth_m`` is the whole depth map on the colour grid (m; NaN or 0 missing), for
        the curvature axis of plain columnar objects (``curvature_axis``); None skips it.
        """
        found = self._category_rule(view, det)
        if (
            self.config.curvature_axis
            and depth_m is not None
            and det.category == "columnar"
            and det.subcategory != "with_handle"
            # Seed 002's rotation search is kept as it is (the baseline).
            and self.config.angle_for("columnar") == "rules"
        ):
            x0, y0 = view.origin_px
            height, width = view.mask_u8.shape
            turned = curvature_axis(
                view,
                found,
                depth_m[y0 : y0 + height, x0 : x0 + width],
                max_ratio=self.config.curvature_max_ratio,
                min_turn_deg=self.config.curvature_min_turn_deg,
            )
            if turned is not None:
                found = turned
        return self._on_visible_body(view, det, found)

    def _on_visible_body(self, view: ObjectView, det: Detection, found: RuleGrasp) -> RuleGrasp:
        """``found`` moved onto the object's visible full-width body when its jaws would miss it."""
        cfg = self.config
        body = det.category == "long" or (
            det.category == "columnar" and not found.rule.startswith("columnar.handle")
        )
        if not (cfg.visible_body and body):
            return found
        crop = (found.center_px[0] - view.origin_px[0], found.center_px[1] - view.origin_px[1])
        moved = visible_body_center(
            view,
            center_px=crop,
            angle_rad=found.angle_rad,
            full_ratio=cfg.visible_full_ratio,
            body_px=found.body_px,
        )
        if moved is None:
            return found
        centred, width_px = opening_along(
            view.points_px, center_px=moved, angle_rad=found.angle_rad, jaw_px=view.jaw_px
        )
        return RuleGrasp(
            center_px=view.to_image(centred),
            angle_rad=found.angle_rad,
            width_px=width_px,
            rule=found.rule if found.rule.endswith("+visible") else found.rule + "+visible",
            quality=found.quality,
            body_px=found.body_px,
        )

    def _category_rule(self, view: ObjectView, det: Detection) -> RuleGrasp:
        cfg = self.config
        found: RuleGrasp | None
        category, sub = det.category, det.subcategory
        if category == "long":
            # A thin tool's cross pieces (a hex key's short arm) stick out of its shaft's sides.
            found = long_lsd(
                view, lsd=self._lsd, min_length_ratio=cfg.lsd_min_length_ratio, body_bounded=0.75
            )
        elif category == "circle":
            found = circle_inner_contour(view)
        elif category == "columnar" and sub == "with_handle":
            found = mug_handle(view, body_kernel_ratio=cfg.mug_body_kernel_ratio)
            if found is None:
                found = long_lsd(
                    view, lsd=self._lsd, rule="columnar.lsd", min_length_ratio=cfg.lsd_min_length_ratio
                )
        elif category == "columnar":
            found = long_lsd(
                view, lsd=self._lsd, rule="columnar.lsd", min_length_ratio=cfg.lsd_min_length_ratio
            )
        else:
            found = blade_quadrant(
                view,
                round_grasp=sub == "round_grasp",
                grasp_part=cfg.blade_grasp_part,
                part_width_ratio=cfg.blade_part_width_ratio,
            )
        if found is None:
            return rotation_search_rule(
                view, step_deg=cfg.rotation_step_deg, rule=f"{category}.rotation_search"
            )
        if cfg.angle_for(category) == "rotation_search":
            center_crop = (found.center_px[0] - view.origin_px[0], found.center_px[1] - view.origin_px[1])
            return rotation_search_rule(
                view,
                center_px=center_crop,
                step_deg=cfg.rotation_step_deg,
                rule=f"{found.rule}+rotation_search",
            )
        return found

    def _metric(
        self,
        found: RuleGrasp,
        *,
        footprint: Footprint,
        view: ObjectView,
        det: Detection,
        depth_m: float,
        intrinsics: CameraIntrinsics,
    ) -> tuple[RuleGrasp, float] | None:
        """The grasp with its metric opening (m); the axis may change (see the module doc)."""
        cfg = self.config
        center_m = None
        if (
            cfg.columnar_center == "top"
            and det.category == "columnar"
            and not found.rule.startswith("columnar.handle")
        ):
            top = None
            if _standing(footprint, min_aspect=cfg.top_min_aspect):
                top = top_center_px(footprint, intrinsics, below_top_m=cfg.below_top_mm / 1000.0)
            if top is not None:
                found = RuleGrasp(
                    center_px=top[0],
                    angle_rad=found.angle_rad,
                    width_px=found.width_px,
                    rule=found.rule + "+top",
                    quality=found.quality,
                )
                center_m = top[1]
        if center_m is None:
            center_m = plane_point(footprint, intrinsics, center_px=found.center_px, depth_m=depth_m)
        direction = plane_direction(
            footprint, intrinsics, center_px=found.center_px, depth_m=depth_m, angle_rad=found.angle_rad
        )
        pad_m = silhouette_pad_m(footprint, intrinsics, depth_m=depth_m)
        width = band_extent_m(footprint, center_m=center_m, direction=direction, jaw_m=cfg.jaw_m)
        if width is not None:
            width += pad_m
        at_handle_rule = found.rule.startswith("columnar.handle")
        free = not at_handle_rule and (
            (det.category == "columnar" and det.subcategory != "with_handle")
            or found.rule.endswith("rotation_search")
        )
        if free and cfg.free_axis_narrowest and (width is None or width > cfg.max_opening_m):
            narrow, narrow_m, _ = narrowest_direction(footprint, step_deg=cfg.rotation_step_deg)
            narrow_m += pad_m
            if width is None or narrow_m < width:
                angle = image_angle_rad(
                    footprint, intrinsics, center_px=found.center_px, depth_m=depth_m, direction=narrow
                )
                center_crop = (found.center_px[0] - view.origin_px[0], found.center_px[1] - view.origin_px[1])
                _, width_px = opening_along(
                    view.points_px, center_px=center_crop, angle_rad=angle, jaw_px=view.jaw_px
                )
                found = RuleGrasp(
                    center_px=found.center_px,
                    angle_rad=angle,
                    width_px=width_px,
                    rule=found.rule + "+narrowest",
                    quality=found.quality,
                )
                width = narrow_m
                # The new axis crosses the body elsewhere: its centre must be on the visible body too.
                moved = self._on_visible_body(view, det, found)
                if moved is not found:
                    found = moved
                    at_m = plane_point(footprint, intrinsics, center_px=found.center_px, depth_m=depth_m)
                    across = plane_direction(
                        footprint,
                        intrinsics,
                        center_px=found.center_px,
                        depth_m=depth_m,
                        angle_rad=found.angle_rad,
                    )
                    moved_m = band_extent_m(footprint, center_m=at_m, direction=across, jaw_m=cfg.jaw_m)
                    if moved_m is not None:
                        width = moved_m + pad_m
        if (
            det.category == "columnar"
            and cfg.handle_fallback
            and not at_handle_rule
            and (width is None or width > cfg.max_opening_m)
        ):
            handle = mug_handle(view, body_kernel_ratio=cfg.mug_body_kernel_ratio)
            if handle is not None:
                at_handle = self._metric(
                    handle, footprint=footprint, view=view, det=det, depth_m=depth_m, intrinsics=intrinsics
                )
                if at_handle is not None and at_handle[1] <= cfg.max_opening_m:
                    return at_handle
        if width is None:
            return None
        return found, width

    def _footprint(
        self,
        det: Detection,
        *,
        depth_map: npt.NDArray[np.float32] | None,
        plane: TablePlane | None,
        intrinsics: CameraIntrinsics,
    ) -> Footprint | None:
        if plane is None or depth_map is None:
            return None
        return object_footprint(
            depth_m=depth_map,
            mask=det.mask,
            bbox_px=det.bbox_px,
            intrinsics=intrinsics,
            plane=plane,
            min_height_m=self.config.min_height_mm / 1000.0,
            erode_px=self.config.footprint_erode_px,
        )

    def __call__(
        self, observation: Observation, detections: DetectionArray, depths: ObjectDepthArray
    ) -> GraspArray:
        cfg = self.config
        intrinsics = observation.calibration.color
        depth_of = {obj.instance_id: obj.depth_m for obj in depths.objects}
        metric = cfg.opening == "metric" and observation.depth is not None and bool(detections.detections)
        depth_map = color_depth_m(observation) if metric else None
        # The curvature axis needs the depth map even with pinhole openings.
        rule_depth = depth_map
        if (
            rule_depth is None
            and cfg.curvature_axis
            and observation.depth is not None
            and detections.detections
        ):
            rule_depth = color_depth_m(observation)
        # The classical segmenter's plane (fine grid; shared with classify, so usually a cache hit).
        plane = default_table_plane(observation, seed=self.context.seed) if metric else None
        rgb = observation.color.rgb() if cfg.handle_colour else None
        grasps = []
        for det in detections.detections:
            depth_m = depth_of.get(det.instance_id, math.nan)
            has_depth = math.isfinite(depth_m) and depth_m > 0
            # Jaw width in pixels at the object's depth (mean focal length when unknown).
            f_mean = (intrinsics.fx + intrinsics.fy) / 2.0
            jaw_px = cfg.jaw_m * f_mean / depth_m if has_depth else 0.0
            view = object_view(
                det.mask, bbox_px=det.bbox_px, jaw_px=jaw_px, margin_px=cfg.crop_margin_px, rgb=rgb
            )
            if view is None:
                continue
            found = self.rule_grasp(view, det, depth_m=rule_depth)
            if has_depth:
                measured = None
                footprint = self._footprint(det, depth_map=depth_map, plane=plane, intrinsics=intrinsics)
                if footprint is not None:
                    measured = self._metric(
                        found, footprint=footprint, view=view, det=det, depth_m=depth_m, intrinsics=intrinsics
                    )
                if measured is not None:
                    found, width_m = measured
                else:
                    width_m = found.width_px * metres_per_pixel(
                        intrinsics, depth_m=depth_m, angle_rad=found.angle_rad
                    )
                feasible = width_m <= cfg.max_opening_m
            else:
                width_m, feasible = math.nan, False
            grasps.append(
                Grasp(
                    instance_id=det.instance_id,
                    center_px=found.center_px,
                    angle_rad=found.angle_rad,
                    width_m=float(width_m),
                    depth_m=float(depth_m),
                    category=det.category,
                    subcategory=det.subcategory,
                    quality=found.quality if has_depth else 0.0,
                    feasible=bool(feasible),
                    jaw_m=cfg.jaw_m,
                    width_px=float(found.width_px),
                    rule=found.rule,
                    stamp_ns=detections.stamp_ns,
                )
            )
        return GraspArray(
            stamp_ns=detections.stamp_ns,
            grasps=tuple(grasps),
            target_id=depths.target_id,
            frame_id=detections.frame_id,
        )
