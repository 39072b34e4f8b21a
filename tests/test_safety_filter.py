"""Safety filter (controller.safety_filter): behaviour on both robots.

States are built by hand as in the law tests: robot updated at q, sphere obstacles, region
distances and speed-grown influence radii from that one state. ``python
tests/test_safety_filter.py`` prints the timing of ``SafetyFilter.apply`` on the iiwa.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers

from controller.safety_filter import (
    REASON_INFEASIBLE,
    REASON_NON_FINITE,
    FilterInputError,
    FilterParams,
    FilterResult,
    SafetyFilter,
    build_filter_problem,
)
from robots import RobotModel, load_robot
from tasks.geometry import region_distances
from tasks.joint_limits import JointLimits
from tasks.obstacles import ObstacleSet
from tasks.orientation_lock import orientation_lock
from tasks.reference_sample import ReferenceSample
from tasks.repulsion import RepulsionParams, influence_radius
from tasks.velocity_damper import DamperParams, velocity_damper

DT = 0.002
GAMMA = 0.5
ROBOTS = ("ur5", "iiwa14")
PARAMS = FilterParams()
REPULSION = RepulsionParams()
D_S = PARAMS.d_safe_m
TOL = 1e-9
#: Second-order integration error of the distance over one tick, m. The damper rows bound
#: the first-order change ``ḋ dt``; the true distance one tick later also moves by
#: ``½ d̈ dt²``. With constant q̇ over the tick, a region point accelerates at most at
#: ``ω² ρ`` (ω ≤ Σ|q̇_i| the fastest link's angular speed, ρ its distance to the joint axes)
#: and a moving capsule's closest point drifts, adding ``ω² D`` of the same form; the
#: obstacles move at constant velocity. The random states below keep Σ|q̇_i| ≲ 5 rad/s near
#: the obstacles, ρ + D ≲ 1.5 m: ½ (2 ms)² · 25 · 1.5 ≈ 7.5e-5 m, rounded up to 1e-4 m.
INTEGRATION_ERROR_M = 1e-4


# ----------------------------------------------------------------------------- helpers


@dataclass
class Scene:
    """One tick's state: the robot updated at q, obstacles, distances and radii."""

    robot: RobotModel
    q: np.ndarray
    dq_prev: np.ndarray
    obstacles: ObstacleSet
    mode: str = "full"
    reference: ReferenceSample | None = None

    def __post_init__(self) -> None:
        self.update()

    def update(self) -> None:
        self.robot.update(self.q)
        a, b = self.robot.region_segments()
        self.distances = region_distances(a, b, self.robot.region_radius_m, self.obstacles)
        self.r_eff = influence_radius(self.distances, self.obstacles, REPULSION)

    def kwargs(self) -> dict:
        return {
            "q": self.q,
            "dq_prev": self.dq_prev,
            "dt_s": DT,
            "distances": self.distances,
            "obstacles": self.obstacles,
            "r_eff_m": self.r_eff,
            "mode": self.mode,
            "reference": self.reference,
        }


def _limits(robot: RobotModel) -> JointLimits:
    return JointLimits(
        robot.q_min_rad, robot.q_max_rad, robot.dq_max_rad_s, robot.ddq_max_rad_s2, DT, GAMMA
    )


def _filter(robot: RobotModel, params: FilterParams = PARAMS) -> SafetyFilter:
    return SafetyFilter(robot, params, _limits(robot))


def _apply(scene: Scene, dq_law: np.ndarray) -> FilterResult:
    return _filter(scene.robot).apply(dq_law, **scene.kwargs())


def _problem(scene: Scene, dq_law: np.ndarray) -> qpsolvers.Problem:
    robot = scene.robot
    return build_filter_problem(robot, PARAMS, _limits(robot), dq_law, **scene.kwargs())


def _region_point(robot: RobotModel, k: int, t: float) -> np.ndarray:
    a, b = robot.region_segments()
    return a[k] + t * (b[k] - a[k])


def _obstacle_at(
    robot: RobotModel,
    k: int,
    t: float,
    direction: np.ndarray,
    gap_m: float,
    radius_m: float = 0.02,
    velocity_m_s: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """(centre, velocity, radius) of a sphere ``gap_m`` off region k's axis point at t."""
    u = direction / np.linalg.norm(direction)
    centre = _region_point(robot, k, t) + u * (robot.region_radius_m[k] + radius_m + gap_m)
    v = np.zeros(3) if velocity_m_s is None else np.asarray(velocity_m_s, float)
    return centre, v, radius_m


def _obstacle_set(spheres: list[tuple[np.ndarray, np.ndarray, float]]) -> ObstacleSet:
    return ObstacleSet(
        np.array([s[0] for s in spheres]),
        np.array([s[1] for s in spheres]),
        np.array([s[2] for s in spheres]),
    )


def _perpendicular(robot: RobotModel, k: int, rng: np.random.Generator) -> np.ndarray:
    """A random unit direction perpendicular to region k's axis (any for a sphere)."""
    a, b = robot.region_segments()
    u = rng.normal(size=3)
    axis = b[k] - a[k]
    if np.linalg.norm(axis) > 1e-9:
        axis = axis / np.linalg.norm(axis)
        u -= axis * (u @ axis)
    return u / np.linalg.norm(u)


def _clear_direction(robot: RobotModel, k: int, gap_m: float, seed: int) -> np.ndarray:
    """A direction off region k where a sphere ``gap_m`` away is closest to region k alone."""
    rng = np.random.default_rng(seed)
    a, b = robot.region_segments()
    for _ in range(1000):
        u = _perpendicular(robot, k, rng)
        d = region_distances(
            a, b, robot.region_radius_m, _obstacle_set([_obstacle_at(robot, k, 1.0, u, gap_m)])
        ).dist_m[:, 0]
        if int(np.argmin(d)) == k and np.sort(d)[1] > gap_m + 0.02:
            return u
    raise AssertionError(f"no clear direction off region {k}")


def _random_q(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    lo = np.maximum(robot.q_min_rad, -np.pi)
    hi = np.minimum(robot.q_max_rad, np.pi)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    return mid + 0.9 * half * rng.uniform(-1.0, 1.0, robot.nq)


def _random_scene(robot: RobotModel, rng: np.random.Generator, *, grazing: bool = False) -> Scene:
    """1-4 spheres near random regions, every pair at least d_s apart, moving up to ~0.2 m/s.

    The previous command is random, up to 10 % of the speed limits; with ``grazing`` it also
    drives the closest pair at about the speed its damper row allows (from 1 cm/s slower to
    4 mm/s faster), the band where one tick of the acceleration limits can obey the row.
    """
    while True:
        q = _random_q(robot, rng)
        robot.update(q)
        spheres = []
        for _ in range(int(rng.integers(1, 5))):
            k = int(rng.integers(len(robot.region_names)))
            spheres.append(
                _obstacle_at(
                    robot,
                    k,
                    float(rng.uniform()),
                    _perpendicular(robot, k, rng),
                    float(rng.uniform(D_S, 0.12)),
                    float(rng.uniform(0.0, 0.05)),
                    rng.normal(size=3) * 0.05,
                )
            )
        obstacles = _obstacle_set(spheres)
        a, b = robot.region_segments()
        if region_distances(a, b, robot.region_radius_m, obstacles).dist_m.min() >= D_S:
            break
    dq_prev = rng.uniform(-0.1, 0.1, robot.nq) * robot.dq_max_rad_s
    scene = Scene(robot, q, dq_prev, obstacles)
    if grazing:
        k, j = scene.distances.closest()
        n_hat = scene.distances.normal[k, j]
        J_p = robot.region_point_jacobian(k, scene.distances.t[k, j])
        g = -n_hat @ J_p  # the pair's damper row
        if g @ g < 1e-6:
            return scene  # a region (almost) on the base: the command cannot move it
        r_eff = scene.r_eff[k, j]
        d = scene.distances.dist_m[k, j]
        h = PARAMS.xi_m_s * (d - PARAMS.d_margin_m) / (r_eff - PARAMS.d_margin_m)
        h -= n_hat @ obstacles.velocity_m_s[j]
        target = h + rng.uniform(-0.01, 0.004)
        scene.dq_prev = dq_prev + g * (target - g @ dq_prev) / (g @ g)
    return scene


def _bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    b = _limits(scene.robot).velocity_bounds(scene.q, scene.dq_prev)
    return b.lower, b.upper


def _next_distances(scene: Scene, dq: np.ndarray) -> np.ndarray:
    """(K, M) true distances one tick later: robot at q + q̇ dt, obstacles at p + v dt."""
    robot = scene.robot
    robot.update(scene.q + dq * DT)
    obs = scene.obstacles
    moved = ObstacleSet(obs.position_m + obs.velocity_m_s * DT, obs.velocity_m_s, obs.radius_m)
    a, b = robot.region_segments()
    d = region_distances(a, b, robot.region_radius_m, moved).dist_m
    robot.update(scene.q)
    return d


def _lock_scene(robot: RobotModel, rng: np.random.Generator) -> Scene:
    """Reduced mode: a goal orientation a few degrees off, the previous command on the lock."""
    scene = _random_scene(robot, rng)
    T = robot.T_world_tool()
    R_d = pin.exp3(rng.normal(size=3) * 0.02) @ T[:3, :3]
    w_d = rng.normal(size=3) * 0.05
    scene.reference = ReferenceSample(T[:3, 3].copy(), R_d, np.zeros(3), w_d)
    scene.mode = "reduced"
    J_o = robot.tool_jacobian()[3:]
    b = orientation_lock(J_o, T[:3, :3], R_d, w_d, PARAMS.k_o).b
    null = np.eye(robot.nq) - np.linalg.pinv(J_o) @ J_o
    scene.dq_prev = np.linalg.pinv(J_o) @ b + null @ rng.normal(size=robot.nq) * 0.1
    return scene


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("name", ROBOTS)
def test_safe_proposal_passes_bit_identical(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(10)
    q = robot.q_home_rad.copy()
    robot.update(q)
    k = len(robot.region_names) - 1  # the tool region
    # Two obstacles inside their influence radius: the damper rows are real, not padding.
    spheres = [
        _obstacle_at(robot, k, 1.0, _perpendicular(robot, k, rng), gap) for gap in (0.06, 0.1)
    ]
    scene = Scene(robot, q, rng.uniform(-0.1, 0.1, robot.nq), _obstacle_set(spheres))
    lower, upper = _bounds(scene)
    filt = _filter(robot)
    checked = 0
    for _ in range(20):
        dq_law = lower + rng.uniform(0.0, 1.0, robot.nq) * (upper - lower)
        problem = _problem(scene, dq_law)
        if (problem.G[:, :-1] @ dq_law > problem.h).any():
            continue  # this draw violates a damper row: not a safe proposal
        res = filt.apply(dq_law, **scene.kwargs())
        assert res.feasible and not res.intervened and res.correction_rad_s == 0.0
        assert res.n_rows == problem.G.shape[0] >= 2
        assert res.dq.tobytes() == dq_law.tobytes()
        checked += 1
    assert checked >= 10


@pytest.mark.parametrize("name", ROBOTS)
def test_damper_rows_are_the_velocity_damper_with_the_margin(name, robot_factory):
    """The filter's rows equal tasks.velocity_damper's, built with d_s + margin."""
    robot = robot_factory(name)
    rng = np.random.default_rng(11)
    for _ in range(10):
        scene = _random_scene(robot, rng)
        problem = _problem(scene, np.zeros(robot.nq))
        rows = velocity_damper(
            scene.distances,
            scene.obstacles,
            robot.region_point_jacobians,
            DamperParams(xi_m_s=PARAMS.xi_m_s, d_safe_m=PARAMS.d_margin_m),
            nq=robot.nq,
            r_eff_m=scene.r_eff,
        )
        np.testing.assert_allclose(problem.G[:, :-1], rows.constraint.G, atol=1e-15)
        np.testing.assert_allclose(problem.h, rows.constraint.h, atol=1e-15)
        # The slack column: -1 on the rows of pairs outside d_s + margin, 0 inside.
        outside = rows.dist_m >= PARAMS.d_margin_m
        np.testing.assert_array_equal(problem.G[:, -1], np.where(outside, -1.0, 0.0))


@pytest.mark.parametrize("name", ROBOTS)
def test_unsafe_proposal_becomes_the_closest_safe_command(name, robot_factory):
    robot = robot_factory(name)
    q = robot.q_home_rad.copy()
    robot.update(q)
    k = len(robot.region_names) - 1
    u = _clear_direction(robot, k, D_S + 0.005, seed=12)
    obstacles = _obstacle_set([_obstacle_at(robot, k, 1.0, u, D_S + 0.005)])
    # The tool region already moves into the obstacle at 2 cm/s (the damper allows 1.7 cm/s
    # at this distance; within one tick the acceleration limits can take off ~5 mm/s); the
    # law keeps going.
    J_p = robot.region_point_jacobian(k, 1.0)
    dq_law = np.linalg.pinv(J_p) @ (0.02 * u)  # towards the obstacle (it is at +u)
    scene = Scene(robot, q, dq_law.copy(), obstacles)
    res = _apply(scene, dq_law)
    assert res.feasible and res.intervened and res.n_rows >= 1
    problem = _problem(scene, dq_law)
    assert (problem.G[:, :-1] @ dq_law > problem.h + 1e-3).any()  # it breaks the damper
    ref = qpsolvers.solve_qp(
        problem.P,
        problem.q,
        problem.G,
        problem.h,
        lb=problem.lb,
        ub=problem.ub,
        solver="daqp",
    )
    np.testing.assert_allclose(res.dq, ref[:-1], atol=1e-6)
    assert res.slack_m_s <= 1e-9 and ref[-1] <= 1e-6  # the damper holds without slack
    assert (problem.G[:, :-1] @ res.dq <= problem.h + TOL).all()
    assert res.correction_rad_s == pytest.approx(np.abs(res.dq - dq_law).max())
    assert _next_distances(scene, res.dq).min() >= D_S


@pytest.mark.parametrize("name", ROBOTS)
def test_approaching_obstacle_makes_a_still_arm_retreat(name, robot_factory):
    robot = robot_factory(name)
    q = robot.q_home_rad.copy()
    robot.update(q)
    k = len(robot.region_names) - 1
    u = _clear_direction(robot, k, D_S + 0.003, seed=13)
    # 2 mm outside d_s + margin, closing at 1 cm/s: the damper allows 8 mm/s, so it demands
    # a 2 mm/s retreat (from rest, one tick of the acceleration limits gives ~5 mm/s).
    obstacles = _obstacle_set([_obstacle_at(robot, k, 1.0, u, D_S + 0.002, velocity_m_s=-0.01 * u)])
    scene = Scene(robot, q, np.zeros(robot.nq), obstacles)
    res = _apply(scene, np.zeros(robot.nq))
    assert res.feasible and res.intervened
    kc, jc = scene.distances.closest()
    n_hat = scene.distances.normal[kc, jc]
    J_p = robot.region_point_jacobian(kc, scene.distances.t[kc, jc])
    assert n_hat @ J_p @ res.dq > 0.0  # the robot point moves away from the obstacle


@pytest.mark.parametrize("name", ROBOTS)
def test_random_states_keep_d_s_one_tick_later_and_the_joint_bounds(name, robot_factory):
    """100 seeded states per robot; on every feasible one, one tick later (robot at
    q + q̇ dt, obstacles at p + v dt) every pair keeps ``min(d, d_s + margin)`` up to the
    integration error, so no pair ends below d_s by more than it."""
    robot = robot_factory(name)
    rng = np.random.default_rng(14 + len(name))
    filt = _filter(robot)
    feasible = damper_bound = 0
    worst_m = -np.inf  # largest min(d, d_m) - d_next seen
    for i in range(100):
        grazing = i % 2 == 1
        scene = _random_scene(robot, rng, grazing=grazing)
        if grazing:  # around the acceleration window, a little beyond it
            lower, upper = _bounds(scene)
            reach = robot.ddq_max_rad_s2 * DT
            dq_law = rng.uniform(lower - reach, upper + reach)
        else:  # anywhere within the speed limits
            dq_law = rng.uniform(-1.0, 1.0, robot.nq) * robot.dq_max_rad_s
        res = filt.apply(dq_law, **scene.kwargs())
        assert np.isfinite(res.dq).all()
        if not res.feasible:
            continue
        feasible += 1
        lower, upper = _bounds(scene)
        assert (res.dq >= lower - TOL).all() and (res.dq <= upper + TOL).all()
        problem = _problem(scene, dq_law)
        x = np.append(res.dq, res.slack_m_s)
        assert (problem.G @ x <= problem.h + PARAMS.accept_tol).all()
        if (np.abs(problem.G @ x - problem.h) < 1e-7).any():
            damper_bound += 1
        keep = np.minimum(scene.distances.dist_m, PARAMS.d_margin_m)
        d_next = _next_distances(scene, res.dq)
        worst_m = max(worst_m, float((keep - d_next).max()))
        assert (d_next >= keep - INTEGRATION_ERROR_M).all()
        assert d_next.min() >= D_S - INTEGRATION_ERROR_M
    assert feasible >= 50, f"only {feasible} of 100 states feasible"
    assert damper_bound >= 5, f"a damper row bound the command in only {damper_bound} states"
    print(f"{name}: {feasible} feasible, worst loss below min(d, d_m) {worst_m * 1e6:.2f} um")


@pytest.mark.parametrize("name", ROBOTS)
def test_reduced_mode_holds_the_orientation_lock(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(15)
    filt = _filter(robot)
    feasible = 0
    for _ in range(30):
        scene = _lock_scene(robot, rng)
        lower, upper = _bounds(scene)
        dq_law = lower + rng.uniform(0.0, 1.0, robot.nq) * (upper - lower)
        res = filt.apply(dq_law, **scene.kwargs())
        if not res.feasible:
            continue
        feasible += 1
        robot.update(scene.q)
        T = robot.T_world_tool()
        ref = scene.reference
        lock = orientation_lock(
            robot.tool_jacobian()[3:], T[:3, :3], ref.R, ref.w_rad_s, PARAMS.k_o
        )
        np.testing.assert_allclose(lock.A @ res.dq, lock.b, rtol=0.0, atol=TOL)
        assert (res.dq >= lower - TOL).all() and (res.dq <= upper + TOL).all()
        assert res.intervened  # a random proposal is off the lock
    assert feasible >= 20


@pytest.mark.parametrize("name", ROBOTS)
def test_non_finite_input_is_unsafe_with_a_finite_command(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(16)
    filt = _filter(robot)
    scene = _random_scene(robot, rng)
    n = robot.nq
    bad_law = np.zeros(n)
    bad_law[2] = np.nan
    results = [filt.apply(bad_law, **scene.kwargs())]
    inf_law = np.zeros(n)
    inf_law[0] = np.inf
    results.append(filt.apply(inf_law, **scene.kwargs()))
    # The obstacle set goes bad after validation (its arrays are not frozen): a NaN position
    # (distances NaN) and a NaN velocity (radii NaN; distances still finite).
    for field in ("position_m", "velocity_m_s"):
        obs = scene.obstacles
        broken = ObstacleSet(obs.position_m.copy(), obs.velocity_m_s.copy(), obs.radius_m)
        getattr(broken, field)[0, 1] = np.nan
        bad = Scene(robot, scene.q, scene.dq_prev, broken)
        results.append(filt.apply(np.zeros(n), **bad.kwargs()))
    for res in results:
        assert not res.feasible and res.reason == REASON_NON_FINITE
        assert np.isfinite(res.dq).all()
    with pytest.raises(FilterInputError):
        _problem(scene, bad_law)


@pytest.mark.parametrize("name", ROBOTS)
def test_obstacle_too_fast_to_flee_is_infeasible(name, robot_factory):
    robot = robot_factory(name)
    q = robot.q_home_rad.copy()
    robot.update(q)
    k = len(robot.region_names) - 1
    u = _clear_direction(robot, k, 0.5 * D_S, seed=17)
    # Inside d_s, closing at 5 m/s.
    obstacles = _obstacle_set([_obstacle_at(robot, k, 1.0, u, 0.5 * D_S, velocity_m_s=-5.0 * u)])
    scene = Scene(robot, q, np.zeros(robot.nq), obstacles)
    res = _apply(scene, np.zeros(robot.nq))
    assert not res.feasible and res.reason == REASON_INFEASIBLE
    assert np.isfinite(res.dq).all()


# ----------------------------------------------------------------------------- timing


def _timing() -> None:  # pragma: no cover - run by hand
    """Median and p99 of ``SafetyFilter.apply`` on the iiwa with 4 obstacles, µs."""
    import time

    robot = load_robot("iiwa14")
    rng = np.random.default_rng(0)
    filt = _filter(robot)
    for label, qp in (("QP", True), ("safe pass", False)):
        times = []
        solved = 0
        while len(times) < 20000:
            scene = _random_scene(robot, rng)
            while len(scene.obstacles) != 4:
                scene = _random_scene(robot, rng)
            lower, upper = _bounds(scene)
            dq_law = lower + rng.uniform(0.0, 1.0, robot.nq) * (upper - lower)
            res = filt.apply(dq_law, **scene.kwargs())
            if qp and not res.intervened:
                continue
            x = dq_law if qp else res.dq
            if not qp and not res.feasible:
                continue
            kwargs = scene.kwargs()
            for _ in range(200):
                t0 = time.perf_counter()
                out = filt.apply(x, **kwargs)
                times.append(time.perf_counter() - t0)
            solved += out.feasible
        us = np.array(times) * 1e6
        print(
            f"{label}: median {np.median(us):.1f} us, p99 {np.percentile(us, 99):.1f} us "
            f"({len(us)} calls on {len(us) // 200} states)"
        )


if __name__ == "__main__":  # pragma: no cover
    _timing()


@pytest.mark.parametrize("name", ROBOTS)
def test_objective_is_the_weighted_tool_space_distance_to_the_proposal(name, robot_factory):
    """P and q against the formula, computed apart from the filter's buffers:
    ``½xᵀPx + qᵀx`` over ``x = [q̇; s]`` is ``‖W J (q̇ − q̇_law)‖² + μ‖q̇ − q̇_law‖²`` + the
    slack's penalty, up to a constant."""
    robot = robot_factory(name)
    rng = np.random.default_rng(5)
    scene = _random_scene(robot, rng)
    dq_law = rng.uniform(-0.2, 0.2, robot.nq)
    problem = _problem(scene, dq_law)
    n = robot.nq
    robot.update(scene.q)
    W = np.diag([PARAMS.w_position] * 3 + [PARAMS.w_orientation] * 3)
    WJ = W @ robot.tool_jacobian()
    H = 2.0 * (WJ.T @ WJ + PARAMS.mu * np.eye(n))
    np.testing.assert_allclose(problem.P[:n, :n], H, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(problem.q[:n], -H @ dq_law, rtol=1e-12, atol=1e-14)
    assert problem.P[n, n] == 2.0 * PARAMS.slack_weight and problem.q[n] == PARAMS.slack_weight
    np.testing.assert_array_equal(problem.P[:n, n], 0.0)
