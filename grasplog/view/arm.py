"""The arm in the 3-D view: URDF visuals as ``Asset3D`` under one entity per link, posed by FK.

The packaged URDFs reference meshes by relative paths (``meshes/link1.stl``) that a viewer
cannot resolve from ``/robot_description`` alone, so the meshes are read from the
packaged robot (:meth:`grasplog.pipeline.kinematics.RobotModel.mesh_bytes`) and logged
once, static, under ``world/arm/<link>/visual_<k>`` with the visual's origin and scale.
Each joint state then poses every link entity with its ``T_base_from_link`` (the 3-D
view is ``base_link``); unchanged states are not logged again.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from grasplog.types import ArmState, FloatArray

__all__ = ["ArmLogger", "LinkVisual", "urdf_visuals"]

_DEFAULT_RGBA = (0.75, 0.75, 0.78, 1.0)
#: Joint motion (rad) below which a new state does not re-pose the arm.
_STILL_RAD = 1e-5


@dataclass(frozen=True, slots=True)
class LinkVisual:
    """One ``<visual>`` mesh of a URDF link: file, origin in the link frame (m), scale, colour."""

    link: str
    index: int
    filename: str
    T_link_from_visual: FloatArray
    scale: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


def _floats(text: str | None, default: tuple[float, ...]) -> tuple[float, ...]:
    if not text:
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        return default
    return values if len(values) == len(default) else default


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    out: FloatArray = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    return out


def urdf_visuals(urdf_text: str) -> tuple[LinkVisual, ...]:
    """Every mesh visual of a URDF (primitive shapes are left out), in document order."""
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError:
        return ()
    named: dict[str, tuple[float, ...]] = {}
    for defined in root.iter("material"):
        color = defined.find("color")
        if defined.get("name") and color is not None:
            named[defined.get("name", "")] = _floats(color.get("rgba"), _DEFAULT_RGBA)
    out = []
    for link in root.findall("link"):
        for k, visual in enumerate(link.findall("visual")):
            mesh = visual.find("geometry/mesh")
            if mesh is None or not mesh.get("filename"):
                continue
            origin = visual.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0))
            rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))
            T = np.eye(4)
            T[:3, :3] = _rpy_matrix(*rpy)
            T[:3, 3] = xyz
            material = visual.find("material")
            rgba: tuple[float, ...] = _DEFAULT_RGBA
            if material is not None:
                inline = material.find("color")
                rgba = (
                    _floats(inline.get("rgba"), _DEFAULT_RGBA)
                    if inline is not None
                    else named.get(material.get("name", ""), _DEFAULT_RGBA)
                )
            sx, sy, sz = _floats(mesh.get("scale"), (1.0, 1.0, 1.0))
            r, g, b, a = rgba
            out.append(
                LinkVisual(link.get("name", ""), k, mesh.get("filename", ""), T, (sx, sy, sz), (r, g, b, a))
            )
    return tuple(out)


class ArmLogger:
    """Logs a packaged robot's meshes once and its link poses per joint state.

    Args:
        rec: The rerun RecordingStream.
        robot: A :class:`grasplog.pipeline.kinematics.RobotModel`.
        urdf_text: The session's ``/robot_description`` (its visuals are drawn).
        entity: The arm's entity path (``world/arm``, or prefixed in a diff).
    """

    def __init__(self, rec: Any, *, robot: Any, urdf_text: str, entity: str) -> None:
        import rerun as rr

        self._rr = rr
        self.rec = rec
        self.robot = robot
        self.entity = entity
        self.meshes_logged = 0
        self.missing: list[str] = []
        self._last_q: FloatArray | None = None
        self._times: list[int] = []
        self._poses: dict[str, list[FloatArray]] = {}
        self._links: tuple[str, ...] = tuple(robot.link_names)
        for vis in urdf_visuals(urdf_text):
            if vis.link not in self._links:
                continue
            try:
                data = robot.mesh_bytes(vis.filename)
            except Exception:  # noqa: BLE001 - a mesh the package lacks leaves the link frame drawn
                self.missing.append(vis.filename)
                continue
            path = f"{entity}/{vis.link}/visual_{vis.index}"
            T = vis.T_link_from_visual
            suffix = vis.filename.rsplit(".", 1)[-1].lower()
            media = {"stl": "model/stl", "obj": "model/obj", "glb": "model/gltf-binary"}.get(suffix)
            rec.log(
                path,
                rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3], scale=vis.scale),
                rr.Asset3D(
                    contents=data,
                    media_type=media,
                    albedo_factor=[round(c * 255) for c in vis.rgba],
                ),
                static=True,
            )
            self.meshes_logged += 1

    def joint_vector(self, state: ArmState) -> FloatArray | None:
        """``state`` in the robot's joint order, or None when a joint is missing."""
        by_name = dict(zip(state.joint_names, state.position_rad, strict=False))
        if not all(n in by_name for n in self.robot.joint_names):
            return None
        return np.array([by_name[n] for n in self.robot.joint_names], dtype=np.float64)

    def log_state(self, log_time_ns: int, state: ArmState) -> bool:
        """Buffer every link's pose at ``state``; False when the arm has not moved or a joint is missing.

        Poses go out as one column per link in :meth:`flush` (a log call per link and
        state would cost seconds on a session with grasps).
        """
        q = self.joint_vector(state)
        if q is None or (self._last_q is not None and np.max(np.abs(q - self._last_q)) < _STILL_RAD):
            return False
        self._last_q = q
        self._times.append(log_time_ns)
        for link, T in self.robot.frame_transforms(q).items():
            if link in self._links:
                self._poses.setdefault(link, []).append(T)
        return True

    def flush(self) -> None:
        """Send the buffered link poses (``Transform3D`` columns on the ``log_time`` timeline)."""
        from grasplog.view.blueprint import TIMELINE

        rr = self._rr
        if not self._times:
            return
        times = np.asarray(self._times, dtype="datetime64[ns]")
        for link, poses in sorted(self._poses.items()):
            T = np.asarray(poses)
            self.rec.log(f"{self.entity}/{link}", rr.TransformAxes3D(0.03), static=True)
            self.rec.send_columns(
                f"{self.entity}/{link}",
                indexes=[rr.TimeColumn(TIMELINE, timestamp=times)],
                columns=rr.Transform3D.columns(translation=T[:, :3, 3], mat3x3=T[:, :3, :3]),
            )
        self._times.clear()
        self._poses.clear()

    def fk(self, q: Sequence[float] | FloatArray, frame: str) -> FloatArray:
        """``T_base_from_frame`` at ``q`` (rad)."""
        T: FloatArray = self.robot.fk(q, frame=frame)
        return T
