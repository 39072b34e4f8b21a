"""RobotModel: Jacobians against finite differences, caching, validation, limits."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from robots import RegionSpec, RobotConfigError, RobotModel, ToolSpec, load_robot

H = 1e-6
ROBOTS = [("ur5", None), ("ur5", "gripper_210mm"), ("iiwa14", None), ("iiwa14", "gripper_210mm")]


@pytest.fixture(scope="module", params=ROBOTS, ids=lambda p: f"{p[0]}-{p[1]}")
def robot(request) -> RobotModel:
    name, tool = request.param
    return load_robot(name, tool=tool)


def random_q(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    # keep away from the +-2 pi ends so q +- H stays meaningful
    return rng.uniform(0.8 * robot.q_min_rad, 0.8 * robot.q_max_rad)


def central_difference(robot: RobotModel, q: np.ndarray, position) -> np.ndarray:
    """(3, n) d position / dq by central differences; position() reads the updated robot."""
    columns = []
    for i in range(robot.nq):
        step = np.zeros(robot.nq)
        step[i] = H
        robot.update(q + step)
        plus = position()
        robot.update(q - step)
        minus = position()
        columns.append((plus - minus) / (2 * H))
    robot.update(q)
    return np.array(columns).T


def test_tool_jacobian_matches_finite_differences(robot: RobotModel) -> None:
    rng = np.random.default_rng(10)
    for _ in range(5):
        q = random_q(robot, rng)
        robot.update(q)
        J = robot.tool_jacobian().copy()
        R0 = robot.T_world_tool()[:3, :3]
        assert J.shape == (6, robot.nq)
        J_lin = central_difference(robot, q, lambda: robot.T_world_tool()[:3, 3])
        np.testing.assert_allclose(J[:3], J_lin, atol=1e-8)
        # angular rows: world-axes rotation vector of R(q + dq) R(q)^T

        def rotation_vector(R0=R0):
            return pin.log3(robot.T_world_tool()[:3, :3] @ R0.T)

        J_ang = central_difference(robot, q, rotation_vector)
        np.testing.assert_allclose(J[3:], J_ang, atol=1e-8)


def test_region_point_jacobian_matches_finite_differences(robot: RobotModel) -> None:
    rng = np.random.default_rng(11)
    K = len(robot.region_names)
    for _ in range(3):
        q = random_q(robot, rng)
        for k in range(K):
            t = float(rng.uniform())
            robot.update(q)
            J = robot.region_point_jacobian(k, t)

            def point(k=k, t=t):
                a, b = robot.region_segments()
                return a[k] + t * (b[k] - a[k])

            np.testing.assert_allclose(J, central_difference(robot, q, point), atol=1e-8)


def test_batched_region_jacobians_equal_single_ones(robot: RobotModel) -> None:
    rng = np.random.default_rng(12)
    robot.update(random_q(robot, rng))
    K = len(robot.region_names)
    k = rng.integers(0, K, size=40)
    t = rng.uniform(size=40)
    t[:2] = (0.0, 1.0)
    # singles first (per-frame pinocchio Jacobians), then the vectorised batch
    singles = [robot.region_point_jacobian(int(k[p]), t[p]) for p in range(40)]
    J = robot.region_point_jacobians(k, t)
    assert J.shape == (40, 3, robot.nq)
    np.testing.assert_allclose(J, np.array(singles), atol=1e-14)
    assert robot.region_point_jacobians(np.zeros(0, dtype=int), np.zeros(0)).shape == (
        0,
        3,
        robot.nq,
    )


def test_batched_region_jacobians_match_finite_differences(robot: RobotModel) -> None:
    rng = np.random.default_rng(18)
    q = random_q(robot, rng)
    K = len(robot.region_names)
    k = np.arange(K)
    t = rng.uniform(size=K)
    robot.update(q)
    J = robot.region_point_jacobians(k, t)

    def points():
        a, b = robot.region_segments()
        return (a + t[:, None] * (b - a)).ravel()

    J_fd = central_difference(robot, q, points).reshape(K, 3, robot.nq)
    np.testing.assert_allclose(J, J_fd, atol=1e-8)


def test_single_jacobian_after_batched_reads_the_same_tick(robot: RobotModel) -> None:
    rng = np.random.default_rng(13)
    q1, q2 = random_q(robot, rng), random_q(robot, rng)
    k = len(robot.region_names) - 1  # the tool region (region 1 may sit on joint 1's axis)
    robot.update(q1)
    before = robot.region_point_jacobians(np.array([0, k]), np.array([0.5, 0.5]))
    robot.update(q2)
    single = robot.region_point_jacobian(k, 0.5)  # must not reuse q1's cache
    robot.update(q2)
    fresh = robot.region_point_jacobians(np.array([k]), np.array([0.5]))[0]
    np.testing.assert_allclose(single, fresh, atol=1e-14)
    assert not np.allclose(before[1], single)


def test_point_and_frame_jacobians_match_finite_differences(robot: RobotModel) -> None:
    rng = np.random.default_rng(14)
    frame = "tool0" if robot.name == "ur5" else "iiwa_link_5"
    offset_local = np.array([0.05, -0.12, 0.2])  # a point rigidly attached to that link
    for _ in range(3):
        q = random_q(robot, rng)
        robot.update(q)

        def point():
            T = robot.T_world_frame(frame)
            return T[:3, :3] @ offset_local + T[:3, 3]

        p = point()
        J = robot.point_jacobian(frame, p)
        np.testing.assert_allclose(J, central_difference(robot, q, point), atol=1e-8)
        J_frame = robot.frame_jacobian(frame)
        origin = lambda: robot.T_world_frame(frame)[:3, 3]  # noqa: E731
        np.testing.assert_allclose(J_frame[:3], central_difference(robot, q, origin), atol=1e-8)
        # the point Jacobian at the frame origin is the frame's linear Jacobian
        np.testing.assert_allclose(robot.point_jacobian(frame, origin()), J_frame[:3], atol=1e-14)


def test_region_segments_follow_the_spec_frames(robot: RobotModel) -> None:
    """Every endpoint is the spec's local point carried by its link (tool point for 'tool')."""
    rng = np.random.default_rng(15)
    robot.update(random_q(robot, rng))
    a, b = robot.region_segments()
    assert a.shape == b.shape == (len(robot.region_names), 3)
    k = robot.region_names.index("F-G" if robot.name == "ur5" else "A2")
    T = robot.T_world_frame(robot.region_frames[k])
    if robot.name == "ur5":
        np.testing.assert_allclose(a[k], T[:3, 3], atol=1e-14)
        np.testing.assert_allclose(b[k], T[:3, :3] @ [0, 0, 0.0823] + T[:3, 3], atol=1e-14)
        np.testing.assert_allclose(b[k], robot.T_world_frame("tool0")[:3, 3], atol=1e-14)
    else:
        np.testing.assert_allclose(a[k], T[:3, :3] @ [0, 0, 0.168] + T[:3, 3], atol=1e-14)


def test_segments_without_the_strided_fast_path_are_identical(robot: RobotModel) -> None:
    rng = np.random.default_rng(17)
    q = random_q(robot, rng)
    slow = load_robot(robot.name, tool=None if robot.tool is None else robot.tool.name)
    slow._all_translations = None  # force the per-frame fallback
    robot.update(q)
    slow.update(q)
    for fast_points, slow_points in zip(
        robot.region_segments(), slow.region_segments(), strict=True
    ):
        np.testing.assert_array_equal(fast_points, slow_points)


def test_cached_results_are_read_only_and_refreshed_by_update(robot: RobotModel) -> None:
    rng = np.random.default_rng(16)
    robot.update(random_q(robot, rng))
    a, _ = robot.region_segments()
    J = robot.tool_jacobian()
    assert robot.region_segments()[0] is a  # cached within the tick
    with pytest.raises(ValueError, match="read-only"):
        a[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        J[0, 0] = 1.0
    a_old, J_old = a.copy(), J.copy()
    robot.update(random_q(robot, rng))
    a2, _ = robot.region_segments()
    assert a2 is not a
    np.testing.assert_array_equal(a, a_old)  # the old tick's snapshot did not move
    assert not np.allclose(a2, a_old)
    assert not np.allclose(robot.tool_jacobian(), J_old)


@pytest.mark.parametrize(
    "bad",
    [np.zeros(3), np.zeros((1, 7)), np.array([np.nan] * 7), np.array([0, 0, np.inf, 0, 0, 0, 0])],
)
def test_update_rejects_bad_q(bad: np.ndarray) -> None:
    robot = load_robot("iiwa14")
    with pytest.raises(ValueError, match="q must"):
        robot.update(bad)


def test_update_accepts_lists_and_other_dtypes() -> None:
    robot = load_robot("iiwa14")
    robot.update([0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(robot.T_world_tool()[:3, 3], [0, 0, 1.306], atol=1e-12)
    robot.update(np.deg2rad([0, 90, 0, 0, 0, 0, 0]).astype(np.float32))
    np.testing.assert_allclose(robot.T_world_tool()[:3, 3], [0.946, 0, 0.36], atol=1e-6)


def test_region_jacobian_arguments_are_checked() -> None:
    robot = load_robot("ur5")
    K = len(robot.region_names)
    for k, t in [(K, 0.5), (-1, 0.5), (0, 1.5), (0, math.nan)]:
        with pytest.raises(ValueError, match="must be"):
            robot.region_point_jacobian(k, t)
    with pytest.raises(ValueError, match="k must be"):
        robot.region_point_jacobians(np.array([0, K]), np.array([0.1, 0.2]))
    with pytest.raises(ValueError, match="k must be"):
        robot.region_point_jacobians(np.array([-1]), np.array([0.1]))
    with pytest.raises(ValueError, match="t must be"):
        robot.region_point_jacobians(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError, match="equal length"):
        robot.region_point_jacobians(np.array([0, 1]), np.array([0.1]))
    with pytest.raises(RobotConfigError, match=r"valid frames are .*tool0"):
        robot.frame_jacobian("flange")


def test_limits_come_from_robot_toml_in_si_units() -> None:
    ur5 = load_robot("ur5")
    np.testing.assert_allclose(ur5.q_max_rad, 2 * np.pi)
    np.testing.assert_allclose(ur5.q_min_rad, -2 * np.pi)
    np.testing.assert_allclose(ur5.dq_max_rad_s, 3.14)
    np.testing.assert_allclose(ur5.ddq_max_rad_s2, 4.0)
    iiwa = load_robot("iiwa14")
    np.testing.assert_allclose(np.rad2deg(iiwa.q_max_rad), [170, 120, 170, 120, 170, 120, 175])
    np.testing.assert_allclose(
        np.rad2deg(iiwa.q_min_rad), [-170, -120, -170, -120, -170, -120, -175]
    )
    np.testing.assert_allclose(np.rad2deg(iiwa.dq_max_rad_s), [85, 85, 100, 75, 130, 135, 135])
    np.testing.assert_allclose(iiwa.ddq_max_rad_s2, 5.0)
    np.testing.assert_allclose(iiwa.model.velocityLimit, iiwa.dq_max_rad_s)  # kept in sync
    with pytest.raises(ValueError, match="read-only"):
        iiwa.q_max_rad[0] = 0.0


def test_model_built_in_code_with_tool_and_sphere_at_tool() -> None:
    model = pin.buildSampleModelManipulator()
    T = np.eye(4)
    T[:3, 3] = (0.0, 0.0, 0.1)
    robot = RobotModel(
        model,
        name="sample",
        base_frame="universe",
        flange_frame="effector_body",
        regions=[RegionSpec("tip", "effector_body", "tool", "tool", 0.05)],
        ddq_max_rad_s2=np.full(model.nq, 3.0),
        dq_max_rad_s=np.full(model.nq, 1.0),
        tool=ToolSpec("probe", T),
    )
    q = np.linspace(-0.5, 0.5, model.nq)
    robot.update(q)
    a, _ = robot.region_segments()
    np.testing.assert_allclose(a[0], robot.T_world_tool()[:3, 3])
    expected = robot.T_world_frame("effector_body") @ T
    np.testing.assert_allclose(robot.T_world_tool(), expected, atol=1e-14)
    np.testing.assert_allclose(robot.region_point_jacobian(0, 0.3), robot.tool_jacobian()[:3])
    with pytest.raises(RobotConfigError, match="ddq_max_rad_s2"):
        RobotModel(
            model,
            name="sample",
            base_frame="universe",
            flange_frame="effector_body",
            regions=[],
            ddq_max_rad_s2=np.zeros(model.nq),
        )
