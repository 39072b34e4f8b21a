"""EE tracking: pose error conventions, commanded velocity, weighted objective."""

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest

from tasks.ee_tracking import EETracking, ee_tracking, pose_error


@dataclass(frozen=True)
class _Sample:
    p_m: np.ndarray
    R: np.ndarray
    v_m_s: np.ndarray
    w_rad_s: np.ndarray


def _pose(p, rotvec):
    T = np.eye(4)
    T[:3, :3] = pin.exp3(np.asarray(rotvec, dtype=float))
    T[:3, 3] = p
    return T


def test_pose_error_is_zero_at_the_target():
    T = _pose([0.3, -0.2, 0.5], [0.2, -0.4, 1.0])
    np.testing.assert_allclose(pose_error(T, T[:3, 3], T[:3, :3]), np.zeros(6), atol=1e-12)


def test_pose_error_position_and_world_axis_rotation_vector():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = _pose(rng.normal(size=3), rng.normal(size=3))
        p_d = rng.normal(size=3)
        R_d = pin.exp3(rng.normal(size=3))
        e = pose_error(T, p_d, R_d)
        np.testing.assert_allclose(e[:3], p_d - T[:3, 3])
        # world axes: rotating the current orientation by exp(e_o) from the left gives R_d
        np.testing.assert_allclose(pin.exp3(e[3:]) @ T[:3, :3], R_d, atol=1e-9)
        assert np.linalg.norm(e[3:]) <= np.pi + 1e-12


def test_pose_error_sign_for_a_small_rotation_about_world_z():
    R = pin.exp3(np.array([0.3, 0.0, 0.0]))  # tool tilted about world x
    R_d = pin.exp3(np.array([0.0, 0.0, 0.1])) @ R
    e = pose_error(_pose([0, 0, 0], [0.3, 0.0, 0.0]), np.zeros(3), R_d)
    np.testing.assert_allclose(e[3:], [0.0, 0.0, 0.1], atol=1e-12)


def test_commanded_velocity_is_feedforward_plus_gain_times_error():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(6, 7))
    T = _pose(rng.normal(size=3), rng.normal(size=3))
    ref = _Sample(
        rng.normal(size=3), pin.exp3(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
    )
    task = ee_tracking(J, T, ref, k_e=12.0)
    e = pose_error(T, ref.p_m, ref.R)
    np.testing.assert_allclose(task.error, e)
    np.testing.assert_allclose(task.target_velocity, np.r_[ref.v_m_s, ref.w_rad_s] + 12.0 * e)
    assert task.jacobian is J


def test_objective_equals_weighted_least_squares_at_random_points():
    rng = np.random.default_rng(2)
    J = rng.normal(size=(6, 7))
    ref = _Sample(
        rng.normal(size=3), pin.exp3(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
    )
    task = ee_tracking(J, _pose(rng.normal(size=3), rng.normal(size=3)), ref, k_e=3.0)
    w_pos = np.array([1.0, 2.0, 3.0])
    w_rot = 0.5
    objective = task.objective(w_pos, w_rot)
    W = np.diag(np.r_[w_pos, [w_rot] * 3])
    for _ in range(10):
        dq = rng.normal(size=7)
        expected = np.sum((W @ (J @ dq - task.target_velocity)) ** 2)
        assert objective.value(dq) == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(objective.H, objective.H.T)
    # the minimiser solves the weighted least-squares problem
    dq_star = np.linalg.solve(objective.H + 1e-12 * np.eye(7), -objective.c)
    dq_ls = np.linalg.lstsq(W @ J, W @ task.target_velocity, rcond=None)[0]
    np.testing.assert_allclose(J @ dq_star, J @ dq_ls, atol=1e-8)


def test_closing_the_loop_converges_to_the_reference():
    """Integrate the pose with the twist J dq = x_c (J = I): the error decays like exp(-k t)."""
    T = _pose([0.0, 0.0, 0.0], [0.4, -0.3, 0.2])
    ref = _Sample(
        np.array([0.1, 0.2, -0.1]), pin.exp3(np.array([0.0, 0.5, 0.0])), np.zeros(3), np.zeros(3)
    )
    k_e, dt = 5.0, 1e-3
    e0 = np.linalg.norm(pose_error(T, ref.p_m, ref.R))
    for _ in range(400):
        task = ee_tracking(np.eye(6), T, ref, k_e)
        twist = task.target_velocity
        T[:3, 3] += twist[:3] * dt
        T[:3, :3] = pin.exp3(twist[3:] * dt) @ T[:3, :3]
    e1 = np.linalg.norm(pose_error(T, ref.p_m, ref.R))
    assert e1 == pytest.approx(e0 * np.exp(-k_e * 0.4), rel=2e-2)


def test_validation():
    ref = _Sample(np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="k_e"):
        ee_tracking(np.zeros((6, 7)), np.eye(4), ref, -1.0)
    with pytest.raises(ValueError, match="jacobian"):
        ee_tracking(np.zeros((3, 7)), np.eye(4), ref, 1.0)
    task = ee_tracking(np.zeros((6, 7)), np.eye(4), ref, 1.0)
    with pytest.raises(ValueError, match="weights_pos"):
        task.objective(np.ones(2), 1.0)
    with pytest.raises(ValueError, match="target_velocity"):
        EETracking(np.zeros((6, 2)), np.zeros(5), np.zeros(6))
