"""CAMERA.json and the single-frame inputs of ``grasplog plan``.

CAMERA.json holds ``{"width", "height", "fx", "fy", "cx", "cy", "depth_scale_m"}`` and
optionally ``"distortion"`` (plumb-bob coefficients), ``"color_to_depth"`` (the 2×3 affine
of seed 002 eq. 2, ``[[a, b, tx], [c, d, ty]]``) and ``"T_base_from_camera"`` (4×4,
row-major). With ``T_base_from_camera`` the table frame is taken to be the base frame
(``T_base_from_world`` = identity), so ``CameraCalibration.T_base_from_camera()`` returns
it unchanged.

Colour images are PNG or JPEG (8-bit, grey is widened to RGB, alpha is dropped). Depth is
a 16-bit PNG in units of ``depth_scale_m`` (0 = missing) or a ``.npy`` array: float
metres (NaN or 0 = missing) or uint16 in units of ``depth_scale_m``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from grasplog.errors import InputError
from grasplog.types import CameraCalibration, CameraIntrinsics, ColorImage, DepthImage, Observation

__all__ = ["load_camera_json", "load_color", "load_depth", "load_frame"]

_REQUIRED = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale_m")
_OPTIONAL = ("distortion", "color_to_depth", "T_base_from_camera")


def _number(data: dict[str, Any], key: str, path: Path) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        msg = f"{path}: {key!r} must be a finite number, got {value!r}; fix the camera file"
        raise InputError(msg)
    return float(value)


def _matrix(value: Any, shape: tuple[int, int], key: str, path: Path) -> npt.NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        msg = f"{path}: {key!r} must be a {shape[0]}×{shape[1]} list of numbers, got {value!r}"
        raise InputError(msg) from err
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        msg = f"{path}: {key!r} must be a finite {shape[0]}×{shape[1]} list of lists, got shape {arr.shape}"
        raise InputError(msg)
    return arr


def load_camera_json(path: str | Path) -> CameraCalibration:
    """The calibration a CAMERA.json describes (see the module doc for its fields)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        msg = f"camera file {p} does not exist; write one with {', '.join(_REQUIRED)}"
        raise InputError(msg) from err
    except (OSError, UnicodeDecodeError) as err:
        msg = f"camera file {p} cannot be read as UTF-8 text: {err}"
        raise InputError(msg) from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        msg = f"camera file {p} is not valid JSON ({err.msg} at line {err.lineno}); fix its syntax"
        raise InputError(msg) from err
    if not isinstance(data, dict):
        msg = (
            f"camera file {p} must hold a JSON object with {', '.join(_REQUIRED)}, got {type(data).__name__}"
        )
        raise InputError(msg)
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        msg = f"camera file {p} lacks {', '.join(missing)}; it needs {', '.join(_REQUIRED)}"
        raise InputError(msg)
    unknown = sorted(set(data) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        msg = f"camera file {p} has unknown key(s) {', '.join(unknown)}; known: {', '.join(_REQUIRED + _OPTIONAL)}"
        raise InputError(msg)
    width, height = _number(data, "width", p), _number(data, "height", p)
    if width != int(width) or height != int(height) or width < 1 or height < 1:
        msg = f"camera file {p}: width and height must be positive integers, got {width} × {height}"
        raise InputError(msg)
    fx, fy = _number(data, "fx", p), _number(data, "fy", p)
    if fx <= 0 or fy <= 0:
        msg = f"camera file {p}: fx and fy must be positive (pixels), got {fx}, {fy}"
        raise InputError(msg)
    scale = _number(data, "depth_scale_m", p)
    if scale <= 0:
        msg = f"camera file {p}: depth_scale_m must be positive (0.001 for millimetres), got {scale}"
        raise InputError(msg)
    distortion: tuple[float, ...] = ()
    if data.get("distortion") is not None:
        raw = data["distortion"]
        if not isinstance(raw, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw
        ):
            msg = f"camera file {p}: 'distortion' must be a list of numbers (k1, k2, p1, p2, k3), got {raw!r}"
            raise InputError(msg)
        distortion = tuple(float(v) for v in raw)
    intr = CameraIntrinsics(
        width=int(width),
        height=int(height),
        fx=fx,
        fy=fy,
        cx=_number(data, "cx", p),
        cy=_number(data, "cy", p),
        distortion=distortion,
    )
    color_to_depth = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if data.get("color_to_depth") is not None:
        color_to_depth = _matrix(data["color_to_depth"], (2, 3), "color_to_depth", p)
    T_world_from_camera = None
    T_base_from_world = None
    if data.get("T_base_from_camera") is not None:
        T_world_from_camera = _matrix(data["T_base_from_camera"], (4, 4), "T_base_from_camera", p)
        if not np.allclose(T_world_from_camera[3], [0.0, 0.0, 0.0, 1.0]):
            msg = f"camera file {p}: T_base_from_camera's last row must be [0, 0, 0, 1]"
            raise InputError(msg)
        T_base_from_world = np.eye(4)
    depth_intr = CameraIntrinsics(
        width=int(width),
        height=int(height),
        fx=fx,
        fy=fy,
        cx=intr.cx,
        cy=intr.cy,
        frame_id="camera_depth_optical_frame",
    )
    return CameraCalibration(
        color=intr,
        depth=depth_intr,
        color_to_depth=color_to_depth,
        depth_scale_m=scale,
        native_depth_unit_m=scale,
        mount="fixed",
        T_world_from_camera=T_world_from_camera,
        T_base_from_world=T_base_from_world,
    )


def load_color(path: str | Path) -> npt.NDArray[np.uint8]:
    """An 8-bit colour image as H×W×3 RGB."""
    p = Path(path)
    if not p.is_file():
        msg = f"colour image {p} does not exist; pass a PNG or JPEG with --rgb"
        raise InputError(msg)
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        msg = f"colour image {p} cannot be decoded; pass an 8-bit PNG or JPEG"
        raise InputError(msg)
    if img.dtype != np.uint8:
        msg = f"colour image {p} is {img.dtype}, expected 8 bits per channel; convert it to 8-bit RGB"
        raise InputError(msg)
    if img.ndim == 2:
        return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    if img.shape[2] == 4:
        img = img[:, :, :3]
    if img.shape[2] != 3:
        msg = f"colour image {p} has {img.shape[2]} channels, expected 3 (RGB)"
        raise InputError(msg)
    return np.ascontiguousarray(img[:, :, ::-1])


def load_depth(path: str | Path, *, depth_scale_m: float) -> DepthImage:
    """A depth image: 16-bit PNG (× ``depth_scale_m``) or ``.npy`` (float m or uint16)."""
    p = Path(path)
    if not p.is_file():
        msg = f"depth image {p} does not exist; pass a 16-bit PNG or a .npy in metres with --depth"
        raise InputError(msg)
    raw: npt.NDArray[np.uint16] | npt.NDArray[np.float32]
    if p.suffix.lower() == ".npy":
        try:
            arr = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as err:
            msg = f"depth file {p} is not a plain .npy array ({err}); save it with numpy.save"
            raise InputError(msg) from err
        if arr.ndim != 2:
            msg = f"depth file {p} must be a 2-D array (H×W), got shape {arr.shape}"
            raise InputError(msg)
        if arr.dtype == np.uint16:
            raw = np.ascontiguousarray(arr)
        elif arr.dtype.kind == "f":
            raw = np.ascontiguousarray(arr, dtype=np.float32)
            if np.any(np.isfinite(raw) & (raw < 0)):
                msg = f"depth file {p} holds negative depths; expected metres with NaN or 0 where missing"
                raise InputError(msg)
        else:
            msg = f"depth file {p} is {arr.dtype}, expected float metres or uint16 in depth_scale_m units"
            raise InputError(msg)
    else:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            msg = f"depth image {p} cannot be decoded; pass a 16-bit single-channel PNG or a .npy"
            raise InputError(msg)
        if img.dtype != np.uint16 or img.ndim != 2:
            msg = (
                f"depth image {p} is {img.dtype} with shape {img.shape}, expected a 16-bit single-channel PNG"
            )
            raise InputError(msg)
        raw = np.ascontiguousarray(img, dtype=np.uint16)
    return DepthImage(stamp_ns=0, raw=raw, depth_scale_m=depth_scale_m)


def load_frame(*, rgb_path: str | Path, depth_path: str | Path, camera_path: str | Path) -> Observation:
    """One observation from files, its sizes checked against the camera file (stamp 0)."""
    calibration = load_camera_json(camera_path)
    rgb = load_color(rgb_path)
    depth = load_depth(depth_path, depth_scale_m=calibration.depth_scale_m)
    w, h = calibration.color.width, calibration.color.height
    if rgb.shape[:2] != (h, w):
        msg = f"colour image {rgb_path} is {rgb.shape[1]}×{rgb.shape[0]} but {camera_path} says {w}×{h}; use the camera file of that image"
        raise InputError(msg)
    identity = np.array_equal(calibration.color_to_depth, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    if identity and depth.raw.shape != (h, w):
        msg = (
            f"depth image {depth_path} is {depth.width}×{depth.height} but the colour image is {w}×{h}; "
            "register depth to colour or give color_to_depth in the camera file"
        )
        raise InputError(msg)
    if not identity:
        dw, dh = depth.width, depth.height
        calibration = CameraCalibration(
            color=calibration.color,
            depth=CameraIntrinsics(
                width=dw,
                height=dh,
                fx=calibration.depth.fx,
                fy=calibration.depth.fy,
                cx=calibration.depth.cx,
                cy=calibration.depth.cy,
                frame_id="camera_depth_optical_frame",
            ),
            color_to_depth=calibration.color_to_depth,
            depth_scale_m=calibration.depth_scale_m,
            native_depth_unit_m=calibration.native_depth_unit_m,
            mount=calibration.mount,
            T_world_from_camera=calibration.T_world_from_camera,
            T_base_from_world=calibration.T_base_from_world,
        )
    return Observation(
        color=ColorImage(stamp_ns=0, pixels=rgb, encoding="rgb8"), depth=depth, calibration=calibration
    )
