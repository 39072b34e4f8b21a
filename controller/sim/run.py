"""The kinematic simulation loop: runs a scenario tick by tick (default 500 Hz)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from controller.errors import ConfigError
from controller.params import Mode, check_mode
from controller.sim.motions import ScriptedObstacle, Static, obstacles_at
from controller.sim.plant import KinematicPlant
from controller.sim.scenario import Scenario, plan_scenario
from controller.supervisor import EventLog
from controller.tick import Controller, ControllerConfig, TickInput
from robots import load_robot


@dataclass(frozen=True)
class RunResult:
    """Everything logged during one run, one row per tick, base frame, SI units.

    Attributes:
        scenario: The scenario as run (law, solver and mode as overridden).
        law: Law name; ``solver``: QP solver name or None.
        safety_filter: Whether the supervisor's safety filter ran.
        t_s: (T,) tick times.
        q_rad, dq_rad_s: (T, n) measured positions and commanded velocities.
        ee_m, ref_m: (T, 3) tool position and reference position.
        tool_z, ref_z: (T, 3) tool z axis and reference tool z axis.
        obstacles: (T, M, 4) obstacle x, y, z, radius.
        min_dist_m: (T,) smallest region–obstacle distance (inf without obstacles).
        closest_region: (T,) index of the closest region (-1 without obstacles).
        slack: (T,) largest constraint slack the law used.
        filter_correction: (T,) how much the safety filter changed the law's command,
            ``max |dq − dq_law|`` rad/s (0 when it passed unchanged or no filter ran).
        tick_us: (T,) wall time of the control tick (kinematics, distances, law, supervisor).
        events: Supervisor events.
        goal_m: (3,) goal position of the tool.
        plan_raw_m: (N, 3) raw planner path (APF).
        robot_name, joint_speed_limit_rad_s, region_names: Robot facts for the report.
    """

    scenario: Scenario
    law: str
    solver: str | None
    safety_filter: bool
    t_s: np.ndarray
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    ee_m: np.ndarray
    ref_m: np.ndarray
    tool_z: np.ndarray
    ref_z: np.ndarray
    obstacles: np.ndarray
    obstacle_ids: tuple[str, ...]
    min_dist_m: np.ndarray
    closest_region: np.ndarray
    slack: np.ndarray
    filter_correction: np.ndarray
    tick_us: np.ndarray
    events: EventLog
    goal_m: np.ndarray
    plan_raw_m: np.ndarray
    robot_name: str
    joint_speed_limit_rad_s: np.ndarray
    region_names: tuple[str, ...]


def _all_obstacles(scenario: Scenario) -> tuple[ScriptedObstacle, ...]:
    statics = tuple(
        ScriptedObstacle(f"static{i}", s.radius_m, Static(s.center_m))
        for i, s in enumerate(scenario.static_obstacles)
    )
    return statics + scenario.obstacles


def run_scenario(
    scenario: Scenario,
    *,
    law: str | None = None,
    solver: str | None = None,
    mode: Mode | None = None,
    safety_filter: bool = True,
    progress: Callable[[float], None] | None = None,
) -> RunResult:
    """Run ``scenario`` in closed loop with a kinematic plant, through the one tick
    (:class:`controller.tick.Controller`).

    Args:
        scenario: The scenario to run.
        law: Override the scenario's law (``dls``, ``qp``, ``hqp``, ``mink``).
        solver: Override the QP solver (a law that takes none refuses one).
        mode: Override the mode (``full`` or ``reduced``).
        safety_filter: Pass every command through the supervisor's safety filter (False:
            the law runs raw, with uniform scaling and the protective stop, for experiments).
        progress: Called with the fraction done, about every 5 % of the run.

    Raises:
        ConfigError: An override or the scenario does not fit (naming the field).
    """
    law_name = law or scenario.law
    # The scenario's own solver goes with the scenario's own law only.
    solver_name = solver if solver is not None else (scenario.solver if law is None else None)
    config = ControllerConfig(
        mode=check_mode(mode or scenario.mode),
        law=law_name,
        solver=solver_name,
        params=scenario.params,
        safety_filter=safety_filter,
    )
    scenario = replace(scenario, law=config.law, solver=config.solver, mode=config.mode)
    robot = load_robot(scenario.robot, tool=scenario.tool)
    if scenario.q_start_rad.shape != (robot.nq,):
        raise ConfigError("start.q_deg", scenario.q_start_rad.size, f"{robot.nq} joint angles")
    plan_result, goal = plan_scenario(scenario, robot)
    reference = plan_result.reference
    t_hold = scenario.t_hold_s
    controller = Controller(
        robot,
        config,
        dt_s=scenario.dt_s,
        q_posture=scenario.q_start_rad,
        reference=lambda t: reference.sample(max(0.0, t - t_hold)),
    )
    plant = KinematicPlant(
        scenario.q_start_rad,
        robot.q_min_rad,
        robot.q_max_rad,
        lag_s=scenario.plant_lag_s,
        noise_rad=scenario.plant_noise_rad,
    )
    scripted = _all_obstacles(scenario)
    dt = scenario.dt_s
    n_ticks = round(scenario.duration_s / dt) + 1
    n, m = robot.nq, len(scripted)
    log_q = np.zeros((n_ticks, n))
    log_dq = np.zeros((n_ticks, n))
    log_ee = np.zeros((n_ticks, 3))
    log_ref = np.zeros((n_ticks, 3))
    log_z = np.zeros((n_ticks, 3))
    log_ref_z = np.zeros((n_ticks, 3))
    log_obs = np.zeros((n_ticks, m, 4))
    log_dist = np.full(n_ticks, np.inf)
    log_region = np.full(n_ticks, -1, dtype=int)
    log_slack = np.zeros(n_ticks)
    log_correction = np.zeros(n_ticks)
    log_tick = np.zeros(n_ticks)
    events = EventLog()
    step_report = max(1, n_ticks // 20)
    for i in range(n_ticks):
        t = i * dt
        q = plant.measure()
        obs = obstacles_at(scripted, t)
        out = controller.tick(TickInput(t, q, None, obs))
        cmd = out.command
        log_tick[i] = out.timings.total_us
        T = robot.T_world_tool()
        log_q[i], log_dq[i] = q, cmd.dq
        log_ee[i], log_ref[i] = T[:3, 3], out.reference.p_m
        log_z[i], log_ref_z[i] = T[:3, 2], out.reference.R[:, 2]
        if m:
            log_obs[i, :, :3] = obs.position_m
            log_obs[i, :, 3] = obs.radius_m
        log_dist[i] = out.min_dist_m
        log_region[i] = out.closest_region
        log_slack[i] = out.law_output.slack
        log_correction[i] = cmd.correction_rad_s
        if cmd.events:
            events.record(t, cmd.events, dt)
        plant.step(cmd.dq, dt)
        if progress is not None and (i % step_report == 0 or i == n_ticks - 1):
            progress((i + 1) / n_ticks)
    return RunResult(
        scenario=scenario,
        law=config.law,
        solver=config.solver,
        safety_filter=config.safety_filter,
        t_s=np.arange(n_ticks) * dt,
        q_rad=log_q,
        dq_rad_s=log_dq,
        ee_m=log_ee,
        ref_m=log_ref,
        tool_z=log_z,
        ref_z=log_ref_z,
        obstacles=log_obs,
        obstacle_ids=tuple(ob.id for ob in scripted),
        min_dist_m=log_dist,
        closest_region=log_region,
        slack=log_slack,
        filter_correction=log_correction,
        tick_us=log_tick,
        events=events,
        goal_m=np.asarray(goal, dtype=float),
        plan_raw_m=plan_result.raw_path,
        robot_name=robot.name,
        joint_speed_limit_rad_s=robot.dq_max_rad_s.copy(),
        region_names=tuple(robot.region_names),
    )
