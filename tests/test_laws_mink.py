"""The mink peer: its MuJoCo model against pinocchio, and the law in closed loop."""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path

import mink
import mujoco
import numpy as np
import pytest
import qpsolvers

from controller.errors import ConfigError
from controller.laws import LawStatus, make_law
from controller.laws.base import TickState
from controller.laws.mink_law import ADMISSION_LEARN, ADMISSION_WINDOW, BOX_RESIDUAL_RAD, MinkLaw
from controller.params import ControlParams
from robots import RobotModel, load_robot
from robots.mujoco_model import build_mujoco_model
from tasks.ee_tracking import ee_tracking, pose_error
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

DT = 0.002
ROBOTS = [("iiwa14", None), ("ur5", "gripper_210mm")]


def _site_pose(model: mujoco.MjModel, data: mujoco.MjData, site: str) -> np.ndarray:
    sid = model.site(site).id
    T = np.eye(4)
    T[:3, :3] = data.site_xmat[sid].reshape(3, 3)
    T[:3, 3] = data.site_xpos[sid]
    return T


def _capsule_ends(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """(2, 3) world axis endpoints of a capsule geom (both the centre for a sphere)."""
    p = data.geom_xpos[g]
    if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.array([p, p])
    axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g, 1]
    return np.array([p - axis, p + axis])


@pytest.mark.parametrize(("name", "tool"), ROBOTS)
def test_mujoco_kinematics_equal_pinocchio(name: str, tool: str | None) -> None:
    robot = load_robot(name, tool=tool)
    mj = build_mujoco_model(robot, n_obstacles=2)
    model = mj.model
    data = mujoco.MjData(model)
    assert mj.joint_names == robot.joint_names
    np.testing.assert_array_equal(model.jnt_range, np.c_[robot.q_min_rad, robot.q_max_rad])
    radius = model.geom_size[mj.region_geom_ids, 0]
    np.testing.assert_array_equal(radius, robot.region_radius_m)
    obstacles = ObstacleSet.from_points([[0.3, 0.2, 0.4], [-0.2, 0.4, 0.7]], radius_m=0.04)
    rng = np.random.default_rng(7)
    for _ in range(30):
        q = rng.uniform(robot.q_min_rad, robot.q_max_rad)
        robot.update(q)
        data.qpos[:] = q
        mj.set_obstacles(data, obstacles.position_m, obstacles.radius_m)
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(
            _site_pose(model, data, mj.tool_site), robot.T_world_tool(), atol=1e-9
        )
        a, b = robot.region_segments()
        for k, g in enumerate(mj.region_geom_ids):
            ends = _capsule_ends(model, data, g)
            if not np.allclose(ends[0], a[k], atol=1e-9):
                ends = ends[::-1]
            np.testing.assert_allclose(ends, np.array([a[k], b[k]]), atol=1e-9)
        # MuJoCo's capsule-sphere distance is veer's region distance.
        dist = region_distances(a, b, robot.region_radius_m, obstacles).dist_m
        fromto = np.empty(6)
        for k, g in enumerate(mj.region_geom_ids):
            for j, o in enumerate(mj.obstacle_geom_ids):
                d = mujoco.mj_geomDistance(model, data, g, o, 10.0, fromto)
                assert d == pytest.approx(dist[k, j], abs=1e-9)


def test_obstacle_geoms_collide_only_with_robot_geoms() -> None:
    mj = build_mujoco_model(load_robot("ur5"), n_obstacles=3)
    model = mj.model
    robot_geoms = set(mj.region_geom_ids.tolist())
    obstacle_geoms = set(mj.obstacle_geom_ids.tolist())
    assert robot_geoms | obstacle_geoms == set(range(model.ngeom))
    for g1 in range(model.ngeom):
        for g2 in range(g1 + 1, model.ngeom):
            collide = bool(
                model.geom_contype[g1] & model.geom_conaffinity[g2]
                or model.geom_contype[g2] & model.geom_conaffinity[g1]
            )
            one_each = (g1 in robot_geoms) != (g2 in robot_geoms)
            assert collide == one_each
    # mink keeps every region x obstacle pair: the mocap bodies are not welded to the world.
    law = MinkLaw(load_robot("ur5"), ControlParams(), n_obstacles=3)
    assert law.collision_pairs == len(mj.region_geom_ids) * 3


def test_mujoco_model_is_rerooted_at_the_base_frame(tmp_path: Path) -> None:
    """A base frame offset from the URDF root: MuJoCo's world follows pinocchio's."""
    src = Path(load_robot("ur5").urdf_path).parent
    dst = tmp_path / "ur5_offset"
    shutil.copytree(src, dst)
    urdf = dst / "ur5.urdf"
    text = urdf.read_text()
    fixed = '<child link="base_link"/>\n    <origin xyz="0 0 0" rpy="0 0 0"/>'
    assert fixed in text
    urdf.write_text(
        text.replace(
            fixed, '<child link="base_link"/>\n    <origin xyz="0.1 -0.2 0.3" rpy="0.3 0 2.0"/>'
        )
    )
    toml = dst / "robot.toml"
    toml.write_text(toml.read_text().replace('base_frame = "base"', 'base_frame = "base_link"'))
    robot = load_robot(dst)
    mj = build_mujoco_model(robot, n_obstacles=0)
    data = mujoco.MjData(mj.model)
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(robot.q_min_rad, robot.q_max_rad)
        robot.update(q)
        data.qpos[:] = q
        mujoco.mj_kinematics(mj.model, data)
        np.testing.assert_allclose(
            _site_pose(mj.model, data, mj.tool_site), robot.T_world_tool(), atol=1e-9
        )


# ---------------------------------------------------------------------------- the law


def _state(
    robot: RobotModel,
    q: np.ndarray,
    ref: ReferenceSample,
    obstacles: ObstacleSet | None = None,
    mode: str = "full",
    t_s: float = 0.0,
) -> TickState:
    robot.update(q)
    obstacles = ObstacleSet.empty() if obstacles is None else obstacles
    distances = None
    if len(obstacles):
        a, b = robot.region_segments()
        distances = region_distances(a, b, robot.region_radius_m, obstacles)
    return TickState(t_s, DT, q, np.zeros(robot.nq), robot, ref, obstacles, distances, mode)


def _hold(robot: RobotModel, q: np.ndarray) -> ReferenceSample:
    robot.update(q)
    T = robot.T_world_tool().copy()
    return ReferenceSample(T[:3, 3], T[:3, :3], np.zeros(3), np.zeros(3))


def _line(p0: np.ndarray, R: np.ndarray, v: np.ndarray, t_s: float) -> ReferenceSample:
    return ReferenceSample(p0 + v * t_s, R, v, np.zeros(3))


@pytest.mark.parametrize(("name", "tool"), ROBOTS)
@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_satisfied_task_gives_zero_velocity(name: str, tool: str | None, mode: str) -> None:
    robot = load_robot(name, tool=tool)
    law = MinkLaw(robot, ControlParams())
    q = robot.q_home_rad.copy()
    out = law.compute(_state(robot, q, _hold(robot, q), mode=mode))
    assert out.status == "ok"
    assert out.solve_time_s > 0.0
    np.testing.assert_allclose(out.dq, 0.0, atol=1e-9)


def test_one_tick_is_the_clik_law() -> None:
    """Far from limits and obstacles: J dq = v_d + k_e e (the gain mapping, to first order)."""
    robot = load_robot("iiwa14")
    params = ControlParams()
    law = MinkLaw(robot, params)
    q = robot.q_home_rad.copy()
    ref0 = _hold(robot, q)
    w = np.array([0.0, 0.05, 0.02])
    R = ref0.R @ mink.SO3.exp(np.array([0.004, -0.002, 0.003])).as_matrix()
    ref = ReferenceSample(
        ref0.p_m + np.array([0.004, -0.003, 0.002]), R, np.array([0.05, 0.02, -0.03]), w
    )
    out = law.compute(_state(robot, q, ref))
    expected = ee_tracking(robot.tool_jacobian(), robot.T_world_tool(), ref, params.k_e)
    achieved = robot.tool_jacobian() @ out.dq
    np.testing.assert_allclose(achieved, expected.target_velocity, atol=1e-3)
    assert np.linalg.norm(achieved - expected.target_velocity) < 0.01 * np.linalg.norm(
        expected.target_velocity
    )


@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_tracking_a_moving_reference_reduces_the_error(mode: str) -> None:
    robot = load_robot("iiwa14")
    law = MinkLaw(robot, ControlParams())
    q = robot.q_home_rad.copy()
    start = _hold(robot, q)
    p0 = start.p_m + np.array([0.03, -0.02, 0.02])  # start 4 cm off the reference
    v = np.array([0.0, 0.1, -0.05])

    def error(t: float) -> float:
        ref = _line(p0, start.R, v, t)
        robot.update(q)
        return float(np.linalg.norm(pose_error(robot.T_world_tool(), ref.p_m, ref.R)))

    e0 = error(0.0)
    for i in range(200):
        t = i * DT
        out = law.compute(_state(robot, q, _line(p0, start.R, v, t), mode=mode, t_s=t))
        assert out.status == "ok"
        q = q + out.dq * DT
        if mode == "reduced":  # the orientation is a hard equality: it stays put
            robot.update(q)
            tilt = pose_error(robot.T_world_tool(), start.p_m, start.R)[3:]
            assert np.linalg.norm(tilt) < 1e-4
    e_end = error(200 * DT)
    # First order with k_e = 5/s: e^-2 = 0.135 after 0.4 s; the feed-forward adds no lag.
    assert e_end < 0.2 * e0


def test_velocity_limits_hold_on_a_far_target() -> None:
    robot = load_robot("ur5", tool="gripper_210mm")
    law = MinkLaw(robot, ControlParams(k_e=50.0))
    q = robot.q_home_rad.copy()
    far = _hold(robot, q)
    far = ReferenceSample(
        far.p_m + np.array([-0.4, 0.3, 0.3]), far.R, np.array([-1.0, 1.0, 1.0]), far.w_rad_s
    )
    saturated = False
    for _ in range(50):
        out = law.compute(_state(robot, q, far))
        assert out.status == "ok"
        assert np.all(np.abs(out.dq) <= robot.dq_max_rad_s * (1 + 1e-6) + 1e-9)
        saturated |= bool(np.any(np.abs(out.dq) > 0.99 * robot.dq_max_rad_s))
        q = q + out.dq * DT
    assert saturated  # the test reached the limit


@pytest.mark.parametrize(("name", "tool"), ROBOTS)
def test_static_obstacle_on_the_path_is_not_crossed(name: str, tool: str | None) -> None:
    robot = load_robot(name, tool=tool)
    params = ControlParams()
    law = MinkLaw(robot, params)
    q = robot.q_home_rad.copy()
    start = _hold(robot, q)
    direction = np.array([0.0, 1.0, 0.0])
    obstacle = ObstacleSet.from_points([start.p_m + 0.30 * direction], radius_m=0.05)
    v = 0.4 * direction  # the reference runs straight through the obstacle
    d_min = np.inf
    for i in range(400):
        t = i * DT
        out = law.compute(_state(robot, q, _line(start.p_m, start.R, v, t), obstacle, t_s=t))
        assert out.status == "ok"
        q = q + out.dq * DT
        robot.update(q)
        a, b = robot.region_segments()
        dist = region_distances(a, b, robot.region_radius_m, obstacle).dist_m
        d_min = min(d_min, float(dist.min()))
    # mink lets the distance dip below d_min by at most about one tick of motion.
    assert d_min >= params.d_safe_m - 2e-3
    assert d_min < params.d_safe_m + 5e-3  # the limit was reached, not avoided by luck


def test_growing_obstacles_keep_the_collision_limit_exact() -> None:
    """More obstacles than slots rebuild the model; larger radii refresh the broadphase."""
    robot = load_robot("iiwa14")
    law = MinkLaw(robot, ControlParams())
    q = robot.q_home_rad.copy()
    ref = _hold(robot, q)
    p_tool = ref.p_m
    centres = p_tool + np.array([[0.0, 0.35, 0.0], [0.0, -0.4, 0.1], [0.3, 0.0, 0.2]])
    for radius in (0.02, 0.2):
        obstacles = ObstacleSet.from_points(centres, radius_m=radius)
        law.compute(_state(robot, q, ref, obstacles))
        assert law.collision_pairs == len(robot.region_names) * 3
        (limit,) = [x for x in law.limits if isinstance(x, mink.CollisionAvoidanceLimit)]
        reference = mink.CollisionAvoidanceLimit(
            law.mujoco.model,
            [(list(law.mujoco.region_geom_names), list(law.mujoco.obstacle_geom_names))],
            minimum_distance_from_collisions=limit.minimum_distance_from_collisions,
            collision_detection_distance=limit.collision_detection_distance,
            broadphase=False,
        )
        got = limit.compute_qp_inequalities(law.configuration, DT)
        want = reference.compute_qp_inequalities(law.configuration, DT)
        order_got = np.lexsort(np.array(limit.geom_id_pairs).T)
        order_want = np.lexsort(np.array(reference.geom_id_pairs).T)
        np.testing.assert_array_equal(got.h[order_got], want.h[order_want])
        np.testing.assert_array_equal(got.G[order_got], want.G[order_want])
    assert np.isfinite(want.h).sum() > 0  # the large spheres are within reach


@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_the_solver_gets_minks_own_problem_with_bounds_and_without_inert_rows(mode: str) -> None:
    """``MinkLaw.problem`` against ``mink.build_ik`` with every limit as rows (what
    ``solve_ik`` hands qpsolvers): the joint rows as the tighter bound per joint, only the
    finite collision rows, the same objective and equalities, and the same optimum."""
    robot = load_robot("iiwa14")
    law = MinkLaw(robot, ControlParams(), n_obstacles=3)
    rng = np.random.default_rng(5)
    q0 = robot.q_home_rad.copy()
    # Two spheres near the tool (within the detection distance), one far from everything.
    offsets = np.array([[0.0, 0.15, 0.0], [0.12, 0.0, -0.08], [2.0, 2.0, 2.0]])
    for trial in range(8):
        q = q0 + rng.uniform(-0.2, 0.2, robot.nq)
        if trial == 0:
            q[0] = robot.q_max_rad[0] - 0.006  # the D5 tick: the two joint-1 rows 2.6e-5 apart
        here = _hold(robot, q)
        ref = ReferenceSample(here.p_m + 0.01, here.R, np.array([0.0, 0.1, 0.0]), np.zeros(3))
        obstacles = ObstacleSet.from_points(here.p_m + offsets, radius_m=0.03)
        out = law.compute(_state(robot, q, ref, obstacles, mode=mode))
        assert out.status is LawStatus.OK
        constraints = law._constraints if mode == "reduced" else None
        got = law.problem(DT, constraints)
        want = mink.build_ik(
            law.configuration, law._tasks, DT, ControlParams().qp.damping, law.limits, constraints
        )
        np.testing.assert_array_equal(got.P, want.P)
        np.testing.assert_array_equal(got.q, want.q)
        for g, w in ((got.A, want.A), (got.b, want.b)):
            assert (g is None) == (w is None) and (g is None or np.array_equal(g, w))
        n = robot.nq
        # want.G = [I; -I] (ConfigurationLimit), [I; -I] (VelocityLimit), collision rows.
        np.testing.assert_array_equal(got.ub, np.minimum(want.h[:n], want.h[2 * n : 3 * n]))
        np.testing.assert_array_equal(got.lb, -np.minimum(want.h[n : 2 * n], want.h[3 * n : 4 * n]))
        rest = np.isfinite(want.h[4 * n :])
        np.testing.assert_array_equal(got.G, want.G[4 * n :][rest])
        np.testing.assert_array_equal(got.h, want.h[4 * n :][rest])
        assert 0 < rest.sum() < rest.size  # some pairs near, some beyond the detection distance
        x_got = qpsolvers.solve_problem(got, solver="daqp").x
        x_want = qpsolvers.solve_problem(want, solver="daqp").x
        np.testing.assert_allclose(x_got, x_want, atol=1e-12, rtol=0.0)
        np.testing.assert_allclose(out.dq, x_got / DT, atol=1e-9, rtol=0.0)


def test_infeasible_problem_returns_nan_and_a_status() -> None:
    robot = load_robot("iiwa14")
    law = MinkLaw(robot, ControlParams())
    q = robot.q_home_rad.copy()
    ref = _hold(robot, q)
    q[1] = robot.q_max_rad[1] + 0.5  # far outside: the joint limit cannot be met in one tick
    out = law.compute(_state(robot, q, ref))
    assert out.status is LawStatus.SOLVER_FAILED
    # mink's ConfigurationLimit (back into range) and VelocityLimit (one tick of motion)
    # cannot both hold: no bound pair is left for the solver.
    assert out.detail == "mink: no solution, joint bounds cross (daqp)"
    assert out.dq.shape == (robot.nq,)
    assert np.all(np.isnan(out.dq))


def test_solvers_and_unknown_solver() -> None:
    robot = load_robot("ur5")
    assert make_law("mink", robot, ControlParams()).solver_name == "daqp"
    for solver in ("osqp", "proxqp"):
        assert MinkLaw(robot, ControlParams(), solver=solver).solver_name == solver
    with pytest.raises(ConfigError, match="daqp, osqp, proxqp"):
        make_law("mink", robot, ControlParams(), solver="quadprog")
    with pytest.raises(ConfigError, match=r"gains\.k_e"):
        MinkLaw(robot, ControlParams(k_e=0.0))


# ---------------------------------------------------------------------------- geometry="links"


def test_links_geometry_keeps_its_velocity_limit_near_obstacles() -> None:
    """The peer as mink's examples build it: a capsule per link, every pair checked."""
    robot = load_robot("iiwa14")
    law = MinkLaw(robot, ControlParams(k_e=50.0), n_obstacles=2, geometry="links")
    assert law.geometry == "links"
    assert law.collision_pairs == 7 * 2
    q = robot.q_home_rad.copy()
    far = _hold(robot, q)
    far = ReferenceSample(
        far.p_m + np.array([0.3, 0.3, -0.3]), far.R, np.array([1.0, 1.0, -1.0]), far.w_rad_s
    )
    start = _hold(robot, q).p_m
    obstacles = ObstacleSet.from_points([start + np.array([0.0, 0.0, 0.2]), far.p_m], radius_m=0.05)
    saturated = False
    active = 0
    for i in range(50):
        out = law.compute(_state(robot, q, far, obstacles, t_s=i * DT))
        assert out.status == "ok"
        assert np.all(np.abs(out.dq) <= robot.dq_max_rad_s * (1 + 1e-6) + 1e-9)
        saturated |= bool(np.any(np.abs(out.dq) > 0.99 * robot.dq_max_rad_s))
        rows = law.limits[2].compute_qp_inequalities(law.configuration, DT)
        active = max(active, int(np.isfinite(rows.h).sum()))
        q = q + out.dq * DT
    assert saturated  # the test reached the limit
    assert active > 0  # with link-obstacle rows in mink's problem
    data = law.configuration.data
    mj = law.mujoco
    np.testing.assert_array_equal(data.mocap_pos[mj.obstacle_mocap_ids], obstacles.position_m)


def test_unknown_geometry_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="regions, links"):
        MinkLaw(load_robot("ur5"), ControlParams(), geometry="mesh")


@pytest.mark.parametrize(
    ("excess_rad", "status"), [(0.5 * BOX_RESIDUAL_RAD, "ok"), (2.0 * BOX_RESIDUAL_RAD, "failed")]
)
def test_a_solver_residual_past_minks_own_box_is_clipped_and_a_gross_one_fails(
    monkeypatch: pytest.MonkeyPatch, excess_rad: float, status: str
) -> None:
    """mink's answer past its VelocityLimit by a residual is clipped into the box; by more
    than BOX_RESIDUAL_RAD of displacement it is a solver failure, never a proposal."""
    robot = load_robot("iiwa14")
    law = MinkLaw(robot, ControlParams())
    q = robot.q_home_rad.copy()
    v = robot.dq_max_rad_s.copy()
    v[3] += excess_rad / DT

    def solved(problem: qpsolvers.Problem, *args, **kwargs) -> qpsolvers.Solution:
        solution = qpsolvers.Solution(problem)
        solution.x, solution.found = v * DT, True  # mink's answer is the displacement v dt
        return solution

    monkeypatch.setattr(qpsolvers, "solve_problem", solved)
    out = law.compute(_state(robot, q, _hold(robot, q)))
    assert out.info["box_excess_rad"] == pytest.approx(excess_rad, rel=1e-9)
    if status == "ok":
        assert out.status is LawStatus.OK
        np.testing.assert_array_equal(out.dq, robot.dq_max_rad_s)
    else:
        assert out.status is LawStatus.SOLVER_FAILED
        assert "past its own limits" in out.detail
        assert np.isnan(out.dq).all()


# ----------------------------------------------------------------------------- deadline


def _timed(robot: RobotModel, q: np.ndarray, deadline_ns: int | None) -> TickState:
    """A tick's state holding the tool where it is (no obstacles), with ``deadline_ns``."""
    return dataclasses.replace(_state(robot, q, _hold(robot, q)), deadline_ns=deadline_ns)


def test_mink_is_not_started_when_its_ticks_take_longer_than_the_time_left(robot_factory):
    """mink's build cannot be stopped: with less time left than its ticks take, a tick does
    not start (a failure the tick replaces by DLS); one every ``retry_s`` starts anyway, and
    one that fits the time it had lets the next ones start again."""
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    q[1] += 0.3
    params = ControlParams()
    law = MinkLaw(robot, params, solver="daqp", retry_s=3600.0)
    # The first ADMISSION_LEARN ticks run whatever the time left: they measure mink.
    for _ in range(ADMISSION_LEARN - 1):
        assert law.compute(_timed(robot, q, None)).status is LawStatus.OK
    out = law.compute(_timed(robot, q, time.perf_counter_ns()))
    assert out.detail == "mink: time_limit_reached, no time left for the solve (daqp)"
    assert law.expected_tick_s > 0.0 and law.ticks_not_started == 0
    # 1 µs left (less than any tick of mink takes): not started, twice.
    for k in (1, 2):
        out = law.compute(_timed(robot, q, time.perf_counter_ns() + 1000))
        assert out.status is LawStatus.SOLVER_FAILED
        assert out.detail.startswith("mink: time_limit_reached, not started: its ticks take ~")
        assert np.isnan(out.dq).all()
        assert law.ticks_not_started == k
    # A second of time left: it starts, and gives the command it gives without a budget.
    free = MinkLaw(robot, params, solver="daqp").compute(_timed(robot, q, None))
    out = law.compute(_timed(robot, q, time.perf_counter_ns() + 10**9))
    assert out.status is LawStatus.OK
    np.testing.assert_array_equal(out.dq, free.dq)
    assert law.ticks_not_started == 2
    # With a retry interval that has passed, a tick starts even with no time left: the
    # probe (here it finds no time for the solve).
    probing = MinkLaw(robot, params, solver="daqp", retry_s=1e-9)
    for _ in range(ADMISSION_LEARN):
        probing.compute(_timed(robot, q, None))
    out = probing.compute(_timed(robot, q, time.perf_counter_ns()))
    assert out.detail == "mink: time_limit_reached, no time left for the solve (daqp)"
    assert probing.ticks_not_started == 0


def test_mink_probe_that_fits_starts_a_new_window(robot_factory):
    """A law measured slow is held off; a probe that fits the time it had replaces the slow
    measurements, and the next ticks start while they are expected to fit."""
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    params = ControlParams()
    for retry_s, probes in ((3600.0, False), (1e-9, True)):
        law = MinkLaw(robot, params, solver="daqp", retry_s=retry_s)
        for _ in range(ADMISSION_LEARN):
            law.compute(_timed(robot, q, None))
        for _ in range(ADMISSION_WINDOW):  # as if its ticks took 100 s each
            law._admission.ran(100.0, None)
        assert law.expected_tick_s == 100.0
        out = law.compute(_timed(robot, q, time.perf_counter_ns() + 10**10))  # 10 s left
        if not probes:
            assert "not started" in out.detail and law.ticks_not_started == 1
            continue
        assert out.status is LawStatus.OK and law.ticks_not_started == 0
        assert law.expected_tick_s < 1.0  # the probe's own time: the new window
        out = law.compute(_timed(robot, q, time.perf_counter_ns() + 10**10))
        assert out.status is LawStatus.OK and law.ticks_not_started == 0  # fits: it starts
        assert law.expected_tick_s < 1.0  # the 100 s ticks stay forgotten


def test_mink_is_not_started_at_1_4_times_the_time_left(robot_factory):
    """A tick expected to take 1.4 times the time left is held off (such ticks all ended
    late: mink at 1,000 points on a quiet machine); one expected at 1.2 times it starts."""
    robot = robot_factory("iiwa14", None)
    q = robot.q_home_rad.copy()
    law = MinkLaw(robot, ControlParams(), solver="daqp", retry_s=3600.0)
    for _ in range(ADMISSION_LEARN):
        law.compute(_timed(robot, q, None))
    for _ in range(ADMISSION_WINDOW):
        law._admission.ran(1.4, None)  # as if its ticks took 1.4 s each
    out = law.compute(_timed(robot, q, time.perf_counter_ns() + 10**9))  # < 1 s left
    assert "not started" in out.detail and law.ticks_not_started == 1
    for _ in range(ADMISSION_WINDOW):
        law._admission.ran(1.2, None)
    out = law.compute(_timed(robot, q, time.perf_counter_ns() + 10**9))
    assert out.status is LawStatus.OK and law.ticks_not_started == 1


def test_mink_rejects_a_retry_interval_that_is_not_a_time():
    with pytest.raises(ConfigError, match="retry_s"):
        MinkLaw(load_robot("iiwa14"), ControlParams(), retry_s=0.0)
