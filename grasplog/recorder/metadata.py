"""The session's MCAP metadata records: names and their ``dict[str, str]`` codecs.

Every value is text; structured values are JSON (floats by ``repr``, so they round-trip
exactly; matrices as nested lists named ``T_a_from_b``). Writer and reader share these
functions so that what one writes the other parses.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from typing import Any, Final

import numpy as np

from grasplog.errors import SessionReadError
from grasplog.topics import FORMAT_VERSION
from grasplog.types import CameraCalibration, CameraIntrinsics, TopicHealth

__all__ = [
    "META_CALIBRATION",
    "META_HEALTH",
    "META_MODELS",
    "META_PIPELINE",
    "META_SESSION",
    "META_TIMING",
    "SessionInfo",
    "calibration_from_metadata",
    "calibration_to_metadata",
    "health_from_metadata",
    "health_to_metadata",
]

META_SESSION: Final = "grasplog.session"
META_CALIBRATION: Final = "grasplog.calibration"
META_PIPELINE: Final = "grasplog.pipeline"
META_MODELS: Final = "grasplog.models"
META_TIMING: Final = "grasplog.timing"
META_HEALTH: Final = "grasplog.health"

_TOOLS: Final = (
    "grasplog",
    "mcap",
    "rosbags",
    "numpy",
    "opencv-python-headless",
    "pin",
    "torch",
    "rerun-sdk",
)


@dataclass(frozen=True, slots=True)
class SessionInfo:
    """What ``grasplog.session`` records, supplied by the caller (never read by the writer).

    Attributes:
        start_time_ns: Session start (ns since the epoch the clock counts from).
        host: Machine name ('' when not wanted, e.g. goldens).
        tool_versions: ``(distribution, version)`` pairs.
        scenario: Free-form scenario name (``demo``, ``seed000/placement``...).
        extra: More ``(key, value)`` pairs, kept as given.
        format_version: Session format version (major.minor).
    """

    start_time_ns: int = 0
    host: str = ""
    tool_versions: tuple[tuple[str, str], ...] = ()
    scenario: str = ""
    extra: tuple[tuple[str, str], ...] = ()
    format_version: str = FORMAT_VERSION

    @classmethod
    def live(cls, *, scenario: str = "", extra: Mapping[str, str] | None = None) -> SessionInfo:
        """Host name, installed tool versions and the wall-clock time now (live use only)."""
        versions = []
        for name in _TOOLS:
            try:
                versions.append((name, importlib_metadata.version(name)))
            except importlib_metadata.PackageNotFoundError:
                continue
        return cls(
            start_time_ns=time.time_ns(),
            host=platform.node(),
            tool_versions=tuple(versions),
            scenario=scenario,
            extra=tuple(sorted((extra or {}).items())),
        )

    def to_metadata(self) -> dict[str, str]:
        """The ``grasplog.session`` record."""
        return {
            "format_version": self.format_version,
            "start_time_ns": str(self.start_time_ns),
            "host": self.host,
            "scenario": self.scenario,
            "tool_versions": json.dumps(dict(self.tool_versions), sort_keys=True),
            "extra": json.dumps(dict(self.extra), sort_keys=True),
        }

    @classmethod
    def from_metadata(cls, record: Mapping[str, str]) -> SessionInfo:
        """Parse a ``grasplog.session`` record (SessionReadError when malformed)."""
        try:
            return cls(
                start_time_ns=int(record.get("start_time_ns", "0")),
                host=record.get("host", ""),
                tool_versions=tuple(sorted(json.loads(record.get("tool_versions", "{}")).items())),
                scenario=record.get("scenario", ""),
                extra=tuple(sorted(json.loads(record.get("extra", "{}")).items())),
                format_version=record["format_version"],
            )
        except (KeyError, ValueError, AttributeError) as err:
            msg = f"the {META_SESSION} metadata is malformed ({type(err).__name__}: {err}); the file was not written by grasplog"
            raise SessionReadError(msg) from err


def _matrix_json(matrix: Any) -> str:
    if matrix is None:
        return "null"
    return json.dumps(np.asarray(matrix, dtype=np.float64).tolist())


def _matrix_from(text: str, shape: tuple[int, int]) -> Any:
    value = json.loads(text)
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        msg = f"a calibration matrix must be {shape[0]}x{shape[1]}, got shape {arr.shape}"
        raise ValueError(msg)
    return arr


def _intrinsics_json(k: CameraIntrinsics) -> str:
    return json.dumps(
        {
            "width": k.width,
            "height": k.height,
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "distortion": list(k.distortion),
            "distortion_model": k.distortion_model,
            "frame_id": k.frame_id,
        },
        sort_keys=True,
    )


def _intrinsics_from(text: str) -> CameraIntrinsics:
    d = json.loads(text)
    return CameraIntrinsics(
        width=int(d["width"]),
        height=int(d["height"]),
        fx=float(d["fx"]),
        fy=float(d["fy"]),
        cx=float(d["cx"]),
        cy=float(d["cy"]),
        distortion=tuple(float(v) for v in d["distortion"]),
        distortion_model=str(d["distortion_model"]),
        frame_id=str(d["frame_id"]),
    )


def calibration_to_metadata(calib: CameraCalibration) -> dict[str, str]:
    """The ``grasplog.calibration`` record (every value JSON)."""
    return {
        "color": _intrinsics_json(calib.color),
        "depth": _intrinsics_json(calib.depth),
        "color_to_depth": _matrix_json(calib.color_to_depth),
        "depth_scale_m": json.dumps(float(calib.depth_scale_m)),
        "native_depth_unit_m": json.dumps(float(calib.native_depth_unit_m)),
        "mount": json.dumps(calib.mount),
        "T_world_from_camera": _matrix_json(calib.T_world_from_camera),
        "T_base_from_world": _matrix_json(calib.T_base_from_world),
        "T_tool0_from_camera": _matrix_json(calib.T_tool0_from_camera),
    }


def calibration_from_metadata(record: Mapping[str, str]) -> CameraCalibration:
    """Parse a ``grasplog.calibration`` record (SessionReadError when malformed)."""
    try:
        mount = json.loads(record.get("mount", '"fixed"'))
        if mount not in ("fixed", "hand"):
            msg = f"mount must be 'fixed' or 'hand', got {mount!r}"
            raise ValueError(msg)
        return CameraCalibration(
            color=_intrinsics_from(record["color"]),
            depth=_intrinsics_from(record["depth"]),
            color_to_depth=_matrix_from(record["color_to_depth"], (2, 3)),
            depth_scale_m=float(json.loads(record["depth_scale_m"])),
            native_depth_unit_m=float(json.loads(record["native_depth_unit_m"])),
            mount=mount,
            T_world_from_camera=_matrix_from(record.get("T_world_from_camera", "null"), (4, 4)),
            T_base_from_world=_matrix_from(record.get("T_base_from_world", "null"), (4, 4)),
            T_tool0_from_camera=_matrix_from(record.get("T_tool0_from_camera", "null"), (4, 4)),
        )
    except (KeyError, ValueError, TypeError) as err:
        msg = f"the {META_CALIBRATION} metadata is malformed ({type(err).__name__}: {err}); expected the JSON fields grasplog writes"
        raise SessionReadError(msg) from err


_HEALTH_FIELDS: Final = ("received", "written", "dropped", "gaps", "max_gap_ns")


def health_to_metadata(topics: Sequence[TopicHealth]) -> dict[str, str]:
    """The ``grasplog.health`` record: one JSON object per topic, plus the drop total."""
    out = {
        t.topic: json.dumps({k: getattr(t, k) for k in _HEALTH_FIELDS}, sort_keys=True)
        for t in sorted(topics, key=lambda t: t.topic)
    }
    out["dropped_total"] = str(sum(t.dropped for t in topics))
    return out


def health_from_metadata(record: Mapping[str, str]) -> dict[str, TopicHealth]:
    """Parse a ``grasplog.health`` record into per-topic counters."""
    out: dict[str, TopicHealth] = {}
    try:
        for topic, text in record.items():
            if not topic.startswith("/"):
                continue
            d = json.loads(text)
            out[topic] = TopicHealth(topic=topic, **{k: int(d.get(k, 0)) for k in _HEALTH_FIELDS})
    except (ValueError, TypeError, AttributeError) as err:
        msg = f"the {META_HEALTH} metadata is malformed ({type(err).__name__}: {err})"
        raise SessionReadError(msg) from err
    return out
