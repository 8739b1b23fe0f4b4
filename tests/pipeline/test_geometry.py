"""Pinhole model, transforms, quaternions, PnP and world → base fits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasplog.errors import CalibrationError
from grasplog.pipeline import geometry as g
from grasplog.types import CameraIntrinsics

D435 = CameraIntrinsics(width=640, height=480, fx=615.0, fy=615.5, cx=319.5, cy=241.0)
DISTORTED = CameraIntrinsics(
    width=640,
    height=480,
    fx=615.0,
    fy=615.5,
    cx=319.5,
    cy=241.0,
    distortion=(0.05, -0.02, 0.001, -0.0005, 0.0),
)

finite = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
angles = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)


def random_rotation(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return g.matrix_from_quat(q / np.linalg.norm(q))


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_from_camera for an optical frame (z forward, y down) looking at target."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return g.make_transform(np.column_stack([x, y, z]), eye)


@given(x=finite, y=finite, z=st.floats(min_value=0.2, max_value=3.0))
def test_back_projection_of_a_projected_point_returns_it(x: float, y: float, z: float) -> None:
    p = np.array([[x * z * 0.5, y * z * 0.4, z]])
    uv = g.project(p, D435)
    back = g.back_project(uv, [z], D435)
    np.testing.assert_allclose(back, p, atol=1e-12)


@given(x=st.floats(-0.3, 0.3), y=st.floats(-0.3, 0.3), z=st.floats(0.3, 2.0))
@settings(max_examples=50)
def test_back_projection_undoes_lens_distortion(x: float, y: float, z: float) -> None:
    p = np.array([[x * z, y * z, z]])
    uv = g.project(p, DISTORTED)
    back = g.back_project(uv, [z], DISTORTED)
    np.testing.assert_allclose(back, p, atol=2e-5 * z)


def test_distortion_moves_off_centre_points() -> None:
    p = [[0.3, 0.2, 1.0]]
    shift = g.project(p, DISTORTED) - g.project(p, DISTORTED, distort=False)
    assert float(np.linalg.norm(shift)) > 1.0


def test_projection_follows_seed000_eqs_10_11() -> None:
    uv = g.project([[0.1, -0.05, 0.5]], D435)[0]
    assert uv[0] == pytest.approx(615.0 * 0.1 / 0.5 + 319.5)
    assert uv[1] == pytest.approx(615.5 * -0.05 / 0.5 + 241.0)
    assert np.isnan(g.project([[0.0, 0.0, -1.0]], D435)).all()


@given(seed=st.integers(0, 2**32 - 1))
def test_quaternion_round_trip(seed: int) -> None:
    r = random_rotation(seed)
    q = g.quat_from_matrix(r)
    assert q[3] >= 0
    assert math.isclose(float(np.linalg.norm(q)), 1.0, rel_tol=1e-12)
    np.testing.assert_allclose(g.matrix_from_quat(q), r, atol=1e-12)


@given(seed=st.integers(0, 2**32 - 1), t=st.tuples(finite, finite, finite))
def test_transform_inverse_and_pose_round_trip(seed: int, t: tuple[float, float, float]) -> None:
    m = g.make_transform(random_rotation(seed), t)
    np.testing.assert_allclose(g.chain(m, g.invert_transform(m)), np.eye(4), atol=1e-12)
    pose = g.pose_from_matrix(m, frame_id="base_link")
    np.testing.assert_allclose(g.matrix_from_pose(pose), m, atol=1e-12)
    pts = np.array([[0.1, 0.2, 0.3], [-1.0, 0.5, 2.0]])
    np.testing.assert_allclose(
        g.transform_points(g.invert_transform(m), g.transform_points(m, pts)), pts, atol=1e-12
    )


@given(axis=st.tuples(finite, finite, finite).filter(lambda a: np.linalg.norm(a) > 0.1), angle=angles)
def test_rotation_about_axis_keeps_the_axis(axis: tuple[float, float, float], angle: float) -> None:
    r = g.rotation_about_axis(axis, angle)
    np.testing.assert_allclose(r @ np.asarray(axis), np.asarray(axis), atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_ray_plane_intersection_lands_on_the_plane() -> None:
    T_wc = look_at(np.array([0.3, -0.4, 0.6]), np.array([0.05, 0.05, 0.0]))
    T_cw = g.invert_transform(T_wc)
    normal_c = T_cw[:3, :3] @ [0.0, 0.0, 1.0]
    origin_c = T_cw[:3, 3]
    uv = [[100.0, 100.0], [320.0, 240.0], [600.0, 400.0]]
    pts_c = g.ray_plane_intersection(uv, D435, plane_point_camera_m=origin_c, plane_normal_camera=normal_c)
    pts_w = g.transform_points(T_wc, pts_c)
    np.testing.assert_allclose(pts_w[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(g.project(pts_c, D435), uv, atol=1e-9)


SQUARE_6 = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.06, 0.0, 0.0],
        [0.06, 0.06, 0.0],
        [0.0, 0.06, 0.0],
        [0.03, 0.0, 0.0],
        [0.0, 0.03, 0.0],
    ]
)


@pytest.mark.parametrize("method", ["sqpnp", "iterative"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pnp_recovers_a_known_pose(method: g.PnPMethod, seed: int) -> None:
    rng = np.random.default_rng(seed)
    eye = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.5, -0.2), rng.uniform(0.4, 0.8)])
    T_wc = look_at(eye, np.array([0.03, 0.03, 0.0]))
    uv = g.project(g.transform_points(g.invert_transform(T_wc), SQUARE_6), D435)
    result = g.solve_pnp(SQUARE_6, uv, D435, method=method)
    np.testing.assert_allclose(result.T_world_from_camera, T_wc, atol=1e-6)
    assert result.rms_px < 1e-6
    noisy = uv + rng.normal(scale=0.2, size=uv.shape)
    noisy_result = g.solve_pnp(SQUARE_6, noisy, D435, method=method)
    assert noisy_result.rms_px < 0.5
    assert noisy_result.errors_px.shape == (6,)
    # With 0.2 px noise on a 6 cm square the centre stays within a millimetre across the
    # ray; along it (range) a 6 cm target constrains the distance to about 1 %.
    centre_c = g.transform_points(noisy_result.T_camera_from_world, [[0.03, 0.03, 0.0]])[0]
    true_c = g.transform_points(g.invert_transform(T_wc), [[0.03, 0.03, 0.0]])[0]
    ray = true_c / np.linalg.norm(true_c)
    err = centre_c - true_c
    assert float(np.linalg.norm(err - (err @ ray) * ray)) < 0.001
    assert abs(float(err @ ray)) < 0.02 * float(np.linalg.norm(true_c))


def test_pnp_refuses_too_few_or_invalid_points() -> None:
    uv = g.project(SQUARE_6[:3] + np.array([0.0, 0.0, 0.5]), D435)
    with pytest.raises(CalibrationError, match="at least 4"):
        g.solve_pnp(SQUARE_6[:3], uv, D435)
    with pytest.raises(CalibrationError, match="one pixel per world point"):
        g.solve_pnp(SQUARE_6, uv, D435)
    bad = np.vstack([uv, uv[:1], [[np.nan, 1.0]], uv[:1]])
    with pytest.raises(CalibrationError, match="NaN"):
        g.solve_pnp(SQUARE_6, bad, D435)


@given(theta=angles, tx=finite, ty=finite, seed=st.integers(0, 1000))
def test_planar_map_recovers_seed000_eq28(theta: float, tx: float, ty: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    world = np.column_stack([rng.uniform(0, 0.4, 12), rng.uniform(0, 0.3, 12), np.full(12, 0.003)])
    c, s = math.cos(theta), math.sin(theta)
    r = np.array([[c, -s], [s, c]])
    base = np.column_stack([world[:, :2] @ r.T + [tx, ty], world[:, 2] - 0.02])
    fit = g.fit_planar_map(world, base)
    np.testing.assert_allclose(fit.R, r, atol=1e-9)
    np.testing.assert_allclose(fit.T_m, [tx, ty], atol=1e-9)
    assert fit.z_offset_m == pytest.approx(-0.02)
    assert float(fit.errors_m.max()) < 1e-9
    np.testing.assert_allclose(fit.apply(world), base, atol=1e-9)
    np.testing.assert_allclose(g.transform_points(fit.T_base_from_world(), world), base, atol=1e-9)
    affine = g.fit_planar_map(world, base, rigid=False)
    np.testing.assert_allclose(affine.R, r, atol=1e-9)


def test_planar_map_residuals_reflect_measurement_noise() -> None:
    rng = np.random.default_rng(7)
    world = np.column_stack([rng.uniform(0, 0.4, 400), rng.uniform(0, 0.3, 400), np.zeros(400)])
    base = world + rng.normal(scale=0.001, size=world.shape)
    fit = g.fit_planar_map(world, base)
    # 2-D residual of N(0, 1 mm) per axis: RMS ≈ √2 mm.
    assert float(np.sqrt(np.mean(fit.errors_m**2))) == pytest.approx(math.sqrt(2) * 0.001, rel=0.1)
    with pytest.raises(CalibrationError, match="at least 3"):
        g.fit_planar_map(world[:2], base[:2], rigid=False)


@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.5, 2.0))
@settings(max_examples=40)
def test_rigid_fit_recovers_se3_and_similarity(seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.5, 0.5, size=(8, 3))
    m = g.make_transform(random_rotation(seed), rng.uniform(-1, 1, 3))
    dst = g.transform_points(m, src)
    fit = g.fit_rigid_transform(src, dst)
    np.testing.assert_allclose(fit.T_dst_from_src, m, atol=1e-9)
    assert fit.rms_m < 1e-9
    sim = g.fit_rigid_transform(src, scale * (src @ m[:3, :3].T) + m[:3, 3], with_scale=True)
    assert sim.scale == pytest.approx(scale, rel=1e-9)


def test_rigid_fit_handles_planar_sets_and_refuses_lines() -> None:
    src = np.column_stack([np.random.default_rng(1).uniform(0, 0.3, (10, 2)), np.zeros(10)])
    m = g.make_transform(random_rotation(3), [0.4, -0.1, 0.2])
    fit = g.fit_rigid_transform(src, g.transform_points(m, src))
    np.testing.assert_allclose(fit.T_dst_from_src, m, atol=1e-9)
    line = np.column_stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)])
    with pytest.raises(CalibrationError, match="collinear"):
        g.fit_rigid_transform(line, line)
