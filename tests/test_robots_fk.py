"""Forward kinematics of the shipped robots against closed forms written from the public data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots import load_robot

# ---------------------------------------------------------------------------------- UR5

UR5_A_M = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
UR5_D_M = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
UR5_ALPHA_RAD = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def dh(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def ur5_dh_fk(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for a, alpha, d, theta in zip(UR5_A_M, UR5_ALPHA_RAD, UR5_D_M, q, strict=True):
        T = T @ dh(a, alpha, d, theta)
    return T


UR5_CONFIGS = [
    np.zeros(6),
    np.deg2rad([0, -90, 90, -90, -90, 0]),
    np.array([0.3, -1.2, 1.5, -0.7, 0.9, 2.1]),
    np.array([-2.5, 0.4, -2.2, 3.0, -1.1, -5.9]),
    np.array([6.2, -6.1, 0.01, 1.57, 3.14, -3.14]),
]


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


@pytest.fixture(scope="module")
def iiwa():
    return load_robot("iiwa14")


def test_ur5_flange_at_zero_is_the_published_value(ur5) -> None:
    ur5.update(np.zeros(6))
    T = ur5.T_world_frame("tool0")
    np.testing.assert_allclose(T[:3, 3], [-0.81725, -0.19145, -0.005491], atol=1e-12)
    np.testing.assert_allclose(T, ur5_dh_fk(np.zeros(6)), atol=1e-12)


@pytest.mark.parametrize("q", UR5_CONFIGS, ids=lambda q: np.array2string(q, precision=2))
def test_ur5_flange_matches_dh_product(ur5, q: np.ndarray) -> None:
    ur5.update(q)
    expected = ur5_dh_fk(q)
    np.testing.assert_allclose(ur5.T_world_frame("tool0"), expected, atol=1e-12)
    np.testing.assert_allclose(ur5.T_world_tool(), expected, atol=1e-12)  # no tool: flange


def test_ur5_matches_dh_at_random_configurations(ur5) -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(ur5.q_min_rad, ur5.q_max_rad)
        ur5.update(q)
        np.testing.assert_allclose(ur5.T_world_frame("tool0"), ur5_dh_fk(q), atol=1e-12)


def test_ur5_gripper_is_210mm_along_flange_z() -> None:
    robot = load_robot("ur5", tool="gripper_210mm")
    q = UR5_CONFIGS[2]
    robot.update(q)
    T_flange_tool = np.eye(4)
    T_flange_tool[2, 3] = 0.210
    np.testing.assert_allclose(robot.T_world_tool(), ur5_dh_fk(q) @ T_flange_tool, atol=1e-12)


# --------------------------------------------------------------------------------- iiwa


def rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def iiwa_hand_fk(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange (p, R): straight-up arm, axes z, y, z, -y, z, y, z, pivots at 0.36/0.42/0.40/0.126."""
    up = np.array([0.0, 0.0, 1.0])
    R = rot("z", q[0])
    p = 0.36 * up
    R = R @ rot("y", q[1]) @ rot("z", q[2])
    p = p + R @ (0.42 * up)
    R = R @ rot("y", -q[3]) @ rot("z", q[4])
    p = p + R @ (0.40 * up)
    R = R @ rot("y", q[5]) @ rot("z", q[6])
    p = p + R @ (0.126 * up)
    return p, R


IIWA_HAND = [
    # (q in degrees, flange position, flange z axis), derived by hand from the axis convention
    ([0, 0, 0, 0, 0, 0, 0], [0, 0, 1.306], [0, 0, 1]),
    # joint 2 +90 deg about +y tips the whole arm above the shoulder (z 0.36) onto +x
    ([0, 90, 0, 0, 0, 0, 0], [0.946, 0, 0.36], [1, 0, 0]),
    # ... and joint 1 +90 deg about z turns that onto +y
    ([90, 90, 0, 0, 0, 0, 0], [0, 0.946, 0.36], [0, 1, 0]),
    # joint 4 +90 deg about -y folds the forearm (above z 0.78) onto -x
    ([0, 0, 0, 90, 0, 0, 0], [-0.526, 0, 0.78], [-1, 0, 0]),
    # joint 6 +90 deg about +y points the last 0.126 m along +x
    ([0, 0, 0, 0, 0, 90, 0], [0.126, 0, 1.18], [1, 0, 0]),
    # home: upper arm 30 deg from vertical, forearm horizontal, flange down
    ([0, 30, 0, -60, 0, 90, 0], [0.61, 0, 0.36 + 0.42 * math.cos(math.radians(30)) - 0.126],
     [0, 0, -1]),
]  # fmt: skip


@pytest.mark.parametrize(("q_deg", "p_m", "z_axis"), IIWA_HAND)
def test_iiwa_flange_at_hand_computed_poses(iiwa, q_deg, p_m, z_axis) -> None:
    iiwa.update(np.deg2rad(q_deg))
    T = iiwa.T_world_tool()
    np.testing.assert_allclose(T[:3, 3], p_m, atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], z_axis, atol=1e-12)


def test_iiwa_zero_pose_flange_frame_is_world_aligned(iiwa) -> None:
    iiwa.update(np.zeros(7))
    np.testing.assert_allclose(iiwa.T_world_frame("iiwa_link_ee")[:3, :3], np.eye(3), atol=1e-15)


def test_iiwa_joint_7_turns_the_flange_about_its_axis(iiwa) -> None:
    iiwa.update(np.deg2rad([0, 0, 0, 0, 0, 0, 90]))
    np.testing.assert_allclose(iiwa.T_world_tool()[:3, :3], rot("z", math.pi / 2), atol=1e-12)


def test_iiwa_matches_hand_chain_at_random_configurations(iiwa) -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = rng.uniform(iiwa.q_min_rad, iiwa.q_max_rad)
        iiwa.update(q)
        p, R = iiwa_hand_fk(q)
        T = iiwa.T_world_tool()
        np.testing.assert_allclose(T[:3, 3], p, atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)


# ------------------------------------------------------------------------ home and tools


@pytest.mark.parametrize("name", ["ur5", "iiwa14"])
@pytest.mark.parametrize("tool", [None, "gripper_210mm"])
def test_home_pose_points_the_tool_down(name: str, tool: str | None) -> None:
    robot = load_robot(name, tool=tool)
    robot.update(robot.q_home_rad)
    T = robot.T_world_tool()
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    assert 0.15 < T[2, 3] < 0.7  # in front of the robot, above the floor


def test_home_poses_are_the_documented_ones(ur5, iiwa) -> None:
    np.testing.assert_allclose(np.rad2deg(ur5.q_home_rad), [0, -90, 90, -90, -90, 0], atol=1e-12)
    np.testing.assert_allclose(np.rad2deg(iiwa.q_home_rad), [0, 30, 0, -60, 0, 90, 0], atol=1e-12)


# ------------------------------------------------------------------------------ regions


@pytest.mark.parametrize("tool", [None, "gripper_210mm"])
def test_ur5_capsules_form_a_chain_from_base_to_tool(tool: str | None) -> None:
    robot = load_robot("ur5", tool=tool)
    chain = ("A-B", "B-C", "C-C1", "C1-D", "D-E", "E-F", "F-G")  # the paper's Fig. 5
    gripper = () if tool is None else ("gripper",)  # the tool's region, flange to tool
    # A0, B0: the shoulder housings (not in the paper; see robot.toml)
    assert robot.region_names == ("A-B", "A0", "B0", *chain[1:], *gripper)
    chain_index = [robot.region_names.index(n) for n in (*chain, *gripper)]
    rng = np.random.default_rng(3)
    for q in [*UR5_CONFIGS, *(rng.uniform(-np.pi, np.pi, 6) for _ in range(20))]:
        robot.update(q)
        a_all, b_all = robot.region_segments()
        a, b = a_all[chain_index], b_all[chain_index]
        np.testing.assert_allclose(a[0], 0.0, atol=1e-15)  # A: base origin
        np.testing.assert_allclose(b[:-1], a[1:], atol=1e-12)  # shared control points
        np.testing.assert_allclose(b[-1], robot.T_world_tool()[:3, 3], atol=1e-12)  # G: tool
        T = ur5_dh_fk(q)
        lengths = np.linalg.norm(b - a, axis=1)
        np.testing.assert_allclose(
            lengths[1:6], [0.425, 0.1197, 0.39225, 0.093, 0.09465], atol=1e-12
        )
        np.testing.assert_allclose(a[6], T[:3, 3] - 0.0823 * T[:3, 2], atol=1e-12)  # F
        np.testing.assert_allclose(b[6], T[:3, 3], atol=1e-12)  # G: the flange


@pytest.mark.parametrize("tool", [None, "gripper_210mm"])
def test_iiwa_spheres_sit_on_the_arm_axis_equidistant(tool: str | None) -> None:
    robot = load_robot("iiwa14", tool=tool)
    names = robot.region_names
    # A0: link 1's capsule (not in the paper); gripper: the tool's capsule, flange to tool
    extra = {"A0"} | (set() if tool is None else {"gripper"})
    assert len(names) == 14 + len(extra)
    assert (
        set(names)
        == {"A", "B", "C", "A1", "A2", "A3", "A4", "B1", "B2", "B3", "B4"}
        | {
            "C1",
            "C2",
            "E",
        }
        | extra
    )
    spheres = [i for i, n in enumerate(names) if n not in extra]
    index = {n: i for i, n in enumerate(names)}
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(robot.q_min_rad, robot.q_max_rad)
        robot.update(q)
        a, b = robot.region_segments()
        np.testing.assert_array_equal(a[spheres], b[spheres])  # the paper's 14 spheres
        A, B, C, E = (a[index[n]] for n in "ABCE")
        np.testing.assert_allclose(A, [0.0, 0.0, 0.36], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(B - A), 0.42, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(C - B), 0.40, atol=1e-12)
        np.testing.assert_allclose(E, robot.T_world_frame("iiwa_link_ee")[:3, 3], atol=1e-12)
        for start, end, inner in [(A, B, "A"), (B, C, "B")]:
            for i in range(1, 5):
                expected = start + i / 5 * (end - start)
                np.testing.assert_allclose(a[index[f"{inner}{i}"]], expected, atol=1e-12)
        flange = robot.T_world_frame("iiwa_link_ee")[:3, 3]
        for i in (1, 2):
            expected = C + i / 3 * (flange - C)
            np.testing.assert_allclose(a[index[f"C{i}"]], expected, atol=1e-12)
