"""The depth stage: colour → depth affine, every method per object, nearest target."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasplog.errors import ConfigError
from grasplog.pipeline.base import StageSkipped
from grasplog.pipeline.imputation import METHODS
from grasplog.pipeline.registry import StageContext, get_stage
from grasplog.pipeline.stages.depth import ImputationDepthConfig, ImputationDepthStage
from grasplog.types import (
    CameraCalibration,
    CameraIntrinsics,
    ColorImage,
    DepthImage,
    Detection,
    DetectionArray,
    Observation,
)

H, W = 120, 160


def _detection(instance_id: int, box: tuple[int, int, int, int]) -> Detection:
    mask = np.zeros((H, W), bool)
    x0, y0, x1, y1 = box
    mask[y0:y1, x0:x1] = True
    return Detection(instance_id, box, "columnar", "plain", 1.0, mask)


def _observation(depth_mm: np.ndarray, color_to_depth: np.ndarray | None = None) -> Observation:
    color = CameraIntrinsics(width=W, height=H, fx=200.0, fy=200.0, cx=79.5, cy=59.5)
    depth = CameraIntrinsics(
        width=depth_mm.shape[1], height=depth_mm.shape[0], fx=200.0, fy=200.0, cx=79.5, cy=59.5
    )
    calibration = CameraCalibration(color=color, depth=depth)
    if color_to_depth is not None:
        calibration = CameraCalibration(color=color, depth=depth, color_to_depth=color_to_depth)
    return Observation(
        color=ColorImage(stamp_ns=7, pixels=np.zeros((H, W, 3), np.uint8)),
        depth=DepthImage(stamp_ns=7, raw=depth_mm.astype(np.uint16)),
        calibration=calibration,
    )


DETECTIONS = DetectionArray(
    stamp_ns=7,
    width=W,
    height=H,
    detections=(_detection(1, (10, 10, 50, 50)), _detection(2, (90, 40, 140, 100))),
)


def _stage(**params: object) -> ImputationDepthStage:
    info = get_stage("depth", "imputation")
    config = info.config_cls(**params)
    config.validate()
    stage = info.factory(config, StageContext())
    assert isinstance(stage, ImputationDepthStage)
    return stage


def test_every_method_per_object_and_the_nearest_is_the_target() -> None:
    depth = np.full((H, W), 900, np.uint16)
    depth[10:50, 10:50] = 600
    depth[40:100, 90:140] = 550
    depth[10:20, 10:50] = 0  # a quarter of object 1 missing
    out = _stage()(_observation(depth), DETECTIONS)
    assert out.stamp_ns == 7
    assert [o.instance_id for o in out.objects] == [1, 2]
    assert out.target_id == 2
    first = out.objects[0]
    assert [name for name, _ in first.methods] == list(METHODS)
    assert first.chosen_method == "valid_median"
    assert first.depth_m == pytest.approx(0.6, abs=1e-6)
    assert first.value("skip") == pytest.approx(0.6 * 0.75, abs=1e-6)
    assert first.value("delete") == first.value("mean")
    assert first.valid_fraction == pytest.approx(0.75)
    assert math.isnan(first.true_depth_m)


@pytest.mark.parametrize("method", METHODS)
def test_the_configured_method_is_the_depth(method: str) -> None:
    depth = np.full((H, W), 700, np.uint16)
    depth[12:20, 10:50] = 0
    out = _stage(method=method)(_observation(depth), DETECTIONS)
    for obj in out.objects:
        assert obj.chosen_method == method
        assert obj.depth_m == obj.value(method)


def test_skip_makes_a_holed_object_look_nearest() -> None:
    # Seed 002's skip averages the zeros in, so an object with holes looks nearer than it is.
    depth = np.full((H, W), 900, np.uint16)
    depth[10:50, 10:50] = 600
    depth[40:100, 90:140] = 550
    depth[10:40, 10:50] = 0
    assert _stage(method="skip")(_observation(depth), DETECTIONS).target_id == 1
    assert _stage(method="delete")(_observation(depth), DETECTIONS).target_id == 2


def test_colour_to_depth_affine_is_applied() -> None:
    # The depth image is shifted by (+5, +3) px: colour (u, v) sees depth (u + 5, v + 3).
    depth = np.full((H + 10, W + 10), 900, np.uint16)
    depth[13:53, 15:55] = 600  # object 1 seen in the depth image
    depth[43:103, 95:145] = 500
    affine = np.array([[1.0, 0.0, 5.0], [0.0, 1.0, 3.0]])
    out = _stage(method="delete")(_observation(depth, affine), DETECTIONS)
    assert out.objects[0].depth_m == pytest.approx(0.6, abs=1e-6)
    assert out.objects[1].depth_m == pytest.approx(0.5, abs=1e-6)
    # Without the mapping the first object's box straddles the table.
    assert _stage(method="delete")(_observation(depth[:H, :W].copy()), DETECTIONS).objects[0].depth_m > 0.62


def test_no_depth_frame_skips_the_stage() -> None:
    obs = _observation(np.zeros((H, W), np.uint16))
    no_depth = Observation(color=obs.color, depth=None, calibration=obs.calibration)
    with pytest.raises(StageSkipped, match="no depth"):
        _stage()(no_depth, DETECTIONS)


def test_an_object_with_no_depth_is_never_the_target() -> None:
    depth = np.full((H, W), 800, np.uint16)
    depth[10:50, 10:50] = 0
    out = _stage()(_observation(depth), DETECTIONS)
    assert all(math.isnan(v) for _, v in out.objects[0].methods)
    assert out.target_id == 2


def test_outputs_are_deterministic() -> None:
    rng = np.random.default_rng(5)
    depth = (600 + rng.normal(0, 3, (H, W))).astype(np.uint16)
    depth[rng.random((H, W)) < 0.2] = 0
    a = _stage()(_observation(depth), DETECTIONS)
    b = _stage()(_observation(depth.copy()), DETECTIONS)
    assert a == b


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"method": "average"}, "depth.method"),
        ({"erode_px": -1}, "erode_px"),
        ({"mode_bin_m": 0.0}, "mode_bin_m"),
        ({"fit_iterations": 0}, "fit_iterations"),
    ],
)
def test_config_is_validated(params: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ImputationDepthConfig(**params).validate()  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [3, 8])
def test_synthetic_scene_depths_and_target(seed: int) -> None:
    from grasplog.datasets.synthetic import make_scene

    scene = make_scene(seed=seed, preset="stacked")
    detections = scene.ground_truth_detections()
    out = _stage(method="nearest_fill")(scene.observation, detections)
    truth = {t.instance_id: t for t in scene.truth}
    errors = {}
    for obj in out.objects:
        true_m = truth[obj.instance_id].true_depth_m
        errors[obj.instance_id] = {name: abs(value - true_m) / true_m for name, value in obj.methods}
    # Seed 002's skip is pulled far off by the holes; the hole-free fill stays within 1 %.
    assert all(e["nearest_fill"] < 0.01 for e in errors.values())
    assert sum(e["skip"] for e in errors.values()) > sum(e["nearest_fill"] for e in errors.values())
    nearest = min(scene.truth, key=lambda t: t.true_depth_m if t.mask.any() else math.inf)
    assert out.target_id == nearest.instance_id
