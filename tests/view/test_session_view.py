"""The session view: an .rrd that rerun verifies, read back with rerun's chunk API; --serve."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cell_sessions import cell_session
from hypothesis import given
from hypothesis import strategies as st

from grasplog import topics
from grasplog.errors import InputError
from grasplog.pipeline.kinematics import load_robot
from grasplog.replay.reader import SessionReader
from grasplog.types import Grasp
from grasplog.view import blueprint as bp
from grasplog.view.arm import urdf_visuals
from grasplog.view.session import grasp_corners_px, view_session

RERUN = Path(sys.executable).with_name("rerun")


def read_rrd(path: Path) -> dict[str, list[Any]]:
    """Entity path (no leading slash) → its chunks, from the recording store of ``path``."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (store,) = reader.recordings()
    out: dict[str, list[Any]] = defaultdict(list)
    for chunk in reader.stream(store=store):
        out[chunk.entity_path.lstrip("/")].append(chunk)
    return out


def archetypes(chunks: list[Any]) -> set[str]:
    return {name.split(":")[0] for c in chunks for name in c.to_record_batch().schema.names if ":" in name}


def rows(chunks: list[Any], component: str) -> list[Any]:
    """Every value of ``component`` (``Archetype:field``) over the chunks, in log-time order."""
    out = []
    for c in chunks:
        batch = c.to_record_batch()
        if component not in batch.schema.names:
            continue
        values = batch.column(component).to_pylist()
        if bp.TIMELINE in batch.schema.names:
            times = batch.column(bp.TIMELINE).cast("int64").to_pylist()
        else:
            times = [None] * len(values)
        out.extend(zip(times, values, strict=True))
    out.sort(key=lambda tv: (tv[0] is not None, tv[0] or 0))
    return [v for _, v in out]


@pytest.fixture(scope="module")
def fixed_rrd(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    session, _ = cell_session(tmp_path_factory, "fixed")
    out = tmp_path_factory.mktemp("view") / "fixed.rrd"
    message = view_session(session, mode="save", save_path=out)
    assert str(out) in message
    return session, out


def test_rrd_passes_rerun_verify(fixed_rrd: tuple[Path, Path]) -> None:
    _, rrd = fixed_rrd
    done = subprocess.run(
        [str(RERUN), "rrd", "verify", str(rrd)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    printed = subprocess.run(
        [str(RERUN), "rrd", "print", str(rrd)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert printed.returncode == 0
    assert "/world/camera/image/segmentation - data columns: [SegmentationImage:buffer" in printed.stdout


def test_rrd_holds_every_view_with_its_archetype(fixed_rrd: tuple[Path, Path]) -> None:
    session, rrd = fixed_rrd
    chunks = read_rrd(rrd)
    expected = {
        bp.ENTITY_3D: {"ViewCoordinates"},
        bp.ENTITY_CAMERA: {"Transform3D"},
        bp.ENTITY_COLOR: {"Image", "Pinhole", "AnnotationContext"},
        bp.ENTITY_SEGMENTATION: {"SegmentationImage"},
        bp.ENTITY_BOXES: {"Boxes2D"},
        bp.ENTITY_TRUTH_BOXES: {"Boxes2D"},
        bp.ENTITY_GRASPS: {"LineStrips2D"},
        bp.ENTITY_DEPTH: {"DepthImage", "Pinhole"},
        bp.ENTITY_CLOUD: {"Points3D"},
        f"{bp.ENTITY_GRASP_POSES}/target": {"Transform3D", "TransformAxes3D"},
        f"{bp.ENTITY_ARM}/link_1": {"Transform3D"},
        f"{bp.ENTITY_ARM}/link_1/visual_0": {"Asset3D", "Transform3D"},
        f"{bp.ENTITY_JOINTS}/shoulder_1_joint": {"Scalars"},
        bp.ENTITY_EVENTS: {"TextLog"},
        bp.ENTITY_TOUCH_POINTS + "/p0_0": {"Points3D"},
    }
    for entity, kinds in expected.items():
        assert entity in chunks, f"{entity} missing; have {sorted(chunks)[:40]}"
        assert kinds <= archetypes(chunks[entity]), (entity, archetypes(chunks[entity]))
    assert any(e.startswith(bp.ENTITY_DEPTH_ERROR + "/object_") for e in chunks)

    with SessionReader(session) as reader:
        counts = {t: s.count for t, s in reader.topics().items()}
        calib = reader.calibration()
    assert calib is not None
    # One image, one depth image, one segmentation per recorded frame; one scalar per joint state.
    assert len(rows(chunks[bp.ENTITY_COLOR], "Image:buffer")) == counts[topics.COLOR_IMAGE]
    assert len(rows(chunks[bp.ENTITY_SEGMENTATION], "SegmentationImage:buffer")) == counts[topics.DETECTIONS]
    meters = rows(chunks[bp.ENTITY_DEPTH], "DepthImage:meter")
    assert len(meters) == counts[topics.DEPTH_IMAGE]
    assert meters[0] == [pytest.approx(1.0 / calib.depth_scale_m)]
    joints = rows(chunks[f"{bp.ENTITY_JOINTS}/shoulder_1_joint"], "Scalars:scalars")
    assert len(joints) == counts[topics.JOINT_STATES]
    pinhole = rows(chunks[bp.ENTITY_COLOR], "Pinhole:image_from_camera")[0][0]
    assert pinhole[0] == pytest.approx(calib.color.fx)
    assert pinhole[7] == pytest.approx(calib.color.cy)
    texts = rows(chunks[bp.ENTITY_EVENTS], "TextLog:text")
    assert len(texts) == counts[topics.EVENTS]


def test_arm_is_the_urdf_posed_by_the_joint_states(fixed_rrd: tuple[Path, Path]) -> None:
    session, rrd = fixed_rrd
    chunks = read_rrd(rrd)
    robot = load_robot("tm5_900")
    with SessionReader(session) as reader:
        (urdf,) = [m.value for m in reader.messages([topics.ROBOT_DESCRIPTION])]
        states = [m.value for m in reader.messages([topics.JOINT_STATES])]
    visuals = urdf_visuals(urdf)
    meshes = [e for e in chunks if e.startswith(bp.ENTITY_ARM + "/") and "/visual_" in e]
    assert len(meshes) == len(visuals) == 7
    blob = rows(chunks[f"{bp.ENTITY_ARM}/link_1/visual_0"], "Asset3D:blob")[0][0]
    assert bytes(blob) == robot.mesh_bytes(visuals[1].filename)
    # The last pose of the flange frame is FK of the last joint state.
    last = states[-1]
    by_name = dict(zip(last.joint_names, last.position_rad, strict=True))
    T = robot.fk([by_name[n] for n in robot.joint_names], frame="tool0")
    translation = rows(chunks[f"{bp.ENTITY_ARM}/tool0"], "Transform3D:translation")[-1][0]
    np.testing.assert_allclose(translation, T[:3, 3], atol=1e-5)
    # The arm moved (grasps): more than one pose, fewer than one per joint state (still ones are skipped).
    n_poses = len(rows(chunks[f"{bp.ENTITY_ARM}/tool0"], "Transform3D:translation"))
    assert 1 < n_poses < len(states)


def test_hand_camera_pose_follows_the_arm(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path) -> None:
    session, script = cell_session(tmp_path_factory, "hand")
    out = tmp_path / "hand.rrd"
    view_session(session, mode="save", save_path=out)
    chunks = read_rrd(out)
    with SessionReader(session) as reader:
        states = [m.value for m in reader.messages([topics.JOINT_STATES])]
    robot = load_robot(script.arm)
    by_name = dict(zip(states[-1].joint_names, states[-1].position_rad, strict=True))
    assert script.T_tool0_from_camera is not None
    T = robot.fk([by_name[n] for n in robot.joint_names], frame="tool0") @ script.T_tool0_from_camera
    translation = rows(chunks[bp.ENTITY_CAMERA], "Transform3D:translation")[-1][0]
    np.testing.assert_allclose(translation, T[:3, 3], atol=1e-5)


@given(
    st.floats(-math.pi / 2, math.pi / 2 - 1e-3),
    st.floats(5.0, 200.0),
    st.floats(0.2, 1.0),
)
def test_grasp_rectangle_is_closed_with_the_grasp_sides(
    angle_rad: float, width_px: float, depth_m: float
) -> None:
    grasp = Grasp(
        instance_id=1,
        center_px=(100.0, 80.0),
        angle_rad=angle_rad,
        width_m=0.05,
        depth_m=depth_m,
        category="long",
        subcategory="long",
        width_px=width_px,
    )
    corners = grasp_corners_px(grasp, fx=600.0)
    assert corners.shape == (5, 2)
    np.testing.assert_allclose(corners[0], corners[4])
    sides = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    np.testing.assert_allclose(sides[[0, 2]], width_px, rtol=1e-9)
    np.testing.assert_allclose(sides[[1, 3]], grasp.jaw_m * 600.0 / depth_m, rtol=1e-9)
    np.testing.assert_allclose(corners[:4].mean(axis=0), grasp.center_px, atol=1e-9)
    axis = corners[1] - corners[0]
    assert math.isclose(math.atan2(axis[1], axis[0]), angle_rad, abs_tol=1e-9)


def test_urdf_visuals_keep_mesh_scale() -> None:
    visuals = urdf_visuals(load_robot("open_manipulator_p").urdf_text)
    assert visuals
    assert all(v.scale == (0.001, 0.001, 0.001) for v in visuals)
    assert urdf_visuals("<not xml") == ()


def test_missing_session_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        view_session(tmp_path / "none.mcap", mode="save")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_serve_starts_and_stops_cleanly(
    tmp_path_factory: pytest.TempPathFactory, sig: signal.Signals
) -> None:
    session, _ = cell_session(tmp_path_factory, "hand")
    port = _free_port()
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "grasplog", "view", str(session), "--serve", "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        context = line + (proc.stderr.read() if proc.stderr and not line else "")
        assert line.startswith("serving "), context
        assert f":{port}/proxy" in line, context
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass  # the gRPC server accepts connections
        t0 = time.monotonic()
        proc.send_signal(sig)
        assert proc.wait(timeout=15) == 0
        assert time.monotonic() - t0 < 15
        assert "server stopped" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
