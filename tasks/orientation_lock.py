"""Reduced-mode orientation lock: the tool's angular velocity as a hard equality.

    J_o dq = w_d + k_o log3(R_d R^T)

``J_o`` is the (3, n) angular part of the tool Jacobian (world axes); ``log3(R_d R^T)`` is the
orientation error in world axes (as in ``tasks.ee_tracking``), so a tilt drifting off R_d is
pulled back at rate ``k_o``. With ``w_d = 0`` and ``R_d`` the current goal orientation this
holds the tool's orientation fixed while the arm dodges (paper eqs. 22-23).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robots.errors import InputError
from tasks.base import Equality

__all__ = ["orientation_lock"]


def orientation_lock(
    J_o: np.ndarray, R_world_tool: np.ndarray, R_d: np.ndarray, w_d: np.ndarray, k_o: float
) -> Equality:
    """Equality ``J_o dq = w_d + k_o log3(R_d R^T)``.

    Args:
        J_o: (3, n) angular rows of the tool Jacobian, world axes.
        R_world_tool: (3, 3) current tool orientation R.
        R_d: (3, 3) desired tool orientation, world.
        w_d: (3,) desired angular velocity, world axes, rad/s.
        k_o: orientation error gain, 1/s (>= 0).

    Returns:
        Equality with A = J_o (3, n) and b (3,) in rad/s.
    """
    if J_o.ndim != 2 or J_o.shape[0] != 3:
        raise InputError(f"orientation_lock: J_o must have shape (3, n), got {J_o.shape}")
    if not k_o >= 0.0:
        raise InputError(f"orientation_lock: k_o must be >= 0 (1/s), got {k_o}")
    b = pin.log3(R_d @ R_world_tool.T)
    b *= k_o
    b += w_d
    return Equality(J_o, b)
