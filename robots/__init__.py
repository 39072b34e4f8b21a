"""What the robot IS: URDF + region spec per robot, loader, kinematics wrapper.

>>> from robots import load_robot
>>> robot = load_robot("ur5", tool="gripper_210mm")
>>> robot.update(robot.q_home_rad)
>>> a_m, b_m = robot.region_segments()
"""

from robots.errors import RobotConfigError
from robots.loader import NO_TOOL, available_robots, load_robot
from robots.model import TOOL, RegionSpec, RobotModel, ToolSpec

__all__ = [
    "NO_TOOL",
    "TOOL",
    "RegionSpec",
    "RobotConfigError",
    "RobotModel",
    "ToolSpec",
    "available_robots",
    "load_robot",
]
