"""Per-object depth estimators: seed 002 eqs. 5-14 and the hole-free methods."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.errors import ConfigError, PipelineError
from grasplog.pipeline.imputation import (
    METHODS,
    SEED_METHODS,
    ImputationParams,
    mode_value,
    nearest_object,
    object_depth_estimates,
    seed_estimates,
)
from grasplog.types import ObjectDepth


def test_seed_methods_by_hand() -> None:
    values = np.array([0.0, 0.0, 0.5, 0.5, 0.6, 0.7])
    got = seed_estimates(values, mode_bin_m=0.001)
    assert got["skip"] == pytest.approx(2.3 / 6)  # eq. 11 with the zeros
    assert got["delete"] == pytest.approx(2.3 / 4)  # eq. 12
    assert got["mean"] == pytest.approx(2.3 / 4)  # eq. 6: the mean fill keeps the mean
    assert got["median"] == pytest.approx((2.3 + 2 * 0.55) / 6)  # eq. 7
    assert got["mode"] == pytest.approx((2.3 + 2 * 0.5) / 6)  # eq. 8


@given(
    st.lists(st.floats(min_value=0.2, max_value=3.0), min_size=1, max_size=60),
    st.integers(min_value=0, max_value=60),
)
@settings(max_examples=60, deadline=None)
def test_delete_equals_mean_and_skip_is_lowest(valid: list[float], holes: int) -> None:
    values = np.array(valid + [0.0] * holes)
    got = seed_estimates(values, mode_bin_m=0.001)
    assert got["delete"] == pytest.approx(got["mean"], rel=1e-12)  # seed 002 Table 5
    assert got["skip"] <= min(got[m] for m in SEED_METHODS) + 1e-12
    if holes == 0:
        assert all(got[m] == pytest.approx(got["delete"], abs=6e-4) for m in SEED_METHODS)


def test_no_valid_pixel_gives_nan_everywhere() -> None:
    assert all(math.isnan(v) for v in seed_estimates(np.zeros(10), mode_bin_m=0.001).values())
    depth = np.zeros((20, 20), np.float32)
    mask = np.zeros((20, 20), bool)
    mask[5:10, 5:10] = True
    methods, valid_fraction = object_depth_estimates(depth_m=depth, mask=mask)
    assert valid_fraction == 0.0
    assert [name for name, _ in methods] == list(METHODS)
    assert all(math.isnan(v) for _, v in methods)


def test_mode_bins_and_ties() -> None:
    values = np.array([0.5481, 0.5479, 0.5484, 0.600, 0.6002])
    assert mode_value(values, bin_m=0.001) == pytest.approx(0.548)
    # Two bins with two values each: the nearer one wins.
    assert mode_value(np.array([0.7, 0.7, 0.5, 0.5]), bin_m=0.001) == pytest.approx(0.5)
    assert mode_value(np.array([0.51, 0.52, 0.58]), bin_m=0.1) == pytest.approx(0.5)
    assert math.isnan(mode_value(np.array([]), bin_m=0.001))


def _object(depth_value: float = 0.548) -> tuple[np.ndarray, np.ndarray]:
    depth = np.zeros((120, 160), np.float32)
    mask = np.zeros((120, 160), bool)
    mask[30:90, 40:120] = True
    depth[mask] = depth_value
    return depth, mask


def test_holes_do_not_pull_the_hole_free_methods() -> None:
    # DESIGN.md §8: the median including the holes is biased, excluding them is not.
    depth, mask = _object()
    depth[30:60, 40:80] = 0.0  # a quarter of the mask has no depth
    methods, valid_fraction = object_depth_estimates(depth_m=depth, mask=mask)
    got = dict(methods)
    assert valid_fraction == pytest.approx(0.75)
    assert got["skip"] == pytest.approx(0.548 * 0.75, rel=1e-6)
    for name in (
        "delete",
        "mean",
        "median",
        "mode",
        "valid_median",
        "eroded_median",
        "trimmed_mean",
        "plane_fit",
    ):
        assert got[name] == pytest.approx(0.548, abs=1e-6), name
    assert float(np.median(depth[mask])) < 0.548 * 0.99 or got["valid_median"] == pytest.approx(0.548)


def test_eroded_median_ignores_a_mixed_rim() -> None:
    # The silhouette's pixels see the table (0.70 m) behind the object's edge.
    depth, mask = _object()
    inner = np.zeros_like(mask)
    inner[32:88, 42:118] = True
    rim = mask & ~inner
    depth[rim] = 0.70
    depth[40:80, 60:100] = 0.0  # and a hole in the middle
    got = dict(
        object_depth_estimates(
            depth_m=depth, mask=mask, params=ImputationParams(erode_px=3, trim_fraction=0.2)
        )[0]
    )
    assert got["eroded_median"] == pytest.approx(0.548, abs=1e-6)
    assert got["delete"] > 0.548 + 0.005  # the rim pulls the seed's averages
    assert abs(got["trimmed_mean"] - 0.548) < abs(got["delete"] - 0.548)


def test_plane_fit_recovers_a_tilted_top_at_the_centroid() -> None:
    depth, mask = _object()
    u = np.arange(160, dtype=np.float32)[None, :]
    tilted = 0.5 + 0.002 * (u - 79.5)  # centroid of the mask is at u = 79.5
    depth = np.where(mask, tilted, 0).astype(np.float32)
    depth[30:90, 40:70] = 0.0  # the near (left) side is missing
    got = dict(object_depth_estimates(depth_m=depth, mask=mask, params=ImputationParams(erode_px=1))[0])
    assert got["plane_fit"] == pytest.approx(0.5, abs=1e-4)
    assert got["valid_median"] > 0.5 + 0.01  # the median only sees the far side


def test_bbox_crop_gives_the_same_values() -> None:
    depth, mask = _object()
    rng = np.random.default_rng(3)
    depth = (depth + rng.normal(0, 0.002, depth.shape).astype(np.float32)) * mask
    depth[rng.random(depth.shape) < 0.1] = 0
    full = object_depth_estimates(depth_m=depth, mask=mask)
    cropped = object_depth_estimates(depth_m=depth, mask=mask, bbox_px=(40, 30, 120, 90))
    assert full == cropped


def test_errors() -> None:
    depth, mask = _object()
    with pytest.raises(PipelineError, match="share the colour grid"):
        object_depth_estimates(depth_m=depth[:, :10], mask=mask)
    with pytest.raises(ConfigError, match="mode_bin_m"):
        ImputationParams(mode_bin_m=0).validate()
    with pytest.raises(ConfigError, match="trim_fraction"):
        ImputationParams(trim_fraction=0.5).validate()


def _od(instance_id: int, depth_m: float) -> ObjectDepth:
    return ObjectDepth(
        instance_id=instance_id,
        methods=(("delete", depth_m),),
        chosen_method="delete",
        depth_m=depth_m,
        valid_fraction=1.0,
    )


def test_nearest_object() -> None:
    assert nearest_object([]) == 0
    assert nearest_object([_od(1, math.nan), _od(2, 0.0)]) == 0
    assert nearest_object([_od(3, 0.6), _od(4, 0.5), _od(5, math.nan)]) == 4
    assert nearest_object([_od(7, 0.5), _od(6, 0.5)]) == 6


def test_nearest_fill_follows_a_step() -> None:
    # Left half of the mask at 0.50 m, right half at 0.60 m; the far right is missing.
    depth, mask = _object()
    depth[30:90, 80:120] = 0.60
    depth[30:90, 40:80] = 0.50
    true_mean = float(depth[mask].mean())
    depth[30:90, 100:120] = 0.0
    got = dict(object_depth_estimates(depth_m=depth, mask=mask)[0])
    assert got["nearest_fill"] == pytest.approx(true_mean, abs=1e-6)
    assert got["delete"] < true_mean - 0.01


def test_surface_fill_recovers_the_mean_of_a_curved_top() -> None:
    # A lying cylinder's top: depth grows with the square of the offset from its axis.
    depth, mask = _object()
    v = np.arange(120, dtype=np.float64)[:, None]
    curved = np.broadcast_to(0.5 + 2e-5 * (v - 59.5) ** 2, depth.shape)
    depth = np.where(mask, curved, 0).astype(np.float32)
    true_mean = float(depth[mask].astype(np.float64).mean())
    depth[30:45, :] = 0.0  # one flank lost
    depth[60:70, 50:70] = 0.0
    got = dict(object_depth_estimates(depth_m=depth, mask=mask)[0])
    assert got["surface_fill"] == pytest.approx(true_mean, abs=2e-5)
    assert abs(got["delete"] - true_mean) > 5 * abs(got["surface_fill"] - true_mean)
