"""``grasplog calibrate`` on recorded calibration placements recovers the injected transforms."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from grasplog.cli import main
from grasplog.errors import CalibrationError
from grasplog.pipeline import geometry as g
from grasplog.recorder.live import record_scenario
from grasplog.recorder.scenario import demo_scenario
from grasplog.replay.calibrate import CalibrationReport, calibrate_session
from grasplog.replay.reader import SessionReader
from grasplog.types import CameraCalibration


def calibration_session(path: Path, *, mount: str = "fixed", touch_sigma_m: float = 0.001) -> Path:
    arm = "open_manipulator_p" if mount == "hand" else "tm5_900"
    s = demo_scenario(seed=2, frames_per_placement=1, parts=("calibration",), arm=arm, mount=mount)  # type: ignore[arg-type]
    record_scenario(dataclasses.replace(s, touch_sigma_m=touch_sigma_m), path)
    return path


@pytest.fixture(scope="module")
def fixed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return calibration_session(tmp_path_factory.mktemp("calib") / "fixed.mcap")


def truth(path: Path) -> CameraCalibration:
    with SessionReader(path) as reader:
        calib = reader.calibration()
    assert calib is not None
    return calib


def workspace_errors_mm(report: CalibrationReport, true: CameraCalibration) -> np.ndarray:
    """Positioning error over the table (world x 0-0.4 m, y 0-0.3 m) of the solved chain.

    Each visible table point's true pixel is mapped back the way the pipeline does it
    (ray ∩ the solved table plane, then solved world → base) and compared with the
    point's true base position: seed 000's positioning error, everywhere on the table.
    """
    xs, ys = np.meshgrid(np.linspace(0, 0.4, 9), np.linspace(0, 0.3, 7))
    world = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    uv = g.project(g.transform_points(g.invert_transform(true.T_world_from_camera), world), true.color)
    ok = (uv[:, 0] > 0) & (uv[:, 0] < true.color.width) & (uv[:, 1] > 0) & (uv[:, 1] < true.color.height)
    solved = report.calibration
    assert solved.T_world_from_camera is not None
    assert solved.T_base_from_world is not None
    T_cw = g.invert_transform(solved.T_world_from_camera)
    hits = g.ray_plane_intersection(
        uv[ok], solved.color, plane_point_camera_m=T_cw[:3, 3], plane_normal_camera=T_cw[:3, 2]
    )
    predicted = g.transform_points(solved.T_base_from_world @ solved.T_world_from_camera, hits)
    expected = g.transform_points(true.T_base_from_world, world[ok])
    errors: np.ndarray = 1000.0 * np.linalg.norm(predicted - expected, axis=1)
    return errors


def test_calibrate_recovers_the_injected_transforms(fixed: Path) -> None:
    report = calibrate_session(fixed)
    true = truth(fixed)
    assert report.pnp_source == "marked points"
    assert len(report.pnp_errors_px) == 6
    assert report.pnp_rms_px < 1.0
    assert len(report.points) == 12
    diffs = report.recorded
    assert diffs["T_base_from_world"]["translation_mm"] < 5.0
    assert diffs["T_base_from_world"]["rotation_deg"] < 1.5
    # A 6 cm square constrains the camera's range and tilt loosely (seed 000's set-up)...
    assert diffs["T_world_from_camera"]["translation_mm"] < 40.0
    assert diffs["T_world_from_camera"]["rotation_deg"] < 4.0
    # ...but the chain the arm uses maps table pixels to the base within millimetres.
    # (Over seeds 0-7 the joint refinement brings the mean from 1.7 to 1.2 mm and the
    # max from 4.5 to 2.7 mm; a single noise draw need not show it, so only bounds here.)
    refined = workspace_errors_mm(report, true)
    seed_only = workspace_errors_mm(calibrate_session(fixed, refine=False), true)
    assert len(refined) > 40
    assert float(np.max(refined)) < 6.0
    assert float(np.mean(refined)) < 2.5
    assert float(np.max(seed_only)) < 10.0
    # The square's corners are found next to the marked ones.
    assert report.corner_offset_px < 1.5


def test_per_point_errors_track_the_injected_measurement_error(fixed: Path, tmp_path: Path) -> None:
    small = calibrate_session(fixed)
    # Planar residual of N(0, σ) per axis over 12 points and 3 parameters: about √2·σ·√(9/12).
    expected_mm = math.sqrt(2) * 1.0 * math.sqrt(9 / 12)
    assert 0.5 * expected_mm < small.planar_rms_mm < 2.5 * expected_mm
    big = calibrate_session(calibration_session(tmp_path / "noisy.mcap", touch_sigma_m=0.004))
    assert 0.5 * 4 * expected_mm < big.planar_rms_mm < 2.0 * 4 * expected_mm
    assert big.se3_rms_mm > 2.0 * small.se3_rms_mm


def test_eye_in_hand_calibration_solves_the_hand_eye_transform(tmp_path: Path) -> None:
    path = calibration_session(tmp_path / "hand.mcap", mount="hand")
    report = calibrate_session(path)
    assert report.calibration.mount == "hand"
    assert report.calibration.T_world_from_camera is None
    assert report.calibration.T_tool0_from_camera is not None
    assert len(report.observe_q) == 6
    assert report.recorded["T_tool0_from_camera"]["translation_mm"] < 20.0
    assert report.recorded["T_tool0_from_camera"]["rotation_deg"] < 2.0
    assert report.recorded["T_base_from_world"]["translation_mm"] < 5.0


def test_detected_corners_can_drive_the_pnp(fixed: Path) -> None:
    report = calibrate_session(fixed, corners="detected", pnp_method="iterative")
    assert report.pnp_source == "detected corners + marked midpoints"
    assert report.pnp_method == "iterative"
    assert report.recorded["T_base_from_world"]["translation_mm"] < 6.0


def test_calibrate_cli_writes_a_camera_file_plan_can_read(
    fixed: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "calib.json"
    assert main(["calibrate", str(fixed), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "planar map (seed 000 eq. 28)" in text
    assert "SE(3)" in text
    data = json.loads(out.read_text(encoding="utf-8"))
    assert len(data["points"]) == 12
    assert data["rms_mm"]["refined"] > 0
    camera = tmp_path / "CAMERA.json"
    camera.write_text(json.dumps(data["camera"]), encoding="utf-8")
    from grasplog.pipeline.camera_file import load_camera_json

    calib = load_camera_json(camera)
    solved = np.asarray(data["T_base_from_world"]) @ np.asarray(data["T_world_from_camera"])
    np.testing.assert_allclose(calib.T_base_from_camera(), solved, atol=1e-12)


def test_a_session_without_calibration_placements_is_refused(tmp_path: Path) -> None:
    s = demo_scenario(seed=0, width=160, height=120, frames_per_placement=1, parts=("stack",), stack_size=1)
    path = tmp_path / "stack.mcap"
    record_scenario(s, path)
    with pytest.raises(CalibrationError, match="no calibration placements"):
        calibrate_session(path)
    assert main(["calibrate", str(path)]) == 2
