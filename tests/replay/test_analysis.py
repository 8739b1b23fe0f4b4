"""The report's tables against numbers known independently of the code under test.

Sessions of the synthetic cell (tests/cell_sessions.py) with exact clicked pixels: the
positioning errors must be the scenario's injected touch measurement errors; the
imputation ranking must be the one the recorded depth and the ground truth give.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest
from cell_sessions import cell_replay, cell_session
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog import topics
from grasplog.pipeline import geometry as g
from grasplog.recorder.scenario import Scenario
from grasplog.replay import analysis
from grasplog.replay import analysis_perception as ap
from grasplog.replay.analysis import SessionData
from grasplog.replay.reader import SessionReader


@pytest.fixture(scope="module")
def fixed(tmp_path_factory: pytest.TempPathFactory) -> tuple[SessionData, Scenario]:
    path, script = cell_session(tmp_path_factory, "fixed")
    return analysis.load_session(path), script


@pytest.fixture(scope="module")
def hand(tmp_path_factory: pytest.TempPathFactory) -> tuple[SessionData, Scenario]:
    path, script = cell_session(tmp_path_factory, "hand")
    return analysis.load_session(path), script


def _injected_error_mm(script: Scenario, placement: int, point: int) -> np.ndarray:
    p = script.placements[placement].touch_points_world_m[point]
    truth = g.transform_points(script.T_base_from_world, np.asarray(p))[0]
    return (script.measured_touch_base_m(placement, point, p) - truth) * 1000.0


# --------------------------------------------------------------------------- positioning


@pytest.mark.parametrize("mount", ["fixed", "hand"])
def test_positioning_errors_are_the_injected_measurement_errors(
    mount: str, fixed: tuple[SessionData, Scenario], hand: tuple[SessionData, Scenario]
) -> None:
    data, script = fixed if mount == "fixed" else hand
    assert data.calibration is not None
    assert data.calibration.mount == mount
    table = analysis.positioning_table(data)
    # 4 calibration placements × 3 touched points (marked PnP points have no measured position).
    assert len(table.rows) == 12
    errs = []
    for row in table.rows:
        placement, point = row[0], row[1]
        injected = _injected_error_mm(script, placement, point)
        err_xyz = np.array(row[8:11], dtype=float)
        assert np.all(np.abs(err_xyz - injected) < 0.5), (row, injected)
        assert math.isclose(row[11], float(np.linalg.norm(injected)), abs_tol=0.5)
        errs.append((placement, float(np.linalg.norm(injected))))
    summary = {r[0]: r for r in analysis.positioning_summary(data).rows}
    for placement in range(4):
        e = np.array([v for p, v in errs if p == placement])
        _, n, mean, mx, rms = summary[placement]
        assert n == 3
        assert mean == pytest.approx(e.mean(), abs=0.5)
        assert mx == pytest.approx(e.max(), abs=0.5)
        assert rms == pytest.approx(math.sqrt(float(np.mean(e**2))), abs=0.5)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 0.35), st.floats(0.05, 0.25), st.floats(0.0, 0.05))
def test_table_point_is_the_ray_through_the_projected_pixel(
    fixed: tuple[SessionData, Scenario], x_m: float, y_m: float, height_m: float
) -> None:
    data, script = fixed
    calib = data.calibration
    assert calib is not None
    assert script.T_world_from_camera is not None
    p_world = np.array([x_m, y_m, height_m])
    uv = g.project(g.transform_points(g.invert_transform(script.T_world_from_camera), p_world), calib.color)[
        0
    ]
    got = analysis.table_point_base(data, float(uv[0]), float(uv[1]), at_ns=0, height_m=height_m)
    assert got is not None
    expected = g.transform_points(script.T_base_from_world, p_world)[0]
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_hand_camera_follows_the_arm(hand: tuple[SessionData, Scenario]) -> None:
    from grasplog.pipeline.kinematics import load_robot

    data, script = hand
    t, state = data.joint_states[len(data.joint_states) // 2]
    robot = load_robot(script.arm)
    by_name = dict(zip(state.joint_names, state.position_rad, strict=True))
    q = [by_name[n] for n in robot.joint_names]
    assert script.T_tool0_from_camera is not None
    T_wc = (
        g.invert_transform(script.T_base_from_world) @ robot.fk(q, frame="tool0") @ script.T_tool0_from_camera
    )
    p_world = np.array([0.12, 0.08, 0.0])
    assert data.calibration is not None
    uv = g.project(g.transform_points(g.invert_transform(T_wc), p_world), data.calibration.color)[0]
    got = analysis.table_point_base(data, float(uv[0]), float(uv[1]), at_ns=t)
    assert got is not None
    np.testing.assert_allclose(got, g.transform_points(script.T_base_from_world, p_world)[0], atol=1e-6)


def test_no_extrinsics_or_no_touch_points_say_so(fixed: tuple[SessionData, Scenario]) -> None:
    data, _ = fixed
    assert data.calibration is not None
    bare = dataclasses.replace(
        data, calibration=dataclasses.replace(data.calibration, T_world_from_camera=None)
    )
    table = analysis.positioning_table(bare)
    assert table.rows == ()
    assert "extrinsics" in table.note
    empty = dataclasses.replace(data, events=[])
    assert analysis.positioning_summary(empty).note
    assert analysis.grasp_table(empty).note


# --------------------------------------------------------------------------- depth


def _independent_seed_errors(path: Path) -> dict[str, float]:
    """Mean error % of skip / delete / median over every true object, from the recorded depth."""
    with SessionReader(path) as reader:
        calib = reader.calibration()
        assert calib is not None
        depth, masks, truth = {}, {}, {}
        wanted = [
            topics.DEPTH_IMAGE,
            topics.ground_truth(topics.DETECTIONS),
            topics.ground_truth(topics.OBJECT_DEPTHS),
        ]
        for m in reader.messages(wanted):
            if m.topic == topics.DEPTH_IMAGE:
                depth[m.value.stamp_ns] = m.value.depth_m()
            elif m.topic == wanted[1]:
                masks[m.value.stamp_ns] = {d.instance_id: d.mask for d in m.value.detections}
            else:
                truth[m.value.stamp_ns] = {o.instance_id: o.true_depth_m for o in m.value.objects}
    errs: dict[str, list[float]] = {"skip": [], "delete": [], "median": []}
    A = np.asarray(calib.color_to_depth)
    for stamp, z in depth.items():
        for iid, mask in masks[stamp].items():
            vs, us = np.nonzero(mask)
            du = np.clip(np.rint(A[0, 0] * us + A[0, 1] * vs + A[0, 2]).astype(int), 0, z.shape[1] - 1)
            dv = np.clip(np.rint(A[1, 0] * us + A[1, 1] * vs + A[1, 2]).astype(int), 0, z.shape[0] - 1)
            vals = z[dv, du].astype(np.float64)
            valid = vals[vals > 0]
            true_m = truth[stamp][iid]
            estimates = {
                "skip": vals.mean(),
                "delete": valid.mean(),
                "median": (valid.sum() + (len(vals) - len(valid)) * np.median(valid)) / len(vals),
            }
            for k, v in estimates.items():
                errs[k].append(abs(v - true_m) / true_m * 100)
    return {k: float(np.mean(v)) for k, v in errs.items()}


def test_imputation_ranks_methods_as_the_ground_truth_does(
    tmp_path_factory: pytest.TempPathFactory, fixed: tuple[SessionData, Scenario]
) -> None:
    data, _ = fixed
    path, _ = cell_session(tmp_path_factory, "fixed")
    expected = _independent_seed_errors(path)
    # The stack's depth has holes: averaging the zeros (skip) is far off.
    assert expected["skip"] > 2 * max(expected["delete"], expected["median"])
    summary = ap.imputation_method_summary(data)
    got = {r[1]: r[3] for r in summary.rows}
    ranks = {r[1]: r[0] for r in summary.rows}
    assert ranks["skip"] > ranks["delete"]
    assert ranks["skip"] > ranks["median"]
    assert ranks["skip"] == max(ranks.values())
    assert got["delete"] == got["mean"]  # seed 002: filling with the mean changes nothing
    # Every pair the ground truth ranks clearly (errors a factor 2 apart) is ranked the same way;
    # closer pairs (delete vs median here) depend on which pixels the segmenter's masks hold.
    clear = [(a, b) for a in expected for b in expected if expected[a] > 2 * expected[b]]
    assert clear, expected
    for worse, better in clear:
        assert got[worse] > got[better], (worse, better, expected, got)
    # The best method is bold; methods that tie with it exactly (delete ≡ mean) are bold too.
    best = min(r[3] for r in summary.rows)
    assert summary.bold == frozenset((i, 3) for i, r in enumerate(summary.rows) if r[3] == best)
    assert (0, 3) in summary.bold


@pytest.mark.parametrize(
    ("rgb", "name"),
    [
        ((200, 40, 40), "red"),
        ((40, 150, 70), "green"),
        ((40, 80, 200), "blue"),
        ((230, 190, 40), "yellow"),
        ((150, 60, 170), "purple"),
        ((240, 240, 235), "white"),
        ((20, 20, 20), "black"),
    ],
)
def test_color_names(rgb: tuple[int, int, int], name: str) -> None:
    pixels = np.tile(np.array(rgb, dtype=np.uint8), (50, 1))
    assert analysis.color_name(pixels) == name
    # Shading (darker by a third) keeps the name of a saturated colour.
    if name not in ("white", "black"):
        assert analysis.color_name((pixels * 0.67).astype(np.uint8)) == name


def test_depth_table_has_the_seed_layout(fixed: tuple[SessionData, Scenario]) -> None:
    data, script = fixed
    table = ap.depth_imputation_table(data)
    # Rows are named by colour, as seed 002 does: the stack's bottles are red, green and blue.
    stack = next(p for p in script.placements if p.part == "stack")
    assert [o.color_rgb for o in stack.objects] == [(200, 40, 40), (40, 150, 70), (40, 80, 200)]
    for label in (r[0] for r in table.rows[:-1]):
        assert re.fullmatch(r"P\d+ (red|green|blue) bottle #\d", label), label
    assert table.columns[:2] == ("object", "real")
    assert table.columns[2::2] == ("skip mean", "delete mean", "mean mean", "median mean", "mode mean")
    *objects, avg = table.rows
    assert objects
    assert avg[0] == "Avg. error %"
    for r, row in enumerate(table.rows):
        errs = [row[c] for c in range(3, len(row), 2)]
        best = min(errs)
        assert {c for (rr, c) in table.bold if rr == r} == {
            3 + 2 * i for i, e in enumerate(errs) if e == best
        }
    for c in range(3, len(avg), 2):
        assert avg[c] == pytest.approx(np.mean([row[c] for row in objects]), abs=0.01)
    for row in objects:
        real = row[1]
        for c in range(2, len(row), 2):
            assert row[c + 1] == pytest.approx(abs(row[c] - real) / real * 100, abs=0.05)


# --------------------------------------------------------------------------- grasps, recognition


def test_grasp_table_compares_target_and_truth(fixed: tuple[SessionData, Scenario]) -> None:
    data, script = fixed
    table = analysis.grasp_table(data)
    stack = [p for p in analysis.placements(data) if p.part == "stack"]
    assert [r[0] for r in table.rows] == [p.placement_id for p in stack]
    col = table.columns.index
    for row, p in zip(table.rows, stack, strict=True):
        pos = np.array([row[col("x")], row[col("y")], row[col("z")]])
        truth = np.array([row[col("truth x")], row[col("truth y")], row[col("truth z")]])
        if np.all(np.isfinite(truth)):
            assert row[col("err")] == pytest.approx(float(np.linalg.norm(pos - truth)), abs=0.2)
        else:  # the target matches no true object (mask IoU < 0.5): no truth to compare with
            assert math.isnan(row[col("err")])
            assert row[col("Cornell")] == "0/1"
        assert row[col("Cornell")] in ("0/1", "1/1")
        assert p.grasp_result is not None
        assert row[col("grip")] == (
            "yes" if p.grasp_result["success"] else f"no ({p.grasp_result['reason']})"
        )
    (summary,) = analysis.grasp_summary(data).rows
    assert summary[0] == "bottle"
    assert summary[1] == len(stack)
    hits = sum(int(r[col("Cornell")][0]) for r in table.rows)
    assert summary[4].startswith(f"{hits}/{len(stack)}")
    assert script.placements[-1].part == "stack"
    # The ground truth's own grasps as the pipeline's: no error, every frame a Cornell match.
    perfect = dataclasses.replace(data, detections=data.truth_detections, grasps=data.truth_grasps)
    rows = analysis.grasp_table(perfect).rows
    assert len(rows) == len(stack)
    for row in rows:
        assert row[col("err")] == 0.0
        assert row[col("Cornell")] == "1/1"
        assert row[col("category")] == "plain"  # lying bottles
    (best,) = analysis.grasp_summary(perfect).rows
    assert best[2:5] == (0.0, 0.0, f"{len(stack)}/{len(stack)} (100 %)")


def test_recognition_of_perfect_predictions_is_complete(fixed: tuple[SessionData, Scenario]) -> None:
    data, _ = fixed
    perfect = dataclasses.replace(data, detections=dict(data.truth_detections), path=Path("perfect.mcap"))
    table = ap.recognition_table([data, perfect])
    assert table.columns[1:] == (
        f"{data.name} rate",
        f"{data.name} score",
        f"{data.name} IoU",
        "perfect rate",
        "perfect score",
        "perfect IoU",
    )
    rows = {r[0]: r for r in table.rows}
    n_truth = sum(
        sum(1 for d in t.detections if d.class_name == "bottle") for t in data.truth_detections.values()
    )
    assert rows["bottle"][4] == f"{n_truth}/{n_truth} (100 %)"
    assert rows["bottle"][6] == 1.0
    assert rows["mask AP50"][4] == 1.0
    assert rows["mask AP50:95"][4] == 1.0
    assert 0.0 <= rows["mask AP50"][1] <= 1.0
    recognised = int(rows["bottle"][1].split("/")[0])
    assert recognised <= n_truth


# --------------------------------------------------------------------------- timing, health


def test_timing_reads_replay_and_live_records(
    tmp_path_factory: pytest.TempPathFactory, fixed: tuple[SessionData, Scenario]
) -> None:
    data, _ = fixed
    assert ap.timing_table([data]).rows == ()
    assert "replay" in ap.timing_table([data]).note
    replay = analysis.load_session(cell_replay(tmp_path_factory, "fixed"))
    live = dataclasses.replace(data, timing={"segment": "12.500", "depth": "0.250"})
    table = ap.timing_table([live, replay])
    live_rows = [r for r in table.rows if r[0] == live.name]
    assert [(r[1], r[4]) for r in live_rows] == [("depth", 0.25), ("segment", 12.5)]
    replay_rows = {r[1]: r for r in table.rows if r[0] == replay.name}
    frames = len(data.grasps)
    assert replay_rows["segment"][2] == frames
    assert replay_rows["segment"][3] > 0
    assert replay_rows["segment"][5] >= replay_rows["segment"][3]


def test_health_counts_every_recorded_message(tmp_path_factory: pytest.TempPathFactory) -> None:
    path, _ = cell_session(tmp_path_factory, "fixed")
    table = ap.health_table(analysis.load_session(path))
    with SessionReader(path) as reader:
        counts = {t: s.count for t, s in reader.topics().items()}
    *per_topic, total = table.rows
    for row in per_topic:
        assert row[1] == row[2] == counts[row[0]]
        assert row[3] == 0
    # Every topic but the recorder's own /diagnostics is counted.
    assert set(counts) - {r[0] for r in per_topic} <= {topics.DIAGNOSTICS}
    n = sum(counts[r[0]] for r in per_topic)
    assert total[:4] == ("all topics", n, n, 0)
