"""ProxQP backend: one ``proxsuite.proxqp.dense.QP`` kept alive and warm-started every tick.

ProxQP's dense model is ``min ½ xᵀHx + gᵀx  s.t.  A x = b,  l ≤ C x ≤ u,  l_box ≤ x ≤ u_box``;
our ``G x ≤ h`` becomes ``C = G, l = -inf, u = h`` and the bounds use ProxQP's native box
constraints (``box_constraints=True``), so they are not stacked into ``C``. The model is created
and ``init``-ed when the :class:`QPShape` changes (or after a failure); otherwise ``update`` +
``solve`` with ``InitialGuess.WARM_START_WITH_PREVIOUS_RESULT``. ``H`` and ``C`` are passed to
``update`` only when they differ from the previous tick's, since a matrix update refactorises.
Two guards against warm-start pathologies measured on tick-like problems: the proximal
parameters are put back to their defaults before every warm start, and a "solved" result with a
wrong-sign inequality multiplier is re-solved cold (see the methods' docstrings).

Time limit: proxsuite 0.8 has none (no such setting; the maintainers' issue 226 asks for
one). It is emulated by the outer-iteration cap: a solve given a limit gets ``max_iter`` =
what is left of it when the native solve starts over the time an outer iteration is expected
to take (the median, over the last :data:`OUTER_WINDOW` solves, of the native solve's wall
time / its outer iterations), at least 1 and at most the configured ``max_iter``. A solve
stopped by such a cap is a time-limit stop (status ``time_limit_reached``; the workspace
stays warm), one that reaches the configured cap a failure as before. An outer iteration
runs at most ``max_iter_in + 1`` inner ones, so a limited solve also gets ``max_iter_in`` =
what is left over the outer cap × the time an iteration, inner ones counted, is expected to
take (the same median, of wall time / ``info.iter``), less one, at least 1 and at most the
configured ``max_iter_in``: its iterations, inner ones counted, then fit what is left at the
recent rates (twice it when each outer iteration can have only its 2 inner ones). The outer
cap alone let a solve whose outer iterations ran many inner ones each run far past it (25
inner in 6 outer: 199 µs for a cap drawn for 72). A solve that finishes past its limit all
the same is refused by :meth:`QPSolver.solve`. Without a limit the configured caps hold.

Measured in benchmarks/tick_latency.py's closed loop (qp on the iiwa, 10,000 points, 500 µs
budget), 4 runs of 2000 ticks each way, alternated: the tick's CPU p99.9 1087-2255 µs
without the cap (max up to 2.3 ms; one earlier run had a 179 ms tick, 1000 outer iterations
of ~100 inner ones), 832-978 µs with it (max 1032). The fallbacks varied from run to run
either way (63-2000 without, 73-1392 with): once a late answer is replaced by DLS's command,
the next tick's problem (its smoothness term pulls towards the command sent) is further from
the warm start and needs ~10 outer iterations instead of 2, and is late again. Tried and
left: a cap of twice what fits (one tick of 10.7 ms in 4 runs); after a stop, starting the
next solve from the last solved result instead of the iterate it stopped at (more iterations:
14 outer a solve on average against 10, every 10th solve stopped at 1), or from ProxQP's
equality-constrained guess (ticks of 4.2 ms at p99).
"""

from __future__ import annotations

import statistics
import time
from collections import deque
from typing import Any, ClassVar

import numpy as np
from proxsuite import proxqp

from controller.solvers.base import BackendResult, DenseQP, QPShape, QPSolver, SolveStatus

_PROXQP_STATUS: dict[Any, SolveStatus] = {
    proxqp.QPSolverOutput.PROXQP_SOLVED: SolveStatus.SOLVED,
    proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER_REACHED,
    proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    # Only with primal_infeasibility_solving: the problem is infeasible, x is a least-violation
    # point. Not a solution the robot may act on.
    proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
}

#: Solves whose time per outer iteration makes the estimate (module docstring).
OUTER_WINDOW = 8

#: Multipliers of ``G x ≤ h`` rows below -_Z_SIGN_RTOL * (1 + max|z|) are a wrong sign.
_Z_SIGN_RTOL = 1e-8

# ``initial_guess`` is driven by the ``warm_start`` argument, not by a raw setting.
_PROXQP_SETTING_NAMES = frozenset(
    k
    for k in dir(proxqp.dense.QP(1, 0, 0, False).settings)
    if not k.startswith("_") and k != "initial_guess"
)


class ProxQPSolver(QPSolver):
    """Persistent ProxQP (proximal augmented Lagrangian, dense backend).

    Settings are ``proxqp.Settings`` attribute names. Defaults:

    - ``eps_abs = 1e-9``, ``eps_rel = 0``. ProxQP's residuals are measured after its
      preconditioning, so on the ill-conditioned tick problems of the QP law (rank-deficient
      JᵀJ + 1e-2 damping next to a 1e3 slack weight) ``eps_abs = 1e-7`` returned "solved"
      points up to 4e-2 away from the optimum (5 % of ticks over 1e-5) -- warm-started or not.
      1e-9 brings the error below 1e-8 for ~0.5 more iterations per tick.
    - ``eps_primal_inf = 1e-6``: with the default 1e-4 a solve warm-started from a very
      different previous problem of the same shape was declared primal infeasible although it
      is feasible.
    - ``check_duality_gap = True``: ProxQP's stopping test (primal and dual residuals) does
      not look at complementarity. Warm-started after a solve whose active rows then all
      turned slack (only ``h`` grew), it returned the previous x as "solved" after 0
      iterations, 16-25 off the optimum (measured with 8 variables and 30 rows as with 150
      and 1200; tests/test_solvers_contract.py). The duality gap, at ProxQP's default
      tolerance 1e-4, catches it in 2-3 iterations; on the contract tests' tick-like
      sequence it costs nothing (13.9 iterations per solve with or without it).
    - ``max_iter = 1000``: a well-posed tick converges in a handful of iterations; an infeasible
      one should fail fast rather than spin ProxQP's default 10 000.
    - ``max_iter_in = 100`` (ProxQP's default 1500 inner steps per outer one): measured in
      benchmarks/tick_latency.py, hqp on the iiwa with 1,000 points had single ticks of
      5.5 s; the cap bounds a pathological tick, which then fails (a supervised stop)
      instead of holding the control loop.
    - no printing.
    """

    name: ClassVar[str] = "proxqp"
    #: Emulated by the outer-iteration cap (module docstring).
    native_time_limit: ClassVar[bool] = True
    DEFAULT_SETTINGS: ClassVar[dict[str, Any]] = {
        "eps_abs": 1e-9,
        "eps_rel": 0.0,
        "eps_primal_inf": 1e-6,
        "check_duality_gap": True,
        "max_iter": 1000,
        "max_iter_in": 100,
        "verbose": False,
    }

    def __init__(self, *, warm_start: bool = True, **settings: Any) -> None:
        super().__init__(warm_start=warm_start, **settings)
        #: The configured outer-iteration cap; a solve with a time limit may get less.
        self._max_iter = int(self._settings["max_iter"])
        #: The configured inner-iteration cap; a solve with a time limit may get less.
        self._max_iter_in = int(self._settings["max_iter_in"])
        #: Wall time per outer iteration of the last solves, s (module docstring).
        self._outer_s: deque[float] = deque(maxlen=OUTER_WINDOW)
        #: Wall time per iteration, inner ones counted, of the last solves, s.
        self._iteration_s: deque[float] = deque(maxlen=OUTER_WINDOW)
        self._discard_workspace()

    @property
    def expected_outer_s(self) -> float:
        """Wall time an outer iteration is expected to take, s (0 before any solve)."""
        return statistics.median(self._outer_s) if self._outer_s else 0.0

    @property
    def expected_iteration_s(self) -> float:
        """Wall time an iteration, inner ones counted, is expected to take, s (0 before any
        solve)."""
        return statistics.median(self._iteration_s) if self._iteration_s else 0.0

    @classmethod
    def valid_settings(cls) -> frozenset[str]:
        return _PROXQP_SETTING_NAMES

    def _discard_workspace(self) -> None:
        self._qp: Any = None  # proxqp.dense.QP (nanobind class, no useful static type)
        self._shape: QPShape | None = None
        self._solved_once = False

    def _iteration_cap(self, deadline: float | None) -> int:
        """The outer-iteration cap of a solve that must end by ``deadline`` (perf_counter s;
        None: the configured cap); 0 when nothing is left."""
        if deadline is None:
            return self._max_iter
        left = deadline - time.perf_counter()
        if not left > 0.0:
            return 0
        per = self.expected_outer_s
        if per <= 0.0:
            return self._max_iter
        return max(1, min(self._max_iter, int(left / per)))

    def _inner_cap(self, deadline: float | None, cap: int) -> int:
        """The inner-iteration cap (``max_iter_in``) of a solve capped at ``cap`` outer
        iterations that must end by ``deadline`` (module docstring); the configured one
        without a deadline, or when the outer cap is the configured one."""
        per = self.expected_iteration_s
        if deadline is None or cap >= self._max_iter or not per > 0.0:
            return self._max_iter_in
        fits = int((deadline - time.perf_counter()) / (per * cap))
        return max(1, min(self._max_iter_in, fits - 1))

    def _run(self, cap: int, deadline: float | None) -> None:
        """One native solve with ``max_iter = cap`` and the inner cap that goes with it
        (:meth:`_inner_cap`); its times per outer iteration and per iteration are kept."""
        settings = self._qp.settings
        if settings.max_iter != cap:
            settings.max_iter = cap
        cap_in = self._inner_cap(deadline, cap)
        if settings.max_iter_in != cap_in:
            settings.max_iter_in = cap_in
        start = time.perf_counter()
        self._qp.solve()
        took = time.perf_counter() - start
        info = self._qp.results.info
        self._outer_s.append(took / max(int(info.iter_ext), 1))
        self._iteration_s.append(took / max(int(info.iter), 1))

    def _setup(self, qp: DenseQP) -> None:
        n, n_in, n_eq, has_box = shape = qp.shape
        model = proxqp.dense.QP(n, n_eq, n_in, has_box)
        for key, value in self._settings.items():
            setattr(model.settings, key, value)
        model.settings.initial_guess = (
            proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            if self.warm_start
            else proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        )
        self._l_in = np.full(n_in, -np.inf)
        eq = (qp.A, qp.b) if n_eq else (None, None)
        ineq = (qp.G, self._l_in, qp.h) if n_in else (None, None, None)
        if has_box:
            model.init(qp.P, qp.q, *eq, *ineq, qp.lb, qp.ub)
        else:
            model.init(qp.P, qp.q, *eq, *ineq)
        self._qp = model
        self._shape = shape
        self._solved_once = False
        self._P_last = qp.P.copy()
        self._G_last = qp.G.copy()
        self._A_last = qp.A.copy()

    def _update(self, qp: DenseQP) -> None:
        n_in, n_eq, has_box = self._shape.n_in, self._shape.n_eq, self._shape.has_box
        H = None
        if not np.array_equal(qp.P, self._P_last):
            H = qp.P
            self._P_last = qp.P.copy()
        A = None
        if n_eq and not np.array_equal(qp.A, self._A_last):
            A = qp.A
            self._A_last = qp.A.copy()
        C = None
        if n_in and not np.array_equal(qp.G, self._G_last):
            C = qp.G
            self._G_last = qp.G.copy()
        b = qp.b if n_eq else None
        l_in, u_in = (self._l_in, qp.h) if n_in else (None, None)
        # WARM_START_WITH_PREVIOUS_RESULT also inherits the proximal parameters; every warm
        # start gets the defaults back. When ProxQP has "cold reset" them (mu ~ 0.9, after a
        # stalled solve) every later warm start crawls (~250 iterations instead of ~5,
        # measured); and a tick inheriting the mu_in = 1e-5 its predecessor ended on hit
        # max_iter (1000 iterations, 17 ms; qp on the iiwa, in some processes only) where the
        # defaults solve it in 13. Cost measured on 400-tick iiwa loops: mean iterations per
        # solve 20 -> 20 (qp), 6 -> 8 (hqp's levels).
        mu: dict[str, float] = {}
        if self._qp.results.info.mu_in != self._qp.settings.default_mu_in:
            mu = {
                "mu_in": self._qp.settings.default_mu_in,
                "mu_eq": self._qp.settings.default_mu_eq,
            }
        if has_box:
            self._qp.update(H, qp.q, A, b, C, l_in, u_in, qp.lb, qp.ub, **mu)
        else:
            self._qp.update(H, qp.q, A, b, C, l_in, u_in, **mu)

    def _wrong_sign_multiplier(self, n_in: int) -> float | None:
        """Most negative multiplier of a ``G x ≤ h`` row when ProxQP claims a solution with one.

        ProxQP's stopping test (primal and dual residuals) does not check the multipliers'
        signs. Measured at eps_abs = 1e-9: 1 warm-started tick in ~4000 (benchmark sequence,
        and only in some processes: ProxQP's rounding differs between runs) stopped after 5
        iterations at the optimum of a problem in which one of these one-sided rows is an
        equality, z_i = -6.4e-5, x 5e-4 away from the solution. Legitimate solves measured
        z_i >= -1e-12.
        """
        if not n_in or self._qp.results.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
            return None
        z = self._qp.results.z[:n_in]
        z_min = float(z.min())
        if z_min < -_Z_SIGN_RTOL * (1.0 + float(np.abs(z).max())):
            return z_min
        return None

    def _solve_dense(self, qp: DenseQP, time_limit_s: float | None) -> BackendResult:
        deadline = None if time_limit_s is None else time.perf_counter() + time_limit_s
        reuse = self._qp is not None and self._shape == qp.shape
        if reuse:
            self._update(qp)
        else:
            self._setup(qp)
        warm = reuse and self.warm_start and self._solved_once
        cap = self._iteration_cap(deadline)
        if cap == 0:
            detail = f"no time left for an iteration after the {'update' if reuse else 'setup'}"
            return BackendResult(None, SolveStatus.TIME_LIMIT_REACHED, None, warm, detail)
        self._run(cap, deadline)
        z_min = self._wrong_sign_multiplier(qp.shape.n_in)
        if z_min is not None and warm:
            self._setup(qp)  # the warm start led ProxQP astray: solve this tick cold
            warm = False
            cap = self._iteration_cap(deadline)
            if cap == 0:
                detail = "no time left to solve again cold after a wrong-sign multiplier"
                return BackendResult(None, SolveStatus.TIME_LIMIT_REACHED, None, warm, detail)
            self._run(cap, deadline)
            z_min = self._wrong_sign_multiplier(qp.shape.n_in)
        results = self._qp.results
        info = results.info
        status = _PROXQP_STATUS.get(info.status, SolveStatus.FAILED)
        iterations = int(info.iter)
        if status is SolveStatus.MAX_ITER_REACHED and cap < self._max_iter:
            per_us = self.expected_outer_s * 1e6
            cap_in = self._qp.settings.max_iter_in
            detail = (
                f"stopped at {cap} outer iterations (~{per_us:.0f} µs each; {iterations} in "
                f"all, at most {cap_in + 1} each), the limit's cap"
            )
            return BackendResult(None, SolveStatus.TIME_LIMIT_REACHED, iterations, warm, detail)
        if status is not SolveStatus.SOLVED:
            return BackendResult(None, status, iterations, warm, f"ProxQP status {info.status}")
        if z_min is not None:
            detail = f"ProxQP reported solved with an inequality multiplier of {z_min:.3g} < 0"
            return BackendResult(None, SolveStatus.INACCURATE, iterations, warm, detail)
        self._solved_once = True
        return BackendResult(results.x, status, iterations, warm)
