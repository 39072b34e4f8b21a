"""Obstacle set: spheres (a point is a sphere of radius 0) in the robot base (world) frame."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from robots.errors import InputError

__all__ = ["ObstacleSet"]


def _as_float_array(name: str, value: ArrayLike) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InputError(
            f"ObstacleSet.{name}: cannot convert to a float64 array ({error})"
        ) from None
    return array


@dataclass(frozen=True)
class ObstacleSet:
    """Obstacles in the robot base (world) frame. Spheres; a point is radius 0.

    Attributes:
        position_m: (M, 3) sphere centres, metres.
        velocity_m_s: (M, 3) centre velocities, m/s (zeros when unknown).
        radius_m: (M,) sphere radii, metres, >= 0.
        ids: optional labels, either empty or one per obstacle.

    The arrays are converted to float64 but not copied when they already are float64:
    treat them as read-only once handed over.

    Raises:
        InputError: naming the field, when a shape is wrong, a value is not finite, a radius
            is negative, or ``ids`` has neither 0 nor M entries.
    """

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    radius_m: np.ndarray
    ids: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        position = _as_float_array("position_m", self.position_m)
        velocity = _as_float_array("velocity_m_s", self.velocity_m_s)
        radius = _as_float_array("radius_m", self.radius_m)
        if position.ndim != 2 or position.shape[1] != 3:
            raise InputError(f"ObstacleSet.position_m: expected shape (M, 3), got {position.shape}")
        m = position.shape[0]
        if velocity.shape != (m, 3):
            raise InputError(
                f"ObstacleSet.velocity_m_s: expected shape ({m}, 3) like position_m, "
                f"got {velocity.shape}"
            )
        if radius.shape != (m,):
            raise InputError(f"ObstacleSet.radius_m: expected shape ({m},), got {radius.shape}")
        for name, array in (("position_m", position), ("velocity_m_s", velocity)):
            if not np.isfinite(array).all():
                raise InputError(f"ObstacleSet.{name}: contains non-finite values")
        if not (radius >= 0.0).all():  # also rejects NaN
            raise InputError("ObstacleSet.radius_m: radii must be finite and >= 0")
        if not np.isfinite(radius).all():
            raise InputError("ObstacleSet.radius_m: contains non-finite values")
        ids = tuple(self.ids)
        if len(ids) not in (0, m):
            raise InputError(f"ObstacleSet.ids: expected 0 or {m} labels, got {len(ids)}")
        object.__setattr__(self, "position_m", position)
        object.__setattr__(self, "velocity_m_s", velocity)
        object.__setattr__(self, "radius_m", radius)
        object.__setattr__(self, "ids", ids)

    @classmethod
    def empty(cls) -> ObstacleSet:
        """An empty set (M = 0): "clear", nothing in view."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    @classmethod
    def from_points(
        cls,
        position_m: ArrayLike,
        velocity_m_s: ArrayLike | None = None,
        radius_m: ArrayLike = 0.0,
        ids: Sequence[str] = (),
    ) -> ObstacleSet:
        """Build a set from points.

        Args:
            position_m: (M, 3) or a single (3,) point, metres.
            velocity_m_s: (M, 3), a single (3,) velocity shared by all, or None for zeros.
            radius_m: scalar (shared) or (M,), metres; default 0 (points).
            ids: optional labels, 0 or M of them.
        """
        position = _as_float_array("position_m", position_m)
        if position.ndim == 1:
            position = position.reshape(1, -1)
        if position.ndim != 2 or position.shape[1] != 3:
            raise InputError(
                f"ObstacleSet.position_m: expected shape (M, 3) or (3,), got {position.shape}"
            )
        m = position.shape[0]
        if velocity_m_s is None:
            velocity = np.zeros((m, 3))
        else:
            velocity = _as_float_array("velocity_m_s", velocity_m_s)
            if velocity.shape == (3,):
                velocity = np.broadcast_to(velocity, (m, 3)).copy()
        radius = _as_float_array("radius_m", radius_m)
        if radius.ndim == 0:
            radius = np.full(m, float(radius))
        return cls(position, velocity, radius, tuple(ids))

    def __len__(self) -> int:
        return self.position_m.shape[0]
