"""Tolerance policies (TOML) and the semantic metrics their rules are measured with."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.errors import InputError
from grasplog.replay.tolerances import (
    Rule,
    axis_difference_rad,
    box_iou,
    cornell_criterion,
    default_policy_text,
    depth_difference_mm,
    instance_worst_iou,
    load_policy,
    mask_iou,
    quaternion_angle_rad,
)
from grasplog.types import Grasp

# --------------------------------------------------------------------------- policy


def test_defaults_are_documented_and_cover_every_pipeline_topic() -> None:
    from grasplog.topics import PIPELINE_TOPICS

    policy = load_policy()
    text = default_policy_text()
    for topic in PIPELINE_TOPICS:
        assert f'[topic."{topic}"]' in text
        assert policy.compares_fields(topic)
    assert policy.rule("/grasp/target", "position_m") == Rule("abs_mm", 2.0)
    assert policy.rule("/perception/detections", "category") == Rule("exact")
    assert policy.topic("/diagnostics").ignore
    assert policy.topic("/camera/color/image_raw").bytes_only


def test_a_file_is_laid_over_the_defaults_field_by_field(tmp_path: Path) -> None:
    path = tmp_path / "t.toml"
    path.write_text(
        '[topic."/grasp/target"]\nposition_m = {abs = 0.002}\nangle_rad = {abs_deg = 2}\n'
        "rectangle = {cornell = true, iou = 0.3}\n"
        '[topic."/camera/depth/image_rect_raw"]\ndepth_m = {valid_mm = 2}\n'
    )
    policy = load_policy(path)
    assert policy.rule("/grasp/target", "position_m") == Rule("abs", 0.002)
    assert policy.rule("/grasp/target", "angle_rad") == Rule("abs_deg", 2.0)
    assert policy.rule("/grasp/target", "rectangle") == Rule("cornell", 0.3, angle_deg=30.0)
    assert policy.rule("/grasp/target", "width_m") == Rule("abs_mm", 1.0)  # untouched default
    assert policy.compares_fields("/camera/depth/image_rect_raw")  # naming a field rule compares fields
    assert "t.toml" in policy.source


def test_ground_truth_mirrors_share_their_base_topic_rules() -> None:
    policy = load_policy()
    assert policy.rule("/ground_truth/perception/detections", "mask") == policy.rule(
        "/perception/detections", "mask"
    )


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('[topic."/grasp/target"]\nposition = {abs = 1}\n', "no comparable field 'position'"),
        ('[topic."/grasp/target"]\nposition_m = {within = 1}\n', "unknown rule 'within'"),
        ('[topic."/grasp/target"]\ncategory = {abs = 1}\n', "does not apply to a label field"),
        ('[topic."/perception/detections"]\nmask = {abs_mm = 1}\n', "does not apply to a mask field"),
        ('[topic."/grasp/target"]\nwidth_m = {abs = -1}\n', "limit >= 0"),
        ('[topic."/grasp/target"]\nwidth_m = {abs = 1, rel = 2}\n', "exactly one"),
        ('[topics."/grasp/target"]\n', "unknown table"),
        ('[topic."/camera/color/image_raw"]\npixels = {abs = 1}\n', "no comparable field"),
        ("not toml =", "not readable TOML"),
    ],
)
def test_mistakes_in_a_policy_are_errors(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        load_policy(path)


def test_a_missing_policy_file_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        load_policy(tmp_path / "none.toml")


@pytest.mark.parametrize(
    ("rule", "measure", "ok"),
    [
        (Rule("abs", 1.0), 1.0, True),
        (Rule("abs", 1.0), 1.0001, False),
        (Rule("iou", 0.9), 0.9, True),
        (Rule("iou", 0.9), 0.89, False),
        (Rule("cornell", 0.25), 0.25, False),
        (Rule("cornell", 0.25), 0.26, True),
        (Rule("exact"), 0.0, True),
        (Rule("exact"), 1.0, False),
        (Rule("abs_mm", 2.0), math.nan, False),
        (Rule("ignore"), math.inf, True),
    ],
)
def test_rules_accept_by_their_bound(rule: Rule, measure: float, ok: bool) -> None:
    assert rule.accepts(measure) is ok


# --------------------------------------------------------------------------- metrics

boxes = st.tuples(st.integers(0, 50), st.integers(0, 50), st.integers(0, 50), st.integers(0, 50)).map(
    lambda b: (min(b[0], b[2]), min(b[1], b[3]), max(b[0], b[2]), max(b[1], b[3]))
)


@settings(deadline=None, max_examples=60)
@given(boxes, boxes)
def test_box_iou_is_symmetric_and_bounded(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> None:
    iou = box_iou(a, b)
    assert 0.0 <= iou <= 1.0
    assert iou == box_iou(b, a)
    assert box_iou(a, a) == 1.0


def test_box_iou_of_known_boxes() -> None:
    assert box_iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert box_iou((0, 0, 10, 10), (10, 10, 20, 20)) == 0.0


@settings(deadline=None, max_examples=60)
@given(st.integers(0, 2**32 - 1))
def test_mask_iou_matches_counts(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.random((12, 9)) > 0.5
    b = rng.random((12, 9)) > 0.5
    union = np.count_nonzero(a | b)
    expected = 1.0 if union == 0 else np.count_nonzero(a & b) / union
    assert mask_iou(a, b) == pytest.approx(expected)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(a, b[:, :5]) == 0.0


def test_instance_worst_iou_names_the_worst_instance() -> None:
    a = np.zeros((10, 10), np.uint16)
    a[0:4, 0:4] = 1
    a[6:10, 6:10] = 2
    b = a.copy()
    b[6:10, 6:8] = 0  # instance 2 loses half its pixels
    worst, worst_id = instance_worst_iou(a, b)
    assert worst_id == 2
    assert worst == pytest.approx(0.5)
    assert instance_worst_iou(a, a) == (1.0, 0)
    c = a.copy()
    c[c == 1] = 3  # instance 1 renamed: both ids have IoU 0
    assert instance_worst_iou(a, c)[0] == 0.0


def test_depth_difference_counts_only_pixels_valid_in_both() -> None:
    e = np.full((4, 4), 0.5, np.float32)
    a = e.copy()
    a[0, 0] = 0.503  # 3 mm off
    a[1, 1] = 0.0  # a hole in the candidate: a validity difference, not a depth one
    e[2, 2] = 0.0
    a[2, 2] = 9.0
    worst_mm, mismatched = depth_difference_mm(e, a)
    assert worst_mm == pytest.approx(3.0, abs=1e-3)
    assert mismatched == 2
    assert depth_difference_mm(e, a[:2])[0] == math.inf


@settings(deadline=None, max_examples=60)
@given(st.floats(-10, 10), st.floats(-10, 10), st.integers(-3, 3))
def test_axis_difference_is_modulo_pi(a: float, b: float, turns: int) -> None:
    d = axis_difference_rad(a, b)
    assert 0.0 <= d <= math.pi / 2 + 1e-12
    assert axis_difference_rad(a + turns * math.pi, b) == pytest.approx(d, abs=1e-9)


@settings(deadline=None, max_examples=60)
@given(
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda q: sum(v * v for v in q) > 0.01
    )
)
def test_a_quaternion_and_its_negation_are_one_rotation(q: tuple[float, float, float, float]) -> None:
    neg = tuple(-v for v in q)
    assert quaternion_angle_rad(q, neg) == pytest.approx(0.0, abs=1e-6)


def test_quaternion_angle_of_a_known_rotation() -> None:
    half = math.radians(10) / 2
    rotated = (0.0, 0.0, math.sin(half), math.cos(half))
    assert math.degrees(quaternion_angle_rad((0, 0, 0, 1), rotated)) == pytest.approx(10.0)


def _grasp(u: float, angle: float) -> Grasp:
    return Grasp(
        instance_id=1,
        center_px=(u, 50.0),
        angle_rad=angle,
        width_m=0.04,
        depth_m=0.5,
        category="long",
        subcategory="long",
        jaw_m=0.02,
        width_px=40.0,
    )


def test_cornell_criterion() -> None:
    same_iou, same_angle = cornell_criterion(_grasp(50, 0.1), _grasp(50, 0.1))
    assert same_iou == pytest.approx(1.0)
    assert same_angle == pytest.approx(0.0)
    shifted, _ = cornell_criterion(_grasp(50, 0.0), _grasp(60, 0.0))  # 10 px along a 40 px opening
    assert shifted == pytest.approx(30 / 50)
    turned, angle = cornell_criterion(_grasp(50, 0.0), _grasp(50, math.radians(45)))
    assert turned == 0.0
    assert angle == pytest.approx(45.0)
    flipped, _ = cornell_criterion(_grasp(50, math.pi / 2 - 0.01), _grasp(50, -math.pi / 2 + 0.01))
    assert flipped > 0.9  # one axis, seen from both ends
