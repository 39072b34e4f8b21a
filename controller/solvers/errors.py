"""Exceptions raised by the QP solver layer.

A control tick must never act on a failed solve, so every failure mode of a backend (infeasible
problem, iteration limit, non-convexity, non-finite data or result) surfaces as one exception type,
:class:`SolverError`, that carries the problem for logging or offline replay
(``error.problem.save(path)``).
"""

from __future__ import annotations

from collections.abc import Iterable

import qpsolvers

from robots.errors import VeerError


class SolverError(VeerError, RuntimeError):
    """A QP solve did not produce a usable solution.

    Attributes:
        solver: Backend name, e.g. ``"osqp"``.
        status: Normalised status string, one of :class:`controller.solvers.base.SolveStatus`
            (``"primal_infeasible"``, ``"max_iter_reached"``, ...).
        problem: The ``qpsolvers.Problem`` that was being solved, unchanged.
        detail: Backend-specific explanation (native status name, offending field), may be empty.
    """

    def __init__(
        self,
        solver: str,
        status: str,
        problem: qpsolvers.Problem,
        detail: str = "",
    ) -> None:
        self.solver = solver
        self.status = status
        self.problem = problem
        self.detail = detail
        message = f"QP solver '{solver}' failed with status '{status}'"
        if detail:
            message += f": {detail}"
        super().__init__(message)


class UnknownSolverError(VeerError, ValueError):
    """The requested solver name is not an installed backend.

    Attributes:
        name: The name that was asked for.
        available: Names of the installed backends, sorted.
    """

    def __init__(self, name: str, available: Iterable[str]) -> None:
        self.name = name
        self.available = tuple(sorted(available))
        listed = ", ".join(self.available) if self.available else "none"
        super().__init__(f"Unknown QP solver '{name}'; installed solvers: {listed}")
