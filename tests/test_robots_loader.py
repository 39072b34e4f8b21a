"""load_robot: shipped robots, robots from a directory, and the errors for bad input."""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from robots import RobotConfigError, available_robots, load_robot

ROBOTS_DIR = Path(__file__).resolve().parents[1] / "robots"

# A planar 2-link arm (links 0.5 and 0.3 m along x, joints about z), mounted on a pedestal
# that puts its base 1 m up and turned 90 deg in the URDF's world, plus a third joint
# (a "finger") that robot.toml leaves out, so the loader must lock it.
TWO_LINK_URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="world"/>
  <joint name="pedestal" type="fixed">
    <parent link="world"/><child link="base"/>
    <origin xyz="0.2 0 1.0" rpy="0 0 1.5707963267948966"/>
  </joint>
  <link name="base"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="2"/>
  </joint>
  <link name="link1">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="3"/>
  </joint>
  <link name="link2">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="finger" type="prismatic">
    <parent link="link2"/><child link="finger_link"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="10" velocity="0.1"/>
  </joint>
  <link name="finger_link">
    <inertial><mass value="0.1"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="flange_joint" type="fixed">
    <parent link="link2"/><child link="flange"/>
    <origin xyz="0.3 0 0" rpy="0 1.5707963267948966 0"/>
  </joint>
  <link name="flange"/>
</robot>
"""

TWO_LINK_TOML = """
urdf = "two_link.urdf"
base_frame = "base"
flange_frame = "flange"
joints = ["j1", "j2"]
q_home_deg = [10, 20]

[limits]
ddq_max_rad_s2 = [6.0, 7.0]

[tools.stick]
xyz_m = [0, 0, 0.1]

[[regions]]
name = "forearm"
frame = "link2"
a_m = [0, 0, 0]
b_m = "tool"
radius_m = 0.04

[[regions]]
name = "elbow"
frame = "link1"
center_m = [0.5, 0, 0]
radius_m = 0.05
"""


def write_robot(directory: Path, toml: str = TWO_LINK_TOML) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "two_link.urdf").write_text(TWO_LINK_URDF)
    (directory / "robot.toml").write_text(toml)
    return directory


def copy_shipped(name: str, tmp_path: Path) -> Path:
    target = tmp_path / name
    shutil.copytree(ROBOTS_DIR / name, target, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    return target


def edit_toml(directory: Path, pattern: str, replacement: str) -> None:
    path = directory / "robot.toml"
    text, count = re.subn(pattern, replacement, path.read_text(), count=1, flags=re.MULTILINE)
    assert count == 1, f"pattern {pattern!r} not found"
    path.write_text(text)


# ---------------------------------------------------------------------- shipped robots


def test_shipped_robots_load_by_name() -> None:
    assert available_robots() == ("iiwa14", "ur5")
    ur5 = load_robot("ur5")
    iiwa = load_robot("iiwa14")
    assert (ur5.name, ur5.nq, iiwa.name, iiwa.nq) == ("ur5", 6, "iiwa14", 7)
    assert ur5.joint_names[0] == "shoulder_pan_joint" and iiwa.joint_names[-1] == "iiwa_joint_7"
    assert ur5.tool_names == ("gripper_210mm",) and iiwa.tool_names == ("gripper_210mm",)
    assert ur5.urdf_path is not None and ur5.urdf_path.is_file()
    assert len(ur5.region_radius_m) == 9 and len(iiwa.region_radius_m) == 15


def test_tool_none_is_the_flange() -> None:
    robot = load_robot("ur5", tool="none")
    assert robot.tool is None
    robot.update(robot.q_home_rad)
    np.testing.assert_allclose(robot.T_world_tool(), robot.T_world_frame("tool0"))


def test_shipped_robot_loads_from_a_copied_directory(tmp_path: Path) -> None:
    directory = copy_shipped("iiwa14", tmp_path)
    from_dir = load_robot(directory, tool="gripper_210mm")
    from_file = load_robot(str(directory / "robot.toml"), tool="gripper_210mm")
    shipped = load_robot("iiwa14", tool="gripper_210mm")
    assert from_dir.name == "iiwa14" and from_file.region_names == shipped.region_names
    q = np.deg2rad([10, 20, 30, -40, 50, 60, 70])
    from_dir.update(q)
    shipped.update(q)
    np.testing.assert_array_equal(from_dir.region_segments()[0], shipped.region_segments()[0])


@pytest.mark.parametrize("name", ["ur5", "iiwa14"])
def test_shipped_urdf_compiles_in_mujoco_with_the_same_joints(name: str) -> None:
    mujoco = pytest.importorskip("mujoco")
    robot = load_robot(name)
    mj = mujoco.MjModel.from_xml_path(str(robot.urdf_path))
    names = tuple(mj.joint(i).name for i in range(mj.njnt))
    assert names == robot.joint_names
    np.testing.assert_allclose(mj.jnt_range[:, 0], robot.q_min_rad, atol=1e-9)
    np.testing.assert_allclose(mj.jnt_range[:, 1], robot.q_max_rad, atol=1e-9)
    assert (mj.body_mass[1:] > 0).all()


# ------------------------------------------------------------------- from a directory


def test_two_link_robot_from_a_directory(tmp_path: Path) -> None:
    robot = load_robot(write_robot(tmp_path / "arm"), tool="stick")
    assert robot.name == "arm"  # default: the directory name
    assert robot.joint_names == ("j1", "j2")  # "finger" locked
    np.testing.assert_allclose(robot.q_home_rad, np.deg2rad([10, 20]))
    np.testing.assert_allclose(robot.q_min_rad, [-3, -2.5])  # from the URDF
    np.testing.assert_allclose(robot.dq_max_rad_s, [2, 3])
    np.testing.assert_allclose(robot.ddq_max_rad_s2, [6, 7])
    l1, l2, stick = 0.5, 0.3, 0.1
    rng = np.random.default_rng(20)
    for q1, q2 in rng.uniform(-2.5, 2.5, size=(10, 2)):
        robot.update(np.array([q1, q2]))
        # world frame = "base": the pedestal offset and turn are gone
        reach = l1 + 0.0
        elbow = np.array([reach * math.cos(q1), reach * math.sin(q1), 0.0])
        direction = np.array([math.cos(q1 + q2), math.sin(q1 + q2), 0.0])
        tip = elbow + (l2 + stick) * direction  # flange z is along link 2's x
        T = robot.T_world_tool()
        np.testing.assert_allclose(T[:3, 3], tip, atol=1e-12)
        np.testing.assert_allclose(T[:3, 2], direction, atol=1e-12)
        a, b = robot.region_segments()
        np.testing.assert_allclose(a, [elbow, elbow], atol=1e-12)
        np.testing.assert_allclose(b, [tip, elbow], atol=1e-12)
        J = robot.tool_jacobian()
        np.testing.assert_allclose(
            J[:2], [[-tip[1], -(tip - elbow)[1]], [tip[0], (tip - elbow)[0]]], atol=1e-12
        )


def test_limits_in_robot_toml_override_the_urdf(tmp_path: Path) -> None:
    toml = TWO_LINK_TOML.replace("[limits]", "[limits]\nq_max_deg = [90, 45]\ndq_max_deg_s = 30")
    robot = load_robot(write_robot(tmp_path / "arm", toml))
    np.testing.assert_allclose(robot.q_max_rad, np.deg2rad([90, 45]))
    np.testing.assert_allclose(robot.q_min_rad, [-3, -2.5])
    np.testing.assert_allclose(robot.dq_max_rad_s, np.deg2rad([30, 30]))


# --------------------------------------------------------------------------- errors


def test_unknown_robot_lists_valid_names() -> None:
    with pytest.raises(RobotConfigError) as info:
        load_robot("ur10")
    message = str(info.value)
    assert "unknown robot 'ur10'" in message
    assert "iiwa14, ur5" in message and "directory containing robot.toml" in message
    assert info.value.field == "robot" and info.value.valid == ("iiwa14", "ur5")


def test_directory_without_robot_toml(tmp_path: Path) -> None:
    with pytest.raises(RobotConfigError, match=r"has no robot\.toml"):
        load_robot(tmp_path)


def test_unknown_tool_lists_valid_tools() -> None:
    with pytest.raises(RobotConfigError) as info:
        load_robot("ur5", tool="gripper_300mm")
    assert "unknown tool 'gripper_300mm' for robot 'ur5'" in str(info.value)
    assert "valid tools are gripper_210mm, none" in str(info.value)
    assert info.value.field == "tool" and info.value.valid == ("gripper_210mm", "none")


def test_region_on_a_missing_link_lists_valid_frames(tmp_path: Path) -> None:
    directory = copy_shipped("ur5", tmp_path)
    edit_toml(directory, r'^frame = "upper_arm_link"', 'frame = "upper_arm"')
    with pytest.raises(RobotConfigError) as info:
        load_robot(directory)
    message = str(info.value)
    assert "regions[3] ('B-C'): unknown frame 'upper_arm'" in message
    assert "upper_arm_link" in message and "wrist_3_link" in message
    assert info.value.field == "regions[3].frame"
    assert "upper_arm_link" in info.value.valid
    assert info.value.source == directory / "robot.toml"


@pytest.mark.parametrize(
    ("pattern", "replacement", "field"),
    [
        (r'^flange_frame = "tool0"\n', "", "flange_frame"),
        (r'^urdf = "ur5.urdf"\n', "", "urdf"),
        (r"^ddq_max_rad_s2 = 4.0\n", "", "limits.ddq_max_rad_s2"),
        (r"^q_home_deg = .*\n", "", "q_home_deg"),
        (r"^radius_m = 0.075\n", "", "regions[0].radius_m"),
    ],
)
def test_missing_field_is_named(tmp_path: Path, pattern: str, replacement: str, field: str) -> None:
    directory = copy_shipped("ur5", tmp_path)
    edit_toml(directory, pattern, replacement)
    with pytest.raises(RobotConfigError, match=re.escape(f"missing required field '{field}'")):
        load_robot(directory)


def test_unknown_flange_frame_lists_valid_frames(tmp_path: Path) -> None:
    directory = copy_shipped("ur5", tmp_path)
    edit_toml(directory, r'^flange_frame = "tool0"', 'flange_frame = "flange"')
    with pytest.raises(RobotConfigError, match=r"flange_frame: unknown frame 'flange'.*tool0"):
        load_robot(directory)


def test_misspelled_key_lists_valid_keys(tmp_path: Path) -> None:
    directory = copy_shipped("ur5", tmp_path)
    edit_toml(directory, r"^dq_max_rad_s = 3.14", "dq_max_rads = 3.14")
    with pytest.raises(RobotConfigError) as info:
        load_robot(directory)
    assert "unknown key limits.dq_max_rads" in str(info.value)
    assert "dq_max_rad_s" in info.value.valid


def test_unknown_joint_lists_valid_joints(tmp_path: Path) -> None:
    toml = TWO_LINK_TOML.replace('joints = ["j1", "j2"]', 'joints = ["j1", "elbow"]')
    with pytest.raises(RobotConfigError) as info:
        load_robot(write_robot(tmp_path / "arm", toml))
    assert "unknown joint 'elbow'; valid joints are j1, j2, finger" in str(info.value)


def test_wrong_length_vector_names_the_joints(tmp_path: Path) -> None:
    toml = TWO_LINK_TOML.replace("q_home_deg = [10, 20]", "q_home_deg = [10, 20, 30]")
    with pytest.raises(RobotConfigError, match="q_home_deg must have 2 values"):
        load_robot(write_robot(tmp_path / "arm", toml))


def test_home_outside_limits_is_rejected(tmp_path: Path) -> None:
    toml = TWO_LINK_TOML.replace("q_home_deg = [10, 20]", "q_home_deg = [10, 170]")
    with pytest.raises(
        RobotConfigError, match="q_home is outside the position limits at joints j2"
    ):
        load_robot(write_robot(tmp_path / "arm", toml))


def test_tool_endpoint_on_another_link_is_rejected(tmp_path: Path) -> None:
    toml = TWO_LINK_TOML.replace('frame = "link2"', 'frame = "link1"')
    with pytest.raises(RobotConfigError, match="endpoint 'tool' rides on joint 'j2'"):
        load_robot(write_robot(tmp_path / "arm", toml))


def test_moving_base_frame_is_rejected(tmp_path: Path) -> None:
    toml = TWO_LINK_TOML.replace('base_frame = "base"', 'base_frame = "link1"')
    with pytest.raises(
        RobotConfigError,
        match="must be fixed to the model root: valid frames are base, pedestal, universe, world",
    ):
        load_robot(write_robot(tmp_path / "arm", toml))


def test_invalid_toml_names_the_file(tmp_path: Path) -> None:
    directory = write_robot(tmp_path / "arm", "urdf = \n")
    with pytest.raises(RobotConfigError, match="invalid TOML") as info:
        load_robot(directory)
    assert info.value.source == directory / "robot.toml"
