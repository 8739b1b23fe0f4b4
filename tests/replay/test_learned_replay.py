"""Record and replay with the learned segmenter: its model is named, replays are exact.

The replaytest stages of the other replay tests stand in for a pipeline; here the real
one runs, with the shipped segmenter's torch network in the loop (issue 5, point 5).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from grasplog import topics
from grasplog.pipeline.config import apply_overrides
from grasplog.pipeline.learned.weights import SHIPPED_WEIGHTS
from grasplog.pipeline.shape_confusion import load_shape_confusion, shipped_table_for
from grasplog.recorder.live import record_scenario
from grasplog.recorder.scenario import demo_scenario
from grasplog.replay.engine import ReplayOptions, replay_session
from grasplog.replay.reader import SessionReader


@pytest.fixture(scope="module")
def learned_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three placements at 320×240 recorded with ``--segmenter learned``."""
    scenario = demo_scenario(seed=5, width=320, height=240, frames_per_placement=1, stack_size=2)
    scenario = dataclasses.replace(scenario, placements=scenario.placements[3:6])
    path = tmp_path_factory.mktemp("learned") / "learned.mcap"
    record_scenario(scenario, path, config=apply_overrides(segmenter="learned"))
    return path


def test_a_learned_session_names_its_weights_and_holds_their_detections(learned_session: Path) -> None:
    with SessionReader(learned_session) as reader:
        meta = reader.metadata()
        config = reader.pipeline_config()
        detections = list(reader.messages(topics=[topics.DETECTIONS]))
    assert config is not None
    name = config["segment"]["weights"]
    shipped = {w.name: w for w in SHIPPED_WEIGHTS}[name]
    assert config["segment"]["impl"] == "learned"
    assert config["classify"]["confusion"] == "auto"  # the table fitted on those weights
    table_name = shipped_table_for(shipped.sha256)
    assert table_name is not None
    table = load_shape_confusion(table_name)
    assert config["classify"]["impl"] == "fused"
    assert meta["grasplog.models"] == {
        f"segment.learned/{name}": shipped.sha256,
        f"classify.fused/{table.name}": table.sha256,
    }
    assert len(detections) == 3


def test_a_learned_session_replays_to_identical_outputs(learned_session: Path, tmp_path: Path) -> None:
    report = replay_session(ReplayOptions(session=learned_session, output=tmp_path / "r.mcap", check=True))
    assert report.diff is not None
    assert report.diff.identical, report.diff.table()
    assert report.result.config_differences == ()


def test_replaying_it_at_another_thread_count_is_reported_as_a_config_difference(
    learned_session: Path, tmp_path: Path
) -> None:
    report = replay_session(
        ReplayOptions(
            session=learned_session,
            output=tmp_path / "r.mcap",
            assignments=("pipeline.threads=2",),
            check=True,
        )
    )
    assert report.diff is not None
    assert [d.key for d in report.diff.config_differences] == ["pipeline.threads"]
    assert "bit-identical only at one thread count" in report.diff.table()
