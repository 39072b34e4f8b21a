"""What the robot IS: URDF + region spec per robot, loader, kinematics wrapper.

>>> from robots import load_robot
>>> robot = load_robot("ur5", tool="gripper_210mm")
>>> robot.update(robot.q_home_rad)
>>> a_m, b_m = robot.region_segments()

The kinematics (pinocchio) load on first use of a name below, so ``robots.errors`` can be
imported by packages that must not pull pinocchio in (``transport``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from robots.errors import InputError, RobotConfigError, VeerError

if TYPE_CHECKING:
    from robots.loader import NO_TOOL, available_robots, load_robot
    from robots.model import TOOL, RegionSpec, RobotModel, ToolBody, ToolSpec

_LAZY = {
    "NO_TOOL": "robots.loader",
    "available_robots": "robots.loader",
    "load_robot": "robots.loader",
    "TOOL": "robots.model",
    "RegionSpec": "robots.model",
    "RobotModel": "robots.model",
    "ToolBody": "robots.model",
    "ToolSpec": "robots.model",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'robots' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "NO_TOOL",
    "TOOL",
    "InputError",
    "RegionSpec",
    "RobotConfigError",
    "RobotModel",
    "ToolBody",
    "ToolSpec",
    "VeerError",
    "available_robots",
    "load_robot",
]
