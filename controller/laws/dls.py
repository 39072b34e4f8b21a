"""The paper's damped-least-squares laws (docs/architecture.md §5), kept as the baseline.

Notation: ``J`` the (6, n) tool Jacobian (rows linear; angular, world axes),
``x_c = ẋ_e + K e`` the corrected tool twist, ``J_0p`` the (3, n) linear Jacobian
of the control point closest to an obstacle and ``x_0`` its repulsive velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import eigenpy
import numpy as np

from controller.laws.base import Law, LawOutput, TickState
from controller.laws.dls_kernels import (
    OBSTACLES_DENSE,
    OBSTACLES_GIVEN,
    OBSTACLES_NONE,
    REDUCED,
    DlsBuffers,
)
from controller.laws.dls_kernels import kernels as dls_kernels
from robots.errors import InputError
from tasks.ee_tracking import ee_tracking
from tasks.repulsion import closest_repulsion, dense_fields

if TYPE_CHECKING:
    from controller.params import ControlParams
    from robots import RobotModel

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

    On an arm of 6 or more joints the whole law runs in one compiled kernel
    (``controller.laws.dls_kernels.dls_command``) on buffers allocated here once;
    :meth:`compute_reference` is the numpy/Eigen implementation the tests hold it to, and
    the path taken for anything the kernel does not cover (fewer than 6 joints, a state of
    another robot, a reference that is not float64 arrays of the right shapes).

    Args:
        robot: The kinematic model the law reads each tick.
        params: Gains and thresholds.
        use_kernels: False = always :meth:`compute_reference`.
    """

    name = "dls"

    def __init__(self, robot: RobotModel, params: ControlParams, use_kernels: bool = True) -> None:
        super().__init__(robot, params)
        self._buffers: DlsBuffers | None = None
        self._gains_for: ControlParams | None = None
        self._command = None
        if use_kernels and robot.nq >= 6:
            self._buffers = DlsBuffers(robot)
            self._command = dls_kernels().dls_command

    def _kernel_ready(self, state: TickState) -> bool:
        """True when :meth:`compute` may run the kernel on ``state`` (gains refreshed)."""
        buf, p = self._buffers, self.params
        if buf is None or state.robot is not self.robot or not p.k_e >= 0.0:
            return False  # the reference path (which names a bad k_e)
        buf.set_gains(p.k_e, p.dls, p.repulsion)
        self._gains_for = p
        return True

    def compute(self, state: TickState) -> LawOutput:
        buf = self._buffers
        if (
            buf is None or state.robot is not self.robot or self.params is not self._gains_for
        ) and not self._kernel_ready(state):
            return self.compute_reference(state)
        distances = state.distances
        rep = None
        if distances is None:
            dist, n3, p3, vel = buf.no_dist, buf.no_field, buf.no_field, buf.no_vel
            flags = OBSTACLES_NONE
        else:
            fields = dense_fields(distances)
            if fields is not None:
                n3, p3 = fields
                dist, vel = distances.dist_m, state.obstacles.velocity_m_s
                flags = OBSTACLES_DENSE
            else:  # a point cloud: the numpy pick, the rest compiled
                dist, n3, p3, vel = buf.no_dist, buf.no_field, buf.no_field, buf.no_vel
                flags = OBSTACLES_NONE
                if len(state.obstacles) > 0:
                    rep = closest_repulsion(
                        distances, state.obstacles, self.robot.region_point_jacobian,
                        self.params.repulsion,
                    )  # fmt: skip
                if rep is not None and rep.activation > 0.0:
                    buf.j0p[...] = rep.jacobian
                    buf.x0[...] = rep.velocity_m_s
                    flags = OBSTACLES_GIVEN
        if state.mode == "reduced":
            flags += REDUCED
        ref = state.reference
        dq = np.empty(buf.n)
        try:
            active = self._command(
                buf.Jw, buf.p_tool, buf.R_tool, ref.p_m, ref.R, ref.v_m_s, ref.w_rad_s,
                dist, n3, p3, vel, flags, buf.rows, buf.small, dq,
            )  # fmt: skip
        except TypeError:  # no compiled signature for these inputs (not float64 arrays)
            active = -1
        if active < 0:  # a shape the kernel does not take: the reference says why
            return self.compute_reference(state)
        lambda_sq, region, _, activation, dist_m = buf.info.tolist()  # Python floats
        if active == 0:
            return LawOutput(dq, info={"lambda_sq": lambda_sq})
        if rep is not None:
            region, activation, dist_m = rep.region, rep.activation, rep.dist_m
        info = {
            "lambda_sq": lambda_sq,
            "closest_region": int(region),
            "activation": activation,
            "dist_m": dist_m,
        }
        return LawOutput(dq, info=info)

    def compute_reference(self, state: TickState) -> LawOutput:
        """The law with numpy and Eigen (the kernel's reference; same output)."""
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
