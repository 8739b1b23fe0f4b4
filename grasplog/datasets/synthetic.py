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

The pipeline of one render, module by module:

- ``shapes``: each kind's parts (prisms), grasps and decals in its object frame;
- here: poses (``z_m`` None rests an object on the highest object whose footprint
  overlaps its own, level, so a long object over a small one floats), the canvas
  (the colour view widened to cover the depth view);
- ``render``: z-buffer of planar faces and exact ray-cylinder sides → depth, instance
  label and surface per pixel, amodal masks;
- ``compose``: table texture (``backgrounds``), shading, shadows, decals, white balance;
- ``sensor``: the depth stream (resampled through the colour → depth affine, noise,
  edge loss, occlusion shadows, holes, the invalid band, quantisation) and the colour
  sensor (blur, noise, 8 bit).

Known simplifications: objects never tilt; the table's shadows are the convex hulls
of each part's shadow (a ring casts a disc); transparency and inter-reflections are
not modelled; sensor noise is triangular/three-byte rather than exactly Gaussian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets import presets as _presets
from grasplog.datasets.camera import CAMERA_PRESETS, CameraPreset
from grasplog.datasets.compose import ColorInputs, compose_color
from grasplog.datasets.render import build_faces, project_points, rasterize
from grasplog.datasets.scene import GraspRect, MarkerTruth, ObjectTruth, Scene
from grasplog.datasets.sensor import finish_color, simulate_depth
from grasplog.datasets.shapes import KIND_CLASSES, MARKER_KINDS, GraspSpec, ObjectModel, build_object
from grasplog.datasets.spec import ObjectSpec, SceneSpec, default_T_tool0_from_camera
from grasplog.errors import DatasetError
from grasplog.types import (
    CameraCalibration,
    CameraMount,
    ColorImage,
    DepthImage,
    FloatArray,
    Matrix4,
    Observation,
    normalize_angle_rad,
)

__all__ = [
    "CAMERA_PRESETS",
    "KIND_CLASSES",
    "POSITIVE_STEP_M",
    "SCENE_PRESETS",
    "CameraPreset",
    "GraspRect",
    "MarkerTruth",
    "ObjectSpec",
    "ObjectTruth",
    "Scene",
    "SceneSpec",
    "grasp_rectangles",
    "make_scene",
    "render_scene",
    "visible_fraction",
]

SCENE_PRESETS = _presets.SCENE_PRESETS
_STREAM_TEXTURE, _STREAM_LIGHT, _STREAM_COLOR, _STREAM_DEPTH, _STREAM_PLATE, _STREAM_SURFACE = range(6)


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
    hull_mm: npt.NDArray[np.float32]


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
        placed.append(_Placed(spec, model, T, label, instance_id, base, hull))
        hulls.append((hull, base + model.height_m))
    return placed


_SELF_SHADOWING = frozenset({"mug", "tape_roll"})


def _objects_may_shade_objects(placed: list[_Placed]) -> bool:
    """Whether any object can cast a shadow on an object (itself included).

    True when something is stacked, a kind is concave (a mug's inside, a tape roll's
    core), or two footprints are closer than the taller one's height (a lamp at least
    45° up casts a shadow no longer than the caster is tall).
    """
    objects = [p for p in placed if p.instance_id > 0]
    if any(p.base_z_m > 1e-3 or p.spec.kind in _SELF_SHADOWING for p in objects):
        return True
    discs = []
    for p in objects:
        pts = p.hull_mm.reshape(-1, 2) / 1000.0
        center = pts.mean(axis=0)
        discs.append(
            (center, float(np.max(np.linalg.norm(pts - center, axis=1))), p.base_z_m + p.model.height_m)
        )
    for i, (c1, r1, h1) in enumerate(discs):
        for c2, r2, h2 in discs[i + 1 :]:
            if float(np.linalg.norm(c1 - c2)) - r1 - r2 < max(h1, h2):
                return True
    return False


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


#: Spacing of the positive rectangles along a sliding grasp's body (m): half the jaws' width,
#: so that any grasp on the body is within a quarter jaw of one of them.
POSITIVE_STEP_M = 0.01


def _slide_offsets_m(g: GraspSpec) -> list[float]:
    """Evenly spaced offsets over ``g.slide_m`` at most ``POSITIVE_STEP_M`` apart (none if fixed)."""
    low, high = g.slide_m
    if not high > low:
        return []
    n = max(1, math.ceil((high - low) / POSITIVE_STEP_M - 1e-9))
    return [low + (high - low) * k / n for k in range(n + 1)]


def _slid(g: GraspSpec, offset_m: float) -> GraspSpec:
    """``g`` moved by ``offset_m`` along its body, the direction ``(axis_y, -axis_x)``."""
    bx, by = g.axis_xy[1], -g.axis_xy[0]
    x, y, z = g.point_m
    return replace(g, point_m=(x + offset_m * bx, y + offset_m * by, z), slide_m=(0.0, 0.0))


def visible_fraction(rect: GraspRect, *, mask: npt.NDArray[np.bool_], amodal: npt.NDArray[np.bool_]) -> float:
    """Share of the object's amodal pixels under ``rect`` that are visible (0 when none is in view).

    The rectangle is the jaws' sweep: ``width_px`` along the closing axis by ``jaw_px``
    across it. Where another object hides the body under it, the jaws would meet that
    object first.
    """
    c, s = math.cos(rect.angle_rad), math.sin(rect.angle_rad)
    axis = np.array([c, s]) * rect.width_px / 2.0
    side = np.array([-s, c]) * rect.jaw_px / 2.0
    center = np.array(rect.center_px)
    corners = np.stack(
        [center - axis - side, center + axis - side, center + axis + side, center - axis + side]
    )
    if not np.isfinite(corners).all():
        return 0.0
    h, w = mask.shape
    x0, y0 = max(0, math.floor(corners[:, 0].min())), max(0, math.floor(corners[:, 1].min()))
    x1, y1 = min(w, math.ceil(corners[:, 0].max()) + 1), min(h, math.ceil(corners[:, 1].max()) + 1)
    if x1 <= x0 or y1 <= y0:
        return 0.0
    canvas = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    fixed = np.round((corners - (x0, y0)) * 16.0).astype(np.int32)  # 4 fractional bits
    cv2.fillConvexPoly(canvas, fixed, 1, lineType=cv2.LINE_8, shift=4)
    inside = canvas.astype(np.bool_)
    under = inside & amodal[y0:y1, x0:x1]
    n_under = int(np.count_nonzero(under))
    if n_under == 0:
        return 0.0
    return float(np.count_nonzero(under & mask[y0:y1, x0:x1])) / n_under


def grasp_rectangles(
    grasps: tuple[GraspSpec, ...],
    *,
    T_world_from_object: Matrix4,
    T_camera_from_world: Matrix4,
    K: FloatArray,
    mask: npt.NDArray[np.bool_],
    amodal: npt.NDArray[np.bool_],
) -> tuple[tuple[GraspRect, ...], tuple[GraspRect, ...]]:
    """(the object's grasps, their sliding copies), each with its visible fraction.

    The copies are, for a grasp whose ``slide_m`` range is not empty, the same grasp
    every ``POSITIVE_STEP_M`` along its body (``ObjectTruth.positives``): the Cornell dataset marks
    several positive rectangles along an object's graspable parts and counts a
    prediction right when it matches any of them (Jiang, Moseson & Saxena 2011; Lenz et
    al. 2015), so one rectangle at a body's middle would be stricter than the metric.
    """

    def rect(g: GraspSpec) -> GraspRect:
        r = _grasp_rect(g, T_world_from_object, T_camera_from_world, K)
        return replace(r, visible_fraction=visible_fraction(r, mask=mask, amodal=amodal))

    own = tuple(rect(g) for g in grasps)
    family = tuple(rect(_slid(g, offset)) for g in grasps for offset in _slide_offsets_m(g))
    return own, family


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
    T_camera_from_world: Matrix4 = np.asarray(np.linalg.inv(T_world_from_camera), dtype=np.float64)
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
            object_shadows=_objects_may_shade_objects(placed),
            decals=tuple(
                (
                    obj.label,
                    d.segments_m @ obj.T_world_from_object[:3, :3].T + obj.T_world_from_object[:3, 3],
                    d.width_m,
                    d.darkness,
                )
                for obj in placed
                for d in obj.model.decals
            ),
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
        grasps, sliding = grasp_rectangles(
            obj.model.grasps,
            T_world_from_object=obj.T_world_from_object,
            T_camera_from_world=T_camera_from_world,
            K=K,
            mask=mask,
            amodal=amodal,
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
                sliding_grasps=sliding,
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
