"""Common interface of the QP backends: one persistent, warm-started solver per control loop.

Every backend solves the ``qpsolvers.Problem`` form

    minimise   ½ xᵀ P x + qᵀ x
    subject to G x ≤ h,   A x = b,   lb ≤ x ≤ ub

with dense ``P`` (n, n), ``G`` (n_in, n), ``A`` (n_eq, n). An instance keeps its native solver
workspace alive between calls: when the next problem has the same :class:`QPShape` it only
updates the data and warm-starts from the previous solution; when the shape changes (or after a
failed solve) it re-initialises from scratch.

Failures never return a vector: an infeasible, unbounded, iteration-limited or otherwise failed
solve, non-finite data, or a non-finite result raises
:class:`~controller.solvers.errors.SolverError`.

Time limits. ``solve(problem, time_limit_s=...)`` bounds one solve's wall time (the control
tick hands each solve what is left of its budget, docs/architecture.md §2). A backend that
stops itself at a limit (:attr:`QPSolver.native_time_limit`: OSQP's and DAQP's native
``time_limit``; ProxQP, which has none in proxsuite 0.8, an outer-iteration cap drawn from
it) gets what remains of it when the native call starts and stops there. Whatever the
backend, a solve stopped by its limit, or one that finished after it, raises
``SolverError`` with status ``time_limit_reached``: it never returns a vector.
Malformed problems (wrong shapes) raise ``ValueError`` naming the field. An asymmetric ``P`` is
read as its symmetric part ½(P + Pᵀ), which is what ½ xᵀPx means, by every backend alike.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar, NamedTuple

import numpy as np
import qpsolvers
import scipy.sparse as spa

from controller.solvers.errors import SolverError
from robots.errors import InputError


class SolveStatus(StrEnum):
    """Normalised outcome of a solve, the same vocabulary for every backend."""

    SOLVED = "solved"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"  # unbounded below
    NON_CONVEX = "non_convex"
    MAX_ITER_REACHED = "max_iter_reached"
    INACCURATE = "inaccurate"  # stopped at a looser tolerance than the one asked for
    NON_FINITE_INPUT = "non_finite_input"
    NON_FINITE_RESULT = "non_finite_result"
    TIME_LIMIT_REACHED = "time_limit_reached"
    FAILED = "failed"  # anything else the backend reports


# Verdicts a warm start can fake; re-checked from a cold start before being raised.
_RETRY_COLD = frozenset({SolveStatus.PRIMAL_INFEASIBLE, SolveStatus.DUAL_INFEASIBLE})


@dataclass(frozen=True)
class QPSolution:
    """Result of a successful solve.

    Attributes:
        x: (n,) primal solution, read-only copy (not a view into solver memory).
        status: Always ``SolveStatus.SOLVED`` (failures raise instead).
        iterations: Iterations the backend reports (ADMM, proximal or active-set steps), or None.
        solve_time_s: Wall time of the whole ``solve`` call, seconds (validation, data packing,
            native update and solve).
        warm_started: True when the native workspace was reused and seeded with the previous
            solution (same shape as the previous successful solve; for DAQP, its active set).
        objective: ½ xᵀ P x + qᵀ x at ``x``, computed here the same way for every backend.
    """

    x: np.ndarray
    status: str
    iterations: int | None
    solve_time_s: float
    warm_started: bool
    objective: float


class QPShape(NamedTuple):
    """Dimensions that decide whether a native workspace can be reused."""

    n: int
    n_in: int
    n_eq: int
    has_box: bool


class DenseQP(NamedTuple):
    """A validated, dense, float64 view of a ``qpsolvers.Problem`` (internal to the backends).

    ``P`` is the symmetric part ½(P + Pᵀ) of the problem's P (a new array each call).

    Absent blocks are empty arrays: ``G`` (0, n) and ``h`` (0,) when there are no inequalities,
    ``A`` (0, n) and ``b`` (0,) when there are no equalities. ``lb``/``ub`` are both (n,) when the
    problem has any bound (a missing side is filled with ∓inf), both None otherwise. The arrays
    may be the problem's own (no copy): backends must not write to them.
    """

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray
    h: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray | None
    ub: np.ndarray | None
    shape: QPShape

    @staticmethod
    def from_problem(problem: qpsolvers.Problem, solver: str) -> DenseQP:
        """Validate ``problem`` and convert it to dense float64 arrays.

        Raises:
            InputError: A block has the wrong shape, or a matrix comes without its vector (or
                the reverse).
            SolverError: Non-finite data (NaN anywhere; inf outside the directions that mean
                "no constraint": ``h = +inf``, ``lb = -inf``, ``ub = +inf``), status
                ``non_finite_input``; or ``lb > ub``, status ``primal_infeasible``.
        """
        P = _as_matrix(problem.P)
        if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] == 0:
            raise InputError(f"P must be a non-empty square (n, n) matrix, got shape {P.shape}")
        n = P.shape[0]
        q = _as_vector(problem.q, "q", n)
        G, h = _as_block(problem.G, problem.h, "G", "h", n)
        A, b = _as_block(problem.A, problem.b, "A", "b", n)
        lb = None if problem.lb is None else _as_vector(problem.lb, "lb", n)
        ub = None if problem.ub is None else _as_vector(problem.ub, "ub", n)

        # ½ xᵀPx only sees P's symmetric part; backends read different triangles of P (OSQP the
        # upper one), so all of them get exactly that part. Bit-exact when P is symmetric.
        P = P + P.T
        P *= 0.5
        # One reduction per block (each numpy call costs ~0.5-1 us at this size): a sum is
        # finite iff every entry is (barring overflow near 1e308, which is rejected too).
        if not math.isfinite(P.sum()):
            raise SolverError(
                solver, SolveStatus.NON_FINITE_INPUT, problem, "P has NaN or inf entries"
            )
        finite = math.isfinite(q.sum())
        if G.shape[0]:
            finite = finite and math.isfinite(G.sum()) and h.min() > -np.inf
        if A.shape[0]:
            finite = finite and math.isfinite(A.sum()) and math.isfinite(b.sum())
        if not finite:
            _raise_non_finite(q, G, h, A, b, solver, problem)
        if lb is not None or ub is not None:
            if lb is None:
                lb = np.full(n, -np.inf)
            if ub is None:
                ub = np.full(n, np.inf)
            # NaN, lb = +inf, ub = -inf and lb > ub all make this false.
            if not (ub - lb).min() >= 0.0:
                _raise_bad_bounds(lb, ub, solver, problem)
        shape = QPShape(n, G.shape[0], A.shape[0], lb is not None)
        return DenseQP(P, q, G, h, A, b, lb, ub, shape)


class BackendResult(NamedTuple):
    """What a backend hands back to :meth:`QPSolver.solve` (internal)."""

    x: np.ndarray | None
    status: SolveStatus
    iterations: int | None
    warm_started: bool
    detail: str = ""


class QPSolver(ABC):
    """A persistent QP solver for one control loop (not thread-safe: one instance per loop).

    Subclasses set :attr:`name` and :attr:`DEFAULT_SETTINGS` and implement
    :meth:`_solve_dense` and :meth:`_discard_workspace`.

    Args:
        warm_start: Seed each solve with the previous solution when the shape is unchanged.
            False keeps the workspace alive (no re-setup) but starts every solve cold; useful to
            measure what warm starting buys.
        **settings: Native solver settings overriding :attr:`DEFAULT_SETTINGS`; unknown names
            raise ``ValueError`` listing the valid ones.
    """

    name: ClassVar[str]
    DEFAULT_SETTINGS: ClassVar[Mapping[str, Any]]
    #: The native solver stops itself at a time limit (else only a late result is refused).
    native_time_limit: ClassVar[bool] = False

    def __init__(self, *, warm_start: bool = True, **settings: Any) -> None:
        unknown = sorted(set(settings) - set(self.valid_settings()))
        if unknown:
            raise InputError(
                f"Unknown {self.name} settings {unknown}; valid settings: "
                f"{', '.join(sorted(self.valid_settings()))}"
            )
        self.warm_start = warm_start
        self._settings: dict[str, Any] = {**self.DEFAULT_SETTINGS, **settings}

    @property
    def settings(self) -> dict[str, Any]:
        """Native settings in use (a copy)."""
        return dict(self._settings)

    @classmethod
    @abstractmethod
    def valid_settings(cls) -> frozenset[str]:
        """Names of the native settings this backend accepts."""

    def solve(self, problem: qpsolvers.Problem, time_limit_s: float | None = None) -> QPSolution:
        """Solve ``problem``, reusing and warm-starting the native workspace when possible.

        Args:
            problem: Dense problem; ``P`` (n, n) positive definite (its symmetric part), ``q`` (n,),
                optional ``G`` (n_in, n) / ``h`` (n_in,), ``A`` (n_eq, n) / ``b`` (n_eq,),
                ``lb`` / ``ub`` (n,).
            time_limit_s: Wall time this call may take, s; None (the default) for no limit.
                Not > 0: nothing is solved, nor the problem validated. Backends with a
                native limit get what is left of it when their native call starts.

        Returns:
            The solution; ``x`` is finite.

        Raises:
            SolverError: The solve failed or the data is non-finite (see :class:`SolveStatus`);
                status ``time_limit_reached`` when ``time_limit_s`` ran out (no time left to
                start, the backend stopped at its limit, or it finished after it).
                A warm-started solve declared infeasible is retried once from a fresh
                workspace before this is raised (when time is left); after a failure the
                workspace is discarded, so the next solve starts cold, except after a
                time-limit stop: the workspace holds this tick's data and the last
                solution's warm start, both still valid.
            InputError: The problem is malformed (shapes).
        """
        start = time.perf_counter()
        if time_limit_s is not None and not time_limit_s > 0.0:
            # Before the validation too: ~16 µs here, ~100 µs after a 10,000-point tick's
            # distances have left the caches cold, on a tick already past its budget.
            raise SolverError(
                self.name, SolveStatus.TIME_LIMIT_REACHED, problem, "no time left to start"
            )
        qp = DenseQP.from_problem(problem, self.name)
        left = _time_left(time_limit_s, start)
        if left is not None and not left > 0.0:
            raise SolverError(
                self.name, SolveStatus.TIME_LIMIT_REACHED, problem, "no time left to start"
            )
        result = self._solve_dense(qp, left)
        if result.status in _RETRY_COLD and result.warm_started:
            # A warm start from a very different previous problem can mislead an infeasibility
            # test (ProxQP, at its default tolerance, declared such a feasible problem primal
            # infeasible): that verdict is only believed once a cold start confirms it.
            self.reset()
            left = _time_left(time_limit_s, start)
            if left is not None and not left > 0.0:
                detail = f"{result.status} from a warm start, no time left to confirm it cold"
                raise SolverError(self.name, SolveStatus.TIME_LIMIT_REACHED, problem, detail)
            result = self._solve_dense(qp, left)
        if result.status is not SolveStatus.SOLVED:
            if result.status is not SolveStatus.TIME_LIMIT_REACHED:
                self.reset()
            raise SolverError(self.name, result.status, problem, result.detail)
        if result.x is None or not math.isfinite(result.x.sum()):
            self.reset()
            raise SolverError(
                self.name, SolveStatus.NON_FINITE_RESULT, problem, "solver reported success"
            )
        elapsed = time.perf_counter() - start
        if time_limit_s is not None and elapsed > time_limit_s:
            # Solved, but late (ProxQP's cap is drawn from an estimate; OSQP's polishing runs
            # past its own limit): a late answer is not used either. The workspace stays warm.
            detail = (
                f"solved in {elapsed * 1e6:.0f} µs, past its limit of {time_limit_s * 1e6:.0f} µs"
            )
            raise SolverError(self.name, SolveStatus.TIME_LIMIT_REACHED, problem, detail)
        x = np.array(result.x, dtype=np.float64)  # copy: native buffers are reused
        x.flags.writeable = False
        # Computed here, not taken from the backend: DAQP's fval includes its proximal
        # regularisation when P is singular (off by ~3e-7 on an HQP slack level).
        objective = 0.5 * float(x @ qp.P @ x) + float(qp.q @ x)
        return QPSolution(
            x=x,
            status=SolveStatus.SOLVED,
            iterations=result.iterations,
            solve_time_s=elapsed,
            warm_started=result.warm_started,
            objective=objective,
        )

    def reset(self) -> None:
        """Drop the native workspace and the warm-start memory; the next solve starts cold."""
        self._discard_workspace()

    @abstractmethod
    def _solve_dense(self, qp: DenseQP, time_limit_s: float | None) -> BackendResult:
        """Update (or create) the native workspace with ``qp`` and solve it, within
        ``time_limit_s`` (> 0, s) when the backend has a native limit (None: no limit)."""

    @abstractmethod
    def _discard_workspace(self) -> None:
        """Forget the native workspace and any warm-start state."""


def _time_left(time_limit_s: float | None, start: float) -> float | None:
    """What is left of ``time_limit_s`` since ``start`` (perf_counter s), or None."""
    if time_limit_s is None:
        return None
    return time_limit_s - (time.perf_counter() - start)


def _raise_non_finite(
    q: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    solver: str,
    problem: qpsolvers.Problem,
) -> None:
    for name, value in (("q", q), ("G", G), ("A", A), ("b", b)):
        if not np.isfinite(value).all():
            detail = f"{name} has NaN or inf entries"
            break
    else:
        if h.size and not h.min() > -np.inf:
            detail = "h has NaN or -inf entries"
        else:
            detail = "entries too large to sum in float64 (|value| near 1e308)"
    raise SolverError(solver, SolveStatus.NON_FINITE_INPUT, problem, detail)


def _raise_bad_bounds(
    lb: np.ndarray, ub: np.ndarray, solver: str, problem: qpsolvers.Problem
) -> None:
    if np.isnan(lb).any() or (lb == np.inf).any():
        raise SolverError(
            solver, SolveStatus.NON_FINITE_INPUT, problem, "lb has NaN or +inf entries"
        )
    if np.isnan(ub).any() or (ub == -np.inf).any():
        raise SolverError(
            solver, SolveStatus.NON_FINITE_INPUT, problem, "ub has NaN or -inf entries"
        )
    i = int(np.flatnonzero(lb > ub)[0])
    raise SolverError(
        solver,
        SolveStatus.PRIMAL_INFEASIBLE,
        problem,
        f"lb[{i}] = {lb[i]:.6g} > ub[{i}] = {ub[i]:.6g}",
    )


def _as_matrix(M: Any) -> np.ndarray:
    if type(M) is np.ndarray and M.dtype == np.float64 and M.flags.c_contiguous and M.ndim == 2:
        return M  # the common case, without the generic conversions
    if spa.issparse(M):
        return np.ascontiguousarray(M.toarray(), dtype=np.float64)
    out = np.ascontiguousarray(M, dtype=np.float64)
    if out.ndim == 1:
        out = out.reshape(1, -1)
    return out


def _as_vector(v: Any, name: str, size: int) -> np.ndarray:
    if type(v) is np.ndarray and v.dtype == np.float64 and v.shape == (size,):
        return v
    out = np.asarray(v, dtype=np.float64).reshape(-1)
    if out.shape[0] != size:
        raise InputError(f"{name} must have shape ({size},), got {np.shape(v)}")
    return out


_EMPTY_BLOCKS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _empty_block(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Shared (0, n) matrix and (0,) vector for an absent block (size 0: nothing to mutate)."""
    block = _EMPTY_BLOCKS.get(n)
    if block is None:
        block = _EMPTY_BLOCKS[n] = (np.zeros((0, n)), np.zeros(0))
    return block


def _as_block(M: Any, v: Any, m_name: str, v_name: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    if M is None and v is None:
        return _empty_block(n)
    if M is None or v is None:
        missing = m_name if M is None else v_name
        raise InputError(f"{m_name} and {v_name} must be given together; {missing} is None")
    mat = _as_matrix(M)
    if mat.ndim != 2 or mat.shape[1] != n:
        raise InputError(f"{m_name} must have shape (m, {n}), got {mat.shape}")
    vec = _as_vector(v, v_name, mat.shape[0])
    return mat, vec
