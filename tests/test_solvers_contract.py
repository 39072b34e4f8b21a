"""One contract for every installed QP backend (controller.solvers).

Each solution is checked two independent ways: the KKT conditions evaluated directly from the
problem data (primal feasibility; stationarity with multipliers fitted by non-negative least
squares on the active constraints, so complementary slackness holds by construction and the
multipliers' signs are enforced), and agreement with a different backend called through
``qpsolvers.solve_problem`` at tight tolerance.
"""

from __future__ import annotations

import importlib.util
import re

import numpy as np
import pytest
import qpsolvers
from scipy.optimize import nnls

from controller.solvers import (
    DEFAULT_SOLVER,
    QPSolver,
    SolverError,
    SolveStatus,
    UnknownSolverError,
    available_solvers,
    make_solver,
)

SOLVERS = available_solvers()
KKT_TOL = 1e-5
X_TOL = 1e-5
ACTIVE_TOL = 1e-5  # slack below which a constraint may carry a multiplier


def reference_solve(problem: qpsolvers.Problem, solver_name: str) -> np.ndarray:
    """Solve with a *different* backend through qpsolvers at tight tolerance."""
    if solver_name != "daqp" and "daqp" in qpsolvers.available_solvers:
        solution = qpsolvers.solve_problem(problem, solver="daqp")
    else:
        solution = qpsolvers.solve_problem(problem, solver="proxqp", eps_abs=1e-10, eps_rel=0.0)
    assert solution.found
    return solution.x


def kkt_residuals(problem: qpsolvers.Problem, x: np.ndarray) -> dict[str, float]:
    """Primal violation, stationarity residual and complementarity of ``x``, all absolute."""
    P, q, G, h, A, b, lb, ub = problem.unpack()
    n = q.shape[0]
    gradient = P @ x + q
    normals = []  # columns: constraint normals whose multiplier must be >= 0
    slacks = []
    violation = 0.0
    if G is not None:
        slack = h - G @ x
        violation = max(violation, float(np.max(-slack, initial=0.0)))
        active = slack <= ACTIVE_TOL * (1.0 + np.abs(h))
        normals += list(G[active])
        slacks += list(slack[active])
    if A is not None:
        residual = A @ x - b
        violation = max(violation, float(np.max(np.abs(residual), initial=0.0)))
        normals += list(A) + list(-A)  # free multiplier = difference of two non-negative ones
        slacks += list(np.abs(residual)) * 2
    eye = np.eye(n)
    if ub is not None:
        slack = ub - x
        violation = max(violation, float(np.max(-slack, initial=0.0)))
        active = slack <= ACTIVE_TOL * (1.0 + np.abs(np.where(np.isfinite(ub), ub, 0.0)))
        normals += list(eye[active])
        slacks += list(slack[active])
    if lb is not None:
        slack = x - lb
        violation = max(violation, float(np.max(-slack, initial=0.0)))
        active = slack <= ACTIVE_TOL * (1.0 + np.abs(np.where(np.isfinite(lb), lb, 0.0)))
        normals += list(-eye[active])
        slacks += list(slack[active])
    if normals:
        N = np.array(normals).T
        multipliers, _ = nnls(N, -gradient, maxiter=50 * N.shape[1])
        stationarity = float(np.max(np.abs(gradient + N @ multipliers)))
        complementarity = float(np.max(np.abs(multipliers * np.array(slacks))))
    else:
        stationarity = float(np.max(np.abs(gradient)))
        complementarity = 0.0
    return {
        "primal": violation,
        "stationarity": stationarity,
        "complementarity": complementarity,
    }


def assert_optimal(problem: qpsolvers.Problem, x: np.ndarray, solver_name: str) -> None:
    residuals = kkt_residuals(problem, x)
    scale = 1.0 + float(np.max(np.abs(problem.q)))
    assert residuals["primal"] <= KKT_TOL, residuals
    assert residuals["stationarity"] <= KKT_TOL * scale, residuals
    assert residuals["complementarity"] <= KKT_TOL * scale, residuals
    x_ref = reference_solve(problem, solver_name)
    np.testing.assert_allclose(x, x_ref, atol=X_TOL, rtol=0.0)


def random_problem(
    rng: np.random.Generator,
    n: int = 8,
    n_in: int = 30,
    n_eq: int = 1,
    box: bool = True,
) -> qpsolvers.Problem:
    """Strictly convex, feasible (strictly feasible point x0), with active constraints."""
    M = rng.standard_normal((n, n))
    P = M @ M.T / n + 0.1 * np.eye(n)
    P = 0.5 * (P + P.T)
    q = 5.0 * rng.standard_normal(n)
    x0 = rng.uniform(-0.5, 0.5, n)
    G = h = A = b = lb = ub = None
    if n_in:
        G = rng.standard_normal((n_in, n))
        h = G @ x0 + rng.uniform(0.05, 1.0, n_in)
    if n_eq:
        A = rng.standard_normal((n_eq, n))
        b = A @ x0
    if box:
        lb = x0 - rng.uniform(0.2, 1.0, n)
        ub = x0 + rng.uniform(0.2, 1.0, n)
    return qpsolvers.Problem(P, q, G, h, A, b, lb, ub)


def drifting_sequence(
    rng: np.random.Generator, steps: int, n: int = 8, n_in: int = 30, n_eq: int = 1
) -> list[qpsolvers.Problem]:
    """Slowly varying problems of one shape: every block drifts a little per step."""
    base = random_problem(rng, n, n_in, n_eq)
    dP = rng.standard_normal((n, n))
    dP = 0.5 * (dP + dP.T)
    dq = rng.standard_normal(n)
    dG = rng.standard_normal((n_in, n))
    dh = rng.standard_normal(n_in)
    problems = []
    for k in range(steps):
        s = np.sin(0.05 * k)
        problems.append(
            qpsolvers.Problem(
                base.P + 0.005 * s * dP,
                base.q + 0.2 * s * dq,
                base.G + 0.01 * s * dG,
                base.h + 0.01 * s * np.abs(dh),
                base.A,
                base.b,
                base.lb,
                base.ub,
            )
        )
    return problems


def tick_like_sequence(rng: np.random.Generator, steps: int) -> list[qpsolvers.Problem]:
    """The QP law's structure (docs/architecture.md §6): 7 joint velocities + 1 damper slack.

    Cost ‖J q̇ − ẋ_c‖² + 1e-2 ‖q̇‖² + 1e3 s² with J (6, 7), i.e. a rank-deficient Hessian block
    next to a heavy slack weight (badly conditioned on purpose); 30 damper rows
    ``−n̂ᵀ J_p q̇ − s ≤ h`` with some h < 0 (only the slack makes them feasible); |q̇| ≤ 1.5 and
    s ≥ 0. Everything drifts quickly enough that the active set keeps changing.
    """
    n_joints, n_rows = 7, 30
    J0, J1 = rng.standard_normal((2, 6, n_joints)) * 0.4
    Jp0, Jp1 = rng.standard_normal((2, n_rows, 3, n_joints)) * 0.3
    normals = rng.standard_normal((n_rows, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    phase = rng.uniform(0.0, 2.0 * np.pi, n_rows)
    lb = np.concatenate([np.full(n_joints, -1.5), [0.0]])
    ub = np.concatenate([np.full(n_joints, 1.5), [np.inf]])
    problems = []
    for k in range(steps):
        t = 0.02 * k
        s, c = np.sin(t), np.cos(t)
        J = J0 + 0.1 * s * J1
        P = np.zeros((n_joints + 1, n_joints + 1))
        P[:n_joints, :n_joints] = J.T @ J + 1e-2 * np.eye(n_joints)
        P[n_joints, n_joints] = 1e3
        P = 0.5 * (P + P.T)
        xdot_c = np.array([0.2 * c, 0.2 * s, 0.05, 0.1 * s, 0.0, 0.1 * c])
        q = np.concatenate([-J.T @ xdot_c, [0.0]])
        G = np.empty((n_rows, n_joints + 1))
        G[:, :n_joints] = -np.einsum("mi,mij->mj", normals, Jp0 + 0.1 * s * Jp1)
        G[:, n_joints] = -1.0
        h = 0.3 * (0.5 + 0.5 * np.sin(t + phase)) - 0.02
        problems.append(qpsolvers.Problem(P, q, G, h, lb=lb, ub=ub))
    return problems


def slow_problem(rng: np.random.Generator, n: int = 150, m: int = 1200) -> qpsolvers.Problem:
    """Strictly convex (P = I), feasible at 0, with a large active set: an unconstrained
    optimum -q far outside m random half-spaces that all contain the origin."""
    G = rng.standard_normal((m, n)) / np.sqrt(n)
    return qpsolvers.Problem(np.eye(n), -10.0 * rng.standard_normal(n), G, rng.uniform(0.1, 1, m))


@pytest.fixture(params=SOLVERS)
def solver(request: pytest.FixtureRequest) -> QPSolver:
    return make_solver(request.param)


def test_at_least_one_backend_and_default_is_installed() -> None:
    assert SOLVERS
    assert DEFAULT_SOLVER in SOLVERS


def test_available_solvers_are_exactly_the_importable_ones() -> None:
    expected = {
        name
        for name, module in (("daqp", "daqp"), ("osqp", "osqp"), ("proxqp", "proxsuite"))
        if importlib.util.find_spec(module) is not None
    }
    assert set(SOLVERS) == expected


@pytest.mark.parametrize(
    ("n", "n_in", "n_eq", "box"),
    [(6, 12, 0, True), (8, 30, 1, True), (8, 64, 3, True), (10, 40, 2, False), (7, 0, 2, True)],
)
def test_random_problems_are_solved_to_kkt_and_match_reference(
    solver: QPSolver, n: int, n_in: int, n_eq: int, box: bool
) -> None:
    rng = np.random.default_rng(1000 * n + n_in + n_eq)
    for _ in range(4):
        problem = random_problem(rng, n, n_in, n_eq, box)
        solution = solver.solve(problem)
        assert solution.status == SolveStatus.SOLVED
        assert np.all(np.isfinite(solution.x))
        assert_optimal(problem, solution.x, solver.name)
        x = solution.x
        expected_objective = 0.5 * x @ problem.P @ x + problem.q @ x
        assert solution.objective == pytest.approx(expected_objective, rel=1e-12, abs=1e-12)
        assert solution.solve_time_s > 0.0


def test_warm_started_sequence_matches_reference_and_saves_iterations(solver: QPSolver) -> None:
    problems = drifting_sequence(np.random.default_rng(7), steps=50)
    cold = make_solver(solver.name, warm_start=False)
    warm_iterations = cold_iterations = 0
    for k, problem in enumerate(problems):
        solution = solver.solve(problem)
        assert solution.warm_started == (k > 0)
        assert_optimal(problem, solution.x, solver.name)
        cold_solution = cold.solve(problem)
        assert not cold_solution.warm_started
        np.testing.assert_allclose(cold_solution.x, solution.x, atol=X_TOL)
        if k > 0:
            warm_iterations += solution.iterations
            cold_iterations += cold_solution.iterations
    assert warm_iterations < cold_iterations


def test_ill_conditioned_tick_sequence_is_solved_accurately(solver: QPSolver) -> None:
    for k, problem in enumerate(tick_like_sequence(np.random.default_rng(29), steps=150)):
        solution = solver.solve(problem)
        assert solution.warm_started == (k > 0)
        assert_optimal(problem, solution.x, solver.name)


def test_shape_change_mid_sequence_reinitialises(solver: QPSolver) -> None:
    rng = np.random.default_rng(11)
    first = drifting_sequence(rng, steps=25, n=8, n_in=30, n_eq=1)
    second = drifting_sequence(rng, steps=25, n=8, n_in=34, n_eq=2)
    third = drifting_sequence(rng, steps=5, n=7, n_in=30, n_eq=0)
    for problems in (first, second, third):
        for k, problem in enumerate(problems):
            solution = solver.solve(problem)
            assert solution.warm_started == (k > 0)
            assert_optimal(problem, solution.x, solver.name)


def test_padding_rows_and_zero_entries_that_become_nonzero(solver: QPSolver) -> None:
    """Same shape, different sparsity: the builder's zero padding turns into real rows."""
    rng = np.random.default_rng(5)
    n, n_real, n_pad = 8, 20, 12
    template = random_problem(rng, n, n_real + n_pad, 1)
    G = template.G.copy()
    h = template.h.copy()
    G[n_real:] = 0.0
    h[n_real:] = 1e3  # padding: 0 x <= 1e3
    P_diag = np.diag(np.diag(template.P))  # off-diagonal zeros first
    padded = qpsolvers.Problem(
        P_diag, template.q, G, h, template.A, template.b, template.lb, template.ub
    )
    full = template
    for problem in (padded, full, padded, full):
        solution = solver.solve(problem)
        assert_optimal(problem, solution.x, solver.name)
    assert solution.warm_started


def test_positive_semidefinite_P_like_an_hqp_slack_level(solver: QPSolver) -> None:
    """Singular P (only the slack is penalised): x is not unique, the optimal value is."""
    rng = np.random.default_rng(41)
    n_joints, n_rows = 7, 12
    P = np.zeros((n_joints + 1, n_joints + 1))
    P[n_joints, n_joints] = 1.0
    q = np.zeros(n_joints + 1)
    G = np.hstack([rng.standard_normal((n_rows, n_joints)), -np.ones((n_rows, 1))])
    h = rng.uniform(-0.3, 0.2, n_rows)
    lb = np.concatenate([np.full(n_joints, -0.2), [0.0]])
    ub = np.concatenate([np.full(n_joints, 0.2), [np.inf]])
    problem = qpsolvers.Problem(P, q, G, h, lb=lb, ub=ub)
    solution = solver.solve(problem)
    x = solution.x
    assert kkt_residuals(problem, x)["primal"] <= KKT_TOL
    assert kkt_residuals(problem, x)["stationarity"] <= KKT_TOL
    x_ref = reference_solve(problem, solver.name)
    expected = 0.5 * x_ref @ P @ x_ref
    assert solution.objective == pytest.approx(0.5 * x @ P @ x, rel=1e-12, abs=1e-15)
    assert solution.objective == pytest.approx(expected, abs=1e-6)
    assert expected > 1e-4  # the slack is needed: the test is not trivially zero


def test_unconstrained_problem_matches_closed_form(solver: QPSolver) -> None:
    rng = np.random.default_rng(3)
    problem = random_problem(rng, n=7, n_in=0, n_eq=0, box=False)
    expected = np.linalg.solve(problem.P, -problem.q)
    for _ in range(2):
        solution = solver.solve(problem)
        np.testing.assert_allclose(solution.x, expected, atol=1e-6 * (1 + np.abs(expected).max()))


def test_only_bounds_matches_closed_form(solver: QPSolver) -> None:
    # Diagonal P: the bounded minimiser is the clipped unconstrained one.
    p = np.array([1.0, 2.0, 0.5, 4.0, 1.5, 3.0])
    q = np.array([3.0, -5.0, 0.1, 2.0, -0.2, 10.0])
    lb = np.array([-1.0, -1.0, -1.0, -np.inf, -1.0, -2.0])
    ub = np.array([1.0, 1.0, 1.0, 1.0, np.inf, 2.0])
    problem = qpsolvers.Problem(np.diag(p), q, lb=lb, ub=ub)
    solution = solver.solve(problem)
    np.testing.assert_allclose(solution.x, np.clip(-q / p, lb, ub), atol=1e-6)
    dense = random_problem(np.random.default_rng(4), n=8, n_in=0, n_eq=0, box=True)
    assert_optimal(dense, solver.solve(dense).x, solver.name)


def test_infinite_h_rows_are_inactive(solver: QPSolver) -> None:
    rng = np.random.default_rng(9)
    problem = random_problem(rng, n=8, n_in=20, n_eq=1)
    h = problem.h.copy()
    h[::3] = np.inf
    relaxed = qpsolvers.Problem(
        problem.P, problem.q, problem.G, h, problem.A, problem.b, problem.lb, problem.ub
    )
    keep = np.isfinite(h)
    reduced = qpsolvers.Problem(
        problem.P, problem.q, problem.G[keep], h[keep], problem.A, problem.b, problem.lb, problem.ub
    )
    np.testing.assert_allclose(
        solver.solve(relaxed).x, reference_solve(reduced, solver.name), atol=X_TOL
    )


def infeasible_problem(rng: np.random.Generator) -> qpsolvers.Problem:
    problem = random_problem(rng, n=8, n_in=10, n_eq=1)
    G = np.vstack([problem.G, -np.eye(8)[:1]])
    h = np.concatenate([problem.h, [-(problem.ub[0] + 1.0)]])  # x0 >= ub0 + 1
    return qpsolvers.Problem(
        problem.P, problem.q, G, h, problem.A, problem.b, problem.lb, problem.ub
    )


def test_infeasible_problem_raises_with_context_then_recovers(solver: QPSolver) -> None:
    rng = np.random.default_rng(21)
    feasible = random_problem(rng, n=8, n_in=11, n_eq=1)
    solver.solve(feasible)
    problem = infeasible_problem(rng)
    with pytest.raises(SolverError) as caught:
        solver.solve(problem)
    error = caught.value
    assert error.problem is problem
    assert error.solver == solver.name
    assert error.status in (SolveStatus.PRIMAL_INFEASIBLE, SolveStatus.MAX_ITER_REACHED)
    assert solver.name in str(error)
    # The failed workspace is dropped: the next solve is cold and correct.
    solution = solver.solve(feasible)
    assert not solution.warm_started
    assert_optimal(feasible, solution.x, solver.name)


def test_inconsistent_equalities_raise(solver: QPSolver) -> None:
    problem = random_problem(np.random.default_rng(2), n=6, n_in=5, n_eq=0)
    a = np.ones((2, 6))
    bad = qpsolvers.Problem(
        problem.P, problem.q, problem.G, problem.h, a, np.array([0.0, 1.0]), problem.lb, problem.ub
    )
    with pytest.raises(SolverError) as caught:
        solver.solve(bad)
    assert caught.value.problem is bad


def test_crossed_bounds_raise_primal_infeasible(solver: QPSolver) -> None:
    problem = qpsolvers.Problem(
        np.eye(3), np.zeros(3), lb=np.array([0.0, 1.0, 0.0]), ub=np.array([1.0, 0.5, 1.0])
    )
    with pytest.raises(SolverError) as caught:
        solver.solve(problem)
    assert caught.value.status == SolveStatus.PRIMAL_INFEASIBLE
    assert "lb[1]" in str(caught.value)


@pytest.mark.parametrize(
    ("field", "index", "value"),
    [
        ("q", 2, np.nan),
        ("P", (1, 1), np.inf),
        ("G", (3, 0), np.nan),
        ("h", 4, np.nan),
        ("h", 4, -np.inf),
        ("b", 0, np.inf),
        ("lb", 1, np.nan),
        ("ub", 1, -np.inf),
    ],
)
def test_non_finite_input_raises_before_solving(
    solver: QPSolver, field: str, index: int | tuple[int, int], value: float
) -> None:
    rng = np.random.default_rng(13)
    good = random_problem(rng, n=8, n_in=10, n_eq=1)
    first = solver.solve(good)
    data = {k: getattr(good, k).copy() for k in ("P", "q", "G", "h", "A", "b", "lb", "ub")}
    data[field][index] = value
    bad = qpsolvers.Problem(**data)
    with pytest.raises(SolverError) as caught:
        solver.solve(bad)
    assert caught.value.status == SolveStatus.NON_FINITE_INPUT
    assert caught.value.problem is bad
    assert field in caught.value.detail
    # Rejected before reaching the native solver: the warm state survives.
    again = solver.solve(good)
    assert again.warm_started
    np.testing.assert_allclose(again.x, first.x, atol=X_TOL)


# ----------------------------------------------------------------------------- time limits

#: A time limit far below what :func:`slow_problem` takes any backend here (DAQP, the
#: fastest: ~18 ms, 381 active-set iterations; OSQP's setup alone ~10 ms; ProxQP ~110 ms),
#: and far above what validating it takes (~0.3 ms).
SLOW_LIMIT_S = 3e-3
#: How each backend with a native limit says it stopped there (its own status; ProxQP's
#: is emulated by an outer-iteration cap).
NATIVE_STOP = {
    "daqp": "EXIT_TIMELIMIT",
    "osqp": "run time limit reached",
    "proxqp": "outer iterations",
}


def test_a_solve_past_its_time_limit_raises_and_the_workspace_stays_usable(
    solver: QPSolver,
) -> None:
    """A backend with a native limit stops there (ProxQP at the outer-iteration cap that
    emulates one); a backend without one would finish and be refused. Either way no vector
    comes back, and the next solve of the same shape is exact."""
    hard = slow_problem(np.random.default_rng(41))
    # Same shape and matrices, every constraint slack: the optimum is -q (P = I). Solved
    # first without a limit, so that the workspace (OSQP's ~10 ms setup) exists and the
    # limited solve only updates vectors and iterates.
    easy = qpsolvers.Problem(hard.P, hard.q, hard.G, np.full(hard.h.shape, 1e3))
    np.testing.assert_allclose(solver.solve(easy).x, -hard.q, atol=X_TOL)
    with pytest.raises(SolverError) as caught:
        solver.solve(hard, time_limit_s=SLOW_LIMIT_S)
    error = caught.value
    assert error.status == SolveStatus.TIME_LIMIT_REACHED
    assert error.problem is hard
    if solver.native_time_limit:
        assert NATIVE_STOP[solver.name] in error.detail  # stopped by the backend itself
    else:
        assert "past its limit" in error.detail  # solved, but too late to be used
    np.testing.assert_allclose(solver.solve(easy).x, -hard.q, atol=X_TOL)


def test_osqp_starts_no_iteration_when_its_setup_ate_the_limit() -> None:
    """OSQP's limit is set after the setup, to what is left: a setup longer than the whole
    limit (~10 ms against 3 ms here) is followed by no iteration, where OSQP's own clock
    (which counts only its native part of a setup) would have iterated for the whole limit
    after it."""
    if "osqp" not in SOLVERS:
        pytest.skip("osqp is not installed")
    solver = make_solver("osqp")
    hard = slow_problem(np.random.default_rng(41))
    with pytest.raises(SolverError) as caught:
        solver.solve(hard, time_limit_s=SLOW_LIMIT_S)
    assert caught.value.status == SolveStatus.TIME_LIMIT_REACHED
    assert caught.value.detail == "no time left for the iterations after the setup"
    assert solver.expected_setup_s > SLOW_LIMIT_S  # the setup alone was past the limit
    # The workspace set up for it stays: the same problem, without a limit, solves on it.
    reference = make_solver("daqp").solve(hard).x
    np.testing.assert_allclose(solver.solve(hard).x, reference, atol=1e-5)


@pytest.mark.skipif("proxqp" not in SOLVERS, reason="proxsuite is not installed")
def test_proxqp_at_its_configured_cap_fails_whatever_the_time_left() -> None:
    """ProxQP's time limit is an outer-iteration cap below the configured ``max_iter``; a
    solve that reaches the configured one failed (and says so), limit or not."""
    hard = slow_problem(np.random.default_rng(41))
    for limit_s in (None, 10.0):
        solver = make_solver("proxqp", max_iter=2)
        with pytest.raises(SolverError) as caught:
            solver.solve(hard, time_limit_s=limit_s)
        assert caught.value.status == SolveStatus.MAX_ITER_REACHED
        assert solver.expected_outer_s > 0.0  # measured on the solve that ran


@pytest.mark.skipif("proxqp" not in SOLVERS, reason="proxsuite is not installed")
def test_proxqp_under_a_time_limit_caps_its_inner_iterations_too() -> None:
    """An outer iteration runs up to ``max_iter_in + 1`` inner ones: a limited solve gets an
    inner cap below the configured one, from what is left and the recent time per iteration
    (without it this solve ran 20 iterations in 3 outer ones, up to 101 each, 28 times its
    limit). Without a limit the configured caps are back."""
    hard = slow_problem(np.random.default_rng(41))
    easy = qpsolvers.Problem(hard.P, hard.q, hard.G, np.full(hard.h.shape, 1e3))
    solver = make_solver("proxqp")
    solver.solve(easy)  # the recent rates the caps are drawn from
    assert solver.expected_iteration_s > 0.0
    with pytest.raises(SolverError) as caught:
        solver.solve(hard, time_limit_s=SLOW_LIMIT_S)
    assert caught.value.status == SolveStatus.TIME_LIMIT_REACHED
    stop = re.search(
        r"stopped at (\d+) outer iterations .*; (\d+) in all, at most (\d+) each",
        caught.value.detail,
    )
    assert stop is not None, caught.value.detail
    outer, total, each = (int(g) for g in stop.groups())
    configured = type(solver).DEFAULT_SETTINGS["max_iter_in"] + 1
    assert each < configured
    assert outer <= total <= outer * each
    reference = make_solver("daqp").solve(hard).x
    np.testing.assert_allclose(solver.solve(hard).x, reference, atol=1e-5)


def test_no_time_left_raises_before_solving(solver: QPSolver) -> None:
    problem = random_problem(np.random.default_rng(43))
    first = solver.solve(problem)
    for left in (0.0, -1e-3):
        with pytest.raises(SolverError) as caught:
            solver.solve(problem, time_limit_s=left)
        assert caught.value.status == SolveStatus.TIME_LIMIT_REACHED
        assert caught.value.detail == "no time left to start"
    again = solver.solve(problem)  # the native solver was never reached: still warm
    assert again.warm_started
    np.testing.assert_allclose(again.x, first.x, atol=X_TOL)
    # Nor is the problem validated (a tick past its budget pays nothing for it): a
    # malformed one with no time left is a time-limit failure, with time a ValueError.
    bad = qpsolvers.Problem(problem.P, problem.q[:-1], problem.G, problem.h)
    with pytest.raises(SolverError) as caught:
        solver.solve(bad, time_limit_s=0.0)
    assert caught.value.detail == "no time left to start"
    with pytest.raises(ValueError, match="q"):
        solver.solve(bad, time_limit_s=10.0)


@pytest.mark.skipif("osqp" not in SOLVERS, reason="osqp is not installed")
def test_osqp_starts_no_setup_it_has_no_time_for_and_keeps_its_workspace() -> None:
    """An OSQP setup cannot be interrupted: with less time left than half of what a setup
    is expected to take, a new shape is refused and the workspace stays."""
    from controller.solvers.osqp_backend import SETUP_FIT

    solver = make_solver("osqp")
    rng = np.random.default_rng(59)
    # 40 variables and 200 rows: a setup takes ~0.4-0.8 ms here, far above the limit below
    # (8 variables set up in ~30-150 µs, too close to what the validation alone can take).
    first, second, third = (random_problem(rng, n=40, n_in=k) for k in (200, 201, 202))
    solver.solve(first)
    kept = solver.solve(second)  # two setups: what one takes is known
    limit_s = 1e-4
    assert solver.expected_setup_s > 2.0 * limit_s / SETUP_FIT  # the rule applies
    # A loaded machine can take the whole limit before the backend looks ("no time left to
    # start", no setup either): retried.
    details = []
    for _ in range(5):
        with pytest.raises(SolverError) as caught:
            solver.solve(third, time_limit_s=limit_s)
        assert caught.value.status == SolveStatus.TIME_LIMIT_REACHED
        details.append(caught.value.detail)
        if details[-1] != "no time left to start":
            break
    assert details[-1].startswith("no time left for a setup"), details
    again = solver.solve(second)  # the previous shape's workspace, still warm
    assert again.warm_started
    np.testing.assert_allclose(again.x, kept.x, atol=X_TOL)
    assert_optimal(third, solver.solve(third).x, "osqp")  # no limit: set up and solved


@pytest.mark.skipif("osqp" not in SOLVERS, reason="osqp is not installed")
def test_osqp_refusing_a_setting_fails_the_solve_naming_its_error() -> None:
    """OSQP checks setting values in its setup: a refused one is a failed solve carrying
    OSQP's error, never a vector, and the next solve tries again from scratch."""
    solver = make_solver("osqp", rho=-1.0)
    problem = random_problem(np.random.default_rng(3), n=4, n_in=3)
    for _ in range(2):
        with pytest.raises(SolverError) as caught:
            solver.solve(problem)
        assert caught.value.status == SolveStatus.FAILED
        assert caught.value.detail == "OSQP error 2 (OSQP_SETTINGS_VALIDATION_ERROR) in the setup"


@pytest.mark.parametrize("name", SOLVERS)
def test_a_limit_that_is_not_reached_changes_nothing(name: str) -> None:
    """The same sequence with and without a generous limit: bit-identical solutions (ProxQP's
    to 1e-12: two of its instances round alike only to ~1e-16)."""
    problems = tick_like_sequence(np.random.default_rng(47), steps=20)
    free, limited = make_solver(name), make_solver(name)
    atol = 1e-12 if name == "proxqp" else 0.0
    for problem in problems:
        np.testing.assert_allclose(
            limited.solve(problem, time_limit_s=10.0).x, free.solve(problem).x, atol=atol, rtol=0
        )


def test_read_only_input_arrays_are_accepted(solver: QPSolver) -> None:
    """Frozen dataclasses hand out read-only arrays; a backend must not need to write."""
    for n_eq in (0, 2):
        problem = random_problem(np.random.default_rng(31 + n_eq), n=8, n_in=12, n_eq=n_eq)
        frozen = {}
        for key in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
            value = getattr(problem, key)
            if value is not None:
                value = value.copy()
                value.flags.writeable = False
            frozen[key] = value
        frozen_problem = qpsolvers.Problem(**frozen)
        for _ in range(2):  # setup, then update
            # (the reference gets the writable original: qpsolvers' own daqp path rejects
            # read-only arrays with "buffer source array is read-only")
            assert_optimal(problem, solver.solve(frozen_problem).x, solver.name)


def test_solution_is_a_readonly_copy(solver: QPSolver) -> None:
    problems = drifting_sequence(np.random.default_rng(17), steps=3)
    first = solver.solve(problems[0])
    kept = first.x.copy()
    solver.solve(problems[2])
    np.testing.assert_array_equal(first.x, kept)  # not a view into reused solver memory
    with pytest.raises(ValueError):
        first.x[0] = 1.0


def test_reset_forces_a_cold_start(solver: QPSolver) -> None:
    problem = random_problem(np.random.default_rng(19))
    solver.solve(problem)
    assert solver.solve(problem).warm_started
    solver.reset()
    solution = solver.solve(problem)
    assert not solution.warm_started
    assert_optimal(problem, solution.x, solver.name)


def test_a_warm_start_whose_active_rows_all_turned_slack_is_exact(solver: QPSolver) -> None:
    """Only h changes, so the previous x still has zero residuals; its multipliers do not fit
    (ProxQP's residual test alone returned that x unchanged, 16 off the optimum)."""
    tight = slow_problem(np.random.default_rng(53), n=8, m=30)
    solver.solve(tight)
    slack = qpsolvers.Problem(tight.P, tight.q, tight.G, np.full(tight.h.shape, 1e3))
    solution = solver.solve(slack)
    assert solution.warm_started
    np.testing.assert_allclose(solution.x, -tight.q, atol=X_TOL)  # P = I


def test_malformed_problems_raise_value_error_naming_the_field(solver: QPSolver) -> None:
    P = np.eye(4)
    with pytest.raises(ValueError, match="q"):
        solver.solve(qpsolvers.Problem(P, np.zeros(3)))
    with pytest.raises(ValueError, match="G"):
        solver.solve(qpsolvers.Problem(P, np.zeros(4), np.ones((2, 3)), np.ones(2)))
    with pytest.raises(ValueError, match="h"):
        solver.solve(qpsolvers.Problem(P, np.zeros(4), np.ones((2, 4)), np.ones(3)))


def test_asymmetric_P_is_read_as_its_symmetric_part(solver: QPSolver) -> None:
    problem = random_problem(np.random.default_rng(37), n=8, n_in=20, n_eq=1)
    skew = np.triu(np.random.default_rng(38).standard_normal((8, 8)), 1)
    skew = skew - skew.T  # xᵀ skew x = 0: same objective, but triangles now differ
    asymmetric = qpsolvers.Problem(
        problem.P + skew,
        problem.q,
        problem.G,
        problem.h,
        problem.A,
        problem.b,
        problem.lb,
        problem.ub,
    )
    solution = solver.solve(asymmetric)
    assert_optimal(problem, solution.x, solver.name)


def test_unknown_solver_lists_the_installed_ones() -> None:
    with pytest.raises(UnknownSolverError) as caught:
        make_solver("quadprog-not-here")
    error = caught.value
    assert isinstance(error, ValueError)
    assert error.name == "quadprog-not-here"
    assert error.available == SOLVERS
    for name in SOLVERS:
        assert name in str(error)


@pytest.mark.parametrize("name", SOLVERS)
def test_unknown_setting_lists_valid_ones(name: str) -> None:
    with pytest.raises(ValueError, match="valid settings"):
        make_solver(name, not_a_setting=1.0)


@pytest.mark.parametrize("name", SOLVERS)
def test_settings_reach_the_backend(name: str) -> None:
    limit_name = {"osqp": "max_iter", "proxqp": "max_iter", "daqp": "iter_limit"}[name]
    starved = make_solver(name, **{limit_name: 1})
    assert starved.settings[limit_name] == 1
    problem = random_problem(np.random.default_rng(23), n=8, n_in=40, n_eq=2)
    with pytest.raises(SolverError) as caught:
        starved.solve(problem)
    assert caught.value.status == SolveStatus.MAX_ITER_REACHED
