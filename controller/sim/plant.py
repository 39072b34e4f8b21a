"""A kinematic plant: integrates commanded joint velocities, like a velocity-controlled arm."""

from __future__ import annotations

import numpy as np

from robots.errors import InputError


class KinematicPlant:
    """Integrates ``q̇`` commands at a fixed period, with optional actuator lag and noise.

    The actual joint velocity follows the command through a first-order lag of
    time constant ``lag_s`` (0 = ideal), positions are clamped to the joint limits,
    and ``noise_rad`` adds Gaussian noise to the measured positions only.

    Args:
        q0_rad: Initial joint positions, (n,).
        q_min_rad, q_max_rad: Joint position limits, (n,).
        lag_s: Actuator time constant, s (≥ 0).
        noise_rad: Standard deviation of the position measurement noise, rad.
        seed: Seed of the noise generator (runs are reproducible).
    """

    def __init__(
        self,
        q0_rad: np.ndarray,
        q_min_rad: np.ndarray,
        q_max_rad: np.ndarray,
        *,
        lag_s: float = 0.0,
        noise_rad: float = 0.0,
        seed: int = 0,
    ) -> None:
        if lag_s < 0.0 or noise_rad < 0.0:
            raise InputError(f"lag_s={lag_s} and noise_rad={noise_rad} must be >= 0")
        self._q = np.array(q0_rad, dtype=float)
        self._dq = np.zeros_like(self._q)
        self._q_min = np.asarray(q_min_rad, dtype=float)
        self._q_max = np.asarray(q_max_rad, dtype=float)
        self._lag_s = lag_s
        self._noise_rad = noise_rad
        self._rng = np.random.default_rng(seed)

    @property
    def dq(self) -> np.ndarray:
        """Actual joint velocity, (n,) rad/s."""
        return self._dq.copy()

    @property
    def q_true(self) -> np.ndarray:
        """Actual joint positions, (n,) rad (no measurement noise)."""
        return self._q.copy()

    def measure(self) -> np.ndarray:
        """Measured joint positions, (n,) rad."""
        if self._noise_rad == 0.0:
            return self._q.copy()
        return self._q + self._rng.normal(0.0, self._noise_rad, self._q.shape)

    def step(self, dq_cmd: np.ndarray, dt_s: float) -> None:
        """Apply ``dq_cmd`` (n,) rad/s for ``dt_s`` seconds."""
        if self._lag_s > 0.0:
            alpha = 1.0 - np.exp(-dt_s / self._lag_s)
            self._dq = self._dq + alpha * (dq_cmd - self._dq)
        else:
            self._dq = np.array(dq_cmd, dtype=float)
        self._q = np.clip(self._q + self._dq * dt_s, self._q_min, self._q_max)
