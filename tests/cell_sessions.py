"""Small sessions of the synthetic cell, recorded once per test process and shared by modules.

Used by the report, analysis, view and diff-view tests: recording the cell is the slow
part (a few seconds per session), so each scenario is recorded once into a temporary
folder and every module reads the same file.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import pytest

from grasplog.recorder.live import record_scenario
from grasplog.recorder.scenario import Scenario, demo_scenario

_CACHE: dict[str, tuple[Path, Scenario]] = {}

#: name → demo_scenario arguments. ``click_sigma_px`` is set to 0 on all of them: the
#: clicked pixels are exact projections, so positioning errors are the injected
#: touch measurement errors alone.
SCENARIOS: dict[str, dict[str, Any]] = {
    "fixed": {"seed": 2, "parts": ("calibration", "stack"), "stack_size": 3},
    "hand": {"seed": 5, "parts": ("calibration",), "mount": "hand", "arm": "open_manipulator_p"},
}


def scenario(name: str) -> Scenario:
    """The (noise-free clicks) scenario called ``name``, 320×240, one frame per placement."""
    args = {"width": 320, "height": 240, "frames_per_placement": 1, **SCENARIOS[name]}
    return dataclasses.replace(demo_scenario(**args), click_sigma_px=0.0)


def cell_session(factory: pytest.TempPathFactory, name: str) -> tuple[Path, Scenario]:
    """The recorded session of scenario ``name`` and its script (recorded on first use)."""
    if name not in _CACHE:
        script = scenario(name)
        path = factory.mktemp(f"cell-{name}") / f"{name}.mcap"
        record_scenario(script, path)
        _CACHE[name] = (path, script)
    return _CACHE[name]


def cell_replay(factory: pytest.TempPathFactory, name: str, *assignments: str) -> Path:
    """A replay of the session ``name`` with ``--set`` ``assignments`` (with ``grasplog.timing``), made on first use."""
    key = f"{name}:replay:{':'.join(assignments)}"
    if key not in _CACHE:
        from grasplog.replay.engine import ReplayOptions, replay_session

        session, script = cell_session(factory, name)
        tag = "".join(f"-{re.sub('[^a-z0-9]+', '_', a.lower())}" for a in assignments)
        out = session.with_name(f"{name}.replay{tag}.mcap")
        replay_session(ReplayOptions(session=session, output=out, assignments=assignments))
        _CACHE[key] = (out, script)
    return _CACHE[key][0]
