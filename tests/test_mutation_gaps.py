"""Tests that close the gaps mutation testing found (``make mutation``, setup.cfg [mutmut]).

Each test pins a boundary or a branch that the unit tests left free: exactly at d_s and
exactly at the obstacle timeout, the lower-limit twins of upper-limit branches, the
supervisor's handling of an infeasible filter, the speed-grown influence radius reaching
the damper rows, point-cloud obstacles on a region's endpoint, the row order warm starts
rely on, and the error fields the project's errors name (docs/architecture.md §7).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

import controller.safety_filter as safety_filter_module
from controller.errors import ConfigError
from controller.laws import LawStatus
from controller.safety_filter import (
    REASON_INACCURATE,
    REASON_INFEASIBLE,
    REASON_NON_FINITE,
    REASON_OK,
    REASON_SOLVER,
    FilterParams,
    FilterResult,
    SafetyFilter,
    build_filter_problem,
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
from robots.errors import InputError
from tasks.geometry import CLOUD_PAIRS, RegionDistances, region_distances, segment_point_closest
from tasks.joint_limits import JointLimits, braking_speed
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample
from tasks.repulsion import RepulsionParams, activation, closest_repulsion, influence_radius
from tasks.velocity_damper import DamperParams, velocity_damper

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


def test_check_law_passes_the_detail_the_world_and_no_age():
    from controller.laws import LawOutput

    stub = StubFilter(FilterResult(np.zeros(N), True, False, 0.0, 0, REASON_OK))
    sup = _sup(safety_filter=stub, repulsion=RepulsionParams())
    kw = dict(dq_prev=np.zeros(N), q=np.zeros(N), dt_s=DT, min_dist_m=1.0)
    failed = LawOutput(np.zeros(N), status=LawStatus.SOLVER_FAILED, detail="hqp/daqp: primal")
    assert sup.check_law(failed, **kw).events == {LAW_FAILURE: "hqp/daqp: primal"}
    world = _world()
    out = sup.check_law(LawOutput(np.full(N, 0.01)), world=world, **kw)
    assert out.events == {} and len(stub.calls) == 1  # filtered, and not stale by default


# ----------------------------------------------------------------------------- safety filter


Q_UR5 = np.deg2rad([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])


def _ur5(robot_factory, **kw: Any):
    robot = robot_factory("ur5", None)
    robot.update(Q_UR5)
    limits = JointLimits(
        robot.q_min_rad, robot.q_max_rad, robot.dq_max_rad_s, robot.ddq_max_rad_s2, DT, 0.5
    )
    return robot, limits, SafetyFilter(robot, FilterParams(**kw), limits)


def _hold_reference(robot) -> ReferenceSample:
    T = robot.T_world_tool()
    return ReferenceSample(T[:3, 3].copy(), T[:3, :3].copy(), np.zeros(3), np.zeros(3))


def _apply(flt: SafetyFilter, dq_law, prev, **kw: Any):
    args: dict[str, Any] = dict(distances=None, obstacles=None, r_eff_m=None)
    args.update(kw)
    return flt.apply(np.asarray(dq_law, float), q=Q_UR5, dq_prev=prev, dt_s=DT, **args)


def test_filter_fast_path_holds_exactly_at_the_tolerance(robot_factory):
    _, limits, flt = _ur5(robot_factory)
    prev = np.full(6, 0.1)
    bounds = limits.velocity_bounds(Q_UR5, prev)
    tol = flt.params.tol
    for dq_law in (bounds.lower - tol, bounds.upper + tol, bounds.lower, bounds.upper):
        res = _apply(flt, dq_law, prev)
        assert res.dq.tolist() == dq_law.tolist()
        assert res.intervened is False and res.feasible is True
        assert (res.reason, res.n_rows, res.correction_rad_s) == (REASON_OK, 0, 0.0)
    res = _apply(flt, bounds.upper + 3 * tol, prev)
    assert res.intervened is True and res.reason == REASON_OK


def _too_fast(robot):
    """An obstacle 1 mm outside the tool region's d_s, coming at 2 m/s."""
    a, b = robot.region_segments()
    k = len(robot.region_names) - 1
    centre = b[k] + np.array([-1.0, 0.0, 0.0]) * (robot.region_radius_m[k] + 0.04 + 0.032)
    obs = ObstacleSet(
        position_m=centre[None, :],
        velocity_m_s=np.array([[2.0, 0.0, 0.0]]),
        radius_m=np.array([0.04]),
        ids=("fast",),
    )
    return obs, region_distances(a, b, robot.region_radius_m, obs)


def test_infeasible_filter_reports_every_field_and_the_nearest_box_point(robot_factory):
    robot, limits, flt = _ur5(robot_factory)
    prev = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # window [0.492, 0.508] on joint 1
    obs, distances = _too_fast(robot)
    res = _apply(flt, prev, prev, distances=distances, obstacles=obs, r_eff_m=0.3)
    bounds = limits.velocity_bounds(Q_UR5, prev)
    assert res.feasible is False and res.intervened is True and res.reason == REASON_INFEASIBLE
    assert res.correction_rad_s == np.inf and res.n_rows >= 1
    assert res.dq.tolist() == np.clip(0.0, bounds.lower, bounds.upper).tolist()
    assert res.dq[0] > 0.49


def test_non_finite_inputs_give_the_box_point_or_zeros(robot_factory):
    _, limits, flt = _ur5(robot_factory)
    prev = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    bounds = limits.velocity_bounds(Q_UR5, prev)
    nan_law = np.full(6, np.nan)
    res = _apply(flt, nan_law, prev)
    assert (res.feasible, res.intervened, res.n_rows) == (False, True, 0)
    assert res.correction_rad_s == np.inf and res.reason == REASON_NON_FINITE
    assert res.dq.tolist() == np.clip(0.0, bounds.lower, bounds.upper).tolist()
    for dt in (0.0, float("nan")):
        res = flt.apply(
            nan_law, q=Q_UR5, dq_prev=prev, dt_s=dt, distances=None, obstacles=None, r_eff_m=None
        )
        assert res.dq.tolist() == [0.0] * 6 and res.reason == REASON_NON_FINITE
    bad_q = Q_UR5.copy()
    bad_q[2] = np.inf
    res = flt.apply(
        prev, q=bad_q, dq_prev=prev, dt_s=DT, distances=None, obstacles=None, r_eff_m=None
    )
    assert res.dq.tolist() == [0.0] * 6 and res.feasible is False


def test_filter_refuses_an_unknown_mode(robot_factory):
    _, _, flt = _ur5(robot_factory)
    with pytest.raises(ConfigError) as info:
        _apply(flt, np.zeros(6), np.zeros(6), mode="sideways")
    assert (info.value.field, info.value.value) == ("filter.mode", "sideways")
    assert info.value.valid == "'full' or 'reduced'"


def test_filter_rebuilds_its_limits_for_another_period(robot_factory):
    _, _, flt = _ur5(robot_factory)
    a_dt = 4.0 * 0.004
    dq_law = np.array([0.9 * a_dt, 0.0, 0.0, 0.0, 0.0, 0.0])  # beyond 0.008, within 0.016
    res = flt.apply(
        dq_law,
        q=Q_UR5,
        dq_prev=np.zeros(6),
        dt_s=0.004,
        distances=None,
        obstacles=None,
        r_eff_m=None,
    )
    assert res.intervened is False and flt.limits.dt_s == 0.004
    res = _apply(flt, dq_law, np.zeros(6))
    assert res.intervened is True and flt.limits.dt_s == DT


def test_filter_solution_is_the_weighted_closest_point_of_the_box(robot_factory):
    import qpsolvers

    robot, limits, flt = _ur5(robot_factory)
    prev = np.zeros(6)
    dq_law = np.array([0.05, -0.03, 0.02, 0.0, 0.01, -0.04])  # beyond the 0.008 window
    res = _apply(flt, dq_law, prev)
    bounds = limits.velocity_bounds(Q_UR5, prev)
    J = robot.tool_jacobian()
    W = np.diag([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
    P = 2.0 * ((W @ J).T @ (W @ J) + 1e-3 * np.eye(6))
    x = qpsolvers.solve_qp(P, -P @ dq_law, lb=bounds.lower, ub=bounds.upper, solver="daqp")
    np.testing.assert_allclose(res.dq, x, atol=1e-9)
    assert res.reason == REASON_OK and res.correction_rad_s == pytest.approx(
        np.abs(x - dq_law).max()
    )


class _FakeDaqp:
    """Stands in for daqp.solve: records its arguments, returns a chosen answer."""

    def __init__(self, x: np.ndarray | None, exitflag: int) -> None:
        self.x, self.exitflag, self.calls = x, exitflag, []

    def __call__(self, H, f, C, bupper, blower, sense, **kw):
        self.calls.append(
            {
                "C": C.copy(),
                "bupper": bupper.copy(),
                "blower": blower.copy(),
                "sense": sense.copy(),
                "kw": kw,
            }
        )
        # The filter's variables are [q̇ (n); slack]: a chosen q̇ gets a zero slack.
        x = np.zeros(H.shape[0])
        if self.x is not None:
            x[: len(self.x)] = self.x
        return x, 0.0, self.exitflag, {}


def test_reduced_mode_passes_the_lock_as_equalities_and_resets_them(robot_factory, monkeypatch):
    robot, _, flt = _ur5(robot_factory)
    ref = _hold_reference(robot)
    spin = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])  # turns the tool: breaks the lock
    fake = _FakeDaqp(None, 1)
    monkeypatch.setattr(safety_filter_module.daqp, "solve", fake)
    res = _apply(flt, spin, np.zeros(6), mode="reduced", reference=ref)
    call = fake.calls[0]
    n = 6
    # Variables [q̇ (n); slack], then the lock rows as equalities.
    assert call["sense"].tolist() == [0] * (n + 1) + [5] * 3
    np.testing.assert_array_equal(call["blower"][n + 1 :], call["bupper"][n + 1 :])
    assert call["kw"] == {"primal_tol": flt.params.primal_tol, "iter_limit": flt.params.iter_limit}
    assert np.all(flt._blower[n + 1 :] == -1e30)
    assert res.feasible is True and res.reason == REASON_OK  # x = 0 holds the lock


def test_a_solution_breaking_the_lock_is_inaccurate(robot_factory, monkeypatch):
    robot, limits, flt = _ur5(robot_factory)
    prev = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    spin = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.005])
    monkeypatch.setattr(safety_filter_module.daqp, "solve", _FakeDaqp(spin, 1))
    res = _apply(flt, spin + 1.0, prev, mode="reduced", reference=_hold_reference(robot))
    bounds = limits.velocity_bounds(Q_UR5, prev)
    assert (res.feasible, res.intervened, res.reason) == (False, True, REASON_INACCURATE)
    assert res.correction_rad_s == np.inf and res.n_rows == 0
    assert res.dq.tolist() == np.clip(0.0, bounds.lower, bounds.upper).tolist()


def test_a_solver_stop_that_is_not_infeasibility_is_a_solver_failure(robot_factory, monkeypatch):
    _, _, flt = _ur5(robot_factory)
    monkeypatch.setattr(safety_filter_module.daqp, "solve", _FakeDaqp(None, -3))
    res = _apply(flt, np.full(6, 1.0), np.zeros(6))
    assert (res.feasible, res.intervened, res.reason) == (False, True, REASON_SOLVER)
    assert res.correction_rad_s == np.inf and res.dq.tolist() == [0.0] * 6


def test_built_problem_carries_the_lock_and_the_box(robot_factory):
    robot, limits, _ = _ur5(robot_factory)
    prev = np.zeros(6)
    ref = _hold_reference(robot)
    ref = ReferenceSample(ref.p_m, ref.R, ref.v_m_s, np.array([0.0, 0.0, 0.2]))
    prob = build_filter_problem(
        robot,
        FilterParams(),
        limits,
        np.zeros(6),
        q=Q_UR5,
        dq_prev=prev,
        dt_s=DT,
        distances=None,
        obstacles=None,
        r_eff_m=None,
        mode="reduced",
        reference=ref,
    )
    J = robot.tool_jacobian()
    np.testing.assert_allclose(prob.A[:, :-1], J[3:], atol=1e-12)
    np.testing.assert_array_equal(prob.A[:, -1], 0.0)  # the slack is not in the lock
    np.testing.assert_allclose(prob.b, [0.0, 0.0, 0.2], atol=1e-12)
    bounds = limits.velocity_bounds(Q_UR5, prev)
    assert prob.lb[:-1].tolist() == bounds.lower.tolist()
    assert prob.ub[:-1].tolist() == bounds.upper.tolist()
    assert prob.lb[-1] == 0.0 and prob.ub[-1] == 0.0  # no damper row: no slack
    full = build_filter_problem(
        robot,
        FilterParams(),
        limits,
        np.zeros(6),
        q=Q_UR5,
        dq_prev=prev,
        dt_s=DT,
        distances=None,
        obstacles=None,
        r_eff_m=None,
    )
    assert full.A is None and full.b is None
    with pytest.raises(safety_filter_module.FilterInputError, match="non-finite input"):
        build_filter_problem(
            robot,
            FilterParams(),
            limits,
            np.full(6, np.nan),
            q=Q_UR5,
            dq_prev=prev,
            dt_s=DT,
            distances=None,
            obstacles=None,
            r_eff_m=None,
        )


# ----------------------------------------------------------------------------- tasks


def _spheres(centres, radii, velocities=None) -> ObstacleSet:
    centres = np.asarray(centres, float)
    m = centres.shape[0]
    return ObstacleSet(
        position_m=centres,
        velocity_m_s=np.zeros((m, 3)) if velocities is None else np.asarray(velocities, float),
        radius_m=np.asarray(radii, float),
        ids=tuple(f"o{j}" for j in range(m)),
    )


def _strict_jacobians(n: int = 4):
    """A Jacobian function that refuses mismatched k and t, like a real robot's would."""

    def jac(k: np.ndarray, t: np.ndarray) -> np.ndarray:
        if k.shape != t.shape:
            raise InputError(f"k {k.shape} and t {t.shape} differ")
        out = np.zeros((k.size, 3, n))
        out[:, 0, 0] = 1.0
        return out

    return jac


def _point_region_distances(obs: ObstacleSet) -> RegionDistances:
    a = np.zeros((1, 3))
    return region_distances(a, a.copy(), np.array([0.05]), obs)


def test_damper_pair_exactly_at_its_influence_radius_has_no_row():
    obs = _spheres([[0.25, 0.0, 0.0]], [0.05])
    d = _point_region_distances(obs)
    r = float(d.dist_m[0, 0])
    rows = velocity_damper(d, obs, _strict_jacobians(), DamperParams(r_eff_m=r))
    assert rows.n_active == 0
    rows = velocity_damper(d, obs, _strict_jacobians(), DamperParams(r_eff_m=r + 1e-12))
    assert rows.n_active == 1


def test_damper_takes_a_0d_array_radius_and_refuses_a_flat_one():
    obs = _spheres([[0.2, 0.0, 0.0]], [0.05])
    d = _point_region_distances(obs)
    rows = velocity_damper(d, obs, _strict_jacobians(), DamperParams(), r_eff_m=np.array(0.2))
    assert rows.n_active == 1 and rows.r_eff_m.tolist() == [0.2]
    with pytest.raises(InputError, match=r"r_eff_m must be a scalar or shape \(1, 1\)"):
        velocity_damper(d, obs, _strict_jacobians(), DamperParams(), r_eff_m=np.array([0.2]))
    with pytest.raises(InputError, match="2 obstacles but distances has 1 columns"):
        velocity_damper(
            d, _spheres(np.zeros((2, 3)), [0.0, 0.0]), _strict_jacobians(), DamperParams()
        )


def test_damper_speed_grown_radius_reaches_the_rows():
    # Still, the pair at d = 0.2 is outside r_0 = 0.15; coming at 0.5 m/s its radius grows to
    # 0.15 + 0.3 * 0.5 = 0.30 and the row appears, with that radius in its right side.
    still = _spheres([[0.3, 0.0, 0.0]], [0.05])
    moving = _spheres([[0.3, 0.0, 0.0]], [0.05], [[-0.5, 0.0, 0.0]])
    params = RepulsionParams()
    for obs, expect in ((still, 0), (moving, 1)):
        d = _point_region_distances(obs)
        r = influence_radius(d, obs, params)
        rows = velocity_damper(d, obs, _strict_jacobians(), DamperParams(), r_eff_m=r)
        assert rows.n_active == expect
    np.testing.assert_allclose(rows.r_eff_m, [0.30])
    xi, d_s = 0.5, 0.03
    np.testing.assert_allclose(rows.constraint.h, [xi * (0.2 - d_s) / (0.30 - d_s) - 0.5])


def _row_cloud():
    # Five obstacles on the x axis, listed farthest first: distances 0.09 ... 0.05.
    xs = np.array([0.19, 0.18, 0.17, 0.16, 0.15])
    return _spheres(np.stack([xs, np.zeros(5), np.zeros(5)], axis=1), np.full(5, 0.05))


@pytest.mark.parametrize(("cap", "kept"), [(0, []), (1, [4]), (2, [3, 4]), (3, [2, 3, 4])])
def test_damper_cap_keeps_the_closest_rows_in_pair_order(cap, kept):
    obs = _row_cloud()
    d = _point_region_distances(obs)
    rows = velocity_damper(d, obs, _strict_jacobians(), DamperParams(max_rows=cap))
    assert rows.pairs[:, 1].tolist() == kept  # ascending pair index: stable for warm starts
    assert rows.constraint.G.shape == (len(kept), 4)
    padded = velocity_damper(d, obs, _strict_jacobians(), DamperParams(max_rows=cap, pad=True))
    assert padded.constraint.G.shape == (cap, 4) and padded.n_active == len(kept)


def test_damper_without_rows_learns_n_from_an_empty_call():
    obs = _spheres([[5.0, 0.0, 0.0]], [0.05])
    rows = velocity_damper(_point_region_distances(obs), obs, _strict_jacobians(7), DamperParams())
    assert rows.constraint.G.shape == (0, 7) and rows.n_active == 0


def test_damper_params_edges_name_the_field():
    DamperParams(max_rows=0)
    with pytest.raises(
        InputError, match=re.escape("DamperParams.r_eff_m: must be > d_safe_m + margin_m = 0.03")
    ):
        DamperParams(r_eff_m=0.03)
    with pytest.raises(
        InputError, match=re.escape("DamperParams.d_safe_m: must be >= 0, got -0.01")
    ):
        DamperParams(d_safe_m=-0.01)
    with pytest.raises(
        InputError, match=r"^DamperParams.pad: padding needs max_rows \(got None\)$"
    ):
        DamperParams(pad=True)


def test_repulsion_params_edges_name_the_field():
    RepulsionParams(v_rep_m_s=0.0, d_crit_m=0.0, t_react_s=0.0)
    with pytest.raises(
        InputError, match=re.escape("RepulsionParams.r0_m: must be > d_crit_m = 0.06")
    ):
        RepulsionParams(r0_m=0.06)
    with pytest.raises(
        InputError, match=re.escape("RepulsionParams.d_crit_m: must be >= 0, got -0.01")
    ):
        RepulsionParams(d_crit_m=-0.01)
    with pytest.raises(InputError, match="activation: r_eff_m must be > d_crit_m"):
        activation(0.1, 0.06, 0.06)


def test_closest_repulsion_boundaries_and_a_given_radius():
    obs = _spheres([[0.3, 0.0, 0.0]], [0.05])  # d = 0.2, still: r_0 = 0.15 leaves it inactive
    d = _point_region_distances(obs)
    jac = _strict_jacobians()

    def jac1(k, t):
        return jac(np.array([k]), np.array([t]))[0]

    params = RepulsionParams()
    assert closest_repulsion(d, obs, jac1, params) is None
    given = np.full((1, 1), 0.25)
    rep = closest_repulsion(d, obs, jac1, params, r_eff_m=given)
    assert rep is not None and rep.r_eff_m == 0.25 and 0.0 < rep.activation < 1.0
    at_edge = np.full((1, 1), float(d.dist_m[0, 0]))  # s exactly 1: activation 0 -> None
    assert closest_repulsion(d, obs, jac1, params, r_eff_m=at_edge) is None
    with pytest.raises(InputError, match="2 obstacles but distances has 1 columns"):
        closest_repulsion(d, _spheres(np.zeros((2, 3)), [0.0, 0.0]), jac1, params)
    ls = rep.least_squares()
    np.testing.assert_array_equal(ls.A, rep.jacobian)
    np.testing.assert_array_equal(ls.b, rep.velocity_m_s)
    obj = rep.objective()
    np.testing.assert_allclose(obj.H, rep.least_squares().objective().H)


def test_segment_closest_point_is_clipped_at_both_ends():
    a, b = np.zeros(3), np.array([1.0, 0.0, 0.0])
    t, p = segment_point_closest(a, b, np.array([2.5, 1.0, 0.0]))
    assert float(t) == 1.0 and p.tolist() == [1.0, 0.0, 0.0]
    t, p = segment_point_closest(a, b, np.array([-2.0, 1.0, 0.0]))
    assert float(t) == 0.0 and p.tolist() == [0.0, 0.0, 0.0]


def test_cloud_points_exactly_on_region_endpoints_and_axes_are_finite():
    rng = np.random.default_rng(7)
    k = 7
    a = rng.uniform(-0.5, 0.5, (k, 3))
    b = a + rng.uniform(-0.3, 0.3, (k, 3))
    radius = np.full(k, 0.06)
    ts = np.linspace(0.0, 1.0, 51)
    on_axis = (a[:, None, :] + ts[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
    pts = np.concatenate([a, b, on_axis])
    pts = np.concatenate([pts, rng.uniform(-1.0, 1.0, (CLOUD_PAIRS // k, 3))])
    obs = _spheres(pts, np.zeros(len(pts)))
    assert k * len(pts) > CLOUD_PAIRS
    cloud = region_distances(a, b, radius, obs)
    assert np.isfinite(cloud.dist_m).all()
    # Each point on region i's axis is at surface distance -r from it, to rounding.
    own = np.concatenate([np.arange(k), np.arange(k), np.repeat(np.arange(k), ts.size)])
    on = cloud.dist_m[own, np.arange(own.size)]
    np.testing.assert_allclose(on, -0.06, atol=1e-7)
    # The gathered points and normals of a few pairs are those of the dense computation.
    kk, jj = np.array([0, 3, 6]), np.array([2 * k + 5, 100, len(pts) - 1])
    dense = region_distances(a[kk], b[kk], radius[kk], _spheres(pts[jj], np.zeros(3)))
    np.testing.assert_allclose(cloud.pair_points(kk, jj), dense.p_robot_m[[0, 1, 2], [0, 1, 2]])


def test_region_distances_gather_pairs_from_plain_arrays():
    d = np.array([[0.1, 0.2]])
    p = np.arange(6.0).reshape(1, 2, 3)
    nrm = np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    rd = RegionDistances(d, np.zeros((1, 2)), p, nrm)
    assert rd.pair_points(np.array([0]), np.array([1])).tolist() == [[3.0, 4.0, 5.0]]
    assert rd.pair_normals(np.array([0, 0]), np.array([1, 0])).tolist() == [
        [0.0, 1.0, 0.0],
        [1.0, 0.0, 0.0],
    ]


# ----------------------------------------------------------------------------- filter rows


def _close_cloud(robot, count: int, gap_m: float = 0.1):
    """``count`` still obstacles beside the tool region at distances gap, gap + 1 cm, ..."""
    a, b = robot.region_segments()
    k = len(robot.region_names) - 1
    mid = 0.5 * (a[k] + b[k])
    r = robot.region_radius_m[k]
    centres = [
        mid + np.array([-(r + gap_m + 0.01 * (count - 1 - j)), 0.0, 0.0]) for j in range(count)
    ]
    obs = _spheres(centres, np.zeros(count))
    return obs, region_distances(a, b, robot.region_radius_m, obs)


@pytest.mark.parametrize("cap", [0, 1, 2])
def test_filter_row_cap_keeps_the_closest_pairs_in_pair_order(robot_factory, cap):
    robot, limits, _ = _ur5(robot_factory)
    obs, distances = _close_cloud(robot, 4)  # obstacle 3 closest, then 2, 1, 0
    prob = build_filter_problem(
        robot,
        FilterParams(max_rows=cap),
        limits,
        np.zeros(6),
        q=Q_UR5,
        dq_prev=np.zeros(6),
        dt_s=DT,
        distances=distances,
        obstacles=obs,
        r_eff_m=0.3,
    )
    full = build_filter_problem(
        robot,
        FilterParams(),
        limits,
        np.zeros(6),
        q=Q_UR5,
        dq_prev=np.zeros(6),
        dt_s=DT,
        distances=distances,
        obstacles=obs,
        r_eff_m=0.3,
    )
    dist = distances.dist_m.ravel()
    close = np.flatnonzero(dist < 0.3)
    kept = np.sort(close[np.argsort(dist[close], kind="stable")[:cap]])  # closest, pair order
    d_m = FilterParams().d_margin_m
    assert prob.G.shape[0] == cap and full.G.shape[0] == close.size > 2
    np.testing.assert_allclose(prob.h, 0.5 * (dist[kept] - d_m) / (0.3 - d_m), rtol=1e-12)


def test_filter_radius_and_reference_errors_name_the_field(robot_factory):
    robot, _, flt = _ur5(robot_factory)
    obs, distances = _close_cloud(robot, 1, gap_m=0.02)  # inside d_s + margin: a row
    kw = dict(distances=distances, obstacles=obs)
    d_m = flt.params.d_margin_m
    for r_eff in (d_m, np.full(distances.dist_m.shape, d_m)):
        with pytest.raises(ConfigError) as info:
            _apply(flt, np.zeros(6), np.zeros(6), r_eff_m=r_eff, **kw)
        assert (info.value.field, info.value.value) == ("filter.r_eff_m", pytest.approx(d_m))
        assert info.value.valid == f"> d_s + margin = {d_m} m"
    with pytest.raises(ConfigError) as info:
        _apply(flt, np.zeros(6), np.zeros(6), r_eff_m=None, **kw)
    assert (info.value.field, info.value.value) == ("filter.r_eff_m", None)
    assert info.value.valid == "influence radii with obstacles"
    with pytest.raises(ConfigError) as info:
        _apply(flt, np.zeros(6), np.zeros(6), mode="reduced")
    assert (info.value.field, info.value.value) == ("filter.reference", None)
    assert info.value.valid == "a reference sample in Reduced mode"
    limits2 = JointLimits(np.zeros(2), np.ones(2), 1.0, 1.0, DT, 0.5)
    with pytest.raises(ConfigError) as info:
        SafetyFilter(robot, FilterParams(), limits2)
    assert (info.value.field, info.value.value, info.value.valid) == (
        "filter.limits",
        2,
        "limits for 6 joints",
    )


def test_filter_rows_only_with_distances_and_obstacles(robot_factory):
    robot, _, flt = _ur5(robot_factory)
    obs, distances = _close_cloud(robot, 1)
    # Obstacles but no distances, or distances of no obstacle: no rows, no radius needed.
    res = _apply(flt, np.zeros(6), np.zeros(6), obstacles=obs)
    assert res.feasible and res.n_rows == 0
    a, b = robot.region_segments()
    empty = ObstacleSet.empty()
    none = region_distances(a, b, robot.region_radius_m, empty)
    res = _apply(flt, np.zeros(6), np.zeros(6), distances=none, obstacles=empty)
    assert res.feasible and res.n_rows == 0
    # A pair exactly at its influence radius has no row.
    at = np.full(distances.dist_m.shape, 10.0)
    k = len(robot.region_names) - 1
    at[k, 0] = distances.dist_m[k, 0]
    far = distances.dist_m < at
    res = _apply(
        flt, np.zeros(6), np.zeros(6), r_eff_m=at, **dict(distances=distances, obstacles=obs)
    )
    assert res.n_rows == int(far.sum()) and not far[k, 0]


def test_a_zero_period_is_refused_as_non_finite(robot_factory):
    _, _, flt = _ur5(robot_factory)
    res = flt.apply(
        np.zeros(6),
        q=Q_UR5,
        dq_prev=np.zeros(6),
        dt_s=0.0,
        distances=None,
        obstacles=None,
        r_eff_m=None,
    )
    assert res.feasible is False and res.reason == REASON_NON_FINITE


@pytest.mark.parametrize("offset", [1e-3, -1e-3])
def test_a_solver_answer_outside_the_box_is_clipped_into_it(robot_factory, monkeypatch, offset):
    _, limits, flt = _ur5(robot_factory)
    prev = np.zeros(6)
    bounds = limits.velocity_bounds(Q_UR5, prev)
    edge = bounds.upper if offset > 0 else bounds.lower
    monkeypatch.setattr(safety_filter_module.daqp, "solve", _FakeDaqp(edge + offset, 1))
    res = _apply(flt, np.full(6, 1.0), prev)
    assert res.feasible and res.dq.tolist() == edge.tolist()


def test_built_problem_of_a_reduced_tick_with_rows(robot_factory):
    robot, limits, _ = _ur5(robot_factory)
    obs, distances = _close_cloud(robot, 2)
    ref = _hold_reference(robot)
    ref = ReferenceSample(ref.p_m, ref.R, ref.v_m_s, np.array([0.1, 0.0, 0.0]))
    prob = build_filter_problem(
        robot,
        FilterParams(),
        limits,
        np.zeros(6),
        q=Q_UR5,
        dq_prev=np.zeros(6),
        dt_s=DT,
        distances=distances,
        obstacles=obs,
        r_eff_m=0.3,
        mode="reduced",
        reference=ref,
    )
    assert prob.G.shape[0] >= 2
    np.testing.assert_allclose(prob.b, [0.1, 0.0, 0.0], atol=1e-12)
    with pytest.raises(
        safety_filter_module.FilterInputError,
        match=r"^build_filter_problem: non-finite input, there is no QP to build$",
    ):
        build_filter_problem(
            robot,
            FilterParams(),
            limits,
            np.full(6, np.nan),
            q=Q_UR5,
            dq_prev=np.zeros(6),
            dt_s=DT,
            distances=None,
            obstacles=None,
            r_eff_m=None,
        )


# ----------------------------------------------------------------------------- limits, geometry


def test_joint_limits_store_validated_arrays_and_accept_their_edges():
    lim = JointLimits([0.0, -1.0], [0.0, 1.0], 2.0, [0.5, 0.5], DT, 1.0)  # q_min == q_max ok
    for name in ("q_min_rad", "q_max_rad", "dq_max_rad_s", "ddq_max_rad_s2"):
        value = getattr(lim, name)
        assert isinstance(value, np.ndarray) and value.shape == (2,) and value.dtype == float
    b = lim.velocity_bounds(np.array([0.0, 0.0]), np.zeros(2))
    assert b.lower[0] == b.upper[0] == 0.0


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        (
            dict(q_min_rad=np.zeros((2, 2))),
            r"^JointLimits.q_min_rad: expected shape \(n,\), got \(2, 2\)$",
        ),
        (dict(q_max_rad=np.zeros(3)), r"^JointLimits.q_max_rad: expected a scalar or shape \(2,\)"),
        (dict(dq_max_rad_s=np.ones(3)), r"^JointLimits.dq_max_rad_s: expected a scalar or shape"),
        (
            dict(ddq_max_rad_s2=np.ones(3)),
            r"^JointLimits.ddq_max_rad_s2: expected a scalar or shape",
        ),
        (
            dict(q_min_rad=[1.0, -1.0], q_max_rad=[1.0, -2.0]),  # joint 1 equal: fine
            r"^JointLimits.q_min_rad: q_min > q_max \(or NaN\) at indices \[1\]$",
        ),
        (dict(q_max_rad=[1.0, np.inf]), r"^JointLimits.q_min_rad/q_max_rad: must be finite$"),
        (dict(dq_max_rad_s=[1.0, 0.0]), r"^JointLimits.dq_max_rad_s: must be finite and > 0"),
        (dict(gamma=1.5), r"^JointLimits.gamma: must be in \(0, 1\], got 1.5$"),
    ],
)
def test_joint_limits_errors_name_the_field(kw, message):
    args = dict(
        q_min_rad=[-1.0, -1.0],
        q_max_rad=[1.0, 1.0],
        dq_max_rad_s=1.0,
        ddq_max_rad_s2=1.0,
        dt_s=DT,
        gamma=0.5,
    )
    args.update(kw)
    with pytest.raises(InputError, match=message):
        JointLimits(**args)


def test_joint_limits_refuse_nan_naming_the_call():
    lim = JointLimits([-1.0], [1.0], 1.0, 1.0, DT, 0.5)
    with pytest.raises(InputError, match=r"^JointLimits.velocity_bounds: q or dq_prev holds NaN$"):
        lim.velocity_bounds(np.array([np.nan]), np.zeros(1))


def test_region_distances_needs_points_and_normals_or_what_makes_them():
    d, t = np.zeros((1, 1)), np.zeros((1, 1))
    with pytest.raises(InputError, match=r"^RegionDistances: without p_robot_m and normal"):
        RegionDistances(d, t, np.zeros((1, 1, 3)), None)
    with pytest.raises(InputError, match=r"^RegionDistances: without p_robot_m and normal"):
        RegionDistances(d, t, seg_a_m=np.zeros((1, 3)), seg_ab_m=np.zeros((1, 3)))
    with pytest.raises(InputError, match=r"^RegionDistances: without p_robot_m and normal"):
        RegionDistances(d, t, seg_a_m=np.zeros((1, 3)), obstacle_m=np.zeros((1, 3)))
    with pytest.raises(InputError, match=r"^RegionDistances.dist_m: expected shape \(K, M\)"):
        RegionDistances(np.zeros(2), t, np.zeros((1, 1, 3)), np.zeros((1, 1, 3)))
    with pytest.raises(InputError, match=r"^RegionDistances.t: expected shape \(1, 1\)"):
        RegionDistances(d, np.zeros(2), np.zeros((1, 1, 3)), np.zeros((1, 1, 3)))
    with pytest.raises(InputError, match=r"^RegionDistances.p_robot_m: expected shape"):
        RegionDistances(d, t, np.zeros((1, 3)), np.zeros((1, 1, 3)))


def test_an_obstacle_centred_on_an_axis_gets_a_normal_across_it():
    a, b = np.array([[1.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 1.0]])
    obs = _spheres([[1.0, 0.0, 0.5]], [0.01])
    d = region_distances(a, b, np.array([0.05]), obs)
    n = d.normal[0, 0]
    assert abs(np.linalg.norm(n) - 1.0) < 1e-12 and abs(n @ np.array([0.0, 0.0, 1.0])) < 1e-12
    assert d.dist_m[0, 0] == pytest.approx(-0.06)


def test_check_without_a_detail_reports_the_status_and_formats_its_numbers():
    sup, prev = _sup(), np.zeros(N)
    failed = sup.check(
        np.zeros(N),
        status=LawStatus.NON_FINITE,
        slack=0.0,
        dq_prev=prev,
        q=np.zeros(N),
        dt_s=DT,
        min_dist_m=1.0,
    )
    assert failed.events == {LAW_FAILURE: "non_finite"}
    late = _check(sup, prev, prev, obstacle_age_s=0.9)
    assert late.events[STALE_OBSTACLES] == "obstacle data 900 ms old"
    deep = _check(sup, prev, prev, min_dist_m=-0.5)
    assert deep.events[PROTECTIVE_STOP] == "region at -500.0 mm < d_s"


def test_a_world_without_a_filter_is_only_checked():
    sup = _sup()
    dq = np.array([0.1, 0.0, 0.0])
    out = _check(sup, dq, dq, world=_world(), min_dist_m=0.02)
    assert PROTECTIVE_STOP in out.events and out.stopping


def test_obstacles_without_distances_reach_the_filter_without_radii():
    obs = _spheres([[0.2, 0.0, 0.0]], [0.02])
    out, stub, _, _ = _filtered(
        FilterResult(np.zeros(N), True, False, 0.0, 0, REASON_OK), world=_world(obs, None)
    )
    assert stub.calls[0]["r_eff_m"] is None and stub.calls[0]["obstacles"] is obs
    assert out.events == {} and out.stopping is False


def test_infeasible_fallback_is_the_box_point_nearest_rest_from_either_side(robot_factory):
    robot, limits, flt = _ur5(robot_factory)
    prev = np.array([-0.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # window [-0.508, -0.492]: upper < 0
    obs, distances = _too_fast(robot)
    res = _apply(flt, prev, prev, distances=distances, obstacles=obs, r_eff_m=0.3)
    bounds = limits.velocity_bounds(Q_UR5, prev)
    assert res.feasible is False and res.dq[0] == bounds.upper[0] < -0.49


def test_approach_speed_of_a_cloud_is_the_dense_one():
    from tasks.repulsion import approach_speed

    rng = np.random.default_rng(11)
    k, m = 4, 300  # 1200 pairs: above the dense limit
    a = rng.uniform(-0.5, 0.5, (k, 3))
    b = a + 0.2
    obs = _spheres(rng.uniform(-1, 1, (m, 3)), np.zeros(m), rng.normal(size=(m, 3)))
    cloud = region_distances(a, b, np.full(k, 0.05), obs)
    speed = approach_speed(cloud, obs)
    assert speed.shape == (k, m)
    expect = np.einsum("kmi,mi->km", cloud.normal, obs.velocity_m_s)
    np.testing.assert_allclose(speed, expect, rtol=1e-12, atol=1e-15)
    sub = approach_speed(region_distances(a[:1], b[:1], np.full(1, 0.05), obs), obs)
    np.testing.assert_allclose(sub[0], speed[0], atol=1e-12)
