"""The Rerun layout grasplog opens a session with, and its entity paths.

One place names every entity path, so the session view, the diff view and the tests
agree. rerun is imported lazily: importing this module costs nothing.
"""

from __future__ import annotations

from typing import Any, Final

__all__ = [
    "ENTITY_3D",
    "ENTITY_ARM",
    "ENTITY_BOXES",
    "ENTITY_CAMERA",
    "ENTITY_CLOUD",
    "ENTITY_COLOR",
    "ENTITY_DEPTH",
    "ENTITY_DEPTH_ERROR",
    "ENTITY_EVENTS",
    "ENTITY_GRASPS",
    "ENTITY_GRASP_POSES",
    "ENTITY_JOINTS",
    "ENTITY_LATENCY",
    "ENTITY_MARKER",
    "ENTITY_SEGMENTATION",
    "ENTITY_TOUCH_POINTS",
    "ENTITY_TRUTH_BOXES",
    "TIMELINE",
    "build_blueprint",
    "prefixed",
]

#: The timeline every message is placed on: its log time.
TIMELINE: Final = "log_time"

ENTITY_3D: Final = "world"
ENTITY_CAMERA: Final = "world/camera"
ENTITY_COLOR: Final = "world/camera/image"
ENTITY_SEGMENTATION: Final = "world/camera/image/segmentation"
ENTITY_BOXES: Final = "world/camera/image/boxes"
ENTITY_TRUTH_BOXES: Final = "world/camera/image/truth_boxes"
ENTITY_GRASPS: Final = "world/camera/image/grasps"
ENTITY_MARKER: Final = "world/camera/image/divergence"
ENTITY_DEPTH: Final = "world/camera/depth"
ENTITY_CLOUD: Final = "world/camera/points"
ENTITY_GRASP_POSES: Final = "world/grasps"
ENTITY_ARM: Final = "world/arm"
ENTITY_TOUCH_POINTS: Final = "world/touch_points"
ENTITY_JOINTS: Final = "plots/joints"
ENTITY_LATENCY: Final = "plots/latency_ms"
ENTITY_DEPTH_ERROR: Final = "plots/depth_error_mm"
ENTITY_EVENTS: Final = "events"


def prefixed(prefix: str, path: str) -> str:
    """``path`` under ``prefix`` (``golden/world/...``), or unchanged for no prefix."""
    return f"{prefix.strip('/')}/{path}" if prefix else path


def _session_panels(prefix: str, title: str) -> Any:
    import rerun.blueprint as rrb

    def p(path: str) -> str:
        return prefixed(prefix, path)

    images = rrb.Vertical(
        rrb.Spatial2DView(name=f"{title}colour + instances", origin=p(ENTITY_COLOR)),
        rrb.Spatial2DView(name=f"{title}depth", origin=p(ENTITY_DEPTH)),
    )
    return rrb.Vertical(
        rrb.Horizontal(images, rrb.Spatial3DView(name=f"{title}cell (3-D)", origin=p(ENTITY_3D))),
        rrb.Horizontal(
            rrb.TimeSeriesView(name=f"{title}joints (rad)", origin=p(ENTITY_JOINTS)),
            rrb.TimeSeriesView(name=f"{title}stage latency (ms)", origin=p(ENTITY_LATENCY)),
            rrb.TimeSeriesView(name=f"{title}depth error (mm)", origin=p(ENTITY_DEPTH_ERROR)),
            rrb.TextLogView(name=f"{title}events", origin=p(ENTITY_EVENTS)),
        ),
        row_shares=[3, 1],
    )


def build_blueprint(*, prefixes: tuple[str, ...] = ("",)) -> Any:
    """The default layout: one session, or several side by side (a diff)."""
    import rerun.blueprint as rrb

    if len(prefixes) == 1:
        return rrb.Blueprint(_session_panels(prefixes[0], ""), collapse_panels=False)
    panels = [_session_panels(prefix, f"{prefix}: ") for prefix in prefixes]
    return rrb.Blueprint(rrb.Horizontal(*panels), collapse_panels=False)
