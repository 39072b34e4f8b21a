"""The one control tick (controller/tick.py): staleness, bumpless switches, config, reference.

Also checks the repository's structure rule: no tick is composed outside ``controller/tick.py``
(no call to a law's ``compute`` or to the supervisor's check elsewhere, but for the law and
supervisor unit tests).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.laws import LawStatus
from controller.planning.reference import LinearReference
from controller.supervisor import PROTECTIVE_STOP, STALE_OBSTACLES
from controller.tick import Controller, ControllerConfig, TickInput, config_summary
from robots import RobotModel
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

DT = 0.002
ROOT = Path(__file__).resolve().parents[1]
SIDE = np.array([0.0, 1.0, 0.0])


def _hold(robot: RobotModel, q: np.ndarray) -> ReferenceSample:
    robot.update(q)
    T = robot.T_world_tool().copy()
    return ReferenceSample(T[:3, 3], T[:3, :3], np.zeros(3), np.zeros(3))


def _line_fn(robot: RobotModel, q: np.ndarray, v_m_s: float = 0.2):
    start = _hold(robot, q)
    ref = LinearReference(start.p_m, start.p_m + 0.4 * SIDE, v_m_s, 1.0, start.R)
    return ref.sample


def _far_obstacle(robot: RobotModel, q: np.ndarray) -> ObstacleSet:
    """A still sphere well outside every influence radius."""
    p = _hold(robot, q).p_m
    return ObstacleSet.from_points([p + np.array([0.0, -0.8, 0.6])], radius_m=0.05)


def _run(controller: Controller, q: np.ndarray, ticks: int, t0: float, obstacles, age_s=0.0):
    """``ticks`` closed-loop ticks; returns q, the commands and the per-tick events."""
    cmds, events = [], []
    for i in range(ticks):
        t = t0 + i * DT
        out = controller.tick(TickInput(t, q.copy(), None, obstacles, age_s))
        cmds.append(out.command.dq.copy())
        events.append(set(out.command.events))
        q = q + out.command.dq * DT
    return q, np.array(cmds), events


@pytest.mark.parametrize("law", ["dls", "qp"])
def test_stale_obstacles_decelerate_to_zero_within_the_acceleration_limit_then_resume(
    robot_factory, law
):
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    obstacles = _far_obstacle(robot, q)
    config = ControllerConfig(law=law)
    controller = Controller(robot, config, dt_s=DT, reference=_line_fn(robot, q))
    # Moving: the tool follows the line.
    q, cmds, events = _run(controller, q, 150, 0.0, obstacles)
    moving = cmds[-1]
    assert np.abs(moving).max() > 0.05
    assert not any(STALE_OBSTACLES in e for e in events)
    # Data exactly at the timeout is not stale (strictly older is).
    q, cmds, events = _run(controller, q, 1, 0.3, obstacles, age_s=controller.obstacle_timeout_s)
    assert STALE_OBSTACLES not in events[0]
    # Data past the timeout: a decelerating stop within the acceleration limit.
    prev = cmds[-1]
    q, cmds, events = _run(controller, q, 200, 0.302, obstacles, age_s=0.051)
    assert all(STALE_OBSTACLES in e for e in events)
    steps = np.abs(np.diff(np.vstack([prev, cmds]), axis=0))
    assert np.all(steps <= robot.ddq_max_rad_s2 * DT + 1e-12)
    speed = np.abs(cmds).max(axis=1)
    assert np.all(np.diff(speed) <= 1e-15)  # never faster again while stale
    np.testing.assert_array_equal(cmds[-1], 0.0)
    # Fresh data again: the arm moves on.
    q, cmds, events = _run(controller, q, 100, 0.702, obstacles)
    assert not any(STALE_OBSTACLES in e for e in events)
    assert np.abs(cmds[-1]).max() > 0.01


@pytest.mark.parametrize(
    ("first", "then"),
    [
        ({"law": "dls"}, {"law": "qp"}),
        ({"law": "qp"}, {"law": "dls"}),
        ({"law": "qp"}, {"mode": "reduced"}),
        ({"law": "dls", "mode": "reduced"}, {"law": "hqp", "mode": "full"}),
    ],
)
def test_law_and_mode_switches_are_bumpless(robot_factory, first, then):
    """Switched mid-motion at a tick boundary: every command stays within the acceleration
    limit of the one before it, and no stop happens."""
    robot = robot_factory("ur5", "gripper_210mm")
    q = robot.q_home_rad.copy()
    obstacles = _far_obstacle(robot, q)
    base = ControllerConfig().with_changes(first)
    controller = Controller(robot, base, dt_s=DT, reference=_line_fn(robot, q))
    q, before, _ = _run(controller, q, 120, 0.0, obstacles)
    new = controller.request(then)
    assert controller.config == base  # applied at the next tick boundary, not before
    q, after, events = _run(controller, q, 100, 0.24, obstacles)
    assert controller.config == new
    cmds = np.vstack([before, after])
    steps = np.abs(np.diff(cmds, axis=0))
    assert np.all(steps <= robot.ddq_max_rad_s2 * DT + 1e-9)
    assert not any(PROTECTIVE_STOP in e for e in events)
    assert np.abs(after[-1]).max() > 0.01  # still tracking


def test_config_changes_are_validated_whole_and_nothing_is_half_applied(robot_factory):
    robot = robot_factory("ur5", None)
    controller = Controller(robot, ControllerConfig(law="qp"), dt_s=DT)
    before = controller.config
    assert before.solver == "daqp"
    bad = [
        ({"mode": "reduced", "law": "nope"}, "law"),
        ({"law": "dls", "solver": "daqp"}, "solver"),
        ({"mode": "sideways"}, "mode"),
        ({"k_e": 3.0, "no_such_gain": 1.0}, "gains.no_such_gain"),
        ({"k_e": float("nan")}, "gains.k_e"),
        ({"solver": "nope"}, "solver"),
    ]
    for changes, field in bad:
        with pytest.raises(ConfigError) as info:
            controller.request(changes)
        assert info.value.field == field
    controller.tick(TickInput(0.0, robot.q_home_rad, _hold(robot, robot.q_home_rad), _empty()))
    assert controller.config == before
    # A law change keeps a solver the new law accepts, drops it for a closed-form law.
    assert controller.request({"law": "hqp"}).solver == "daqp"
    assert controller.request({"law": "dls"}).solver is None
    assert controller.request({"law": "qp", "solver": "osqp", "k_e": 12}).solver == "osqp"
    controller.tick(TickInput(0.0, robot.q_home_rad, _hold(robot, robot.q_home_rad), _empty()))
    assert controller.config.params.k_e == 12.0
    assert controller.law.solver_name == "osqp"
    summary = config_summary(controller.config)
    assert summary["law"] == "qp" and summary["solver"] == "osqp" and summary["k_e"] == 12.0
    assert set(summary) >= {"mode", "d_safe_m", "r0_m", "xi_m_s", "dls", "qp"}


def _empty() -> ObstacleSet:
    return ObstacleSet.empty()


def test_reference_is_swapped_at_a_tick_boundary(robot_factory):
    robot = robot_factory("ur5", None)
    q = robot.q_home_rad.copy()
    here = _hold(robot, q)
    moved = ReferenceSample(here.p_m + 0.01 * SIDE, here.R, np.zeros(3), np.zeros(3))
    controller = Controller(robot, ControllerConfig(), dt_s=DT, reference=lambda t: here)
    out = controller.tick(TickInput(0.0, q, None, _empty()))
    np.testing.assert_allclose(out.command.dq, 0.0, atol=1e-12)
    controller.set_reference(lambda t: moved)
    out = controller.tick(TickInput(DT, q, None, _empty()))
    assert out.reference is moved
    assert out.law_output.status is LawStatus.OK
    # It moves towards +y.
    robot.update(q)
    assert (robot.tool_jacobian()[:3] @ out.law_output.dq) @ SIDE > 0.0


def test_a_tick_without_any_reference_is_refused(robot_factory):
    robot = robot_factory("ur5", None)
    controller = Controller(robot, ControllerConfig(), dt_s=DT)
    with pytest.raises(ConfigError) as info:
        controller.tick(TickInput(0.0, robot.q_home_rad, None, _empty()))
    assert info.value.field == "reference"


def test_phase_timings_add_up(robot_factory):
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    controller = Controller(robot, ControllerConfig(law="qp"), dt_s=DT)
    out = controller.tick(TickInput(0.0, q, _hold(robot, q), _far_obstacle(robot, q)))
    tt = out.timings
    parts = tt.reference_us + tt.kinematics_us + tt.distances_us + tt.law_us + tt.supervisor_us
    assert 0.0 < parts <= tt.total_us + 1e-6
    assert 0.0 < tt.solve_us <= tt.law_us
    assert out.closest_region >= 0 and np.isfinite(out.min_dist_m)


def test_the_tick_builds_its_frozen_records_whole(robot_factory):
    """The tick sets its records' fields at once (no __init__): every field is there, no
    other, and they stay frozen."""
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    controller = Controller(robot, ControllerConfig(law="dls"), dt_s=DT)
    captured = {}
    supervisor = controller.supervisor
    check_law = supervisor.check_law

    def spy(out, **kwargs):
        captured["world"] = kwargs["world"]
        return check_law(out, **kwargs)

    supervisor.check_law = spy
    out = controller.tick(TickInput(0.0, q, _hold(robot, q), _far_obstacle(robot, q)))
    records = (out, out.state, out.timings)
    assert [type(r).__name__ for r in records] == ["TickOutput", "TickState", "TickTimings"]
    for record in records:
        assert list(vars(record)) == [f.name for f in dataclasses.fields(record)]
        name = dataclasses.fields(record)[0].name
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(record, name, None)
    assert out.state.q is q and out.state.mode == "full" and out.state.dt_s == DT
    assert captured["world"].distances is out.distances and out.reference is out.state.reference


# ----------------------------------------------------------------------------- structure

#: Files allowed to call a law's compute or the supervisor's check: the tick, the laws
#: themselves, and the law and supervisor unit tests (the mutation-gap tests among them).
_ALLOWED = re.compile(
    r"^(controller/tick\.py|controller/laws/.*|tests/test_laws_.*|tests/test_supervisor\.py"
    r"|tests/test_tick\.py|tests/test_mutation_gaps\.py)$"
)
_TICK_CALLS = re.compile(r"(?<![\w.])(?:\w+\.)+(?:compute|check|check_law)\(")
#: The object the call is made on names a law, a supervisor or a driver law.
_LAW_OR_SUP = re.compile(r"(law|sup|driver)", re.IGNORECASE)


def test_no_tick_is_composed_outside_controller_tick():
    offenders = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith((".venv/", "build/", "mutants/")) or _ALLOWED.match(rel):
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for call in _TICK_CALLS.findall(line):
                if _LAW_OR_SUP.search(call):
                    offenders.append(f"{rel}:{number}: {line.strip()}")
    assert offenders == []
