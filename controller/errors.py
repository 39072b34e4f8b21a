"""Domain errors of the controller; each carries its context as attributes."""

from __future__ import annotations

from typing import Any

import numpy as np

from robots.errors import InputError, VeerError

__all__ = ["ConfigError", "InputError", "PlanningError", "VeerError"]


class ConfigError(VeerError, ValueError):
    """A configuration value is missing, unknown or out of range.

    Attributes:
        field: Dotted name of the offending field, e.g. ``"gains.k_e"``.
        value: The value that was given.
        valid: What would have been accepted (names or a range), as text.
    """

    def __init__(self, field: str, value: Any, valid: str) -> None:
        self.field = field
        self.value = value
        self.valid = valid
        super().__init__(f"invalid {field}={value!r}: expected {valid}")


class PlanningError(VeerError):
    """The off-line planner could not produce a path to the goal.

    Attributes:
        position_m: Where the planner stalled, (3,) in the base frame.
        iteration: Planner iteration at which it gave up.
    """

    def __init__(self, message: str, position_m: np.ndarray, iteration: int) -> None:
        self.position_m = np.asarray(position_m, dtype=float).copy()
        self.iteration = int(iteration)
        super().__init__(message)
