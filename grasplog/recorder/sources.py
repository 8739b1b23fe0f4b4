"""Frame sources: the synthetic cell, a folder of image pairs, a RealSense camera.

Every source satisfies :class:`grasplog.types.Source`: iterating yields
:class:`~grasplog.types.Observation`\\ s in capture order and ``close`` releases the
device. :class:`SyntheticCamera` also knows the ground truth of each frame (its
``frames()`` yields :class:`SyntheticFrame`), which the record loop writes on the
``/ground_truth/...`` topics.

``open_source("synthetic" | "folder:DIR" | "realsense")`` builds one from the CLI's
``--source`` value.
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from grasplog.errors import InputError, SourceError
from grasplog.types import (
    CameraCalibration,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Observation,
)

__all__ = [
    "ImageFolderSource",
    "RealSenseSource",
    "Shot",
    "SyntheticCamera",
    "SyntheticFrame",
    "open_source",
]

_NS_PER_S = 1_000_000_000


# --------------------------------------------------------------------------- synthetic


@dataclass(frozen=True, slots=True, eq=False)
class Shot:
    """One placement of the synthetic cell: a scene and how many frames to take of it.

    Attributes:
        spec: The :class:`grasplog.datasets.synthetic.SceneSpec` to render.
        frames: Frames captured of this placement.
        placement_id: The placement's number in ``/events``.
        label: What the placement is (``calibration``, ``objects``, ``stack``).
    """

    spec: Any
    frames: int
    placement_id: int
    label: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class SyntheticFrame:
    """A rendered frame with its ground truth (the rendered ``Scene``)."""

    observation: Observation
    scene: Any
    shot: Shot
    frame_index: int

    @property
    def background(self) -> ColorImage | None:
        """The empty-table plate of this placement, when the renderer made one."""
        plate = getattr(self.scene, "background_plate", None)
        return plate if isinstance(plate, ColorImage) else None


class SyntheticCamera:
    """A scripted sequence of placements of the synthetic cell, rendered frame by frame.

    Shots can be queued while iterating (the record loop queues the next state of a
    pile after each simulated grasp). Without an explicit stamp, frames are spaced at
    ``fps`` within a placement and ``placement_gap_s`` apart between placements.
    """

    def __init__(
        self,
        shots: Iterable[Shot] = (),
        *,
        fps: float = 15.0,
        start_ns: int = 0,
        placement_gap_s: float = 1.0,
    ) -> None:
        if not (math.isfinite(fps) and fps > 0):
            msg = f"a synthetic camera needs fps > 0, got {fps}"
            raise InputError(msg)
        self.fps = fps
        self._queue: deque[Shot] = deque(shots)
        self._next_ns = start_ns
        self._gap_ns = round(placement_gap_s * _NS_PER_S)
        self._closed = False

    @property
    def frame_period_ns(self) -> int:
        return round(_NS_PER_S / self.fps)

    def queue(self, shot: Shot) -> None:
        """Append a placement to the script."""
        self._queue.append(shot)

    @staticmethod
    def render(shot: Shot, frame_index: int, *, stamp_ns: int) -> SyntheticFrame:
        """Render frame ``frame_index`` of ``shot`` stamped ``stamp_ns``."""
        from grasplog.datasets.synthetic import render_scene

        scene = render_scene(shot.spec, stamp_ns=stamp_ns)
        return SyntheticFrame(observation=scene.observation, scene=scene, shot=shot, frame_index=frame_index)

    def frames(self) -> Iterator[SyntheticFrame]:
        """Every frame of every queued shot, with its truth."""
        while self._queue and not self._closed:
            shot = self._queue.popleft()
            for k in range(shot.frames):
                yield self.render(shot, k, stamp_ns=self._next_ns)
                self._next_ns += self.frame_period_ns
            self._next_ns += self._gap_ns

    def __iter__(self) -> Iterator[Observation]:
        for frame in self.frames():
            yield frame.observation

    def close(self) -> None:
        self._closed = True
        self._queue.clear()


# --------------------------------------------------------------------------- image folder


_COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
_DEPTH_SUFFIXES = (".png", ".npy")


def _camera_from_json(path: Path) -> CameraCalibration:
    """CAMERA.json → calibration, by the pipeline's parser (issue 4's format)."""
    from grasplog.pipeline.camera_file import load_camera_json

    try:
        return load_camera_json(path)
    except InputError as err:
        raise SourceError(str(err)) from err


class ImageFolderSource:
    """Colour + depth image pairs from a folder, with its camera JSON.

    Layout (either)::

        DIR/CAMERA.json  DIR/<name>_color.png|jpg  DIR/<name>_depth.png|npy
        DIR/CAMERA.json  DIR/color/<name>.png|jpg  DIR/depth/<name>.png|npy

    Pairs are taken in sorted name order and stamped ``start_ns + i / fps``. Depth
    PNGs are 16-bit in units of the camera file's ``depth_scale_m``; ``.npy`` depth is
    float metres with NaN or 0 where missing.
    """

    def __init__(
        self,
        folder: str | Path,
        *,
        camera_path: str | Path | None = None,
        fps: float = 15.0,
        start_ns: int = 0,
    ) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            msg = (
                f"image folder {self.folder} does not exist; pass --source folder:DIR with colour/depth pairs"
            )
            raise SourceError(msg)
        cam = Path(camera_path) if camera_path is not None else self._find_camera()
        self.calibration = _camera_from_json(cam)
        self.pairs = self._find_pairs()
        if not self.pairs:
            msg = f"no colour/depth pairs in {self.folder}; expected NAME_color.png + NAME_depth.png (or color/ and depth/ folders)"
            raise SourceError(msg)
        self.fps = fps
        self.start_ns = start_ns

    def _find_camera(self) -> Path:
        for name in ("CAMERA.json", "camera.json"):
            if (self.folder / name).is_file():
                return self.folder / name
        msg = f"no CAMERA.json in {self.folder}; write one with width, height, fx, fy, cx, cy, depth_scale_m"
        raise SourceError(msg)

    def _find_pairs(self) -> list[tuple[Path, Path]]:
        pairs: list[tuple[Path, Path]] = []
        for color in sorted(self.folder.iterdir()):
            if color.suffix.lower() in _COLOR_SUFFIXES and color.stem.endswith("_color"):
                stem = color.stem[: -len("_color")]
                depth = _first_existing(self.folder / f"{stem}_depth{s}" for s in _DEPTH_SUFFIXES)
                if depth is not None:
                    pairs.append((color, depth))
        cdir, ddir = self.folder / "color", self.folder / "depth"
        if cdir.is_dir() and ddir.is_dir():
            for color in sorted(cdir.iterdir()):
                if color.suffix.lower() in _COLOR_SUFFIXES:
                    depth = _first_existing(ddir / f"{color.stem}{s}" for s in _DEPTH_SUFFIXES)
                    if depth is not None:
                        pairs.append((color, depth))
        return pairs

    def _read(self, color_path: Path, depth_path: Path, stamp_ns: int) -> Observation:
        from grasplog.pipeline.camera_file import load_color, load_depth

        try:
            rgb = load_color(color_path)
            loaded = load_depth(depth_path, depth_scale_m=self.calibration.depth_scale_m)
        except InputError as err:
            raise SourceError(str(err)) from err
        color = ColorImage(stamp_ns=stamp_ns, pixels=rgb, encoding="rgb8")
        depth = DepthImage(stamp_ns=stamp_ns, raw=loaded.raw, depth_scale_m=loaded.depth_scale_m)
        if (color.width, color.height) != (self.calibration.color.width, self.calibration.color.height):
            msg = f"{color_path.name} is {color.width}x{color.height}, the camera file says {self.calibration.color.width}x{self.calibration.color.height}"
            raise SourceError(msg)
        return Observation(color=color, depth=depth, calibration=self.calibration)

    def __iter__(self) -> Iterator[Observation]:
        period = round(_NS_PER_S / self.fps)
        for i, (c, d) in enumerate(self.pairs):
            yield self._read(c, d, self.start_ns + i * period)

    def close(self) -> None:
        """Nothing to release."""


def _first_existing(paths: Iterable[Path]) -> Path | None:
    for p in paths:
        if p.is_file():
            return p
    return None


# --------------------------------------------------------------------------- RealSense


class RealSenseSource:
    """Colour (rgb8) and depth (z16) from an Intel RealSense camera via pyrealsense2.

    pyrealsense2 is the optional extra ``grasplog[realsense]``; without it, or without
    a camera attached, construction raises :class:`SourceError` saying so in one line.
    Stamps are the device's global-time stamps (ns).

    The camera runs at its own rate and keeps only its newest frames: when the consumer
    (the record loop running the pipeline) is slower, frames are lost in the driver.
    ``frames_skipped`` counts them from the gaps in the colour frames' numbers, so that
    a session says how many it never saw.
    """

    #: Colour frames the camera produced that were never delivered.
    frames_skipped: int = 0
    #: Colour frames delivered.
    frames_delivered: int = 0

    def __init__(
        self, *, width: int = 640, height: int = 480, fps: int = 15, serial: str | None = None
    ) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError as err:
            msg = "the realsense source needs pyrealsense2, which is not installed; pip install 'grasplog[realsense]'"
            raise SourceError(msg) from err
        self._rs = rs
        self._last_number: int | None = None
        try:
            devices = rs.context().query_devices()
            if len(devices) == 0:
                msg = "no RealSense camera is attached (pyrealsense2 found none); plug one in or use --source synthetic"
                raise SourceError(msg)
            config = rs.config()
            if serial:
                config.enable_device(serial)
            config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
            config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
            self._pipe = rs.pipeline()
            profile = self._pipe.start(config)
        except SourceError:
            raise
        except Exception as err:
            msg = f"the RealSense camera could not start {width}x{height} at {fps} fps: {err}"
            raise SourceError(msg) from err
        self.calibration = self._calibration(profile)

    def _calibration(self, profile: Any) -> CameraCalibration:
        rs = self._rs

        def intr(stream: Any, frame_id: str) -> CameraIntrinsics:
            i = profile.get_stream(stream).as_video_stream_profile().get_intrinsics()
            return CameraIntrinsics(
                width=int(i.width),
                height=int(i.height),
                fx=float(i.fx),
                fy=float(i.fy),
                cx=float(i.ppx),
                cy=float(i.ppy),
                distortion=tuple(float(c) for c in i.coeffs),
                frame_id=frame_id,
            )

        scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        return CameraCalibration(
            color=intr(rs.stream.color, "camera_color_optical_frame"),
            depth=intr(rs.stream.depth, "camera_depth_optical_frame"),
            depth_scale_m=scale,
            native_depth_unit_m=scale,
        )

    def __iter__(self) -> Iterator[Observation]:
        while True:
            try:
                frames = self._pipe.wait_for_frames()
            except RuntimeError as err:
                msg = f"the RealSense camera stopped delivering frames: {err}"
                raise SourceError(msg) from err
            c, d = frames.get_color_frame(), frames.get_depth_frame()
            if not c or not d:
                continue
            number = int(c.get_frame_number())
            if self._last_number is not None and number > self._last_number + 1:
                self.frames_skipped += number - self._last_number - 1
            self._last_number = number
            self.frames_delivered += 1
            stamp = round(float(c.get_timestamp()) * 1e6)
            color = ColorImage(stamp_ns=stamp, pixels=np.asanyarray(c.get_data()).copy())
            depth = DepthImage(
                stamp_ns=round(float(d.get_timestamp()) * 1e6),
                raw=np.asanyarray(d.get_data()).copy(),
                depth_scale_m=self.calibration.depth_scale_m,
            )
            yield Observation(color=color, depth=depth, calibration=self.calibration)

    def close(self) -> None:
        with contextlib.suppress(RuntimeError):
            self._pipe.stop()


def open_source(spec: str, *, fps: float = 15.0) -> ImageFolderSource | RealSenseSource:
    """A live source from the CLI's ``--source`` value (``folder:DIR`` or ``realsense``).

    ``synthetic`` is built by the record loop from a scenario, not here.
    """
    kind, _, arg = spec.partition(":")
    if kind == "folder":
        if not arg:
            msg = "--source folder needs a directory: --source folder:DIR"
            raise SourceError(msg)
        return ImageFolderSource(arg, fps=fps)
    if kind == "realsense":
        return RealSenseSource(serial=arg or None, fps=round(fps))
    msg = f"unknown source {spec!r}; expected synthetic, folder:DIR or realsense[:SERIAL]"
    raise SourceError(msg)
