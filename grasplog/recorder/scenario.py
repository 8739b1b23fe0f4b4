"""The demo scenario: both seed papers' experiments on the synthetic cell, as one script.

1. **calibration** (seed 000 §III.A): the 6 cm calibration square at 4 placements. The
   first (the *reference*) lies with its corner on the world origin, edges along the
   world axes; its 4 corners and 2 edge midpoints are *marked* pixels with known world
   positions (the 6-point PnP of seed 000). At every placement 3 points of the square
   are *touched* by the arm: ``/events`` ``touch_point`` with the pixel and the measured
   base-frame position (the truth plus a small seeded measurement error).
2. **objects** (seed 000 §III.B-C): 8 objects, two per category, each alone at 3
   placements.
3. **stack** (seed 002 §3.3): bottles of several colours piled up, cleared nearest-first:
   after each simulated grasp the record loop removes the grasped object.

Everything is derived from ``seed``: positions, yaws, backgrounds, measurement errors.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np

from grasplog.errors import InputError
from grasplog.pipeline import geometry as g
from grasplog.types import CameraIntrinsics, CameraMount, FloatArray, Matrix4

if TYPE_CHECKING:
    from grasplog.datasets.spec import Background, ObjectSpec, SceneSpec

__all__ = [
    "CALIBRATION_SQUARE_HEIGHT_M",
    "CALIBRATION_SQUARE_SIDE_M",
    "OBJECT_KINDS",
    "PARTS",
    "Part",
    "Placement",
    "Scenario",
    "demo_scenario",
    "marked_points_world",
    "square_points_world",
]

Part = Literal["calibration", "objects", "stack"]
PARTS: Final[tuple[Part, ...]] = ("calibration", "objects", "stack")

#: Side of the calibration square's dark face (m) and its top surface height (m).
CALIBRATION_SQUARE_SIDE_M: Final = 0.06
CALIBRATION_SQUARE_HEIGHT_M: Final = 0.0006

#: Two objects per category (seed 000 §III.B): long, circle, columnar, blade.
OBJECT_KINDS: Final = ("pen", "ruler", "tape_roll", "puck", "bottle", "mug", "scissors", "knife")

_STACK_COLORS: Final = ((200, 40, 40), (40, 150, 70), (40, 80, 200), (230, 190, 40), (150, 60, 170))
#: Stack bottles are 0.8× the synthetic bottle (53 mm across), inside the 80 mm gripper.
_STACK_BOTTLE_SCALE: Final = 0.8
_BACKGROUNDS: Final[tuple[Background, ...]] = ("wood", "plain", "mat", "cloth")

#: Observe poses (rad) for an eye-in-hand camera, found by a seeded search over joint
#: space for the widest view of the table that still holds the reference square (camera
#: within 25° of straight down, 0.3-0.4 m above the table).
_OBSERVE_Q: Final[dict[str, tuple[float, ...]]] = {
    "open_manipulator_p": (0.167, -0.22, -0.017, 0.0, 1.368, -0.949),
}


@dataclass(frozen=True, slots=True, eq=False)
class Placement:
    """One placement: objects on the table and what the operator does with them.

    Attributes:
        placement_id: Number in ``/events`` (0-based, in scenario order).
        part: Which experiment it belongs to.
        objects: :class:`grasplog.datasets.spec.ObjectSpec` placements.
        background: Table finish.
        touch_points_world_m: Points the arm touches (world, m; calibration only).
        marked_points_world_m: Points whose pixels are marked for PnP (reference only).
        grasp: Whether the arm executes the pipeline's grasp after the frames.
        rounds: For the stack: how many look-and-grasp rounds clear it (0 = one look).
    """

    placement_id: int
    part: Part
    objects: tuple[ObjectSpec, ...]
    background: Background = "wood"
    touch_points_world_m: tuple[tuple[float, float, float], ...] = ()
    marked_points_world_m: tuple[tuple[float, float, float], ...] = ()
    grasp: bool = False
    rounds: int = 0

    @property
    def reference(self) -> bool:
        return bool(self.marked_points_world_m)

    def description(self) -> str:
        """The JSON text of the ``placement_start`` event (what a calibrator needs)."""
        info: dict[str, Any] = {"part": self.part, "objects": [o.kind for o in self.objects]}
        if self.part == "calibration":
            info |= {
                "object": "calibration_square",
                "side_m": CALIBRATION_SQUARE_SIDE_M,
                "height_m": CALIBRATION_SQUARE_HEIGHT_M,
                "reference": self.reference,
            }
        return json.dumps(info, sort_keys=True)


@dataclass(frozen=True, slots=True, eq=False)
class Scenario:
    """A complete scripted session of the synthetic cell.

    Attributes:
        seed: Seed everything was derived from.
        width, height: Colour resolution (px).
        fps: Frame rate within a placement (Hz).
        frames_per_placement: Frames taken of each placement.
        arm: Robot model name.
        mount: ``fixed`` (seed 000) or ``hand`` (seed 002).
        camera: Camera preset name.
        T_base_from_world: Table frame in the arm base.
        T_world_from_camera: Fixed camera pose (None for a hand camera).
        T_tool0_from_camera: Hand-eye transform (None for a fixed camera).
        observe_q: Arm pose (rad) while frames are taken.
        touch_sigma_m: Measurement error of a touched point (m, per axis).
        click_sigma_px: Error of a marked or touched pixel (px, per axis).
        placement_gap_s: Time between placements (s), the arm idle.
        placements: The script.
    """

    seed: int
    width: int
    height: int
    fps: float
    frames_per_placement: int
    arm: str
    mount: CameraMount
    camera: str
    T_base_from_world: Matrix4
    T_world_from_camera: Matrix4 | None
    T_tool0_from_camera: Matrix4 | None
    observe_q: tuple[float, ...]
    placements: tuple[Placement, ...] = field(default=())
    touch_sigma_m: float = 0.001
    click_sigma_px: float = 0.25
    placement_gap_s: float = 0.5

    def scene_spec(
        self,
        placement: Placement,
        *,
        T_world_from_camera: Matrix4,
        objects: Sequence[ObjectSpec] | None = None,
    ) -> SceneSpec:
        """The :class:`SceneSpec` of ``placement`` seen from ``T_world_from_camera``."""
        from grasplog.datasets.spec import SceneSpec

        return SceneSpec(
            objects=tuple(placement.objects if objects is None else objects),
            camera=self.camera,
            width=self.width,
            height=self.height,
            mount=self.mount,
            T_world_from_camera=T_world_from_camera,
            T_base_from_world=self.T_base_from_world,
            background=placement.background,
            seed=_mix(self.seed, 7, placement.placement_id),
        )

    def rng(self, *keys: int) -> np.random.Generator:
        """A generator derived from the scenario seed and ``keys`` (no global state)."""
        return np.random.default_rng([self.seed & 0xFFFFFFFF, *keys])

    def measured_touch_base_m(
        self, placement_id: int, point_id: int, point_world_m: Sequence[float]
    ) -> FloatArray:
        """The arm's measured position of a touched point (truth + seeded error, m)."""
        truth = g.transform_points(self.T_base_from_world, np.asarray(point_world_m, dtype=np.float64))[0]
        noise = self.rng(11, placement_id, point_id).normal(scale=self.touch_sigma_m, size=3)
        out: FloatArray = truth + noise
        return out

    def clicked_pixel(
        self,
        placement_id: int,
        point_id: int,
        point_world_m: Sequence[float],
        *,
        T_world_from_camera: Matrix4,
        intrinsics: CameraIntrinsics,
    ) -> FloatArray:
        """The pixel an operator marks for a world point (projection + seeded error, px)."""
        p_cam = g.transform_points(
            g.invert_transform(T_world_from_camera), np.asarray(point_world_m, dtype=np.float64)
        )
        uv = g.project(p_cam, intrinsics)[0]
        noise = self.rng(13, placement_id, point_id).normal(scale=self.click_sigma_px, size=2)
        out: FloatArray = uv + noise
        return out

    @property
    def frame_count(self) -> int:
        """Frames of the script, counting each stack round as a placement."""
        looks = sum(max(1, p.rounds) for p in self.placements)
        return looks * self.frames_per_placement


def _tuples(points: FloatArray) -> tuple[tuple[float, float, float], ...]:
    return tuple((float(p[0]), float(p[1]), float(p[2])) for p in points)


def _mix(*keys: int) -> int:
    return int(np.random.default_rng([k & 0xFFFFFFFF for k in keys]).integers(0, 2**31 - 1))


def square_points_world(
    *, center_m: tuple[float, float], yaw_rad: float, side_m: float = CALIBRATION_SQUARE_SIDE_M
) -> FloatArray:
    """The square's 4 corners, 2 edge midpoints and centre on its top face (7×3, world m).

    Order: corners counter-clockwise from (-s/2, -s/2) in the square's frame, then the
    midpoints of its first two edges, then the centre.
    """
    h = side_m / 2
    local = np.array([[-h, -h], [h, -h], [h, h], [-h, h], [0.0, -h], [h, 0.0], [0.0, 0.0]])
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    xy = local @ np.array([[c, -s], [s, c]]).T + np.asarray(center_m)
    out: FloatArray = np.column_stack([xy, np.full(len(xy), CALIBRATION_SQUARE_HEIGHT_M)])
    return out


def marked_points_world() -> FloatArray:
    """The reference square's 6 PnP points (corners, two midpoints; world m)."""
    half = CALIBRATION_SQUARE_SIDE_M / 2
    out: FloatArray = square_points_world(center_m=(half, half), yaw_rad=0.0)[:6]
    return out


@functools.cache
def _hand_camera(arm: str) -> tuple[tuple[float, ...], Matrix4]:
    """Observe pose and hand-eye transform of an eye-in-hand camera on ``arm``."""
    from grasplog.datasets.spec import (
        WORKSPACE_CENTER_M,
        default_T_base_from_world,
        default_T_tool0_from_camera,
        look_at,
    )
    from grasplog.pipeline.kinematics import load_robot

    T_tc = default_T_tool0_from_camera()
    if arm in _OBSERVE_Q:
        return _OBSERVE_Q[arm], T_tc
    robot = load_robot(arm)
    cx, cy = WORKSPACE_CENTER_M
    for height in (0.45, 0.40, 0.35, 0.30):
        T_wc = look_at(eye_m=(cx, cy, height), target_m=(cx, cy, 0.0))
        target = default_T_base_from_world() @ T_wc @ g.invert_transform(T_tc)
        result = robot.ik(target, frame="tool0", max_iterations=300)
        if result.converged:
            return result.q, T_tc
    msg = f"no observe pose of {arm} puts a hand camera above the table; use --camera-mount fixed"
    raise InputError(msg)


def _visible(
    points_world: FloatArray, T_world_from_camera: Matrix4, intrinsics: CameraIntrinsics, margin_px: float
) -> bool:
    p_cam = g.transform_points(g.invert_transform(T_world_from_camera), points_world)
    uv = g.project(p_cam, intrinsics)
    ok = (
        (p_cam[:, 2] > 0)
        & (uv[:, 0] > margin_px)
        & (uv[:, 0] < intrinsics.width - 1 - margin_px)
        & (uv[:, 1] > margin_px)
        & (uv[:, 1] < intrinsics.height - 1 - margin_px)
    )
    return bool(ok.all())


def demo_scenario(
    *,
    seed: int,
    width: int = 640,
    height: int = 480,
    fps: float = 15.0,
    frames_per_placement: int = 3,
    arm: str = "tm5_900",
    mount: CameraMount = "fixed",
    parts: Sequence[Part] = PARTS,
    camera: str = "d435",
    stack_size: int = 4,
) -> Scenario:
    """The scenario of ``grasplog record --demo``; tests and goldens run smaller ones.

    Args:
        seed: Every random choice derives from it.
        width, height: Colour resolution (px).
        fps: Frame rate within a placement (Hz).
        frames_per_placement: Frames of each placement (and of each stack round).
        arm: ``tm5_900``, ``tm5_700`` or ``open_manipulator_p``.
        mount: ``fixed`` camera beside the arm (seed 000) or ``hand`` (seed 002).
        parts: Which experiments to include, in scenario order.
        camera: Camera preset.
        stack_size: Bottles in the pile.
    """
    from grasplog.datasets.camera import CAMERA_PRESETS
    from grasplog.datasets.spec import ObjectSpec, default_T_base_from_world, default_T_world_from_camera
    from grasplog.pipeline.kinematics import load_robot

    unknown = [p for p in parts if p not in PARTS]
    if unknown or not parts:
        msg = f"scenario parts must be a non-empty selection of {', '.join(PARTS)}, got {list(parts)}"
        raise InputError(msg)
    if frames_per_placement < 1 or not (math.isfinite(fps) and fps > 0):
        msg = f"a scenario needs frames_per_placement >= 1 and fps > 0, got {frames_per_placement} and {fps}"
        raise InputError(msg)
    if camera not in CAMERA_PRESETS:
        msg = f"unknown camera preset {camera!r}; presets: {', '.join(sorted(CAMERA_PRESETS))}"
        raise InputError(msg)
    robot = load_robot(arm)
    T_bw = default_T_base_from_world()
    if mount == "hand":
        observe_q, T_tc = _hand_camera(arm)
        T_wc = g.invert_transform(T_bw) @ robot.fk(observe_q, frame="tool0") @ T_tc
        T_world_from_camera: Matrix4 | None = None
        T_tool0_from_camera: Matrix4 | None = T_tc
    else:
        observe_q = robot.home_rad
        T_wc = default_T_world_from_camera("fixed")
        T_world_from_camera, T_tool0_from_camera = T_wc, None
    intr = (
        CAMERA_PRESETS[camera].scaled(width, height).color.intrinsics(frame_id="camera_color_optical_frame")
    )

    base = Scenario(
        seed=seed,
        width=width,
        height=height,
        fps=fps,
        frames_per_placement=frames_per_placement,
        arm=arm,
        mount=mount,
        camera=camera,
        T_base_from_world=T_bw,
        T_world_from_camera=T_world_from_camera,
        T_tool0_from_camera=T_tool0_from_camera,
        observe_q=tuple(float(v) for v in observe_q),
    )

    def sample_xy(rng: np.random.Generator, radius_m: float) -> tuple[float, float]:
        for _ in range(200):
            x, y = float(rng.uniform(0.04, 0.36)), float(rng.uniform(0.03, 0.27))
            ring = np.array(
                [
                    [x + radius_m * math.cos(a), y + radius_m * math.sin(a), 0.0]
                    for a in np.linspace(0, 2 * math.pi, 8)
                ]
            )
            if _visible(ring, T_wc, intr, margin_px=0.08 * width):
                return x, y
        msg = f"the camera of this scenario sees no room for a {2 * radius_m:.2f} m object on the table"
        raise InputError(msg)

    placements: list[Placement] = []
    rng = base.rng(3)
    for part in parts:
        if part == "calibration":
            for k in range(4):
                pid = len(placements)
                if k == 0:
                    center, yaw = (CALIBRATION_SQUARE_SIDE_M / 2, CALIBRATION_SQUARE_SIDE_M / 2), 0.0
                else:
                    center, yaw = sample_xy(rng, 0.06), float(rng.uniform(-math.pi / 4, math.pi / 4))
                pts = square_points_world(center_m=center, yaw_rad=yaw)
                chosen = rng.choice(7, size=3, replace=False)
                touched = _tuples(pts[sorted(chosen.tolist())])
                placements.append(
                    Placement(
                        placement_id=pid,
                        part="calibration",
                        objects=(ObjectSpec("calibration_square", center[0], center[1], yaw),),
                        background=_BACKGROUNDS[int(rng.integers(len(_BACKGROUNDS)))],
                        touch_points_world_m=touched,
                        marked_points_world_m=_tuples(marked_points_world()) if k == 0 else (),
                    )
                )
        elif part == "objects":
            for kind in OBJECT_KINDS:
                for _ in range(3):
                    x, y = sample_xy(rng, 0.09)
                    placements.append(
                        Placement(
                            placement_id=len(placements),
                            part="objects",
                            objects=(ObjectSpec(kind, x, y, float(rng.uniform(-math.pi, math.pi))),),
                            background=_BACKGROUNDS[int(rng.integers(len(_BACKGROUNDS)))],
                            grasp=True,
                        )
                    )
        else:
            x, y = sample_xy(rng, 0.12)
            pile = []
            for i in range(stack_size):
                # Alternate layers: bottles side by side, the next layer across them.
                layer, slot = divmod(i, 2)
                yaw = float(rng.uniform(-0.15, 0.15)) + (math.pi / 2 if layer % 2 else 0.0)
                offset = (slot - 0.5) * 0.06 if stack_size - layer * 2 > 1 else 0.0
                dx, dy = (offset, 0.0) if layer % 2 else (0.0, offset)
                pile.append(
                    ObjectSpec(
                        "bottle",
                        x + dx + float(rng.normal(scale=0.004)),
                        y + dy + float(rng.normal(scale=0.004)),
                        yaw,
                        color_rgb=_STACK_COLORS[i % len(_STACK_COLORS)],
                        lying=True,
                        scale=_STACK_BOTTLE_SCALE,
                    )
                )
            placements.append(
                Placement(
                    placement_id=len(placements),
                    part="stack",
                    objects=tuple(pile),
                    background="black",
                    grasp=True,
                    rounds=stack_size,
                )
            )
    return replace(base, placements=tuple(placements))
