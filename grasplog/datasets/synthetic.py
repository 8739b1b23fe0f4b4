"""Deterministic synthetic scenes of the grasping cell, with their ground truth.

``render_scene(spec)`` draws a table and 3-D objects (DESIGN.md §4's classes, seed 002's
stacked bottles and tools, a calibration square) through a camera preset shaped like an
L515 or a D435, and returns a :class:`Scene`: the colour and depth the pipeline sees
(with lighting, shadows, sensor noise, depth holes at edges and on shiny surfaces and
the band where the colour and depth fields of view differ), the background plate, the
noise-free depth, and per object its instance mask, class, pose, true distance and
grasp rectangles derived from its geometry. ``make_scene(seed=…, preset=…)`` builds the
spec from a named preset (see ``grasplog.datasets.presets`` for ``bench-v1``).

Everything is a pure function of the spec (and its seed): the same spec gives identical
arrays. Conventions: world frame = table, z up (``spec``); camera optical frames per
REP 103; pixel centres at integer coordinates; depth along the optical axis (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets import presets as _presets
from grasplog.datasets.camera import CAMERA_PRESETS, CameraPreset
from grasplog.datasets.compose import ColorInputs, compose_color
from grasplog.datasets.render import build_faces, project_points, rasterize
from grasplog.datasets.sensor import finish_color, simulate_depth
from grasplog.datasets.shapes import KIND_CLASSES, MARKER_KINDS, GraspSpec, ObjectModel, build_object
from grasplog.datasets.spec import ObjectSpec, SceneSpec, default_T_tool0_from_camera
from grasplog.errors import DatasetError
from grasplog.types import (
    BoolMask,
    CameraCalibration,
    CameraMount,
    Category,
    ColorImage,
    DepthImage,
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
    normalize_angle_rad,
)

__all__ = [
    "CAMERA_PRESETS",
    "KIND_CLASSES",
    "SCENE_PRESETS",
    "CameraPreset",
    "GraspRect",
    "MarkerTruth",
    "ObjectSpec",
    "ObjectTruth",
    "Scene",
    "SceneSpec",
    "make_scene",
    "render_scene",
]

SCENE_PRESETS = _presets.SCENE_PRESETS
GRIPPER_MAX_OPENING_M = 0.08
_STREAM_TEXTURE, _STREAM_LIGHT, _STREAM_COLOR, _STREAM_DEPTH, _STREAM_PLATE, _STREAM_SURFACE = range(6)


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
        grasps: Grasp rectangles, the preferred one first.
        occluded_fraction: Share of the in-image amodal mask hidden by other objects.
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


def _yaw_matrix(yaw_rad: float, translation: tuple[float, float, float]) -> Matrix4:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = translation
    return T


_TABLE_DEPTH_LOSS = 0.005


def _seed(spec: SceneSpec, stream: int) -> np.random.SeedSequence:
    """The seed of one random stream of a scene (streams are independent of each other)."""
    return np.random.SeedSequence([spec.seed, stream])


def _loss_map(face: npt.NDArray[np.int32], loss_by_face: npt.NDArray[np.float32]) -> npt.NDArray[np.uint8]:
    """Depth-loss susceptibility (0 … 255 for 0 … 1) of the surface at every pixel (the table's where no face)."""
    lut = np.concatenate([np.array([_TABLE_DEPTH_LOSS], dtype=np.float32), loss_by_face])
    lut_u8 = np.clip(np.round(lut * 255.0), 0, 255).astype(np.uint8)
    return lut_u8[face + 1]


def _part_vertices(model: ObjectModel, T_world_from_object: Matrix4) -> list[FloatArray]:
    out = []
    for part in model.parts:
        T = T_world_from_object @ part.T_object_from_part
        loop = part.outline
        pts = np.concatenate(
            [
                np.concatenate([loop, np.full((len(loop), 1), part.z0)], axis=1),
                np.concatenate([loop, np.full((len(loop), 1), part.z1)], axis=1),
            ]
        )
        out.append(pts @ T[:3, :3].T + T[:3, 3])
    return out


@dataclass(frozen=True, slots=True, eq=False)
class _Placed:
    spec: ObjectSpec
    model: ObjectModel
    T_world_from_object: Matrix4
    label: int
    instance_id: int  # 0 for markers
    base_z_m: float


def _hull_mm(vertices: list[FloatArray]) -> npt.NDArray[np.float32]:
    xy = np.concatenate([v[:, :2] for v in vertices]) * 1000.0
    return np.asarray(cv2.convexHull(xy.astype(np.float32)), dtype=np.float32)


def _place(objects: tuple[ObjectSpec, ...]) -> list[_Placed]:
    """Poses of every object; objects with ``z_m`` None rest on the highest one below them."""
    placed: list[_Placed] = []
    hulls: list[tuple[npt.NDArray[np.float32], float]] = []
    n_graspable = 0
    n_markers = 0
    n_total_graspable = sum(1 for o in objects if o.kind not in MARKER_KINDS)
    for spec in objects:
        model = build_object(spec.kind, color_rgb=spec.color_rgb, lying=spec.lying, scale=spec.scale)
        flat = _yaw_matrix(spec.yaw_rad, (spec.x_m, spec.y_m, 0.0))
        hull = _hull_mm(_part_vertices(model, flat))
        if spec.z_m is not None:
            base = float(spec.z_m)
        else:
            base = 0.0
            for other, top in hulls:
                area, _ = cv2.intersectConvexConvex(hull, other)
                if area > 1.0:  # mm²
                    base = max(base, top)
        T = _yaw_matrix(spec.yaw_rad, (spec.x_m, spec.y_m, base))
        if spec.kind in MARKER_KINDS:
            n_markers += 1
            label, instance_id = n_total_graspable + n_markers, 0
        else:
            n_graspable += 1
            label, instance_id = n_graspable, n_graspable
        placed.append(_Placed(spec, model, T, label, instance_id, base))
        hulls.append((hull, base + model.height_m))
    return placed


def _canvas(preset: CameraPreset, A: FloatArray) -> tuple[int, int, int, int]:
    """Offset (ox, oy) and size of a canvas covering the colour image and the depth view."""
    A3 = np.vstack([A, [0.0, 0.0, 1.0]])
    inv = np.linalg.inv(A3)
    dw, dh = preset.depth.width, preset.depth.height
    corners = np.array([[-0.5, -0.5, 1], [dw - 0.5, -0.5, 1], [-0.5, dh - 0.5, 1], [dw - 0.5, dh - 0.5, 1]])
    uv = corners @ inv.T
    w, h = preset.color.width, preset.color.height
    margin_u, margin_v = w // 2, h // 2
    lo_u = max(-margin_u, min(0, math.floor(uv[:, 0].min()) - 2))
    lo_v = max(-margin_v, min(0, math.floor(uv[:, 1].min()) - 2))
    hi_u = min(w + margin_u, max(w, math.ceil(uv[:, 0].max()) + 3))
    hi_v = min(h + margin_v, max(h, math.ceil(uv[:, 1].max()) + 3))
    return -lo_u, -lo_v, hi_u - lo_u, hi_v - lo_v


def _grasp_rect(
    g: GraspSpec, T_world_from_object: Matrix4, T_camera_from_world: Matrix4, K: FloatArray
) -> GraspRect:
    R_wo, t_wo = T_world_from_object[:3, :3], T_world_from_object[:3, 3]
    R_cw, t_cw = T_camera_from_world[:3, :3], T_camera_from_world[:3, 3]
    point = R_wo @ np.array(g.point_m) + t_wo
    surface = point  # the rectangle is drawn where the fingertips close
    axis = R_wo @ np.array([g.axis_xy[0], g.axis_xy[1], 0.0])
    perp = R_wo @ np.array([-g.axis_xy[1], g.axis_xy[0], 0.0])
    jaw_m = 0.02
    world = np.stack(
        [
            surface,
            surface - axis * g.width_m / 2,
            surface + axis * g.width_m / 2,
            surface - perp * jaw_m / 2,
            surface + perp * jaw_m / 2,
        ]
    )
    uv = project_points(world @ R_cw.T + t_cw, K)
    d_axis = uv[2] - uv[1]
    return GraspRect(
        center_px=(float(uv[0, 0]), float(uv[0, 1])),
        angle_rad=normalize_angle_rad(math.atan2(d_axis[1], d_axis[0])),
        width_px=float(np.hypot(*d_axis)),
        jaw_px=float(np.hypot(*(uv[4] - uv[3]))),
        width_m=g.width_m,
        jaw_m=jaw_m,
        label=g.label,
        point_world_m=(float(point[0]), float(point[1]), float(point[2])),
        depth_m=float((R_cw @ point + t_cw)[2]),
        axis_world=(float(axis[0]), float(axis[1]), float(axis[2])),
    )


def _calibration(spec: SceneSpec, preset: CameraPreset, T_world_from_camera: Matrix4) -> CameraCalibration:
    return CameraCalibration(
        color=preset.color.intrinsics(frame_id="camera_color_optical_frame"),
        depth=preset.depth.intrinsics(frame_id="camera_depth_optical_frame"),
        color_to_depth=preset.color_to_depth(),
        depth_scale_m=preset.depth_scale_m,
        native_depth_unit_m=preset.native_depth_unit_m,
        mount=spec.mount,
        T_world_from_camera=T_world_from_camera,
        T_base_from_world=spec.resolved_T_base_from_world(),
        T_tool0_from_camera=default_T_tool0_from_camera() if spec.mount == "hand" else None,
    )


def resolve_preset(spec: SceneSpec) -> CameraPreset:
    """The spec's camera preset at the spec's resolution."""
    base = CAMERA_PRESETS.get(spec.camera)
    if base is None:
        message = (
            f"expected a camera preset in {sorted(CAMERA_PRESETS)}, got {spec.camera!r}; use one of those"
        )
        raise DatasetError(message)
    return base.scaled(spec.width, spec.height, depth_width=spec.depth_width, depth_height=spec.depth_height)


def render_scene(spec: SceneSpec, *, stamp_ns: int = 0) -> Scene:
    """Render ``spec`` into colour, depth and ground truth; deterministic for the spec and seed."""
    preset = resolve_preset(spec)
    W, H = preset.color.width, preset.color.height
    T_world_from_camera = spec.resolved_T_world_from_camera()
    T_camera_from_world = _inverse(T_world_from_camera)
    K = preset.color.K()
    A = preset.color_to_depth()
    ox, oy, cw, ch = _canvas(preset, A)
    K_canvas = K.copy()
    K_canvas[0, 2] += ox
    K_canvas[1, 2] += oy

    placed = _place(spec.objects)
    items = []
    albedo: list[tuple[float, float, float]] = []
    shiny: list[float] = []
    part_vertices: list[FloatArray] = []
    loss_by_part: list[float] = []
    surface_rng = np.random.default_rng(_seed(spec, _STREAM_SURFACE))
    for obj in placed:
        factor = float(surface_rng.uniform(0.6, 1.4))
        for part in obj.model.parts:
            items.append((part, obj.T_world_from_object @ part.T_object_from_part, obj.label, len(albedo)))
            albedo.append(part.color)
            shiny.append(part.shiny)
            loss_by_part.append(min(1.0, part.depth_loss * factor))
        part_vertices.extend(_part_vertices(obj.model, obj.T_world_from_object))
    faces = build_faces(items)
    raster = rasterize(faces, K=K_canvas, T_camera_from_world=T_camera_from_world, width=cw, height=ch)
    raster.depth_m[np.isinf(raster.depth_m)] = 0.0
    crop = (slice(oy, oy + H), slice(ox, ox + W))
    depth_c = raster.depth_m[crop]
    labels_c = raster.labels[crop]
    face_c = raster.face[crop]

    # Colour.
    n_graspable = sum(1 for p in placed if p.instance_id > 0)
    img, plate_img = compose_color(
        ColorInputs(
            faces=faces,
            face=face_c,
            depth_m=depth_c,
            labels=labels_c,
            n_graspable=n_graspable,
            albedo=np.array(albedo, dtype=np.float64).reshape(-1, 3),
            shiny=np.array(shiny, dtype=np.float64),
            part_vertices=part_vertices,
        ),
        background=spec.background,
        lighting=spec.lighting,
        K=K,
        T_world_from_camera=T_world_from_camera,
        seeds=(_seed(spec, _STREAM_LIGHT), _seed(spec, _STREAM_TEXTURE)),
    )
    color_rgb = finish_color(img, noise=spec.noise, rng=np.random.default_rng(_seed(spec, _STREAM_COLOR)))
    plate_rgb = finish_color(
        plate_img, noise=spec.noise, rng=np.random.default_rng(_seed(spec, _STREAM_PLATE))
    )

    # Depth.
    A3 = np.vstack([A, [0.0, 0.0, 1.0]])
    depth_from_canvas = np.linalg.inv(A3)[:2].copy()
    depth_from_canvas[:, 2] += (ox, oy)
    streams = simulate_depth(
        canvas_depth_m=raster.depth_m,
        canvas_loss=_loss_map(raster.face, np.asarray(loss_by_part, dtype=np.float32)[faces.parts]),
        depth_from_canvas=depth_from_canvas,
        preset=preset,
        noise=spec.noise,
        hole_rate=spec.hole_rate,
        rng=np.random.default_rng(_seed(spec, _STREAM_DEPTH)),
    )

    # Truth.
    clean_depth = depth_c.copy()
    instance_ids = np.where(labels_c <= n_graspable, labels_c, 0).astype(np.uint16)
    truths: list[ObjectTruth] = []
    markers: list[MarkerTruth] = []
    for obj in placed:
        mask = labels_c == obj.label
        amodal_full = raster.amodal.get(obj.label)
        amodal = amodal_full[crop] if amodal_full is not None else np.zeros((H, W), dtype=bool)
        amodal = amodal | mask
        if obj.instance_id == 0:
            half = 0.03 * obj.spec.scale
            corners_obj = np.array(
                [[-half, -half, 0.0006], [half, -half, 0.0006], [half, half, 0.0006], [-half, half, 0.0006]]
            )
            corners_obj[:, 2] *= obj.spec.scale
            corners_w = corners_obj @ obj.T_world_from_object[:3, :3].T + obj.T_world_from_object[:3, 3]
            corners_px = project_points(
                corners_w @ T_camera_from_world[:3, :3].T + T_camera_from_world[:3, 3], K
            )
            markers.append(MarkerTruth(obj.spec.kind, obj.T_world_from_object, corners_w, corners_px, mask))
            continue
        category, subcategory = KIND_CLASSES[obj.spec.kind]
        n_vis = int(np.count_nonzero(mask))
        true_depth = float(clean_depth[mask].mean()) if n_vis else math.nan
        n_amodal = int(np.count_nonzero(amodal))
        occluded = 1.0 - n_vis / n_amodal if n_amodal else 0.0
        grasps = tuple(
            _grasp_rect(g, obj.T_world_from_object, T_camera_from_world, K) for g in obj.model.grasps
        )
        truths.append(
            ObjectTruth(
                instance_id=obj.instance_id,
                kind=obj.spec.kind,
                category=category,
                subcategory=subcategory,
                mask=mask,
                T_world_from_object=obj.T_world_from_object,
                height_m=obj.model.height_m,
                true_depth_m=true_depth,
                grasps=grasps,
                occluded_fraction=float(occluded),
                amodal_mask=amodal,
                base_z_m=obj.base_z_m,
                spec=obj.spec,
            )
        )

    calibration = _calibration(spec, preset, T_world_from_camera)
    plate = ColorImage(stamp_ns=stamp_ns, pixels=plate_rgb)
    observation = Observation(
        color=ColorImage(stamp_ns=stamp_ns, pixels=color_rgb),
        depth=DepthImage(stamp_ns=stamp_ns, raw=streams.raw, depth_scale_m=preset.depth_scale_m),
        calibration=calibration,
        background=plate,
    )
    return Scene(
        spec=spec,
        observation=observation,
        background_plate=plate,
        clean_depth_m=clean_depth,
        depth_stream_clean_m=streams.clean_m,
        truth=tuple(truths),
        markers=tuple(markers),
        instance_ids=instance_ids,
    )


def make_scene(
    *,
    seed: int,
    preset: str = "bench-v1",
    n_objects: int | None = None,
    width: int = 640,
    height: int = 480,
    camera: str = "d435",
    mount: CameraMount = "fixed",
    stamp_ns: int = 0,
) -> Scene:
    """A scene from a named preset (``SCENE_PRESETS``), deterministic for ``seed``."""
    spec = _presets.scene_spec(
        preset, seed=seed, n_objects=n_objects, width=width, height=height, camera=camera, mount=mount
    )
    return render_scene(spec, stamp_ns=stamp_ns)
