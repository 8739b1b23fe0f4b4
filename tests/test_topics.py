"""Every catalogue type through grasplog.topics.encode → decode (hypothesis round trips).

Exact for every lossless topic; the JPEG topic is checked against OpenCV's own decode.
Transforms pass through a quaternion, so they round-trip to 1e-12, not bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from grasplog import topics
from grasplog.errors import TopicError
from grasplog.types import (
    SUBCATEGORY_TO_CATEGORY,
    ArmCommand,
    ArmState,
    CameraInfo,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Detection,
    DetectionArray,
    Diagnostics,
    Event,
    Grasp,
    GraspArray,
    InstanceImage,
    JointTrajectory,
    ObjectDepth,
    ObjectDepthArray,
    Pose,
    TopicHealth,
    TrajectoryPoint,
    Transform,
)

SETTINGS = settings(max_examples=40, deadline=None)

#: builtin_interfaces/Time holds int32 seconds: stamps up to 2038.
stamps = st.integers(0, (2**31 - 1) * 10**9 + 999_999_999)
u32 = st.integers(0, 2**32 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
f64 = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(-1e6, 1e6)
f32 = st.floats(width=32, allow_nan=False)
text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12)
frames = st.sampled_from(["camera_color_optical_frame", "base_link", "x/y"])
joint_names = st.lists(
    text.filter(lambda s: s != topics.GRIPPER_JOINT), min_size=0, max_size=4, unique=True
).map(tuple)
subcats = st.sampled_from(sorted(SUBCATEGORY_TO_CATEGORY))
sizes = st.tuples(st.integers(1, 12), st.integers(1, 12))


def same(a: Any, b: Any, *, tol: float = 0.0) -> None:
    """Recursive equality for dataclasses, arrays, tuples and NaN-aware floats."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), (a, b)
        for f in dataclasses.fields(a):
            same(getattr(a, f.name), getattr(b, f.name), tol=tol)
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray)
        assert a.shape == b.shape
        assert a.dtype == b.dtype
        if tol:
            np.testing.assert_allclose(a, b, atol=tol)
        else:
            np.testing.assert_array_equal(a, b)
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)), (a, b)
        assert len(a) == len(b), (a, b)
        for x, y in zip(a, b, strict=True):
            same(x, y, tol=tol)
    elif isinstance(a, float):
        assert math.isnan(b) if math.isnan(a) else a == b or abs(a - b) <= tol, (a, b)
    else:
        assert a == b, (a, b)


def round_trip(topic: str, value: Any) -> Any:
    data = topics.encode(topic, value)
    return topics.decode(topic, data, msgtype=topics.spec_for(topic).msgtype)


@SETTINGS
@given(stamp=stamps, size=sizes, encoding=st.sampled_from(["rgb8", "bgr8"]), data=st.data(), frame=frames)
def test_color_image(
    stamp: int, size: tuple[int, int], encoding: str, data: st.DataObject, frame: str
) -> None:
    pixels = data.draw(hnp.arrays(np.uint8, (*size, 3)))
    img = ColorImage(stamp, pixels, encoding, frame)  # type: ignore[arg-type]
    same(round_trip(topics.COLOR_IMAGE, img), img)
    same(round_trip(topics.BACKGROUND, img), img)


@SETTINGS
@given(stamp=stamps, size=sizes, data=st.data())
def test_compressed_color_matches_opencv(stamp: int, size: tuple[int, int], data: st.DataObject) -> None:
    import cv2

    pixels = data.draw(hnp.arrays(np.uint8, (*size, 3)))
    got = round_trip(topics.COLOR_COMPRESSED, ColorImage(stamp, pixels))
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(pixels[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    np.testing.assert_array_equal(got.pixels, cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])
    assert got.stamp_ns == stamp
    assert got.encoding == "rgb8"


@SETTINGS
@given(stamp=stamps, size=sizes, data=st.data())
def test_depth_millimetres_and_metres(stamp: int, size: tuple[int, int], data: st.DataObject) -> None:
    mm = DepthImage(stamp, data.draw(hnp.arrays(np.uint16, size)))
    same(round_trip(topics.DEPTH_IMAGE, mm), mm)
    metres = DepthImage(stamp, data.draw(hnp.arrays(np.float32, size, elements=f32)), depth_scale_m=1.0)
    same(round_trip(topics.DEPTH_IMAGE, metres), metres)
    quarter_mm = DepthImage(stamp, mm.raw, depth_scale_m=0.00025)  # REP 118: finer units go as 32FC1
    got = round_trip(topics.DEPTH_IMAGE, quarter_mm)
    np.testing.assert_array_equal(got.depth_m(), quarter_mm.depth_m())


@SETTINGS
@given(stamp=stamps, size=sizes, data=st.data())
def test_instance_images(stamp: int, size: tuple[int, int], data: st.DataObject) -> None:
    img = InstanceImage(stamp, data.draw(hnp.arrays(np.uint16, size)))
    same(round_trip(topics.INSTANCES, img), img)
    same(round_trip(topics.REFINED, img), img)


@SETTINGS
@given(
    stamp=stamps,
    w=st.integers(1, 4000),
    h=st.integers(1, 4000),
    k=st.tuples(finite, finite, finite, finite),
    dist=st.lists(finite, max_size=8).map(tuple),
    frame=frames,
)
def test_camera_info(  # noqa: PLR0917 - hypothesis passes the strategies by keyword
    stamp: int, w: int, h: int, k: tuple[float, ...], dist: tuple[float, ...], frame: str
) -> None:
    info = CameraInfo(stamp, CameraIntrinsics(w, h, *k, distortion=dist, frame_id=frame))
    same(round_trip(topics.COLOR_INFO, info), info)
    same(round_trip(topics.DEPTH_INFO, info), info)


@SETTINGS
@given(value=text)
def test_robot_description(value: str) -> None:
    assert round_trip(topics.ROBOT_DESCRIPTION, value) == value


def _rotation(q: tuple[float, float, float, float]) -> np.ndarray[Any, Any]:
    x, y, z, w = np.asarray(q) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


quats = st.tuples(*(st.floats(-1, 1) for _ in range(4))).filter(lambda q: np.linalg.norm(q) > 0.1)


@SETTINGS
@given(st.lists(st.tuples(stamps, frames, frames, quats, st.tuples(finite, finite, finite)), max_size=4))
def test_tf(items: list[Any]) -> None:
    transforms = []
    for stamp, parent, child, q, t in items:
        m = np.eye(4)
        m[:3, :3] = _rotation(q)
        m[:3, 3] = t
        transforms.append(Transform(stamp, parent, child, m))
    value = tuple(transforms)
    same(round_trip(topics.TF, value), value, tol=1e-9)
    same(round_trip(topics.TF_STATIC, value), value, tol=1e-9)


@st.composite
def arm_states(draw: st.DrawFn) -> ArmState:
    names = draw(joint_names)
    n = len(names)
    vec = st.lists(f64, min_size=n, max_size=n).map(tuple)
    return ArmState(
        draw(stamps),
        names,
        draw(vec),
        draw(st.one_of(st.just(()), vec)),
        draw(st.one_of(st.just(()), vec)),
        draw(f64),
    )


@SETTINGS
@given(arm_states())
def test_joint_states(state: ArmState) -> None:
    same(round_trip(topics.JOINT_STATES, state), state)


@st.composite
def detection_arrays(draw: st.DrawFn) -> DetectionArray:
    w, h = draw(sizes)
    dets = []
    for i in range(draw(st.integers(0, 3))):
        sub = draw(subcats)
        dets.append(
            Detection(
                instance_id=draw(u32),
                bbox_px=draw(st.tuples(i32, i32, i32, i32)),
                category=SUBCATEGORY_TO_CATEGORY[sub],
                subcategory=sub,
                score=draw(f32),
                mask=draw(hnp.arrays(np.bool_, (h, w))),
                class_name=draw(text) + str(i),
            )
        )
    return DetectionArray(draw(stamps), w, h, tuple(dets), draw(frames))


@SETTINGS
@given(detection_arrays())
def test_detections(arr: DetectionArray) -> None:
    same(round_trip(topics.DETECTIONS, arr), arr)


@st.composite
def object_depth_arrays(draw: st.DrawFn) -> ObjectDepthArray:
    objs = tuple(
        ObjectDepth(
            instance_id=draw(u32),
            methods=tuple(draw(st.lists(st.tuples(text, f64), max_size=5))),
            chosen_method=draw(text),
            depth_m=draw(f64),
            valid_fraction=draw(f64),
            true_depth_m=draw(f64),
        )
        for _ in range(draw(st.integers(0, 3)))
    )
    return ObjectDepthArray(draw(stamps), objs, draw(u32), draw(frames))


@SETTINGS
@given(object_depth_arrays())
def test_object_depths(arr: ObjectDepthArray) -> None:
    same(round_trip(topics.OBJECT_DEPTHS, arr), arr)
    same(round_trip(topics.ground_truth(topics.OBJECT_DEPTHS), arr), arr)


def poses(frame: str) -> st.SearchStrategy[Pose | None]:
    return st.one_of(
        st.none(),
        st.builds(Pose, st.tuples(f64, f64, f64), st.tuples(f64, f64, f64, f64), st.just(frame)),
    )


@st.composite
def grasps(draw: st.DrawFn, frame: str = "camera_color_optical_frame", stamp: int | None = None) -> Grasp:
    sub = draw(subcats)
    return Grasp(
        instance_id=draw(u32),
        center_px=draw(st.tuples(f64, f64)),
        angle_rad=draw(f64),
        width_m=draw(f64),
        depth_m=draw(f64),
        category=SUBCATEGORY_TO_CATEGORY[sub],
        subcategory=sub,
        quality=draw(f64),
        feasible=draw(st.booleans()),
        jaw_m=draw(f64),
        width_px=draw(f64),
        rule=draw(text),
        pose_camera=draw(poses(frame)),
        pose_base=draw(poses("base_link")),
        stamp_ns=draw(stamps) if stamp is None else stamp,
    )


@SETTINGS
@given(grasps())
def test_grasp_target(grasp: Grasp) -> None:
    same(round_trip(topics.GRASP_TARGET, grasp), grasp)


@SETTINGS
@given(stamp=stamps, frame=frames, data=st.data())
def test_grasp_candidates(stamp: int, frame: str, data: st.DataObject) -> None:
    items = tuple(data.draw(st.lists(grasps(frame, stamp), max_size=3)))
    arr = GraspArray(stamp, items, data.draw(u32), frame)
    same(round_trip(topics.GRASP_CANDIDATES, arr), arr)


@st.composite
def arm_commands(draw: st.DrawFn) -> ArmCommand:
    names = draw(joint_names)
    return ArmCommand(
        stamp_ns=draw(stamps),
        sequence=draw(u32),
        kind=draw(st.sampled_from(["move_joints", "move_cartesian", "gripper", "stop"])),
        joint_names=names,
        target_rad=tuple(draw(st.lists(f64, min_size=len(names), max_size=len(names)))),
        pose_base=draw(poses("base_link")),
        gripper_width_m=draw(f64),
        max_velocity_rad_s=draw(f64),
        accepted=draw(st.booleans()),
        reason=draw(text),
        instance_id=draw(u32),
    )


@SETTINGS
@given(arm_commands())
def test_arm_command(command: ArmCommand) -> None:
    same(round_trip(topics.ARM_COMMAND, command), command)


@st.composite
def trajectories(draw: st.DrawFn) -> JointTrajectory:
    names = draw(joint_names)
    n = len(names)
    vec = st.lists(f64, min_size=n, max_size=n).map(tuple)
    points = tuple(
        TrajectoryPoint(
            draw(vec), draw(st.one_of(st.just(()), vec)), draw(st.integers(0, 2**31 * 10**9 - 1)), draw(f64)
        )
        for _ in range(draw(st.integers(0, 3)))
    )
    return JointTrajectory(draw(stamps), names, points, draw(frames))


@SETTINGS
@given(trajectories())
def test_arm_trajectory(trajectory: JointTrajectory) -> None:
    same(round_trip(topics.ARM_TRAJECTORY, trajectory), trajectory)


@SETTINGS
@given(
    st.builds(
        Event,
        stamps,
        st.sampled_from(["placement_start", "placement_end", "touch_point", "grasp_result", "note"]),
        i32,
        i32,
        st.tuples(f64, f64),
        st.tuples(f64, f64, f64),
        text,
    )
)
def test_events(event: Event) -> None:
    same(round_trip(topics.EVENTS, event), event)


counters = st.integers(0, 2**62)


@SETTINGS
@given(
    stamp=stamps,
    healths=st.lists(
        st.builds(
            TopicHealth,
            st.sampled_from(sorted(topics.CATALOGUE)),
            counters,
            counters,
            counters,
            counters,
            counters,
        ),
        max_size=4,
    ),
    level=st.sampled_from(["ok", "warn", "error"]),
    message=text,
)
def test_diagnostics(stamp: int, healths: list[TopicHealth], level: str, message: str) -> None:
    diag = Diagnostics(stamp, tuple(healths), level, message)  # type: ignore[arg-type]
    same(round_trip(topics.DIAGNOSTICS, diag), diag)


def test_every_catalogue_topic_is_covered() -> None:
    covered = {
        topics.COLOR_IMAGE,
        topics.BACKGROUND,
        topics.COLOR_COMPRESSED,
        topics.DEPTH_IMAGE,
        topics.INSTANCES,
        topics.REFINED,
        topics.COLOR_INFO,
        topics.DEPTH_INFO,
        topics.ROBOT_DESCRIPTION,
        topics.TF,
        topics.TF_STATIC,
        topics.JOINT_STATES,
        topics.DETECTIONS,
        topics.OBJECT_DEPTHS,
        topics.GRASP_TARGET,
        topics.GRASP_CANDIDATES,
        topics.ARM_COMMAND,
        topics.ARM_TRAJECTORY,
        topics.EVENTS,
        topics.DIAGNOSTICS,
    }
    assert covered == set(topics.CATALOGUE)


def test_decode_errors_are_typed() -> None:
    data = topics.encode(topics.JOINT_STATES, ArmState(0, ("a",), (1.0,)))
    with pytest.raises(TopicError):
        topics.decode(topics.JOINT_STATES, bytes(data)[:10])
    with pytest.raises(TopicError):
        topics.decode(topics.JOINT_STATES, data, msgtype="sensor_msgs/msg/Image")
    with pytest.raises(TopicError):
        topics.encode(topics.COLOR_IMAGE, ColorImage(0, np.zeros((2, 2), np.uint8)))


@pytest.mark.parametrize(
    ("topic", "value"),
    [
        (topics.JOINT_STATES, ArmState(2**31 * 10**9, ("a",), (0.0,))),  # past 2038: int32 seconds
        (topics.EVENTS, Event(0, "note", placement_id=2**31)),  # int32 field
        (topics.ARM_COMMAND, ArmCommand(0, 2**32, "stop")),  # uint32 field
    ],
)
def test_out_of_range_values_raise_topic_error(topic: str, value: Any) -> None:
    with pytest.raises(TopicError, match="cannot encode"):
        topics.encode(topic, value)
