"""The golden diff: pairing, per-topic counts, first divergence and its upstream stage."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog import topics
from grasplog.cli import main
from grasplog.errors import InputError
from grasplog.replay.diff import config_differences, diff_messages, diff_sessions
from grasplog.replay.pairing import header_stamp_ns
from grasplog.types import (
    ArmCommand,
    ColorImage,
    Detection,
    DetectionArray,
    Grasp,
    InstanceImage,
    ObjectDepth,
    ObjectDepthArray,
)


@dataclass(frozen=True)
class Msg:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def msg(topic: str, value: Any, log_time_ns: int) -> Msg:
    return Msg(topic, topics.spec_for(topic).msgtype, log_time_ns, bytes(topics.encode(topic, value)))


def detections(stamp: int, *, grow: int = 0) -> DetectionArray:
    mask = np.zeros((20, 30), bool)
    mask[5:15, 5 : 15 + grow] = True
    det = Detection(1, (5, 5, 15 + grow, 15), "long", "long", 0.9, mask)
    return DetectionArray(stamp_ns=stamp, width=30, height=20, detections=(det,))


def ids(stamp: int, *, grow: int = 0) -> InstanceImage:
    image = np.zeros((20, 30), np.uint16)
    image[5:15, 5 : 15 + grow] = 1
    return InstanceImage(stamp_ns=stamp, ids=image)


def depths(stamp: int, *, depth_m: float = 0.5, method: str = "median") -> ObjectDepthArray:
    obj = ObjectDepth(1, (("mean", 0.51), ("median", 0.5)), method, depth_m, 0.9)
    return ObjectDepthArray(stamp_ns=stamp, objects=(obj,), target_id=1)


def grasp(stamp: int, *, u: float = 10.0) -> Grasp:
    return Grasp(1, (u, 10.0), 0.2, 0.04, 0.5, "long", "long", width_px=20.0, stamp_ns=stamp)


def frame(stamp: int, **changes: Any) -> list[Msg]:
    """One frame's messages; ``changes`` alters a stage's output."""
    log = stamp + 5
    color = ColorImage(stamp_ns=stamp, pixels=np.full((20, 30, 3), changes.get("color", 7), np.uint8))
    return [
        msg(topics.COLOR_IMAGE, color, stamp),
        msg(topics.INSTANCES, ids(stamp), log),
        msg(topics.DETECTIONS, detections(stamp), log),
        msg(topics.REFINED, ids(stamp, grow=changes.get("refine_grow", 0)), log),
        msg(topics.OBJECT_DEPTHS, depths(stamp, depth_m=changes.get("depth_m", 0.5)), log),
        msg(topics.GRASP_TARGET, grasp(stamp, u=changes.get("u", 10.0)), log),
    ]


def session(*frames: list[Msg]) -> list[Msg]:
    return [m for f in frames for m in f]


GOLDEN = session(frame(100), frame(200), frame(300))


def test_identical_streams_have_no_divergence() -> None:
    report = diff_messages(GOLDEN, list(GOLDEN))
    assert report.ok
    assert report.identical
    assert report.first_divergence is None
    counts = {t.topic: t for t in report.topics}
    assert counts[topics.REFINED].matched == counts[topics.REFINED].identical == 3
    assert "no divergence: identical" in report.table()


def test_a_change_within_tolerance_passes_as_drift() -> None:
    candidate = session(frame(100), frame(200, depth_m=0.5004), frame(300))  # 0.4 mm, limit 1 mm
    report = diff_messages(GOLDEN, candidate)
    assert report.ok
    assert report.drifted
    assert not report.identical
    assert report.first_divergence is None
    (drift,) = report.drift
    assert drift.topic == topics.OBJECT_DEPTHS
    assert drift.field == "objects[1].depth_m"
    assert drift.measure == pytest.approx(0.4, abs=1e-6)
    assert {t.topic: t.drifted for t in report.topics}[topics.OBJECT_DEPTHS] == 1


def test_the_first_divergence_names_stage_field_values_and_metric() -> None:
    candidate = session(frame(100), frame(200, depth_m=0.51), frame(300, depth_m=0.6))
    report = diff_messages(GOLDEN, candidate)
    assert not report.ok
    first = report.first_divergence
    assert first is not None
    assert (first.stamp_ns, first.topic, first.stage, first.kind) == (
        200,
        topics.OBJECT_DEPTHS,
        "depth",
        "out",
    )
    assert first.field == "objects[1].depth_m"
    assert first.metric == "abs_mm <= 1"
    assert first.measure == pytest.approx(10.0, abs=1e-6)
    assert (first.expected, first.actual) == ("0.5", "0.51")
    assert first.upstream_stage == "depth"
    assert len(report.divergences) == 2
    assert {t.topic: t.out for t in report.topics}[topics.OBJECT_DEPTHS] == 2


def test_upstream_is_the_earliest_stage_that_differed_even_within_tolerance() -> None:
    # refine grows the mask by one column (IoU 10/11 = 0.909 < 0.98: out) and the grasp moves 3 px (out)
    candidate = session(frame(100), frame(200, refine_grow=1, u=13.0), frame(300))
    report = diff_messages(GOLDEN, candidate)
    first = report.first_divergence
    assert first is not None
    assert (first.stage, first.topic, first.upstream_stage) == ("refine", topics.REFINED, "refine")
    assert first.field == "ids[1]"
    assert first.measure == pytest.approx(100 / 110)
    later = [d for d in report.divergences if d.topic == topics.GRASP_TARGET]
    assert later[0].upstream_stage == "refine"
    assert later[0].upstream_topic == topics.REFINED
    loose = diff_messages(GOLDEN, candidate, tolerances=_policy({topics.REFINED: "ids = {iou = 0.5}"}))
    assert loose.first_divergence is not None
    assert loose.first_divergence.stage == "locate"  # refine is within tolerance now...
    assert loose.first_divergence.upstream_stage == "refine"  # ...but still the first that differed


def _policy(tables: dict[str, str]) -> Any:
    import tempfile

    from grasplog.replay.tolerances import load_policy

    text = "".join(f'[topic."{t}"]\n{body}\n' for t, body in tables.items())
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
        fh.write(text)
    return load_policy(fh.name)


def test_a_dropped_message_is_missing_and_an_added_one_extra() -> None:
    dropped = [
        m for m in GOLDEN if not (m.topic == topics.DETECTIONS and header_stamp_ns(m.msgtype, m.data) == 200)
    ]
    report = diff_messages(GOLDEN, dropped)
    counts = {t.topic: t for t in report.topics}
    assert counts[topics.DETECTIONS].missing == 1
    assert counts[topics.DETECTIONS].matched == 2
    assert not report.ok
    first = report.first_divergence
    assert first is not None
    assert (first.kind, first.stamp_ns, first.topic, first.stage) == (
        "missing",
        200,
        topics.DETECTIONS,
        "classify",
    )
    reverse = diff_messages(dropped, GOLDEN)
    assert {t.topic: t.extra for t in reverse.topics}[topics.DETECTIONS] == 1
    assert reverse.first_divergence is not None
    assert reverse.first_divergence.kind == "extra"


def test_different_input_bytes_are_out_and_upstream_of_everything() -> None:
    candidate = session(frame(100), frame(200, color=8, u=30.0), frame(300))
    report = diff_messages(GOLDEN, candidate)
    first = report.first_divergence
    assert first is not None
    assert (first.topic, first.stage, first.field, first.upstream_stage) == (
        topics.COLOR_IMAGE,
        "source",
        "bytes",
        "source",
    )
    grasp_div = next(d for d in report.divergences if d.topic == topics.GRASP_TARGET)
    assert grasp_div.upstream_stage == "source"
    assert grasp_div.pixel_uv == (10.0, 10.0)


def test_several_messages_per_stamp_pair_in_order() -> None:
    def commands(second_target: float) -> list[Msg]:
        cmds = [
            ArmCommand(stamp_ns=100, sequence=0, kind="move_joints", joint_names=("j1",), target_rad=(0.1,)),
            ArmCommand(
                stamp_ns=100, sequence=1, kind="move_joints", joint_names=("j1",), target_rad=(second_target,)
            ),
        ]
        return [msg(topics.ARM_COMMAND, c, 105) for c in cmds]

    assert diff_messages(commands(0.2), commands(0.2)).identical
    report = diff_messages(commands(0.2), commands(0.25))
    first = report.first_divergence
    assert first is not None
    assert first.field == "target_rad"
    assert first.measure == pytest.approx(0.05)
    assert {t.topic: t.matched for t in report.topics}[topics.ARM_COMMAND] == 2


def test_ignored_topics_are_not_judged() -> None:
    from grasplog.types import Diagnostics

    g = [msg(topics.DIAGNOSTICS, Diagnostics(stamp_ns=5, message="a"), 5)]
    c = [msg(topics.DIAGNOSTICS, Diagnostics(stamp_ns=5, message="b"), 5)]
    report = diff_messages(g, c)
    assert report.ok
    assert "ignored" in report.table()


def test_json_report_round_trips() -> None:
    candidate = session(frame(100), frame(200, depth_m=0.6), frame(300))
    report = diff_messages(GOLDEN, candidate, golden_path="g.mcap", candidate_path="c.mcap")
    data = json.loads(report.to_json())
    assert data["ok"] is False
    assert data["golden"] == "g.mcap"
    assert data["first_divergence"]["field"] == "objects[1].depth_m"
    assert data["first_divergence"]["upstream_stage"] == "depth"
    rows = {r["topic"]: r for r in data["topics"]}
    assert rows[topics.OBJECT_DEPTHS]["out"] == 1


def test_table_lists_counts_per_topic() -> None:
    candidate = session(frame(100), frame(200, depth_m=0.6), frame(300))
    table = diff_messages(GOLDEN, candidate).table()
    header = table.splitlines()[0].split()
    assert header == ["topic", "stage", "matched", "within", "out", "missing", "extra", "drifted"]
    row = next(line for line in table.splitlines() if line.startswith(topics.OBJECT_DEPTHS))
    assert row.split()[1:] == ["depth", "3", "2", "1", "0", "0", "0"]
    assert "first divergence: t=200 ns /perception/object_depths (stage depth)" in table


def test_config_differences_list_changed_keys() -> None:
    a = {"pipeline": {"threads": 1, "seed": 0}, "refine": {"impl": "morphology", "kernel_px": 5}}
    b = {"pipeline": {"threads": 2, "seed": 0}, "refine": {"impl": "morphology", "kernel_px": 5, "extra": 1}}
    diffs = config_differences(a, b)
    assert [(d.key, d.golden, d.candidate) for d in diffs] == [
        ("pipeline.threads", 1, 2),
        ("refine.extra", "absent", 1),
    ]
    assert "one thread count" in diffs[0].describe()
    assert config_differences(None, None) == ()


def test_nan_measures_do_not_break_json() -> None:
    g = [msg(topics.OBJECT_DEPTHS, depths(100, depth_m=math.nan), 105)]
    c = [msg(topics.OBJECT_DEPTHS, depths(100, depth_m=0.5), 105)]
    report = diff_messages(g, c)
    assert not report.ok
    assert json.loads(report.to_json())["first_divergence"]["measure"] == "inf"
    same_nan = diff_messages(g, list(g))
    assert same_nan.identical


def test_diff_sessions_and_the_cli(session_pair: tuple[Path, Path], tmp_path: Path, capsys: Any) -> None:
    golden, changed = session_pair
    report = diff_sessions(golden, changed)
    assert not report.ok
    assert report.golden_path == str(golden)
    assert report.candidate_path == str(changed)
    assert main(["diff", str(golden), str(golden)]) == 0
    assert main(["diff", str(golden), str(changed)]) == 1
    assert "first divergence" in capsys.readouterr().out
    assert main(["diff", str(golden), str(changed), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["ok"] is False
    assert main(["diff", str(golden), str(tmp_path / "none.mcap")]) == 2
    with pytest.raises(InputError, match="does not exist"):
        diff_sessions(golden, tmp_path / "none.mcap")


@pytest.fixture
def session_pair(tmp_path: Path, replaytest_stages: None) -> tuple[Path, Path]:
    from replay_helpers import replaytest_config, write_session

    golden = write_session(tmp_path / "golden.mcap", replaytest_config())
    changed = write_session(tmp_path / "changed.mcap", replaytest_config(depth={"method": "mean"}))
    return golden, changed


def test_a_changed_depth_frame_is_upstream_of_the_colour_frame_it_pairs_with() -> None:
    from grasplog.types import ArmState, DepthImage

    def with_inputs(
        frames: list[list[Msg]], *, bad_depth: int | None = None, bad_arm: int | None = None
    ) -> list[Msg]:
        out: list[Msg] = []
        for f in frames:
            stamp = header_stamp_ns(f[0].msgtype, f[0].data)
            assert stamp is not None
            raw = np.full((20, 30), 500 + (1 if stamp == bad_depth else 0), np.uint16)
            arm = ArmState(
                stamp_ns=stamp - 3, joint_names=("a",), position_rad=(0.1 if stamp != bad_arm else 0.2,)
            )
            out.append(msg(topics.JOINT_STATES, arm, stamp - 3))
            out.extend(f[:1])
            out.append(msg(topics.DEPTH_IMAGE, DepthImage(stamp_ns=stamp + 30, raw=raw), stamp + 31))
            out.extend(f[1:])
        return out

    golden = with_inputs([frame(100), frame(200), frame(300)])
    depth_changed = with_inputs([frame(100), frame(200, depth_m=0.6), frame(300)], bad_depth=200)
    first = diff_messages(golden, depth_changed).first_divergence
    assert first is not None  # the frame stamped 200 diverges before the depth frame stamped 230
    assert (first.stamp_ns, first.topic, first.upstream_stage, first.upstream_topic) == (
        200,
        topics.OBJECT_DEPTHS,
        "source",
        topics.DEPTH_IMAGE,
    )
    arm_changed = with_inputs([frame(100), frame(200, u=30.0), frame(300)], bad_arm=200)
    grasp_div = next(
        d for d in diff_messages(golden, arm_changed).divergences if d.topic == topics.GRASP_TARGET
    )
    assert (grasp_div.upstream_stage, grasp_div.upstream_topic) == ("arm", topics.JOINT_STATES)


@settings(deadline=None, max_examples=40)
@given(st.integers(0, 2**32 - 1), st.integers(0, 6))
def test_field_comparison_of_detections(seed: int, flips: int) -> None:
    from grasplog.replay.compare import compare_values
    from grasplog.replay.tolerances import load_policy, mask_iou

    rng = np.random.default_rng(seed)
    mask = rng.random((12, 16)) > 0.4
    det = Detection(1, (0, 0, 16, 12), "circle", "solid", 0.5, mask)
    golden = DetectionArray(stamp_ns=1, width=16, height=12, detections=(det,))
    policy = load_policy()
    assert all(r.within for r in compare_values(topics.DETECTIONS, golden, golden, policy))
    changed = mask.copy()
    flat = changed.reshape(-1)
    flat[rng.choice(flat.size, size=flips, replace=False)] ^= True
    candidate = DetectionArray(
        stamp_ns=1,
        width=16,
        height=12,
        detections=(Detection(1, (0, 0, 16, 12), "circle", "solid", 0.5, changed),),
    )
    results = {r.field: r for r in compare_values(topics.DETECTIONS, golden, candidate, policy)}
    mask_result = results["detections[1].mask"]
    assert mask_result.measure == pytest.approx(mask_iou(mask, changed))
    assert mask_result.within == (mask_iou(mask, changed) >= 0.95)
    assert results["detections[1].category"].within


def test_the_same_config_with_other_model_bytes_is_a_config_difference(tmp_path: Path) -> None:
    """``classify.confusion = "auto"`` (or a weights path) names no bytes: a session that
    ran other tables or weights under the same config must still say so."""
    from grasplog.pipeline.config import default_config
    from grasplog.recorder import SessionInfo, SessionWriter, VirtualClock

    config = default_config()

    def write(name: str, models: list[tuple[str, str]]) -> Path:
        path = tmp_path / name
        with SessionWriter(path, clock=VirtualClock(), session_info=SessionInfo(start_time_ns=0)) as writer:
            writer.set_pipeline(config.canonical_json(), config.sha256(), models)
        return path

    weights = ("segment.learned/segmenter-v8", "a" * 64)
    golden = write("g.mcap", [weights, ("classify.fused/shape-confusion-v8", "b" * 64)])
    same = write("s.mcap", [weights, ("classify.fused/shape-confusion-v8", "b" * 64)])
    other = write("o.mcap", [weights, ("classify.fused/shape-confusion-v8", "c" * 64)])
    assert diff_sessions(golden, same).config_differences == ()
    diffs = diff_sessions(golden, other).config_differences
    assert [(d.key, d.golden, d.candidate) for d in diffs] == [
        ("grasplog.models.classify.fused/shape-confusion-v8", "b" * 12, "c" * 12)
    ]
