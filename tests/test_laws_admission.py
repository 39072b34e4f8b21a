"""The start rule of laws whose tick cannot be stopped once started
(controller/laws/admission.py): the rule fed times directly, and the QP laws holding off a
tick with less time left than their builds take. No assertion depends on this machine's
speed."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.laws import LawStatus, TickState, make_law
from controller.laws.admission import Admission
from controller.laws.qp import ADMISSION_LEARN
from controller.params import ControlParams
from controller.solvers import available_solvers
from controller.tick import Controller, ControllerConfig, TickInput
from robots import RobotModel
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

S = 1_000_000_000  # ns per s


def _learned(cpu_s: float, window: int = 4, learn: int = 4, fit: float = 1.0) -> Admission:
    rule = Admission(window, learn, fit, retry_s=1.0)
    for _ in range(learn):
        assert rule.admits(1e-9, 0)  # learning: whatever is left
        rule.ran(cpu_s, None)
    return rule


def test_expectation_is_the_median_of_the_window():
    rule = Admission(window=3, learn=0, fit=1.0, retry_s=1.0)
    assert rule.expected_s == 0.0
    for cpu, median in ((5.0, 5.0), (1.0, 3.0), (3.0, 3.0), (100.0, 3.0), (0.5, 3.0)):
        rule.ran(cpu, None)
        assert rule.expected_s == median  # the last 3 only: (3, 100, 0.5) -> 3


def test_without_a_budget_or_while_learning_every_tick_starts():
    rule = Admission(window=2, learn=3, fit=1.0, retry_s=1.0)
    for _ in range(3):
        assert rule.admits(0.0, 0)
        rule.ran(10.0, 0.0)
    assert rule.admits(None, 0)  # no budget: offline
    assert not rule.admits(1.0, 0)  # learnt: 10 s expected, 1 s left
    assert rule.skipped == 1


@pytest.mark.parametrize(
    ("fit", "left_s", "starts"),
    [(1.0, 2.0, True), (1.0, 1.99, False), (1.5, 1.34, True), (1.5, 1.33, False)],
)
def test_a_tick_starts_when_expected_within_fit_times_the_time_left(fit, left_s, starts):
    rule = _learned(2.0, fit=fit)
    rule.started(0)
    assert rule.admits(left_s, 1) is starts
    assert rule.skipped == (0 if starts else 1)


def test_a_held_law_probes_once_per_retry_interval():
    rule = _learned(2.0)
    rule.started(0)
    assert not rule.admits(1.0, S // 2)  # half a second after the last start
    assert rule.admits(1.0, S)  # the retry interval has passed: a probe
    rule.started(S)
    assert not rule.admits(1.0, S + 1)  # and the next probe is a whole interval later
    assert rule.skipped == 2


def test_a_probe_that_fits_starts_a_new_window():
    rule = _learned(2.0, window=4, learn=4)
    rule.started(0)
    assert rule.admits(1.0, S)  # a probe, 1 s left, 2 s expected
    rule.started(S)
    rule.ran(0.5, 1.0)  # it took 0.5 s: it fitted
    assert rule.expected_s == 0.5  # the slow ticks are forgotten
    assert rule.admits(0.5, S + 1)  # the next ones start while they are expected to fit
    rule.ran(0.9, 0.5)  # one that did not fit
    assert rule.expected_s == 0.7  # the new window: (0.5, 0.9)
    assert not rule.admits(0.5, S + 2)  # held off again, without a burst of ticks


def test_a_probe_that_does_not_fit_keeps_the_window():
    rule = _learned(2.0)
    rule.ran(1.5, 1.0)  # a probe with 1 s that took 1.5 s: one more sample
    assert rule.expected_s == 2.0  # median of (2, 2, 2, 1.5)
    assert not rule.admits(1.0, 1)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"window": 0}, "window"), ({"learn": -1}, "learn"), ({"fit": 0.0}, "fit"),
     ({"fit": float("nan")}, "fit"), ({"retry_s": 0.0}, "retry_s")],
)  # fmt: skip
def test_bad_arguments_are_refused_naming_the_field(kwargs, field):
    args = {"window": 8, "learn": 8, "fit": 1.0, "retry_s": 2.0, **kwargs}
    with pytest.raises(ConfigError, match=field):
        Admission(**args)


# ----------------------------------------------------------------------------- QP laws


def _state(robot: RobotModel, q: np.ndarray, deadline_ns: int | None) -> TickState:
    """One tick's state at q (no obstacles, the tool moving +y at 0.2 m/s from where it is),
    made by the tick itself, with ``deadline_ns``."""
    robot.update(q)
    T = robot.T_world_tool().copy()
    reference = ReferenceSample(T[:3, 3], T[:3, :3], np.array([0.0, 0.2, 0.0]), np.zeros(3))
    controller = Controller(robot, ControllerConfig(law="dls"), dt_s=0.002)
    out = controller.tick(TickInput(0.0, q, reference, ObstacleSet.empty()))
    return dataclasses.replace(out.state, deadline_ns=deadline_ns)


@pytest.mark.parametrize(
    ("law_name", "solver"),
    [(law, s) for law in ("qp", "hqp") for s in available_solvers()],
)
def test_a_qp_law_is_not_started_when_its_builds_take_longer_than_the_time_left(
    robot_factory, law_name, solver
):
    """A QP law's build cannot be stopped: once its ticks are learnt (ADMISSION_LEARN of
    them, with a budget), a tick with less time left than its builds take does not start
    (a failure the tick replaces by DLS); one with time left gives the command it gives
    without a budget. Offline ticks (no deadline) are never held, nor counted."""
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    q[1] += 0.3
    params = ControlParams()
    law = make_law(law_name, robot, params, solver=solver)
    for _ in range(ADMISSION_LEARN):
        out = law.compute(_state(robot, q, time.perf_counter_ns() + 10**10))
        assert out.status is LawStatus.OK
    for k in (1, 2):  # 1 µs left: less than any build takes
        out = law.compute(_state(robot, q, time.perf_counter_ns() + 1000))
        assert out.status is LawStatus.SOLVER_FAILED
        assert out.detail.startswith(
            f"{law_name}/{solver}: time_limit_reached, not started: its builds take ~"
        )
        assert np.isnan(out.dq).all()
        assert law.ticks_not_started == k
    for _ in range(3):  # offline: starts, whatever was learnt
        assert law.compute(_state(robot, q, None)).status is LawStatus.OK
    out = law.compute(_state(robot, q, time.perf_counter_ns() + 10**10))
    assert out.status is LawStatus.OK
    assert law.ticks_not_started == 2
