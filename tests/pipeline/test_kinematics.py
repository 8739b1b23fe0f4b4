"""Arm models: the OpenMANIPULATOR-P against seed 002's DH table, limits, FK, IK round trips."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from grasplog.errors import GrasplogError
from grasplog.pipeline import kinematics
from grasplog.pipeline.kinematics import (
    ROBOTS,
    SEED002_TABLE1_RANGE_DEG,
    KinematicsError,
    load_robot,
    pose_matrix,
    rotation_error_rad,
)

# --------------------------------------------------------------------------- seed 002 Table 3

# Modified (Craig) DH, seed 002 Table 3: (a_{k-1} m, alpha_{k-1} rad, d_k m) for k = 1..6.
DH_TABLE3 = (
    (0.0, 0.0, 0.0),
    (0.0, -math.pi / 2, 0.0),
    (0.26569, 0.0, 0.0),
    (0.030, -math.pi / 2, 0.258),
    (0.0, math.pi / 2, 0.0),
    (0.0, -math.pi / 2, 0.0),
)
# The URDF's zero is not the DH zero: theta_k = q_k + offset_k. At q = 0 the upper arm
# leans 30 mm forward over its 264 mm, and the forearm is horizontal.
DH_THETA_OFFSET = (0.0, -math.atan2(0.264, 0.030), -math.atan2(0.030, 0.264), 0.0, 0.0, 0.0)
# DH frame 0 sits where joint 1's axis meets joint 2's (0.126 + 0.033 m above base_link).
T_BASE_FROM_DH0 = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0.159], [0, 0, 0, 1.0]])
URDF_AXES = ((0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0), (0, 1, 0), (1, 0, 0))


def _dh_frames(q: np.ndarray, table: tuple[tuple[float, float, float], ...] = DH_TABLE3) -> list[np.ndarray]:
    """T_base_from_DHk, k = 1..6, by the modified DH convention Rx(α) Tx(a) Rz(θ) Tz(d)."""
    T = T_BASE_FROM_DH0.copy()
    frames = []
    for (a, alpha, d), theta in zip(table, np.asarray(q) + DH_THETA_OFFSET, strict=True):
        ca, sa, ct, st_ = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
        step = np.array(
            [
                [ct, -st_, 0.0, a],
                [st_ * ca, ct * ca, -sa, -sa * d],
                [st_ * sa, ct * sa, ca, ca * d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ step
        frames.append(T)
    return frames


def _urdf_joint_axes(q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(origin, unit axis) of every URDF joint in base_link at q."""
    robot = load_robot("open_manipulator_p")
    model = robot._model  # the test reads pinocchio's joint placements directly
    data = model.createData()
    pin.forwardKinematics(model, data, np.asarray(q, dtype=np.float64))
    return [
        (data.oMi[k].translation.copy(), data.oMi[k].rotation @ np.asarray(axis, dtype=np.float64))
        for k, axis in zip(range(1, 7), URDF_AXES, strict=True)
    ]


def _distance_to_line(point: np.ndarray, origin: np.ndarray, axis: np.ndarray) -> float:
    offset = point - origin
    return float(np.linalg.norm(offset - (offset @ axis) * axis))


OMP_Q = st.lists(st.floats(-math.pi / 2, math.pi / 2), min_size=6, max_size=6)


@settings(max_examples=40, deadline=None)
@given(OMP_Q)
def test_open_manipulator_matches_seed002_dh_table(q: list[float]) -> None:
    """Every DH frame origin lies on its URDF joint axis, and the axes are the DH z axes."""
    dh = _dh_frames(np.asarray(q))
    for k, (frame, (origin, axis)) in enumerate(
        zip(dh, _urdf_joint_axes(np.asarray(q)), strict=True), start=1
    ):
        assert frame[:3, 2] @ axis == pytest.approx(1.0, abs=1e-9), f"joint {k} axis"
        # 0.1 mm: the paper rounds a2 = 265.699 mm to 265.69 mm.
        assert _distance_to_line(frame[:3, 3], origin, axis) < 1e-4, f"joint {k} origin"


@pytest.mark.parametrize("seed", range(5))
def test_open_manipulator_wrist_centre_and_flange(seed: int) -> None:
    """DH frames 4-6 share the wrist centre (spherical wrist); the flange is 123 mm beyond it (d6 = 0 in Table 3)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi / 2, math.pi / 2, 6)
    dh = _dh_frames(q)
    wrist = dh[3][:3, 3]
    np.testing.assert_allclose(dh[4][:3, 3], wrist, atol=1e-12)
    np.testing.assert_allclose(dh[5][:3, 3], wrist, atol=1e-12)
    T_tool0 = load_robot("open_manipulator_p").fk(q, "tool0")
    np.testing.assert_allclose(T_tool0[:3, 3], wrist + 0.123 * dh[5][:3, 2], atol=1e-4)


def test_dh_check_can_fail() -> None:
    """A wrong link length in the table is caught (the comparison is not vacuous)."""
    q = np.array([0.2, 0.3, -0.4, 0.5, 0.6, -0.7])
    wrong_d4 = (*DH_TABLE3[:3], (0.030, -math.pi / 2, 0.268), *DH_TABLE3[4:])
    origin, axis = _urdf_joint_axes(q)[4]
    assert _distance_to_line(_dh_frames(q)[4][:3, 3], origin, axis) < 1e-4
    assert _distance_to_line(_dh_frames(q, wrong_d4)[4][:3, 3], origin, axis) > 1e-3


# --------------------------------------------------------------------------- limits


def test_joint_limits_vs_seed002_table1() -> None:
    """The URDF's ±π/2 is kept; Table 1's wider ±180° on joints 1, 4, 6 is documented."""
    robot = load_robot("open_manipulator_p")
    wider = []
    for k, ((lo_deg, hi_deg), lo, hi) in enumerate(
        zip(SEED002_TABLE1_RANGE_DEG, robot.lower_rad, robot.upper_rad, strict=True), start=1
    ):
        assert lo == pytest.approx(-math.pi / 2)
        assert hi == pytest.approx(math.pi / 2)
        assert math.radians(lo_deg) <= lo
        assert hi <= math.radians(hi_deg)
        if (math.radians(lo_deg), math.radians(hi_deg)) != pytest.approx((lo, hi)):
            wider.append(k)
    assert wider == [1, 4, 6]
    doc = kinematics.__doc__ or ""
    assert "±180" in doc
    assert "Table 1" in doc
    assert "1, 4 and 6" in doc


@pytest.mark.parametrize("name", ["tm5_700", "tm5_900"])
def test_tm5_has_six_joints_and_the_urdf_limits(name: str) -> None:
    robot = load_robot(name)
    assert robot.joint_names == (
        "shoulder_1_joint",
        "shoulder_2_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    )
    np.testing.assert_allclose(
        robot.upper_rad, [4.71238898038469, math.pi, 2.705260340591211, math.pi, math.pi, 4.71238898038469]
    )
    np.testing.assert_allclose(robot.lower_rad, -np.asarray(robot.upper_rad))
    np.testing.assert_allclose(robot.velocity_limit_rad_s, [math.pi] * 3 + [5 * math.pi / 4] * 3)


@pytest.mark.parametrize("name", ROBOTS)
def test_home_pose_points_down_inside_the_workspace(name: str) -> None:
    robot = load_robot(name)
    T = robot.fk(robot.home_rad)
    assert T[:3, 2] @ [0, 0, -1] > 0.999
    assert robot.workspace.violation(T[:3, 3]) == ""
    assert robot.within_limits(robot.home_rad)


# --------------------------------------------------------------------------- FK


@pytest.mark.parametrize("name", ROBOTS)
def test_frame_transforms_and_edges_agree_with_fk(name: str) -> None:
    robot = load_robot(name)
    q = np.asarray(robot.home_rad) + 0.1
    links = robot.frame_transforms(q)
    assert {"base_link", "tool0", "gripper"} <= set(links)
    np.testing.assert_allclose(links["base_link"], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(links["gripper"], robot.fk(q, "gripper"), atol=1e-12)
    composed = {"base_link": np.eye(4)}
    for edge, T in robot.edge_transforms(q):
        composed[edge.child] = composed[edge.parent] @ T
    for name_, T in links.items():
        np.testing.assert_allclose(composed[name_], T, atol=1e-9)


def test_fk_refuses_bad_input() -> None:
    robot = load_robot("tm5_900")
    with pytest.raises(KinematicsError, match="6 joint positions"):
        robot.fk([0.0, 0.0])
    with pytest.raises(KinematicsError, match="finite"):
        robot.fk([math.nan] * 6)
    with pytest.raises(KinematicsError, match="no frame"):
        robot.fk(np.zeros(6), "camera_link")
    with pytest.raises(GrasplogError, match="unknown robot"):
        load_robot("ur5")


def test_load_robot_is_cached() -> None:
    assert load_robot("tm5_900") is load_robot("tm5_900")


# --------------------------------------------------------------------------- IK


def _reachable_q(name: str, data: st.DataObject) -> np.ndarray:
    robot = load_robot(name)
    q = np.array(
        [
            data.draw(st.floats(lo + 0.05, hi - 0.05))
            for lo, hi in zip(robot.lower_rad, robot.upper_rad, strict=True)
        ]
    )
    J = pin.computeFrameJacobian(
        robot._model, robot._model.createData(), q, robot.frame_id("gripper"), pin.LOCAL
    )
    assume(np.linalg.svd(J, compute_uv=False).min() > 0.02)  # away from singularities
    return q


@pytest.mark.parametrize("name", ROBOTS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_ik_round_trips_fk(name: str, data: st.DataObject) -> None:
    robot = load_robot(name)
    q = _reachable_q(name, data)
    delta = np.array([data.draw(st.floats(-0.2, 0.2)) for _ in range(6)])
    seed = robot.clip(q + delta)
    target = robot.fk(q)
    result = robot.ik(target, q0=seed)
    assert result.converged, result
    assert robot.within_limits(result.q)
    reached = robot.fk(result.q)
    assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) <= 1e-4
    assert rotation_error_rad(reached[:3, :3], target[:3, :3]) <= 1e-3


def test_ik_reports_an_unreachable_target() -> None:
    robot = load_robot("open_manipulator_p")
    result = robot.ik(pose_matrix((2.0, 0.0, 0.5), (0, 0, 0, 1)), q0=robot.home_rad)
    assert not result.converged
    assert result.position_error_m > 1.0
    assert result.iterations == 100
    assert robot.within_limits(result.q)


def test_ik_is_deterministic() -> None:
    robot = load_robot("tm5_900")
    T = pose_matrix((0.5, 0.1, 0.1), (1.0, 0.0, 0.0, 0.0))
    first = robot.ik(T, q0=robot.home_rad)
    second = robot.ik(T, q0=robot.home_rad)
    assert first.converged
    assert first == second


def test_ik_refuses_bad_targets() -> None:
    robot = load_robot("tm5_900")
    with pytest.raises(KinematicsError, match="finite 4×4"):
        robot.ik(np.full((4, 4), math.nan), q0=robot.home_rad)
    skew = np.eye(4)
    skew[0, 1] = 0.5
    with pytest.raises(KinematicsError, match="orthonormal"):
        robot.ik(skew, q0=robot.home_rad)
    with pytest.raises(KinematicsError, match="q0"):
        robot.ik(np.eye(4), q0=[0.0])


def test_pose_matrix_normalises_and_refuses_zero_quaternion() -> None:
    T = pose_matrix((1.0, 2.0, 3.0), (0.0, 0.0, 2.0, 0.0))
    np.testing.assert_allclose(T[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    with pytest.raises(KinematicsError, match="quaternion"):
        pose_matrix((0, 0, 0), (0, 0, 0, 0))


# --------------------------------------------------------------------------- workspace


def test_workspace_reasons() -> None:
    ws = load_robot("tm5_900").workspace
    assert ws.violation((0.5, 0.0, 0.2)) == ""
    assert "box" in ws.violation((0.5, 0.0, -0.01))
    assert "reach" in ws.violation((1.1, 1.1, 0.2))
    assert "keep-out" in ws.violation((0.01, 0.0, 0.5))
    assert "finite" in ws.violation((math.nan, 0.0, 0.0))
    assert "box" in ws.with_table_z(0.3).violation((0.5, 0.0, 0.2))
