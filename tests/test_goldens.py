"""grasplog's own goldens: each replays within tolerance of its accepted outputs.

Out of tolerance (or a missing or extra message) fails; a drift within tolerance passes
with a GoldenDriftWarning. ``pytest tests/test_goldens.py --update-goldens`` rewrites
them from their own inputs instead (``--force-goldens`` if an input hash changed);
``tests/golden/make_goldens.py`` remakes them from the synthetic cell.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from grasplog.replay.golden import golden_paths, read_record, session_record

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
GOLDENS = sorted(p.parent for p in GOLDEN_DIR.glob("*/golden.mcap"))
LIMIT_BYTES = 10 * 1024 * 1024


@pytest.mark.parametrize("golden", GOLDENS, ids=[p.name for p in GOLDENS])
def test_golden_replays_within_tolerance(golden: Path, assert_replay_matches: Callable[..., Any]) -> None:
    assert_replay_matches(golden)


@pytest.mark.parametrize("golden", GOLDENS, ids=[p.name for p in GOLDENS])
def test_golden_record_describes_its_session(golden: Path) -> None:
    paths = golden_paths(golden)
    recorded = read_record(paths.record)
    actual = session_record(paths.session)
    assert recorded.input_sha256 == actual.input_sha256
    assert recorded.config_sha256 == actual.config_sha256
    assert recorded.messages == actual.messages
    assert (golden / "PROVENANCE.md").is_file()
    assert (golden / "tolerances.toml").is_file()


@pytest.mark.parametrize("golden", GOLDENS, ids=[p.name for p in GOLDENS])
def test_golden_stays_small(golden: Path) -> None:
    from grasplog import topics
    from grasplog.replay.reader import SessionReader

    with SessionReader(golden / "golden.mcap") as reader:
        color = [m.value for m in reader.messages([topics.COLOR_IMAGE])]
    assert 1 <= len(color) <= 20
    assert all(c.width <= 320 and c.height <= 240 for c in color)


def test_goldens_exist_and_fit_the_budget() -> None:
    assert len(GOLDENS) >= 3
    total = sum(p.stat().st_size for p in GOLDEN_DIR.rglob("*") if p.is_file())
    assert total <= LIMIT_BYTES
