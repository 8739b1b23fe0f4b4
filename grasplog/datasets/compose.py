"""Colour of a rendered scene: table, shaded objects, shadows, and the background plate.

Given the z-buffer (which surface each pixel sees, and its depth), this module lights
the scene: planar faces get Lambert + Blinn-Phong shading per face, cylinder sides per
pixel from the cylinder's normal; the table gets its texture; shadows come from a
shadow map (a depth image seen from the lamp) for object surfaces and from projected
part outlines for the table, plus a soft contact shadow where objects touch the table;
a vignette and a per-scene white balance finish the linear image. The background plate
is the same table (and flat markers) without objects and without their shadows.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.backgrounds import table_albedo
from grasplog.datasets.lighting import Light, face_colors, random_light, shadow_mask, smooth_colors, vignette
from grasplog.datasets.render import FaceSet, rasterize
from grasplog.datasets.spec import Background, look_at
from grasplog.types import FloatArray, Matrix4

__all__ = ["ColorInputs", "compose_color"]

F32Image = npt.NDArray[np.float32]
_SHADOW_MAP_PX = 192
_SHADOW_BIAS_M = 0.0025


@dataclass(frozen=True, slots=True, eq=False)
class ColorInputs:
    """What the colour pass needs from the geometry pass (colour-image pixels).

    Attributes:
        faces: Every surface of the scene.
        face: Surface index seen per pixel (-1 = table).
        depth_m: Depth per pixel (m).
        labels: Instance label per pixel (0 = table).
        n_graspable: Labels 1…n_graspable are objects; higher ones are flat markers.
        albedo: RGB albedo per part.
        shiny: Specular strength per part.
        part_vertices: World vertices of every part (for the table's shadows).
        decals: ``(label, segments N×2×3 world m, line width m, darkness)`` per decal.
        object_shadows: Compute shadows on object surfaces (a shadow map); False when no
            object can shade one (the caller knows the layout).
    """

    faces: FaceSet
    face: npt.NDArray[np.int32]
    depth_m: F32Image
    labels: npt.NDArray[np.uint16]
    n_graspable: int
    albedo: FloatArray
    shiny: FloatArray
    part_vertices: list[FloatArray]
    decals: tuple[tuple[int, FloatArray, float, float], ...] = ()
    object_shadows: bool = True


def _times(rgb: F32Image, gain: F32Image) -> F32Image:
    """``rgb * gain[:, :, None]`` (OpenCV's per-element product is several times faster)."""
    return np.asarray(cv2.multiply(rgb, cv2.cvtColor(gain, cv2.COLOR_GRAY2RGB)), dtype=np.float32)


def _pixels_world(
    sel: npt.NDArray[np.int64], *, width: int, depth_m: F32Image, K: FloatArray, T_world_from_camera: Matrix4
) -> tuple[F32Image, F32Image, F32Image]:
    """World points (x, y, z arrays) of the flat pixel indices ``sel``."""
    f32 = np.float32
    v, u = np.divmod(sel, width)
    z = depth_m.ravel()[sel]
    xc = (u.astype(f32) - f32(K[0, 2])) * f32(1.0 / K[0, 0]) * z
    yc = (v.astype(f32) - f32(K[1, 2])) * f32(1.0 / K[1, 1]) * z
    R = T_world_from_camera[:3, :3].astype(f32)
    t = T_world_from_camera[:3, 3].astype(f32)
    return (
        R[0, 0] * xc + R[0, 1] * yc + R[0, 2] * z + t[0],
        R[1, 0] * xc + R[1, 1] * yc + R[1, 2] * z + t[1],
        R[2, 0] * xc + R[2, 1] * yc + R[2, 2] * z + t[2],
    )


def _shadow_map(
    faces: FaceSet, light: Light, vertices: list[FloatArray]
) -> tuple[F32Image, FloatArray, Matrix4]:
    """Depth of the scene seen from the lamp (far away along the light direction)."""
    pts = np.concatenate(vertices)
    center = pts.mean(axis=0)
    radius = float(np.max(np.linalg.norm(pts - center, axis=1))) + 0.01
    distance = 3.0
    eye = center + light.direction * distance
    T_world_from_light = look_at(eye_m=(eye[0], eye[1], eye[2]), target_m=(center[0], center[1], center[2]))
    T_light_from_world: Matrix4 = np.asarray(np.linalg.inv(T_world_from_light), dtype=np.float64)
    f = (_SHADOW_MAP_PX / 2) * (distance - radius) / radius
    c = (_SHADOW_MAP_PX - 1) / 2
    K = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])
    # Parts within a few millimetres of the table cannot hide anything beyond the bias.
    casters, _ = faces.subset(faces.centers[:, 2] > _SHADOW_BIAS_M)
    raster = rasterize(
        casters,
        K=K,
        T_camera_from_world=T_light_from_world,
        width=_SHADOW_MAP_PX,
        height=_SHADOW_MAP_PX,
        depth_only=True,
    )
    return raster.depth_m, K, T_light_from_world


def _in_shadow(
    points: tuple[F32Image, F32Image, F32Image],
    depth_map: F32Image,
    K: FloatArray,
    T_light_from_world: Matrix4,
) -> F32Image:
    """Share (0 … 1) of four shadow-map taps around each point that hide it from the lamp."""
    f32 = np.float32
    R = T_light_from_world[:3, :3].astype(f32)
    t = T_light_from_world[:3, 3].astype(f32)
    x, y, z = points
    lx = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
    ly = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
    lz = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
    u = lx / lz * f32(K[0, 0]) + f32(K[0, 2])
    v = ly / lz * f32(K[1, 1]) + f32(K[1, 2])
    n = depth_map.shape[0]
    out = np.zeros(len(x), dtype=np.float32)
    for du, dv in ((-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)):
        ui = np.clip(np.rint(u + f32(du)), 0, n - 1).astype(np.intp)
        vi = np.clip(np.rint(v + f32(dv)), 0, n - 1).astype(np.intp)
        out += (depth_map[vi, ui] < lz - f32(_SHADOW_BIAS_M)).astype(np.float32)
    return out * f32(0.25)


def _contact_shadow(
    inputs: ColorInputs, *, K: FloatArray, T_camera_from_world: Matrix4, shape: tuple[int, int]
) -> F32Image:
    """Soft darkening of the table right around where objects stand (ambient occlusion)."""
    mask = np.zeros(shape, dtype=np.float32)
    R, t = T_camera_from_world[:3, :3], T_camera_from_world[:3, 3]
    for verts in inputs.part_vertices:
        low = verts[verts[:, 2] < 0.004]
        if len(low) < 3 or verts[:, 2].max() < 0.002:
            continue
        cam = low @ R.T + t
        if np.any(cam[:, 2] <= 1e-3):
            continue
        uv = cam[:, :2] / cam[:, 2:3] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])
        hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1.0, lineType=cv2.LINE_8, shift=4)
    return np.asarray(cv2.GaussianBlur(mask, (0, 0), 3.0), dtype=np.float32)


def _draw_decals(img: F32Image, inputs: ColorInputs, *, K: FloatArray, T_camera_from_world: Matrix4) -> None:
    """Darken (or lighten) printed lines where their object is visible (in place)."""
    h, w = inputs.labels.shape
    R, t = T_camera_from_world[:3, :3], T_camera_from_world[:3, 3]
    for label, segments, width_m, darkness in inputs.decals:
        cam = segments.reshape(-1, 3) @ R.T + t
        if np.any(cam[:, 2] <= 1e-3):
            continue
        uv = cam[:, :2] / cam[:, 2:3] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])
        lo = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 2, 0)
        hi = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 3, (w, h))
        if np.any(hi <= lo):
            continue
        box = (slice(int(lo[1]), int(hi[1])), slice(int(lo[0]), int(hi[0])))
        ink = np.zeros((int(hi[1] - lo[1]), int(hi[0] - lo[0])), dtype=np.float32)
        width_px = width_m * K[0, 0] / float(np.median(cam[:, 2]))
        thickness = max(1, round(width_px))
        strength = min(1.0, width_px) if thickness == 1 else 1.0
        pts = np.round((uv - lo) * 16).astype(np.int32).reshape(-1, 2, 2)
        for p0, p1 in pts:
            cv2.line(
                ink, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), strength, thickness, cv2.LINE_AA, 4
            )
        ink *= (inputs.labels[box] == label).astype(np.float32)
        region = img[box]
        if darkness >= 0:
            region *= (1.0 - np.float32(darkness) * ink)[:, :, None]
        else:
            region += (np.float32(0.9) - region) * (np.float32(-darkness) * ink)[:, :, None]


def compose_color(
    inputs: ColorInputs,
    *,
    background: Background,
    lighting: float,
    K: FloatArray,
    T_world_from_camera: Matrix4,
    seeds: tuple[np.random.SeedSequence, np.random.SeedSequence],
) -> tuple[F32Image, F32Image]:
    """Linear RGB (float32, about [0, 1]) of the scene and of its background plate.

    ``seeds`` are the seed sequences of the light and of the table texture.
    """
    h, w = inputs.face.shape
    T_camera_from_world: Matrix4 = np.asarray(np.linalg.inv(T_world_from_camera), dtype=np.float64)
    light = random_light(np.random.default_rng(seeds[0]), intensity=lighting)
    table_rng = np.random.default_rng(seeds[1])
    table = table_albedo(
        background, rng=table_rng, K=K, T_camera_from_world=T_camera_from_world, width=w, height=h
    )
    white = (1.0 + table_rng.uniform(-0.05, 0.05, size=3)).astype(np.float32)
    camera_center = T_world_from_camera[:3, 3]
    faces = inputs.faces
    lut = face_colors(
        faces, albedo=inputs.albedo, shiny=inputs.shiny, light=light, camera_center_world_m=camera_center
    )
    ambient_lut = (inputs.albedo[faces.parts] * light.ambient).astype(np.float32)
    lit = vignette(light, width=w, height=h, gain=light.intensity)
    table_shade = np.float32(light.ambient + light.diffuse * max(0.0, float(light.direction[2])))

    # Table and markers: projected shadows and contact shadows.
    shadow = shadow_mask(
        inputs.part_vertices, light=light, K=K, T_camera_from_world=T_camera_from_world, width=w, height=h
    )
    contact = _contact_shadow(inputs, K=K, T_camera_from_world=T_camera_from_world, shape=(h, w))
    on_table = (inputs.labels == 0) | (inputs.labels > inputs.n_graspable)
    darkening = np.float32(light.shadow_strength) * shadow + np.float32(0.25) * contact
    table_factor = np.where(
        on_table, np.float32(1.0) - np.minimum(darkening, np.float32(0.8)), np.float32(1.0)
    )
    table_lit = table_shade * lit
    balance = (float(white[0]), float(white[1]), float(white[2]), 0.0)
    table = np.asarray(cv2.multiply(table, balance), dtype=np.float32)
    plate = _times(table, table_lit)
    img = _times(table, table_lit * table_factor)
    flat_face = inputs.face.ravel()
    sel = np.flatnonzero(flat_face >= 0)
    if len(sel):
        sel_face = flat_face[sel].astype(np.int64)
        colors = lut[sel_face]
        smooth = faces.smooth[sel_face] != 0
        points = _pixels_world(
            sel, width=w, depth_m=inputs.depth_m, K=K, T_world_from_camera=T_world_from_camera
        )
        if smooth.any():
            colors[smooth] = smooth_colors(
                faces,
                sel_face[smooth],
                (points[0][smooth], points[1][smooth], points[2][smooth]),
                albedo=inputs.albedo,
                shiny=inputs.shiny,
                light=light,
                camera_center_world_m=camera_center,
            )
        # Object surfaces hidden from the lamp keep only the ambient light (flat markers
        # take the table's projected shadows instead).
        if inputs.object_shadows:
            depth_map, K_light, T_light = _shadow_map(faces, light, inputs.part_vertices)
            s = _in_shadow(points, depth_map, K_light, T_light)
            s *= (faces.labels[sel_face] <= inputs.n_graspable).astype(np.float32)
            colors += (ambient_lut[sel_face] - colors) * s[:, None]
        colors *= white
        img.reshape(-1, 3)[sel] = colors * lit.ravel()[sel][:, None]
    _draw_decals(img, inputs, K=K, T_camera_from_world=T_camera_from_world)

    # Background plate: the table and the flat markers, no objects, no shadows.
    is_marker = np.arange(int(faces.labels.max(initial=0)) + 1) > inputs.n_graspable
    if is_marker.any():
        marker_faces, marker_idx = faces.subset_labels(is_marker)
        m_raster = rasterize(marker_faces, K=K, T_camera_from_world=T_camera_from_world, width=w, height=h)
        m_hit = m_raster.face >= 0
        if m_hit.any():
            plate = plate.copy()
            plate[m_hit] = lut[marker_idx[m_raster.face[m_hit]]] * white * lit[m_hit][:, None]
    return img, plate
