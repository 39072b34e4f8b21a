"""DAQP backend: dual active-set solver, one ``daqp.Model`` workspace kept alive.

DAQP solves ``min ½ xᵀHx + fᵀx  s.t.  blower ≤ [I; C] x ≤ bupper`` where the first ``ms``
entries of the bound vectors are *simple bounds* on x (no matrix row). The stacking is

    bounds (simple, only when the problem has lb/ub):  lb ≤ x ≤ ub
    C = [G; A]:  -1e30 ≤ G x ≤ h   (sense 0, inequality)
                     b ≤ A x ≤ b   (sense 5, equality)

with ±inf clipped to DAQP's infinity ±1e30.

Warm start: DAQP does not take a warm-start *point* the way ADMM or augmented-Lagrangian
solvers do (``primal_start``/``dual_start`` only pick an initial working set, and qpsolvers'
DAQP interface ignores ``initvals``), so there is no previous x to feed it. What it does reuse
is the *working set*: ``daqp.Model.update`` keeps the active set of the previous solve, so a
slowly varying problem is re-solved in about one active-set iteration instead of ~10 from
scratch (measured: tests/test_solvers_contract.py, benchmarks/solver_latency.py). That is what
``warm_started`` reports for this backend. With ``warm_start=False`` the sense flags are
re-sent on every update, which resets the working set. The bound and stacking buffers are
allocated once per shape and refilled in place.

Time limit: DAQP's ``time_limit`` setting (seconds, 0 = none; DAQP >= 0.8, wall clock from
the start of ``solve``, checked every 32 active-set iterations, exit flag -7) is set to what is
left of the solve's limit before each solve. A tick-sized problem needs a few iterations, so
the limit binds only on a cycling or pathological solve.
"""

from __future__ import annotations

from ctypes import c_int
from typing import Any, ClassVar

import daqp
import numpy as np

from controller.solvers.base import BackendResult, DenseQP, QPShape, QPSolver, SolveStatus

#: DAQP's infinity: bounds beyond it are treated as absent.
DAQP_INF = 1e30
_SENSE_INEQUALITY = 0
_SENSE_EQUALITY = 5

# Exit flags from DAQP's constants.h.
_DAQP_STATUS: dict[int, SolveStatus] = {
    1: SolveStatus.SOLVED,  # EXIT_OPTIMAL
    -1: SolveStatus.PRIMAL_INFEASIBLE,  # EXIT_INFEASIBLE
    -3: SolveStatus.DUAL_INFEASIBLE,  # EXIT_UNBOUNDED
    -4: SolveStatus.MAX_ITER_REACHED,  # EXIT_ITERLIMIT
    -5: SolveStatus.NON_CONVEX,  # EXIT_NONCONVEX
    -7: SolveStatus.TIME_LIMIT_REACHED,  # EXIT_TIMELIMIT
}
_DAQP_EXIT_NAMES: dict[int, str] = {
    2: "EXIT_SOFT_OPTIMAL",
    1: "EXIT_OPTIMAL",
    -1: "EXIT_INFEASIBLE",
    -2: "EXIT_CYCLE",
    -3: "EXIT_UNBOUNDED",
    -4: "EXIT_ITERLIMIT",
    -5: "EXIT_NONCONVEX",
    -6: "EXIT_OVERDETERMINED_INITIAL",
    -7: "EXIT_TIMELIMIT",
}

_DAQP_SETTING_NAMES = frozenset(daqp.Model().settings)


def _writable(a: np.ndarray) -> np.ndarray:
    """daqp.Model takes writable memoryviews only: copy read-only inputs (e.g. frozen arrays)."""
    return a if a.flags.writeable else a.copy()


def exit_status(exitflag: int) -> tuple[SolveStatus, str]:
    """The normalised status of a DAQP exit flag (1 = solved) and a detail naming the flag."""
    status = _DAQP_STATUS.get(exitflag, SolveStatus.FAILED)
    name = _DAQP_EXIT_NAMES.get(exitflag, "unknown")
    return status, f"DAQP exit flag {exitflag} ({name})"


def _exit_result(exitflag: int, iterations: int | None, warm: bool) -> BackendResult:
    status, detail = exit_status(exitflag)
    return BackendResult(None, status, iterations, warm, detail)


class DAQPSolver(QPSolver):
    """Persistent DAQP backend (dense, dual active set; exact up to round-off when it succeeds).

    Settings are DAQP's (``primal_tol``, ``dual_tol``, ``iter_limit``, ...); DAQP's own defaults
    are kept except ``iter_limit = 1000`` (DAQP's Python default is 10 000; an active-set solve
    of this size that needs more than a few dozen is cycling or infeasible).
    """

    name: ClassVar[str] = "daqp"
    native_time_limit: ClassVar[bool] = True
    DEFAULT_SETTINGS: ClassVar[dict[str, Any]] = {"iter_limit": 1000}

    def __init__(self, *, warm_start: bool = True, **settings: Any) -> None:
        super().__init__(warm_start=warm_start, **settings)
        #: ``time_limit`` of a solve given no limit: the configured one, else 0 (none).
        self._no_time_limit = float(self._settings.get("time_limit", 0.0))
        self._discard_workspace()

    @classmethod
    def valid_settings(cls) -> frozenset[str]:
        return _DAQP_SETTING_NAMES

    def _discard_workspace(self) -> None:
        self._model: daqp.Model | None = None
        self._shape: QPShape | None = None
        self._solved_once = False
        self._time_limit = self._no_time_limit  # the model's time_limit setting

    def _fill_bounds(self, qp: DenseQP) -> None:
        # Validation guarantees lb < +inf, ub > -inf, h > -inf: one-sided clipping suffices.
        ms = qp.shape.n if qp.lb is not None else 0
        n_in = qp.shape.n_in
        if ms:
            np.minimum(qp.ub, DAQP_INF, out=self._bupper[:ms])
            np.maximum(qp.lb, -DAQP_INF, out=self._blower[:ms])
        np.minimum(qp.h, DAQP_INF, out=self._bupper[ms : ms + n_in])
        if qp.shape.n_eq:
            self._bupper[ms + n_in :] = qp.b
            self._blower[ms + n_in :] = qp.b

    def _constraint_matrix(self, qp: DenseQP) -> np.ndarray:
        """[G; A]: G itself when there are no equalities (DAQP only reads it during update)."""
        if not qp.shape.n_eq:
            return _writable(qp.G)
        n_in = qp.shape.n_in
        self._C[:n_in] = qp.G
        self._C[n_in:] = qp.A
        return self._C

    def _setup(self, qp: DenseQP) -> int:
        n, n_in, n_eq, has_box = shape = qp.shape
        ms = n if has_box else 0
        m = ms + n_in + n_eq
        self._C = np.empty((n_in + n_eq, n))
        self._bupper = np.empty(m)
        self._blower = np.empty(m)
        self._blower[ms : ms + n_in] = -DAQP_INF
        self._sense = np.full(m, _SENSE_INEQUALITY, dtype=c_int)
        self._sense[ms + n_in :] = _SENSE_EQUALITY
        self._fill_bounds(qp)
        model = daqp.Model()
        model.settings = self._settings
        exitflag, _ = model.setup(
            _writable(qp.P),
            _writable(qp.q),
            self._constraint_matrix(qp),
            self._bupper,
            self._blower,
            self._sense.copy(),  # DAQP keeps its working set in this array
        )
        self._model = model
        self._shape = shape
        self._solved_once = False
        self._time_limit = self._no_time_limit
        return int(exitflag)

    def _update(self, qp: DenseQP) -> int:
        # H and C are always re-sent: DAQP's refresh (a Cholesky of H and C R⁻¹, ~2 us here) is
        # cheaper than comparing and copying them to detect the ticks where they did not change.
        if not self._bupper.size:  # unconstrained: daqp.Model.update cannot take empty arrays
            return int(self._model.update(H=_writable(qp.P), f=_writable(qp.q)))
        self._fill_bounds(qp)
        C = self._constraint_matrix(qp)
        sense = None if self.warm_start else self._sense.copy()  # re-sending resets the set
        return int(
            self._model.update(
                H=_writable(qp.P),
                f=_writable(qp.q),
                A=C if C.shape[0] else None,
                bupper=self._bupper,
                blower=self._blower,
                sense=sense,
            )
        )

    def _solve_dense(self, qp: DenseQP, time_limit_s: float | None) -> BackendResult:
        reuse = self._model is not None and self._shape == qp.shape
        exitflag = self._update(qp) if reuse else self._setup(qp)
        warm = reuse and self.warm_start and self._solved_once
        if exitflag < 0:
            return _exit_result(exitflag, None, warm)
        time_limit = self._no_time_limit if time_limit_s is None else time_limit_s
        if time_limit != self._time_limit:
            self._model.settings = {"time_limit": time_limit}  # the other settings stay
            self._time_limit = time_limit
        x, _, exitflag, info = self._model.solve()
        iterations = int(info["iterations"])
        if exitflag != 1:
            return _exit_result(int(exitflag), iterations, warm)
        self._solved_once = True
        return BackendResult(x, SolveStatus.SOLVED, iterations, warm)
