"""The kinematic simulation loop: runs a scenario tick by tick (default 500 Hz)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from controller.errors import ConfigError
from controller.laws import Law, TickState, make_law
from controller.motions import ScriptedObstacle, Static, obstacles_at
from controller.params import Mode, check_mode
from controller.reference import Plan, ReferenceSample
from controller.scenario import Scenario
from controller.supervisor import EventLog, Supervisor
from robots import RobotModel, load_robot
from robots.plant import KinematicPlant
from tasks.geometry import region_distances

PLAN_MARGIN_M = 0.02


@dataclass(frozen=True)
class RunResult:
    """Everything logged during one run, one row per tick, base frame, SI units.

    Attributes:
        scenario: The scenario as run (law, solver and mode as overridden).
        law: Law name; ``solver``: QP solver name or None.
        t_s: (T,) tick times.
        q_rad, dq_rad_s: (T, n) measured positions and commanded velocities.
        ee_m, ref_m: (T, 3) tool position and reference position.
        tool_z, ref_z: (T, 3) tool z axis and reference tool z axis.
        obstacles: (T, M, 4) obstacle x, y, z, radius.
        min_dist_m: (T,) smallest region–obstacle distance (inf without obstacles).
        closest_region: (T,) index of the closest region (-1 without obstacles).
        slack: (T,) largest constraint slack the law used.
        tick_us: (T,) wall time of the control tick (kinematics, distances, law, supervisor).
        events: Supervisor events.
        goal_m: (3,) goal position of the tool.
        plan_raw_m: (N, 3) raw planner path (APF).
        robot_name, joint_speed_limit_rad_s, region_names: Robot facts for the report.
    """

    scenario: Scenario
    law: str
    solver: str | None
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
    tick_us: np.ndarray
    events: EventLog
    goal_m: np.ndarray
    plan_raw_m: np.ndarray
    robot_name: str
    joint_speed_limit_rad_s: np.ndarray
    region_names: tuple[str, ...]


def build_reference(scenario: Scenario, robot: RobotModel) -> tuple[Plan, np.ndarray]:
    """Plan the tool path of ``scenario`` off-line from the start pose (DESIGN §4).

    Returns:
        ``(plan, goal_m)``: the planner's :class:`~controller.reference.Plan` and the goal.
    """
    from controller.planner import ApfParams, StaticObstacle
    from controller.reference import plan

    robot.update(scenario.q_start_rad)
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
    progress: Callable[[float], None] | None = None,
) -> RunResult:
    """Run ``scenario`` in closed loop with a kinematic plant.

    Args:
        scenario: The scenario to run.
        law: Override the scenario's law (``dls``, ``qp``, ``hqp``, ``mink``).
        solver: Override the QP solver.
        mode: Override the mode (``full`` or ``reduced``).
        progress: Called with the fraction done, about every 5 % of the run.
    """
    law_name = law or scenario.law
    solver_name = solver if solver is not None else (scenario.solver if law is None else None)
    if law_name == "dls":
        if solver is not None:
            raise ConfigError("--solver", solver, "no solver: law 'dls' is closed-form")
        solver_name = None
    scenario = replace(
        scenario, law=law_name, solver=solver_name, mode=check_mode(mode or scenario.mode)
    )
    robot = load_robot(scenario.robot, tool=scenario.tool)
    if scenario.q_start_rad.shape != (robot.nq,):
        raise ConfigError("start.q_deg", scenario.q_start_rad.size, f"{robot.nq} joint angles")
    plan_result, goal = build_reference(scenario, robot)
    reference = plan_result.reference
    controller: Law = make_law(law_name, robot, scenario.params, solver=solver_name)
    sup = Supervisor(
        robot.q_min_rad,
        robot.q_max_rad,
        robot.dq_max_rad_s,
        robot.ddq_max_rad_s2,
        scenario.params.d_safe_m,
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
    log_tick = np.zeros(n_ticks)
    events = EventLog()
    dq_prev = np.zeros(n)
    t_hold = scenario.t_hold_s
    step_report = max(1, n_ticks // 20)
    for i in range(n_ticks):
        t = i * dt
        q = plant.measure()
        obs = obstacles_at(scripted, t)
        # The reference is the off-line plan's output, sampled before the tick's clock starts.
        ref: ReferenceSample = reference.sample(max(0.0, t - t_hold))
        t0 = time.perf_counter_ns()
        robot.update(q)
        distances = None
        min_dist = np.inf
        if m:
            a, b = robot.region_segments()
            distances = region_distances(a, b, robot.region_radius_m, obs)
            min_dist = float(distances.dist_m.min())
        state = TickState(
            t, dt, q, dq_prev, robot, ref, obs, distances, scenario.mode, scenario.q_start_rad
        )
        out = controller.compute(state)
        cmd = sup.check_law(out, dq_prev=dq_prev, q=q, dt_s=dt, min_dist_m=min_dist)
        log_tick[i] = (time.perf_counter_ns() - t0) * 1e-3
        T = robot.T_world_tool()
        log_q[i], log_dq[i] = q, cmd.dq
        log_ee[i], log_ref[i] = T[:3, 3], ref.p_m
        log_z[i], log_ref_z[i] = T[:3, 2], ref.R[:, 2]
        if m:
            log_obs[i, :, :3] = obs.position_m
            log_obs[i, :, 3] = obs.radius_m
        log_dist[i] = min_dist
        if distances is not None:
            log_region[i] = distances.closest()[0]
        log_slack[i] = out.slack
        if cmd.events:
            events.record(t, cmd.events, dt)
        plant.step(cmd.dq, dt)
        dq_prev = cmd.dq
        if progress is not None and (i % step_report == 0 or i == n_ticks - 1):
            progress((i + 1) / n_ticks)
    return RunResult(
        scenario=scenario,
        law=law_name,
        solver=controller.solver_name,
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
        tick_us=log_tick,
        events=events,
        goal_m=np.asarray(goal, dtype=float),
        plan_raw_m=plan_result.raw_path,
        robot_name=robot.name,
        joint_speed_limit_rad_s=robot.dq_max_rad_s.copy(),
        region_names=tuple(robot.region_names),
    )
