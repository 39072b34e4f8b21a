"""The paper's damped-least-squares laws (docs/architecture.md §5), kept as the baseline.

Notation: ``J`` the (6, n) tool Jacobian (rows linear; angular, world axes),
``x_c = ẋ_e + K e`` the corrected tool twist, ``J_0p`` the (3, n) linear Jacobian
of the control point closest to an obstacle and ``x_0`` its repulsive velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import eigenpy
import numpy as np

from controller.laws.base import Law, LawOutput, TickState
from robots.errors import InputError
from tasks.ee_tracking import ee_tracking
from tasks.repulsion import closest_repulsion

_EIGENVALUES_ONLY = eigenpy.DecompositionOptions.EigenvaluesOnly


@dataclass(frozen=True)
class DampedInverse:
    """A damped least-squares inverse and the damping that produced it.

    Attributes:
        matrix: ``J* = Jᵀ(JJᵀ + λ²I)⁻¹``, shape (n, m).
        lambda_sq: The λ² used (0 away from singularities).
        sigma_min: Smallest singular value of ``J``.
    """

    matrix: np.ndarray
    lambda_sq: float
    sigma_min: float


def variable_damping(sigma_min: float, epsilon: float, lambda_max: float) -> float:
    """λ² = (1 − (σ_min/ε)²)·λ_max² when σ_min < ε, else 0 (docs/architecture.md §5)."""
    if sigma_min >= epsilon:
        return 0.0
    ratio = sigma_min / epsilon
    return (1.0 - ratio * ratio) * lambda_max * lambda_max


def smallest_singular_value(JJt: np.ndarray) -> float:
    """σ_min of ``J`` from its (m, m) Gram matrix ``JJᵀ`` (Eigen's symmetric eigensolver)."""
    lowest = float(eigenpy.SelfAdjointEigenSolver(JJt, _EIGENVALUES_ONLY).eigenvalues()[0])
    return math.sqrt(lowest) if lowest > 0.0 else 0.0


def damped_inverse(J: np.ndarray, epsilon: float, lambda_max: float) -> DampedInverse:
    """Damped inverse ``J* = Jᵀ(JJᵀ + λ²I)⁻¹`` of a wide or square ``J`` with variable damping.

    σ_min comes from the eigenvalues of the small symmetric ``JJᵀ`` and the inverse
    from its Cholesky factorisation (Eigen through eigenpy: a few µs, a third of
    ``numpy.linalg.svd`` at this size). ``JJᵀ + λ²I`` is positive definite whenever
    ``epsilon > 0`` (λ² > 0 exactly when σ_min < ε), so ``J*`` stays finite when ``J``
    loses rank.

    Args:
        J: Shape (m, n) with m ≤ n.
        epsilon: Singular value below which damping starts (> 0).
        lambda_max: Damping factor at σ_min = 0 (> 0).

    Raises:
        InputError: When ``J`` is taller than wide.
    """
    m, n = J.shape
    if m > n:
        raise InputError(f"damped_inverse: J must have m <= n rows, got shape {J.shape}")
    A = J @ J.T
    sigma_min = smallest_singular_value(A)
    lambda_sq = variable_damping(sigma_min, epsilon, lambda_max)
    if lambda_sq > 0.0:
        A.flat[:: m + 1] += lambda_sq
    return DampedInverse(eigenpy.LLT(A).solve(J).T, lambda_sq, sigma_min)


def additive_law(
    J_star: np.ndarray, x_c: np.ndarray, J0p_star: np.ndarray, x_0: np.ndarray
) -> np.ndarray:
    """UR5 Full mode, paper eq. 21: ``q̇ = J* x_c + J_0p* ẋ_0``."""
    return J_star @ x_c + J0p_star @ x_0


def reduced_law(
    J_star: np.ndarray, x_c: np.ndarray, JR_star: np.ndarray, x_0: np.ndarray
) -> np.ndarray:
    """Reduced mode, paper eqs. 22–23: ``q̇ = J* x_c + J_R* [ẋ_0; 0]``, ``J_R = [J_0p; J_o]``."""
    return J_star @ x_c + JR_star[:, :3] @ x_0


def task_priority_law(
    J: np.ndarray,
    J_star: np.ndarray,
    x_c: np.ndarray,
    J0p: np.ndarray,
    x_0: np.ndarray,
    epsilon: float,
    lambda_max: float,
) -> np.ndarray:
    """Redundant arm, paper eq. 19 with its lost pseudo-inverse restored.

    ``q̇ = J* x_c + (J_0p N*)* (ẋ_0 − J_0p J* x_c)``, ``N* = I − J* J``.
    """
    n = J.shape[1]
    dq_task = J_star @ x_c
    N_star = np.eye(n) - J_star @ J
    secondary = damped_inverse(J0p @ N_star, epsilon, lambda_max).matrix
    return dq_task + secondary @ (x_0 - J0p @ dq_task)


class DlsLaw(Law):
    """Law ``dls``: the paper's closed-form laws.

    Full mode uses eq. 21 on a non-redundant arm and eq. 19 (task priority) on a
    redundant one; Reduced mode uses eqs. 22–23 on both.
    """

    name = "dls"

    def compute(self, state: TickState) -> LawOutput:
        robot, p = state.robot, self.params
        J = robot.tool_jacobian()
        ee = ee_tracking(J, robot.T_world_tool(), state.reference, p.k_e)
        J_inv = damped_inverse(J, p.dls.epsilon, p.dls.lambda_max)
        info: dict[str, object] = {"lambda_sq": J_inv.lambda_sq}
        rep = None
        if state.distances is not None and len(state.obstacles) > 0:
            rep = closest_repulsion(
                state.distances, state.obstacles, robot.region_point_jacobian, p.repulsion
            )
        if rep is None or rep.activation <= 0.0:
            return LawOutput(J_inv.matrix @ ee.target_velocity, info=info)
        info.update(closest_region=rep.region, activation=rep.activation, dist_m=rep.dist_m)
        x_0 = rep.velocity_m_s
        if state.mode == "reduced":
            J_R = np.vstack([rep.jacobian, J[3:]])
            JR_star = damped_inverse(J_R, p.dls.epsilon, p.dls.lambda_max).matrix
            dq = reduced_law(J_inv.matrix, ee.target_velocity, JR_star, x_0)
        elif robot.nq > 6:
            dq = task_priority_law(
                J,
                J_inv.matrix,
                ee.target_velocity,
                rep.jacobian,
                x_0,
                p.dls.epsilon,
                p.dls.lambda_max,
            )
        else:
            J0p_star = damped_inverse(rep.jacobian, p.dls.epsilon, p.dls.lambda_max).matrix
            dq = additive_law(J_inv.matrix, ee.target_velocity, J0p_star, x_0)
        return LawOutput(dq, info=info)
