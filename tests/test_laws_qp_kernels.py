"""The QP laws' compiled hot path (controller/laws/qp_kernels.py, ``QpWorkspace``) against the
numpy build steps it replaces (``build_pieces``, ``build_qp``, ``build_hqp_level*``), which stay
the reference: same pieces to 1e-12 on random and adversarial states, the same command to 1e-9
over closed-loop runs."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controller.laws import LawStatus, TickState, qp_kernels
from controller.laws.qp import (
    HqpLaw,
    QpLaw,
    build_hqp_level1,
    build_hqp_level2,
    build_qp,
    hqp_null_basis,
    hqp_slack_tolerance,
)
from controller.params import ControlParams
from controller.planning.reference import LinearReference
from controller.tick import Controller, ControllerConfig, TickInput
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

DT = 0.002
TOL = 1e-12
ROBOTS = ("ur5", "iiwa14")


def _random_rotation(rng: np.random.Generator, angle: float | None = None) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = rng.uniform(0.0, np.pi) if angle is None else angle
    return pin.exp3(axis * theta)


def _state(robot, rng, *, mode="full", obstacles=None, q=None, posture=True) -> TickState:
    """A tick's state at a random q (or ``q``), a reference near the tool, ``obstacles``."""
    if q is None:
        q = robot.q_home_rad + rng.uniform(-0.6, 0.6, robot.nq)
        q = np.clip(q, robot.q_min_rad, robot.q_max_rad)
    robot.update(q)
    T = robot.T_world_tool()
    ref = ReferenceSample(
        T[:3, 3] + rng.normal(scale=0.02, size=3),
        _random_rotation(rng, 0.2) @ T[:3, :3],
        rng.normal(scale=0.1, size=3),
        rng.normal(scale=0.1, size=3),
    )
    distances = None
    if obstacles is not None:
        a, b = robot.region_segments()
        distances = region_distances(a, b, robot.region_radius_m, obstacles)
    else:
        obstacles = ObstacleSet.from_points(np.zeros((0, 3)))
    dq_prev = rng.normal(scale=0.05, size=robot.nq)
    q_posture = robot.q_home_rad + rng.normal(scale=0.2, size=robot.nq) if posture else None
    return TickState(0.0, DT, q, dq_prev, robot, ref, obstacles, distances, mode, q_posture)


def _near_tool_obstacles(robot, rng, count: int, *, radius=0.03) -> ObstacleSet:
    """``count`` moving spheres within ~10 cm of points along the arm (close pairs)."""
    a, b = robot.region_segments()
    centres = []
    for i in range(count):
        k = i % a.shape[0]
        centres.append(0.5 * (a[k] + b[k]) + rng.normal(scale=0.06, size=3))
    velocity = rng.normal(scale=0.05, size=(count, 3))
    return ObstacleSet.from_points(np.array(centres), velocity, radius)


def _compare_pieces(law, state):
    """Every buffer of the workspace against ``build_pieces`` (1e-12)."""
    pieces = law.pieces(state)
    ws = law._ws
    ws.prepare(state, law.limits(state.dt_s), null_repulsion=law._null_repulsion)
    np.testing.assert_allclose(ws.Ht, pieces.H_track, rtol=0, atol=TOL)
    np.testing.assert_allclose(ws.ct, pieces.c_track, rtol=0, atol=TOL)
    np.testing.assert_allclose(ws.Hr, pieces.H_reg, rtol=0, atol=TOL)
    np.testing.assert_allclose(ws.cr, pieces.c_reg, rtol=0, atol=TOL)
    if state.mode == "reduced":
        assert ws.n_eq == 3
        np.testing.assert_allclose(ws.A_eq, pieces.A_eq, rtol=0, atol=TOL)
        np.testing.assert_allclose(ws.b_eq, pieces.b_eq, rtol=0, atol=TOL)
    else:
        assert ws.n_eq == 0 and pieces.A_eq is None
    assert ws.p == pieces.damper.n_active
    np.testing.assert_allclose(ws.G, pieces.damper.constraint.G, rtol=0, atol=TOL)
    np.testing.assert_allclose(ws.h, pieces.damper.constraint.h, rtol=0, atol=TOL)
    np.testing.assert_array_equal(ws.lower, pieces.lower)
    np.testing.assert_array_equal(ws.upper, pieces.upper)
    return pieces, ws


def _problem_arrays(problem):
    p = problem
    return [p.P, p.q, p.G, p.h, p.A, p.b, p.lb, p.ub]


def _compare_problems(mine, ref):
    for got, want in zip(_problem_arrays(mine), _problem_arrays(ref), strict=True):
        if want is None:
            assert got is None
        else:
            np.testing.assert_allclose(got, want, rtol=0, atol=TOL)


# --- log3 -------------------------------------------------------------------------------------


def test_log3_matches_pinocchio_on_random_tiny_and_half_turn_rotations():
    qp_kernels.kernels()
    rng = np.random.default_rng(3)
    log3 = qp_kernels._log3
    out = np.empty(3)
    cases = [np.eye(3), pin.exp3(np.array([np.pi, 0.0, 0.0])), pin.exp3(np.array([0, 0, -np.pi]))]
    cases += [_random_rotation(rng) for _ in range(200)]
    cases += [_random_rotation(rng, a) for a in (1e-9, 1e-6, 1e-4, 1e-3, 0.5)]
    cases += [_random_rotation(rng, np.pi - d) for d in (0.0, 1e-12, 1e-8, 1e-5, 1e-3)]
    # a rotation with round-off (renormalised by both) and one off by 1e-9
    noisy = _random_rotation(rng) + rng.normal(scale=1e-9, size=(3, 3))
    cases.append(noisy)
    for R in cases:
        log3(np.ascontiguousarray(R), out)
        np.testing.assert_allclose(out, pin.log3(R), rtol=0, atol=TOL)


# --- pieces -----------------------------------------------------------------------------------


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("mode", ["full", "reduced"])
@pytest.mark.parametrize("law_cls", [QpLaw, HqpLaw])
def test_pieces_match_build_pieces_on_random_states(robot_factory, robot_name, mode, law_cls):
    robot = robot_factory(robot_name, None)
    params = ControlParams()
    law = law_cls(robot, params)
    rng = np.random.default_rng(11)
    for i in range(15):
        obstacles = None if i % 5 == 0 else _near_tool_obstacles(robot, rng, 1 + i % 7)
        state = _state(robot, rng, mode=mode, obstacles=obstacles, posture=i % 2 == 0)
        pieces, ws = _compare_pieces(law, state)
        if law_cls is QpLaw:
            ws.assemble_qp("daqp")
            _compare_problems(ws.problem(1), build_qp(pieces, params))
        else:
            if ws.p:
                ws.assemble_level1("daqp", state.dq_prev)
                _compare_problems(ws.problem(1), build_hqp_level1(pieces))
            slack = 0.01 * i
            tol = hqp_slack_tolerance(slack, law._damper_params)
            r = ws.null_basis()
            ws.assemble_level2("daqp", r, slack + tol, state.dq_prev)
            _compare_problems(ws.problem(2), build_hqp_level2(pieces, params, slack, tol))


@pytest.mark.parametrize("robot_name", ROBOTS)
def test_pieces_at_singular_and_adversarial_states(robot_factory, robot_name):
    """Exact singularity (task damping active, a larger null space), an obstacle exactly at
    the damper's target distance, one centred on a region's axis point, more close pairs
    than the row cap, a still obstacle set."""
    robot = robot_factory(robot_name, None)
    params = ControlParams()
    law = HqpLaw(robot, params)
    rng = np.random.default_rng(5)
    zero = np.clip(np.zeros(robot.nq), robot.q_min_rad, robot.q_max_rad)
    elbow = zero.copy()
    if robot_name == "ur5":
        elbow[2] = 0.0  # stretched arm
    states = [_state(robot, rng, q=zero), _state(robot, rng, q=elbow, mode="reduced")]
    robot.update(robot.q_home_rad)
    a, b = robot.region_segments()
    radius = np.asarray(robot.region_radius_m) * np.ones(a.shape[0])
    target = law._damper_params.d_target_m
    n_hat = np.array([0.0, 0.0, 1.0])
    at_target = a[1] + n_hat * (radius[1] + 0.02 + target)  # surface gap = d_target exactly
    centred = 0.5 * (a[2] + b[2])  # coincident with an axis point: normal ⊥ the axis
    crowd = a[-1] + rng.normal(scale=0.04, size=(40, 3))  # > max_damper_rows close pairs
    obstacles = ObstacleSet.from_points(
        np.vstack([at_target, centred, crowd]), np.zeros((42, 3)), 0.02
    )
    home = robot.q_home_rad.copy()
    states.append(_state(robot, rng, q=home, obstacles=obstacles))
    states.append(_state(robot, rng, q=home, obstacles=obstacles, mode="reduced"))
    crowded = False
    for state in states:
        pieces, ws = _compare_pieces(law, state)
        crowded |= ws.p == params.max_damper_rows
        r = ws.null_basis()
        N_ref = hqp_null_basis(pieces)
        assert r == N_ref.shape[1]
        N = ws.N0[:, :r]
        np.testing.assert_allclose(N.T @ N, np.eye(r), rtol=0, atol=TOL)
        np.testing.assert_allclose(N @ N.T, N_ref @ N_ref.T, rtol=0, atol=1e-10)
    assert crowded


def test_null_basis_and_task_damping_on_rank_deficient_and_near_singular_matrices():
    """The pivoted-QR null space against numpy's SVD (rank drops included), the Cholesky /
    Jacobi σ_min against Eigen's eigensolver through ``qp._task_damping``."""
    from controller.laws.qp import _task_damping

    kn = qp_kernels.kernels()
    params = ControlParams()
    rng = np.random.default_rng(8)
    N = np.zeros((7, 7))
    for case in range(60):
        M = rng.normal(size=(6, 7))
        if case % 3 == 1:
            M[4] = M[1] * 0.5 + M[2]  # rank 5
        if case % 3 == 2:
            M[:, 2] = 0.0  # a joint that moves nothing
            M[5] = M[0]
        r = kn.hqp_null(M, N)
        _, sigma, Vt = np.linalg.svd(M, full_matrices=True)
        rank = int(np.count_nonzero(sigma > 7 * np.finfo(float).eps * sigma[0]))
        assert r == 7 - rank
        B = Vt[rank:].T
        np.testing.assert_allclose(N[:, :r] @ N[:, :r].T, B @ B.T, rtol=0, atol=1e-10)
        # σ_min below ε (0.04) on a third of the cases: the damping branch
        J = M.copy()
        J[5] = J[4] + rng.normal(scale=[0.0, 1e-3, 0.05][case % 3], size=7)
        want = _task_damping(J, params)
        got = qp_kernels._task_damping_sq(J, params.dls.epsilon, params.dls.lambda_max)
        assert got == pytest.approx(want, abs=TOL)


def test_velocity_bounds_into_equals_velocity_bounds(robot_factory):
    robot = robot_factory("iiwa14", None)
    limits = QpLaw(robot, ControlParams()).limits(DT)
    rng = np.random.default_rng(2)
    lower, upper = np.empty(robot.nq), np.empty(robot.nq)
    for _ in range(50):
        q = rng.uniform(robot.q_min_rad - 0.1, robot.q_max_rad + 0.1)  # also outside the range
        dq_prev = rng.normal(scale=1.0, size=robot.nq)
        ref = limits.velocity_bounds(q, dq_prev)
        limits.velocity_bounds_into(q, dq_prev, lower, upper)
        np.testing.assert_array_equal(lower, ref.lower)
        np.testing.assert_array_equal(upper, ref.upper)
    q[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        limits.velocity_bounds_into(q, dq_prev, lower, upper)


@pytest.mark.parametrize("law_cls", [QpLaw, HqpLaw])
def test_non_finite_reference_fails_like_the_numpy_path(robot_factory, law_cls):
    robot = robot_factory("iiwa14", None)
    params = ControlParams()
    rng = np.random.default_rng(9)
    state = _state(robot, rng, obstacles=_near_tool_obstacles(robot, rng, 2))
    bad = ReferenceSample(
        state.reference.p_m + np.nan, state.reference.R, state.reference.v_m_s,
        state.reference.w_rad_s,
    )  # fmt: skip
    from dataclasses import replace

    state = replace(state, reference=bad)
    fast = law_cls(robot, params).compute(state)
    ref = law_cls(robot, params, compiled=False).compute(state)
    assert fast.status is LawStatus.SOLVER_FAILED
    assert ref.status is LawStatus.SOLVER_FAILED
    assert "non_finite_input" in fast.detail


# --- closed loop ------------------------------------------------------------------------------


def _closed_loop(robot, law_name, mode, solver, ticks):
    """Closed-loop run through the tick, the compiled law's command against the numpy path's
    on every tick's state; returns (largest |Δq̇|, largest active rows, failed ticks)."""
    q = robot.q_home_rad.copy()
    robot.update(q)
    T = robot.T_world_tool().copy()
    p0 = T[:3, 3]
    ref = LinearReference(p0, p0 + np.array([0.0, 0.3, 0.0]), 0.1, 1.0, T[:3, :3])
    config = ControllerConfig(law=law_name, mode=mode, solver=solver)
    controller = Controller(robot, config, dt_s=DT, reference=ref.sample)
    law = controller._law
    assert law._ws is not None
    reference = type(law)(robot, law.params, solver=solver, compiled=False)
    worst, rows, failed = 0.0, 0, 0
    for i in range(ticks):
        t = i * DT
        centres = [
            p0 + np.array([0.08, 0.05 * t, 0.02 * np.sin(t)]),
            p0 + np.array([-0.1, 0.1, -0.1]),
            p0 + np.array([0.0, 0.35, 0.05]),
        ]
        velocity = np.array([[0.0, 0.05, 0.02 * np.cos(t)], [0.0, 0.0, 0.0], [0.0, -0.02, 0.0]])
        obstacles = ObstacleSet.from_points(centres, velocity, 0.04)
        out = controller.tick(TickInput(t, q.copy(), None, obstacles, 0.0))
        mine = out.law_output
        theirs = reference.compute(out.state)
        if mine.status is not LawStatus.OK or "active_damper_rows" not in mine.info:
            failed += 1
            assert theirs.status is not LawStatus.OK
        else:
            assert theirs.status is LawStatus.OK
            assert mine.info["active_damper_rows"] == theirs.info["active_damper_rows"]
            assert abs(mine.slack - theirs.slack) <= 1e-9
            worst = max(worst, float(np.abs(mine.dq - theirs.dq).max()))
            rows = max(rows, mine.info["active_damper_rows"])
        q = q + out.command.dq * DT
    return worst, rows, failed


@pytest.mark.parametrize(
    ("robot_name", "law_name", "mode"),
    [
        ("iiwa14", "qp", "full"),
        ("iiwa14", "hqp", "full"),
        ("iiwa14", "qp", "reduced"),
        ("iiwa14", "hqp", "reduced"),
        ("ur5", "qp", "full"),
        ("ur5", "hqp", "reduced"),
    ],
)
def test_closed_loop_command_equals_the_numpy_path(robot_factory, robot_name, law_name, mode):
    robot = robot_factory(robot_name, None)
    worst, rows, failed = _closed_loop(robot, law_name, mode, None, 600)
    assert failed == 0
    assert rows > 0  # the damper acted
    assert worst <= 1e-9


def test_other_backends_get_the_same_problem_through_the_wrapper(robot_factory):
    """osqp and proxqp keep their warm solver objects; the Problem they get is build_qp's."""
    robot = robot_factory("iiwa14", None)
    params = ControlParams()
    rng = np.random.default_rng(4)
    for solver in ("osqp", "proxqp"):
        law = QpLaw(robot, params, solver=solver)
        assert law._ws is not None and not law._direct
        state = _state(robot, rng, obstacles=_near_tool_obstacles(robot, rng, 3))
        out = law.compute(state)
        assert out.status is LawStatus.OK
        pieces, ws = _compare_pieces(law, state)
        ws.assemble_qp(solver)
        _compare_problems(ws.problem(1), build_qp(pieces, params))
        ref = QpLaw(robot, params, solver=solver, compiled=False).compute(state)
        np.testing.assert_allclose(out.dq, ref.dq, rtol=0, atol=1e-6)


@pytest.mark.parametrize("pin", [False, True])
def test_level3_with_two_redundant_directions_and_a_pinned_joint(robot_factory, pin):
    """Level 3 on a two-dimensional null space (tracked rows cut to 5), with one joint's box
    closed at level 2's answer (``pin``): the pinned direction is removed (LAPACK's SVD of the
    pinned normals), as in ``hqp_level3_basis``; same basis span, same level-3 motion."""
    import dataclasses

    import daqp
    import qpsolvers

    from controller.laws.qp import (
        _ZERO_ROW,
        HQP_PIN_TOL,
        build_hqp_level3,
        hqp_level3_basis,
    )

    robot = robot_factory("iiwa14", None)
    params = ControlParams()
    law = HqpLaw(robot, params)
    rng = np.random.default_rng(21)
    state = _state(robot, rng, obstacles=_near_tool_obstacles(robot, rng, 3))
    pieces, ws = _compare_pieces(law, state)
    pieces = dataclasses.replace(pieces, J_track=pieces.J_track[:5])
    x1 = qpsolvers.solve_problem(build_hqp_level1(pieces), solver="daqp").x
    slack = max(float(x1[robot.nq]), 0.0)
    tol = hqp_slack_tolerance(slack, law._damper_params)
    dq = qpsolvers.solve_problem(
        build_hqp_level2(pieces, params, slack, tol), solver="daqp"
    ).x.copy()
    lower, upper = pieces.lower.copy(), pieces.upper.copy()
    if pin:
        lower[2] = upper[2] = dq[2]
    pieces = dataclasses.replace(pieces, lower=lower, upper=upper)
    basis = hqp_level3_basis(pieces, slack, dq, tol)
    kn = qp_kernels.kernels()
    n = robot.nq
    N0 = np.zeros((n, n))
    r0 = kn.hqp_null(np.ascontiguousarray(pieces.J_track), N0)
    assert r0 == 2
    H_obj, c_obj = pieces.H_reg, pieces.c_reg
    if pieces.H_rep is not None:
        H_obj, c_obj = H_obj + pieces.H_rep, c_obj + pieces.c_rep
    m = ws.rows + 2 * n
    N, Hf, f, Gf, h = np.zeros((n, n)), np.zeros(n * n), np.zeros(n), np.zeros(m * n), np.zeros(m)
    r = kn.level3(
        ws.G, ws.h, slack + tol, dq, N0, r0, lower, upper, H_obj, c_obj, _ZERO_ROW, HQP_PIN_TOL,
        N, Hf, f, Gf, h,
    )  # fmt: skip
    assert r == basis.shape[1] == (1 if pin else 2)
    Nr = N[:, :r]
    np.testing.assert_allclose(Nr @ Nr.T, basis @ basis.T, rtol=0, atol=1e-10)
    ref = build_hqp_level3(pieces, slack, dq, basis, tol)
    z_ref = qpsolvers.solve_problem(ref, solver="daqp").x
    H, G = Hf[: r * r].reshape(r, r), Gf[: m * r].reshape(m, r)
    z, _, exitflag, _ = daqp.solve(H, f[:r].copy(), G, h, np.full(m, -1e30), np.zeros(m, np.intc))
    assert exitflag == 1
    np.testing.assert_allclose(Nr @ z, basis @ z_ref, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- the fused steps


def _cloud(robot, rng, count: int, *, moving: bool) -> ObstacleSet:
    """``count`` points around the arm's regions (a depth camera's cloud: radius 0), some
    inside the influence radius; moving ones exercise the sparse radius rule's reach test."""
    a, b = robot.region_segments()
    k = rng.integers(0, a.shape[0], size=count)
    s = rng.uniform(0.0, 1.0, size=(count, 1))
    centres = a[k] + s * (b[k] - a[k]) + rng.normal(scale=0.12, size=(count, 3))
    velocity = rng.normal(scale=0.2, size=(count, 3)) if moving else None
    return ObstacleSet.from_points(centres, velocity, 0.0)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("moving", [False, True])
def test_fused_pieces_on_a_point_cloud(robot_factory, robot_name, moving):
    """A cloud (more pairs than the dense radius rule, normals computed per pair in the
    kernel): the fused kernel's pieces equal build_pieces'."""
    robot = robot_factory(robot_name, None)
    params = ControlParams()
    rng = np.random.default_rng(17)
    saw_rows = False
    for law_cls in (QpLaw, HqpLaw):
        law = law_cls(robot, params, solver="daqp")
        for _ in range(4):
            state = _state(robot, rng, obstacles=_cloud(robot, rng, 400, moving=moving))
            assert state.distances.dist_m.size > 1024
            _, ws = _compare_pieces(law, state)
            saw_rows |= ws.p > 0
    assert saw_rows


@pytest.mark.parametrize("robot_name", ROBOTS)
def test_fused_null_repulsion_equals_closest_repulsion(robot_factory, robot_name):
    """hqp's null-space repulsion in the fused kernel: the pair, normal, Jacobian and speed of
    tasks.repulsion.closest_repulsion (the numpy build's), and no term when it has none."""
    from tasks.repulsion import closest_repulsion

    robot = robot_factory(robot_name, None)
    params = ControlParams()
    rng = np.random.default_rng(5)
    law = HqpLaw(robot, params, solver="daqp")
    active = 0
    for i in range(12):
        obstacles = _near_tool_obstacles(robot, rng, 1 + i % 4, radius=0.01 + 0.01 * (i % 3))
        state = _state(robot, rng, obstacles=obstacles)
        ws = law._ws
        ws.prepare(state, law.limits(state.dt_s), null_repulsion=True)
        rep = closest_repulsion(
            state.distances, state.obstacles, robot.region_point_jacobian, params.repulsion,
            r_eff_m=ws.r_eff,
        )  # fmt: skip
        if rep is None or not rep.activation > 0.0:
            assert ws.rep_speed == 0.0
            continue
        active += 1
        assert ws.rep_speed == pytest.approx(rep.activation * params.repulsion.v_rep_m_s, abs=TOL)
        np.testing.assert_allclose(ws.rep_normal, rep.normal, rtol=0, atol=TOL)
        np.testing.assert_allclose(ws.rep_jacobian, rep.jacobian, rtol=0, atol=TOL)
    assert active > 0


def _outside_obstacles(robot, rng, count: int) -> ObstacleSet:
    """``count`` still points 4-8 cm outside the surface of random regions: inside the
    influence radius, rarely binding."""
    a, b = robot.region_segments()
    centres = []
    for _ in range(count):
        k = int(rng.integers(0, a.shape[0]))
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        gap = robot.region_radius_m[k] + rng.uniform(0.04, 0.08)
        centres.append(0.5 * (a[k] + b[k]) + gap * u)
    return ObstacleSet.from_points(np.array(centres), None, 0.0)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_fused_tick_equals_the_prepared_path(robot_factory, robot_name, mode):
    """The laws' fused tick (kernel → daqp → ...) against the same law through
    QpWorkspace.prepare and the per-level methods: the same command to 1e-10 (the fused
    path's DAQP is warm-started, the other's cold: the same optimum to the solver's
    round-off), the same slack, rows and skipped levels."""
    robot = robot_factory(robot_name, None)
    params = ControlParams()
    rng = np.random.default_rng(11)
    for law_cls in (QpLaw, HqpLaw):
        law = law_cls(robot, params, solver="daqp")
        assert law._fast
        rows = ok = closed1 = closed3 = 0
        for i in range(24):
            if i % 8 == 0:
                obstacles = None
            elif i % 2:
                obstacles = _near_tool_obstacles(robot, rng, 1 + i % 4, radius=0.06)
            else:  # still and a few cm out: damper rows that q̇_prev meets
                obstacles = _outside_obstacles(robot, rng, 1 + i % 4)
            state = _state(robot, rng, mode=mode, obstacles=obstacles)
            fast = law.compute(state)
            ws = law._ws
            closed1 += ws.p > 0 and not ws.need_level1  # level 1 in closed form
            closed3 += "level_times_s" in fast.info and ws._iw[qp_kernels.I_R] == 0 < ws.p
            slow = law._compute_prepared(state)
            assert fast.status is slow.status
            if slow.status is not LawStatus.OK:
                continue
            ok += 1
            np.testing.assert_allclose(fast.dq, slow.dq, rtol=0, atol=1e-10)
            assert fast.slack == pytest.approx(slow.slack, abs=1e-10)
            assert fast.info["active_damper_rows"] == slow.info["active_damper_rows"]
            if "level_times_s" in slow.info:
                skipped = [t == 0.0 for t in slow.info["level_times_s"]]
                assert [t == 0.0 for t in fast.info["level_times_s"]] == skipped
            rows = max(rows, fast.info["active_damper_rows"])
        # (random Reduced-mode states mostly fail: the lock and the box conflict; the statuses
        # agree, and the closed-loop test covers Reduced mode's commands)
        assert (ok >= 8 and rows > 0) or mode == "reduced"
        if law_cls is HqpLaw and mode == "full":
            assert closed1 > 0  # the closed-form level 1 was checked against DAQP's


def test_fused_tick_rejects_bad_states(robot_factory):
    """NaN joints and distances of another robot raise InputError, as the numpy path."""
    from robots.errors import InputError

    robot = robot_factory("iiwa14", None)
    params = ControlParams()
    rng = np.random.default_rng(3)
    for law_cls in (QpLaw, HqpLaw):
        law = law_cls(robot, params, solver="daqp")
        state = _state(robot, rng, obstacles=_near_tool_obstacles(robot, rng, 2))
        bad_q = TickState(
            state.t_s, state.dt_s, np.full(robot.nq, np.nan), state.dq_prev, robot,
            state.reference, state.obstacles, state.distances, state.mode,
        )  # fmt: skip
        with pytest.raises(InputError):
            law.compute(bad_q)
        with pytest.raises(InputError):
            law.pieces(bad_q)
        cut = region_distances(
            *(x[:-1] for x in robot.region_segments()), robot.region_radius_m[:-1], state.obstacles
        )
        bad_d = TickState(
            state.t_s, state.dt_s, state.q, state.dq_prev, robot, state.reference,
            state.obstacles, cut, state.mode,
        )  # fmt: skip
        with pytest.raises(InputError):
            law.compute(bad_d)
