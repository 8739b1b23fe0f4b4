"""Light of the synthetic cell: a directional lamp, ambient light, vignetting, shadows.

Surfaces are Lambertian with a Blinn-Phong highlight for shiny parts. Shadows are cast
on the table (and flat markers) by projecting every part's vertices along the light
direction onto z = 0; their edges are softened like a lamp of finite size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.render import FaceSet, project_points
from grasplog.types import FloatArray, Matrix4

__all__ = ["Light", "face_colors", "random_light", "shadow_mask", "smooth_colors", "vignette"]

F32Image = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True, eq=False)
class Light:
    """A directional light (unit vector towards the lamp, world frame) and its levels."""

    direction: FloatArray
    ambient: float
    diffuse: float
    intensity: float
    shadow_strength: float
    shadow_blur_px: float
    vignette_center: tuple[float, float]
    vignette_strength: float


def random_light(rng: np.random.Generator, *, intensity: float) -> Light:
    """A lamp 45-80° above the table at a random azimuth."""
    elevation = math.radians(float(rng.uniform(45.0, 80.0)))
    azimuth = float(rng.uniform(0.0, 2 * math.pi))
    direction = np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    return Light(
        direction=direction,
        ambient=float(rng.uniform(0.40, 0.55)),
        diffuse=float(rng.uniform(0.45, 0.60)),
        intensity=intensity,
        shadow_strength=float(rng.uniform(0.25, 0.5)),
        shadow_blur_px=float(rng.uniform(1.5, 4.0)),
        vignette_center=(float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.3, 0.7))),
        vignette_strength=float(rng.uniform(0.08, 0.25)),
    )


def face_colors(
    faces: FaceSet,
    *,
    albedo: FloatArray,
    shiny: FloatArray,
    light: Light,
    camera_center_world_m: FloatArray,
) -> F32Image:
    """Shaded colour (float32 RGB, about [0, 1]) of every face; ``albedo``/``shiny`` per part."""
    if len(faces) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    normals, parts = faces.normals, faces.parts
    lambert = np.clip(normals @ light.direction, 0.0, None)
    shade = light.ambient + light.diffuse * lambert
    view = camera_center_world_m - faces.centers
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    half = view + light.direction
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    spec = shiny[parts] * np.clip(np.sum(normals * half, axis=1), 0.0, 1.0) ** 40 * 0.9
    color = albedo[parts] * shade[:, None] + spec[:, None]
    return np.asarray(color, dtype=np.float32)


def smooth_colors(
    faces: FaceSet,
    face_index: npt.NDArray[np.int64],
    points_world_m: tuple[F32Image, F32Image, F32Image],
    *,
    albedo: FloatArray,
    shiny: FloatArray,
    light: Light,
    camera_center_world_m: FloatArray,
) -> F32Image:
    """Per-pixel shading of cylinder sides with the cylinder's own normal (N×3 float32).

    ``points_world_m`` are the pixels' surface points as x, y, z arrays; the highlight
    uses the direction from each face's centre to the camera.
    """
    f32 = np.float32
    px, py, pz = points_world_m
    ax, ay, az = (faces.axis_points[:, k].astype(f32)[face_index] for k in range(3))
    dx, dy, dz = (faces.axis_dirs[:, k].astype(f32)[face_index] for k in range(3))
    rx, ry, rz = px - ax, py - ay, pz - az
    along = rx * dx + ry * dy + rz * dz
    rx -= along * dx
    ry -= along * dy
    rz -= along * dz
    inv = faces.smooth.astype(f32)[face_index] / np.maximum(np.sqrt(rx * rx + ry * ry + rz * rz), f32(1e-9))
    rx *= inv
    ry *= inv
    rz *= inv
    L = light.direction.astype(f32)
    lambert = np.maximum(rx * L[0] + ry * L[1] + rz * L[2], f32(0.0))
    shade = f32(light.ambient) + f32(light.diffuse) * lambert
    view = camera_center_world_m - faces.centers
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    half = view + light.direction
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    hx, hy, hz = (half[:, k].astype(f32)[face_index] for k in range(3))
    nh = np.clip(rx * hx + ry * hy + rz * hz, f32(0.0), f32(1.0))
    nh2 = nh * nh
    nh8 = (nh2 * nh2) ** 2
    spec = (shiny.astype(f32)[faces.parts] * f32(0.9))[face_index] * (nh8 * nh2) ** 4  # (n·h)^40
    parts = faces.parts[face_index]
    out = albedo.astype(f32)[parts] * shade[:, None]
    out += spec[:, None]
    return np.asarray(out, dtype=np.float32)


def shadow_mask(
    part_vertices_world_m: list[FloatArray],
    *,
    light: Light,
    K: FloatArray,
    T_camera_from_world: Matrix4,
    width: int,
    height: int,
) -> F32Image:
    """Soft shadow strength in [0, 1] on the table, from each part's convex shadow."""
    mask = np.zeros((height, width), dtype=np.float32)
    L = light.direction
    R, t = T_camera_from_world[:3, :3], T_camera_from_world[:3, 3]
    for verts in part_vertices_world_m:
        if verts[:, 2].max() < 0.0015:
            continue  # flat parts cast no visible shadow
        on_table = verts - (verts[:, 2:3] / L[2]) * L[None, :]
        cam = on_table @ R.T + t
        if np.any(cam[:, 2] <= 1e-3):
            continue
        uv = project_points(cam, K)
        hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1.0, lineType=cv2.LINE_8, shift=4)
    if light.shadow_blur_px > 0:
        mask = np.asarray(cv2.GaussianBlur(mask, (0, 0), light.shadow_blur_px), dtype=np.float32)
    return mask


def vignette(light: Light, *, width: int, height: int, gain: float = 1.0) -> F32Image:
    """Illumination falloff across the image (``gain`` at the lamp's centre), a radial quadratic."""
    u = np.arange(width, dtype=np.float32) / np.float32(max(width - 1, 1)) - np.float32(
        light.vignette_center[0]
    )
    v = np.arange(height, dtype=np.float32) / np.float32(max(height - 1, 1)) - np.float32(
        light.vignette_center[1]
    )
    k = np.float32(2.0 * light.vignette_strength * gain)
    row = np.float32(gain) - k * u * u
    col = k * np.float32((height / width) ** 2) * v * v
    return np.asarray(row[None, :] - col[:, None], dtype=np.float32)
