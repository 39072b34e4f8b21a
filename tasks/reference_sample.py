"""The desired tool motion at one instant: what the tool-tracking task follows."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ReferenceSample"]


@dataclass(frozen=True, init=False)
class ReferenceSample:
    """Desired tool pose and twist at one instant, world (base) frame.

    Produced by the off-line plan (``controller.planning.reference``), by servo commands or
    by a test; read by :func:`tasks.ee_tracking.ee_tracking` and the laws.

    Attributes:
        p_m: Position, (3,), m.
        R: Orientation, (3, 3).
        v_m_s: Linear velocity, (3,), m/s: the time derivative of ``p_m``.
        w_rad_s: Angular velocity, (3,), rad/s, world axes: Ṙ = [w]× R.
    """

    p_m: np.ndarray
    R: np.ndarray
    v_m_s: np.ndarray
    w_rad_s: np.ndarray

    # One per tick: the fields set at once, not one object.__setattr__ each (frozen).
    def __init__(
        self, p_m: np.ndarray, R: np.ndarray, v_m_s: np.ndarray, w_rad_s: np.ndarray
    ) -> None:
        object.__setattr__(
            self, "__dict__", {"p_m": p_m, "R": R, "v_m_s": v_m_s, "w_rad_s": w_rad_s}
        )
