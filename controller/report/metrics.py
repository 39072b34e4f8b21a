"""Metrics of a run (docs/architecture.md §8) and the trajectory CSV."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from controller.sim.run import RunResult

GOAL_TOLERANCE_M = 0.005
#: An obstacle counts as gone once no region has had one within ``r_max_m`` for this long.
FREE_SETTLE_S = 2.0
METRIC_KEYS: tuple[str, ...] = (
    "scenario",
    "robot",
    "mode",
    "law",
    "solver",
    "min_distance_m",
    "safety_distance_m",
    "time_inside_safety_s",
    "max_joint_speed_rad_s",
    "joint_speed_limit_rad_s",
    "max_joint_accel_rad_s2",
    "rms_jerk_rad_s3",
    "ee_position_error_rms_mm",
    "ee_position_error_max_mm",
    "ee_position_error_free_rms_mm",
    "tilt_deviation_max_deg",
    "goal_reached",
    "time_to_goal_s",
    "tick_time_us",
    "max_slack",
    "safety_filter",
    "filter_ticks",
    "filter_max_correction_rad_s",
    "protective_stop_longest_s",
    "supervisor_events",
)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def compute_metrics(result: RunResult) -> dict[str, Any]:
    """Summarise ``result`` as the ``metrics.json`` dictionary (SI units unless named).

    ``ee_position_error_free_rms_mm`` is the tracking error over the ticks when no
    obstacle has been within the largest influence radius ``r_max_m`` of any region for
    the last ``FREE_SETTLE_S`` (plain tracking, without avoidance or its recovery).
    ``tilt_deviation_max_deg`` is the largest angle between the tool's z axis and the
    reference's. ``time_to_goal_s`` is the first time after which the tool stays
    within 5 mm of the goal (None when it never settles there).
    """
    sc = result.scenario
    dt = sc.dt_s
    dq = result.dq_rad_s
    ddq = np.diff(dq, axis=0) / dt
    jerk = np.diff(dq, n=2, axis=0) / (dt * dt)
    err_mm = ee_error_mm(result)
    free = free_ticks(result)
    cos_tilt = np.clip(np.sum(result.tool_z * result.ref_z, axis=1), -1.0, 1.0)
    tilt_deg = np.degrees(np.arccos(cos_tilt))
    goal_err = np.linalg.norm(result.ee_m - result.goal_m, axis=1)
    outside = np.nonzero(goal_err >= GOAL_TOLERANCE_M)[0]
    if outside.size == 0:
        t_goal: float | None = 0.0
    elif outside[-1] + 1 < len(goal_err):
        t_goal = float(result.t_s[outside[-1] + 1])
    else:
        t_goal = None
    inside = result.min_dist_m < sc.params.d_safe_m
    tick = result.tick_us
    return {
        "scenario": sc.name,
        "robot": result.robot_name,
        "mode": sc.mode,
        "law": result.law,
        "solver": result.solver,
        "min_distance_m": _finite_or_none(float(np.min(result.min_dist_m))),
        "safety_distance_m": sc.params.d_safe_m,
        "time_inside_safety_s": float(np.count_nonzero(inside) * dt),
        "max_joint_speed_rad_s": np.max(np.abs(dq), axis=0).tolist(),
        "joint_speed_limit_rad_s": result.joint_speed_limit_rad_s.tolist(),
        "max_joint_accel_rad_s2": np.max(np.abs(ddq), axis=0).tolist(),
        "rms_jerk_rad_s3": float(np.sqrt(np.mean(jerk * jerk))),
        "ee_position_error_rms_mm": float(np.sqrt(np.mean(err_mm**2))),
        "ee_position_error_max_mm": float(np.max(err_mm)),
        "ee_position_error_free_rms_mm": (
            float(np.sqrt(np.mean(err_mm[free] ** 2))) if np.any(free) else None
        ),
        "tilt_deviation_max_deg": float(np.max(tilt_deg)),
        "goal_reached": t_goal is not None,
        "time_to_goal_s": t_goal,
        "tick_time_us": {
            "p50": float(np.percentile(tick, 50)),
            "p99": float(np.percentile(tick, 99)),
            "max": float(np.max(tick)),
        },
        "max_slack": float(np.max(result.slack)),
        "safety_filter": result.safety_filter,
        "filter_ticks": int(np.count_nonzero(result.filter_correction > 0.0)),
        "filter_max_correction_rad_s": float(np.max(result.filter_correction)),
        "protective_stop_longest_s": _longest(result.events.spans, "PROTECTIVE_STOP"),
        "supervisor_events": list(result.events.spans),
    }


def _longest(spans: list[dict], kind: str) -> float:
    """Longest span of ``kind`` events, s (0 when there is none)."""
    return max((s["t_end_s"] - s["t_start_s"] for s in spans if s["kind"] == kind), default=0.0)


def ee_error_mm(result: RunResult) -> np.ndarray:
    """(T,) distance between the tool and the reference position, mm."""
    return np.linalg.norm(result.ee_m - result.ref_m, axis=1) * 1e3


def free_ticks(result: RunResult) -> np.ndarray:
    """(T,) True where no obstacle has been within ``r_max_m`` of any region for the
    last ``FREE_SETTLE_S`` (no avoidance and no recovery from one under way)."""
    sc = result.scenario
    return _held(result.min_dist_m > sc.params.r_max_m, round(FREE_SETTLE_S / sc.dt_s))


def _held(clear: np.ndarray, settle_ticks: int) -> np.ndarray:
    """True where ``clear`` has held for the last ``settle_ticks`` ticks (and now)."""
    blocked = np.cumsum(~clear)
    lagged = np.concatenate([np.zeros(settle_ticks, dtype=blocked.dtype), blocked])[: len(blocked)]
    return (blocked - lagged == 0) & clear


def write_trajectory_csv(result: RunResult, path: Path) -> None:
    """One row per tick: t, q1…qn, dq1…dqn, ee_xyz, ref_xyz, obsk_x/y/z/radius (base frame)."""
    n = result.q_rad.shape[1]
    header = ["t"] + [f"q{i + 1}" for i in range(n)] + [f"dq{i + 1}" for i in range(n)]
    header += ["ee_x", "ee_y", "ee_z", "ref_x", "ref_y", "ref_z"]
    for k in range(result.obstacles.shape[1]):
        header += [f"obs{k + 1}_{c}" for c in ("x", "y", "z", "radius")]
    table = np.hstack(
        [
            result.t_s[:, None],
            result.q_rad,
            result.dq_rad_s,
            result.ee_m,
            result.ref_m,
            result.obstacles.reshape(len(result.t_s), -1),
        ]
    )
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(np.round(table, 9).tolist())
