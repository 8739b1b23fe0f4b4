"""The packaged URDFs: DESIGN.md §3 frames, the originals' limits, licences, loadable meshes."""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from grasplog.errors import GrasplogError
from grasplog.pipeline.kinematics import ROBOTS, load_robot, urdf_resource

ROBOTS_DIR = Path(str(resources.files("grasplog.robots")))

# Limits as the upstream URDFs give them (checked by hand against the originals,
# see each PROVENANCE.md): (lower, upper, velocity) per joint.
TM5_LIMITS = (
    (-3 * math.pi / 2, 3 * math.pi / 2, math.pi),
    (-math.pi, math.pi, math.pi),
    (-2.705260340591211, 2.705260340591211, math.pi),
    (-math.pi, math.pi, 5 * math.pi / 4),
    (-math.pi, math.pi, 5 * math.pi / 4),
    (-3 * math.pi / 2, 3 * math.pi / 2, 5 * math.pi / 4),
)
EXPECTED_LIMITS = {
    "tm5_700": TM5_LIMITS,
    "tm5_900": TM5_LIMITS,
    "open_manipulator_p": tuple((-math.pi / 2, math.pi / 2, 6.5) for _ in range(6)),
}
GRIPPER_OFFSET_M = {"tm5_700": 0.150, "tm5_900": 0.150, "open_manipulator_p": 0.147}


def _tree(name: str) -> ET.Element:
    return ET.fromstring(urdf_resource(name).read_text(encoding="utf-8"))


def _urdf_path(name: str) -> Path:
    return Path(str(urdf_resource(name)))


@pytest.mark.parametrize("name", ROBOTS)
def test_root_link_is_base_link_and_frames_exist(name: str) -> None:
    root = _tree(name)
    links = {link.get("name") for link in root.findall("link")}
    children = {j.find("child").get("link") for j in root.findall("joint")}  # type: ignore[union-attr]
    assert links - children == {"base_link"}
    assert {"tool0", "gripper", "base_link"} <= links
    assert "world" not in links


@pytest.mark.parametrize("name", ROBOTS)
def test_no_ros_package_paths_and_meshes_resolve(name: str) -> None:
    text = urdf_resource(name).read_text(encoding="utf-8")
    assert "package://" not in text
    folder = _urdf_path(name).parent
    meshes = [m.get("filename") for m in _tree(name).iter("mesh")]
    assert meshes, "the viewer expects collision meshes"
    for filename in meshes:
        assert filename is not None
        assert not filename.startswith("/")
        path = folder / filename
        data = path.read_bytes()
        (count,) = struct.unpack_from("<I", data, 80)
        assert len(data) == 84 + 50 * count, f"{path} is not a binary STL"


def test_meshes_stay_small() -> None:
    total = sum(p.stat().st_size for p in ROBOTS_DIR.rglob("*.stl"))
    assert total < 3_000_000


@pytest.mark.parametrize("folder", ["techman_tm5", "open_manipulator_p"])
def test_licence_and_provenance_beside_urdf(folder: str) -> None:
    files = {p.name for p in (ROBOTS_DIR / folder).iterdir()}
    assert any(f.startswith("LICENSE") for f in files)
    provenance = (ROBOTS_DIR / folder / "PROVENANCE.md").read_text(encoding="utf-8")
    for needed in ("base_link", "tool0", "gripper", "commit"):
        assert needed in provenance


@pytest.mark.parametrize("name", ROBOTS)
def test_pinocchio_loads_from_the_resource_path(name: str) -> None:
    with resources.as_file(urdf_resource(name)) as path:
        model = pin.buildModelFromUrdf(str(path))
    assert model.nq == 6
    limits = EXPECTED_LIMITS[name]
    np.testing.assert_allclose(model.lowerPositionLimit, [lo for lo, _, _ in limits], atol=1e-12)
    np.testing.assert_allclose(model.upperPositionLimit, [hi for _, hi, _ in limits], atol=1e-12)
    np.testing.assert_allclose(model.velocityLimit, [v for _, _, v in limits], atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gripper_frame_convention(name: str, seed: int) -> None:
    """+z of gripper is the flange normal (tool0 +z), origin the documented offset along it."""
    robot = load_robot(name)
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot.lower_rad, robot.upper_rad)
    T_tool0 = robot.fk(q, "tool0")
    T_gripper = robot.fk(q, "gripper")
    np.testing.assert_allclose(T_gripper[:3, 2], T_tool0[:3, 2], atol=1e-12)
    offset = T_gripper[:3, 3] - T_tool0[:3, 3]
    np.testing.assert_allclose(offset, GRIPPER_OFFSET_M[name] * T_tool0[:3, 2], atol=1e-12)


def test_open_manipulator_tool0_points_along_the_last_joint_axis() -> None:
    """tool0 +z is the flange normal: joint 6's axis (end_link +x); gripper +x joins the fingers (end_link +y)."""
    robot = load_robot("open_manipulator_p")
    q = np.array([0.3, -0.2, 0.4, 0.5, -0.6, 0.7])
    T_end = robot.fk(q, "end_link")
    T_tool0 = robot.fk(q, "tool0")
    T_gripper = robot.fk(q, "gripper")
    np.testing.assert_allclose(T_tool0[:3, 2], T_end[:3, 0], atol=1e-12)
    np.testing.assert_allclose(T_gripper[:3, 0], T_end[:3, 1], atol=1e-12)
    np.testing.assert_allclose(T_tool0[:3, 3], T_end[:3, 3], atol=1e-12)


@pytest.mark.parametrize(("name", "z_m"), [("tm5_900", 1.0917), ("tm5_700", 0.8917)])
def test_tm5_zero_pose_matches_provenance(name: str, z_m: float) -> None:
    """PROVENANCE: at q = 0 the TM5 points straight up, tool0 at (0, −0.2354, z)."""
    T = load_robot(name).fk(np.zeros(6), "tool0")
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.2354, z_m], atol=1e-4)


@pytest.mark.parametrize("name", ROBOTS)
def test_mesh_bytes_for_the_viewer(name: str) -> None:
    robot = load_robot(name)
    first = next(_tree(name).iter("mesh")).get("filename")
    assert first is not None
    assert robot.mesh_bytes(first)[80:84] != b""
    with pytest.raises(GrasplogError, match="no packaged mesh"):
        robot.mesh_bytes("../kinematics.py")
    with pytest.raises(GrasplogError, match="no packaged mesh"):
        robot.mesh_bytes("meshes/missing.stl")
