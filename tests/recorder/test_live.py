"""The record loop: synthetic scenarios end to end, JPEG mode, eye-in-hand, signals, live sources."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from grasplog import topics
from grasplog.pipeline.config import apply_overrides, default_config
from grasplog.pipeline.core import Pipeline
from grasplog.recorder.live import RecordOptions, record, record_scenario
from grasplog.recorder.scenario import Scenario, demo_scenario
from grasplog.replay.reader import SessionReader
from grasplog.types import ArmState, ColorImage, Observation

EXPECTED_TOPICS = {
    topics.COLOR_IMAGE,
    topics.COLOR_INFO,
    topics.DEPTH_IMAGE,
    topics.DEPTH_INFO,
    topics.BACKGROUND,
    topics.ROBOT_DESCRIPTION,
    topics.TF,
    topics.TF_STATIC,
    topics.JOINT_STATES,
    topics.DETECTIONS,
    topics.INSTANCES,
    topics.REFINED,
    topics.OBJECT_DEPTHS,
    topics.GRASP_CANDIDATES,
    topics.GRASP_TARGET,
    topics.ARM_COMMAND,
    topics.ARM_TRAJECTORY,
    topics.EVENTS,
    topics.DIAGNOSTICS,
    topics.ground_truth(topics.DETECTIONS),
    topics.ground_truth(topics.INSTANCES),
    topics.ground_truth(topics.OBJECT_DEPTHS),
    topics.ground_truth(topics.GRASP_CANDIDATES),
}


def small(*, seed: int = 5, arm: str = "tm5_900", mount: str = "fixed") -> Scenario:
    """One calibration placement, two object placements and a 2-bottle stack, 320×240, 1 frame each."""
    s = demo_scenario(
        seed=seed,
        width=320,
        height=240,
        frames_per_placement=1,
        arm=arm,
        mount=mount,
        stack_size=2,  # type: ignore[arg-type]
    )
    keep = (s.placements[0], s.placements[4], s.placements[9], s.placements[-1])
    return dataclasses.replace(s, placements=keep)


@pytest.fixture(scope="module")
def fixed_session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("live") / "small.mcap"
    report = record_scenario(small(), path)
    return path, report


def test_small_scenario_records_every_expected_topic(fixed_session: tuple[Path, object]) -> None:
    path, report = fixed_session
    with SessionReader(path) as reader:
        found = reader.topics()
        assert set(found) >= EXPECTED_TOPICS, EXPECTED_TOPICS - set(found)
        assert found[topics.ROBOT_DESCRIPTION].count == 1
        assert found[topics.COLOR_IMAGE].count == 5  # 1 + 2 + 2 stack rounds
        assert found[topics.BACKGROUND].count == 5
        assert found[topics.JOINT_STATES].rate_hz == pytest.approx(100.0, rel=0.01)
        assert reader.health()[topics.COLOR_IMAGE].dropped == 0
        names = [a.name for a in reader.attachments()]
        assert "robot_description.urdf" in names
        calib = reader.calibration()
        assert calib is not None
        assert calib.mount == "fixed"
        assert calib.T_world_from_camera is not None
        events = [m.value for m in reader.messages([topics.EVENTS])]
        info = reader.session_info
    kinds = [e.kind for e in events]
    assert kinds.count("placement_start") == kinds.count("placement_end") == 5
    touches = [e for e in events if e.kind == "touch_point"]
    assert len([e for e in touches if json.loads(e.text)["role"] == "touched"]) == 3
    assert len([e for e in touches if json.loads(e.text)["role"] == "marked"]) == 6
    assert all(
        np.isfinite(e.position_base_m).all() for e in touches if json.loads(e.text)["role"] == "touched"
    )
    results = [json.loads(e.text) for e in events if e.kind == "grasp_result"]
    assert len(results) == 4
    assert all(isinstance(r["success"], bool) for r in results)
    assert info is not None
    assert info.host == ""  # demo: no host
    assert report.frames == 5  # type: ignore[attr-defined]
    assert "wrote" in report.summary()  # type: ignore[attr-defined]


def test_the_stack_is_cleared_one_object_per_round(fixed_session: tuple[Path, object]) -> None:
    path, _ = fixed_session
    with SessionReader(path) as reader:
        starts = [
            json.loads(m.value.text)
            for m in reader.messages([topics.EVENTS])
            if m.value.kind == "placement_start"
        ]
    stack = [s for s in starts if s["part"] == "stack"]
    assert [len(s["objects"]) for s in stack] == [2, 1]


def test_same_scenario_gives_the_same_bytes(fixed_session: tuple[Path, object], tmp_path: Path) -> None:
    path, _ = fixed_session
    again = tmp_path / "again.mcap"
    record_scenario(small(), again)
    assert again.read_bytes() == path.read_bytes()
    other = tmp_path / "other.mcap"
    record_scenario(small(seed=6), other)
    assert other.read_bytes() != path.read_bytes()


def test_jpeg_mode_feeds_the_pipeline_the_decoded_frame(tmp_path: Path) -> None:
    s = dataclasses.replace(small(), placements=small().placements[1:2])
    path = tmp_path / "jpeg.mcap"
    record_scenario(s, path, color_encoding="jpeg")
    with SessionReader(path) as reader:
        found = reader.topics()
        assert topics.COLOR_COMPRESSED in found
        assert topics.COLOR_IMAGE not in found
        calib = reader.calibration()
        msgs = list(reader.messages())
    assert calib is not None
    color = next(m.value for m in msgs if m.topic == topics.COLOR_COMPRESSED)
    depth = next(m.value for m in msgs if m.topic == topics.DEPTH_IMAGE)
    plate = next(m.value for m in msgs if m.topic == topics.BACKGROUND)
    states = [m for m in msgs if m.topic == topics.JOINT_STATES and m.log_time_ns <= color.stamp_ns]
    state: ArmState = states[-1].value
    recorded = next(m.value for m in msgs if m.topic == topics.INSTANCES)
    obs = Observation(color=color, depth=depth, calibration=calib, arm_state=state, background=plate)
    config = dataclasses.replace(
        default_config(), context=dataclasses.replace(default_config().context, robot="tm5_900")
    )
    rerun = Pipeline(config).run(obs)
    assert rerun.instances is not None
    np.testing.assert_array_equal(rerun.instances.ids, recorded.ids)
    # The decoded frame really is lossy: it differs from a fresh lossless render.
    from grasplog.recorder.sources import Shot, SyntheticCamera

    scene_spec = s.scene_spec(s.placements[0], T_world_from_camera=s.T_world_from_camera)  # type: ignore[arg-type]
    raw = SyntheticCamera.render(Shot(scene_spec, 1, 0), 0, stamp_ns=color.stamp_ns).observation.color
    assert not np.array_equal(raw.pixels, color.pixels)


def test_eye_in_hand_records_the_hand_eye_chain(tmp_path: Path) -> None:
    s = small(arm="open_manipulator_p", mount="hand")
    s = dataclasses.replace(s, placements=s.placements[:2])
    path = tmp_path / "hand.mcap"
    record_scenario(s, path)
    with SessionReader(path) as reader:
        calib = reader.calibration()
        targets = [m.value for m in reader.messages([topics.GRASP_TARGET])]
        statics = [t for m in reader.messages([topics.TF_STATIC]) for t in m.value]
        truth = [m.value for m in reader.messages([topics.ground_truth(topics.GRASP_CANDIDATES)])]
    assert calib is not None
    assert calib.mount == "hand"
    assert calib.T_tool0_from_camera is not None
    assert calib.T_world_from_camera is None
    assert ("tool0", "camera_color_optical_frame") in {(t.parent_frame, t.child_frame) for t in statics}
    located = [t for t in targets if t.pose_base is not None]
    assert located, "the eye-in-hand chain located no target"
    # The located target lies near one of the true grasps in the base frame.
    grasp = located[-1]
    true_positions = np.array(
        [g.pose_base.position_m for arr in truth for g in arr.grasps if g.pose_base is not None]
    )
    assert (
        float(np.min(np.linalg.norm(true_positions - np.asarray(grasp.pose_base.position_m), axis=1))) < 0.03
    )


def test_sigterm_closes_the_file_cleanly(tmp_path: Path) -> None:
    path = tmp_path / "demo.mcap"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "grasplog", "record", "--demo", "-o", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 2_000_000):
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped by SIGTERM" in out
    with SessionReader(path) as reader:
        assert not reader.truncated
        found = reader.topics()
        assert found[topics.COLOR_IMAGE].count >= 1
        assert reader.summary_message_count == reader.message_count
        info = reader.session_info
    # The demo's first placement is the calibration square: sources, arm, perception.
    first = {
        topics.COLOR_IMAGE,
        topics.DEPTH_IMAGE,
        topics.COLOR_INFO,
        topics.DEPTH_INFO,
        topics.JOINT_STATES,
        topics.TF,
        topics.TF_STATIC,
        topics.ROBOT_DESCRIPTION,
        topics.EVENTS,
        topics.INSTANCES,
        topics.DETECTIONS,
        topics.ground_truth(topics.DETECTIONS),
    }
    assert first <= set(found), first - set(found)
    assert info is not None
    assert info.host == ""
    assert 1_000_000_000 <= found[topics.COLOR_IMAGE].first_ns < 10**12  # virtual time, not the wall clock


def test_record_from_an_image_folder(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    camera = {
        "width": 96,
        "height": 72,
        "fx": 90.0,
        "fy": 90.0,
        "cx": 47.5,
        "cy": 35.5,
        "depth_scale_m": 0.001,
    }
    (folder / "CAMERA.json").write_text(json.dumps(camera), encoding="utf-8")
    for i in range(2):
        rgb = np.full((72, 96, 3), 200, np.uint8)
        rgb[30:40, 40:60] = (20, 40, 160)
        depth = np.full((72, 96), 600, np.uint16)
        depth[30:40, 40:60] = 560
        cv2.imwrite(str(folder / f"{i}_color.png"), rgb[:, :, ::-1])
        cv2.imwrite(str(folder / f"{i}_depth.png"), depth)
    out = tmp_path / "live.mcap"
    report = record(RecordOptions(output=out, source=f"folder:{folder}", config=default_config()))
    assert report.frames == 2
    with SessionReader(out) as reader:
        found = reader.topics()
        assert found[topics.COLOR_IMAGE].count == 2
        assert topics.JOINT_STATES in found
        info = reader.session_info
        colors = [m.value.stamp_ns for m in reader.messages([topics.COLOR_IMAGE])]
        depths = [m.value.stamp_ns for m in reader.messages([topics.DEPTH_IMAGE])]
    # File frames are restamped with the session clock, colour and depth alike.
    assert colors == depths
    assert colors[0] < colors[1]
    assert info is not None
    assert info.start_time_ns > 0  # a live session keeps its wall-clock start
    assert isinstance(report.summary(), str)


def test_colour_image_type_is_what_the_reader_returns(fixed_session: tuple[Path, object]) -> None:
    path, _ = fixed_session
    with SessionReader(path) as reader:
        first = next(iter(reader.messages([topics.COLOR_IMAGE])))
    assert isinstance(first.value, ColorImage)
    assert first.value.stamp_ns == first.log_time_ns


def test_duration_limit_stops_on_virtual_time(tmp_path: Path) -> None:
    path = tmp_path / "short.mcap"
    report = record_scenario(small(), path, duration_s=1.0)
    assert report.stopped_by == "duration"
    assert 1 <= report.frames < 5
    with SessionReader(path) as reader:
        assert not reader.truncated
        assert reader.end_ns - reader.start_ns < 3 * 1_000_000_000


class _FakeRealSense:
    """The slice of pyrealsense2 that RealSenseSource uses, for a camera that is not here.

    It delivers colour frames numbered ``numbers`` (a gap is a frame the driver dropped
    because the consumer was slow) and sends SIGINT to the process while it fetches the
    last one, as a user stopping the recording would.
    """

    class stream:  # noqa: N801 - pyrealsense2's names
        color, depth = "color", "depth"

    class format:  # noqa: N801
        rgb8, z16 = "rgb8", "z16"

    def __init__(self, numbers: list[int], width: int = 64, height: int = 48) -> None:
        self.numbers, self.width, self.height = numbers, width, height
        fake = self

        class _Intrinsics:
            width, height = fake.width, fake.height
            fx = fy = 60.0
            ppx, ppy = fake.width / 2, fake.height / 2
            coeffs = [0.0] * 5

        class _Profile:
            def get_stream(self, _s: str) -> _Profile:
                return self

            def as_video_stream_profile(self) -> _Profile:
                return self

            def get_intrinsics(self) -> type[_Intrinsics]:
                return _Intrinsics

            def get_device(self) -> _Profile:
                return self

            def first_depth_sensor(self) -> _Profile:
                return self

            def get_depth_scale(self) -> float:
                return 0.001

        class _Frame:
            def __init__(self, number: int, data: np.ndarray) -> None:
                self.number, self.data = number, data

            def get_frame_number(self) -> int:
                return self.number

            def get_timestamp(self) -> float:
                return 1000.0 + self.number * 33.3

            def get_data(self) -> np.ndarray:
                return self.data

        class _Frames:
            def __init__(self, number: int) -> None:
                self.color = _Frame(number, np.full((fake.height, fake.width, 3), 120, np.uint8))
                self.depth = _Frame(number, np.full((fake.height, fake.width), 600, np.uint16))

            def get_color_frame(self) -> _Frame:
                return self.color

            def get_depth_frame(self) -> _Frame:
                return self.depth

        class _Pipeline:
            def __init__(self) -> None:
                self.left = list(fake.numbers)

            def start(self, _config: object) -> _Profile:
                return _Profile()

            def wait_for_frames(self) -> _Frames:
                number = self.left.pop(0)
                if not self.left:
                    os.kill(os.getpid(), signal.SIGINT)
                return _Frames(number)

            def stop(self) -> None:
                pass

        class _Config:
            def enable_device(self, _serial: str) -> None:
                pass

            def enable_stream(self, *_args: object) -> None:
                pass

        class _Context:
            def query_devices(self) -> list[str]:
                return ["fake"]

        self.pipeline, self.config, self.context = _Pipeline, _Config, _Context


def test_frames_the_camera_dropped_while_the_pipeline_ran_are_counted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A camera keeps only its newest frames: those lost while the loop was busy are not silent."""
    monkeypatch.setitem(sys.modules, "pyrealsense2", _FakeRealSense([7, 8, 11, 12, 16]))
    out = tmp_path / "rs.mcap"
    config = apply_overrides(segmenter="classical")
    report = record(RecordOptions(output=out, source="realsense", config=config))
    # the fifth frame arrives with the stop and is not processed
    assert report.frames == 4
    assert report.source_skipped == 2 + 3
    assert report.stopped_by
    assert "camera frames never processed: 5 of 9" in report.summary()
    with SessionReader(out) as reader:
        assert reader.topics()[topics.COLOR_IMAGE].count == 4
        assert reader.metadata()["grasplog.timing"]["source_frames_skipped"] == "5"
