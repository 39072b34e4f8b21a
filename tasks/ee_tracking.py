"""End-effector (tool) tracking: pose error and commanded task velocity.

Pose error, world axes (docs/architecture.md §5):

    e = [p_d - p ; log3(R_d R^T)]          (6,)  metres, radians

``log3(R_d R^T)`` is the rotation vector that turns the current orientation R into R_d,
expressed in world axes, so ``w = k e_o`` rotates the tool towards R_d. The commanded task
velocity is ``x_c = [v_d ; w_d] + k_e e`` and the task is ``J dq = x_c`` with J the (6, n)
tool Jacobian in world axes at the tool origin, rows [linear; angular].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from robots.errors import InputError
from tasks.base import LeastSquares, Objective
from tasks.reference_sample import ReferenceSample

__all__ = ["EETracking", "ee_tracking", "pose_error"]


def pose_error(T_world_tool: np.ndarray, p_d: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """Pose error ``[p_d - p ; log3(R_d R^T)]`` in world axes.

    Args:
        T_world_tool: (4, 4) current tool pose in the world frame.
        p_d: (3,) desired tool position, world, metres.
        R_d: (3, 3) desired tool orientation, world.

    Returns:
        (6,) error: position (m) then rotation vector (rad), world axes.
    """
    error = np.empty(6)
    error[:3] = p_d - T_world_tool[:3, 3]
    error[3:] = pin.log3(R_d @ T_world_tool[:3, :3].T)
    return error


def _row_weights(weights_pos: ArrayLike, weights_rot: ArrayLike) -> np.ndarray:
    """(6,) diagonal of W from scalar or (3,) position and rotation weights."""
    if isinstance(weights_pos, (float, int)) and isinstance(weights_rot, (float, int)):
        w = np.array((weights_pos,) * 3 + (weights_rot,) * 3, dtype=np.float64)
    else:
        w = np.empty(6)
        for name, value, rows in (
            ("weights_pos", weights_pos, w[:3]),
            ("weights_rot", weights_rot, w[3:]),
        ):
            array = np.asarray(value, dtype=np.float64)
            if array.shape not in ((), (3,)):
                raise InputError(
                    f"EETracking: {name} must be a scalar or shape (3,), got {array.shape}"
                )
            rows[:] = array
    return w


@dataclass(frozen=True)
class EETracking:
    """The tracking task ``J dq = x_c`` of one tick.

    Attributes:
        jacobian: (6, n) tool Jacobian, world axes, rows [linear; angular].
        target_velocity: (6,) commanded twist ``x_c = [v_d; w_d] + k_e e``, (m/s, rad/s).
        error: (6,) pose error ``e``, (m, rad), world axes.
    """

    jacobian: np.ndarray
    target_velocity: np.ndarray
    error: np.ndarray

    def __post_init__(self) -> None:
        if self.jacobian.ndim != 2 or self.jacobian.shape[0] != 6:
            raise InputError(
                f"EETracking.jacobian: expected shape (6, n), got {self.jacobian.shape}"
            )
        if self.target_velocity.shape != (6,):
            raise InputError(
                f"EETracking.target_velocity: expected shape (6,), got {self.target_velocity.shape}"
            )
        if self.error.shape != (6,):
            raise InputError(f"EETracking.error: expected shape (6,), got {self.error.shape}")

    def least_squares(
        self, weights_pos: ArrayLike = 1.0, weights_rot: ArrayLike = 1.0
    ) -> LeastSquares:
        """Weighted residual ``W (J dq - x_c)``, ``W = diag(weights_pos, weights_rot)``.

        Args:
            weights_pos: scalar or (3,) weights of the linear rows (1/(m/s)).
            weights_rot: scalar or (3,) weights of the angular rows (1/(rad/s)).
        """
        w = _row_weights(weights_pos, weights_rot)
        return LeastSquares(self.jacobian * w[:, None], self.target_velocity * w)

    def objective(self, weights_pos: ArrayLike = 1.0, weights_rot: ArrayLike = 1.0) -> Objective:
        """``||W (J dq - x_c)||^2`` as an Objective (see ``least_squares`` for the weights).

        ``H = 2 J^T W^2 J``, ``c = -2 J^T W^2 x_c``, ``const = x_c^T W^2 x_c``.
        """
        w = _row_weights(weights_pos, weights_rot)
        w *= w
        jt_w2 = self.jacobian.T * w  # (n, 6)
        H = jt_w2 @ self.jacobian
        H *= 2.0
        c = jt_w2 @ self.target_velocity
        c *= -2.0
        x = self.target_velocity
        return Objective(H, c, float(w @ (x * x)))


def ee_tracking(
    J: np.ndarray, T_world_tool: np.ndarray, ref: ReferenceSample, k_e: float
) -> EETracking:
    """Build the tracking task of one tick.

    Args:
        J: (6, n) tool Jacobian, world axes at the tool origin, rows [linear; angular].
        T_world_tool: (4, 4) current tool pose, world.
        ref: reference sample with ``p_m`` (3,), ``R`` (3, 3), ``v_m_s`` (3,), ``w_rad_s`` (3,).
        k_e: error gain, 1/s (>= 0); ``K = k_e I`` (paper eq. 20).

    Returns:
        EETracking with ``x_c = [v_d; w_d] + k_e e``.
    """
    if not k_e >= 0.0:
        raise InputError(f"ee_tracking: k_e must be >= 0 (1/s), got {k_e}")
    error = pose_error(T_world_tool, ref.p_m, ref.R)
    target = error * k_e
    target[:3] += ref.v_m_s
    target[3:] += ref.w_rad_s
    return EETracking(jacobian=J, target_velocity=target, error=error)
