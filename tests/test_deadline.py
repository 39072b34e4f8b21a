"""The tick's deadline reaches the solvers: each solve gets what is left of the budget as its
time limit, and a solve stopped there never becomes a command (docs/architecture.md §2).

Real laws and real solver objects throughout; nothing is mocked. No assertion is on a
duration: the outcomes (statuses, fallbacks, commands) are what is checked.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import qpsolvers

from controller.laws import LawStatus, TickState, make_law
from controller.laws.mink_law import MINK_SOLVERS, TIME_LIMITED_SOLVERS, MinkLaw
from controller.laws.qp import QpLaw
from controller.params import ControlParams
from controller.solvers import available_solvers
from controller.supervisor import FALLBACK
from controller.tick import Controller, ControllerConfig, TickInput
from robots import RobotModel
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

DT = 0.002
MINK_BACKENDS = tuple(s for s in MINK_SOLVERS if s in qpsolvers.available_solvers)
#: OSQP settings with a tolerance no iterate reaches: it iterates until something stops it.
NEVER_CONVERGES = {"eps_abs": 1e-300, "eps_rel": 0.0, "max_iter": 10**8, "polishing": False}

# qpsolvers' OSQP wrapper (used by the mink peer) warns on every dense matrix it converts.
pytestmark = [
    pytest.mark.filterwarnings("ignore:Converted matrix"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error"),
]


def _moving(robot: RobotModel, q: np.ndarray, t_s: float) -> ReferenceSample:
    """The tool's pose at q, moving +y at 0.2 m/s from there."""
    robot.update(q)
    T = robot.T_world_tool().copy()
    v = np.array([0.0, 0.2, 0.0])
    return ReferenceSample(T[:3, 3] + v * t_s, T[:3, :3], v, np.zeros(3))


def _obstacle(robot: RobotModel, q: np.ndarray) -> ObstacleSet:
    robot.update(q)
    p = robot.T_world_tool()[:3, 3]
    return ObstacleSet.from_points([p + np.array([0.0, 0.2, 0.0])], radius_m=0.05)


def _state(robot: RobotModel, q: np.ndarray, deadline_ns: int | None) -> TickState:
    """One tick's state (no obstacles) through the tick itself, with ``deadline_ns``."""
    controller = Controller(robot, ControllerConfig(law="dls"), dt_s=DT)
    out = controller.tick(TickInput(0.0, q, _moving(robot, q, 0.0), ObstacleSet.empty()))
    return dataclasses.replace(out.state, deadline_ns=deadline_ns)


def test_offline_ticks_have_no_deadline_and_a_budget_sets_one(robot_factory):
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    inp = TickInput(0.0, q, _moving(robot, q, 0.0), ObstacleSet.empty())
    offline = Controller(robot, ControllerConfig(law="qp"), dt_s=DT)
    assert offline.tick(inp).state.deadline_ns is None
    budget_s = 5e-4  # what the service gives at 1 kHz: half the period
    live = Controller(robot, ControllerConfig(law="qp"), dt_s=DT, budget_s=budget_s)
    before = time.perf_counter_ns()
    deadline = live.tick(inp).state.deadline_ns
    after = time.perf_counter_ns()
    # The budget counts from the tick's start, inside the tick.
    assert before < deadline - round(budget_s * 1e9) < after


def test_the_budget_counts_from_the_tick_start(robot_factory):
    """What the tick spends before the law is the budget's too: behind a reference that
    takes 60 ms to sample, a 50 ms budget leaves the qp law nothing, and the command is the
    DLS law's; the same budget behind a quick reference leaves the law its answer."""
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    sample = _moving(robot, q, 0.0)

    def slow_reference(t_s: float) -> ReferenceSample:
        time.sleep(0.06)
        return sample

    inp = TickInput(0.0, q, None, ObstacleSet.empty())
    config = ControllerConfig(law="qp")
    late = Controller(robot, config, dt_s=DT, reference=slow_reference, budget_s=0.05)
    tick = late.tick(inp)
    assert "time_limit_reached" in tick.fallback or "past the budget" in tick.fallback
    assert tick.command.events[FALLBACK] == tick.fallback
    assert late.fallbacks == 1
    quick = Controller(robot, config, dt_s=DT, reference=lambda t_s: sample, budget_s=0.05)
    assert quick.tick(inp).fallback == ""
    assert quick.fallbacks == 0


def test_a_solve_stopped_by_its_time_limit_is_replaced_by_a_counted_dls_fallback(
    robot_factory,
):
    """OSQP set never to converge runs until the time limit the tick hands it (the budget
    left after the law's build): the law fails with time_limit_reached, and each tick's
    command is the DLS law's, through the same supervisor, counted as a fallback."""
    if "osqp" not in available_solvers():
        pytest.skip("osqp is not installed")
    robot = robot_factory("iiwa14", None)
    params = ControlParams()
    config = ControllerConfig(law="qp", solver="osqp", params=params)
    controller = Controller(robot, config, dt_s=DT, budget_s=0.005)
    law = QpLaw(robot, params, solver="osqp", solver_settings=NEVER_CONVERGES)
    controller.submit(dataclasses.replace(controller.prepare(config), law=law))
    twin = Controller(robot, ControllerConfig(law="dls", params=params), dt_s=DT)
    q = robot.q_home_rad.copy()
    obstacles = _obstacle(robot, q)
    for i in range(3):
        t = i * DT
        inp = TickInput(t, q.copy(), _moving(robot, q, t), obstacles)
        tick = controller.tick(inp)
        dls = twin.tick(inp)
        assert tick.fallback == "qp failed: qp/osqp: time_limit_reached"
        assert tick.command.events[FALLBACK] == tick.fallback
        assert tick.law_output.status is LawStatus.OK  # the DLS law's proposal
        np.testing.assert_array_equal(tick.command.dq, dls.command.dq)
        q = q + tick.command.dq * DT
    assert controller.fallbacks == 3


def test_the_budget_keeps_the_fallbacks_recent_time_for_it(robot_factory):
    """The law's deadline is the budget less the median time of the last DLS fallbacks (none
    before the first): a late law and the fallback after it end by the budget. Offline, a
    failed law falls back all the same and no reserve is kept."""
    if "osqp" not in available_solvers():
        pytest.skip("osqp is not installed")
    robot = robot_factory("iiwa14", None)
    params = ControlParams()
    config = ControllerConfig(law="qp", solver="osqp", params=params)
    law = QpLaw(robot, params, solver="osqp", solver_settings=NEVER_CONVERGES)
    budget_ns = 5_000_000
    live = Controller(robot, config, dt_s=DT, budget_s=budget_ns * 1e-9)
    live.submit(dataclasses.replace(live.prepare(config), law=law))
    offline = Controller(robot, config, dt_s=DT)
    offline.submit(
        dataclasses.replace(
            offline.prepare(config),
            law=QpLaw(robot, params, solver="osqp", solver_settings={"max_iter": 1}),
        )
    )
    q = robot.q_home_rad.copy()
    obstacles = _obstacle(robot, q)
    inp = TickInput(0.0, q, _moving(robot, q, 0.0), obstacles)
    assert live.fallback_reserve_s == 0.0
    reserves = [0.0]
    for _ in range(4):
        before = time.perf_counter_ns()
        tick = live.tick(inp)
        after = time.perf_counter_ns()
        assert tick.fallback == "qp failed: qp/osqp: time_limit_reached"
        start = tick.state.deadline_ns - budget_ns + round(reserves[-1] * 1e9)
        assert before < start < after  # the deadline: tick start + budget - reserve
        reserves.append(live.fallback_reserve_s)
        assert 0.0 < reserves[-1] < budget_ns * 1e-9
    assert live.fallbacks == 4
    tick = offline.tick(inp)
    assert tick.fallback == "qp failed: qp/osqp: max_iter_reached"
    assert tick.state.deadline_ns is None
    assert offline.fallback_reserve_s == 0.0


@pytest.mark.parametrize(
    ("law_name", "solver"),
    [(law, s) for law in ("qp", "hqp") for s in available_solvers()],
)
def test_a_qp_law_with_no_time_left_fails_and_with_time_left_is_unchanged(
    robot_factory, law_name, solver
):
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    q[1] += 0.3
    params = ControlParams()
    spent = make_law(law_name, robot, params, solver=solver)
    out = spent.compute(_state(robot, q, time.perf_counter_ns()))
    assert out.status is LawStatus.SOLVER_FAILED
    assert out.detail == f"{law_name}/{solver}: time_limit_reached"
    assert np.isnan(out.dq).all()
    # A deadline far away: the same command as without one (to the backend's rounding:
    # ProxQP's instances agree to ~1e-16 only).
    free = make_law(law_name, robot, params, solver=solver)
    timed = make_law(law_name, robot, params, solver=solver)
    dq_free = free.compute(_state(robot, q, None)).dq
    dq_timed = timed.compute(_state(robot, q, time.perf_counter_ns() + 10**10)).dq
    np.testing.assert_allclose(dq_timed, dq_free, atol=0.0 if solver != "proxqp" else 1e-12)


@pytest.mark.parametrize("solver", MINK_BACKENDS)
def test_mink_hands_its_solver_the_time_left(robot_factory, solver):
    """DAQP and OSQP get a ``time_limit`` through qpsolvers: none left, no solve; proxsuite's
    one-shot solve takes none, so mink with ProxQP solves (the tick's budget check is what
    replaces it when it is late)."""
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    q[1] += 0.3
    params = ControlParams()
    spent = MinkLaw(robot, params, solver=solver).compute(_state(robot, q, time.perf_counter_ns()))
    free = MinkLaw(robot, params, solver=solver).compute(_state(robot, q, None))
    assert free.status is LawStatus.OK
    if solver in TIME_LIMITED_SOLVERS:
        assert spent.status is LawStatus.SOLVER_FAILED
        assert spent.detail == f"mink: time_limit_reached, no time left for the solve ({solver})"
        timed = MinkLaw(robot, params, solver=solver)
        dq = timed.compute(_state(robot, q, time.perf_counter_ns() + 10**10)).dq
        np.testing.assert_array_equal(dq, free.dq)  # a limit not reached changes nothing
    else:
        assert spent.status is LawStatus.OK
        np.testing.assert_allclose(spent.dq, free.dq, atol=1e-12)
