"""The safety supervisor between every law and the wire (docs/architecture.md §7)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.laws.base import LawOutput, LawStatus

STALE_OBSTACLES = "STALE_OBSTACLES"
LAW_FAILURE = "LAW_FAILURE"
NON_FINITE = "NON_FINITE"
PROTECTIVE_STOP = "PROTECTIVE_STOP"
LIMIT_SCALED = "LIMIT_SCALED"
SLACK_ACTIVE = "SLACK_ACTIVE"
HOLD = "HOLD"
#: Position error below which a joint counts as on its limit, rad.
POSITION_TOL_RAD = 1e-9


@dataclass
class EventLog:
    """Supervisor events, merged into spans of consecutive ticks of the same kind.

    Each span is ``{"kind", "t_start_s", "t_end_s", "ticks", "detail"}``.
    """

    spans: list[dict] = field(default_factory=list)
    _open: dict[str, dict] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def record(self, t_s: float, kinds: dict[str, str], dt_s: float) -> None:
        """Record the events of one tick (``kind → detail``)."""
        for kind, detail in kinds.items():
            self.counts[kind] = self.counts.get(kind, 0) + 1
            span = self._open.get(kind)
            if span is not None and t_s - span["t_end_s"] <= 1.5 * dt_s:
                span["t_end_s"] = t_s
                span["ticks"] += 1
            else:
                span = {
                    "kind": kind,
                    "t_start_s": t_s,
                    "t_end_s": t_s,
                    "ticks": 1,
                    "detail": detail,
                }
                self.spans.append(span)
                self._open[kind] = span


@dataclass(frozen=True)
class SupervisedCommand:
    """What the supervisor lets through.

    Attributes:
        dq: Joint velocity to send, (n,) rad/s, always finite and within limits.
        events: Events of this tick, ``kind → detail``.
        stopping: True when the command is a decelerating stop.
    """

    dq: np.ndarray
    events: dict[str, str]
    stopping: bool


class Supervisor:
    """Checks and limits a law's proposal before it reaches the robot.

    - A failed law or a non-finite proposal → decelerating stop (``LAW_FAILURE``,
      ``NON_FINITE``).
    - Obstacle data older than ``obstacle_timeout_s`` → decelerating stop
      (``STALE_OBSTACLES``).
    - A region closer than ``d_safe_m`` → protective stop until clear (``PROTECTIVE_STOP``).
    - Otherwise the proposal is scaled uniformly (direction kept) into the
      velocity limit, a braking bound (no joint faster towards its position limit
      than a stop within the acceleration limit allows), the acceleration limit and
      the position limit (``LIMIT_SCALED`` when it had to).

    Args:
        q_min_rad, q_max_rad: Joint position limits, (n,).
        dq_max_rad_s: Joint speed limits, (n,).
        ddq_max_rad_s2: Joint acceleration limits, (n,).
        d_safe_m: Safety distance.
        obstacle_timeout_s: Age beyond which obstacle data is stale.
        slack_tolerance: Constraint slack above which ``SLACK_ACTIVE`` is reported.
    """

    def __init__(
        self,
        q_min_rad: np.ndarray,
        q_max_rad: np.ndarray,
        dq_max_rad_s: np.ndarray,
        ddq_max_rad_s2: np.ndarray,
        d_safe_m: float,
        *,
        obstacle_timeout_s: float = 0.05,
        slack_tolerance: float = 1e-6,
    ) -> None:
        self.q_min = np.asarray(q_min_rad, dtype=float)
        self.q_max = np.asarray(q_max_rad, dtype=float)
        self.dq_max = np.asarray(dq_max_rad_s, dtype=float)
        self.ddq_max = np.asarray(ddq_max_rad_s2, dtype=float)
        self._q_min_l = self.q_min.tolist()
        self._q_max_l = self.q_max.tolist()
        self._v_max_l = self.dq_max.tolist()
        self._a_max_l = self.ddq_max.tolist()
        self.d_safe_m = d_safe_m
        self.obstacle_timeout_s = obstacle_timeout_s
        self.slack_tolerance = slack_tolerance

    def decelerate(self, dq_prev: np.ndarray, dt_s: float) -> np.ndarray:
        """One tick of a stop within the acceleration limit, direction kept."""
        mag = np.abs(dq_prev)
        peak = float((mag / self.ddq_max).max()) / dt_s  # ticks needed by the slowest joint
        if peak <= 1.0:
            return np.zeros_like(dq_prev)
        return dq_prev * (1.0 - 1.0 / peak)

    def limit(self, dq: np.ndarray, dq_prev: np.ndarray, q: np.ndarray, dt_s: float) -> np.ndarray:
        """Scale ``dq`` uniformly into the speed, acceleration and position limits."""
        return self._limit(dq, dq_prev, q, dt_s)[0]

    def _limit(
        self, dq_arr: np.ndarray, dq_prev_arr: np.ndarray, q_arr: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, bool]:
        # Plain floats: for a handful of joints Python arithmetic is several times cheaper
        # than numpy's per-call overhead, and this runs every tick.
        dq = dq_arr.tolist()
        dq_prev = dq_prev_arr.tolist()
        q = q_arr.tolist()
        q_min, q_max, v_max, a_max = self._q_min_l, self._q_max_l, self._v_max_l, self._a_max_l
        n = len(dq)
        scaled = False
        # Room to each joint's limit in its direction of motion (0 at or past the limit).
        room = [
            max(q_max[i] - q[i], 0.0) if dq[i] > 0.0 else max(q[i] - q_min[i], 0.0)
            for i in range(n)
        ]
        # A rounding-level push into a limit the joint already rests on (a solver's
        # tolerance, well below a nanometre per tick) is dropped, not obeyed by stopping
        # every other joint: it carries no direction worth keeping.
        for i in range(n):
            if room[i] <= POSITION_TOL_RAD and abs(dq[i]) * dt_s <= POSITION_TOL_RAD:
                dq[i] = 0.0
        # Speed limit, then braking: never faster towards a limit than a stop within
        # q̈_max allows, |q̇| ≤ √(a²dt² + 2a·room) − a·dt (the discrete braking distance).
        ratio = 0.0
        for i in range(n):
            speed = abs(dq[i])
            if speed > 0.0:
                a_dt = a_max[i] * dt_s
                brake = math.sqrt(a_dt * a_dt + 2.0 * a_max[i] * room[i]) - a_dt
                cap = min(v_max[i], brake)
                ratio = max(ratio, speed / cap if cap > 0.0 else math.inf)
        if ratio > 1.0:
            scale = 1.0 / ratio
            dq = [v * scale for v in dq]
            scaled = True
        # Acceleration limit on the change, direction of the change kept.
        ratio = max(abs(dq[i] - dq_prev[i]) / (a_max[i] * dt_s) for i in range(n))
        if ratio > 1.0:
            scale = 1.0 / ratio
            dq = [dq_prev[i] + (dq[i] - dq_prev[i]) * scale for i in range(n)]
            # Only a previous command beyond the speed limit can leave this one beyond
            # it; the speed limit wins over the acceleration limit then.
            speed_ratio = max(abs(dq[i]) / v_max[i] for i in range(n))
            if speed_ratio > 1.0:
                dq = [v / speed_ratio for v in dq]
            scaled = True
        # Never step past a position limit within this tick.
        factor = 1.0
        for i in range(n):
            q_next = q[i] + dq[i] * dt_s
            if q_next > q_max[i] + POSITION_TOL_RAD:
                factor = min(factor, max(q_max[i] - q[i], 0.0) / (dq[i] * dt_s))
            elif q_next < q_min[i] - POSITION_TOL_RAD:
                factor = min(factor, max(q[i] - q_min[i], 0.0) / (-dq[i] * dt_s))
        if factor < 1.0:
            dq = [v * factor for v in dq]
            scaled = True
        return np.array(dq), scaled

    def check(
        self,
        dq_law: np.ndarray,
        *,
        status: LawStatus,
        slack: float,
        dq_prev: np.ndarray,
        q: np.ndarray,
        dt_s: float,
        min_dist_m: float,
        obstacle_age_s: float = 0.0,
        detail: str = "",
        hold: bool = False,
    ) -> SupervisedCommand:
        """Turn a law's proposal into a command that is safe to send.

        ``hold=True`` (the service is disabled or shutting down) always gives a decelerating
        stop within the acceleration limit, reported as ``HOLD``.
        """
        events: dict[str, str] = {}
        reason = None
        if hold:
            events[HOLD] = "hold requested"
            reason = HOLD
        if status is not LawStatus.OK:
            events[LAW_FAILURE] = detail or status.value
            reason = reason or LAW_FAILURE
        elif not math.isfinite(float(dq_law.sum())):
            events[NON_FINITE] = "law returned a non-finite joint velocity"
            reason = reason or NON_FINITE
        if obstacle_age_s > self.obstacle_timeout_s:
            events[STALE_OBSTACLES] = f"obstacle data {obstacle_age_s * 1e3:.0f} ms old"
            reason = reason or STALE_OBSTACLES
        if min_dist_m < self.d_safe_m:
            events[PROTECTIVE_STOP] = f"region at {min_dist_m * 1e3:.1f} mm < d_s"
            reason = reason or PROTECTIVE_STOP
        if slack > self.slack_tolerance:
            events[SLACK_ACTIVE] = f"damper slack {slack:.3g} m/s"
        if reason is not None:
            return SupervisedCommand(self.decelerate(dq_prev, dt_s), events, True)
        dq, scaled = self._limit(dq_law, dq_prev, q, dt_s)
        if scaled:
            events[LIMIT_SCALED] = "command scaled into joint limits"
        return SupervisedCommand(dq, events, False)

    def check_law(
        self,
        out: LawOutput,
        *,
        dq_prev: np.ndarray,
        q: np.ndarray,
        dt_s: float,
        min_dist_m: float,
        obstacle_age_s: float = 0.0,
        hold: bool = False,
    ) -> SupervisedCommand:
        """:meth:`check` a law's whole output (its velocity, status and slack)."""
        return self.check(
            out.dq,
            status=out.status,
            detail=out.detail,
            slack=out.slack,
            dq_prev=dq_prev,
            q=q,
            dt_s=dt_s,
            min_dist_m=min_dist_m,
            obstacle_age_s=obstacle_age_s,
            hold=hold,
        )
