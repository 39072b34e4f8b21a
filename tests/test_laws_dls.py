"""The paper's DLS laws against their closed forms (docs/architecture.md §5)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.laws.dls import (
    additive_law,
    damped_inverse,
    reduced_law,
    task_priority_law,
    variable_damping,
)

EPS, LAM = 0.04, 0.04


def _random_jacobian(rng: np.random.Generator, m: int, n: int, sigmas: np.ndarray) -> np.ndarray:
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = np.zeros((m, n))
    S[np.arange(m), np.arange(m)] = sigmas
    return U @ S @ V.T


@pytest.mark.parametrize("n", [6, 7])
def test_well_conditioned_inverse_is_the_pseudo_inverse(n: int) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        J = _random_jacobian(rng, 6, n, rng.uniform(0.2, 1.5, 6))
        inv = damped_inverse(J, EPS, LAM)
        assert inv.lambda_sq == 0.0
        np.testing.assert_allclose(inv.matrix, np.linalg.pinv(J), atol=1e-10)
        np.testing.assert_allclose(J @ inv.matrix, np.eye(6), atol=1e-10)


@pytest.mark.parametrize("n", [6, 7])
def test_ill_conditioned_inverse_matches_closed_form_and_stays_finite(n: int) -> None:
    rng = np.random.default_rng(2)
    for sigma_min in (0.03, 1e-3, 1e-9, 0.0):
        sig = np.array([1.2, 0.9, 0.7, 0.5, 0.3, sigma_min])
        J = _random_jacobian(rng, 6, n, sig)
        inv = damped_inverse(J, EPS, LAM)
        lam_sq = (1.0 - (sigma_min / EPS) ** 2) * LAM**2
        assert inv.lambda_sq == pytest.approx(lam_sq, rel=1e-6, abs=1e-15)
        closed = J.T @ np.linalg.inv(J @ J.T + lam_sq * np.eye(6))
        np.testing.assert_allclose(inv.matrix, closed, atol=1e-9)
        assert np.all(np.isfinite(inv.matrix))
        # Damping bounds the gain along the weakest direction: at most 1/(2λ).
        assert np.linalg.norm(inv.matrix, 2) <= 1.0 / (2.0 * np.sqrt(lam_sq)) + 1e-9


def test_damping_is_continuous_at_epsilon_and_maximal_at_zero() -> None:
    assert variable_damping(EPS, EPS, LAM) == 0.0
    assert variable_damping(EPS * (1 - 1e-9), EPS, LAM) < 1e-10
    assert variable_damping(0.0, EPS, LAM) == pytest.approx(LAM**2)
    assert variable_damping(2 * EPS, EPS, LAM) == 0.0


def test_additive_law_is_eq21() -> None:
    rng = np.random.default_rng(3)
    J = _random_jacobian(rng, 6, 6, rng.uniform(0.2, 1.0, 6))
    J0p = rng.normal(size=(3, 6))
    x_c, x_0 = rng.normal(size=6), rng.normal(size=3)
    dq = additive_law(np.linalg.inv(J), x_c, np.linalg.pinv(J0p), x_0)
    np.testing.assert_allclose(dq, np.linalg.solve(J, x_c) + np.linalg.pinv(J0p) @ x_0, atol=1e-10)


def test_reduced_law_pushes_the_point_and_holds_the_tool_rotation() -> None:
    rng = np.random.default_rng(4)
    J = _random_jacobian(rng, 6, 6, rng.uniform(0.3, 1.0, 6))
    J0p = rng.normal(size=(3, 6))
    x_c, x_0 = np.zeros(6), rng.normal(size=3)
    J_R = np.vstack([J0p, J[3:]])
    JR_star = damped_inverse(J_R, EPS, LAM).matrix
    dq = reduced_law(np.linalg.inv(J), x_c, JR_star, x_0)
    np.testing.assert_allclose(J0p @ dq, x_0, atol=1e-8)
    np.testing.assert_allclose(J[3:] @ dq, 0.0, atol=1e-8)


def test_task_priority_keeps_the_primary_task_and_uses_the_null_space() -> None:
    rng = np.random.default_rng(5)
    J = _random_jacobian(rng, 6, 7, rng.uniform(0.3, 1.0, 6))
    J0p = rng.normal(size=(3, 7))
    x_c, x_0 = rng.normal(size=6), rng.normal(size=3)
    J_star = damped_inverse(J, EPS, LAM).matrix
    dq = task_priority_law(J, J_star, x_c, J0p, x_0, EPS, LAM)
    # Primary task exact (J well conditioned, so no damping).
    np.testing.assert_allclose(J @ dq, x_c, atol=1e-9)
    # Secondary through the 1-D null space: J_0p N has rank 1, so its σ_min is 0 and the
    # damping is at its maximum λ_max².
    Jp = np.linalg.pinv(J)
    M = J0p @ (np.eye(7) - Jp @ J)
    M_star = M.T @ np.linalg.inv(M @ M.T + LAM**2 * np.eye(3))
    expected = Jp @ x_c + M_star @ (x_0 - J0p @ Jp @ x_c)
    np.testing.assert_allclose(dq, expected, atol=1e-7)
    # The secondary motion lives in the null space of the primary task.
    np.testing.assert_allclose(J @ (dq - Jp @ x_c), 0.0, atol=1e-9)
