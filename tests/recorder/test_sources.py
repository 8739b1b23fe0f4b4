"""Frame sources: the scripted synthetic camera, image folders, RealSense."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from grasplog.datasets.spec import ObjectSpec, SceneSpec
from grasplog.errors import SourceError
from grasplog.recorder.sources import (
    ImageFolderSource,
    RealSenseSource,
    Shot,
    SyntheticCamera,
    open_source,
)
from grasplog.types import Observation, Source


def shot(pid: int, frames: int, kind: str = "puck") -> Shot:
    spec = SceneSpec(objects=(ObjectSpec(kind, 0.2, 0.15, 0.3),), width=160, height=120, seed=pid)
    return Shot(spec=spec, frames=frames, placement_id=pid, label="objects")


def test_synthetic_camera_is_a_source_with_truth_and_stamps_at_fps() -> None:
    cam = SyntheticCamera([shot(0, 2), shot(1, 1)], fps=10.0, start_ns=5, placement_gap_s=1.0)
    assert isinstance(cam, Source)
    frames = list(cam.frames())
    assert [f.shot.placement_id for f in frames] == [0, 0, 1]
    assert [f.frame_index for f in frames] == [0, 1, 0]
    assert [f.observation.stamp_ns for f in frames] == [5, 100_000_005, 1_200_000_005]
    first = frames[0]
    assert first.observation.color.width == 160
    assert first.background is not None
    truth = first.scene.ground_truth_detections()
    assert len(truth) == 1
    assert truth.detections[0].category == "circle"


def test_synthetic_camera_queues_while_running_and_closes() -> None:
    cam = SyntheticCamera([shot(0, 1)])
    seen = []
    for obs in cam:
        assert isinstance(obs, Observation)
        seen.append(obs.stamp_ns)
        if len(seen) == 1:
            cam.queue(shot(1, 1, kind="mug"))
    assert len(seen) == 2
    cam.queue(shot(2, 3))
    cam.close()
    assert list(cam) == []


def test_synthetic_renders_are_deterministic() -> None:
    a = SyntheticCamera.render(shot(3, 1), 0, stamp_ns=7)
    b = SyntheticCamera.render(shot(3, 1), 0, stamp_ns=7)
    np.testing.assert_array_equal(a.observation.color.pixels, b.observation.color.pixels)
    assert a.observation.depth is not None
    assert b.observation.depth is not None
    np.testing.assert_array_equal(a.observation.depth.raw, b.observation.depth.raw)


def write_folder(tmp_path: Path, *, layout: str) -> Path:
    folder = tmp_path / layout
    folder.mkdir()
    camera = {
        "width": 64,
        "height": 48,
        "fx": 60.0,
        "fy": 60.0,
        "cx": 31.5,
        "cy": 23.5,
        "depth_scale_m": 0.001,
    }
    (folder / "CAMERA.json").write_text(json.dumps(camera), encoding="utf-8")
    rng = np.random.default_rng(0)
    for i in range(3):
        rgb = rng.integers(0, 255, size=(48, 64, 3), dtype=np.uint8)
        depth_mm = np.full((48, 64), 500 + i, dtype=np.uint16)
        if layout == "flat":
            cv2.imwrite(str(folder / f"f{i:02d}_color.png"), rgb[:, :, ::-1])
            if i == 1:
                np.save(folder / f"f{i:02d}_depth.npy", depth_mm.astype(np.float32) / 1000)
            else:
                cv2.imwrite(str(folder / f"f{i:02d}_depth.png"), depth_mm)
        else:
            (folder / "color").mkdir(exist_ok=True)
            (folder / "depth").mkdir(exist_ok=True)
            cv2.imwrite(str(folder / "color" / f"{i:02d}.png"), rgb[:, :, ::-1])
            cv2.imwrite(str(folder / "depth" / f"{i:02d}.png"), depth_mm)
    (folder / "orphan_color.png").write_bytes(b"")  # no depth partner: ignored
    return folder


@pytest.mark.parametrize("layout", ["flat", "split"])
def test_image_folder_source_reads_pairs_in_order(tmp_path: Path, layout: str) -> None:
    folder = write_folder(tmp_path, layout=layout)
    src = open_source(f"folder:{folder}", fps=20.0)
    assert isinstance(src, ImageFolderSource)
    assert isinstance(src, Source)
    observations = list(src)
    src.close()
    assert [o.stamp_ns for o in observations] == [0, 50_000_000, 100_000_000]
    for i, obs in enumerate(observations):
        assert obs.depth is not None
        np.testing.assert_allclose(obs.depth.depth_m(), 0.5 + 0.001 * i, atol=1e-6)
        assert obs.calibration.color.fx == 60.0
        assert obs.color.pixels.shape == (48, 64, 3)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(
        observations[0].color.pixels, rng.integers(0, 255, size=(48, 64, 3), dtype=np.uint8)
    )


def test_image_folder_source_explains_what_is_missing(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="does not exist"):
        ImageFolderSource(tmp_path / "nope")
    with pytest.raises(SourceError, match=r"CAMERA\.json"):
        ImageFolderSource(tmp_path)
    (tmp_path / "CAMERA.json").write_text(
        json.dumps({"width": 4, "height": 4, "fx": 1, "fy": 1, "cx": 1, "cy": 1, "depth_scale_m": 0.001}),
        encoding="utf-8",
    )
    with pytest.raises(SourceError, match="no colour/depth pairs"):
        ImageFolderSource(tmp_path)
    with pytest.raises(SourceError, match="folder:DIR"):
        open_source("folder")
    with pytest.raises(SourceError, match="unknown source"):
        open_source("webcam")


def test_realsense_without_pyrealsense2_says_so_in_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    # A None entry makes `import pyrealsense2` fail here even where the extra is installed.
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(SourceError) as info:
        RealSenseSource()
    text = str(info.value)
    assert "\n" not in text
    assert "pyrealsense2" in text
    assert "grasplog[realsense]" in text
