"""Per-run metrics for the Compare table, computed from the telemetry the page receives.

A run is the telemetry seen while the controller is enabled, from a Start or Reset on the
page to the next law, solver or scenario change or Reset (the run's row keeps the scenario,
law, solver and mode it started with).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field

import numpy as np

COLUMNS: tuple[tuple[str, str], ...] = (
    ("scenario", "scenario"),
    ("law", "law"),
    ("solver", "solver"),
    ("mode", "mode"),
    ("samples", "samples"),
    ("min_dist_m", "min distance (m)"),
    ("time_inside_ds_s", "time inside d_s (s)"),
    ("tool_error_rms_m", "tool error rms (m)"),
    ("max_speed_ratio", "max joint speed ratio"),
    ("rms_jerk_rad_s3", "RMS jerk (rad/s^3)"),
    ("tick_p99_us", "tick p99 (us)"),
)


@dataclass
class RunRecorder:
    """Telemetry samples of one run.

    Attributes:
        scenario, law, solver, mode: What the run was started with.
        t_s: Sample times (sender stamps), s.
        min_dist_m: Minimum distance per sample, m (``inf`` without obstacles).
        dq: Commanded joint velocities per sample, (n,) rad/s each.
        tool_error_m: Tool position error per sample, m.
        tick_us: Tick time per sample, us.
    """

    scenario: str
    law: str
    solver: str
    mode: str
    t_s: list[float] = field(default_factory=list)
    min_dist_m: list[float] = field(default_factory=list)
    dq: list[list[float]] = field(default_factory=list)
    tool_error_m: list[float] = field(default_factory=list)
    tick_us: list[float] = field(default_factory=list)

    def add(
        self,
        t_s: float,
        min_dist_m: float | None,
        dq: list[float],
        tool_error_m: float,
        tick_us: float,
    ) -> None:
        """Record one telemetry sample (samples not newer than the last are ignored)."""
        if self.t_s and t_s <= self.t_s[-1]:
            return
        self.t_s.append(t_s)
        self.min_dist_m.append(math.inf if min_dist_m is None else min_dist_m)
        self.dq.append(list(dq))
        self.tool_error_m.append(tool_error_m)
        self.tick_us.append(tick_us)

    def __len__(self) -> int:
        return len(self.t_s)

    def row(self, dq_max_rad_s: np.ndarray, d_safe_m: float) -> dict[str, object]:
        """The run's Compare row.

        Args:
            dq_max_rad_s: Joint speed limits, (n,) rad/s.
            d_safe_m: Safety distance d_s, m.

        Returns:
            One value per :data:`COLUMNS` key; metrics are NaN for fewer than 2 samples
            (jerk needs 4).
        """
        n = len(self.t_s)
        row: dict[str, object] = {
            "scenario": self.scenario,
            "law": self.law,
            "solver": self.solver,
            "mode": self.mode,
            "samples": n,
        }
        nan = float("nan")
        if n < 2:
            row.update(
                min_dist_m=nan,
                time_inside_ds_s=nan,
                tool_error_rms_m=nan,
                max_speed_ratio=nan,
                rms_jerk_rad_s3=nan,
                tick_p99_us=nan,
            )
            return row
        t = np.asarray(self.t_s)
        d = np.asarray(self.min_dist_m)
        dq = np.asarray(self.dq)
        dt = np.diff(t)
        inside = d[:-1] < d_safe_m
        row["min_dist_m"] = float(np.min(d))
        row["time_inside_ds_s"] = float(np.sum(dt[inside]))
        row["tool_error_rms_m"] = float(np.sqrt(np.mean(np.square(self.tool_error_m))))
        row["max_speed_ratio"] = float(np.max(np.abs(dq) / dq_max_rad_s[None, :]))
        if n >= 4:
            ddq = np.diff(dq, axis=0) / dt[:, None]
            t_mid = (t[1:] + t[:-1]) / 2.0
            jerk = np.diff(ddq, axis=0) / np.diff(t_mid)[:, None]
            row["rms_jerk_rad_s3"] = float(np.sqrt(np.mean(np.square(jerk))))
        else:
            row["rms_jerk_rad_s3"] = nan
        row["tick_p99_us"] = float(np.percentile(self.tick_us, 99))
        return row


def _fmt(value: object) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "-"
        if math.isinf(value):
            return "inf"
        return f"{value:.4g}"
    return str(value)


def rows_markdown(rows: list[dict[str, object]]) -> str:
    """The Compare table as markdown (one line per row, a placeholder when empty)."""
    if not rows:
        return "*No runs yet: press Start.*"
    head = "| " + " | ".join(title for _, title in COLUMNS) + " |"
    rule = "|" + "---|" * len(COLUMNS)
    body = ["| " + " | ".join(_fmt(r.get(k)) for k, _ in COLUMNS) + " |" for r in rows]
    return "\n".join([head, rule, *body])


def rows_csv(rows: list[dict[str, object]]) -> str:
    """The Compare table as CSV text with the :data:`COLUMNS` keys as header."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=[k for k, _ in COLUMNS], lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: r.get(k) for k, _ in COLUMNS})
    return out.getvalue()
