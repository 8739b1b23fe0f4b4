"""Camera presets: the colour → depth affine (seed 002 eq. 2) is exact, scaling keeps geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.datasets.camera import CAMERA_PRESETS
from grasplog.errors import DatasetError


@settings(max_examples=30, deadline=None)
@given(
    name=st.sampled_from(sorted(CAMERA_PRESETS)),
    x=st.floats(-0.3, 0.3),
    y=st.floats(-0.2, 0.2),
    z=st.floats(0.2, 1.5),
    width=st.sampled_from([320, 640, 1280]),
)
def test_affine_maps_a_points_colour_pixel_to_its_depth_pixel(
    name: str, x: float, y: float, z: float, width: int
) -> None:
    preset = CAMERA_PRESETS[name].scaled(width, width * 3 // 4)
    p = np.array([x, y, z])
    uv_c = preset.color.K() @ p
    uv_c = uv_c[:2] / uv_c[2]
    p_d = preset.R_depth_from_color() @ p
    uv_d = preset.depth.K() @ p_d
    uv_d = uv_d[:2] / uv_d[2]
    A = preset.color_to_depth()
    assert np.allclose(A @ np.array([*uv_c, 1.0]), uv_d, atol=1e-7)
    assert p_d[2] == pytest.approx(z)  # a roll about the optical axis keeps the depth


def test_presets_are_shaped_like_the_sensors() -> None:
    l515, d435 = CAMERA_PRESETS["l515"], CAMERA_PRESETS["d435"]
    assert (l515.color.width, l515.color.height, l515.depth.width, l515.depth.height) == (1280, 720, 640, 480)
    assert l515.native_depth_unit_m == 0.00025
    hfov = 2 * math.degrees(math.atan(l515.color.width / 2 / l515.color.fx))
    assert 68 < hfov < 72
    assert (d435.color.width, d435.color.height) == (640, 480)
    A = d435.color_to_depth()
    assert abs(A[0, 1]) > 0  # a real affine: roll and translation, not the identity
    center = np.array([(d435.color.width - 1) / 2, (d435.color.height - 1) / 2, 1.0])
    assert np.abs(A @ center - center[:2]).max() > 3  # the views are offset


def test_scaled_keeps_the_field_of_view_and_square_pixels() -> None:
    l515 = CAMERA_PRESETS["l515"]
    half = l515.scaled(640, 360)
    assert half.color.fx == pytest.approx(l515.color.fx / 2)
    assert half.color.fx == half.color.fy
    assert (half.depth.width, half.depth.height) == (320, 240)
    assert half.invalid_band_px == tuple(round(b * 0.5) for b in l515.invalid_band_px)
    # The same ray hits the same relative place in the image.
    ray = np.array([0.1, -0.05, 1.0])
    full_uv = l515.color.K() @ ray
    half_uv = half.color.K() @ ray
    assert (half_uv[0] + 0.5) == pytest.approx((full_uv[0] + 0.5) / 2)
    crop = l515.scaled(640, 480)  # 4:3 from 16:9: a centred crop
    assert crop.color.fx == crop.color.fy == pytest.approx(l515.color.fx * 480 / 720)
    assert crop.color.cx == pytest.approx(
        (l515.color.cx + 0.5) * 480 / 720 - 0.5 - (1280 * 480 / 720 - 640) / 2
    )
    with pytest.raises(DatasetError):
        l515.scaled(4, 4)
