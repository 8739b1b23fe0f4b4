"""Corner detection and the joint camera → world → base refinement of ``grasplog calibrate``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.pipeline import geometry as g
from grasplog.replay.calibrate_fit import detect_square_corners, pixels_to_world, refine_jointly
from grasplog.types import CameraIntrinsics, ColorImage

INTR = CameraIntrinsics(width=640, height=480, fx=615.0, fy=615.0, cx=320.0, cy=240.0)


def antialiased_quad(corners_px: np.ndarray, *, factor: int = 8) -> ColorImage:
    """A dark convex quadrilateral on white, its coverage sampled at factor² points per pixel.

    Samples sit at the centres of a factor×factor sub-grid of each pixel (pixel centres at
    integers), tested against the polygon's half-planes: no boundary-pixel rule biases it.
    """
    img = np.full((480, 640), 235.0)
    x0, y0 = np.floor(corners_px.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int) + 3
    sub = (np.arange(factor) + 0.5) / factor - 0.5
    us = (np.arange(x0, x1)[:, None] + sub[None, :]).ravel()
    vs = (np.arange(y0, y1)[:, None] + sub[None, :]).ravel()
    U, V = np.meshgrid(us, vs)
    inside = np.ones(U.shape, bool)
    centre = corners_px.mean(axis=0)
    for k in range(4):
        a, b = corners_px[k], corners_px[(k + 1) % 4]
        n = np.array([-(b - a)[1], (b - a)[0]])
        if n @ (centre - a) < 0:
            n = -n
        inside &= (U - a[0]) * n[0] + (V - a[1]) * n[1] >= 0
    cover = inside.reshape(y1 - y0, factor, x1 - x0, factor).mean(axis=(1, 3))
    img[y0:y1, x0:x1] = 235.0 - (235.0 - 20.0) * cover
    grey = np.round(img).astype(np.uint8)
    return ColorImage(stamp_ns=0, pixels=np.repeat(grey[:, :, None], 3, axis=2))


@given(cx=st.floats(200, 440), cy=st.floats(150, 330), side=st.floats(40, 90), angle=st.floats(-0.7, 0.7))
@settings(max_examples=15, deadline=None)
def test_corners_are_found_to_a_fraction_of_a_pixel(cx: float, cy: float, side: float, angle: float) -> None:
    c, s = np.cos(angle), np.sin(angle)
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side / 2
    # A mild perspective squeeze keeps the corners off 90°.
    local[2:] *= 0.9
    corners = local @ np.array([[c, -s], [s, c]]).T + [cx, cy]
    img = antialiased_quad(corners)
    prior = corners + np.random.default_rng(0).normal(scale=1.0, size=corners.shape)
    found = detect_square_corners(img, prior)
    assert found is not None
    assert float(np.max(np.linalg.norm(found - corners, axis=1))) < 0.2


def test_corner_detection_gives_up_rather_than_guessing() -> None:
    corners = np.array([[300.0, 200.0], [360.0, 200.0], [360.0, 260.0], [300.0, 260.0]])
    img = antialiased_quad(corners)
    assert detect_square_corners(img, corners + 12.0) is None  # far from any edge
    blank = ColorImage(stamp_ns=0, pixels=np.full((480, 640, 3), 200, np.uint8))
    assert detect_square_corners(blank, corners) is None
    assert detect_square_corners(img, np.array([[1.0, 1.0], *corners[1:]])) is None  # off the border


def look_down(eye: list[float], target: list[float]) -> np.ndarray:
    z = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    return g.make_transform(np.column_stack([x, np.cross(z, x), z]), eye)


def test_joint_refinement_recovers_the_camera_to_base_chain() -> None:
    rng = np.random.default_rng(4)
    T_wc = look_down([0.2, -0.2, 0.6], [0.2, 0.15, 0.0])
    T_cw = g.invert_transform(T_wc)
    T_bw = g.make_transform(g.rotation_about_axis([0, 0, 1], -1.4), [0.3, 0.2, 0.0])
    marked_w = np.array(
        [[0, 0, 0], [0.06, 0, 0], [0.06, 0.06, 0], [0, 0.06, 0], [0.03, 0, 0], [0, 0.03, 0.0]]
    )
    marked_uv = g.project(g.transform_points(T_cw, marked_w), INTR) + rng.normal(scale=0.25, size=(6, 2))
    touched_w = np.column_stack([rng.uniform(0, 0.35, 12), rng.uniform(0, 0.28, 12), np.zeros(12)])
    touched_uv = g.project(g.transform_points(T_cw, touched_w), INTR) + rng.normal(scale=0.25, size=(12, 2))
    touched_b = g.transform_points(T_bw, touched_w) + rng.normal(scale=0.001, size=(12, 3))
    pnp = g.solve_pnp(marked_w, marked_uv, INTR)
    seed_fit = g.fit_rigid_transform(
        pixels_to_world(touched_uv, np.zeros(12), pnp.T_camera_from_world, INTR), touched_b
    )
    T_cw_r, T_bw_r = refine_jointly(
        pnp.T_camera_from_world,
        seed_fit.T_dst_from_src,
        marked_uv=marked_uv,
        marked_world=marked_w,
        touched_uv=touched_uv,
        touched_base=touched_b,
        heights=np.zeros(12),
        intr=INTR,
        sigma_px=0.3,
        sigma_m=0.001,
    )
    # Over the table, the refined chain maps pixels to the base within a few millimetres.
    grid_w = np.column_stack(
        [np.repeat(np.linspace(0, 0.35, 8), 6), np.tile(np.linspace(0, 0.28, 6), 8), np.zeros(48)]
    )
    grid_uv = g.project(g.transform_points(T_cw, grid_w), INTR)
    predicted = g.transform_points(T_bw_r, pixels_to_world(grid_uv, np.zeros(48), T_cw_r, INTR))
    errors_mm = 1000 * np.linalg.norm(predicted - g.transform_points(T_bw, grid_w), axis=1)
    assert float(np.max(errors_mm)) < 4.0
    # The refined solution is still rigid.
    for T in (T_cw_r, T_bw_r):
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
