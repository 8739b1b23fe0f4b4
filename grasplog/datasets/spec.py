"""What a synthetic scene is made of: object placements and the scene's set-up.

World frame (DESIGN.md §3): the table plane is z = 0, +z up, origin at the reference
calibration square's corner (the square placed with its centre at (0.03, 0.03) m and
yaw 0 has its corner at the origin). The workspace is roughly x ∈ [0, 0.4] m,
y ∈ [0, 0.3] m; the arm base stands beside the table at (0.2, -0.3, 0) facing +y.
Camera optical frames follow REP 103: z forward, x right, y down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from grasplog.errors import DatasetError
from grasplog.types import CameraMount, Matrix4

__all__ = [
    "BACKGROUNDS",
    "WORKSPACE_CENTER_M",
    "Background",
    "ObjectSpec",
    "SceneSpec",
    "default_T_base_from_world",
    "default_T_tool0_from_camera",
    "default_T_world_from_camera",
    "look_at",
]

Background = Literal["wood", "plain", "black", "cloth", "mat", "clutter"]
#: Table finishes a scene can have: wood grain, plain light grey, black (seed 002's
#: low-reflection background), woven cloth, a green cutting mat with a grid, and wood
#: with flat clutter (papers, sticky notes, stains) that is not an object.
BACKGROUNDS: tuple[Background, ...] = ("wood", "plain", "black", "cloth", "mat", "clutter")

#: Centre of the workspace on the table (m, world frame).
WORKSPACE_CENTER_M: tuple[float, float] = (0.20, 0.15)


@dataclass(frozen=True, slots=True)
class ObjectSpec:
    """One object placed on the table.

    Attributes:
        kind: A key of ``KIND_CLASSES`` or ``calibration_square``.
        x_m: Object origin x in the world frame (m); the origin is the object's centre
            on the table (for a calibration square, the square's centre).
        y_m: Object origin y in the world frame (m).
        yaw_rad: Rotation about world +z (rad); 0 puts the object's long axis along +x.
        z_m: Height of the object's base above the table (m); None rests it on the
            table or on the highest object below its footprint.
        color_rgb: Main colour (0-255); None uses the kind's default.
        lying: Lay a bottle on its side (other kinds ignore standing/lying only where
            they have a single pose; see ``shapes``).
        scale: Uniform size factor.
    """

    kind: str
    x_m: float
    y_m: float
    yaw_rad: float = 0.0
    z_m: float | None = None
    color_rgb: tuple[int, int, int] | None = None
    lying: bool = False
    scale: float = 1.0


@dataclass(frozen=True, slots=True, eq=False)
class SceneSpec:
    """A synthetic scene: objects, camera, table finish, lighting and sensor quality.

    Attributes:
        objects: Placements, bottom of a stack first (later objects rest on earlier ones).
        camera: A key of ``CAMERA_PRESETS``.
        width: Colour image width (px).
        height: Colour image height (px).
        mount: ``fixed`` (eye-to-hand, seed 000) or ``hand`` (eye-in-hand, seed 002).
        T_world_from_camera: Colour optical frame in the world; None = the mount's default
            (fixed: 0.6 m above the table, tilted about 10°; hand: 0.45 m, straight down).
        T_base_from_world: Table frame in the arm base; None = the base beside the table.
        background: Table finish (one of ``BACKGROUNDS``).
        lighting: Light intensity factor (1 = nominal; 0.5 dim, 1.5 bright).
        noise: Sensor noise factor (0 = noise-free colour and depth, 1 = nominal).
        hole_rate: Share of reflective/transparent object surface that loses its depth
            (0 = none; per-object susceptibility scales it), plus speckle on the table.
        seed: Seed of every random choice of the rendering (texture, light, noise).
        depth_width: Depth image width (px); None = the preset's rule (``CameraPreset.scaled``).
        depth_height: Depth image height (px); None = the preset's rule.
    """

    objects: tuple[ObjectSpec, ...]
    camera: str = "d435"
    width: int = 640
    height: int = 480
    mount: CameraMount = "fixed"
    T_world_from_camera: Matrix4 | None = None
    T_base_from_world: Matrix4 | None = None
    background: Background = "wood"
    lighting: float = 1.0
    noise: float = 1.0
    hole_rate: float = 0.05
    seed: int = 0
    depth_width: int | None = None
    depth_height: int | None = None

    def __post_init__(self) -> None:
        if self.background not in BACKGROUNDS:
            message = f"expected a background in {BACKGROUNDS}, got {self.background!r}; pick one of those"
            raise DatasetError(message)
        if self.mount not in ("fixed", "hand"):
            message = f"expected mount 'fixed' or 'hand', got {self.mount!r}; pass one of those"
            raise DatasetError(message)
        for name, value in (
            ("lighting", self.lighting),
            ("noise", self.noise),
            ("hole_rate", self.hole_rate),
        ):
            if not math.isfinite(value) or value < 0:
                message = f"expected {name} ≥ 0, got {value}; pass a non-negative factor"
                raise DatasetError(message)
        for name, matrix in (
            ("T_world_from_camera", self.T_world_from_camera),
            ("T_base_from_world", self.T_base_from_world),
        ):
            if matrix is not None and np.asarray(matrix).shape != (4, 4):
                message = f"expected {name} as a 4×4 matrix, got shape {np.asarray(matrix).shape}; pass a 4×4 transform"
                raise DatasetError(message)

    def resolved_T_world_from_camera(self) -> Matrix4:  # noqa: N802
        """The camera pose in the world, the mount's default when not given."""
        if self.T_world_from_camera is not None:
            return np.asarray(self.T_world_from_camera, dtype=np.float64)
        return default_T_world_from_camera(self.mount)

    def resolved_T_base_from_world(self) -> Matrix4:  # noqa: N802
        """The table frame in the arm base, the default when not given."""
        if self.T_base_from_world is not None:
            return np.asarray(self.T_base_from_world, dtype=np.float64)
        return default_T_base_from_world()


def look_at(*, eye_m: tuple[float, float, float], target_m: tuple[float, float, float]) -> Matrix4:
    """``T_world_from_camera`` of an optical frame at ``eye_m`` looking at ``target_m``.

    Image +u follows world +x as closely as the view allows (image +v then points
    roughly along world -y when looking down).
    """
    eye = np.asarray(eye_m, dtype=np.float64)
    z = np.asarray(target_m, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    hint = np.array([1.0, 0.0, 0.0])
    if abs(float(hint @ z)) > 0.95:
        hint = np.array([0.0, -1.0, 0.0])
    x = hint - (hint @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def default_T_world_from_camera(mount: CameraMount) -> Matrix4:  # noqa: N802
    """The default camera pose: fixed 0.6 m above the table tilted ≈10°, or hand 0.45 m straight down."""
    cx, cy = WORKSPACE_CENTER_M
    if mount == "hand":
        return look_at(eye_m=(cx, cy, 0.45), target_m=(cx, cy, 0.0))
    return look_at(eye_m=(cx, cy - 0.105, 0.60), target_m=(cx, cy, 0.0))


def default_T_base_from_world() -> Matrix4:  # noqa: N802
    """The arm base at world (0.2, -0.3, 0), its +x pointing along world +y (towards the table)."""
    T_world_from_base = np.eye(4)
    T_world_from_base[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T_world_from_base[:3, 3] = (0.20, -0.30, 0.0)
    return np.asarray(np.linalg.inv(T_world_from_base), dtype=np.float64)


def default_T_tool0_from_camera() -> Matrix4:  # noqa: N802
    """Hand-eye transform of an eye-in-hand camera: 6 cm ahead of the flange, looking along tool +z."""
    T = np.eye(4)
    T[:3, 3] = (0.0, 0.06, 0.03)
    return T
