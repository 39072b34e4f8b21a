"""Scenarios as data: a TOML file names the robot, the task, the obstacles and the gains."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.errors import ConfigError
from controller.params import ControlParams, Mode, check_mode
from controller.planning.apf import ApfParams, StaticObstacle
from controller.planning.reference import Plan, plan
from controller.sim.motions import ScriptedObstacle, motion_from_dict

if TYPE_CHECKING:
    from robots import RobotModel

#: Extra clearance the planner keeps beyond d_s between the tool region and a static obstacle.
PLAN_MARGIN_M = 0.02

_TOP_KEYS = (
    "name",
    "description",
    "robot",
    "tool",
    "mode",
    "law",
    "solver",
    "duration_s",
    "dt_s",
    "start",
    "goal",
    "reference",
    "static_obstacles",
    "obstacles",
    "gains",
    "plant",
)


@dataclass(frozen=True)
class StaticObstacleSpec:
    """An obstacle known before the motion starts: the planner goes around it.

    Attributes:
        center_m: Centre in the base frame, (3,).
        radius_m: Physical radius (it is also an obstacle for the on-line control).
        influence_radius_m: Radius of its repulsive field for the planner.
    """

    center_m: np.ndarray
    radius_m: float
    influence_radius_m: float


@dataclass(frozen=True)
class Scenario:
    """One scenario, validated. Positions in the robot base frame, SI units."""

    name: str
    description: str
    robot: str
    tool: str | None
    mode: Mode
    law: str
    solver: str | None
    duration_s: float
    dt_s: float
    q_start_rad: np.ndarray
    goal_position_m: np.ndarray | None
    goal_offset_m: np.ndarray | None
    v_max_m_s: float
    a_max_m_s2: float
    t_hold_s: float
    static_obstacles: tuple[StaticObstacleSpec, ...]
    obstacles: tuple[ScriptedObstacle, ...]
    params: ControlParams
    plant_lag_s: float = 0.0
    plant_noise_rad: float = 0.0
    source: str = field(default="", compare=False)


def _vec(value: Any, field_name: str, n: int | None = 3) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if value is not None else np.empty(0)
    if arr.ndim != 1 or (n is not None and arr.size != n) or not np.all(np.isfinite(arr)):
        want = f"{n} finite numbers" if n else "a list of finite numbers"
        raise ConfigError(field_name, value, want)
    return arr


def _positive(table: Mapping[str, Any], key: str, where: str, default: float | None) -> float:
    value = table.get(key, default)
    if value is None:
        raise ConfigError(f"{where}{key}", value, "a number > 0 (required)")
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise ConfigError(f"{where}{key}", value, "a number > 0")
    return float(value)


def _check_keys(table: Mapping[str, Any], valid: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in valid:
            raise ConfigError(f"{where}{key}", table[key], "one of " + ", ".join(valid))


def scenario_from_dict(data: Mapping[str, Any], source: str = "") -> Scenario:
    """Validate a parsed scenario table.

    Raises:
        ConfigError: Naming the first offending field and what it accepts.
    """
    _check_keys(data, _TOP_KEYS, "")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError("name", name, "a non-empty string")
    start = data.get("start", {})
    goal = data.get("goal", {})
    ref = data.get("reference", {})
    plant = data.get("plant", {})
    _check_keys(start, ("q_deg",), "start.")
    _check_keys(goal, ("position_m", "offset_m"), "goal.")
    _check_keys(ref, ("v_max_m_s", "a_max_m_s2", "t_hold_s"), "reference.")
    _check_keys(plant, ("lag_s", "noise_rad"), "plant.")
    if ("position_m" in goal) == ("offset_m" in goal):
        raise ConfigError("goal", dict(goal), "exactly one of position_m or offset_m")
    tool = data.get("tool")
    statics = []
    for i, ob in enumerate(data.get("static_obstacles", [])):
        where = f"static_obstacles[{i}]."
        _check_keys(ob, ("center_m", "radius_m", "influence_radius_m"), where)
        statics.append(
            StaticObstacleSpec(
                _vec(ob.get("center_m"), where + "center_m"),
                float(ob.get("radius_m", 0.0)),
                _positive(ob, "influence_radius_m", where, None),
            )
        )
    obstacles = []
    for i, ob in enumerate(data.get("obstacles", [])):
        where = f"obstacles[{i}]"
        radius = ob.get("radius_m", 0.0)
        if not isinstance(radius, int | float) or radius < 0:
            raise ConfigError(where + ".radius_m", radius, "a number >= 0")
        obstacles.append(
            ScriptedObstacle(
                str(ob.get("id", f"obstacle{i}")), float(radius), motion_from_dict(ob, where)
            )
        )
    law = data.get("law", "dls")
    solver = data.get("solver")
    return Scenario(
        name=name,
        description=str(data.get("description", "")),
        robot=str(data.get("robot", "")),
        tool=None if tool in (None, "none") else str(tool),
        mode=check_mode(data.get("mode", "full")),
        law=str(law),
        solver=None if solver is None else str(solver),
        duration_s=_positive(data, "duration_s", "", None),
        dt_s=_positive(data, "dt_s", "", 0.002),
        q_start_rad=np.deg2rad(_vec(start.get("q_deg"), "start.q_deg", None)),
        goal_position_m=_vec(goal["position_m"], "goal.position_m")
        if "position_m" in goal
        else None,
        goal_offset_m=_vec(goal["offset_m"], "goal.offset_m") if "offset_m" in goal else None,
        v_max_m_s=_positive(ref, "v_max_m_s", "reference.", 0.1),
        a_max_m_s2=_positive(ref, "a_max_m_s2", "reference.", 0.5),
        t_hold_s=float(ref.get("t_hold_s", 0.0)),
        static_obstacles=tuple(statics),
        obstacles=tuple(obstacles),
        params=ControlParams().with_overrides(data.get("gains", {})),
        plant_lag_s=float(plant.get("lag_s", 0.0)),
        plant_noise_rad=float(plant.get("noise_rad", 0.0)),
        source=source,
    )


def _shipped() -> dict[str, Any]:
    root = resources.files("controller.sim.scenarios")
    return {p.name[: -len(".toml")]: p for p in root.iterdir() if p.name.endswith(".toml")}


def scenario_names() -> tuple[str, ...]:
    """Names of the shipped scenarios, sorted."""
    return tuple(sorted(_shipped()))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name, or a TOML file by path.

    Raises:
        ConfigError: Unknown name (listing the shipped ones) or invalid content.
    """
    path = Path(name_or_path)
    shipped = _shipped()
    if str(name_or_path) in shipped:
        text = shipped[str(name_or_path)].read_text()
        source = f"shipped:{name_or_path}"
    elif path.suffix == ".toml" and path.is_file():
        text = path.read_text()
        source = str(path)
    else:
        raise ConfigError(
            "scenario", str(name_or_path), ", ".join(sorted(shipped)) + " or a .toml path"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("scenario", source, f"valid TOML ({exc})") from exc
    return scenario_from_dict(data, source)


def plan_scenario(
    scenario: Scenario, robot: RobotModel, q_start_rad: np.ndarray | None = None
) -> tuple[Plan, np.ndarray]:
    """Plan the tool path of ``scenario`` off-line (docs/architecture.md §4).

    The planning itself is :func:`controller.planning.reference.plan`; this adapter only
    reads the scenario: its goal (absolute, or an offset from the start tool position), its
    static obstacles, its speed limits and its safety distance.

    Args:
        scenario: The scenario.
        robot: Its robot (updated at the start pose here).
        q_start_rad: Where the tool starts, (n,) rad; None = the scenario's start pose. The
            service plans from the first joint state it receives.

    Returns:
        ``(plan, goal_m)``: the planner's :class:`~controller.planning.reference.Plan` and the
        goal position, (3,) m.

    Raises:
        PlanningError: The planner stalled (where is in the error).
    """
    q0 = scenario.q_start_rad if q_start_rad is None else np.asarray(q_start_rad, float)
    robot.update(q0)
    T0 = robot.T_world_tool()
    p0 = T0[:3, 3].copy()
    goal = (
        scenario.goal_position_m
        if scenario.goal_position_m is not None
        else p0 + scenario.goal_offset_m
    )
    statics = [
        StaticObstacle(
            center_m=s.center_m, influence_radius_m=s.influence_radius_m, radius_m=s.radius_m
        )
        for s in scenario.static_obstacles
    ]
    # The planner plans for the tool point; the tool's own safety region (the last one, at
    # the tool) must keep d_s plus a margin from every static obstacle's surface.
    clearance_m = float(robot.region_radius_m[-1]) + scenario.params.d_safe_m + PLAN_MARGIN_M
    result = plan(
        p0,
        goal,
        statics,
        apf=ApfParams(),
        clearance_m=clearance_m,
        v_max_m_s=scenario.v_max_m_s,
        a_max_m_s2=scenario.a_max_m_s2,
        R_start=T0[:3, :3].copy(),
    )
    return result, goal
