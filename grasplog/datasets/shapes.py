"""Object geometry of the synthetic cell: prisms in the object frame and their grasps.

Every object is a union of prisms: a planar outline (optionally with one hole) extruded
along the part's local z. Vertical parts (tape roll, mug body, wrench) extrude a top-view
footprint upwards; lying cylinders (pen, lying bottle, screwdriver) extrude a circular
cross-section along the object's x axis; a mug's handle extrudes its side-view loop.

Object frame: origin on the table at the object's centre, +z up, +x along the object's
long axis (pen tip, knife blade, scissors blades, bottle neck when lying, mug handle).
Sizes are metres. Grasps are defined here from the geometry (where a parallel gripper
closes on the object), never from the pipeline's grasp rules. A grasp across a body of
constant section (a lying bottle's cylinder, a pen's shaft, a handle) stays a grasp when
it slides along that body: its ``slide_m`` range says how far, so that the truth can hold
a set of positive rectangles along the body as the Cornell grasp dataset annotates one
(Jiang, Moseson & Saxena 2011: several positive rectangles per object, a prediction
correct when it matches any of them).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from grasplog.errors import DatasetError
from grasplog.types import Category, FloatArray, Matrix4, Subcategory

__all__ = [
    "KINDS",
    "KIND_CLASSES",
    "MARKER_KINDS",
    "Decal",
    "GraspSpec",
    "ObjectModel",
    "Prism",
    "build_object",
]

#: Category and subcategory of every graspable kind (DESIGN.md §4).
KIND_CLASSES: dict[str, tuple[Category, Subcategory]] = {
    "pen": ("long", "long"),
    "ruler": ("long", "long"),
    "hex_key": ("long", "long"),
    "tape_roll": ("circle", "hollow"),
    "puck": ("circle", "solid"),
    "nut": ("circle", "hollow"),
    "washer": ("circle", "hollow"),
    "bottle": ("columnar", "plain"),
    "mug": ("columnar", "with_handle"),
    "knife": ("blade", "blade_with_grasp"),
    "scissors": ("blade", "blade_with_grasp"),
    "screwdriver": ("blade", "blade_with_grasp"),
    "wrench": ("blade", "round_grasp"),
    "screw": ("blade", "round_grasp"),
}
#: Kinds placed on the table that are not objects to grasp (no category).
MARKER_KINDS: tuple[str, ...] = ("calibration_square",)
KINDS: tuple[str, ...] = (*KIND_CLASSES, *MARKER_KINDS)

RGB = tuple[float, float, float]


@dataclass(frozen=True, slots=True, eq=False)
class Prism:
    """An outline (N×2, counter-clockwise, m) with an optional hole, extruded over [z0, z1].

    ``T_object_from_part`` places the part's local frame in the object frame. ``shiny``
    is the specular strength (0 matte … 1 polished metal), ``depth_loss`` how readily the
    depth sensor loses this surface (0 matte … 1 transparent or mirror-like).
    """

    outline: FloatArray
    z0: float
    z1: float
    color: RGB
    T_object_from_part: Matrix4
    hole: FloatArray | None = None
    shiny: float = 0.0
    depth_loss: float = 0.1


@dataclass(frozen=True, slots=True)
class GraspSpec:
    """A ground-truth grasp in the object frame.

    Attributes:
        point_m: Point between the fingertips (object frame, m).
        surface_z_m: Height of the object's top above that point (object frame, m).
        axis_xy: Closing axis in the object's xy plane (unit vector).
        width_m: Opening needed along the closing axis (m).
        label: What is grasped (``shaft``, ``handle``, ``body`` …).
        slide_m: (low, high) offsets (m) along the body, the object-xy direction
            ``(axis_xy[1], -axis_xy[0])`` (+x for a closing axis along +y), between which
            the grasp point may slide and still close on the same constant section with
            the same opening, both jaws' full width on it; ``(0, 0)``: this grasp only.
    """

    point_m: tuple[float, float, float]
    surface_z_m: float
    axis_xy: tuple[float, float]
    width_m: float
    label: str
    slide_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True, slots=True, eq=False)
class Decal:
    """Lines printed or engraved on an object's surface (object frame, m).

    ``segments_m`` is N×2×3 (start and end of each line); ``darkness`` in [-1, 1] darkens
    the surface (> 0) or lightens it towards white (< 0).
    """

    segments_m: FloatArray
    width_m: float
    darkness: float


@dataclass(frozen=True, slots=True, eq=False)
class ObjectModel:
    """An object's parts, its height, its grasps and its decals (object frame, m)."""

    kind: str
    parts: tuple[Prism, ...]
    grasps: tuple[GraspSpec, ...]
    height_m: float
    decals: tuple[Decal, ...] = ()


# --------------------------------------------------------------------------- helpers

_I4 = np.eye(4)
# Lying along object +x: local x → object y, local y → object z, local z → object x.
_LYING_X = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
# Lying along object +y: local x → object -x, local y → object z, local z → object y.
_LYING_Y = np.array([[-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
# Side view (object xz plane) extruded along object -y: local x → x, local y → z.
_SIDE_XZ = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _rgb(color: tuple[int, int, int]) -> RGB:
    return (color[0] / 255.0, color[1] / 255.0, color[2] / 255.0)


def _circle(
    radius_m: float, sides: int, *, center: tuple[float, float] = (0.0, 0.0), phase: float = 0.0
) -> FloatArray:
    angles = phase + np.arange(sides) * (2.0 * math.pi / sides)
    return np.stack([center[0] + radius_m * np.cos(angles), center[1] + radius_m * np.sin(angles)], axis=1)


def _ellipse(a_m: float, b_m: float, sides: int, *, center: tuple[float, float]) -> FloatArray:
    angles = np.arange(sides) * (2.0 * math.pi / sides)
    return np.stack([center[0] + a_m * np.cos(angles), center[1] + b_m * np.sin(angles)], axis=1)


def _rect(x0: float, x1: float, y0: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def _arc_band(
    r_out: float, r_in: float, start_rad: float, stop_rad: float, *, center: tuple[float, float], sides: int
) -> FloatArray:
    """A C-shaped band between two radii from ``start_rad`` to ``stop_rad`` (counter-clockwise)."""
    angles = np.linspace(start_rad, stop_rad, sides)
    outer = np.stack([center[0] + r_out * np.cos(angles), center[1] + r_out * np.sin(angles)], axis=1)
    inner = np.stack(
        [center[0] + r_in * np.cos(angles[::-1]), center[1] + r_in * np.sin(angles[::-1])], axis=1
    )
    return np.concatenate([outer, inner], axis=0)


def _translate(T: Matrix4, xyz: tuple[float, float, float]) -> Matrix4:
    out = T.copy()
    out[:3, 3] = xyz
    return out


def _vertical(
    outline: FloatArray,
    z0: float,
    z1: float,
    color: RGB,
    *,
    hole: FloatArray | None = None,
    shiny: float = 0.0,
    depth_loss: float = 0.1,
) -> Prism:
    return Prism(outline, z0, z1, color, _I4, hole=hole, shiny=shiny, depth_loss=depth_loss)


def _lying_x(
    radius_m: float,
    x0: float,
    x1: float,
    color: RGB,
    *,
    axis_z_m: float | None = None,
    sides: int = 16,
    phase: float = 0.0,
    shiny: float = 0.0,
    depth_loss: float = 0.1,
) -> Prism:
    """A cylinder (or ``sides``-gon prism) lying along object x with its axis at ``axis_z_m``."""
    axis_z = radius_m if axis_z_m is None else axis_z_m
    outline = _circle(radius_m, sides, phase=phase)
    return Prism(
        outline, x0, x1, color, _translate(_LYING_X, (0.0, 0.0, axis_z)), shiny=shiny, depth_loss=depth_loss
    )


def _lying_y(
    radius_m: float,
    y0: float,
    y1: float,
    color: RGB,
    *,
    x_m: float,
    axis_z_m: float,
    sides: int = 6,
    shiny: float = 0.0,
    depth_loss: float = 0.1,
) -> Prism:
    outline = _circle(radius_m, sides)
    return Prism(
        outline, y0, y1, color, _translate(_LYING_Y, (x_m, 0.0, axis_z_m)), shiny=shiny, depth_loss=depth_loss
    )


def _scaled(model: ObjectModel, scale: float) -> ObjectModel:
    if scale == 1.0:
        return model
    parts = []
    for part in model.parts:
        T = part.T_object_from_part.copy()
        T[:3, 3] *= scale
        parts.append(
            Prism(
                part.outline * scale,
                part.z0 * scale,
                part.z1 * scale,
                part.color,
                T,
                hole=None if part.hole is None else part.hole * scale,
                shiny=part.shiny,
                depth_loss=part.depth_loss,
            )
        )
    grasps = tuple(
        GraspSpec(
            point_m=(g.point_m[0] * scale, g.point_m[1] * scale, g.point_m[2] * scale),
            surface_z_m=g.surface_z_m * scale,
            axis_xy=g.axis_xy,
            width_m=g.width_m * scale,
            label=g.label,
            slide_m=(g.slide_m[0] * scale, g.slide_m[1] * scale),
        )
        for g in model.grasps
    )
    decals = tuple(Decal(d.segments_m * scale, d.width_m * scale, d.darkness) for d in model.decals)
    return ObjectModel(model.kind, tuple(parts), grasps, model.height_m * scale, decals)


_ACROSS = (0.0, 1.0)  # closing along object y: across a long axis on x
_ALONG = (1.0, 0.0)
#: Half the jaws' width (m): a sliding grasp's centre stays this far inside its body's ends.
_HALF_JAW_M = 0.010
_STEEL = _rgb((172, 174, 180))
_DARK_STEEL = _rgb((95, 98, 104))


# --------------------------------------------------------------------------- kinds


def _pen(color: RGB) -> ObjectModel:
    r = 0.0055
    parts = (
        _lying_x(r, -0.068, 0.055, color, sides=12),
        _lying_x(0.0035, 0.055, 0.068, _rgb((60, 60, 62)), axis_z_m=r, sides=10),
        _lying_x(0.0012, 0.068, 0.072, _STEEL, axis_z_m=r, sides=8, shiny=0.6),
        _vertical(_rect(-0.060, -0.030, -0.0015, 0.0015), r, 2 * r + 0.0015, color),
    )
    grasps = (
        GraspSpec((0.0, 0.0, r), 2 * r, _ACROSS, 2 * r, "shaft", (-0.068 + _HALF_JAW_M, 0.055 - _HALF_JAW_M)),
    )
    return ObjectModel("pen", parts, grasps, 2 * r + 0.0015)


def _ruler(color: RGB) -> ObjectModel:
    h = 0.0025
    parts = (_vertical(_rect(-0.15, 0.15, -0.016, 0.016), 0.0, h, color, depth_loss=0.3),)
    grasps = (
        GraspSpec((0.0, 0.0, h / 2), h, _ACROSS, 0.032, "middle", (-0.15 + _HALF_JAW_M, 0.15 - _HALF_JAW_M)),
    )
    ticks = []
    for k in range(-29, 30):  # graduations every 5 mm, longer every centimetre
        x = k * 0.005
        length = 0.007 if k % 2 == 0 else 0.0035
        ticks.append(((x, -0.0155, h + 1e-4), (x, -0.0155 + length, h + 1e-4)))
    decals = (Decal(np.array(ticks), 0.0006, 0.75),)
    return ObjectModel("ruler", parts, grasps, h, decals)


def _hex_key(color: RGB) -> ObjectModel:
    r = 0.003
    rz = r * math.cos(math.pi / 6)  # a hexagon rests on a flat
    parts = (
        _lying_x(r, -0.045, 0.048, color, axis_z_m=rz, sides=6, shiny=0.5, depth_loss=0.35),
        _lying_y(r, -0.003, 0.028, color, x_m=0.045, axis_z_m=rz, shiny=0.5, depth_loss=0.35),
    )
    grasps = (
        GraspSpec(
            (0.0, 0.0, rz),
            2 * rz,
            _ACROSS,
            2 * rz,
            "long_arm",
            (-0.045 + _HALF_JAW_M, 0.045 - r - _HALF_JAW_M),
        ),
    )
    return ObjectModel("hex_key", parts, grasps, 2 * rz)


def _tape_roll(color: RGB) -> ObjectModel:
    r_out, r_core, r_in, h = 0.0375, 0.0265, 0.0245, 0.02
    parts = (
        _vertical(_circle(r_out, 40), 0.0, h, color, hole=_circle(r_core, 40), shiny=0.25, depth_loss=0.15),
        _vertical(_circle(r_core, 40), 0.0, h + 0.0005, _rgb((150, 118, 78)), hole=_circle(r_in, 40)),
    )
    grasps = (
        GraspSpec((0.0, 0.0, h / 2), h, _ALONG, 2 * r_out, "ring_outside"),
        GraspSpec(((r_out + r_in) / 2, 0.0, h / 2), h, _ALONG, r_out - r_in, "ring_wall"),
    )
    return ObjectModel("tape_roll", parts, grasps, h + 0.0005)


def _puck(color: RGB) -> ObjectModel:
    r, h = 0.038, 0.025
    parts = (_vertical(_circle(r, 40), 0.0, h, color, depth_loss=0.45),)
    grasps = (GraspSpec((0.0, 0.0, h / 2), h, _ALONG, 2 * r, "body"),)
    return ObjectModel("puck", parts, grasps, h)


def _nut(color: RGB) -> ObjectModel:
    across_flats, h, r_hole = 0.017, 0.008, 0.0052
    r_corner = across_flats / 2 / math.cos(math.pi / 6)
    parts = (
        _vertical(
            _circle(r_corner, 6, phase=math.pi / 6),
            0.0,
            h,
            color,
            hole=_circle(r_hole, 16),
            shiny=0.6,
            depth_loss=0.4,
        ),
    )
    grasps = (GraspSpec((0.0, 0.0, h / 2), h, _ALONG, across_flats, "flats"),)
    return ObjectModel("nut", parts, grasps, h)


def _washer(color: RGB) -> ObjectModel:
    r_out, r_in, h = 0.0125, 0.0055, 0.0025
    parts = (_vertical(_circle(r_out, 28), 0.0, h, color, hole=_circle(r_in, 20), shiny=0.6, depth_loss=0.4),)
    grasps = (GraspSpec((0.0, 0.0, h / 2), h, _ALONG, 2 * r_out, "ring_outside"),)
    return ObjectModel("washer", parts, grasps, h)


_BOTTLE_R, _BOTTLE_BODY, _CAP_WHITE = 0.033, 0.150, _rgb((235, 235, 230))


def _label_color(color: RGB) -> RGB:
    """A bottle's label: white on coloured bottles, a deep blue on white ones, a fixed function of the colour."""
    if min(color) > 0.85:
        return _rgb((30, 60, 150))
    choices = (_rgb((238, 238, 232)), _rgb((238, 238, 232)), _rgb((250, 220, 60)), _rgb((20, 20, 22)))
    return choices[int(sum(color) * 1000) % len(choices)]


def _bottle(color: RGB, *, lying: bool) -> ObjectModel:
    r = _BOTTLE_R
    # (radius, start, stop, colour, depth_loss) along the bottle's axis from its base.
    sections = (
        (r, 0.0, _BOTTLE_BODY, color, 0.55),
        (0.024, _BOTTLE_BODY, 0.170, color, 0.7),
        (0.0135, 0.170, 0.188, color, 0.7),
        (0.0155, 0.188, 0.205, _CAP_WHITE, 0.1),
    )
    label = (0.0335, 0.045, 0.105, _label_color(color), 0.1)
    length = sections[-1][2]
    if lying:
        x_base = -length / 2
        parts = tuple(
            _lying_x(rad, x_base + a, x_base + b, col, axis_z_m=r, sides=28, shiny=0.7, depth_loss=loss)
            for rad, a, b, col, loss in (*sections, label)
        )
        x_mid = x_base + _BOTTLE_BODY / 2
        reach = _BOTTLE_BODY / 2 - _HALF_JAW_M  # the cylinder, base to shoulder
        grasps = (GraspSpec((x_mid, 0.0, r), 2 * r, _ACROSS, 2 * r, "body", (-reach, reach)),)
        text = []
        for row, (y, start, stop) in enumerate(
            ((-0.009, 0.052, 0.098), (0.0, 0.056, 0.09), (0.009, 0.052, 0.08))
        ):
            z = r + math.sqrt(label[0] ** 2 - y**2) + 1e-4
            width = 0.003 if row == 1 else 0.0015
            text.append((((x_base + start, y, z), (x_base + stop, y, z)), width))
        light_text = sum(label[3]) < 1.5
        decals = tuple(Decal(np.array([seg]), w, -0.7 if light_text else 0.7) for seg, w in text)
        return ObjectModel("bottle", parts, grasps, 2 * r, decals)
    parts = tuple(
        _vertical(_circle(rad, 36), a, b, col, shiny=0.7, depth_loss=loss)
        for rad, a, b, col, loss in (*sections, label)
    )
    grip_z = _BOTTLE_BODY - 0.02
    grasps = (GraspSpec((0.0, 0.0, grip_z), length, _ALONG, 2 * r, "body"),)
    return ObjectModel("bottle", parts, grasps, length)


def _mug(color: RGB) -> ObjectModel:
    r_out, r_in, h, floor = 0.041, 0.0365, 0.095, 0.008
    handle_out = _rect(r_out - 0.004, 0.071, 0.015, 0.085)
    handle_hole = _rect(r_out + 0.001, 0.060, 0.027, 0.073)
    half_t = 0.006
    handle = Prism(handle_out, -half_t, half_t, color, _SIDE_XZ, hole=handle_hole, shiny=0.35)
    parts = (
        _vertical(_circle(r_out, 40), 0.0, h, color, hole=_circle(r_in, 40), shiny=0.35),
        _vertical(_circle(r_in + 0.0005, 40), 0.0, floor, color, shiny=0.2),
        handle,
    )
    grasps = (
        GraspSpec(((r_out + 0.071) / 2, 0.0, 0.06), 0.085, _ACROSS, 2 * half_t, "handle"),
        GraspSpec((0.0, 0.0, h - 0.02), h, _ACROSS, 2 * r_out, "body"),
    )
    return ObjectModel("mug", parts, grasps, h)


def _knife(color: RGB) -> ObjectModel:
    blade = np.array([[0.0, -0.011], [0.085, -0.011], [0.128, 0.009], [0.126, 0.011], [0.0, 0.011]])
    h_handle = 0.017
    parts = (
        _vertical(blade, 0.006, 0.008, _STEEL, shiny=0.9, depth_loss=0.8),
        _vertical(
            _rect(-0.002, 0.008, -0.0125, 0.0125), 0.0, h_handle, _DARK_STEEL, shiny=0.6, depth_loss=0.4
        ),
        _vertical(_rect(-0.105, -0.002, -0.012, 0.012), 0.0, h_handle, color, depth_loss=0.2),
    )
    grasps = (
        GraspSpec(
            (-0.052, 0.0, h_handle / 2),
            h_handle,
            _ACROSS,
            0.024,
            "handle",
            (-0.105 + 0.052 + _HALF_JAW_M, -0.002 + 0.052 - _HALF_JAW_M),
        ),
    )
    return ObjectModel("knife", parts, grasps, h_handle)


def _scissors(color: RGB) -> ObjectModel:
    blades = np.array([[0.0, -0.008], [0.11, -0.0015], [0.11, 0.0015], [0.0, 0.008]])
    h_grip = 0.008
    parts = (
        _vertical(blades, 0.003, 0.006, _STEEL, shiny=0.9, depth_loss=0.75),
        _vertical(_circle(0.0045, 16), 0.0, 0.007, _DARK_STEEL, shiny=0.5, depth_loss=0.4),
        _vertical(_rect(-0.022, 0.002, -0.009, 0.009), 0.0, h_grip, color),
        _vertical(
            _ellipse(0.027, 0.017, 28, center=(-0.046, 0.018)),
            0.0,
            h_grip,
            color,
            hole=_ellipse(0.018, 0.009, 24, center=(-0.047, 0.018)),
        ),
        _vertical(
            _ellipse(0.027, 0.017, 28, center=(-0.046, -0.018)),
            0.0,
            h_grip,
            color,
            hole=_ellipse(0.018, 0.009, 24, center=(-0.047, -0.018)),
        ),
    )
    grasps = (
        GraspSpec((-0.046, 0.0, h_grip / 2), h_grip, _ACROSS, 0.070, "grip"),
        GraspSpec((-0.010, 0.0, h_grip / 2), h_grip, _ACROSS, 0.018, "neck"),
    )
    return ObjectModel("scissors", parts, grasps, h_grip)


def _screwdriver(color: RGB) -> ObjectModel:
    r_h = 0.014
    parts = (
        _lying_x(r_h, -0.11, 0.0, color, sides=16, depth_loss=0.2),
        _lying_x(0.0085, 0.0, 0.012, color, axis_z_m=r_h, sides=12),
        _lying_x(0.003, 0.012, 0.105, _STEEL, axis_z_m=r_h, sides=8, shiny=0.8, depth_loss=0.6),
    )
    grasps = (
        GraspSpec(
            (-0.055, 0.0, r_h),
            2 * r_h,
            _ACROSS,
            2 * r_h,
            "handle",
            (-0.055 + _HALF_JAW_M, 0.055 - _HALF_JAW_M),
        ),
    )
    ridges = [
        (
            (-0.102, r_h * math.sin(a), r_h + r_h * math.cos(a)),
            (-0.012, r_h * math.sin(a), r_h + r_h * math.cos(a)),
        )
        for a in np.radians((-50.0, -25.0, 0.0, 25.0, 50.0))
    ]
    decals = (Decal(np.array(ridges), 0.0012, 0.35),)
    return ObjectModel("screwdriver", parts, grasps, 2 * r_h, decals)


def _wrench(color: RGB) -> ObjectModel:
    h = 0.006
    open_head = _arc_band(0.019, 0.0085, math.radians(-145), math.radians(145), center=(0.082, 0.0), sides=22)
    parts = (
        _vertical(_rect(-0.075, 0.066, -0.0065, 0.0065), 0.0, h, color, shiny=0.7, depth_loss=0.45),
        _vertical(open_head, 0.0, h, color, shiny=0.7, depth_loss=0.45),
        _vertical(
            _circle(0.016, 28, center=(-0.082, 0.0)),
            0.0,
            h,
            color,
            hole=_circle(0.0085, 12, center=(-0.082, 0.0), phase=math.pi / 12),
            shiny=0.7,
            depth_loss=0.45,
        ),
    )
    grasps = (
        GraspSpec(
            (0.0, 0.0, h / 2),
            h,
            _ACROSS,
            0.013,
            "shaft",
            (-0.082 + 0.016 + _HALF_JAW_M, 0.082 - 0.019 - _HALF_JAW_M),
        ),
    )
    return ObjectModel("wrench", parts, grasps, h)


def _screw(color: RGB) -> ObjectModel:
    r_head = 0.0052
    parts = (
        _lying_x(0.0025, -0.018, 0.022, color, axis_z_m=r_head, sides=8, shiny=0.6, depth_loss=0.45),
        _lying_x(r_head, -0.022, -0.018, color, sides=12, shiny=0.6, depth_loss=0.45),
    )
    grasps = (
        GraspSpec(
            (0.002, 0.0, r_head),
            r_head + 0.0025,
            _ACROSS,
            0.005,
            "shank",
            (-0.018 - 0.002 + _HALF_JAW_M, 0.022 - 0.002 - _HALF_JAW_M),
        ),
    )
    return ObjectModel("screw", parts, grasps, 2 * r_head)


def _calibration_square(color: RGB) -> ObjectModel:
    parts = (
        _vertical(_rect(-0.042, 0.042, -0.042, 0.042), 0.0, 0.0003, _rgb((245, 245, 242))),
        _vertical(_rect(-0.03, 0.03, -0.03, 0.03), 0.0003, 0.0006, color),
    )
    return ObjectModel("calibration_square", parts, (), 0.0006)


_DEFAULT_COLORS: dict[str, tuple[int, int, int]] = {
    "pen": (30, 70, 180),
    "ruler": (230, 232, 220),
    "hex_key": (40, 40, 44),
    "tape_roll": (200, 170, 110),
    "puck": (28, 28, 30),
    "nut": (172, 174, 180),
    "washer": (180, 182, 186),
    "bottle": (40, 150, 70),
    "mug": (220, 220, 215),
    "knife": (35, 30, 28),
    "scissors": (220, 90, 30),
    "screwdriver": (200, 40, 40),
    "wrench": (168, 170, 176),
    "screw": (165, 167, 172),
    "calibration_square": (15, 15, 15),
}


def build_object(
    kind: str, *, color_rgb: tuple[int, int, int] | None, lying: bool, scale: float
) -> ObjectModel:
    """The geometry and grasps of one ``kind`` in its object frame (m).

    Models are cached and shared: their arrays are read-only.
    """
    color = None if color_rgb is None else (int(color_rgb[0]), int(color_rgb[1]), int(color_rgb[2]))
    return _build_object(kind, color, bool(lying), float(scale))


def _freeze(model: ObjectModel) -> ObjectModel:
    for part in model.parts:
        for array in (part.outline, part.hole, part.T_object_from_part):
            if array is not None:
                array.setflags(write=False)
    for decal in model.decals:
        decal.segments_m.setflags(write=False)
    return model


@functools.lru_cache(maxsize=512)
def _build_object(
    kind: str, color_rgb: tuple[int, int, int] | None, lying: bool, scale: float
) -> ObjectModel:
    if kind not in _DEFAULT_COLORS:
        message = f"expected an object kind in {KINDS}, got {kind!r}; use one of those names"
        raise DatasetError(message)
    if not (math.isfinite(scale) and 0.1 <= scale <= 10.0):
        message = f"expected a scale in [0.1, 10], got {scale}; pass a plausible size factor"
        raise DatasetError(message)
    if lying and kind != "bottle":
        message = (
            f"expected lying=True only for a bottle, got kind {kind!r}; other kinds have one resting pose"
        )
        raise DatasetError(message)
    color = _rgb(color_rgb if color_rgb is not None else _DEFAULT_COLORS[kind])
    model = _bottle(color, lying=lying) if kind == "bottle" else _BUILDERS[kind](color)
    return _freeze(_scaled(model, scale))


_BUILDERS = {
    "pen": _pen,
    "ruler": _ruler,
    "hex_key": _hex_key,
    "tape_roll": _tape_roll,
    "puck": _puck,
    "nut": _nut,
    "washer": _washer,
    "mug": _mug,
    "knife": _knife,
    "scissors": _scissors,
    "screwdriver": _screwdriver,
    "wrench": _wrench,
    "screw": _screw,
    "calibration_square": _calibration_square,
}
