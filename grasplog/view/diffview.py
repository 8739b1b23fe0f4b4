"""A diff in Rerun: golden and candidate side by side, a marker at the first divergence."""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import numpy as np

from grasplog.view import blueprint as bp

__all__ = ["CANDIDATE_PREFIX", "GOLDEN_PREFIX", "save_diff_view"]

GOLDEN_PREFIX = "golden"
CANDIDATE_PREFIX = "candidate"


def save_diff_view(report: Any, path: str | Path) -> Path:
    """Write an .rrd with both sessions under ``golden/`` and ``candidate/``.

    ``report`` is a :class:`grasplog.replay.diff.DiffReport`: its ``golden_path`` and
    ``candidate_path`` name the sessions; its ``first_divergence`` (or None) places a
    text log and a marker on both colour views at the divergent stamp.
    """
    import rerun as rr

    from grasplog.view.session import log_session

    out = Path(path)
    golden, candidate = Path(report.golden_path), Path(report.candidate_path)
    rid = uuid.uuid5(uuid.NAMESPACE_URL, f"grasplog-diff:{golden.resolve()}:{candidate.resolve()}")
    rec = rr.RecordingStream("grasplog", recording_id=rid)
    rec.save(out, default_blueprint=bp.build_blueprint(prefixes=(GOLDEN_PREFIX, CANDIDATE_PREFIX)))
    log_session(rec, golden, prefix=GOLDEN_PREFIX)
    log_session(rec, candidate, prefix=CANDIDATE_PREFIX)
    first = getattr(report, "first_divergence", None)
    if first is not None:
        stamp = int(first.stamp_ns)
        rec.set_time(bp.TIMELINE, timestamp=np.datetime64(stamp, "ns"))
        text = (
            f"first divergence: {first.topic} field {first.field} (stage {first.stage}): "
            f"expected {first.expected}, got {first.actual} ({first.metric})"
        )
        upstream = getattr(first, "upstream_stage", None)
        if upstream:
            text += f"; first differing stage on this frame: {upstream}"
        for prefix in (GOLDEN_PREFIX, CANDIDATE_PREFIX):
            rec.log(bp.prefixed(prefix, bp.ENTITY_EVENTS), rr.TextLog(text, level="ERROR"))
            center = getattr(first, "pixel_uv", None)
            if center is not None:
                rec.log(
                    bp.prefixed(prefix, bp.ENTITY_MARKER),
                    rr.Points2D([center], radii=12.0, colors=[(255, 0, 255)], labels=["first divergence"]),
                )
    rec.flush()
    rec.disconnect()
    return out
