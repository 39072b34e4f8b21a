"""QP solver registry: persistent, warm-started backends behind one interface.

Each backend module imports its native library at module level; the registry imports the modules
one by one and lists only those whose import succeeds, so a missing optional solver simply does
not appear (the way ``qpsolvers.available_solvers`` is built).

    solver = make_solver(DEFAULT_SOLVER)        # keep it for the whole control loop
    solution = solver.solve(problem)            # qpsolvers.Problem -> QPSolution, or SolverError
"""

from __future__ import annotations

from typing import Any

from controller.solvers.base import QPShape, QPSolution, QPSolver, SolveStatus
from controller.solvers.errors import SolverError, UnknownSolverError

_BACKENDS: dict[str, type[QPSolver]] = {}

try:
    from controller.solvers.daqp_backend import DAQPSolver

    _BACKENDS[DAQPSolver.name] = DAQPSolver
except ImportError:
    pass

try:
    from controller.solvers.osqp_backend import OSQPSolver

    _BACKENDS[OSQPSolver.name] = OSQPSolver
except ImportError:
    pass

try:
    from controller.solvers.proxqp_backend import ProxQPSolver

    _BACKENDS[ProxQPSolver.name] = ProxQPSolver
except ImportError:
    pass

#: Backend used when none is configured: DAQP. Measured with benchmarks/solver_latency.py
#: (2 cores, shared; 8 variables, 30 damper rows + bounds, 2000 drifting ticks, +/- 1 equality):
#: median ~25-28 us per tick against ~80-95 us for ProxQP and ~120-160 us for OSQP (kept
#: alive and warm-started in all three). DAQP re-solves a drifting tick in ~1 active-set
#: iteration thanks to the working set kept by daqp.Model, and its answer is exact (active-set
#: method: no tolerance-limited iterate reaches the robot), whereas OSQP needs 100-300 ADMM
#: iterations per tick and ProxQP needed extra guards against warm-start pathologies (see
#: their modules). Falls back to the first installed backend if DAQP is missing.
DEFAULT_SOLVER: str = "daqp" if "daqp" in _BACKENDS else next(iter(_BACKENDS), "")


def available_solvers() -> tuple[str, ...]:
    """Names of the backends whose native library imported, sorted."""
    return tuple(sorted(_BACKENDS))


def make_solver(name: str, **settings: Any) -> QPSolver:
    """Create a new persistent solver instance.

    Args:
        name: One of :func:`available_solvers`.
        **settings: ``warm_start`` (bool, default True) and native settings of that backend,
            overriding its ``DEFAULT_SETTINGS``.

    Raises:
        UnknownSolverError: ``name`` is not an installed backend (the message lists them).
        ValueError: A setting name is unknown to the backend (the message lists the valid ones).
    """
    try:
        cls = _BACKENDS[name]
    except KeyError:
        raise UnknownSolverError(name, _BACKENDS) from None
    return cls(**settings)


__all__ = [
    "DEFAULT_SOLVER",
    "QPShape",
    "QPSolution",
    "QPSolver",
    "SolveStatus",
    "SolverError",
    "UnknownSolverError",
    "available_solvers",
    "make_solver",
]
