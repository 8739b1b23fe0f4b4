"""A diff in Rerun: golden and candidate side by side, a marker at the first divergence.

Both sessions are logged with the session view's entities, under ``golden/`` and
``candidate/``, with the same blueprint side by side. At the first divergence's log
time each side gets an ERROR text log naming the topic, field, expected and actual
values and the most upstream differing stage, and — when the divergent message has an
image point (a detection's or grasp's centre) — a magenta marker on both colour views.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from grasplog.errors import GrasplogError, InputError
from grasplog.view import blueprint as bp

__all__ = ["CANDIDATE_PREFIX", "GOLDEN_PREFIX", "save_diff_view"]

GOLDEN_PREFIX = "golden"
CANDIDATE_PREFIX = "candidate"
_MARKER_RGB = (255, 0, 255)


def save_diff_view(report: Any, path: str | Path) -> Path:
    """Write an .rrd of a :class:`grasplog.replay.diff.DiffReport` and return its path.

    The report's ``golden_path`` and ``candidate_path`` name the sessions; its
    ``first_divergence`` (a :class:`~grasplog.replay.diff.Divergence`, or None) is marked.
    """
    from grasplog.view.session import log_session, recording_stream

    out = Path(path)
    golden, candidate = Path(report.golden_path), Path(report.candidate_path)
    for role, p in (("golden", golden), ("candidate", candidate)):
        if not p.is_file():
            msg = f"the diff's {role} session {p} is not a file; a diff view needs both sessions on disk"
            raise InputError(msg)
    rec = recording_stream(f"diff:{golden.resolve()}:{candidate.resolve()}")
    try:
        rec.save(out, default_blueprint=bp.build_blueprint(prefixes=(GOLDEN_PREFIX, CANDIDATE_PREFIX)))
        log_session(rec, golden, prefix=GOLDEN_PREFIX)
        log_session(rec, candidate, prefix=CANDIDATE_PREFIX)
        first = report.first_divergence
        if first is not None:
            _mark(rec, first)
        rec.flush()
    except GrasplogError:
        raise
    except (OSError, RuntimeError, ValueError) as err:
        msg = f"rerun could not write the diff view {out}: {err}"
        raise InputError(msg) from err
    finally:
        rec.disconnect()
    return out


def _mark(rec: Any, first: Any) -> None:
    import rerun as rr

    rec.set_time(bp.TIMELINE, timestamp=np.datetime64(int(first.log_time_ns), "ns"))
    text = f"first divergence: {first.describe()}"
    for prefix in (GOLDEN_PREFIX, CANDIDATE_PREFIX):
        rec.log(bp.prefixed(prefix, bp.ENTITY_EVENTS), rr.TextLog(text, level="ERROR"))
        if first.pixel_uv is not None:
            rec.log(
                bp.prefixed(prefix, bp.ENTITY_MARKER),
                rr.Points2D([first.pixel_uv], radii=12.0, colors=[_MARKER_RGB], labels=["first divergence"]),
            )
