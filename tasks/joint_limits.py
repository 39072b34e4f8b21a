"""Joint velocity bounds from velocity, position and acceleration limits (docs/architecture.md §6).

For each joint i, with ``D_hi = q_max - q >= 0`` and ``D_lo = q - q_min >= 0`` the room left:

    velocity      -dq_max                      <= dq <= dq_max
    position      -gamma D_lo / dt             <= dq <= gamma D_hi / dt
    braking       -(sqrt(a^2 dt^2 + 2 a D_lo) - a dt) <= dq <= sqrt(a^2 dt^2 + 2 a D_hi) - a dt
    acceleration  dq_prev - a dt               <= dq <= dq_prev + a dt      (a = ddq_max)

The braking bound (optional, on by default) is the discrete-time viability bound: from a
velocity inside it the joint can still stop before its limit while decelerating at most at
``a``; it is what keeps the position and acceleration bounds compatible on the next tick. With
``braking=False`` the set is exactly docs/architecture.md §6's.

A joint already outside its range (``D < 0``) is only forbidden to go further out (its room is
taken as 0): the bounds never demand a jump back that the acceleration limit cannot give.

Empty intersection. The velocity, position and braking bounds always contain 0, so they never
conflict with each other; only the acceleration window can miss them (the joint moves too fast
to stop before its limit, or ``dq_prev`` is above a newly lowered ``dq_max``). Then position
and velocity safety win: the bound collapses to the point of the velocity/position interval
closest to the acceleration window (``lower == upper``), i.e. the acceleration limit is broken
by the least amount that keeps the joint inside its range and speed limit. ``lower > upper`` is
never returned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from robots.errors import InputError
from tasks.base import Bounds
from tasks.kernels import braking_speed, kernels

__all__ = ["JointLimits", "braking_speed", "joint_velocity_bounds", "scale_to_limits"]


def _limit_vector(name: str, value: ArrayLike, n: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0:
        return np.full(n, float(array))
    if array.shape != (n,):
        raise InputError(
            f"JointLimits.{name}: expected a scalar or shape ({n},), got {array.shape}"
        )
    return array


@dataclass(frozen=True)
class JointLimits:
    """Joint limits plus the tick's period and gain, validated once; ``velocity_bounds`` per tick.

    Attributes:
        q_min_rad, q_max_rad: (n,) position limits, rad (q_min <= q_max).
        dq_max_rad_s: (n,) speed limits, rad/s (> 0); a scalar is broadcast.
        ddq_max_rad_s2: (n,) acceleration limits, rad/s^2 (> 0); a scalar is broadcast.
        dt_s: control period, s (> 0).
        gamma: fraction of the remaining range that may be covered in one tick, in (0, 1].
        braking: add the discrete-time braking bound (see the module docstring). Default True.

    Raises:
        InputError: naming the field, for a bad shape or value.
    """

    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    dq_max_rad_s: np.ndarray
    ddq_max_rad_s2: np.ndarray
    dt_s: float
    gamma: float
    braking: bool = True

    def __post_init__(self) -> None:
        q_min = np.asarray(self.q_min_rad, dtype=np.float64)
        if q_min.ndim != 1:
            raise InputError(f"JointLimits.q_min_rad: expected shape (n,), got {q_min.shape}")
        n = q_min.shape[0]
        q_max = _limit_vector("q_max_rad", self.q_max_rad, n)
        v_max = _limit_vector("dq_max_rad_s", self.dq_max_rad_s, n)
        a_max = _limit_vector("ddq_max_rad_s2", self.ddq_max_rad_s2, n)
        if not (q_min <= q_max).all():
            bad = np.flatnonzero(~(q_min <= q_max)).tolist()
            raise InputError(f"JointLimits.q_min_rad: q_min > q_max (or NaN) at indices {bad}")
        if not (np.isfinite(q_min).all() and np.isfinite(q_max).all()):
            raise InputError("JointLimits.q_min_rad/q_max_rad: must be finite")
        if not ((v_max > 0.0).all() and np.isfinite(v_max).all()):
            raise InputError(f"JointLimits.dq_max_rad_s: must be finite and > 0, got {v_max}")
        if not ((a_max > 0.0).all() and np.isfinite(a_max).all()):
            raise InputError(f"JointLimits.ddq_max_rad_s2: must be finite and > 0, got {a_max}")
        if not (self.dt_s > 0.0 and np.isfinite(self.dt_s)):
            raise InputError(f"JointLimits.dt_s: must be > 0 s, got {self.dt_s}")
        if not 0.0 < self.gamma <= 1.0:
            raise InputError(f"JointLimits.gamma: must be in (0, 1], got {self.gamma}")
        for name, value in (
            ("q_min_rad", q_min),
            ("q_max_rad", q_max),
            ("dq_max_rad_s", v_max),
            ("ddq_max_rad_s2", a_max),
        ):
            object.__setattr__(self, name, value)
        # The per-tick loop is a compiled kernel (tasks.kernels); compile it now, off the tick.
        object.__setattr__(self, "_kernel", kernels().joint_bounds)
        # Writable contiguous copies for it (numba's fast dispatch path).
        copies = tuple(np.array(x) for x in (q_min, q_max, v_max, a_max))
        object.__setattr__(self, "_kernel_limits", copies)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.q_min_rad.shape[0]

    def velocity_bounds(self, q: np.ndarray, dq_prev: np.ndarray) -> Bounds:
        """Bounds on dq at joint positions ``q`` (n,) after the command ``dq_prev`` (n,).

        Raises:
            InputError: when q or dq_prev has the wrong shape or holds NaN.
        """
        n = self.q_min_rad.shape[0]
        if q.shape != (n,) or dq_prev.shape != (n,):
            raise InputError(
                f"JointLimits.velocity_bounds: q and dq_prev must have shape ({n},), "
                f"got {q.shape}, {dq_prev.shape}"
            )
        if not (q.flags.writeable and q.flags.c_contiguous and q.dtype == np.float64):
            q = np.array(q, dtype=np.float64)
        if not (dq_prev.flags.writeable and dq_prev.flags.c_contiguous):
            dq_prev = np.array(dq_prev, dtype=np.float64)
        elif dq_prev.dtype != np.float64:
            dq_prev = dq_prev.astype(np.float64)
        lower = np.empty(n)
        upper = np.empty(n)
        ok = self._kernel(
            q, dq_prev, *self._kernel_limits,
            self.gamma / self.dt_s, float(self.dt_s), bool(self.braking), lower, upper,
        )  # fmt: skip
        if not ok:
            raise InputError("JointLimits.velocity_bounds: q or dq_prev holds NaN")
        return Bounds(lower, upper)

    def velocity_bounds_into(
        self, q: np.ndarray, dq_prev: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        """:meth:`velocity_bounds` written into ``lower``, ``upper`` (n,) float64 (the QP laws'
        buffers; same values), without the shape checks: q, dq_prev (n,) float64.

        Raises:
            InputError: when q or dq_prev holds NaN.
        """
        ok = self._kernel(
            q, dq_prev, *self._kernel_limits,
            self.gamma / self.dt_s, float(self.dt_s), bool(self.braking), lower, upper,
        )  # fmt: skip
        if not ok:
            raise InputError("JointLimits.velocity_bounds_into: q or dq_prev holds NaN")


def joint_velocity_bounds(
    q: np.ndarray,
    dq_prev: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    dq_max: ArrayLike,
    ddq_max: ArrayLike,
    dt: float,
    gamma: float,
    *,
    braking: bool = True,
) -> Bounds:
    """Box on dq combining velocity, position (and braking) and acceleration limits.

    Validates the limits on every call; in a control loop build ``JointLimits`` once and call
    its ``velocity_bounds(q, dq_prev)`` (same result, a fraction of the cost).

    Args:
        q: (n,) joint positions, rad.
        dq_prev: (n,) previous joint velocity command, rad/s.
        q_min, q_max: (n,) joint position limits, rad (q_min <= q_max).
        dq_max: (n,) or scalar joint speed limits, rad/s (> 0).
        ddq_max: (n,) or scalar joint acceleration limits, rad/s^2 (> 0).
        dt: control period, s (> 0).
        gamma: fraction of the remaining range that may be covered in one tick, in (0, 1].
        braking: add the discrete-time braking bound (see module docstring).

    Returns:
        Bounds with lower <= upper everywhere (see the module docstring for how an empty
        intersection is resolved).

    Raises:
        InputError: for dt <= 0, gamma outside (0, 1], non-positive limits, q_min > q_max,
            mismatched shapes, or NaN in q / dq_prev.
    """
    limits = JointLimits(q_min, q_max, dq_max, ddq_max, dt, gamma, braking)
    return limits.velocity_bounds(np.asarray(q, dtype=np.float64), np.asarray(dq_prev, float))


def scale_to_limits(dq: np.ndarray, dq_max: ArrayLike) -> tuple[np.ndarray, float]:
    """Scale ``dq`` uniformly (direction kept) so that ``|dq_i| <= dq_max_i`` for every joint.

    Args:
        dq: (n,) joint velocity, rad/s.
        dq_max: (n,) or scalar speed limits, rad/s (> 0).

    Returns:
        (dq_scaled, scale) with ``scale = min(1, min_i dq_max_i / |dq_i|)`` in (0, 1] and
        ``dq_scaled = scale * dq``.

    Raises:
        InputError: when dq is not finite or a limit is not > 0.
    """
    v_max = np.asarray(dq_max, dtype=np.float64)
    if not (v_max > 0.0).all():
        raise InputError(f"scale_to_limits: dq_max must be > 0, got {v_max}")
    if not np.isfinite(dq).all():
        raise InputError(f"scale_to_limits: dq must be finite, got {dq}")
    ratio = float(np.max(np.abs(dq) / v_max))
    if ratio <= 1.0:
        return dq.copy(), 1.0
    scale = 1.0 / ratio
    return dq * scale, scale
