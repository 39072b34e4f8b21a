"""Scripted obstacle motions: where an obstacle is, and how fast it moves, at time t."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.errors import ConfigError
from tasks.obstacles import ObstacleSet


def _vec3(value: Any, field: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(field, value, "three finite numbers [x, y, z]")
    return arr


class Motion(ABC):
    """Position (3,) m and velocity (3,) m/s of one obstacle as a function of time."""

    @abstractmethod
    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(position_m, velocity_m_s)`` at ``t_s``."""


@dataclass(frozen=True)
class Static(Motion):
    """An obstacle that does not move."""

    position_m: np.ndarray

    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        return self.position_m, np.zeros(3)


@dataclass(frozen=True)
class Waypoints(Motion):
    """Piecewise-linear motion through ``positions_m`` (W, 3) at times ``times_s`` (W,).

    Before the first time the obstacle waits at the first waypoint, after the
    last it waits at the last one. The velocity is the segment's constant velocity.
    """

    times_s: np.ndarray
    positions_m: np.ndarray

    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        times, pos = self.times_s, self.positions_m
        if t_s <= times[0]:
            return pos[0], np.zeros(3)
        if t_s >= times[-1]:
            return pos[-1], np.zeros(3)
        i = int(np.searchsorted(times, t_s, side="right")) - 1
        span = times[i + 1] - times[i]
        vel = (pos[i + 1] - pos[i]) / span
        return pos[i] + vel * (t_s - times[i]), vel


@dataclass(frozen=True)
class Oscillation(Motion):
    """``centre + amplitude·sin(2π(t − t0)/period)`` while ``t0 ≤ t ≤ t1``, at rest outside."""

    center_m: np.ndarray
    amplitude_m: np.ndarray
    period_s: float
    t_start_s: float = 0.0
    t_end_s: float = float("inf")

    def state(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        tau = min(max(t_s, self.t_start_s), self.t_end_s) - self.t_start_s
        w = 2.0 * np.pi / self.period_s
        pos = self.center_m + self.amplitude_m * np.sin(w * tau)
        moving = self.t_start_s <= t_s <= self.t_end_s
        vel = self.amplitude_m * w * np.cos(w * tau) if moving else np.zeros(3)
        return pos, vel


MOTION_KINDS: tuple[str, ...] = ("static", "waypoints", "linear", "oscillation")


def motion_from_dict(spec: Mapping[str, Any], where: str) -> Motion:
    """Build a motion from a scenario table.

    Kinds: ``static`` (``position_m``), ``waypoints`` (``times_s``, ``positions_m``),
    ``linear`` (``start_m``, ``velocity_m_s``, ``t_start_s``, ``t_end_s``: moves
    with constant velocity between the two times), ``oscillation``
    (``center_m``, ``amplitude_m``, ``period_s``, optional ``t_start_s``, ``t_end_s``).

    Raises:
        ConfigError: On an unknown kind or a malformed field.
    """
    kind = spec.get("motion", "static")
    if kind == "static":
        return Static(_vec3(spec.get("position_m"), f"{where}.position_m"))
    if kind == "waypoints":
        times = np.asarray(spec.get("times_s", ()), dtype=float)
        positions = np.asarray(spec.get("positions_m", ()), dtype=float)
        if times.ndim != 1 or times.size < 2 or np.any(np.diff(times) <= 0):
            raise ConfigError(f"{where}.times_s", spec.get("times_s"), "≥ 2 increasing times")
        if positions.shape != (times.size, 3) or not np.all(np.isfinite(positions)):
            raise ConfigError(
                f"{where}.positions_m", spec.get("positions_m"), f"{times.size} points [x, y, z]"
            )
        return Waypoints(times, positions)
    if kind == "linear":
        start = _vec3(spec.get("start_m"), f"{where}.start_m")
        vel = _vec3(spec.get("velocity_m_s"), f"{where}.velocity_m_s")
        t0 = float(spec.get("t_start_s", 0.0))
        t1 = float(spec.get("t_end_s", t0 + 1.0))
        if t1 <= t0:
            raise ConfigError(f"{where}.t_end_s", t1, f"a time after t_start_s={t0}")
        return Waypoints(np.array([t0, t1]), np.stack([start, start + vel * (t1 - t0)]))
    if kind == "oscillation":
        period = float(spec.get("period_s", 0.0))
        if period <= 0.0:
            raise ConfigError(f"{where}.period_s", period, "a period > 0 s")
        return Oscillation(
            _vec3(spec.get("center_m"), f"{where}.center_m"),
            _vec3(spec.get("amplitude_m"), f"{where}.amplitude_m"),
            period,
            float(spec.get("t_start_s", 0.0)),
            float(spec.get("t_end_s", float("inf"))),
        )
    raise ConfigError(f"{where}.motion", kind, ", ".join(MOTION_KINDS))


@dataclass(frozen=True)
class ScriptedObstacle:
    """One obstacle of a scenario: an id, a sphere radius and a motion."""

    id: str
    radius_m: float
    motion: Motion


def obstacles_at(obstacles: Sequence[ScriptedObstacle], t_s: float) -> ObstacleSet:
    """Sample every scripted obstacle at ``t_s`` into one :class:`ObstacleSet`."""
    if not obstacles:
        return ObstacleSet.empty()
    states = [ob.motion.state(t_s) for ob in obstacles]
    return ObstacleSet(
        position_m=np.array([s[0] for s in states]),
        velocity_m_s=np.array([s[1] for s in states]),
        radius_m=np.array([ob.radius_m for ob in obstacles]),
        ids=tuple(ob.id for ob in obstacles),
    )
