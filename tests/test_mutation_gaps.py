"""Tests that close the gaps mutation testing found (``make mutation``, setup.cfg [mutmut]).

Each test pins a boundary or a branch that the unit tests left free: exactly at d_s and
exactly at the obstacle timeout, the lower-limit twins of upper-limit branches, the
supervisor's handling of an infeasible filter, the speed-grown influence radius reaching
the damper rows, point-cloud obstacles on a region's endpoint, the row order warm starts
rely on, and the error fields the project's errors name (docs/architecture.md §7).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.laws import LawStatus
from controller.safety_filter import (
    REASON_INFEASIBLE,
    REASON_NON_FINITE,
    REASON_OK,
    FilterParams,
    FilterResult,
)
from controller.supervisor import (
    FILTERED,
    LAW_FAILURE,
    LIMIT_SCALED,
    NON_FINITE,
    PROTECTIVE_STOP,
    SLACK_ACTIVE,
    STALE_OBSTACLES,
    WORLD_UNKNOWN,
    EventLog,
    Supervisor,
    World,
)
from tasks.joint_limits import braking_speed
from tasks.obstacles import ObstacleSet
from tasks.repulsion import RepulsionParams

N = 3
DT = 0.002
V_MAX = np.array([1.0, 2.0, 0.5])
A_MAX = np.array([10.0, 10.0, 5.0])


def _sup(q_min=None, q_max=None, **kw: Any) -> Supervisor:
    return Supervisor(
        q_min_rad=-np.ones(N) if q_min is None else np.asarray(q_min, float),
        q_max_rad=np.ones(N) if q_max is None else np.asarray(q_max, float),
        dq_max_rad_s=V_MAX,
        ddq_max_rad_s2=A_MAX,
        d_safe_m=0.03,
        **kw,
    )


def _check(sup: Supervisor, dq, dq_prev, q=None, dt_s: float = DT, **kw: Any):
    args: dict[str, Any] = dict(status=LawStatus.OK, slack=0.0, min_dist_m=1.0)
    args.update(kw)
    return sup.check(
        np.asarray(dq, float),
        dq_prev=np.asarray(dq_prev, float),
        q=np.zeros(N) if q is None else np.asarray(q, float),
        dt_s=dt_s,
        **args,
    )


# ----------------------------------------------------------------------------- no filter


def test_a_command_inside_every_limit_passes_unchanged_and_silently():
    dq = np.array([0.3, -0.2, 0.1])
    out = _check(_sup(), dq, dq)
    assert out.dq.tolist() == dq.tolist()
    assert out.events == {} and out.stopping is False and out.correction_rad_s == 0.0


def test_speed_exactly_at_the_limit_is_not_scaled():
    dq = V_MAX * np.array([1.0, -1.0, 1.0])
    out = _check(_sup(), dq, dq)
    assert out.dq.tolist() == dq.tolist()
    assert LIMIT_SCALED not in out.events


def test_speed_limit_scales_by_the_worst_joint():
    # Joint 3 (limit 0.5 rad/s) is the only one too fast, at 0.8 rad/s (below 1 rad/s).
    prev = np.array([0.1, 0.0, 0.5])
    out = _check(_sup(), [0.16, 0.0, 0.8], prev)
    np.testing.assert_allclose(out.dq, [0.1, 0.0, 0.5], rtol=0, atol=1e-15)
    assert out.events == {LIMIT_SCALED: "command scaled into joint limits"}


def test_a_joint_resting_on_its_limit_does_not_stop_the_others():
    q = np.array([1.0, 0.0, 0.0])  # joint 1 exactly on q_max, not pushing
    dq = np.array([0.0, 0.3, 0.0])
    out = _check(_sup(), dq, dq, q=q)
    assert out.dq.tolist() == dq.tolist() and LIMIT_SCALED not in out.events


def test_a_real_push_into_a_limit_stops_the_command():
    q = np.array([1.0, 0.0, 0.0])
    dq = np.array([0.5, 0.3, 0.0])
    out = _check(_sup(), dq, dq, q=q)
    assert out.dq.tolist() == [0.0, 0.0, 0.0] and LIMIT_SCALED in out.events


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_braking_bound_towards_either_limit(side):
    room = 0.01
    q = np.array([side * (1.0 - room), 0.0, 0.0])
    dq = np.array([side * 1.0, 0.0, 0.0])
    cap = braking_speed(A_MAX[0], DT, room)
    prev = np.array([side * cap, 0.0, 0.0])
    out = _check(_sup(), dq, prev, q=q)
    np.testing.assert_allclose(out.dq, [side * cap, 0.0, 0.0], rtol=1e-12, atol=0)
    assert LIMIT_SCALED in out.events


def _edge_sup() -> Supervisor:
    # Joint 1's upper limit at 0 makes q_max - q exact for q = 0 and q = -1e-9.
    return _sup(q_max=[0.0, 1.0, 1.0])


@pytest.mark.parametrize("q0", [0.0, -1e-9])
def test_rounding_level_push_into_a_limit_is_dropped_exactly_at_the_tolerance(q0):
    # |dq| dt = 2e-9 * 0.5 = 1e-9 exactly, room 0 or exactly 1e-9: both at the tolerance.
    dt = 0.5
    dq = np.array([2e-9, 0.3, 1e-10])
    out = _check(_edge_sup(), dq, dq, q=[q0, 0.0, 0.0], dt_s=dt)
    assert out.dq.tolist() == [0.0, 0.3, 1e-10]
    assert LIMIT_SCALED not in out.events


def test_rounding_level_drop_uses_the_distance_travelled_in_one_tick():
    # |dq| dt = 7.5e-10 <= 1e-9 although |dq| / dt = 3e-9 is not.
    dq = np.array([1.5e-9, 0.3, 0.0])
    out = _check(_edge_sup(), dq, dq, q=[0.0, 0.0, 0.0], dt_s=0.5)
    assert out.dq.tolist() == [0.0, 0.3, 0.0]


def test_acceleration_limit_scales_the_change_from_a_moving_start():
    a_dt = A_MAX[1] * DT
    prev = np.array([0.4, 0.0, 0.0])
    out = _check(_sup(), [0.4, 25.0 * a_dt, 0.0], prev)
    np.testing.assert_allclose(out.dq, [0.4, a_dt, 0.0], rtol=1e-12, atol=1e-15)
    assert LIMIT_SCALED in out.events


def test_acceleration_exactly_at_the_limit_and_just_above_it():
    a_dt = A_MAX[0] * DT
    exact = _check(_sup(), [a_dt, 0.0, 0.0], np.zeros(N))
    assert exact.dq.tolist() == [a_dt, 0.0, 0.0] and LIMIT_SCALED not in exact.events
    above = _check(_sup(), [1.5 * a_dt, 0.0, 0.0], np.zeros(N))
    np.testing.assert_allclose(above.dq, [a_dt, 0.0, 0.0], rtol=1e-12)
    assert LIMIT_SCALED in above.events


def test_a_previous_command_beyond_the_speed_limit_gives_way_to_the_speed_limit():
    # Joint 3: limit 0.5 rad/s, previous command 0.8: one acceleration step (0.01) is not
    # enough, the speed limit wins.
    prev = np.array([0.0, 0.0, 0.8])
    out = _check(_sup(), prev, prev)
    np.testing.assert_allclose(out.dq, [0.0, 0.0, 0.5], rtol=1e-12)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_never_step_past_either_position_limit(side):
    # Fast towards the limit 1 mm away: the acceleration limit keeps the command fast, so the
    # last guard scales it to land exactly on the limit.
    q = np.array([side * 0.999, 0.0, 0.0])
    prev = np.array([side * 1.0, 0.0, 0.0])
    out = _check(_sup(), prev, prev, q=q)
    assert abs(q[0] + out.dq[0] * DT - side * 1.0) < 1e-12
    assert 0.0 < side * out.dq[0] < 0.98
    assert LIMIT_SCALED in out.events


# ----------------------------------------------------------------------------- check


def test_exactly_at_d_s_is_not_a_protective_stop():
    dq = np.array([0.1, 0.0, 0.0])
    at = _check(_sup(), dq, dq, min_dist_m=0.03)
    assert PROTECTIVE_STOP not in at.events and at.dq.tolist() == dq.tolist()
    below = _check(_sup(), dq, dq, min_dist_m=0.0299)
    assert below.events[PROTECTIVE_STOP] == "region at 29.9 mm < d_s" and below.stopping


def test_exactly_at_the_obstacle_timeout_is_not_stale():
    dq = np.array([0.1, 0.0, 0.0])
    at = _check(_sup(obstacle_timeout_s=0.05), dq, dq, obstacle_age_s=0.05)
    assert at.events == {} and at.stopping is False
    late = _check(_sup(obstacle_timeout_s=0.05), dq, dq, obstacle_age_s=0.0501)
    assert late.events == {STALE_OBSTACLES: "obstacle data 50 ms old"} and late.stopping


def test_slack_exactly_at_the_tolerance_is_not_reported():
    dq = np.array([0.1, 0.0, 0.0])
    assert SLACK_ACTIVE not in _check(_sup(), dq, dq, slack=1e-6).events
    out = _check(_sup(), dq, dq, slack=2.5e-3)
    assert out.events[SLACK_ACTIVE] == "damper slack 0.0025 m/s" and not out.stopping


def test_failure_events_name_their_cause():
    sup, prev = _sup(), np.array([0.5, 0.0, 0.0])
    failed = _check(sup, [0.0, 0.0, 0.0], prev, status=LawStatus.SOLVER_FAILED, detail="")
    assert failed.events == {LAW_FAILURE: LawStatus.SOLVER_FAILED.value} and failed.stopping
    detailed = _check(sup, [0.0, 0.0, 0.0], prev, status=LawStatus.SOLVER_FAILED, detail="x")
    assert detailed.events == {LAW_FAILURE: "x"}
    nan = _check(sup, [np.nan, 0.0, 0.0], prev)
    assert nan.events == {NON_FINITE: "law returned a non-finite joint velocity"}
    unknown = _check(sup, [0.1, 0.0, 0.0], prev, min_dist_m=float("nan"))
    assert unknown.events == {WORLD_UNKNOWN: "non-finite region-obstacle distance"}
    for out in (failed, nan, unknown):
        np.testing.assert_allclose(out.dq, sup.decelerate(prev, DT))
        assert out.stopping is True


def test_world_unknown_alone_stops_the_arm():
    prev = np.array([0.5, 0.0, 0.0])
    out = _check(_sup(), [0.5, 0.0, 0.0], prev, min_dist_m=float("nan"))
    assert out.stopping is True
    assert np.abs(out.dq).max() < 0.5


def test_scaled_command_is_not_a_stop():
    out = _check(_sup(), [2.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert out.stopping is False and out.dq.tolist() == [1.0, 0.0, 0.0]


# ----------------------------------------------------------------------------- with a filter


@dataclass
class StubFilter:
    """Returns a fixed result and records what the supervisor passed it."""

    result: FilterResult
    calls: list[dict[str, Any]] = field(default_factory=list)

    def apply(self, dq_law: np.ndarray, **kw: Any) -> FilterResult:
        self.calls.append({"dq_law": dq_law, **kw})
        return self.result


def _world(obstacles: ObstacleSet | None = None, distances=None, mode: str = "full") -> World:
    obs = ObstacleSet.empty() if obstacles is None else obstacles
    return World(distances, obs, mode, None)  # type: ignore[arg-type]


def _filtered(result: FilterResult, world: World | None = None, **kw: Any):
    stub = StubFilter(result)
    sup = _sup(safety_filter=stub, repulsion=RepulsionParams())
    prev = np.array([0.5, 0.0, 0.0])
    out = _check(sup, [0.5, 0.1, 0.0], prev, world=world or _world(), **kw)
    return out, stub, sup, prev


def test_a_filter_needs_repulsion_parameters():
    stub = StubFilter(FilterResult(np.zeros(N), True, False, 0.0, 0, REASON_OK))
    with pytest.raises(ConfigError) as info:
        _sup(safety_filter=stub)
    assert info.value.field == "supervisor.repulsion"
    assert info.value.value is None and info.value.valid == "RepulsionParams with a filter"


@pytest.mark.parametrize(
    ("reason", "kind"), [(REASON_INFEASIBLE, PROTECTIVE_STOP), (REASON_NON_FINITE, WORLD_UNKNOWN)]
)
def test_an_infeasible_filter_makes_the_decelerating_stop(reason, kind):
    fallback = np.array([9.0, 9.0, 9.0])  # never sent: the supervisor decelerates instead
    out, _, sup, prev = _filtered(FilterResult(fallback, False, True, np.inf, 2, reason))
    assert out.events == {kind: f"safety filter: {reason}"}
    assert out.stopping is True
    np.testing.assert_allclose(out.dq, sup.decelerate(prev, DT))
    assert np.isfinite(out.dq).all() and np.abs(out.dq).max() < 0.5


def test_a_filter_correction_is_sent_and_reported():
    dq = np.array([0.45, 0.05, 0.0])
    out, stub, _, _ = _filtered(FilterResult(dq, True, True, 0.05, 1, REASON_OK))
    assert out.dq is dq or out.dq.tolist() == dq.tolist()
    assert out.events == {FILTERED: "command corrected by 0.05 rad/s"}
    assert out.stopping is False and out.correction_rad_s == 0.05
    assert stub.calls[0]["mode"] == "full" and stub.calls[0]["dt_s"] == DT


def test_the_filter_reads_the_world_and_the_speed_grown_radius():
    from tasks.geometry import region_distances

    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.5]])
    obs = ObstacleSet(
        position_m=np.array([[0.2, 0.0, 0.25]]),
        velocity_m_s=np.array([[-1.0, 0.0, 0.0]]),  # straight at the segment
        radius_m=np.array([0.02]),
        ids=("hand",),
    )
    distances = region_distances(a, b, np.array([0.05]), obs)
    world = _world(obs, distances, mode="reduced")
    out, stub, _, _ = _filtered(
        FilterResult(np.zeros(N), True, False, 0.0, 1, REASON_OK), world=world
    )
    call = stub.calls[0]
    assert call["distances"] is distances and call["obstacles"] is obs
    assert call["mode"] == "reduced"
    params = RepulsionParams()
    # 1 m/s straight in: r_0 + T_react * 1 = 0.45, clipped to r_max = 0.30.
    np.testing.assert_allclose(call["r_eff_m"], [[params.r_max_m]])
    assert out.events == {}


def test_without_obstacles_the_filter_gets_no_radius():
    out, stub, _, _ = _filtered(FilterResult(np.zeros(N), True, False, 0.0, 0, REASON_OK))
    assert stub.calls[0]["r_eff_m"] is None and stub.calls[0]["distances"] is None
    assert out.events == {}


# ----------------------------------------------------------------------------- EventLog


def test_event_spans_merge_up_to_one_and_a_half_ticks_apart():
    log = EventLog()
    log.record(0.0, {PROTECTIVE_STOP: "a"}, DT)
    log.record(1.5 * DT, {PROTECTIVE_STOP: "b"}, DT)  # exactly 1.5 ticks: same span
    log.record(3.5 * DT, {PROTECTIVE_STOP: "c"}, DT)  # 2 ticks later: a new span
    assert log.spans == [
        {"kind": PROTECTIVE_STOP, "t_start_s": 0.0, "t_end_s": 1.5 * DT, "ticks": 2, "detail": "a"},
        {
            "kind": PROTECTIVE_STOP,
            "t_start_s": 3.5 * DT,
            "t_end_s": 3.5 * DT,
            "ticks": 1,
            "detail": "c",
        },
    ]
    assert log.counts == {PROTECTIVE_STOP: 3}


# ----------------------------------------------------------------------------- filter params


_PARAM_EDGES = [
    ("xi_m_s", 0.0, "> 0"),
    ("d_safe_m", -1e-3, ">= 0"),
    ("margin_m", -1e-3, ">= 0"),
    ("k_o", -1.0, ">= 0"),
    ("w_position", -1.0, ">= 0"),
    ("w_orientation", -1.0, ">= 0"),
    ("mu", 0.0, "> 0"),
    ("tol", 0.0, "> 0"),
    ("max_rows", -1, "an integer >= 0"),
    ("iter_limit", 0, "an integer >= 1"),
    ("xi_m_s", float("inf"), "> 0"),
]


@pytest.mark.parametrize(("name", "value", "valid"), _PARAM_EDGES)
def test_filter_params_refuse_naming_the_field_and_the_allowed_values(name, value, valid):
    with pytest.raises(ConfigError) as info:
        FilterParams(**{name: value})
    assert info.value.field == f"filter.{name}"
    assert info.value.value == value
    assert info.value.valid == valid


def test_filter_params_accept_their_boundaries():
    p = FilterParams(
        d_safe_m=0.0, margin_m=0.0, k_o=0.0, w_position=0.0, w_orientation=0.0, max_rows=0
    )
    assert p.d_margin_m == 0.0
    FilterParams(iter_limit=1, tol=1e-9, accept_tol=1e-9, primal_tol=1e-9)
    with pytest.raises(ConfigError) as info:
        FilterParams(tol=1e-9, accept_tol=0.9e-9)
    assert info.value.field == "filter.accept_tol" and info.value.valid == ">= tol = 1e-09"
    with pytest.raises(ConfigError) as info:
        FilterParams(primal_tol=0.0)
    assert info.value.field == "filter.primal_tol" and info.value.valid == "in (0, tol = 1e-09]"
