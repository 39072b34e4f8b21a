"""OSQP backend: one native OSQP workspace kept alive, updated and warm-started every tick.

OSQP solves ``min ½ xᵀPx + qᵀx  s.t.  l ≤ C x ≤ u``. The three constraint blocks are stacked as

    C = [G; A; I],   l = [-inf; b; lb],   u = [h; b; ub]

(the identity block only when the problem has bounds). Both ``P`` (upper triangle, which is all
OSQP reads) and ``C`` are stored as CSC matrices with a FIXED pattern: every entry of ``P``'s
upper triangle and of ``[G; A]`` is stored, zeros included, so that a later ``update(Px=, Ax=)``
(which replaces the value arrays and cannot change the pattern) stays valid when an entry that was
zero becomes nonzero. The workspace is set up again only when the :class:`QPShape` changes or
after a failed solve. Matrix updates are skipped when ``P`` or ``[G; A]`` are bit-for-bit equal
to the previous tick's, since each one costs a KKT refactorisation.

Native calls. The backend drives osqp's compiled extension (``osqp.ext_builtin``, the module
``osqp.OSQP`` itself wraps) directly: its ``OSQPSolver`` is built from ``CSC`` views of arrays
laid out here once per shape (int32 indices, sorted, explicit zeros kept), updated with
``update_data_vec``/``update_data_mat`` and read back from ``info``/``solution``. The Python
wrapper around it re-validates and converts on every call what this backend already holds in
OSQP's layout: its ``setup`` (scipy's ``tril``/``triu``, casts, index sorting, settings copied
one by one) took 147 µs of CPU against 30 µs for the same native setup, and its
``update``/``solve`` (constants looked up through ``importlib``, a namespace of every info
field) 64 µs against 50 µs, measured on 8 variables and 28 rows here.

Time limit: OSQP's ``time_limit`` (seconds) is checked after every ADMM iteration against
OSQP's own clock: the native setup's time on a first solve, else the native updates' since the
last solve, plus the iterations so far (OSQP 1.x source, ``osqp_solve``). What this backend
does in Python before the native solve (its own share of a setup, ~60 µs, the matrix
comparisons and copies) is on no OSQP clock, so the limit is set just before the native
``solve``: what is left of the call's limit then, plus what OSQP has already counted (its
``setup_time`` or ``update_time``); back to the configured value (OSQP's "off", 1e10 s, by
default) for a solve without one. Set once before the setup or update instead, a solve after a
setup ran its whole limit after it, up to ~350 µs past the tick's budget on a 10,000-point tick
(benchmarks/tick_latency.py). Polishing, which runs after the iterations, is not bounded by
it, nor is a setup: a setup needed with less than :data:`SETUP_FIT` (half) of what it is
expected to take left is not started (status ``time_limit_reached``; the workspace of the
previous shape is kept). One started overruns the limit by about half a setup at most;
requiring a whole one would leave a law whose problem changed shape on the old shape for good
where setups are slow. The expectation is the CPU time of the last setup, times
:data:`SETUP_ESTIMATE_DECAY` for each setup not started since (so that one that took long,
like the first in a cold process at 2-3 times the others, cannot hold the next ones off for
good), but never below the least CPU time a setup took (the first left out). In the 1 kHz
service's budget (500 µs) the qp law's build leaves ~300 µs, so a setup, ~75 µs of CPU for a
tick-sized problem (OSQP's own part ~15), mostly fits.

Refinement. OSQP's "solved" is ADMM's stop at ``eps_abs``/``eps_rel``; polishing then guesses
the active set and solves it exactly. When the polish fails (``status_polish < 0``) the
answer is ADMM's, and on the QP law's ill-conditioned ticks (a 1e3 slack weight beside a
rank-deficient JᵀJ) its dual residual was 1e-4 to 3e-3 and x up to 6e-3 rad/s off the
optimum, on 2-5 ticks in 150 of the contract suite's loops. Such a solve is continued from
its iterate at :data:`REFINE_EPS` (the settings put back after), with
:data:`REFINE_SHARE` of the time left as its limit, since the polishing after it is not
bounded; the refined answer replaces the first when OSQP reports it solved, else the first
stands (OSQP's answer at the configured tolerance). Measured on those loops (iiwa 14 and
UR5, qp and hqp, Full and Reduced): every tick within 9e-7 rad/s of DAQP's optimum, where
raising the tolerance to 1e-8 for every solve cost the qp law's 1 kHz tick hundreds of
budget fallbacks (benchmarks/tick_latency.py).
"""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
import osqp

from controller.solvers.base import BackendResult, DenseQP, QPShape, QPSolver, SolveStatus

#: OSQP's linear algebra: its built-in one, named. ``osqp.OSQP()`` without it picks the
#: default by importing the optional ``osqp_cuda`` and ``osqp_mkl`` modules each time (osqp
#: 1.1 ``default_algebra``): where they are absent the failed imports search ``sys.path``
#: again on every construction (~25 file-system look-ups), 113 µs against 2 µs measured here.
ALGEBRA = "builtin"
#: Share of a setup's expected time that must be left to start one (module docstring).
SETUP_FIT = 0.5
#: Factor on the expected setup time for each setup not started for lack of time.
SETUP_ESTIMATE_DECAY = 0.8
#: ``eps_abs = eps_rel`` of the second solve after a failed polish (module docstring).
REFINE_EPS = 1e-9
#: Share of the time left that the second solve may take (its polishing runs after it).
REFINE_SHARE = 0.5

_OSQP_STATUS: dict[int, SolveStatus] = {
    osqp.SolverStatus.OSQP_SOLVED: SolveStatus.SOLVED,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: SolveStatus.INACCURATE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: SolveStatus.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE: SolveStatus.DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER_REACHED,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: SolveStatus.TIME_LIMIT_REACHED,
    osqp.SolverStatus.OSQP_NON_CVX: SolveStatus.NON_CONVEX,
}


#: osqp's compiled extension for :data:`ALGEBRA` (no workspace is allocated here).
_EXT = osqp.OSQP(algebra=ALGEBRA).ext
if _EXT.OSQP_USE_FLOAT or _EXT.OSQP_USE_LONG:  # the layout below is float64 / int32
    raise ImportError("osqp's builtin algebra must use float64 values and int32 indices")
#: OSQP's infinity: bounds beyond it are clipped to it, as ``osqp.OSQP`` does.
_INFTY = float(_EXT.OSQP_INFTY)


def _osqp_setting_names() -> frozenset[str]:
    return frozenset(k for k in dir(_EXT.OSQPSettings) if not k.startswith("_"))


def _native_settings(settings: dict[str, Any]) -> Any:
    """OSQP's defaults with ``settings`` (OSQP 1.x names) applied."""
    native = _EXT.OSQPSettings()
    _EXT.osqp_set_default_settings(native)
    for name, value in settings.items():
        setattr(native, name, value)
    return native


def _csc(data: np.ndarray, indices: np.ndarray, indptr: np.ndarray, shape: tuple[int, int]) -> Any:
    """The extension's CSC matrix over arrays already in its layout (sorted int32 indices).

    Its constructor reads a scipy matrix's ``shape``, ``nnz``, ``data``, ``indices`` and
    ``indptr``; a namespace of them skips scipy's own checks (~18 µs a matrix here)."""
    fields = {"data": data, "indices": indices, "indptr": indptr, "nnz": data.size}
    return _EXT.CSC(SimpleNamespace(shape=shape, **fields))


class _NativeError(Exception):
    """A native call reported an OSQP error code (its name in the message)."""

    def __init__(self, code: int | str, what: str) -> None:
        try:
            name = _EXT.osqp_error_type(int(code)).name
        except ValueError:  # not a number: the extension's own message
            name = "?"
        super().__init__(f"OSQP error {code} ({name}) in the {what}")


def _check(code: int, what: str) -> None:
    if code:
        raise _NativeError(code, what)


def _update_settings(solver: Any, native: Any) -> None:
    """``solver.update_settings(native)``; the extension raises ``ValueError`` (the OSQP
    error code its message) on settings OSQP refuses, or returns the code."""
    try:
        code = solver.update_settings(native)
    except ValueError as error:
        raise _NativeError(str(error), "settings update") from error
    _check(code, "settings update")


class OSQPSolver(QPSolver):
    """Persistent OSQP (ADMM) backend.

    Settings are OSQP 1.x names (``eps_abs``, ``polishing``, ``max_iter``, ...). Defaults and
    what was measured to choose them (8-variable drifting problems, DAQP as the exact
    reference):

    - ``eps_abs = eps_rel = 1e-6`` with ``polishing = True``: polishing returns the exact
      active-set solution (errors ~1e-13 on the synthetic problems). Without it, 1e-6 left x
      up to 2e-5 off, and 1e-7 ran into the iteration limit on ill-conditioned ticks. On the
      QP law's own ticks polishing fails now and then (runs of 2-5 ticks in 150 on the
      contract suite's loops, up to 6e-3 rad/s off): such a solve is refined (module
      docstring). Pitfall: OSQP 1.1 then prints "Polishing not needed - no active set detected at
      optimal point" from C, straight to file descriptor 1 and regardless of ``verbose``, on
      every solve whose solution has no active constraint. The QP law's damper slack sits on
      its bound s ≥ 0 whenever no damper is violated, so that is rare there; pass
      ``polishing=False`` (and a tighter eps) where it is not.
    - ``adaptive_rho_interval = 25`` (OSQP 1.x default 50): with 50, a warm start sometimes
      stalled for 1000-1700 iterations on a nearly unchanged problem.
    - ``max_iter = 10000`` (default 4000): some ill-conditioned ticks (rank-deficient JᵀJ next
      to a 1e3 slack weight) need more than 4000 ADMM iterations even from a cold start. That
      is ~10 ms, beyond a 2 ms tick: ``solve(..., time_limit_s=...)`` sets OSQP's
      ``time_limit`` to bound it, and the stop is a failure like any other. ADMM needs
      100-300 iterations per tick at this accuracy even warm-started (linear convergence),
      which is why OSQP is not the default backend.
    """

    name: ClassVar[str] = "osqp"
    native_time_limit: ClassVar[bool] = True
    DEFAULT_SETTINGS: ClassVar[dict[str, Any]] = {
        "eps_abs": 1e-6,
        "eps_rel": 1e-6,
        "polishing": True,
        "verbose": False,
        "max_iter": 10000,
        "adaptive_rho_interval": 25,
    }
    _SETTING_NAMES: ClassVar[frozenset[str] | None] = None

    def __init__(self, *, warm_start: bool = True, **settings: Any) -> None:
        super().__init__(warm_start=warm_start, **settings)
        #: The configured settings in OSQP's own form; its ``time_limit`` follows each solve.
        self._native = _native_settings(self._settings)
        #: ``time_limit`` of a solve given no limit: the configured one, else OSQP's "off".
        self._no_time_limit = float(self._native.time_limit)
        self._setup_cpu_s = 0.0  # what a setup is expected to take, CPU s (0: unknown)
        self._setup_floor_s = 0.0  # least CPU time of a setup but the first, s (0: unknown)
        self._setups = 0
        self._refines = 0  # solves polished in vain and solved again (module docstring)
        self._discard_workspace()

    @classmethod
    def valid_settings(cls) -> frozenset[str]:
        if cls._SETTING_NAMES is None:
            cls._SETTING_NAMES = _osqp_setting_names()
        return cls._SETTING_NAMES

    @property
    def expected_setup_s(self) -> float:
        """CPU time a setup is expected to take, s (0 until one ran; module docstring)."""
        return self._setup_cpu_s

    @property
    def refines(self) -> int:
        """Solves whose polishing failed and that were solved again (module docstring)."""
        return self._refines

    def _discard_workspace(self) -> None:
        self._osqp: Any = None  # the extension's OSQPSolver
        self._shape: QPShape | None = None
        self._time_limit = self._no_time_limit  # the workspace's time_limit setting
        self._first_run = True  # OSQP's clock counts the setup (else the updates) in its limit
        self._x_prev: np.ndarray | None = None
        self._y_prev: np.ndarray | None = None

    def _setup(self, qp: DenseQP) -> None:
        n, n_in, n_eq, has_box = shape = qp.shape
        m_dense = n_in + n_eq
        m = m_dense + (n if has_box else 0)
        # P: upper triangle, column j holds rows 0..j. np.tril_indices enumerates (j, i<=j)
        # row by row, i.e. exactly the CSC order of the upper triangle when read as (col, row).
        cols, rows = np.tril_indices(n)
        self._P_rows, self._P_cols = rows, cols
        P_indptr = np.concatenate(([0], np.cumsum(np.arange(1, n + 1)))).astype(np.int32)
        P_csc = _csc(qp.P[rows, cols], rows.astype(np.int32), P_indptr, (n, n))
        # C = [G; A; I]: column j holds rows 0..m_dense-1, then (bounds) row m_dense + j.
        per_col = m_dense + (1 if has_box else 0)
        self._C_data = np.empty((n, per_col))
        self._C_data[:, m_dense:] = 1.0
        C_indices = np.empty((n, per_col), dtype=np.int32)
        C_indices[:, :m_dense] = np.arange(m_dense)
        if has_box:
            C_indices[:, m_dense] = m_dense + np.arange(n)
        C_indptr = (np.arange(n + 1) * per_col).astype(np.int32)
        self._fill_C(qp)
        C_csc = _csc(self._C_data.ravel(), C_indices.ravel(), C_indptr, (m, n))
        self._l = np.empty(m)
        self._u = np.empty(m)
        self._l[:n_in] = -_INFTY
        self._fill_bounds(qp)
        q = np.ascontiguousarray(qp.q, dtype=float)
        try:  # the extension copies every array into its own workspace
            solver = _EXT.OSQPSolver(P_csc, q, C_csc, self._l, self._u, m, n, self._native)
        except ValueError as error:  # the extension's refusal, the OSQP error code its message
            raise _NativeError(str(error), "setup") from error
        self._time_limit = float(self._native.time_limit)
        self._first_run = True
        self._osqp = solver
        self._shape = shape
        self._P_last = qp.P.copy()
        self._GA_last = (qp.G.copy(), qp.A.copy())

    def _fill_C(self, qp: DenseQP) -> None:
        n_in = qp.G.shape[0]
        self._C_data[:, :n_in] = qp.G.T
        self._C_data[:, n_in : n_in + qp.A.shape[0]] = qp.A.T

    def _fill_bounds(self, qp: DenseQP) -> None:
        n_in, n_eq = qp.G.shape[0], qp.A.shape[0]
        m_dense = n_in + n_eq
        # Clipped to OSQP's infinity, as ``osqp.OSQP`` does: OSQP reads beyond it as infinite.
        np.clip(qp.h, -_INFTY, _INFTY, out=self._u[:n_in])
        np.clip(qp.b, -_INFTY, _INFTY, out=self._l[n_in:m_dense])
        self._u[n_in:m_dense] = self._l[n_in:m_dense]
        if qp.lb is not None:
            np.clip(qp.lb, -_INFTY, _INFTY, out=self._l[m_dense:])
            np.clip(qp.ub, -_INFTY, _INFTY, out=self._u[m_dense:])

    def _update(self, qp: DenseQP) -> None:
        solver = self._osqp
        P_x = A_x = None
        if not np.array_equal(qp.P, self._P_last):
            P_x = qp.P[self._P_rows, self._P_cols]
            self._P_last = qp.P.copy()
        G_last, A_last = self._GA_last
        if not (np.array_equal(qp.G, G_last) and np.array_equal(qp.A, A_last)):
            self._fill_C(qp)
            A_x = self._C_data.ravel()
            self._GA_last = (qp.G.copy(), qp.A.copy())
        self._fill_bounds(qp)
        _check(solver.update_data_vec(np.ascontiguousarray(qp.q), self._l, self._u), "update")
        if P_x is not None or A_x is not None:
            _check(solver.update_data_mat(P_x, None, A_x, None), "update")

    def _refine(self, time_left_s: float) -> Any:
        """Solve again from the last iterate at :data:`REFINE_EPS`, within ``time_left_s``;
        the settings are put back after. Returns OSQP's info of the second solve.

        Raises:
            _NativeError: A settings update failed (the workspace is then in doubt).
        """
        native = self._native
        eps_abs, eps_rel, time_limit = native.eps_abs, native.eps_rel, native.time_limit
        native.eps_abs = native.eps_rel = REFINE_EPS
        native.time_limit = max(time_left_s, 1e-9)
        try:
            _update_settings(self._osqp, native)
            self._osqp.solve()
        finally:
            native.eps_abs, native.eps_rel, native.time_limit = eps_abs, eps_rel, time_limit
        _update_settings(self._osqp, native)
        self._refines += 1
        return self._osqp.info

    def _solve_dense(self, qp: DenseQP, time_limit_s: float | None) -> BackendResult:
        deadline = None if time_limit_s is None else time.perf_counter() + time_limit_s
        reuse = self._osqp is not None and self._shape == qp.shape
        try:
            if reuse:
                self._update(qp)
            elif time_limit_s is not None and time_limit_s < SETUP_FIT * self._setup_cpu_s:
                # A setup cannot be interrupted: one far from fitting is not started.
                detail = f"no time left for a setup (~{self._setup_cpu_s * 1e6:.0f} µs)"
                decayed = self._setup_cpu_s * SETUP_ESTIMATE_DECAY
                self._setup_cpu_s = max(decayed, self._setup_floor_s)
                return BackendResult(None, SolveStatus.TIME_LIMIT_REACHED, None, False, detail)
            else:
                start = time.thread_time()
                self._setup(qp)
                self._setup_cpu_s = took = time.thread_time() - start
                self._setups += 1
                if self._setups == 2:  # the first, in a cold process, costs 2-3 times more
                    self._setup_floor_s = took
                elif self._setups > 2:
                    self._setup_floor_s = min(self._setup_floor_s, took)
            warm = reuse and self.warm_start and self._x_prev is not None
            if warm:
                self._osqp.warm_start(self._x_prev, self._y_prev)
            elif reuse:
                n, m = qp.shape.n, self._l.shape[0]
                self._osqp.warm_start(np.zeros(n), np.zeros(m))
            if not self._limit_native(deadline):
                step = "update" if reuse else "setup"
                detail = f"no time left for the iterations after the {step}"
                return BackendResult(None, SolveStatus.TIME_LIMIT_REACHED, None, warm, detail)
        except _NativeError as error:
            self._discard_workspace()
            return BackendResult(None, SolveStatus.FAILED, None, False, str(error))
        self._osqp.solve()
        self._first_run = False
        info = self._osqp.info
        status = _OSQP_STATUS.get(int(info.status_val), SolveStatus.FAILED)
        if status is not SolveStatus.SOLVED:
            return BackendResult(None, status, int(info.iter), warm, f"OSQP status '{info.status}'")
        self._keep_solution()
        iterations = int(info.iter)
        left = self._no_time_limit if deadline is None else deadline - time.perf_counter()
        if self._native.polishing and info.status_polish < 0 and left > 0.0:
            # (with nothing left the answer is late whatever it is: QPSolver.solve refuses it)
            x = self._x_prev
            try:
                refined = self._refine(REFINE_SHARE * left)
            except _NativeError:  # the first answer stands; the next solve sets up afresh
                self._discard_workspace()
                return BackendResult(x, status, iterations, warm)
            iterations += int(refined.iter)
            if _OSQP_STATUS.get(int(refined.status_val)) is SolveStatus.SOLVED:
                self._keep_solution()
        return BackendResult(self._x_prev, status, iterations, warm)

    def _limit_native(self, deadline: float | None) -> bool:
        """Set OSQP's ``time_limit`` for the native solve about to start: what is left until
        ``deadline`` (perf_counter s; None: no limit) plus what OSQP's clock already holds
        (module docstring). False when nothing is left.

        Raises:
            _NativeError: The settings update failed.
        """
        if deadline is None:
            limit = self._no_time_limit
        else:
            left = deadline - time.perf_counter()
            if not left > 0.0:
                return False
            info = self._osqp.info
            limit = left + (info.setup_time if self._first_run else info.update_time)
        if limit != self._time_limit:
            self._native.time_limit = limit
            _update_settings(self._osqp, self._native)
            self._time_limit = limit
        return True

    def _keep_solution(self) -> None:
        """Copy OSQP's solution out (the answer, and the next solve's warm start)."""
        solution = self._osqp.solution
        self._x_prev = np.array(solution.x)
        self._y_prev = np.array(solution.y)
