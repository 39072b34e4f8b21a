"""Run metrics on hand-built runs whose every number is known in closed form."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.report.metrics import (
    FREE_SETTLE_S,
    GOAL_TOLERANCE_M,
    METRIC_KEYS,
    compute_metrics,
    write_trajectory_csv,
)
from controller.sim.run import RunResult
from controller.sim.scenario import scenario_from_dict
from controller.supervisor import EventLog

DT = 0.002
T = 1000  # ticks
N = 3  # joints
D_S = 0.03


def _scenario():
    return scenario_from_dict(
        {
            "name": "synthetic",
            "robot": "ur5",
            "duration_s": (T - 1) * DT,
            "dt_s": DT,
            "start": {"q_deg": [0.0] * N},
            "goal": {"position_m": [1.0, 0.0, 0.0]},
            "gains": {"d_safe_m": D_S},
        }
    )


def _result(**fields) -> RunResult:
    """A run of T ticks with nothing happening; ``fields`` override any attribute."""
    t = np.arange(T) * DT
    z = np.tile([0.0, 0.0, -1.0], (T, 1))
    base = dict(
        scenario=_scenario(),
        law="dls",
        solver=None,
        safety_filter=True,
        t_s=t,
        q_rad=np.zeros((T, N)),
        dq_rad_s=np.zeros((T, N)),
        ee_m=np.tile([1.0, 0.0, 0.0], (T, 1)),
        ref_m=np.tile([1.0, 0.0, 0.0], (T, 1)),
        tool_z=z,
        ref_z=z.copy(),
        obstacles=np.zeros((T, 1, 4)),
        obstacle_ids=("hand",),
        min_dist_m=np.full(T, 1.0),
        closest_region=np.zeros(T, dtype=int),
        slack=np.zeros(T),
        filter_correction=np.zeros(T),
        tick_us=np.full(T, 10.0),
        events=EventLog(),
        goal_m=np.array([1.0, 0.0, 0.0]),
        plan_raw_m=np.zeros((2, 3)),
        robot_name="ur5",
        joint_speed_limit_rad_s=np.array([1.0, 2.0, 3.0]),
        region_names=("A", "B"),
    )
    base.update(fields)
    return RunResult(**base)


def test_every_documented_key_is_there_and_json_serialisable() -> None:
    m = compute_metrics(_result())
    assert tuple(m) == METRIC_KEYS
    json.dumps(m)  # metrics.json is written with plain json
    assert m["scenario"] == "synthetic" and m["robot"] == "ur5" and m["law"] == "dls"
    assert m["safety_distance_m"] == D_S


def test_time_inside_safety_counts_ticks_strictly_below_d_s() -> None:
    d = np.full(T, 0.5)
    d[100:137] = D_S - 1e-4  # 37 ticks inside
    d[500] = D_S  # exactly at d_s: not inside
    d[600:603] = -0.01  # 3 ticks of penetration
    m = compute_metrics(_result(min_dist_m=d))
    assert m["time_inside_safety_s"] == pytest.approx(40 * DT, abs=1e-15)
    assert m["min_distance_m"] == -0.01


def test_no_obstacle_gives_no_minimum_distance() -> None:
    m = compute_metrics(_result(min_dist_m=np.full(T, np.inf), obstacles=np.zeros((T, 0, 4))))
    assert m["min_distance_m"] is None
    assert m["time_inside_safety_s"] == 0.0


def test_max_speed_and_acceleration_per_joint() -> None:
    t = np.arange(T) * DT
    dq = np.stack([0.5 * np.sin(2 * np.pi * t), -0.25 * t, np.zeros(T)], axis=1)
    dq[400, 2] = -0.7  # a one-tick spike: accel 0.7/DT up and down
    m = compute_metrics(_result(dq_rad_s=dq))
    np.testing.assert_allclose(m["max_joint_speed_rad_s"], [0.5, 0.25 * t[-1], 0.7], rtol=1e-6)
    # Joint 1: max |d/dt 0.5 sin(2πt)| = π, to first order in DT; joint 2: 0.25 exactly.
    accel = m["max_joint_accel_rad_s2"]
    assert accel[0] == pytest.approx(np.pi, rel=1e-4)
    assert accel[1] == pytest.approx(0.25, rel=1e-9)
    assert accel[2] == pytest.approx(0.7 / DT, rel=1e-12)
    assert m["joint_speed_limit_rad_s"] == [1.0, 2.0, 3.0]


def test_rms_jerk_of_a_cubic_position_is_six() -> None:
    """q = t³ → dq = 3t², whose second derivative (the jerk) is 6 everywhere."""
    t = np.arange(T) * DT
    dq = np.tile((3.0 * t**2)[:, None], (1, N))
    m = compute_metrics(_result(dq_rad_s=dq))
    assert m["rms_jerk_rad_s3"] == pytest.approx(6.0, rel=1e-6)


def test_rms_jerk_of_a_quadratic_velocity_per_joint() -> None:
    """Jerk a_i on joint i constant → RMS over joints and ticks is sqrt(mean a_i²)."""
    t = np.arange(T) * DT
    a = np.array([2.0, -4.0, 0.0])
    dq = 0.5 * t[:, None] ** 2 * a
    m = compute_metrics(_result(dq_rad_s=dq))
    assert m["rms_jerk_rad_s3"] == pytest.approx(np.sqrt(np.mean(a**2)), rel=1e-6)


def test_ee_error_rms_max_and_free() -> None:
    err_m = np.full(T, 0.010)  # 10 mm while an obstacle is near
    d = np.full(T, np.inf)
    d[100:110] = 0.1  # an obstacle within r_max for 10 ticks
    settle = round(FREE_SETTLE_S / DT)
    free = np.ones(T, dtype=bool)
    free[100 : 110 + settle - 1] = False  # free again once clear for FREE_SETTLE_S
    err_m[free] = 0.001
    ee = np.tile([1.0, 0.0, 0.0], (T, 1))
    ee[:, 1] += err_m
    m = compute_metrics(_result(ee_m=ee, min_dist_m=d))
    want_rms = np.sqrt(np.mean((err_m * 1e3) ** 2))
    assert m["ee_position_error_rms_mm"] == pytest.approx(want_rms, rel=1e-9)
    assert m["ee_position_error_max_mm"] == pytest.approx(10.0, rel=1e-9)
    assert m["ee_position_error_free_rms_mm"] == pytest.approx(1.0, rel=1e-9)


def test_free_error_is_none_when_an_obstacle_is_always_near() -> None:
    m = compute_metrics(_result(min_dist_m=np.full(T, 0.05)))
    assert m["ee_position_error_free_rms_mm"] is None


def test_tilt_deviation_is_the_angle_between_tool_and_reference_axes() -> None:
    tool_z = np.tile([0.0, 0.0, -1.0], (T, 1))
    angle = np.radians(30.0)
    tool_z[300] = [np.sin(angle), 0.0, -np.cos(angle)]
    m = compute_metrics(_result(tool_z=tool_z))
    assert m["tilt_deviation_max_deg"] == pytest.approx(30.0, abs=1e-9)


def _path_to_goal(dist_from_goal_m: np.ndarray) -> np.ndarray:
    ee = np.tile([1.0, 0.0, 0.0], (T, 1))
    ee[:, 0] -= dist_from_goal_m
    return ee


def test_time_to_goal_is_when_the_tool_stays_within_tolerance() -> None:
    gap = np.linspace(0.2, 0.0, T)
    gap[600:] = 0.0
    gap[650:660] = 0.02  # reaches the goal, is pushed away, comes back
    m = compute_metrics(_result(ee_m=_path_to_goal(gap)))
    assert m["goal_reached"] is True
    assert m["time_to_goal_s"] == pytest.approx(660 * DT)


def test_time_to_goal_counts_the_tolerance_boundary_as_outside() -> None:
    gap = np.zeros(T)
    gap[:300] = GOAL_TOLERANCE_M  # exactly 5 mm: not yet there
    m = compute_metrics(_result(ee_m=_path_to_goal(gap)))
    assert m["time_to_goal_s"] == pytest.approx(300 * DT)


def test_time_to_goal_is_zero_at_the_goal_and_none_when_never_settled() -> None:
    m = compute_metrics(_result())
    assert m["goal_reached"] is True and m["time_to_goal_s"] == 0.0
    gap = np.zeros(T)
    gap[-1] = 0.01  # leaves at the very last tick
    m = compute_metrics(_result(ee_m=_path_to_goal(gap)))
    assert m["goal_reached"] is False and m["time_to_goal_s"] is None


def test_tick_time_percentiles_slack_and_events() -> None:
    tick = np.arange(1, T + 1, dtype=float)  # 1 … 1000 µs
    slack = np.zeros(T)
    slack[10] = 0.25
    events = EventLog()
    events.record(0.5, {"SLACK_ACTIVE": "damper slack 0.25 m/s"}, DT)
    events.record(0.5 + DT, {"SLACK_ACTIVE": "damper slack 0.25 m/s"}, DT)
    m = compute_metrics(_result(tick_us=tick, slack=slack, events=events))
    assert m["tick_time_us"]["p50"] == pytest.approx(500.5)
    assert m["tick_time_us"]["p99"] == pytest.approx(np.percentile(tick, 99))
    assert m["tick_time_us"]["max"] == 1000.0
    assert m["max_slack"] == 0.25
    (span,) = m["supervisor_events"]
    assert span["kind"] == "SLACK_ACTIVE" and span["ticks"] == 2


def test_trajectory_csv_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    res = _result(
        q_rad=rng.uniform(-3, 3, (T, N)),
        dq_rad_s=rng.uniform(-1, 1, (T, N)),
        ee_m=rng.uniform(-1, 1, (T, 3)),
        ref_m=rng.uniform(-1, 1, (T, 3)),
        obstacles=rng.uniform(0, 1, (T, 2, 4)),
        obstacle_ids=("hand", "ball"),
    )
    path = tmp_path / "trajectory.csv"
    write_trajectory_csv(res, path)
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    header = ["t", "q1", "q2", "q3", "dq1", "dq2", "dq3"]
    header += ["ee_x", "ee_y", "ee_z", "ref_x", "ref_y", "ref_z"]
    header += [f"obs{k}_{c}" for k in (1, 2) for c in ("x", "y", "z", "radius")]
    assert rows[0] == header
    table = np.array(rows[1:], dtype=float)
    assert table.shape == (T, len(header))
    np.testing.assert_allclose(table[:, 0], res.t_s, atol=1e-9)
    np.testing.assert_allclose(table[:, 1:4], res.q_rad, atol=1e-9)
    np.testing.assert_allclose(table[:, 4:7], res.dq_rad_s, atol=1e-9)
    np.testing.assert_allclose(table[:, 7:10], res.ee_m, atol=1e-9)
    np.testing.assert_allclose(table[:, 10:13], res.ref_m, atol=1e-9)
    np.testing.assert_allclose(table[:, 13:17], res.obstacles[:, 0], atol=1e-9)
    np.testing.assert_allclose(table[:, 17:21], res.obstacles[:, 1], atol=1e-9)


def test_trajectory_csv_without_obstacles_has_no_obstacle_columns(tmp_path: Path) -> None:
    res = replace(_result(), obstacles=np.zeros((T, 0, 4)), obstacle_ids=())
    path = tmp_path / "trajectory.csv"
    write_trajectory_csv(res, path)
    header = path.read_text().splitlines()[0].split(",")
    assert header[-1] == "ref_z" and len(header) == 1 + 2 * N + 6


def test_filter_interventions_and_the_longest_protective_stop_are_reported() -> None:
    correction = np.zeros(T)
    correction[[3, 4, 9]] = [0.01, 0.2, 0.05]
    events = EventLog()
    for i in range(5):  # a 5-tick stop, then a 2-tick one
        events.record(0.1 + i * DT, {"PROTECTIVE_STOP": "x"}, DT)
    for i in range(2):
        events.record(0.5 + i * DT, {"PROTECTIVE_STOP": "x"}, DT)
    m = compute_metrics(_result(filter_correction=correction, events=events))
    assert m["filter_ticks"] == 3
    assert m["filter_max_correction_rad_s"] == 0.2
    assert m["protective_stop_longest_s"] == pytest.approx(4 * DT)
    assert compute_metrics(_result())["protective_stop_longest_s"] == 0.0
