"""One contract for every law × solver: what any of them must do, whatever its maths.

Laws ``qp`` and ``hqp`` run with every installed QP backend, ``dls`` alone and ``mink`` with
its qpsolvers backends. Every tick goes through the one control tick
(:class:`controller.tick.Controller`), as the offline run and the service do; closed loops
integrate ``q += dq·dt`` of its supervised command. The build steps (``law.pieces``) are
re-solved by qpsolvers from the tick's state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers

from controller.laws import Law, LawStatus, TickState, make_law
from controller.laws.mink_law import ADMISSION_LEARN, MINK_SOLVERS
from controller.laws.qp import (
    QP_DAMPER_MARGIN_M,
    build_hqp_level1,
    build_hqp_level2,
    build_hqp_level3,
    build_qp,
    damper_params_of,
    hqp_level3_basis,
    hqp_slack_tolerance,
)
from controller.params import ControlParams
from controller.solvers import available_solvers
from controller.supervisor import FALLBACK, FILTERED, PROTECTIVE_STOP, RETREAT, SLACK_ACTIVE
from controller.tick import Controller, ControllerConfig, TickInput, TickOutput
from robots import RobotModel, load_robot
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

DT = 0.002
ROBOTS = (("ur5", "gripper_210mm"), ("iiwa14", None))
QP_SOLVERS = available_solvers()
MINK_BACKENDS = tuple(s for s in MINK_SOLVERS if s in qpsolvers.available_solvers)
QP_LAWS = tuple((law, s) for law in ("qp", "hqp") for s in QP_SOLVERS)
ALL_LAWS = (("dls", None), *QP_LAWS, *(("mink", s) for s in MINK_BACKENDS))
#: +y from the tool: free space in front of both robots' home poses.
SIDE = np.array([0.0, 1.0, 0.0])
TOL = 1e-9

# qpsolvers' OSQP wrapper (used by the mink peer) warns on every dense matrix it converts.
pytestmark = [
    pytest.mark.filterwarnings("ignore:Converted matrix"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error"),
    pytest.mark.filterwarnings("ignore:OSQP exited with status"),
]

# No case carries an xfail: the known defects D1 (OSQP stopping far from hqp's optimum on the
# iiwa) and D2 (ProxQP declaring hqp's level 3 infeasible) were fixed by the slab-free levels
# (see test_hqp_every_backend_solves_every_level_on_the_iiwa), D5 (mink with ProxQP) in
# MinkLaw (see test_mink_respects_its_speed_and_position_limits).


# ----------------------------------------------------------------------------- helpers


def _id(law: str, solver: str | None) -> str:
    return law if solver is None else f"{law}-{solver}"


def _cases(laws: tuple[tuple[str, str | None], ...]) -> list:
    """pytest params ``(law, solver, robot, tool)``, one per law × robot."""
    return [
        pytest.param(law, solver, robot, tool, id=f"{_id(law, solver)}-{robot}")
        for law, solver in laws
        for robot, tool in ROBOTS
    ]


def _hold(robot: RobotModel, q: np.ndarray) -> ReferenceSample:
    """Reference = the tool pose at q, zero twist."""
    robot.update(q)
    T = robot.T_world_tool().copy()
    return ReferenceSample(T[:3, 3], T[:3, :3], np.zeros(3), np.zeros(3))


def _line(start: ReferenceSample, v_m_s: np.ndarray) -> Callable[[float], ReferenceSample]:
    """Reference moving at constant velocity from ``start``, orientation held."""
    return lambda t: ReferenceSample(start.p_m + v_m_s * t, start.R, v_m_s, np.zeros(3))


def _no_obstacles(t: float) -> ObstacleSet:
    return ObstacleSet.empty()


def _controller(
    robot: RobotModel, law: str, solver: str | None, params: ControlParams, mode: str = "full"
) -> Controller:
    config = ControllerConfig(mode=mode, law=law, solver=solver, params=params)
    return Controller(robot, config, dt_s=DT)


def _tick(
    controller: Controller,
    q: np.ndarray,
    ref: ReferenceSample,
    obstacles: ObstacleSet,
    t_s: float = 0.0,
) -> TickOutput:
    return controller.tick(TickInput(t_s, q.copy(), ref, obstacles))


def _min_distance(robot: RobotModel, obstacles: ObstacleSet) -> float:
    if not len(obstacles):
        return float("inf")
    a, b = robot.region_segments()
    return float(region_distances(a, b, robot.region_radius_m, obstacles).dist_m.min())


@dataclass(frozen=True)
class Loop:
    """A closed loop of T ticks. Arrays with T + 1 rows include the state after the last tick.

    Attributes:
        q: (T + 1, n) joint positions, rad.
        dq_law, dq_cmd, dq_prev: (T, n) the law's proposal, the supervisor's command and the
            previous command of each tick, rad/s.
        min_dist_m: (T + 1,) smallest region-obstacle distance.
        orientation_err_deg: (T + 1,) rotation angle between the tool and the reference.
        tool_m: (T + 1, 3) tool position.
        slack: (T,) the law's reported slack.
        status: the law's status per tick.
        events: the supervisor's event kinds per tick.
        fallbacks: why the DLS fallback replaced the law on a tick ("" where it did not):
            ``dq_law`` and ``status`` are then the fallback's.
    """

    q: np.ndarray
    dq_law: np.ndarray
    dq_cmd: np.ndarray
    dq_prev: np.ndarray
    min_dist_m: np.ndarray
    orientation_err_deg: np.ndarray
    tool_m: np.ndarray
    slack: np.ndarray
    status: tuple[str, ...]
    events: tuple[frozenset[str], ...]
    fallbacks: tuple[str, ...]

    @property
    def event_kinds(self) -> set[str]:
        return set().union(*self.events)


def _closed_loop(
    robot: RobotModel,
    controller: Controller,
    reference: Callable[[float], ReferenceSample],
    obstacles: Callable[[float], ObstacleSet],
    n_ticks: int,
    q0: np.ndarray,
) -> Loop:
    q = q0.copy()
    qs, laws, cmds, prevs, dists, errs, tools, slacks = [], [], [], [], [], [], [], []
    status, events, fallbacks = [], [], []

    def observe(t: float) -> None:
        robot.update(q)
        T = robot.T_world_tool()
        qs.append(q.copy())
        tools.append(T[:3, 3].copy())
        R_err = reference(t).R @ T[:3, :3].T
        errs.append(np.degrees(np.linalg.norm(pin.log3(R_err))))
        dists.append(_min_distance(robot, obstacles(t)))

    for i in range(n_ticks):
        t = i * DT
        observe(t)
        prevs.append(controller.dq_prev)
        out = _tick(controller, q, reference(t), obstacles(t), t)
        cmd = out.command
        laws.append(np.array(out.law_output.dq, dtype=float))
        cmds.append(cmd.dq.copy())
        slacks.append(out.law_output.slack)
        status.append(out.law_output.status)
        events.append(frozenset(cmd.events))
        fallbacks.append(out.fallback)
        q = q + cmd.dq * DT
    observe(n_ticks * DT)
    return Loop(
        np.array(qs),
        np.array(laws),
        np.array(cmds),
        np.array(prevs),
        np.array(dists),
        np.array(errs),
        np.array(tools),
        np.array(slacks),
        tuple(status),
        tuple(events),
        tuple(fallbacks),
    )


# ----------------------------------------------------------------------------- satisfied task


@pytest.mark.parametrize("mode", ["full", "reduced"])
@pytest.mark.parametrize(("law_name", "solver", "robot_name", "tool"), _cases(ALL_LAWS))
def test_satisfied_task_gives_zero_velocity(
    robot_factory, law_name, solver, robot_name, tool, mode
):
    """At the home pose with the reference on the tool, no twist, no obstacle: nothing moves."""
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    controller = _controller(robot, law_name, solver, params, mode)
    q0 = robot.q_home_rad.copy()
    here = _hold(robot, q0)
    out = _tick(controller, q0, here, ObstacleSet.empty()).law_output
    assert out.status is LawStatus.OK
    assert out.slack <= 1e-9
    np.testing.assert_allclose(out.dq, 0.0, atol=1e-9)
    # And it stays put over a short closed loop.
    loop = _closed_loop(robot, controller, lambda t: here, _no_obstacles, 20, q0)
    np.testing.assert_allclose(loop.q, np.broadcast_to(q0, loop.q.shape), atol=1e-9)
    assert not any(loop.fallbacks)
    assert all(s is LawStatus.OK for s in loop.status)


# ----------------------------------------------------------------------------- limits


def _drive_past_joint_1_limit(robot_factory, law_name, solver, robot_name, tool) -> tuple:
    """Joint 1 starts 0.08 rad below its upper limit; the target, 0.6 m away along the tool
    motion of joint 1, needs it to go further, at k_e = 20 /s."""
    robot = robot_factory(robot_name, tool)
    params = ControlParams(k_e=20.0)
    controller = _controller(robot, law_name, solver, params)
    q0 = robot.q_home_rad.copy()
    q0[0] = robot.q_max_rad[0] - 0.08
    start = _hold(robot, q0)
    J1 = robot.tool_jacobian()[:3, 0]
    p_far = start.p_m + 0.6 * J1 / np.linalg.norm(J1)
    far = ReferenceSample(p_far, start.R, np.zeros(3), np.zeros(3))
    loop = _closed_loop(robot, controller, lambda t: far, _no_obstacles, 300, q0)
    # Not vacuous: joint 1 was driven onto its limit.
    assert robot.q_max_rad[0] - loop.q[:, 0].max() < 1e-3
    return robot, loop


def _speed_excess(robot: RobotModel, dq: np.ndarray) -> float:
    """Largest |dq_i| − dq_max_i over the loop, rad/s (≤ 0 when within the limit)."""
    return float(np.max(np.abs(dq) - robot.dq_max_rad_s))


def _accel_excess(robot: RobotModel, loop: Loop, dq: np.ndarray) -> float:
    """Largest |dq − dq_prev| − ddq_max·dt over the loop, rad/s (≤ 0 when within the limit)."""
    return float(np.max(np.abs(dq - loop.dq_prev) - robot.ddq_max_rad_s2 * DT))


def _accel_ratio(robot: RobotModel, loop: Loop, dq: np.ndarray) -> float:
    """Largest |dq − dq_prev| / (ddq_max·dt) over the loop."""
    return float(np.max(np.abs(dq - loop.dq_prev) / (robot.ddq_max_rad_s2 * DT)))


def _position_excess(robot: RobotModel, loop: Loop, dq: np.ndarray) -> float:
    """Largest step past a position limit that ``q + dq·dt`` would take, rad (≤ 0: none)."""
    q_next = loop.q[:-1] + dq * DT
    return float(max(np.max(q_next - robot.q_max_rad), np.max(robot.q_min_rad - q_next)))


#: How far a solver's output may stray past a hard bound: DAQP is exact, ProxQP runs at
#: eps_abs 1e-9 on its scaled residuals (measured up to 1.6e-8 rad/s on the position bound);
#: OSQP (ADMM) meets constraints only to its eps_abs = 1e-7 residuals, which
#: measured up to 9e-7 rad/s on the acceleration bound (the supervisor scales that away).
# Formerly D5. First half (mink with ProxQP past mink's own velocity and configuration boxes
# by up to 0.3 % and 9e-5 rad: ProxQP's residual on Δq divided by dt): an excess up to
# BOX_RESIDUAL_RAD is clipped in MinkLaw, a larger one is a solver failure. Second half
# (ProxQP declared tick 102 of the iiwa's drive primal infeasible, though Δq = 0 is feasible:
# mink's ConfigurationLimit and VelocityLimit rows on joint 1 are parallel, 2.6e-5 rad apart
# there): MinkLaw hands the solver those rows as bounds (see its module docstring).
BOUND_TOL = {"daqp": TOL, "proxqp": 5e-8, "osqp": 2e-6}


@pytest.mark.parametrize(
    ("law_name", "solver", "robot_name", "tool"),
    _cases(QP_LAWS),
)
def test_qp_laws_respect_speed_acceleration_and_position_limits_themselves(
    robot_factory, law_name, solver, robot_name, tool
):
    """The QP laws' own output, before the supervisor (position to a solver tolerance)."""
    robot, loop = _drive_past_joint_1_limit(robot_factory, law_name, solver, robot_name, tool)
    tol = BOUND_TOL[solver]
    assert not any(loop.fallbacks)  # every proposal is the law's own
    assert all(s is LawStatus.OK for s in loop.status)
    assert _speed_excess(robot, loop.dq_law) <= tol
    assert _accel_excess(robot, loop, loop.dq_law) <= tol
    assert _position_excess(robot, loop, loop.dq_law) <= tol * DT
    assert _accel_ratio(robot, loop, loop.dq_law) > 0.99  # the acceleration limit was used


@pytest.mark.parametrize(
    ("law_name", "solver", "robot_name", "tool"),
    _cases(tuple(("mink", s) for s in MINK_BACKENDS)),
)
def test_mink_respects_its_speed_and_position_limits(
    robot_factory, law_name, solver, robot_name, tool
):
    """mink has a velocity and a configuration limit (no acceleration limit)."""
    robot, loop = _drive_past_joint_1_limit(robot_factory, law_name, solver, robot_name, tool)
    assert not any(loop.fallbacks)  # every proposal is the law's own
    assert all(s is LawStatus.OK for s in loop.status)
    assert _speed_excess(robot, loop.dq_law) <= TOL
    assert _position_excess(robot, loop, loop.dq_law) <= TOL
    assert _speed_excess(robot, loop.dq_law) > -0.01  # the speed limit was reached


@pytest.mark.parametrize(
    ("law_name", "solver", "robot_name", "tool"),
    _cases(
        ALL_LAWS,
    ),
)
def test_commands_after_the_supervisor_respect_every_limit(
    robot_factory, law_name, solver, robot_name, tool
):
    robot, loop = _drive_past_joint_1_limit(robot_factory, law_name, solver, robot_name, tool)
    print(
        f"\n{_id(law_name, solver)} {robot_name}: command accel / limit "
        f"{_accel_ratio(robot, loop, loop.dq_cmd):.3g}, law accel / limit "
        f"{_accel_ratio(robot, loop, loop.dq_law):.3g}"
    )
    assert _speed_excess(robot, loop.dq_cmd) <= TOL
    assert _position_excess(robot, loop, loop.dq_cmd) <= TOL
    assert np.all(loop.q <= robot.q_max_rad + TOL) and np.all(loop.q >= robot.q_min_rad - TOL)
    assert _accel_excess(robot, loop, loop.dq_cmd) <= TOL


# ----------------------------------------------------------------------------- static obstacle


def _through_an_obstacle(robot: RobotModel, q0: np.ndarray):
    start = _hold(robot, q0)
    obstacle = ObstacleSet.from_points([start.p_m + 0.25 * SIDE], radius_m=0.05)
    return _line(start, 0.3 * SIDE), (lambda t: obstacle)


@pytest.mark.parametrize(
    ("law_name", "solver", "robot_name", "tool"),
    _cases(
        (*QP_LAWS, *(("mink", s) for s in MINK_BACKENDS)),
    ),
)
@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_static_obstacle_on_the_straight_path_is_not_crossed(
    robot_factory, law_name, solver, robot_name, tool, mode
):
    """The reference runs at 0.3 m/s straight through a sphere 25 cm ahead of the tool."""
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    controller = _controller(robot, law_name, solver, params, mode)
    q0 = robot.q_home_rad.copy()
    reference, obstacles = _through_an_obstacle(robot, q0)
    loop = _closed_loop(robot, controller, reference, obstacles, 400, q0)
    d_min = float(loop.min_dist_m.min())
    print(f"\n{_id(law_name, solver)} {robot_name} {mode}: min distance {d_min * 1e3:.2f} mm")
    margin = 2e-3 if law_name == "mink" else 1e-3
    assert d_min >= params.d_safe_m - margin
    # Not vacuous: the arm was held at the obstacle, not kept away by luck.
    assert d_min < params.d_safe_m + 0.01


@pytest.mark.parametrize(("law_name", "solver", "robot_name", "tool"), _cases(QP_LAWS))
def test_qp_laws_rest_against_an_obstacle_with_their_margin_and_no_stop(
    robot_factory, law_name, solver, robot_name, tool
):
    """A still sphere 5 mm outside d_s of the tool, the reference held 10 cm inside it, 1 s.

    The damper converges on its target with a 0.24 s time constant ((r_0 − d_t)/ξ); its
    target is d_s + QP_DAMPER_MARGIN_M, so the arm rests 1 mm outside d_s and round-off
    never reaches the supervisor's protective stop (without the margin hqp rested at
    0.02999999965 m against d_s = 0.03 m and the stop fired).
    """
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    controller = _controller(robot, law_name, solver, params)
    q0 = robot.q_home_rad.copy()
    here = _hold(robot, q0)
    rho = 0.05
    centre = here.p_m + (robot.region_radius_m[-1] + rho + params.d_safe_m + 0.005) * SIDE
    obstacle = ObstacleSet.from_points([centre], radius_m=rho)
    pushed = ReferenceSample(here.p_m + 0.1 * SIDE, here.R, np.zeros(3), np.zeros(3))
    loop = _closed_loop(robot, controller, lambda t: pushed, lambda t: obstacle, 500, q0)
    d_end = float(loop.min_dist_m[-1])
    print(
        f"\n{_id(law_name, solver)} {robot_name}: min distance "
        f"{loop.min_dist_m.min() * 1e3:.4f} mm, at the end {d_end * 1e3:.4f} mm"
    )
    assert not any(loop.fallbacks)
    assert all(s is LawStatus.OK for s in loop.status)
    assert PROTECTIVE_STOP not in loop.event_kinds
    assert loop.min_dist_m.min() >= params.d_safe_m + 0.5 * QP_DAMPER_MARGIN_M
    # Not vacuous: the arm came to rest on the damper's target.
    assert abs(d_end - (params.d_safe_m + QP_DAMPER_MARGIN_M)) <= 2e-4


@pytest.mark.parametrize(
    ("robot_name", "tool", "mode"),
    [
        ("ur5", "gripper_210mm", "full"),
        ("ur5", "gripper_210mm", "reduced"),
        ("iiwa14", None, "reduced"),
    ],
)
def test_dls_repulsion_holds_d_s_while_the_tracking_pull_is_weaker(
    robot_factory, robot_name, tool, mode
):
    """DLS adds a repulsive velocity (at most v_rep) to the tracking term k_e·e, which grows
    without bound as the reference runs on through the obstacle: the repulsion wins while
    k_e·e < v_rep. With k_e = 2 /s (tracking error at contact ≈ 0.15 m) it holds d_s.

    Not for the iiwa in Full mode: there (paper eq. 19) the repulsion acts only in the null
    space of the tool task, which cannot move the tool itself.
    """
    robot = robot_factory(robot_name, tool)
    params = ControlParams(k_e=2.0)
    controller = _controller(robot, "dls", None, params, mode)
    q0 = robot.q_home_rad.copy()
    reference, obstacles = _through_an_obstacle(robot, q0)
    loop = _closed_loop(robot, controller, reference, obstacles, 500, q0)
    assert loop.min_dist_m.min() >= params.d_safe_m - 1e-3
    assert loop.min_dist_m.min() < params.r0_m  # the repulsion was active
    assert PROTECTIVE_STOP not in loop.event_kinds


@pytest.mark.parametrize(("robot_name", "tool"), ROBOTS)
@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_dls_at_default_gains_is_held_at_d_s_by_the_safety_filter(
    robot_factory, robot_name, tool, mode
):
    """With k_e = 5 the tracking pull beats the repulsion (see above): DLS alone would cross
    d_s. The supervisor's safety filter turns its proposal into the closest command that
    keeps the damper rows, so the arm stops at the boundary, with no protective stop."""
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    controller = _controller(robot, "dls", None, params, mode)
    q0 = robot.q_home_rad.copy()
    reference, obstacles = _through_an_obstacle(robot, q0)
    loop = _closed_loop(robot, controller, reference, obstacles, 400, q0)
    assert loop.min_dist_m.min() >= params.d_safe_m
    assert loop.min_dist_m.min() < params.d_safe_m + 0.02  # held near the boundary
    assert FILTERED in loop.event_kinds
    assert PROTECTIVE_STOP not in loop.event_kinds


@pytest.mark.parametrize(("robot_name", "tool"), ROBOTS)
@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_dls_raw_at_default_gains_is_stopped_by_the_protective_stop_before_contact(
    robot_factory, robot_name, tool, mode
):
    """Without the filter (``--no-filter``): DLS crosses d_s and the protective stop is the
    backstop, on every tick inside d_s, before any contact."""
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    config = ControllerConfig(mode=mode, law="dls", params=params, safety_filter=False)
    controller = Controller(robot, config, dt_s=DT)
    q0 = robot.q_home_rad.copy()
    reference, obstacles = _through_an_obstacle(robot, q0)
    loop = _closed_loop(robot, controller, reference, obstacles, 400, q0)
    inside = loop.min_dist_m[:-1] < params.d_safe_m
    assert inside.any()  # documents the limitation: DLS alone crosses d_s here
    assert all(PROTECTIVE_STOP in loop.events[i] for i in np.flatnonzero(inside))
    assert loop.min_dist_m.min() > 0.0


# ----------------------------------------------------------------------------- too fast


def _fast(robot: RobotModel, q0: np.ndarray) -> Callable[[float], ObstacleSet]:
    """A sphere 0.4 m from the tool coming straight at it at 2 m/s."""
    p0 = _hold(robot, q0).p_m
    return lambda t: ObstacleSet.from_points(
        [p0 + (0.4 - 2.0 * t) * SIDE], velocity_m_s=-2.0 * SIDE, radius_m=0.05
    )


def _inside(robot: RobotModel, q0: np.ndarray) -> Callable[[float], ObstacleSet]:
    """A still sphere 1 cm from the tool region's surface (d_s = 3 cm)."""
    p0 = _hold(robot, q0).p_m
    rho = 0.05
    obstacle = ObstacleSet.from_points(
        [p0 + (robot.region_radius_m[-1] + rho + 0.01) * SIDE], radius_m=rho
    )
    return lambda t: obstacle


@pytest.mark.parametrize("case", ["fast", "inside"])
@pytest.mark.parametrize(("law_name", "solver", "robot_name", "tool"), _cases(ALL_LAWS))
def test_an_obstacle_too_fast_to_flee_degrades_instead_of_failing(
    robot_factory, law_name, solver, robot_name, tool, case
):
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    controller = _controller(robot, law_name, solver, params)
    q0 = robot.q_home_rad.copy()
    obstacles = (_fast if case == "fast" else _inside)(robot, q0)
    here = _hold(robot, q0)
    n_ticks = 150 if case == "fast" else 60
    loop = _closed_loop(robot, controller, lambda t: here, obstacles, n_ticks, q0)
    if case == "inside":
        assert loop.min_dist_m[0] < params.d_safe_m
    assert np.all(np.isfinite(loop.dq_cmd))
    assert np.all(np.abs(loop.dq_cmd) <= robot.dq_max_rad_s * (1 + TOL))
    # Degraded, not failed: the slack is used, the filter retreats (no close pair gets any
    # closer) or, when even that is impossible, the arm stops.
    assert loop.event_kinds & {SLACK_ACTIVE, PROTECTIVE_STOP, RETREAT}
    if law_name in ("qp", "hqp"):
        assert max(loop.slack) > 0.0
        assert SLACK_ACTIVE in loop.event_kinds


# ----------------------------------------------------------------------------- Reduced mode


@pytest.mark.parametrize(("law_name", "solver", "robot_name", "tool"), _cases(ALL_LAWS))
def test_reduced_mode_holds_the_tool_orientation_while_dodging(
    robot_factory, law_name, solver, robot_name, tool
):
    """A sphere comes at the tool from the side at 0.25 m/s, from 20 cm off to contact, and
    stays there; the reference holds the start pose."""
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    controller = _controller(robot, law_name, solver, params, "reduced")
    q0 = robot.q_home_rad.copy()
    here = _hold(robot, q0)
    rho, v, travel = 0.04, 0.25, 0.20
    start = here.p_m + (robot.region_radius_m[-1] + rho + travel) * SIDE
    t_end = travel / v

    def push(t: float) -> ObstacleSet:
        moving = t < t_end
        return ObstacleSet.from_points(
            [start - v * min(t, t_end) * SIDE],
            velocity_m_s=-v * SIDE if moving else np.zeros(3),
            radius_m=rho,
        )

    loop = _closed_loop(robot, controller, lambda t: here, push, 450, q0)
    moved = float(np.linalg.norm(loop.tool_m - here.p_m, axis=1).max())
    print(
        f"\n{_id(law_name, solver)} {robot_name}: orientation error max "
        f"{loop.orientation_err_deg.max():.2e} deg, tool moved {moved * 1e3:.1f} mm, "
        f"min distance {loop.min_dist_m.min() * 1e3:.1f} mm"
    )
    assert loop.orientation_err_deg.max() <= 0.5
    if law_name != "mink":  # mink sees no obstacle velocity: it does not dodge a moving one
        assert moved > 0.02
    if law_name in ("qp", "hqp"):
        assert loop.min_dist_m.min() >= params.d_safe_m - 1e-3


# ----------------------------------------------------------------------------- failed solve


def _infeasible_for_qp(robot: RobotModel) -> tuple[np.ndarray, np.ndarray, ReferenceSample, str]:
    """Reduced mode, previous command 3× the speed limit: the acceleration window misses the
    speed bounds, so the box collapses to a point, which the orientation lock (a 0.05 rad
    error to correct) cannot meet. Returns ``(q, dq_prev, reference, mode)``."""
    q = robot.q_home_rad.copy()
    here = _hold(robot, q)
    ref = ReferenceSample(
        here.p_m, pin.exp3(np.array([0.05, 0.0, 0.0])) @ here.R, np.zeros(3), np.zeros(3)
    )
    return q, 3.0 * robot.dq_max_rad_s, ref, "reduced"


def _infeasible_for_mink(robot: RobotModel) -> tuple[np.ndarray, np.ndarray, ReferenceSample, str]:
    """Joint 2 half a radian beyond its upper limit: mink's configuration limit cannot be met."""
    q = robot.q_home_rad.copy()
    here = _hold(robot, q)
    q[1] = robot.q_max_rad[1] + 0.5
    return q, np.zeros(robot.nq), here, "full"


@pytest.mark.parametrize(
    ("law_name", "solver", "robot_name", "tool"),
    _cases((*QP_LAWS, *(("mink", s) for s in MINK_BACKENDS))),
)
def test_a_failed_solve_never_reaches_the_command(
    robot_factory, law_name, solver, robot_name, tool
):
    """The law's failure is replaced, for that tick, by the DLS law's command through the
    same supervisor (a counted fallback), never by a non-finite value."""
    robot = robot_factory(robot_name, tool)
    params = ControlParams()
    q, dq_prev, ref, mode = (_infeasible_for_mink if law_name == "mink" else _infeasible_for_qp)(
        robot
    )
    controller = _controller(robot, law_name, solver, params, mode)
    controller.reset(dq_prev)
    if law_name != "mink":
        # The problem itself is infeasible, not just hard for this backend.
        robot.update(q)
        own = make_law(law_name, robot, params, solver=solver)
        tick = _tick(_controller(robot, "dls", None, params, mode), q, ref, ObstacleSet.empty())
        problem = build_qp(own.pieces(tick.state), params)
        assert not qpsolvers.solve_problem(problem, solver="daqp").found
        controller.reset(dq_prev)
    tick = _tick(controller, q, ref, ObstacleSet.empty())
    out, cmd = tick.law_output, tick.command
    assert tick.fallback.startswith(f"{law_name} failed")
    assert FALLBACK in cmd.events and controller.fallbacks == 1
    assert out.status is LawStatus.OK  # the DLS law's output made the command
    assert np.all(np.isfinite(cmd.dq))
    # A decelerating stop within the acceleration limit, or the filter's command within the
    # speed limit; never faster than both.
    assert np.all(np.abs(cmd.dq) <= np.maximum(np.abs(dq_prev), robot.dq_max_rad_s) + TOL)
    if cmd.stopping:
        assert np.all(np.abs(cmd.dq - dq_prev) <= robot.ddq_max_rad_s2 * DT + TOL)
    else:
        assert np.all(np.abs(cmd.dq) <= robot.dq_max_rad_s + TOL)
    if law_name == "mink":
        assert cmd.dq[1] <= 0.0  # joint 2 heads back into its range, never further out


@pytest.mark.parametrize(
    ("law_name", "solver", "first", "then"),
    [
        # DAQP is handed what is left of the budget as its time limit: nothing, so the solve
        # never starts and the law fails.
        ("qp", "daqp", *["qp failed: qp/daqp: time_limit_reached"] * 2),
        # ProxQP takes no time limit through qpsolvers: mink's solve runs and returns late
        # (its first ADMISSION_LEARN ticks, which measure it); then mink is not started,
        # its ticks taking longer than the time left.
        ("mink", "proxqp", "past the budget", "mink failed: mink: time_limit_reached, not started"),
    ],
)
def test_a_law_past_the_tick_budget_is_replaced_by_dls(
    robot_factory, law_name, solver, first, then
):
    """With a budget no solve can meet, every tick's command comes from the DLS law."""
    if law_name == "mink" and solver not in MINK_BACKENDS:
        pytest.skip(f"{solver} is not installed")
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    config = ControllerConfig(law=law_name, solver=solver, params=ControlParams())
    controller = Controller(robot, config, dt_s=DT, budget_s=1e-9)
    dls = _controller(robot, "dls", None, ControlParams())
    ref = _line(_hold(robot, q), 0.3 * SIDE)
    ticks = ADMISSION_LEARN + 3
    for i in range(ticks):
        tick = _tick(controller, q, ref(i * DT), ObstacleSet.empty(), i * DT)
        twin = _tick(dls, q, ref(i * DT), ObstacleSet.empty(), i * DT)
        assert (first if i < ADMISSION_LEARN else then) in tick.fallback
        np.testing.assert_array_equal(tick.command.dq, twin.command.dq)
        q = q + tick.command.dq * DT
    assert controller.fallbacks == ticks
    # No budget: the law's own command.
    plain = _controller(robot, law_name, solver, ControlParams())
    assert _tick(plain, q, ref(0.0), ObstacleSet.empty()).fallback == ""


# ----------------------------------------------------------------------------- vs qpsolvers


def _reference_solve(problem: qpsolvers.Problem) -> np.ndarray:
    """The exact solution through qpsolvers' DAQP (a fresh solve, no warm start)."""
    solution = qpsolvers.solve_problem(problem, solver="daqp")
    assert solution.found
    return np.asarray(solution.x)


def _reference_dq(law: Law, state: TickState, params: ControlParams) -> tuple[np.ndarray, int]:
    """The law's q̇ re-solved by qpsolvers from the law's own build steps; active damper rows."""
    pieces = law.pieces(state)
    n = pieces.n
    if law.name == "qp":
        return _reference_solve(build_qp(pieces, params))[:n], pieces.damper.n_active
    slack = 0.0
    if pieces.damper.n_active > 0:
        slack = max(float(_reference_solve(build_hqp_level1(pieces))[n]), 0.0)
    tol = hqp_slack_tolerance(slack, damper_params_of(params))
    dq = _reference_solve(build_hqp_level2(pieces, params, slack, tol))
    basis = hqp_level3_basis(pieces, slack, dq, tol)
    if basis.shape[1] > 0:
        dq = dq + basis @ _reference_solve(build_hqp_level3(pieces, slack, dq, basis, tol))
    return dq, pieces.damper.n_active


def _errors_along_the_approach(
    robot: RobotModel, law_name: str, solver: str, mode: str, params: ControlParams
) -> tuple[np.ndarray, int, Controller]:
    """|q̇ − reference| on every tick of a closed loop towards an obstacle; ticks with damper
    rows active; the controller."""
    controller = _controller(robot, law_name, solver, params, mode)
    q = robot.q_home_rad.copy()
    start = _hold(robot, q)
    obstacle = ObstacleSet.from_points([start.p_m + 0.22 * SIDE], radius_m=0.05)
    reference = _line(start, 0.3 * SIDE)
    errors, active = [], 0
    for i in range(150):
        t = i * DT
        tick = _tick(controller, q, reference(t), obstacle, t)
        out = tick.law_output
        assert out.status is LawStatus.OK, f"tick {i}: {out.detail}"
        dq_ref, rows = _reference_dq(controller.law, tick.state, params)
        errors.append(float(np.abs(out.dq - dq_ref).max()))
        active += rows > 0
        q = q + tick.command.dq * DT
    return np.array(errors), active, controller


@pytest.mark.parametrize("mode", ["full", "reduced"])
@pytest.mark.parametrize(
    ("law_name", "solver", "robot_name", "tool"),
    _cases(QP_LAWS),
)
def test_warm_started_solver_agrees_with_a_qpsolvers_reference(
    robot_factory, law_name, solver, robot_name, tool, mode
):
    """Along a closed loop towards an obstacle (damper rows active), on every tick."""
    robot = load_robot(robot_name, tool=tool)  # fresh: no state left by other tests
    params = ControlParams()
    errors, active, _ = _errors_along_the_approach(robot, law_name, solver, mode, params)
    print(f"\n{_id(law_name, solver)} {robot_name} {mode}: max |dq - reference| {errors.max():.2e}")
    assert active >= 30  # the damper rows took part
    assert errors.max() <= 1e-5


@pytest.mark.skipif("osqp" not in QP_SOLVERS, reason="osqp is not installed")
def test_osqp_solves_again_the_ticks_its_polishing_fails_on(monkeypatch):
    """On the iiwa's approach OSQP's polishing fails on a few ticks, which then sit up to
    ~6e-3 rad/s off the optimum; the backend solves them again tighter (osqp_backend)."""
    import controller.solvers.osqp_backend as osqp_backend

    robot = load_robot("iiwa14")
    params = ControlParams()
    errors, _, controller = _errors_along_the_approach(robot, "qp", "osqp", "full", params)
    refines = controller.law._solvers[0].refines
    assert 1 <= refines <= 30
    assert errors.max() <= 1e-5
    # The same loop with no time for the second solve: the first answers stand, and they
    # are off (so the loop above did meet failed polishes and the refinement fixed them).
    monkeypatch.setattr(osqp_backend, "REFINE_SHARE", 0.0)
    errors, _, controller = _errors_along_the_approach(robot, "qp", "osqp", "full", params)
    assert controller.law._solvers[0].refines >= 1
    assert errors.max() > 1e-4
    # A second solve OSQP refuses to set up (a tolerance it rejects): the first answers
    # stand, every tick still solved (the workspace is set up afresh after each).
    monkeypatch.setattr(osqp_backend, "REFINE_EPS", -1.0)
    errors, _, controller = _errors_along_the_approach(robot, "qp", "osqp", "full", params)
    assert controller.law._solvers[0].refines == 0
    assert errors.max() > 1e-4


# ----------------------------------------------------------------------------- hqp levels


@pytest.mark.parametrize("obstacle", [False, True], ids=["free", "obstacle"])
@pytest.mark.parametrize("mode", ["full", "reduced"])
@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_hqp_every_backend_solves_every_level_on_the_iiwa(robot_factory, solver, mode, obstacle):
    """Formerly D1/D2 (OSQP stopped 1e-2 rad/s off, ProxQP declared level 3 infeasible).

    States from an hqp/daqp loop along a 0.3 m/s line (towards a sphere 22 cm ahead, damper
    rows active throughout, with ``obstacle``); on every 5th, the law with ``solver`` alone
    (a law unit check, not a tick) must solve every level it runs and agree with the
    qpsolvers/DAQP reference. Level 3 is skipped on ticks where level 2's answer leaves no
    room along the redundancy (e.g. joints at their acceleration bounds while the arm
    speeds up), so it must have run on at least a third of them.
    """
    robot = robot_factory("iiwa14", None)
    params = ControlParams()
    driver = _controller(robot, "hqp", "daqp", params, mode)
    law = make_law("hqp", robot, params, solver=solver)
    q = robot.q_home_rad.copy()
    start = _hold(robot, q)
    reference = _line(start, 0.3 * SIDE)
    obstacles = (
        ObstacleSet.from_points([start.p_m + 0.22 * SIDE], radius_m=0.05)
        if obstacle
        else ObstacleSet.empty()
    )
    failed, errors, level_times, active = [], [], [], 0
    for i in range(300):
        tick = _tick(driver, q, reference(i * DT), obstacles, i * DT)
        assert tick.law_output.status is LawStatus.OK
        if i % 5 == 0:
            out = law.compute(tick.state)
            if out.status is not LawStatus.OK:
                failed.append((i, out.detail))
            else:
                dq_ref, rows = _reference_dq(law, tick.state, params)
                errors.append(float(np.abs(out.dq - dq_ref).max()))
                level_times.append(out.info["level_times_s"])
                active += rows > 0
        q = q + tick.command.dq * DT
    times_us = np.array(level_times) * 1e6
    ran = times_us > 0.0
    print(
        f"\nhqp-{solver} iiwa14 {mode} {'obstacle' if obstacle else 'free'}: max |dq - ref| "
        f"{max(errors, default=np.nan):.2e}; level runs and p50/max us: "
        + ", ".join(
            f"L{k + 1} {ran[:, k].sum()}x "
            + (
                f"{np.median(times_us[ran[:, k], k]):.0f}/{times_us[:, k].max():.0f}"
                if ran[:, k].any()
                else "-"
            )
            for k in range(3)
        )
    )
    assert failed == []
    assert max(errors) <= 1e-5
    assert ran[:, 2].sum() >= len(level_times) / 3  # level 3 took part
    assert (active == len(level_times)) if obstacle else (active == 0)
