"""Latency of the persistent QP backends on a slowly varying, tick-sized problem.

The problem imitates one tick of the weighted QP law (docs/architecture.md §6): 7 joint velocities
plus one damper slack; cost ‖J q̇ − ẋ_c‖² + λ²‖q̇‖² + w_s s²; 30 velocity-damper rows
``−n̂ᵀ J_p q̇ − s ≤ h``; joint-velocity bounds and ``s ≥ 0``; optionally one equality row (an
orientation-lock component). Everything (J, the damper normals and Jacobians, the bounds of the
dampers, the task velocity) moves slowly with time at a 2 ms tick, so consecutive problems have
the same shape and nearly the same solution, as in the controller.

For every installed backend it times ``make_solver(name).solve`` (kept alive, warm-started) and,
for comparison, ``qpsolvers.solve_problem(problem, solver=name)`` (a fresh solver each call) at
matching tolerances; the first call (setup) is reported apart. It also reports each path's
worst deviation from DAQP's exact active-set solution.

    .venv/bin/python benchmarks/solver_latency.py [--solves 2000] [--json out.json]

Garbage collection is disabled while timing (it measures the solvers, not the collector).
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import qpsolvers

from controller.solvers import DEFAULT_SOLVER, available_solvers, make_solver

TICK_S = 0.002
N_JOINTS = 7
N_DAMPERS = 30
DQ_MAX_RAD_S = 1.5
SLACK_WEIGHT = 1e3
DAMPING = 1e-2

# qpsolvers.solve_problem settings matching the persistent backends' defaults (ProxQP's one-shot
# solve has no eps_primal_inf).
QPSOLVERS_SETTINGS: dict[str, dict[str, object]] = {
    "daqp": {"iter_limit": 1000},
    "osqp": {
        "eps_abs": 1e-6,
        "eps_rel": 1e-6,
        "polishing": True,
        "adaptive_rho_interval": 25,
        "max_iter": 10000,
        "raise_error": False,
    },
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0, "max_iter": 1000},
}


def make_sequence(steps: int, n_eq: int, seed: int) -> list[qpsolvers.Problem]:
    """``steps`` consecutive ticks of a drifting 8-variable QP (7 joints + 1 slack)."""
    rng = np.random.default_rng(seed)
    n = N_JOINTS + 1
    J0, J1 = rng.standard_normal((2, 6, N_JOINTS)) * 0.4
    Jp0, Jp1 = rng.standard_normal((2, N_DAMPERS, 3, N_JOINTS)) * 0.3
    normals = rng.standard_normal((N_DAMPERS, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    phase = rng.uniform(0.0, 2.0 * np.pi, N_DAMPERS)
    w_task = 2.0 * np.pi * 0.5  # rad/s of the slow drift
    problems = []
    for k in range(steps):
        t = k * TICK_S
        s, c = np.sin(w_task * t), np.cos(w_task * t)
        J = J0 + 0.1 * s * J1
        xdot_c = np.array([0.2 * c, 0.2 * s, 0.05, 0.1 * s, 0.0, 0.1 * c])
        P = np.zeros((n, n))
        P[:N_JOINTS, :N_JOINTS] = J.T @ J + DAMPING * np.eye(N_JOINTS)
        P[N_JOINTS, N_JOINTS] = SLACK_WEIGHT
        P = 0.5 * (P + P.T)
        q = np.zeros(n)
        q[:N_JOINTS] = -J.T @ xdot_c
        Jp = Jp0 + 0.1 * s * Jp1  # (M, 3, 7)
        G = np.empty((N_DAMPERS, n))
        G[:, :N_JOINTS] = -np.einsum("mi,mij->mj", normals, Jp)
        G[:, N_JOINTS] = -1.0
        # damper bound xi (d - d_s)/(r - d_s): some rows tight, a few violated without slack
        h = 0.3 * (0.5 + 0.5 * np.sin(w_task * t + phase)) - 0.02
        lb = np.concatenate([np.full(N_JOINTS, -DQ_MAX_RAD_S), [0.0]])
        ub = np.concatenate([np.full(N_JOINTS, DQ_MAX_RAD_S), [np.inf]])
        A = b = None
        if n_eq:
            A = np.zeros((n_eq, n))
            A[:, :N_JOINTS] = J[5 - n_eq + 1 :]
            b = np.full(n_eq, 0.05 * c)
        problems.append(qpsolvers.Problem(P, q, G, h, A, b, lb, ub))
    return problems


def time_path(
    solve: Callable[[qpsolvers.Problem], np.ndarray], problems: list[qpsolvers.Problem]
) -> tuple[np.ndarray, list[np.ndarray]]:
    times_s = np.empty(len(problems))
    xs = []
    gc.collect()
    gc.disable()
    try:
        for k, problem in enumerate(problems):
            start = time.perf_counter()
            x = solve(problem)
            times_s[k] = time.perf_counter() - start
            xs.append(x)
    finally:
        gc.enable()
    return times_s, xs


def summarise(path: str, times_s: np.ndarray, xs: list[np.ndarray], x_ref: list[np.ndarray]):
    steady_us = times_s[1:] * 1e6
    error = max(float(np.max(np.abs(x - r))) for x, r in zip(xs, x_ref, strict=True))
    return {
        "path": path,
        "first_us": float(times_s[0] * 1e6),
        "median_us": float(np.median(steady_us)),
        "p99_us": float(np.percentile(steady_us, 99)),
        "max_us": float(np.max(steady_us)),
        "max_error_vs_exact": error,
    }


def run_variant(label: str, problems: list[qpsolvers.Problem]) -> list[dict[str, object]]:
    reference = make_solver("daqp") if "daqp" in available_solvers() else None
    x_ref = [
        reference.solve(p).x
        if reference
        else qpsolvers.solve_problem(p, solver="proxqp", eps_abs=1e-10).x
        for p in problems
    ]
    rows = []
    for name in available_solvers():
        solver = make_solver(name)
        iterations: list[int] = []

        def solve_persistent(problem: qpsolvers.Problem, solver=solver, iterations=iterations):
            solution = solver.solve(problem)
            iterations.append(solution.iterations or 0)
            return solution.x

        times_s, xs = time_path(solve_persistent, problems)
        row = summarise(f"veer {name}", times_s, xs, x_ref)
        row["mean_iterations"] = float(np.mean(iterations[1:]))
        rows.append(row)

        settings = QPSOLVERS_SETTINGS.get(name, {})

        def solve_qpsolvers(problem: qpsolvers.Problem, name=name, settings=settings):
            solution = qpsolvers.solve_problem(problem, solver=name, **settings)
            if not solution.found:
                raise RuntimeError(f"qpsolvers {name} found no solution")
            return solution.x

        times_s, xs = time_path(solve_qpsolvers, problems)
        rows.append(summarise(f"qpsolvers {name}", times_s, xs, x_ref))
    for row in rows:
        row["variant"] = label
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solves", type=int, default=2000, help="ticks per path (default 2000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args()

    results = []
    for label, n_eq in (("30 ineq + bounds", 0), ("30 ineq + bounds + 1 eq", 1)):
        problems = make_sequence(args.solves, n_eq, args.seed)
        rows = run_variant(label, problems)
        results += rows
        print(f"\n{label}: n = {problems[0].P.shape[0]}, {args.solves} solves, 2 ms drift")
        print(
            f"{'path':<18}{'median us':>11}{'p99 us':>10}{'max us':>10}{'first us':>10}"
            f"{'iters':>8}{'max err':>10}"
        )
        for row in rows:
            iters = row.get("mean_iterations")
            iters_text = f"{iters:8.1f}" if iters is not None else f"{'':>8}"
            print(
                f"{row['path']:<18}{row['median_us']:11.1f}{row['p99_us']:10.1f}"
                f"{row['max_us']:10.1f}{row['first_us']:10.1f}{iters_text}"
                f"{row['max_error_vs_exact']:10.1e}"
            )
    print(f"\nDEFAULT_SOLVER = {DEFAULT_SOLVER!r}")
    if args.json is not None:
        payload = {
            "benchmark": "solver_latency",
            "python": platform.python_version(),
            "machine": platform.machine(),
            "processor": platform.processor(),
            "solves": args.solves,
            "seed": args.seed,
            "default_solver": DEFAULT_SOLVER,
            "results": results,
        }
        args.json.write_text(json.dumps(payload, indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
