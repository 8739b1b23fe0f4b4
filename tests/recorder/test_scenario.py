"""The demo scenario: seed 000's calibration and object experiments, seed 002's stack."""

from __future__ import annotations

import json
import math
from collections import Counter

import numpy as np
import pytest

from grasplog.datasets.shapes import KIND_CLASSES
from grasplog.errors import InputError
from grasplog.pipeline import geometry as g
from grasplog.recorder.scenario import (
    CALIBRATION_SQUARE_HEIGHT_M,
    demo_scenario,
    marked_points_world,
    square_points_world,
)


@pytest.fixture(scope="module")
def scenario():  # type: ignore[no-untyped-def]
    return demo_scenario(seed=3)


def test_scenario_holds_both_papers_experiments(scenario) -> None:  # type: ignore[no-untyped-def]
    parts = Counter(p.part for p in scenario.placements)
    assert parts == {"calibration": 4, "objects": 24, "stack": 1}
    assert [p.placement_id for p in scenario.placements] == list(range(len(scenario.placements)))
    calib = [p for p in scenario.placements if p.part == "calibration"]
    assert all(len(p.touch_points_world_m) == 3 for p in calib)
    assert [p.reference for p in calib] == [True, False, False, False]
    kinds = Counter(p.objects[0].kind for p in scenario.placements if p.part == "objects")
    assert all(n == 3 for n in kinds.values())
    categories = Counter(KIND_CLASSES[k][0] for k in kinds)
    assert categories == {"long": 2, "circle": 2, "columnar": 2, "blade": 2}
    stack = scenario.placements[-1]
    assert stack.rounds == len(stack.objects) >= 3
    assert {o.kind for o in stack.objects} == {"bottle"}
    assert len({o.color_rgb for o in stack.objects}) == len(stack.objects)
    assert scenario.frame_count == scenario.frames_per_placement * (28 + stack.rounds)


def test_reference_square_sits_on_the_world_origin(scenario) -> None:  # type: ignore[no-untyped-def]
    ref = scenario.placements[0]
    square = ref.objects[0]
    assert square.kind == "calibration_square"
    assert (square.x_m, square.y_m, square.yaw_rad) == (0.03, 0.03, 0.0)
    marked = np.asarray(ref.marked_points_world_m)
    np.testing.assert_allclose(marked, marked_points_world())
    np.testing.assert_allclose(marked[0], [0.0, 0.0, CALIBRATION_SQUARE_HEIGHT_M])
    np.testing.assert_allclose(marked[2], [0.06, 0.06, CALIBRATION_SQUARE_HEIGHT_M])
    info = json.loads(ref.description())
    assert info["reference"] is True
    assert info["side_m"] == 0.06


def test_touch_points_lie_on_their_square(scenario) -> None:  # type: ignore[no-untyped-def]
    for p in scenario.placements[:4]:
        sq = p.objects[0]
        pts = square_points_world(center_m=(sq.x_m, sq.y_m), yaw_rad=sq.yaw_rad)
        for t in p.touch_points_world_m:
            assert float(np.min(np.linalg.norm(pts - np.asarray(t), axis=1))) < 1e-12


def test_measurement_error_is_seeded_and_of_the_injected_size(scenario) -> None:  # type: ignore[no-untyped-def]
    point = (0.1, 0.1, 0.0)
    truth = g.transform_points(scenario.T_base_from_world, point)[0]
    samples = np.array([scenario.measured_touch_base_m(pid, 0, point) - truth for pid in range(2000)])
    assert float(np.std(samples)) == pytest.approx(scenario.touch_sigma_m, rel=0.05)
    assert abs(float(np.mean(samples))) < 1e-4
    np.testing.assert_array_equal(
        scenario.measured_touch_base_m(5, 1, point), scenario.measured_touch_base_m(5, 1, point)
    )


def test_same_seed_same_script_other_seed_other_script() -> None:
    a, b, c = demo_scenario(seed=11), demo_scenario(seed=11), demo_scenario(seed=12)
    assert [p.objects for p in a.placements] == [p.objects for p in b.placements]
    assert [p.objects for p in a.placements] != [p.objects for p in c.placements]


@pytest.mark.parametrize(
    ("arm", "mount"), [("tm5_900", "fixed"), ("open_manipulator_p", "hand"), ("tm5_900", "hand")]
)
def test_every_object_and_the_reference_square_are_in_view(arm: str, mount: str) -> None:
    from grasplog.datasets.camera import CAMERA_PRESETS
    from grasplog.pipeline.kinematics import load_robot

    s = demo_scenario(seed=0, arm=arm, mount=mount)
    robot = load_robot(arm)
    if mount == "hand":
        assert s.T_tool0_from_camera is not None
        assert s.T_world_from_camera is None
        T_wc = (
            g.invert_transform(s.T_base_from_world)
            @ robot.fk(s.observe_q, frame="tool0")
            @ s.T_tool0_from_camera
        )
        # The camera looks down onto the table.
        assert float(T_wc[:3, 2] @ [0, 0, -1.0]) > math.cos(math.radians(30))
    else:
        assert s.T_world_from_camera is not None
        T_wc = s.T_world_from_camera
    intr = CAMERA_PRESETS[s.camera].scaled(s.width, s.height).color.intrinsics(frame_id="c")
    centres = np.array([[o.x_m, o.y_m, 0.0] for p in s.placements for o in p.objects])
    uv = g.project(
        g.transform_points(g.invert_transform(T_wc), np.vstack([centres, marked_points_world()])), intr
    )
    assert np.isfinite(uv).all()
    assert (uv[:, 0] > 0).all()
    assert (uv[:, 0] < s.width).all()
    assert (uv[:, 1] > 0).all()
    assert (uv[:, 1] < s.height).all()


def test_small_scenarios_for_tests_and_goldens() -> None:
    s = demo_scenario(seed=1, width=320, height=240, frames_per_placement=1, parts=("stack",), stack_size=3)
    assert [p.part for p in s.placements] == ["stack"]
    assert s.frame_count == 3
    assert s.width == 320


@pytest.mark.parametrize(
    "kw",
    [
        {"parts": ("calibration", "juggling")},
        {"parts": ()},
        {"frames_per_placement": 0},
        {"camera": "kinect"},
    ],
)
def test_bad_scenario_arguments_say_what_is_wrong(kw: dict[str, object]) -> None:
    with pytest.raises(InputError):
        demo_scenario(seed=0, **kw)  # type: ignore[arg-type]
