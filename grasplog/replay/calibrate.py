"""``grasplog calibrate``: camera → world → base from a session's calibration placements.

Seed 000 §III.A: a 6 cm calibration square lies with its corner on the world origin
(the *reference* placement); 6 of its points are marked in the image and PnP gives the
camera pose in the world (eqs. 17-27). The square is then placed at 4 positions and the
arm touches 3 points of each: every ``touch_point`` event holds the pixel and the
measured base-frame position. Pixel → world (the ray meets the square's top face) and
the measured positions give world → base, as seed 000's planar map (eq. 28) and as a
full SE(3) fit; their residuals are the per-point errors (mm) the paper tabulates.

Event protocol (written by :mod:`grasplog.recorder.live`): ``placement_start`` text is
JSON with ``part``, and for the square ``side_m``, ``height_m`` and ``reference``;
``touch_point`` text is JSON ``{"role": "marked", "world_m": [x, y, z]}`` (a PnP point)
or ``{"role": "touched"}`` with ``position_base_m`` measured.

The square's corners are also detected in the reference placement's colour frames
(sub-pixel, seeded by the marked points' PnP) and, when found, replace the marked
corners in the final PnP. An eye-in-hand session (seed 002 eqs. 23-27) is solved with
the arm's joint state at the placements: ``T_tool0_from_camera = FK(q)⁻¹ · T_base_from_world
· T_world_from_camera``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from grasplog import topics
from grasplog.errors import CalibrationError, GrasplogError
from grasplog.pipeline import geometry as g
from grasplog.replay.calibrate_fit import detect_square_corners, pixels_to_world, refine_jointly
from grasplog.types import ArmState, CameraCalibration, ColorImage, Event, Matrix4

__all__ = ["CalibrationReport", "PointError", "calibrate_session", "detect_square_corners"]


@dataclass(frozen=True, slots=True)
class PointError:
    """One touched point: where the pipeline puts it and where the arm measured it.

    Attributes:
        placement_id, point_id: The touch point's event ids.
        pixel_uv: The marked pixel (px).
        world_m: The pixel mapped onto the square's top face (world, m).
        measured_base_m: The arm's measured touch position (base, m).
        planar_base_m: Predicted by the planar map (seed 000 eq. 28).
        se3_base_m: Predicted by the SE(3) fit.
    """

    placement_id: int
    point_id: int
    pixel_uv: tuple[float, float]
    world_m: tuple[float, float, float]
    measured_base_m: tuple[float, float, float]
    planar_base_m: tuple[float, float, float]
    se3_base_m: tuple[float, float, float]

    @property
    def planar_error_mm(self) -> float:
        """Planar (x, y) distance between the planar-map prediction and the measurement (mm)."""
        return 1000.0 * math.dist(self.planar_base_m[:2], self.measured_base_m[:2])

    @property
    def se3_error_mm(self) -> float:
        """3-D distance between the SE(3) prediction and the measurement (mm)."""
        return 1000.0 * math.dist(self.se3_base_m, self.measured_base_m)


@dataclass(frozen=True, slots=True, eq=False)
class CalibrationReport:
    """The solved transforms, their residuals and, when recorded, their difference from the session's.

    Attributes:
        session: The session file.
        calibration: The session's calibration with the solved extrinsics.
        pnp_method: Solver used.
        pnp_source: ``detected corners + marked midpoints`` or ``marked points``.
        pnp_errors_px: Reprojection error of each PnP point (px).
        planar: The fitted planar map (seed 000 eq. 28).
        se3_errors_m: Residuals of the SE(3) fit (m), point order as ``points``.
        points: Per touched point errors.
        recorded: Difference from the extrinsics recorded in the session,
            ``{name: {"translation_mm", "rotation_deg"}}`` (empty when it had none).
        observe_q: Arm joint positions at the placements (eye-in-hand), else ().
        corner_offset_px: Mean distance between the detected and the marked corners (px;
            NaN when not detected).
        arm: Robot model name (for the eye-in-hand chain).
        refined_errors_mm: Per touched point, the 3-D error of the jointly refined
            solution (mm; empty without refinement), point order as ``points``.
    """

    session: str
    calibration: CameraCalibration
    pnp_method: str
    pnp_source: str
    pnp_errors_px: tuple[float, ...]
    planar: g.PlanarMap
    points: tuple[PointError, ...]
    recorded: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    observe_q: tuple[float, ...] = ()
    corner_offset_px: float = math.nan
    refined_errors_mm: tuple[float, ...] = ()
    arm: str = ""

    @property
    def pnp_rms_px(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.pnp_errors_px)))) if self.pnp_errors_px else math.nan

    def _rms(self, values: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(values)))) if values else math.nan

    @property
    def planar_rms_mm(self) -> float:
        return self._rms([p.planar_error_mm for p in self.points])

    @property
    def se3_rms_mm(self) -> float:
        return self._rms([p.se3_error_mm for p in self.points])

    @property
    def refined_rms_mm(self) -> float:
        return self._rms(list(self.refined_errors_mm))

    def summary(self) -> str:
        """A table for the terminal: PnP, per-point errors, differences from the recording."""
        c = self.calibration
        lines = [
            f"calibration of {self.session} ({'eye-in-hand' if c.mount == 'hand' else 'eye-to-hand'})",
            f"camera → world: PnP ({self.pnp_method}) on {len(self.pnp_errors_px)} {self.pnp_source}, "
            f"reprojection RMS {self.pnp_rms_px:.3f} px, max {max(self.pnp_errors_px, default=math.nan):.3f} px",
            f"square corners detected {self.corner_offset_px:.2f} px (mean) from the marked ones",
            f"world → base: {len(self.points)} touched points; planar map (seed 000 eq. 28) RMS "
            f"{self.planar_rms_mm:.2f} mm, SE(3) RMS {self.se3_rms_mm:.2f} mm"
            + (
                f"; refined jointly over all points: RMS {self.refined_rms_mm:.2f} mm (the solution)"
                if self.refined_errors_mm
                else ""
            ),
            "",
            f"{'placement':>9} {'point':>5} {'u px':>8} {'v px':>8} {'x base mm':>10} {'y base mm':>10} {'z base mm':>10} "
            f"{'planar mm':>9} {'SE(3) mm':>9}",
        ]
        for p in self.points:
            x, y, z = (1000.0 * v for v in p.measured_base_m)
            lines.append(
                f"{p.placement_id:>9} {p.point_id:>5} {p.pixel_uv[0]:>8.2f} {p.pixel_uv[1]:>8.2f} {x:>10.1f} {y:>10.1f} "
                f"{z:>10.1f} {p.planar_error_mm:>9.2f} {p.se3_error_mm:>9.2f}"
            )
        by_placement: dict[int, list[float]] = {}
        for p in self.points:
            by_placement.setdefault(p.placement_id, []).append(p.se3_error_mm)
        lines.append("")
        lines.append(
            "mean SE(3) error per placement (mm): "
            + ", ".join(f"{pid}: {np.mean(v):.2f}" for pid, v in sorted(by_placement.items()))
        )
        for name, diff in self.recorded.items():
            lines.append(f"vs recorded {name}: {diff['translation_mm']:.2f} mm, {diff['rotation_deg']:.3f}°")
        return "\n".join(lines)

    def T_base_from_camera(self) -> Matrix4:  # noqa: N802
        """Camera → base of the solution (eye-in-hand: at the placements' observe pose)."""
        c = self.calibration
        assert c.T_base_from_world is not None
        if c.mount == "hand":
            from grasplog.pipeline.kinematics import load_robot

            assert c.T_tool0_from_camera is not None
            return np.asarray(load_robot(self.arm).fk(self.observe_q, frame="tool0")) @ c.T_tool0_from_camera
        assert c.T_world_from_camera is not None
        out: Matrix4 = c.T_base_from_world @ c.T_world_from_camera
        return out

    def camera_json(self) -> dict[str, Any]:
        """A CAMERA.json (``grasplog plan --camera``) with the solved ``T_base_from_camera``."""
        c = self.calibration
        k = c.color
        return {
            "width": k.width,
            "height": k.height,
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "depth_scale_m": c.depth_scale_m,
            "distortion": list(k.distortion),
            "color_to_depth": np.asarray(c.color_to_depth).tolist(),
            "T_base_from_camera": self.T_base_from_camera().tolist(),
        }

    def to_dict(self) -> dict[str, Any]:
        """CALIB.json: the solved transforms, the fits, every point's errors, and under
        ``camera`` a CAMERA.json that ``grasplog plan --camera`` reads."""
        c = self.calibration

        def mat(m: Matrix4 | None) -> list[list[float]] | None:
            return None if m is None else np.asarray(m, dtype=np.float64).tolist()

        return {
            "session": self.session,
            "camera": self.camera_json(),
            "mount": c.mount,
            "arm": self.arm,
            "observe_q_rad": list(self.observe_q) or None,
            "T_world_from_camera": mat(c.T_world_from_camera),
            "T_base_from_world": mat(c.T_base_from_world),
            "T_tool0_from_camera": mat(c.T_tool0_from_camera),
            "planar_map": {
                "R": self.planar.R.tolist(),
                "T_m": self.planar.T_m.tolist(),
                "z_offset_m": self.planar.z_offset_m,
            },
            "pnp": {
                "method": self.pnp_method,
                "source": self.pnp_source,
                "errors_px": list(self.pnp_errors_px),
                "rms_px": self.pnp_rms_px,
                "corner_offset_px": None if math.isnan(self.corner_offset_px) else self.corner_offset_px,
            },
            "rms_mm": {
                "planar": self.planar_rms_mm,
                "se3": self.se3_rms_mm,
                "refined": self.refined_rms_mm if self.refined_errors_mm else None,
            },
            "points": [
                {
                    "placement_id": p.placement_id,
                    "point_id": p.point_id,
                    "pixel_uv": list(p.pixel_uv),
                    "world_m": list(p.world_m),
                    "measured_base_m": list(p.measured_base_m),
                    "planar_error_mm": p.planar_error_mm,
                    "se3_error_mm": p.se3_error_mm,
                    "refined_error_mm": self.refined_errors_mm[i] if self.refined_errors_mm else None,
                }
                for i, p in enumerate(self.points)
            ],
            "recorded": {name: dict(diff) for name, diff in self.recorded.items()},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"


# --------------------------------------------------------------------------- session reading


@dataclass(slots=True)
class _Placement:
    placement_id: int
    info: dict[str, Any]
    start_ns: int
    end_ns: int | None = None
    marked: list[tuple[tuple[float, float], tuple[float, float, float]]] = field(default_factory=list)
    touched: list[Event] = field(default_factory=list)
    arm_state: ArmState | None = None


def _json(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text) if text else {}
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def _read(path: str) -> tuple[Any, CameraCalibration, list[_Placement], str]:
    from grasplog.replay.reader import SessionReader

    reader = SessionReader(path)
    calib = reader.calibration()
    if calib is None:
        reader.close()
        msg = f"{path} has no grasplog.calibration metadata (intrinsics); record it with grasplog record"
        raise CalibrationError(msg)
    placements: dict[int, _Placement] = {}
    last_state: ArmState | None = None
    for m in reader.messages([topics.EVENTS, topics.JOINT_STATES]):
        if m.topic == topics.JOINT_STATES:
            last_state = m.value
            continue
        e: Event = m.value
        if e.kind == "placement_start":
            placements[e.placement_id] = _Placement(
                e.placement_id, _json(e.text), m.log_time_ns, arm_state=last_state
            )
        elif e.kind == "placement_end" and e.placement_id in placements:
            placements[e.placement_id].end_ns = m.log_time_ns
        elif e.kind == "touch_point" and e.placement_id in placements:
            p = placements[e.placement_id]
            info = _json(e.text)
            if info.get("role") == "marked" and len(info.get("world_m", ())) == 3:
                p.marked.append((e.pixel_uv, tuple(float(v) for v in info["world_m"])))  # type: ignore[arg-type]
            elif all(math.isfinite(v) for v in e.position_base_m) and all(
                math.isfinite(v) for v in e.pixel_uv
            ):
                p.touched.append(e)
    arm = ""
    session = reader.session_info
    if session is not None:
        arm = dict(session.extra).get("arm", "")
    if not arm:
        cfg = reader.pipeline_config() or {}
        arm = str(cfg.get("pipeline", {}).get("robot", ""))
    calib_places = [p for p in placements.values() if p.info.get("part") == "calibration"]
    return reader, calib, sorted(calib_places, key=lambda p: p.placement_id), arm


def _reference_frames(reader: Any, place: _Placement, limit: int = 5) -> list[ColorImage]:
    frames: list[ColorImage] = []
    end = place.end_ns if place.end_ns is not None else None
    for msg in reader.messages(
        [topics.COLOR_IMAGE, topics.COLOR_COMPRESSED], start_ns=place.start_ns, end_ns=end
    ):
        if isinstance(msg.value, ColorImage):
            frames.append(msg.value)
        if len(frames) >= limit:
            break
    return frames


def _diff(a: Matrix4, b: Matrix4) -> dict[str, float]:
    d = g.invert_transform(a) @ b
    cos = (float(np.trace(d[:3, :3])) - 1.0) / 2.0
    return {
        "translation_mm": 1000.0 * float(np.linalg.norm(a[:3, 3] - b[:3, 3])),
        "rotation_deg": math.degrees(math.acos(max(-1.0, min(1.0, cos)))),
    }


def _q(state: ArmState | None, names: tuple[str, ...]) -> tuple[float, ...] | None:
    if state is None:
        return None
    by = dict(zip(state.joint_names, state.position_rad, strict=False))
    if any(n not in by for n in names):
        return None
    return tuple(float(by[n]) for n in names)


# --------------------------------------------------------------------------- solve


def calibrate_session(
    path: str | Path,
    *,
    pnp_method: g.PnPMethod = "sqpnp",
    corners: Literal["marked", "detected"] = "marked",
    refine: bool = True,
    sigma_px: float = 0.3,
    sigma_m: float = 0.001,
) -> CalibrationReport:
    """Solve camera → world → base from the calibration placements of a session.

    First seed 000's way: PnP on the reference square, then the planar map (eq. 28) and
    an SE(3) fit over the touched points (``points`` report their residuals). With
    ``refine`` both transforms are then refined together over every marked and touched
    point (``sigma_px``, ``sigma_m``: the expected marking and measuring errors) and the
    refined ones are the solution. ``corners="detected"`` feeds PnP the square's corners
    found in the colour frames (sub-pixel) instead of the marked ones.
    """
    spath = str(path)
    reader, recorded, places, arm = _read(spath)
    try:
        return _solve(
            spath,
            reader=reader,
            recorded=recorded,
            places=places,
            arm=arm,
            pnp_method=pnp_method,
            corners=corners,
            refine=refine,
            sigma_px=sigma_px,
            sigma_m=sigma_m,
        )
    except GrasplogError:
        raise
    except (ValueError, np.linalg.LinAlgError) as err:
        msg = f"the calibration of {spath} did not solve: {err}"
        raise CalibrationError(msg) from err
    finally:
        reader.close()


def _solve(
    spath: str,
    *,
    reader: Any,
    recorded: CameraCalibration,
    places: list[_Placement],
    arm: str,
    pnp_method: g.PnPMethod,
    corners: str,
    refine: bool,
    sigma_px: float,
    sigma_m: float,
) -> CalibrationReport:
    if not places:
        msg = f"{spath} has no calibration placements (placement_start events with part 'calibration'); record the calibration part of the scenario"
        raise CalibrationError(msg)
    refs = [p for p in places if len(p.marked) >= 4]
    if not refs:
        msg = f"{spath} has no reference placement with >= 4 marked points (touch_point events with role 'marked'); mark the reference square's corners"
        raise CalibrationError(msg)
    ref = refs[0]
    intr = recorded.color
    uv = np.array([m[0] for m in ref.marked], dtype=np.float64)
    world = np.array([m[1] for m in ref.marked], dtype=np.float64)
    pnp = g.solve_pnp(world, uv, intr, method=pnp_method)
    source = "marked points"
    # Detect the square's corners near the marked ones (the first 4 marked points are
    # its corners): a check of the marks, or the PnP input with corners="detected".
    corner_offset_px = math.nan
    frames = _reference_frames(reader, ref)
    if frames and len(ref.marked) >= 6:
        prior = g.project(g.transform_points(pnp.T_camera_from_world, world[:4]), intr)
        found = [c for c in (detect_square_corners(f, prior) for f in frames) if c is not None]
        if found:
            detected = np.mean(np.stack(found), axis=0)
            corner_offset_px = float(np.mean(np.linalg.norm(detected - uv[:4], axis=1)))
            if corners == "detected":
                pnp = g.solve_pnp(world, np.vstack([detected, uv[4:]]), intr, method=pnp_method)
                source = "detected corners + marked midpoints"
    if corners == "detected" and source == "marked points":
        msg = f"the calibration square's corners were not found in the reference placement of {spath}; use the marked points (corners='marked')"
        raise CalibrationError(msg)
    T_wc = pnp.T_world_from_camera
    T_cw = pnp.T_camera_from_world

    hand = recorded.mount == "hand"
    robot: Any = None
    observe_q: tuple[float, ...] = ()
    if hand:
        from grasplog.pipeline.kinematics import load_robot

        if not arm:
            msg = f"{spath} is eye-in-hand but names no arm (session extra 'arm' or pipeline.robot); cannot compute FK"
            raise CalibrationError(msg)
        robot = load_robot(arm)
        q_ref = _q(ref.arm_state, robot.joint_names)
        if q_ref is None:
            msg = f"{spath} is eye-in-hand but has no /joint_states before the reference placement"
            raise CalibrationError(msg)
        for p in places:
            q = _q(p.arm_state, robot.joint_names)
            if q is None or float(np.max(np.abs(np.subtract(q, q_ref)))) > 1e-4:
                msg = f"placement {p.placement_id} was observed from another arm pose than the reference; eye-in-hand calibration needs one observe pose"
                raise CalibrationError(msg)
        observe_q = q_ref

    pix, world_pts, measured, ids, heights = [], [], [], [], []
    for p in places:
        height = float(p.info.get("height_m", 0.0))
        normal_c = T_cw[:3, :3] @ np.array([0.0, 0.0, 1.0])
        point_c = g.transform_points(T_cw, [[0.0, 0.0, height]])[0]
        for e in p.touched:
            hit_c = g.ray_plane_intersection(
                [e.pixel_uv], intr, plane_point_camera_m=point_c, plane_normal_camera=normal_c
            )[0]
            if not np.isfinite(hit_c).all():
                continue
            pix.append(e.pixel_uv)
            world_pts.append(g.transform_points(T_wc, hit_c)[0])
            measured.append(e.position_base_m)
            heights.append(height)
            ids.append((p.placement_id, e.point_id))
    if len(world_pts) < 3:
        msg = f"{spath} has {len(world_pts)} usable touched points; world → base needs at least 3 (seed 000 uses 4 placements × 3)"
        raise CalibrationError(msg)
    W = np.asarray(world_pts)
    B = np.asarray(measured, dtype=np.float64)
    planar = g.fit_planar_map(W, B)
    rigid = g.fit_rigid_transform(W, B)
    T_bw = rigid.T_dst_from_src
    planar_pred = planar.apply(W)
    se3_pred = g.transform_points(T_bw, W)
    points = tuple(
        PointError(
            placement_id=pid,
            point_id=qid,
            pixel_uv=(float(uvp[0]), float(uvp[1])),
            world_m=_t3(w),
            measured_base_m=_t3(b),
            planar_base_m=_t3(pp),
            se3_base_m=_t3(sp),
        )
        for (pid, qid), uvp, w, b, pp, sp in zip(ids, pix, W, B, planar_pred, se3_pred, strict=True)
    )
    diffs: dict[str, dict[str, float]] = {}
    seed_T_wc, seed_T_bw = T_wc, T_bw
    refined_errors: tuple[float, ...] = ()
    if refine:
        T_cw_r, T_bw = refine_jointly(
            T_cw,
            T_bw,
            marked_uv=uv,
            marked_world=world,
            touched_uv=np.asarray(pix, dtype=np.float64),
            touched_base=B,
            heights=np.asarray(heights, dtype=np.float64),
            intr=intr,
            sigma_px=sigma_px,
            sigma_m=sigma_m,
        )
        T_wc = g.invert_transform(T_cw_r)
        W_r = pixels_to_world(np.asarray(pix, dtype=np.float64), np.asarray(heights), T_cw_r, intr)
        refined_errors = tuple(
            float(v) for v in 1000.0 * np.linalg.norm(g.transform_points(T_bw, W_r) - B, axis=1)
        )
    for prefix, T_wc_x, T_bw_x in (("", T_wc, T_bw), ("seed 000 ", seed_T_wc, seed_T_bw)):
        if not refine and prefix:
            continue
        if recorded.T_base_from_world is not None:
            diffs[prefix + "T_base_from_world"] = _diff(np.asarray(recorded.T_base_from_world), T_bw_x)
        if hand and recorded.T_tool0_from_camera is not None:
            T_tc_x = g.invert_transform(robot.fk(observe_q, frame="tool0")) @ T_bw_x @ T_wc_x
            diffs[prefix + "T_tool0_from_camera"] = _diff(np.asarray(recorded.T_tool0_from_camera), T_tc_x)
        if not hand and recorded.T_world_from_camera is not None:
            diffs[prefix + "T_world_from_camera"] = _diff(np.asarray(recorded.T_world_from_camera), T_wc_x)
    if hand:
        T_tc = g.invert_transform(robot.fk(observe_q, frame="tool0")) @ T_bw @ T_wc
        solved = dataclasses.replace(
            recorded, T_world_from_camera=None, T_base_from_world=T_bw, T_tool0_from_camera=T_tc
        )
    else:
        solved = dataclasses.replace(
            recorded, T_world_from_camera=T_wc, T_base_from_world=T_bw, T_tool0_from_camera=None
        )
    return CalibrationReport(
        session=spath,
        calibration=solved,
        pnp_method=pnp.method,
        pnp_source=source,
        pnp_errors_px=tuple(float(v) for v in pnp.errors_px),
        planar=planar,
        points=points,
        recorded=diffs,
        observe_q=observe_q,
        corner_offset_px=corner_offset_px,
        refined_errors_mm=refined_errors,
        arm=arm,
    )


def _t3(v: Any) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])
