"""The safety supervisor between every law and the wire (docs/architecture.md §7)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from controller.errors import ConfigError
from controller.laws.base import LawOutput, LawStatus
from controller.safety_filter import (
    REASON_NON_FINITE,
    REASON_RETREAT,
    FilterResult,
    SafetyFilter,
)
from robots.errors import InputError
from tasks.joint_limits import braking_speed
from tasks.repulsion import RepulsionParams, influence_radius

if TYPE_CHECKING:
    from controller.params import Mode
    from tasks.geometry import RegionDistances
    from tasks.obstacles import ObstacleSet
    from tasks.reference_sample import ReferenceSample

STALE_OBSTACLES = "STALE_OBSTACLES"
LAW_FAILURE = "LAW_FAILURE"
NON_FINITE = "NON_FINITE"
PROTECTIVE_STOP = "PROTECTIVE_STOP"
LIMIT_SCALED = "LIMIT_SCALED"
SLACK_ACTIVE = "SLACK_ACTIVE"
#: The safety filter changed the law's command (detail: the largest correction).
FILTERED = "FILTERED"
#: The filter could not keep the damper's rate on a close pair; the command keeps every
#: close pair from getting any closer instead (an obstacle faster than the damper allows).
RETREAT = "RETREAT"
#: The law failed or ran past its budget: the tick's command came from the DLS law.
FALLBACK = "FALLBACK"
#: A non-finite distance or obstacle datum: the world is unknown, so the arm stops.
WORLD_UNKNOWN = "WORLD_UNKNOWN"
#: The service holds the arm (disabled or shutting down): a decelerating stop.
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
        correction_rad_s: How much the safety filter changed the law's command,
            ``max |dq − dq_law|`` (0 when it passed unchanged or no filter ran).
    """

    dq: np.ndarray
    events: dict[str, str]
    stopping: bool
    correction_rad_s: float = 0.0


class World(NamedTuple):
    """What the safety filter reads of one tick besides the proposal (immutable; a tuple,
    built every tick at a fraction of a frozen dataclass's cost).

    Attributes:
        distances: Region × obstacle distances at ``q``, or None without obstacles.
        obstacles: The obstacles they came from (velocities used), base frame.
        mode: ``"full"`` or ``"reduced"`` (the orientation lock holds in the filter too).
        reference: The tick's reference sample (the lock's target).
    """

    distances: RegionDistances | None
    obstacles: ObstacleSet
    mode: Mode
    reference: ReferenceSample


class Supervisor:
    """Checks and limits a law's proposal before it reaches the robot.

    - A failed law or a non-finite proposal → decelerating stop (``LAW_FAILURE``,
      ``NON_FINITE``).
    - Obstacle data older than ``obstacle_timeout_s`` → decelerating stop
      (``STALE_OBSTACLES``).
    - A non-finite distance (a degenerate pair, bad data) → decelerating stop
      (``WORLD_UNKNOWN``): NaN compares false with everything, so it is never read as clear.
    - With a safety filter (``controller.safety_filter``, docs/architecture.md §7): the
      proposal becomes the closest command that keeps every damper row, the joint bounds
      and, in Reduced mode, the orientation lock (``FILTERED`` when it changed anything);
      an infeasible filter → protective stop (``PROTECTIVE_STOP``). The damper rows' radii
      are ``tasks.repulsion.influence_radius``'s, computed inside the filter's kernel (a
      filter of another type gets them as an array).
    - Without one: a region closer than ``d_safe_m`` → protective stop until clear
      (``PROTECTIVE_STOP``); otherwise the proposal is scaled uniformly (direction kept)
      into the velocity limit, a braking bound (no joint faster towards its position limit
      than a stop within the acceleration limit allows), the acceleration limit and the
      position limit (``LIMIT_SCALED`` when it had to).

    Args:
        q_min_rad, q_max_rad: Joint position limits, (n,).
        dq_max_rad_s: Joint speed limits, (n,).
        ddq_max_rad_s2: Joint acceleration limits, (n,).
        d_safe_m: Safety distance.
        obstacle_timeout_s: Age beyond which obstacle data is stale.
        slack_tolerance: Constraint slack above which ``SLACK_ACTIVE`` is reported.
        safety_filter: The filter every proposal passes through (None: uniform scaling and
            the protective stop below ``d_safe_m``, as for ``--no-filter`` experiments).
        repulsion: Influence-radius parameters for the filter's damper rows (required with
            a filter).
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
        safety_filter: SafetyFilter | None = None,
        repulsion: RepulsionParams | None = None,
    ) -> None:
        if safety_filter is not None and repulsion is None:
            raise ConfigError("supervisor.repulsion", None, "RepulsionParams with a filter")
        self.safety_filter = safety_filter
        self.repulsion = repulsion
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
        # The project's own filter takes the repulsion gains and computes the radii in its
        # kernel; any other (a test's stand-in) gets the radii as an array.
        self._own_filter = type(safety_filter) is SafetyFilter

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
                cap = min(v_max[i], braking_speed(a_max[i], dt_s, room[i]))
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
        world: World | None = None,
        hold: bool = False,
    ) -> SupervisedCommand:
        """Turn a law's proposal into a command that is safe to send.

        ``world`` is what the safety filter reads; without it (or without a filter) the
        proposal is only checked and scaled. ``hold=True`` (the service is disabled or
        shutting down) always gives a decelerating stop within the acceleration limit,
        reported as ``HOLD``.
        """
        return self._check(
            dq_law, status, slack, dq_prev, q, dt_s, min_dist_m, obstacle_age_s, detail, world,
            hold,
        )  # fmt: skip

    def _check(
        self,
        dq_law: np.ndarray,
        status: LawStatus,
        slack: float,
        dq_prev: np.ndarray,
        q: np.ndarray,
        dt_s: float,
        min_dist_m: float,
        obstacle_age_s: float,
        detail: str,
        world: World | None,
        hold: bool,
    ) -> SupervisedCommand:
        """:meth:`check` with positional arguments: the tick's call."""
        # The usual tick with the project's own filter: one call into it; its proposal's
        # finiteness is the filter's kernel's to check (a non-finite one makes the filter
        # infeasible, and the general path below then sorts out why).
        if (
            self._own_filter
            and world is not None
            and not hold
            and status is LawStatus.OK
            and not obstacle_age_s > self.obstacle_timeout_s
            and not math.isnan(min_dist_m)
            and not slack > self.slack_tolerance
        ):
            try:
                result = self.safety_filter._apply(
                    dq_law, q, dq_prev, dt_s, world.distances, world.obstacles, None,
                    world.mode, world.reference, self.repulsion,
                )  # fmt: skip
            except (InputError, ConfigError):
                # A non-finite proposal stops before the filter reads anything: that path's.
                result = None
            if result is not None and result.feasible:
                if not result.intervened:  # passed unchanged: nothing to report
                    return _command(result.dq, {}, False, 0.0)
                return self._filtered(result, {})
            return self._general(
                dq_law, status, slack, dq_prev, q, dt_s, min_dist_m, obstacle_age_s, detail,
                world, hold,
            )  # fmt: skip
        return self._general(
            dq_law, status, slack, dq_prev, q, dt_s, min_dist_m, obstacle_age_s, detail, world,
            hold,
        )  # fmt: skip

    def _general(
        self,
        dq_law: np.ndarray,
        status: LawStatus,
        slack: float,
        dq_prev: np.ndarray,
        q: np.ndarray,
        dt_s: float,
        min_dist_m: float,
        obstacle_age_s: float,
        detail: str,
        world: World | None,
        hold: bool,
    ) -> SupervisedCommand:
        """:meth:`_check` on every path (events, stops, any filter)."""
        filtering = self.safety_filter is not None and world is not None
        # The usual tick: nothing to report before the filter or the scaling.
        if (
            not hold
            and status is LawStatus.OK
            and not obstacle_age_s > self.obstacle_timeout_s
            and not math.isnan(min_dist_m)
            and (filtering or not min_dist_m < self.d_safe_m)
            and not slack > self.slack_tolerance
            and _sum_finite(dq_law)
        ):
            if filtering:
                return self._filter(dq_law, dq_prev, q, dt_s, world, {})
            dq, scaled = self._limit(dq_law, dq_prev, q, dt_s)
            events = {LIMIT_SCALED: "command scaled into joint limits"} if scaled else {}
            return SupervisedCommand(dq, events, False)
        events: dict[str, str] = {}
        reason = None
        if hold:
            events[HOLD] = "hold requested"
            reason = HOLD
        if status is not LawStatus.OK:
            events[LAW_FAILURE] = detail or status.value
            reason = reason or LAW_FAILURE
        elif not _sum_finite(dq_law):
            events[NON_FINITE] = "law returned a non-finite joint velocity"
            reason = reason or NON_FINITE
        if obstacle_age_s > self.obstacle_timeout_s:
            events[STALE_OBSTACLES] = f"obstacle data {obstacle_age_s * 1e3:.0f} ms old"
            reason = reason or STALE_OBSTACLES
        if math.isnan(min_dist_m):
            events[WORLD_UNKNOWN] = "non-finite region-obstacle distance"
            reason = reason or WORLD_UNKNOWN
        if not filtering and min_dist_m < self.d_safe_m:
            events[PROTECTIVE_STOP] = f"region at {min_dist_m * 1e3:.1f} mm < d_s"
            reason = reason or PROTECTIVE_STOP
        if slack > self.slack_tolerance:
            events[SLACK_ACTIVE] = f"damper slack {slack:.3g} m/s"
        if reason is not None:
            return SupervisedCommand(self.decelerate(dq_prev, dt_s), events, True)
        if filtering:
            return self._filter(dq_law, dq_prev, q, dt_s, world, events)
        dq, scaled = self._limit(dq_law, dq_prev, q, dt_s)
        if scaled:
            events[LIMIT_SCALED] = "command scaled into joint limits"
        return SupervisedCommand(dq, events, False)

    def _filter(
        self,
        dq_law: np.ndarray,
        dq_prev: np.ndarray,
        q: np.ndarray,
        dt_s: float,
        world: World,
        events: dict[str, str],
    ) -> SupervisedCommand:
        """The safety filter's command, or a decelerating stop when it has none."""
        flt = self.safety_filter
        distances, obstacles = world.distances, world.obstacles
        if self._own_filter:
            # The radii are computed inside the filter's kernel, for the pairs they decide.
            result = flt._apply(
                dq_law, q, dq_prev, dt_s, distances, obstacles, None, world.mode,
                world.reference, self.repulsion,
            )  # fmt: skip
        else:
            r_eff = None
            if distances is not None and len(obstacles):
                r_eff = influence_radius(distances, obstacles, self.repulsion)
            result = flt.apply(
                dq_law,
                q=q,
                dq_prev=dq_prev,
                dt_s=dt_s,
                distances=distances,
                obstacles=obstacles,
                r_eff_m=r_eff,
                mode=world.mode,
                reference=world.reference,
            )
        if not result.feasible:
            kind = WORLD_UNKNOWN if result.reason == REASON_NON_FINITE else PROTECTIVE_STOP
            events[kind] = f"safety filter: {result.reason}"
            return SupervisedCommand(self.decelerate(dq_prev, dt_s), events, True)
        return self._filtered(result, events)

    def _filtered(self, result: FilterResult, events: dict[str, str]) -> SupervisedCommand:
        """The command of a feasible filter result, its events added to ``events``."""
        if result.intervened:
            events[FILTERED] = f"command corrected by {result.correction_rad_s:.3g} rad/s"
        if result.reason == REASON_RETREAT:
            events[RETREAT] = "no command keeps the damper's rate: no close pair gets closer"
        if result.slack_m_s > self.slack_tolerance:
            events[SLACK_ACTIVE] = f"filter damper slack {result.slack_m_s:.3g} m/s"
        return _command(result.dq, events, False, result.correction_rad_s)

    def check_law(
        self,
        out: LawOutput,
        *,
        dq_prev: np.ndarray,
        q: np.ndarray,
        dt_s: float,
        min_dist_m: float,
        obstacle_age_s: float = 0.0,
        world: World | None = None,
        hold: bool = False,
    ) -> SupervisedCommand:
        """:meth:`check` a law's whole output (its velocity, status and slack)."""
        return self._check(
            out.dq, out.status, out.slack, dq_prev, q, dt_s, min_dist_m, obstacle_age_s,
            out.detail, world, hold,
        )  # fmt: skip


def _command(
    dq: np.ndarray, events: dict[str, str], stopping: bool, correction_rad_s: float
) -> SupervisedCommand:
    """A :class:`SupervisedCommand` built without the frozen dataclass's per-field
    ``object.__setattr__`` calls (the same object, for the tick's hot path)."""
    cmd = object.__new__(SupervisedCommand)
    object.__setattr__(
        cmd,
        "__dict__",
        {"dq": dq, "events": events, "stopping": stopping, "correction_rad_s": correction_rad_s},
    )
    return cmd


def _sum_finite(dq: np.ndarray) -> bool:
    """``dq.sum()`` is finite (no NaN/inf, no overflow). For fewer than 8 entries numpy sums
    in order from 0, as Python's ``sum`` of the floats does: the same test, a fraction of
    the call overhead."""
    if dq.ndim == 1 and dq.shape[0] < 8:
        return math.isfinite(sum(dq.tolist()))
    return math.isfinite(float(dq.sum()))
