"""Named scene presets: object mixes and sensor settings drawn from a seed.

| preset | objects | table | sensor |
|---|---|---|---|
| ``isolated`` | 1-4 objects of any kind, ≥ 3 cm apart | any finish | noise 1, holes 0.05 |
| ``touching`` | 3-6 objects, each touching another | any finish | noise 1, holes 0.05 |
| ``stacked`` | 5-8 lying bottles of different colours (seed 002 Table 2's colours), a bundle with more bottles across it | black, plain or wood | noise 1, holes 0.15 |
| ``tools`` | 6-10 screws, nuts, washers, hex keys, wrenches of one colour, heaped | black, plain, mat | noise 1, holes 0.15 |
| ``bench-v1`` | frozen mix, below | | |

``bench-v1`` (frozen: benchmarks use it; changing anything here means a new name): per
seed, a scenario is drawn — isolated 30 %, touching 25 %, stacked 25 %, tools 20 % —
with that scenario's objects; the table finish is uniform over all six; lighting
uniform in [0.7, 1.3]; noise uniform in [0.6, 1.4]; ``hole_rate`` uniform in
[0.02, 0.12] for 75 % of the seeds and in [0.25, 0.45] for the other 25 %. Over seeds
0-23 the share of object pixels without depth (edges, occlusion shadows, holes, the
band) has median ≈ 0.25, minimum ≈ 0.08 and maximum ≈ 0.6: the worst frames miss
≥ 30 % like the real RealSense-class captures (35-40 % missing) do.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.datasets.shapes import KIND_CLASSES, build_object
from grasplog.datasets.spec import BACKGROUNDS, WORKSPACE_CENTER_M, Background, ObjectSpec, SceneSpec
from grasplog.errors import DatasetError
from grasplog.types import CameraMount

__all__ = ["BOTTLE_COLORS", "SCENE_PRESETS", "scene_spec"]

#: Seed 002 Table 2's bottle colours: green, red, blue, orange, light blue, yellow, purple, white.
BOTTLE_COLORS: tuple[tuple[int, int, int], ...] = (
    (40, 150, 70),
    (200, 40, 40),
    (40, 70, 190),
    (240, 130, 30),
    (110, 180, 230),
    (235, 210, 50),
    (130, 60, 160),
    (235, 235, 235),
)
_PALETTES: dict[str, tuple[tuple[int, int, int], ...]] = {
    "pen": ((30, 70, 180), (25, 25, 28), (190, 30, 35), (30, 140, 60)),
    "mug": ((225, 225, 220), (190, 40, 40), (40, 80, 170), (230, 200, 60), (30, 30, 32)),
    "scissors": ((220, 90, 30), (200, 35, 35), (40, 80, 180), (25, 25, 28), (40, 150, 70)),
    "screwdriver": ((200, 40, 40), (230, 190, 40), (40, 80, 180), (25, 25, 28)),
    "tape_roll": ((200, 170, 110), (150, 150, 150), (90, 140, 200), (60, 60, 62)),
    "knife": ((35, 30, 28), (100, 60, 30)),
    "bottle": BOTTLE_COLORS,
}
_TOOL_COLORS = ((172, 174, 180), (55, 55, 60), (200, 180, 95))
_TOOL_KINDS = ("screw", "nut", "washer", "hex_key", "wrench", "screw", "nut")
_GRASPABLE = tuple(KIND_CLASSES)
_AREA_X = (0.04, 0.36)
_AREA_Y = (0.04, 0.26)

Hull = npt.NDArray[np.float32]


def _hull(spec: ObjectSpec) -> Hull:
    """Convex footprint on the table (mm, for cv2.intersectConvexConvex)."""
    model = build_object(spec.kind, color_rgb=spec.color_rgb, lying=spec.lying, scale=spec.scale)
    c, s = math.cos(spec.yaw_rad), math.sin(spec.yaw_rad)
    pts = []
    for part in model.parts:
        T = part.T_object_from_part
        for z in (part.z0, part.z1):
            local = np.concatenate([part.outline, np.full((len(part.outline), 1), z)], axis=1)
            obj = local @ T[:3, :3].T + T[:3, 3]
            pts.append(obj[:, :2])
    xy = np.concatenate(pts)
    world = np.stack([c * xy[:, 0] - s * xy[:, 1] + spec.x_m, s * xy[:, 0] + c * xy[:, 1] + spec.y_m], axis=1)
    return np.asarray(cv2.convexHull((world * 1000.0).astype(np.float32)), dtype=np.float32)


def _overlaps(hull: Hull, others: list[Hull], *, gap_mm: float = 0.0) -> bool:
    if gap_mm > 0:
        center = hull.reshape(-1, 2).mean(axis=0)
        pts = hull.reshape(-1, 2)
        radial = pts - center
        norm = np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-6)
        hull = np.asarray(cv2.convexHull((pts + radial / norm * gap_mm).astype(np.float32)), dtype=np.float32)
    for other in others:
        area, _ = cv2.intersectConvexConvex(hull, other)
        if area > 0.5:
            return True
    return False


def _random_object(rng: np.random.Generator, kind: str, x_m: float, y_m: float) -> ObjectSpec:
    palette = _PALETTES.get(kind)
    color = palette[int(rng.integers(len(palette)))] if palette else None
    lying = kind == "bottle" and bool(rng.random() < 0.5)
    return ObjectSpec(
        kind=kind,
        x_m=x_m,
        y_m=y_m,
        yaw_rad=float(rng.uniform(-math.pi, math.pi)),
        color_rgb=color,
        lying=lying,
        scale=float(rng.uniform(0.92, 1.08)),
    )


def _with_xy(spec: ObjectSpec, x_m: float, y_m: float) -> ObjectSpec:
    return ObjectSpec(spec.kind, x_m, y_m, spec.yaw_rad, spec.z_m, spec.color_rgb, spec.lying, spec.scale)


def _isolated(rng: np.random.Generator, n: int | None) -> list[ObjectSpec]:
    count = int(n if n is not None else rng.integers(1, 5))
    placed: list[ObjectSpec] = []
    hulls: list[Hull] = []
    for _ in range(count):
        kind = _GRASPABLE[int(rng.integers(len(_GRASPABLE)))]
        candidate = _random_object(rng, kind, 0.0, 0.0)
        for attempt in range(300):
            gap = 30.0 if attempt < 200 else 10.0
            x, y = rng.uniform(*_AREA_X), rng.uniform(*_AREA_Y)
            spec = _with_xy(candidate, float(x), float(y))
            hull = _hull(spec)
            if not _overlaps(hull, hulls, gap_mm=gap):
                placed.append(spec)
                hulls.append(hull)
                break
    return placed


def _touch(
    spec: ObjectSpec, anchor_xy: tuple[float, float], direction: float, hulls: list[Hull]
) -> ObjectSpec | None:
    """Slide ``spec`` from ``anchor_xy`` along ``direction`` until it just clears ``hulls``."""
    lo, hi = 0.0, 0.35
    dx, dy = math.cos(direction), math.sin(direction)

    def at(d: float) -> ObjectSpec:
        return _with_xy(spec, anchor_xy[0] + d * dx, anchor_xy[1] + d * dy)

    if _overlaps(_hull(at(hi)), hulls):
        return None
    for _ in range(16):
        mid = (lo + hi) / 2
        if _overlaps(_hull(at(mid)), hulls):
            lo = mid
        else:
            hi = mid
    return at(hi + 0.0005)


def _in_area(spec: ObjectSpec, margin_m: float = 0.03) -> bool:
    return (_AREA_X[0] - margin_m <= spec.x_m <= _AREA_X[1] + margin_m) and (
        _AREA_Y[0] - margin_m <= spec.y_m <= _AREA_Y[1] + margin_m
    )


def _touching(rng: np.random.Generator, n: int | None) -> list[ObjectSpec]:
    count = int(n if n is not None else rng.integers(3, 7))
    cx, cy = WORKSPACE_CENTER_M
    first_kind = _GRASPABLE[int(rng.integers(len(_GRASPABLE)))]
    placed = [
        _random_object(
            rng, first_kind, cx + float(rng.uniform(-0.04, 0.04)), cy + float(rng.uniform(-0.03, 0.03))
        )
    ]
    hulls = [_hull(placed[0])]
    for _ in range(count - 1):
        kind = _GRASPABLE[int(rng.integers(len(_GRASPABLE)))]
        for _attempt in range(40):
            anchor = placed[int(rng.integers(len(placed)))]
            candidate = _random_object(rng, kind, anchor.x_m, anchor.y_m)
            spec = _touch(candidate, (anchor.x_m, anchor.y_m), float(rng.uniform(0, 2 * math.pi)), hulls)
            if spec is not None and _in_area(spec):
                placed.append(spec)
                hulls.append(_hull(spec))
                break
    return placed


def _stacked(rng: np.random.Generator, n: int | None) -> list[ObjectSpec]:
    count = int(n if n is not None else rng.integers(5, 9))
    order = rng.permutation(len(BOTTLE_COLORS))
    colors = [BOTTLE_COLORS[order[i % len(order)]] for i in range(count)]
    cx, cy = WORKSPACE_CENTER_M
    cx += float(rng.uniform(-0.03, 0.03))
    cy += float(rng.uniform(-0.02, 0.02))
    base_yaw = float(rng.uniform(-math.pi, math.pi))
    n_bottom = max(1, math.ceil(count * 0.6))
    placed: list[ObjectSpec] = []
    hulls: list[Hull] = []
    across = base_yaw + math.pi / 2
    for i in range(n_bottom):
        yaw = base_yaw + float(rng.uniform(-0.35, 0.35)) + (math.pi if rng.random() < 0.5 else 0.0)
        spec = ObjectSpec("bottle", cx, cy, yaw, None, colors[i], True, float(rng.uniform(0.95, 1.05)))
        if placed:
            side = 1.0 if i % 2 else -1.0
            shift = float(rng.uniform(-0.04, 0.04))
            start = (cx + shift * math.cos(base_yaw), cy + shift * math.sin(base_yaw))
            touched = _touch(spec, start, across if side > 0 else across + math.pi, hulls)
            if touched is None:
                continue
            spec = touched
        placed.append(spec)
        hulls.append(_hull(spec))
    for i in range(n_bottom, count):
        yaw = across + float(rng.uniform(-0.6, 0.6))
        ref = placed[int(rng.integers(len(placed)))]
        x = (ref.x_m + cx) / 2 + float(rng.uniform(-0.03, 0.03))
        y = (ref.y_m + cy) / 2 + float(rng.uniform(-0.03, 0.03))
        placed.append(ObjectSpec("bottle", x, y, yaw, None, colors[i], True, float(rng.uniform(0.95, 1.05))))
    return placed


def _tools(rng: np.random.Generator, n: int | None) -> list[ObjectSpec]:
    count = int(n if n is not None else rng.integers(6, 11))
    color = _TOOL_COLORS[int(rng.integers(len(_TOOL_COLORS)))]
    cx, cy = WORKSPACE_CENTER_M
    cx += float(rng.uniform(-0.04, 0.04))
    cy += float(rng.uniform(-0.03, 0.03))
    placed = []
    kinds = sorted(
        (_TOOL_KINDS[int(rng.integers(len(_TOOL_KINDS)))] for _ in range(count)), key=lambda k: k != "wrench"
    )
    for kind in kinds:
        r = float(rng.uniform(0.0, 0.065))
        a = float(rng.uniform(0, 2 * math.pi))
        placed.append(
            ObjectSpec(
                kind,
                cx + r * math.cos(a),
                cy + r * math.sin(a),
                float(rng.uniform(-math.pi, math.pi)),
                None,
                color,
                False,
                float(rng.uniform(0.9, 1.15)),
            )
        )
    return placed


_Builder = Callable[[np.random.Generator, int | None], list[ObjectSpec]]
_SCENARIOS: dict[str, tuple[_Builder, tuple[Background, ...], float]] = {
    "isolated": (_isolated, BACKGROUNDS, 0.05),
    "touching": (_touching, BACKGROUNDS, 0.05),
    "stacked": (_stacked, ("black", "black", "plain", "wood"), 0.15),
    "tools": (_tools, ("black", "plain", "mat"), 0.15),
}
#: Names accepted by ``make_scene(preset=...)``.
SCENE_PRESETS: tuple[str, ...] = ("isolated", "touching", "stacked", "tools", "bench-v1")
_PRESET_STREAM = {"isolated": 11, "touching": 12, "stacked": 13, "tools": 14, "bench-v1": 15}


def scene_spec(
    preset: str,
    *,
    seed: int,
    n_objects: int | None = None,
    width: int = 640,
    height: int = 480,
    camera: str = "d435",
    mount: CameraMount = "fixed",
) -> SceneSpec:
    """The :class:`SceneSpec` of a named preset for ``seed``."""
    if preset not in SCENE_PRESETS:
        message = f"expected a scene preset in {SCENE_PRESETS}, got {preset!r}; use one of those names"
        raise DatasetError(message)
    if n_objects is not None and not 0 <= n_objects <= 40:
        message = f"expected n_objects in [0, 40], got {n_objects}; pass a smaller count or None"
        raise DatasetError(message)
    rng = np.random.default_rng([seed, _PRESET_STREAM[preset]])
    if preset == "bench-v1":
        scenario = str(rng.choice(["isolated", "touching", "stacked", "tools"], p=[0.30, 0.25, 0.25, 0.20]))
        builder = _SCENARIOS[scenario][0]
        background: Background = BACKGROUNDS[int(rng.integers(len(BACKGROUNDS)))]
        lighting = float(rng.uniform(0.7, 1.3))
        noise = float(rng.uniform(0.6, 1.4))
        hole_rate = float(rng.uniform(0.02, 0.12)) if rng.random() < 0.75 else float(rng.uniform(0.25, 0.45))
    else:
        builder, backgrounds, hole_rate = _SCENARIOS[preset]
        background = backgrounds[int(rng.integers(len(backgrounds)))]
        lighting = float(rng.uniform(0.85, 1.15))
        noise = 1.0
    objects = builder(rng, n_objects)
    return SceneSpec(
        objects=tuple(objects),
        camera=camera,
        width=width,
        height=height,
        mount=mount,
        background=background,
        lighting=lighting,
        noise=noise,
        hole_rate=hole_rate,
        seed=seed,
    )
