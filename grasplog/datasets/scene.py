"""The rendered scene and its ground truth: what :func:`render_scene` returns.

A :class:`Scene` holds the observation the pipeline sees, the background plate, the
noise-free depth, and per object an :class:`ObjectTruth` (mask, class, pose, true
distance, grasp rectangles). Its ``ground_truth_*`` helpers give the same truth as the
shared types of ``/ground_truth/...`` topics, stamped with the scene's stamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from grasplog.datasets.spec import ObjectSpec, SceneSpec
from grasplog.errors import DatasetError
from grasplog.types import (
    BoolMask,
    Category,
    ColorImage,
    Detection,
    DetectionArray,
    FloatArray,
    Grasp,
    GraspArray,
    InstanceImage,
    Matrix4,
    ObjectDepth,
    ObjectDepthArray,
    Observation,
    Pose,
    Subcategory,
)

__all__ = [
    "GRIPPER_MAX_OPENING_M",
    "MIN_VISIBLE_FRACTION",
    "GraspRect",
    "MarkerTruth",
    "ObjectTruth",
    "Scene",
]

#: Widest opening of the gripper (seed 000: 80 mm); wider grasps are kept, marked infeasible.
GRIPPER_MAX_OPENING_M = 0.08
#: A truth rectangle is a positive when at least this share of the object under it is visible.
MIN_VISIBLE_FRACTION = 0.75


@dataclass(frozen=True, slots=True)
class GraspRect:
    """A ground-truth grasp as an image rectangle (DESIGN.md §3).

    Attributes:
        center_px: (u, v) of the point between the fingertips (px).
        angle_rad: Closing axis from +u towards +v, in [-π/2, π/2).
        width_px: Opening along the closing axis in the image (px), both ends at the
            fingertips' height.
        jaw_px: Jaw width across the closing axis in the image (px).
        width_m: Opening needed (m).
        jaw_m: Jaw width (m).
        label: What is grasped (``shaft``, ``handle``, ``ring_outside`` …).
        point_world_m: Point between the fingertips (world frame, m).
        depth_m: Depth of that point along the optical axis (m).
        axis_world: Closing axis as a horizontal unit vector in the world frame.
        visible_fraction: Share of the object's own (amodal) pixels under the rectangle
            that are visible, not hidden by another object (1 = nothing in the way).
    """

    center_px: tuple[float, float]
    angle_rad: float
    width_px: float
    jaw_px: float
    width_m: float
    jaw_m: float = 0.02
    label: str = ""
    point_world_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    depth_m: float = math.nan
    axis_world: tuple[float, float, float] = (1.0, 0.0, 0.0)
    visible_fraction: float = 1.0


@dataclass(frozen=True, slots=True, eq=False)
class ObjectTruth:
    """Ground truth of one graspable object.

    Attributes:
        instance_id: 1…n in the order of the spec's graspable objects.
        mask: Visible pixels in the colour image (H×W bool).
        amodal_mask: Pixels the object would cover with nothing in front of it.
        T_world_from_object: Pose of the object frame (origin on its base, +x its long axis).
        height_m: The object's own height (m); ``base_z_m`` is where it rests.
        true_depth_m: Mean noise-free depth along the optical axis over ``mask`` (NaN if hidden).
        grasps: Grasp rectangles, the preferred one first (one per graspable part).
        occluded_fraction: Share of the in-image amodal mask hidden by other objects.
        sliding_grasps: The grasps of ``grasps`` that may slide along a part of
            constant section (a lying bottle's body, a shaft, a handle:
            ``GraspSpec.slide_m``), repeated every half jaw width along it, each with its
            ``visible_fraction``; :meth:`positives` adds those the jaws can close on to
            ``grasps`` (Cornell's positive set).
    """

    instance_id: int
    kind: str
    category: Category
    subcategory: Subcategory
    mask: BoolMask
    T_world_from_object: Matrix4
    height_m: float
    true_depth_m: float
    grasps: tuple[GraspRect, ...]
    occluded_fraction: float
    amodal_mask: BoolMask
    base_z_m: float = 0.0
    spec: ObjectSpec | None = None
    sliding_grasps: tuple[GraspRect, ...] = ()

    def positives(
        self, *, min_visible: float = MIN_VISIBLE_FRACTION, visible_only: bool = False
    ) -> tuple[GraspRect, ...]:
        """The object's positive rectangles, the truth set of the Cornell metric.

        The Cornell grasp dataset marks several positive rectangles along an object's
        graspable parts and counts a prediction right when it matches any one of them
        (Jiang, Moseson & Saxena 2011; Lenz et al. 2015). Here: every grasp of ``grasps``
        and the sliding copies along their bodies whose jaws close on the visible object
        (``visible_fraction >= min_visible``; a copy over a part another object hides is
        no grasp: the jaws would meet the occluder first). With ``visible_only`` the
        grasps of ``grasps`` must be visible too.
        """
        own = tuple(g for g in self.grasps if not visible_only or g.visible_fraction >= min_visible)
        return own + tuple(g for g in self.sliding_grasps if g.visible_fraction >= min_visible)


@dataclass(frozen=True, slots=True, eq=False)
class MarkerTruth:
    """A calibration square on the table: its 6 cm black square's corners and mask."""

    kind: str
    T_world_from_object: Matrix4
    corners_world_m: FloatArray
    corners_px: FloatArray
    mask: BoolMask


@dataclass(frozen=True, slots=True, eq=False)
class Scene:
    """A rendered scene: what the camera sees and what is true.

    Attributes:
        spec: The spec it was rendered from.
        observation: Colour, depth and calibration (with ``background`` = the plate).
        background_plate: The same view with no objects (markers stay: they are on the table).
        clean_depth_m: Noise-free depth in the colour image's pixels (float32, m).
        depth_stream_clean_m: Noise-free depth in the depth image's pixels (float32, m).
        truth: Graspable objects, by instance id.
        markers: Calibration squares.
        instance_ids: Visible instance id per colour pixel (0 = table or marker).
    """

    spec: SceneSpec
    observation: Observation
    background_plate: ColorImage
    clean_depth_m: npt.NDArray[np.float32]
    depth_stream_clean_m: npt.NDArray[np.float32]
    truth: tuple[ObjectTruth, ...]
    markers: tuple[MarkerTruth, ...]
    instance_ids: npt.NDArray[np.uint16]

    @property
    def stamp_ns(self) -> int:
        """The colour frame's stamp (ns)."""
        return self.observation.stamp_ns

    def instance_image(self) -> InstanceImage:
        """The ground-truth instance-id image (mono16)."""
        return InstanceImage(stamp_ns=self.stamp_ns, ids=self.instance_ids)

    def ground_truth_detections(self) -> DetectionArray:
        """Every visible object as a :class:`Detection` with score 1."""
        dets = []
        for t in self.truth:
            ys, xs = np.nonzero(t.mask)
            if len(xs) == 0:
                continue
            bbox = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
            dets.append(
                Detection(t.instance_id, bbox, t.category, t.subcategory, 1.0, t.mask, class_name=t.kind)
            )
        h, w = self.instance_ids.shape
        return DetectionArray(stamp_ns=self.stamp_ns, width=w, height=h, detections=tuple(dets))

    def ground_truth_depths(self) -> ObjectDepthArray:
        """True distance per visible object; the target is the nearest (seed 002 eq. 4)."""
        depth = self.observation.depth
        calib = self.observation.calibration
        measured = depth.depth_m() if depth is not None else None
        objs = []
        for t in self.truth:
            if not t.mask.any():
                continue
            valid_fraction = _valid_fraction(t.mask, measured, calib.color_to_depth)
            objs.append(
                ObjectDepth(
                    instance_id=t.instance_id,
                    methods=(("truth", t.true_depth_m),),
                    chosen_method="truth",
                    depth_m=t.true_depth_m,
                    valid_fraction=valid_fraction,
                    true_depth_m=t.true_depth_m,
                )
            )
        target = min(objs, key=lambda o: o.depth_m).instance_id if objs else 0
        return ObjectDepthArray(stamp_ns=self.stamp_ns, objects=tuple(objs), target_id=target)

    def ground_truth_grasps(self, *, all_grasps: bool = False) -> GraspArray:
        """Each visible object's preferred grasp (or every grasp, preferred first, with
        ``all_grasps``) with camera and base poses; the target is the nearest object."""
        calib = self.observation.calibration
        T_camera_from_world = _inverse(self.observation.calibration.T_world_from_camera)
        T_base_from_world = calib.T_base_from_world
        grasps = []
        for t in self.truth:
            if not t.mask.any():
                continue
            for g in t.grasps if all_grasps else t.grasps[:1]:
                R_world_from_gripper = _gripper_rotation_world(g)
                p_world = np.array(g.point_world_m)
                T_wg = np.eye(4)
                T_wg[:3, :3], T_wg[:3, 3] = R_world_from_gripper, p_world
                T_cg = T_camera_from_world @ T_wg
                pose_base = None
                if T_base_from_world is not None:
                    T_bg = T_base_from_world @ T_wg
                    pose_base = Pose(_vec3(T_bg[:3, 3]), _quat_xyzw(T_bg[:3, :3]), "base_link")
                grasps.append(
                    Grasp(
                        instance_id=t.instance_id,
                        center_px=g.center_px,
                        angle_rad=g.angle_rad,
                        width_m=g.width_m,
                        depth_m=g.depth_m,
                        category=t.category,
                        subcategory=t.subcategory,
                        quality=1.0,
                        feasible=g.width_m <= GRIPPER_MAX_OPENING_M,
                        jaw_m=g.jaw_m,
                        width_px=g.width_px,
                        rule=f"truth:{t.kind}:{g.label}",
                        pose_camera=Pose(
                            _vec3(T_cg[:3, 3]),
                            _quat_xyzw(T_cg[:3, :3]),
                            "camera_color_optical_frame",
                        ),
                        pose_base=pose_base,
                        stamp_ns=self.stamp_ns,
                    )
                )
        target = self.ground_truth_depths().target_id
        return GraspArray(stamp_ns=self.stamp_ns, grasps=tuple(grasps), target_id=target)


# --------------------------------------------------------------------------- helpers


def _inverse(T: Matrix4 | None) -> Matrix4:
    if T is None:
        message = "expected a calibration with T_world_from_camera, got None; render scenes with render_scene"
        raise DatasetError(message)
    return np.asarray(np.linalg.inv(T), dtype=np.float64)


def _valid_fraction(mask: BoolMask, measured_m: npt.NDArray[np.float32] | None, A: FloatArray) -> float:
    if measured_m is None:
        return 0.0
    vs, us = np.nonzero(mask)
    du = np.round(A[0, 0] * us + A[0, 1] * vs + A[0, 2]).astype(np.int64)
    dv = np.round(A[1, 0] * us + A[1, 1] * vs + A[1, 2]).astype(np.int64)
    h, w = measured_m.shape
    inside = (du >= 0) & (du < w) & (dv >= 0) & (dv < h)
    ok = np.zeros(len(us), dtype=bool)
    ok[inside] = measured_m[dv[inside], du[inside]] > 0
    return float(ok.mean()) if len(ok) else 0.0


def _vec3(v: FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _quat_xyzw(R: FloatArray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (w ≥ 0)."""
    m = R
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    arr = np.array(q, dtype=np.float64)
    arr /= np.linalg.norm(arr)
    if arr[3] < 0:
        arr = -arr
    return (float(arr[0]), float(arr[1]), float(arr[2]), float(arr[3]))


def _gripper_rotation_world(g: GraspRect) -> FloatArray:
    """``gripper`` frame in the world: +z down (the approach), +x the closing axis."""
    z = np.array([0.0, 0.0, -1.0])
    x = np.array(g.axis_world)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)
