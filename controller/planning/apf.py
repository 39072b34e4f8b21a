"""Off-line path planning with an artificial potential field (paper §3.2, docs/architecture.md §4).

The tool point x is driven by a saturated attraction to the goal plus one repulsion per
static obstacle, and integrated with explicit Euler steps until it is within ``tol_m`` of
the goal. The field is the negative gradient of a potential, so the flow ends at a critical
point: the goal, or a local minimum / saddle. The latter is detected (no net motion over a
window, or the iteration cap) and reported as a :class:`PlanningError` naming where it
stalled; the planner never perturbs the path on its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.errors import ConfigError, PlanningError


@dataclass(frozen=True)
class ApfParams:
    """Parameters of the potential-field planner.

    Attributes:
        v_att_m_s: Attractive speed far from the goal (saturation level), m/s (0.2).
        r_goal_m: Radius inside which the attraction falls linearly to zero, m (0.05)
            (``v_att·d_G/r_goal`` inside, ``v_att·d̂_G`` outside; continuous at the radius).
        v_rep_m3_s: Repulsion gain of eq. (2), m³/s (0.01): the repulsive speed is
            ``(v_rep/d)(1/d − 1/r)`` at distance d inside the influence radius r.
        dt_s: Integration step, s (0.01).
        tol_m: The plan ends when the distance to the goal falls below this, m (1e-3).
        max_iter: Iteration cap; reaching it raises :class:`PlanningError` (100 000).
        v_max_m_s: Cap on the integrated speed |ẋ|, m/s (1.0). It only rescales the step length
            (direction unchanged), so the path geometry is that of the field; it keeps one
            step near an obstacle from jumping across it.
        stall_window_s: Length of the stall-detection window, s (0.5; converted to
            ``ceil(stall_window_s/dt_s)`` iterations).
        stall_min_progress_m: A stall is declared when the net displacement over the
            window is below ``min(stall_min_progress_m, 0.5·|d_G|)``, m (5e-3). A net
            displacement far below the distance travelled is reported as oscillation.
    """

    v_att_m_s: float = 0.2
    r_goal_m: float = 0.05
    v_rep_m3_s: float = 0.01
    dt_s: float = 0.01
    tol_m: float = 1e-3
    max_iter: int = 100_000
    v_max_m_s: float = 1.0
    stall_window_s: float = 0.5
    stall_min_progress_m: float = 5e-3

    def __post_init__(self) -> None:
        for name in (
            "v_att_m_s",
            "r_goal_m",
            "v_rep_m3_s",
            "dt_s",
            "tol_m",
            "v_max_m_s",
            "stall_window_s",
            "stall_min_progress_m",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"ApfParams.{name}", value, "a finite number > 0")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ConfigError("ApfParams.max_iter", self.max_iter, "an integer >= 1")
        if self.v_max_m_s < self.v_att_m_s:
            raise ConfigError(
                "ApfParams.v_max_m_s", self.v_max_m_s, f">= v_att_m_s ({self.v_att_m_s})"
            )

    @property
    def stall_window_iter(self) -> int:
        """Stall-detection window in iterations."""
        return max(1, math.ceil(self.stall_window_s / self.dt_s))


@dataclass(frozen=True)
class StaticObstacle:
    """A static spherical obstacle known to the planner.

    Attributes:
        center_m: Centre in the base (world) frame, (3,).
        influence_radius_m: Radius of the repulsive field, measured from the centre, m.
        radius_m: Physical radius of the body, m (0 = a point, the paper's case). Inside the
            field the repulsion uses the surface distance ``|x − c| − radius_m`` and the
            surface influence distance ``influence_radius_m − radius_m``.
    """

    center_m: np.ndarray
    influence_radius_m: float
    radius_m: float = 0.0

    def __post_init__(self) -> None:
        center = np.asarray(self.center_m, dtype=float)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise ConfigError("StaticObstacle.center_m", self.center_m, "3 finite numbers")
        center = center.copy()
        center.setflags(write=False)
        object.__setattr__(self, "center_m", center)
        if not (math.isfinite(self.radius_m) and self.radius_m >= 0):
            raise ConfigError("StaticObstacle.radius_m", self.radius_m, "a finite number >= 0")
        if not (math.isfinite(self.influence_radius_m) and self.influence_radius_m > self.radius_m):
            raise ConfigError(
                "StaticObstacle.influence_radius_m",
                self.influence_radius_m,
                f"a finite number > radius_m ({self.radius_m})",
            )


def static_obstacles(
    centers_m: np.ndarray,
    influence_radius_m: float | np.ndarray,
    radius_m: float | np.ndarray = 0.0,
) -> tuple[StaticObstacle, ...]:
    """Build obstacles from arrays: centres (M, 3), radii scalars or (M,)."""
    centers = np.asarray(centers_m, dtype=float).reshape(-1, 3)
    m = len(centers)
    influence = np.broadcast_to(np.asarray(influence_radius_m, dtype=float), (m,))
    body = np.broadcast_to(np.asarray(radius_m, dtype=float), (m,))
    return tuple(StaticObstacle(centers[i], float(influence[i]), float(body[i])) for i in range(m))


def _as_point(value: np.ndarray, name: str) -> np.ndarray:
    point = np.asarray(value, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ConfigError(name, value, "3 finite numbers")
    return point.copy()


def _obstacle_arrays(
    obstacles: Sequence[StaticObstacle],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    for i, ob in enumerate(obstacles):
        if not isinstance(ob, StaticObstacle):
            raise ConfigError(f"obstacles[{i}]", ob, "a StaticObstacle")
    centers = np.array([ob.center_m for ob in obstacles], dtype=float).reshape(-1, 3)
    influence = np.array([ob.influence_radius_m for ob in obstacles], dtype=float)
    body = np.array([ob.radius_m for ob in obstacles], dtype=float)
    return centers, influence, body


def _attraction(x: np.ndarray, goal: np.ndarray, params: ApfParams) -> np.ndarray:
    d_goal = goal - x
    dist = float(np.linalg.norm(d_goal))
    if dist >= params.r_goal_m:
        return params.v_att_m_s * d_goal / dist
    return params.v_att_m_s * d_goal / params.r_goal_m


def _repulsion(
    x: np.ndarray,
    centers: np.ndarray,
    influence: np.ndarray,
    body: np.ndarray,
    v_rep: float,
) -> tuple[np.ndarray, int]:
    """Sum of repulsive velocities (3,), and the index of an obstacle whose surface x is on
    or inside (-1 when none)."""
    if len(centers) == 0:
        return np.zeros(3), -1
    delta = x - centers
    dist_c = np.linalg.norm(delta, axis=1)
    d = dist_c - body
    r = influence - body
    inside = d <= 0.0
    if np.any(inside):
        return np.zeros(3), int(np.flatnonzero(inside)[0])
    active = d < r
    if not np.any(active):
        return np.zeros(3), -1
    da = d[active]
    mag = (v_rep / da) * (1.0 / da - 1.0 / r[active])
    grad = delta[active] / dist_c[active, None]
    return (mag[:, None] * grad).sum(axis=0), -1


def apf_velocity_m_s(
    position_m: np.ndarray,
    goal_m: np.ndarray,
    obstacles: Sequence[StaticObstacle],
    params: ApfParams | None = None,
) -> np.ndarray:
    """The field ẋ = v_att + Σ v_rep at one point (3,), m/s, before the v_max cap.

    Raises:
        PlanningError: The point is on or inside an obstacle's body (the field is undefined).
    """
    params = ApfParams() if params is None else params
    x = _as_point(position_m, "position_m")
    goal = _as_point(goal_m, "goal_m")
    centers, influence, body = _obstacle_arrays(obstacles)
    rep, hit = _repulsion(x, centers, influence, body, params.v_rep_m3_s)
    if hit >= 0:
        raise PlanningError(
            f"point {np.round(x, 4).tolist()} is inside obstacle {hit}", position_m=x, iteration=0
        )
    return _attraction(x, goal, params) + rep


def plan_apf(
    start_m: np.ndarray,
    goal_m: np.ndarray,
    obstacles: Sequence[StaticObstacle] = (),
    params: ApfParams | None = None,
) -> np.ndarray:
    """Integrate the potential field from start to goal.

    Args:
        start_m: Start position, (3,), base frame.
        goal_m: Goal position, (3,), base frame.
        obstacles: Static obstacles.
        params: Planner parameters (defaults: :class:`ApfParams`).

    Returns:
        The path, (N, 3), N >= 2: row 0 is the start, the last row is exactly the goal.

    Raises:
        PlanningError: The flow stalled at a local minimum or saddle (no net displacement
            over the stall window), it reached ``max_iter``, or a step landed inside an
            obstacle's body. ``position_m`` and ``iteration`` say where and when.
        ConfigError: Malformed start or goal (a ``ValueError``).
    """
    params = ApfParams() if params is None else params
    x = _as_point(start_m, "start_m")
    goal = _as_point(goal_m, "goal_m")
    centers, influence, body = _obstacle_arrays(obstacles)
    window = params.stall_window_iter
    step_max = params.v_max_m_s * params.dt_s
    path = [x.copy()]
    for it in range(1, params.max_iter + 1):
        dist_goal = float(np.linalg.norm(goal - x))
        if dist_goal < params.tol_m:
            break
        rep, hit = _repulsion(x, centers, influence, body, params.v_rep_m3_s)
        if hit >= 0:
            raise PlanningError(
                f"APF path entered obstacle {hit} (centre "
                f"{np.round(centers[hit], 4).tolist()}) at {np.round(x, 4).tolist()}, "
                f"iteration {it}: reduce dt_s or v_max_m_s",
                position_m=x,
                iteration=it,
            )
        step = (_attraction(x, goal, params) + rep) * params.dt_s
        length = float(np.linalg.norm(step))
        if length > step_max:
            step *= step_max / length
        x = x + step
        path.append(x)
        if it >= window:
            past = path[-1 - window]
            moved = float(np.linalg.norm(x - past))
            if moved < min(params.stall_min_progress_m, 0.5 * dist_goal):
                travelled = float(
                    np.sum(np.linalg.norm(np.diff(np.asarray(path[-1 - window :]), axis=0), axis=1))
                )
                kind = (
                    "oscillating (reduce dt_s)"
                    if travelled > 4.0 * max(moved, params.stall_min_progress_m)
                    else "at a local minimum or saddle of the potential"
                )
                raise PlanningError(
                    f"APF stalled {kind} at {np.round(x, 4).tolist()} after {it} iterations, "
                    f"{dist_goal:.4f} m from the goal: net motion {moved:.2e} m "
                    f"(path {travelled:.2e} m) over the last {window} steps",
                    position_m=x,
                    iteration=it,
                )
    else:
        raise PlanningError(
            f"APF reached max_iter={params.max_iter} at {np.round(x, 4).tolist()}, "
            f"{float(np.linalg.norm(goal - x)):.4f} m from the goal",
            position_m=x,
            iteration=params.max_iter,
        )
    if np.linalg.norm(path[-1] - goal) < 1e-12 and len(path) >= 2:
        path[-1] = goal
    else:
        path.append(goal)
    return np.asarray(path, dtype=float)
