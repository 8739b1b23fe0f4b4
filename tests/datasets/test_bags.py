"""Bag import and export against real bags (a PR2's ROS 1 bag, ros2/rosbag2's test bags)."""

from __future__ import annotations

import dataclasses
import functools
import sqlite3
from contextlib import closing
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability
from ruamel.yaml import YAML
from session_samples import tiny_calibration, write_tiny_session

from grasplog import topics
from grasplog.cli import main
from grasplog.datasets.bag_types import conversion_store, ros1_typestore
from grasplog.datasets.bags import (
    RENAME_PREFIX,
    BagTopic,
    default_destination,
    export_session,
    import_bag,
    plan_topics,
)
from grasplog.errors import InputError
from grasplog.replay.reader import Message, SessionReader
from grasplog.rosmsg import typestore
from grasplog.types import ArmState, CameraInfo, CameraIntrinsics

DATA = Path(__file__).parent.parent / "data" / "ros_bags"
PR2_BAG = DATA / "pr2_camera_info_pr1040" / "pr1040_camera_info.bag"
TALKER = DATA / "rosbag2_fixtures_SYNTHETIC"

#: PROVENANCE.md's table of the PR2 bag: topic → (count, fx of its first message).
PR2_TOPICS = {
    "/kinect_head/rgb/camera_info": (295, 525.0),
    "/kinect_head/depth/camera_info": (295, 575.81573486),
    "/narrow_stereo/left/camera_info": (29, 925.66),
    "/narrow_stereo/right/camera_info": (29, 927.53),
    "/wide_stereo/left/camera_info": (28, 423.52),
    "/wide_stereo/right/camera_info": (28, 421.67),
    "/l_forearm_cam/camera_info": (29, 425.19),
    "/r_forearm_cam/camera_info": (30, 425.83),
    "/prosilica/camera_info": (43, 2272.52),
}
#: ROS 1 md5sums every ROS 1 tool knows (from the real message packages).
ROS1_MD5 = {
    "sensor_msgs/msg/Image": "060021388200f6f0f447d0fcd9c64743",
    "sensor_msgs/msg/CameraInfo": "c9a58c1b0b154e0e6da7578cb991d214",
    "sensor_msgs/msg/JointState": "3066dcd76a6cfaef579bd0f34173e9fd",
    "std_msgs/msg/String": "992ce8a1687cec8c8bd883ec73ca41d1",
    "tf2_msgs/msg/TFMessage": "94810edda583a504dfda3829e70d7eec",
}


def _messages(path: Path, topic: str | None = None) -> list[Message]:
    with SessionReader(path) as reader:
        return list(reader.messages(None if topic is None else [topic]))


def _ros2_decoded(path: Path, topic: str) -> list[Any]:
    """Messages of ``topic`` decoded by mcap-ros2 from the schema text alone (no grasplog)."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [decoded for _, _, _, decoded in reader.iter_decoded_messages(topics=[topic])]


def _plain(msg: Any) -> Any:
    """A rosbags message as nested lists (field names dropped, ROS 1 ``seq`` dropped)."""
    if isinstance(msg, np.ndarray):
        return msg
    if isinstance(msg, list | tuple):
        return [_plain(m) for m in msg]
    if dataclasses.is_dataclass(msg):
        fields = [f.name for f in dataclasses.fields(msg)]
        if getattr(msg, "__msgtype__", "") == "std_msgs/msg/Header" and fields[0] == "seq":
            fields = fields[1:]
        return [_plain(getattr(msg, name)) for name in fields]
    return msg


# --------------------------------------------------------------------------- import


def test_pr2_ros1_bag_imports_every_camera_info_with_real_intrinsics(tmp_path: Path) -> None:
    out = tmp_path / "pr2.mcap"
    report = import_bag(PR2_BAG, out, show_progress=False)

    assert report.source_format == "rosbag1"
    assert report.total_messages == 806
    assert {t.plan.source: t.messages for t in report.topics} == {k: v[0] for k, v in PR2_TOPICS.items()}
    assert report.counts()[topics.COLOR_INFO] == 295
    assert report.counts()[topics.DEPTH_INFO] == 295
    assert len(report.by_action("copied")) == 7
    assert "806 messages on 9 topics" in report.summary()
    with SessionReader(out) as reader:
        counts = {name: t.count for name, t in reader.topics().items() if name != topics.DIAGNOSTICS}
        calib = reader.calibration()
    assert sum(counts.values()) == 806
    assert counts[topics.COLOR_INFO] == counts[topics.DEPTH_INFO] == 295
    assert calib is not None
    assert (calib.color.fx, calib.color.fy, calib.color.cx, calib.color.cy) == (525.0, 525.0, 319.5, 239.5)
    assert calib.color.frame_id == "head_mount_kinect_rgb_optical_frame"
    assert calib.depth.fx == pytest.approx(575.81573486)
    assert calib.depth.frame_id == "head_mount_kinect_ir_optical_frame"
    # colour (319.5, 239.5) is the depth camera's principal point (315, 237).
    np.testing.assert_allclose(calib.color_to_depth @ [319.5, 239.5, 1.0], [315.0, 237.0])

    # Mapped messages keep the bag's log times and carry the header stamps as publish times.
    with AnyReader([PR2_BAG]) as bag:
        conns = [c for c in bag.connections if c.topic == "/kinect_head/rgb/camera_info"]
        originals = [(t, bag.deserialize(raw, c.msgtype)) for c, t, raw in bag.messages(connections=conns)]
    imported = _messages(out, topics.COLOR_INFO)
    assert [m.log_time_ns for m in imported] == [t for t, _ in originals]
    stamps = [o.header.stamp.sec * 1_000_000_000 + o.header.stamp.nanosec for _, o in originals]
    assert [m.publish_time_ns for m in imported] == stamps
    assert all(m.value.intrinsics.fx == 525.0 for m in imported)


@pytest.mark.parametrize("topic", ["/prosilica/camera_info", "/narrow_stereo/left/camera_info"])
def test_copied_ros1_topics_decode_with_a_ros2_tool(tmp_path: Path, topic: str) -> None:
    out = tmp_path / "pr2.mcap"
    import_bag(PR2_BAG, out, show_progress=False)
    decoded = _ros2_decoded(out, topic)
    count, fx = PR2_TOPICS[topic]
    assert len(decoded) == count
    assert decoded[0].k[0] == pytest.approx(fx, abs=0.01)
    assert decoded[0].width == 640 or topic == "/prosilica/camera_info"
    with AnyReader([PR2_BAG]) as bag:
        conns = [c for c in bag.connections if c.topic == topic]
        originals = [bag.deserialize(raw, c.msgtype) for c, _, raw in bag.messages(connections=conns)]
    assert [list(d.d) for d in decoded] == [o.D.tolist() for o in originals]
    assert [d.header.frame_id for d in decoded] == [o.header.frame_id for o in originals]


def _storage_messages(bag: Path) -> list[tuple[str, int, bytes]]:
    """Every message of a rosbag2 fixture, read with sqlite3 or mcap directly (not rosbags)."""
    if (bag / "talker.db3").exists():
        with closing(sqlite3.connect(f"file:{bag / 'talker.db3'}?immutable=1", uri=True)) as db:
            rows = db.execute(
                "SELECT topics.name, timestamp, data FROM messages JOIN topics ON topics.id = topic_id"
            ).fetchall()
        return sorted((str(n), int(t), bytes(d)) for n, t, d in rows)
    with (bag / "talker.mcap").open("rb") as f:
        return sorted((c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages())


@pytest.mark.parametrize("fixture", ["talker_mcap", "talker_sqlite3"])
def test_rosbag2_bags_copy_string_and_log_through_unchanged(tmp_path: Path, fixture: str) -> None:
    bag = TALKER / fixture
    out = tmp_path / "talker.mcap"
    report = import_bag(bag, out, show_progress=False)

    assert report.source_format == ("rosbag2-mcap" if fixture == "talker_mcap" else "rosbag2-sqlite3")
    plans = {t.plan.source: (t.plan.action, t.plan.destination, t.messages) for t in report.topics}
    assert plans == {
        "/topic": ("copied", "/topic", 10),
        "/rosout": ("copied", "/rosout", 10),
        "/parameter_events": ("empty", "", 0),
    }
    copied = [
        (m.topic, m.log_time_ns, bytes(m.data)) for m in _messages(out) if m.topic != topics.DIAGNOSTICS
    ]
    assert sorted(copied) == _storage_messages(bag)
    with SessionReader(out) as reader:
        types = {name: t.msgtype for name, t in reader.topics().items()}
    assert types["/topic"] == "std_msgs/msg/String"
    assert types["/rosout"] == "rcl_interfaces/msg/Log"
    # The sqlite3 bag's stored definitions are stubs ("uint8 level" for Log): the session
    # carries the standard ones, so a ROS 2 tool decodes every message.
    strings = _ros2_decoded(out, "/topic")
    assert [s.data for s in strings] == [f"Hello, world! {i}" for i in range(10)]
    logs = _ros2_decoded(out, "/rosout")
    assert [log.msg for log in logs] == [f"Publishing: 'Hello, world! {i}'" for i in range(10)]
    assert {log.name for log in logs} == {"minimal_publisher"}


def test_import_selects_topics_and_skips_unmapped(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    report = import_bag(
        PR2_BAG,
        out,
        topics=["/kinect_head/rgb/camera_info", "/prosilica/camera_info"],
        unmapped="skip",
        show_progress=False,
    )
    assert {t.plan.source: t.plan.action for t in report.topics} == {
        "/kinect_head/rgb/camera_info": "mapped",
        "/prosilica/camera_info": "skipped",
    }
    assert report.total_messages == 295
    assert "1 skipped (43 messages)" in report.summary()
    with SessionReader(out) as reader:
        assert set(reader.topics()) == {topics.COLOR_INFO, topics.DIAGNOSTICS}


def test_topic_map_sends_a_topic_to_a_chosen_destination(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    report = import_bag(
        PR2_BAG,
        out,
        topics=["/kinect_head/rgb/camera_info", "/prosilica/camera_info"],
        topic_map={"/prosilica/camera_info": topics.COLOR_INFO},
        show_progress=False,
    )
    by_source = {t.plan.source: (t.plan.action, t.plan.destination) for t in report.topics}
    assert by_source["/prosilica/camera_info"] == ("mapped", topics.COLOR_INFO)
    assert by_source["/kinect_head/rgb/camera_info"] == ("copied", "/kinect_head/rgb/camera_info")
    with SessionReader(out) as reader:
        calib = reader.calibration()
    assert calib is not None
    assert calib.color.width == 2448
    assert calib.color.fx == pytest.approx(2272.52, abs=0.01)


@pytest.mark.parametrize(
    ("topic_map", "match"),
    [
        ({"/nope": "/x"}, "not among the bag's"),
        ({"/prosilica/camera_info": topics.COLOR_IMAGE}, "carries sensor_msgs/msg/Image"),
        ({"/prosilica/camera_info": "relative"}, "must be a topic name"),
    ],
)
def test_bad_topic_maps_are_refused(tmp_path: Path, topic_map: dict[str, str], match: str) -> None:
    with pytest.raises(InputError, match=match):
        import_bag(PR2_BAG, tmp_path / "s.mcap", topic_map=topic_map, show_progress=False)
    assert not (tmp_path / "s.mcap").exists()


def test_not_a_bag_and_an_empty_folder_are_one_line_input_errors(tmp_path: Path) -> None:
    text = tmp_path / "notes.bag"
    text.write_text("not a bag\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    for bad in (text, empty, tmp_path / "missing", DATA / "pr2_camera_info_pr1040" / "pr2eus_package.xml"):
        with pytest.raises(InputError) as info:
            import_bag(bad, tmp_path / "s.mcap", show_progress=False)
        assert "\n" not in str(info.value)
        assert str(bad) in str(info.value)
    assert not (tmp_path / "s.mcap").exists()


# --------------------------------------------------------------------------- planning


@pytest.mark.parametrize(
    ("name", "msgtype", "hint", "expected"),
    [
        ("/camera/color/image_raw", "sensor_msgs/msg/Image", "rgb8", topics.COLOR_IMAGE),
        ("/camera/rgb/image_color", "sensor_msgs/msg/Image", "bgr8", topics.COLOR_IMAGE),
        ("/camera/rgb/image_color", "sensor_msgs/msg/Image", "bgra8", ""),
        ("/camera/depth_registered/image_raw", "sensor_msgs/msg/Image", "16UC1", topics.DEPTH_IMAGE),
        ("/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", "32FC1", topics.DEPTH_IMAGE),
        ("/camera/depth/image_raw", "sensor_msgs/msg/Image", "rgb8", ""),
        ("/kinect_head/rgb/camera_info", "sensor_msgs/msg/CameraInfo", "", topics.COLOR_INFO),
        ("/kinect_head/depth/camera_info", "sensor_msgs/msg/CameraInfo", "", topics.DEPTH_INFO),
        ("/wide_stereo/left/camera_info", "sensor_msgs/msg/CameraInfo", "", ""),
        ("/rgb/image_raw/compressed", "sensor_msgs/msg/CompressedImage", "jpeg", topics.COLOR_COMPRESSED),
        ("/depth/image_raw/compressedDepth", "sensor_msgs/msg/CompressedImage", "16UC1; png", ""),
        ("/robot/joint_states", "sensor_msgs/msg/JointState", "", topics.JOINT_STATES),
        ("/tf", "tf/msg/tfMessage", "", topics.TF),
        ("/robot_description", "std_msgs/msg/String", "", topics.ROBOT_DESCRIPTION),
        ("/chatter", "std_msgs/msg/String", "", ""),
    ],
)
def test_default_destinations_of_common_names(name: str, msgtype: str, hint: str, expected: str) -> None:
    assert default_destination(BagTopic(name, msgtype, 1, hint)) == expected


def test_planner_pairs_camera_info_with_the_chosen_image_and_renames_misfits() -> None:
    bag = [
        BagTopic("/a/rgb/image_raw", "sensor_msgs/msg/Image", 3, "rgb8"),
        BagTopic("/a/rgb/camera_info", "sensor_msgs/msg/CameraInfo", 3),
        BagTopic("/b/color/camera_info", "sensor_msgs/msg/CameraInfo", 3),
        BagTopic("/camera/color/image_raw", "sensor_msgs/msg/Image", 3, "mono8"),
        BagTopic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", 2),
        BagTopic("/empty", "std_msgs/msg/String", 0),
    ]
    plans = plan_topics(bag)
    assert plans["/a/rgb/image_raw"].destination == topics.COLOR_IMAGE
    assert plans["/a/rgb/camera_info"].destination == topics.COLOR_INFO
    assert plans["/b/color/camera_info"].action == "copied"
    # A grasplog name whose content does not fit is kept under /bag, not mis-decoded.
    assert plans["/camera/color/image_raw"].action == "renamed"
    assert plans["/camera/color/image_raw"].destination == RENAME_PREFIX + topics.COLOR_IMAGE
    assert plans["/diagnostics"].destination == RENAME_PREFIX + "/diagnostics"
    assert plans["/empty"].action == "empty"


# --------------------------------------------------------------------------- export


def _bag_messages(bag: Path) -> tuple[dict[str, list[tuple[int, Any, bytes]]], dict[str, Any]]:
    """Per topic (log time, deserialized message, raw bytes), and connections by topic."""
    out: dict[str, list[tuple[int, Any, bytes]]] = {}
    with AnyReader([bag]) as reader:
        connections = {c.topic: c for c in reader.connections}
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_ns, reader.deserialize(raw, conn.msgtype), raw))
    return out, connections


@pytest.mark.parametrize(
    ("bag_format", "name"), [("rosbag2", "bag2"), ("rosbag2-sqlite3", "bag2s"), ("rosbag1", "bag1.bag")]
)
def test_export_writes_every_message_readable_by_rosbags(tmp_path: Path, bag_format: Any, name: str) -> None:
    session = write_tiny_session(tmp_path / "tiny.mcap")
    out = tmp_path / name
    report = export_session(session, out, bag_format=bag_format, show_progress=False)

    originals = _messages(session)
    expected: dict[str, list[Message]] = {}
    for m in originals:
        expected.setdefault(m.topic, []).append(m)
    assert report.counts() == {t: len(ms) for t, ms in expected.items()}
    bag, connections = _bag_messages(out)
    assert set(bag) == set(expected)
    for topic, msgs in expected.items():
        got = bag[topic]
        assert [t for t, _, _ in got] == [m.log_time_ns for m in msgs], topic
        assert connections[topic].msgtype == msgs[0].msgtype
        for (_, value, raw), original in zip(got, msgs, strict=True):
            want = typestore().deserialize_cdr(bytes(original.data), original.msgtype)
            np.testing.assert_equal(_plain(value), _plain(want), err_msg=topic)
            if bag_format != "rosbag1":
                assert raw == bytes(original.data)
    if bag_format == "rosbag1":
        for topic, conn in connections.items():
            md5 = ROS1_MD5.get(conn.msgtype) or ros1_typestore().generate_msgdef(conn.msgtype)[1]
            assert conn.digest == md5, topic
        assert "uint32 seq" in connections[topics.DETECTIONS].msgdef.data
        assert connections[topics.TF_STATIC].ext.latching == 1
    else:
        yaml = YAML(typ="safe").load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert yaml["version"] == 9
        assert yaml["storage_identifier"] == ("mcap" if bag_format == "rosbag2" else "sqlite3")
        assert yaml["message_count"] == len(originals)
        listed = {t["topic_metadata"]["name"]: t for t in yaml["topics_with_message_count"]}
        assert {k: v["message_count"] for k, v in listed.items()} == report.counts()
        grasp = listed[topics.GRASP_TARGET]["topic_metadata"]
        assert grasp["type"] == "grasplog_msgs/msg/Grasp"
        assert grasp["type_description_hash"] == typestore().hash_rihs01("grasplog_msgs/msg/Grasp")
        assert "grasplog.calibration" in yaml["custom_data"]
        latched = connections[topics.TF_STATIC].ext.offered_qos_profiles
        assert [q.durability for q in latched] == [QosDurability.TRANSIENT_LOCAL]


@pytest.mark.parametrize(
    ("bag_format", "name"), [("rosbag2", "bag2"), ("rosbag2-sqlite3", "bag2s"), ("rosbag1", "bag1.bag")]
)
def test_session_to_bag_to_session_keeps_every_decoded_message(
    tmp_path: Path, bag_format: Any, name: str
) -> None:
    session = write_tiny_session(tmp_path / "tiny.mcap", frames=3)
    bag = tmp_path / name
    export_session(session, bag, bag_format=bag_format, show_progress=False)
    back = tmp_path / "back.mcap"
    report = import_bag(bag, back, show_progress=False)
    assert {t.plan.action for t in report.topics} == {"mapped"}

    def by_topic(path: Path) -> dict[str, list[Message]]:
        out: dict[str, list[Message]] = {}
        for m in _messages(path):
            out.setdefault(m.topic, []).append(m)
        return out

    before, after = by_topic(session), by_topic(back)
    assert set(before) == set(after)
    for topic, msgs in before.items():
        # The importing writer adds its own recorder health at close.
        got = after[topic][: len(msgs)] if topic == topics.DIAGNOSTICS else after[topic]
        assert len(got) == len(msgs), topic
        for a, b in zip(msgs, got, strict=True):
            assert (a.log_time_ns, a.publish_time_ns, a.msgtype) == (
                b.log_time_ns,
                b.publish_time_ns,
                b.msgtype,
            )
            assert bytes(a.data) == bytes(b.data), topic
            np.testing.assert_equal(_fields(a.value), _fields(b.value), err_msg=topic)
    with SessionReader(session) as s, SessionReader(back) as r:
        calib, restored = s.calibration(), r.calibration()
        assert calib is not None
        assert restored is not None
        assert restored.color == calib.color
        assert restored.depth == calib.depth
        if bag_format != "rosbag1":  # rosbag2 keeps the session's metadata in custom_data
            assert r.pipeline_config() == s.pipeline_config()
            np.testing.assert_equal(restored.T_world_from_camera, tiny_calibration().T_world_from_camera)


def _fields(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _fields(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_fields(v) for v in value]
    return value


def test_export_refuses_existing_outputs_and_misnamed_ros1_bags(tmp_path: Path) -> None:
    session = write_tiny_session(tmp_path / "tiny.mcap", frames=1)
    (tmp_path / "taken").mkdir()
    with pytest.raises(InputError, match="exists"):
        export_session(session, tmp_path / "taken", show_progress=False)
    with pytest.raises(InputError, match=r"ends in \.bag"):
        export_session(session, tmp_path / "ros1", bag_format="rosbag1", show_progress=False)
    with pytest.raises(InputError, match="has no topic /nope"):
        export_session(session, tmp_path / "b", topics=["/nope"], show_progress=False)
    assert not (tmp_path / "b").exists()


def test_export_of_selected_topics(tmp_path: Path) -> None:
    session = write_tiny_session(tmp_path / "tiny.mcap", frames=2)
    report = export_session(
        session, tmp_path / "b", topics=[topics.GRASP_TARGET, topics.TF], show_progress=False
    )
    assert report.counts() == {topics.GRASP_TARGET: 2, topics.TF: 2}
    bag, _ = _bag_messages(tmp_path / "b")
    assert set(bag) == {topics.GRASP_TARGET, topics.TF}


_finite = st.floats(-1e6, 1e6, allow_nan=False)


@functools.cache
def _ros1_to_cdr_store() -> Any:
    """The store import converts ROS 1 bytes with (Noetic types, ROS 2 header); built once."""
    return conversion_store(ros1_typestore())


@settings(max_examples=40, deadline=None)
@given(
    stamp_ns=st.integers(0, 2**31 * 1_000_000_000 - 1),
    names=st.lists(st.text("abcdefgh_", min_size=1, max_size=8), min_size=1, max_size=6, unique=True),
    data=st.data(),
)
def test_ros1_conversion_round_trips_values_and_inserts_seq(
    stamp_ns: int, names: list[str], data: Any
) -> None:
    """CDR → ROS 1 (export) → CDR (import) gives back the value; ROS 1 readers see seq 0."""
    n = len(names)
    state = ArmState(
        stamp_ns,
        tuple(names),
        tuple(data.draw(st.lists(_finite, min_size=n, max_size=n))),
        tuple(data.draw(st.lists(_finite, min_size=n, max_size=n))),
        gripper_width_m=data.draw(_finite),
    )
    fx = data.draw(st.floats(1.0, 5000.0))
    info = CameraInfo(stamp_ns, CameraIntrinsics(640, 480, fx, fx, 320.0, 240.0, (0.1, -0.2, 0.0, 0.0, 0.0)))
    back = _ros1_to_cdr_store()
    for topic, value in ((topics.JOINT_STATES, state), (topics.COLOR_INFO, info)):
        msgtype = topics.spec_for(topic).msgtype
        ros1 = typestore().cdr_to_ros1(topics.encode(topic, value), msgtype)
        as_ros1: Any = ros1_typestore().deserialize_ros1(ros1, msgtype)
        assert as_ros1.header.seq == 0
        assert as_ros1.header.stamp.sec * 1_000_000_000 + as_ros1.header.stamp.nanosec == stamp_ns
        np.testing.assert_equal(
            _fields(topics.decode(topic, back.ros1_to_cdr(ros1, msgtype))), _fields(value)
        )


# --------------------------------------------------------------------------- command line


def test_cli_import_and_export(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = tmp_path / "pr2.mcap"
    assert main(["import", str(PR2_BAG), "-o", str(session), "--topics", "/kinect_head/rgb/camera_info"]) == 0
    line = capsys.readouterr().out
    assert line.count("\n") == 1
    assert "295 messages on 1 topics" in line
    assert main(["export", str(session), "-o", str(tmp_path / "pr2.bag"), "--format", "rosbag1"]) == 0
    assert "ROS 1 bag" in capsys.readouterr().out
    bag, connections = _bag_messages(tmp_path / "pr2.bag")
    assert len(bag[topics.COLOR_INFO]) == 295
    assert connections[topics.COLOR_INFO].digest == ROS1_MD5["sensor_msgs/msg/CameraInfo"]
    assert bag[topics.COLOR_INFO][0][1].K[0] == 525.0


@pytest.mark.parametrize(
    "argv",
    [
        ["import", "{tmp}/nothing", "-o", "{tmp}/s.mcap"],
        ["import", "{tmp}", "-o", "{tmp}/s.mcap"],
        ["import", str(PR2_BAG), "-o", "{tmp}/s.mcap", "--map", "no-equals-sign"],
        ["export", "{tmp}/nothing.mcap", "-o", "{tmp}/b"],
    ],
)
def test_cli_unusable_input_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1
    assert captured.err.startswith("grasplog: error: ")
