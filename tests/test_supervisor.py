"""The safety supervisor: nothing unsafe or non-finite reaches the robot."""

from __future__ import annotations

import numpy as np
import pytest

from controller.laws import LawStatus
from controller.supervisor import (
    LAW_FAILURE,
    LIMIT_SCALED,
    NON_FINITE,
    PROTECTIVE_STOP,
    SLACK_ACTIVE,
    STALE_OBSTACLES,
    EventLog,
    Supervisor,
)

N = 3
DT = 0.002
TOL = 1e-9


def _sup() -> Supervisor:
    return Supervisor(
        q_min_rad=-np.ones(N),
        q_max_rad=np.ones(N),
        dq_max_rad_s=np.array([1.0, 2.0, 0.5]),
        ddq_max_rad_s2=np.array([10.0, 10.0, 5.0]),
        d_safe_m=0.03,
    )


def _check(sup: Supervisor, dq, dq_prev, q=None, **kw):
    args = dict(
        status=LawStatus.OK, slack=0.0, dq_prev=np.asarray(dq_prev, float), dt_s=DT, min_dist_m=1.0
    )
    args.update(kw)
    return sup.check(np.asarray(dq, float), q=np.zeros(N) if q is None else q, **args)


def test_speed_limit_scales_uniformly_keeping_direction() -> None:
    sup = _sup()
    # Start at the proposal so only the speed limit binds.
    dq = np.array([2.0, 1.0, 0.1])
    prev = dq * 0.5
    out = sup.limit(dq, dq, np.zeros(N), DT)
    assert np.all(np.abs(out) <= sup.dq_max + 1e-12)
    np.testing.assert_allclose(out / np.linalg.norm(out), dq / np.linalg.norm(dq))
    res = _check(sup, dq, prev)
    assert LIMIT_SCALED in res.events
    assert np.all(np.abs(res.dq - prev) <= sup.ddq_max * DT + 1e-12)


def test_acceleration_limit_keeps_direction_of_the_change() -> None:
    sup = _sup()
    prev = np.zeros(N)
    dq = np.array([0.4, -0.2, 0.1])
    res = _check(sup, dq, prev)
    step = res.dq - prev
    assert np.all(np.abs(step) <= sup.ddq_max * DT + 1e-12)
    np.testing.assert_allclose(step / np.linalg.norm(step), dq / np.linalg.norm(dq))


def test_position_limit_is_never_stepped_past() -> None:
    sup = _sup()
    q = np.array([1.0 - 1e-4, 0.0, 0.0])
    dq = np.array([0.5, 0.1, 0.0])
    out = sup.limit(dq, dq, q, DT)
    assert q[0] + out[0] * DT <= 1.0 + 1e-12


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_proposal_becomes_a_decelerating_stop(bad: float) -> None:
    sup = _sup()
    prev = np.array([0.5, -1.0, 0.2])
    res = _check(sup, [bad, 0.0, 0.0], prev)
    assert NON_FINITE in res.events and res.stopping
    assert np.all(np.isfinite(res.dq))
    assert np.all(np.abs(res.dq) <= np.abs(prev))
    assert np.all(np.abs(res.dq - prev) <= sup.ddq_max * DT + 1e-12)
    np.testing.assert_allclose(res.dq / np.linalg.norm(res.dq), prev / np.linalg.norm(prev))


def test_law_failure_stale_data_and_intrusion_stop_the_robot() -> None:
    sup = _sup()
    prev = np.array([0.01, 0.0, 0.0])
    assert LAW_FAILURE in _check(sup, [0.1, 0, 0], prev, status=LawStatus.SOLVER_FAILED).events
    res = _check(sup, [0.1, 0, 0], prev, obstacle_age_s=0.2)
    assert STALE_OBSTACLES in res.events and res.stopping
    res = _check(sup, [0.1, 0, 0], prev, min_dist_m=0.01)
    assert PROTECTIVE_STOP in res.events and res.stopping
    # 0.01 rad/s falls to zero in one tick under a 5 rad/s² limit on every joint.
    np.testing.assert_allclose(res.dq, 0.0)


def test_slack_is_reported_but_not_a_stop() -> None:
    res = _check(_sup(), [0.0, 0.0, 0.0], np.zeros(N), slack=0.05)
    assert SLACK_ACTIVE in res.events and not res.stopping


def test_decelerating_stop_reaches_zero_within_the_limit() -> None:
    sup = _sup()
    dq = np.array([1.0, -2.0, 0.5])
    for _ in range(2000):
        nxt = sup.decelerate(dq, DT)
        assert np.all(np.abs(nxt - dq) <= sup.ddq_max * DT + 1e-12)
        dq = nxt
    np.testing.assert_allclose(dq, 0.0)


def test_event_log_merges_consecutive_ticks() -> None:
    log = EventLog()
    for i in range(5):
        log.record(i * DT, {PROTECTIVE_STOP: "x"}, DT)
    log.record(1.0, {PROTECTIVE_STOP: "y"}, DT)
    assert [s["ticks"] for s in log.spans] == [5, 1]
    assert log.counts[PROTECTIVE_STOP] == 6


def test_supervisor_keeps_the_acceleration_limit_when_one_joint_rests_on_its_limit() -> None:
    """Joint 1 on its upper limit, the others moving; the law asks joint 1 for 1e-13 rad/s
    more (a solver tolerance). Clamping joint 1 costs nothing; stopping the others does."""
    q_max = np.array([1.0, 1.0, 1.0])
    sup = Supervisor(-q_max, q_max, np.full(3, 2.0), np.full(3, 4.0), 0.03)
    q = np.array([1.0, 0.0, 0.0])
    dq_prev = np.array([0.0, 0.5, -0.3])
    dq = np.array([1e-13, 0.5, -0.3])
    cmd = sup.check(
        dq, status=LawStatus.OK, slack=0.0, dq_prev=dq_prev, q=q, dt_s=DT, min_dist_m=1.0
    )
    assert np.all(q + cmd.dq * DT <= q_max)
    assert np.all(np.abs(cmd.dq - dq_prev) <= 4.0 * DT + TOL)


def test_supervisor_hold_is_a_decelerating_stop() -> None:
    from controller.laws import LawStatus
    from controller.supervisor import HOLD, Supervisor

    n = 3
    sup = Supervisor(-np.ones(n) * 3, np.ones(n) * 3, np.ones(n) * 2, np.ones(n) * 4, 0.03)
    dq_prev = np.array([1.0, -0.5, 0.2])
    cmd = sup.check(
        np.array([2.0, 2.0, 2.0]),
        status=LawStatus.OK,
        slack=0.0,
        dq_prev=dq_prev,
        q=np.zeros(n),
        dt_s=0.002,
        min_dist_m=1.0,
        hold=True,
    )
    assert cmd.stopping and HOLD in cmd.events
    np.testing.assert_allclose(cmd.dq, dq_prev * (1 - 0.008 / 1.0))
