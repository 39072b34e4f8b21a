"""Linear pieces of the joint-velocity problem: objectives, inequalities, equalities, bounds.

The decision variable is the joint velocity ``dq`` (n,), rad/s. Every task in this package
returns one of these small frozen results, so a law can stack them without knowing which task
made them:

- ``Objective(H, c, const)``: cost ``1/2 dq^T H dq + c^T dq + const``.
- ``LeastSquares(A, b)``: residual ``A dq - b``, cost ``||A dq - b||^2`` (``.objective()``).
- ``Constraint(G, h)``: ``G dq <= h``.
- ``Equality(A, b)``: ``A dq = b``.
- ``Bounds(lower, upper)``: ``lower <= dq <= upper`` (never inverted).

Weights follow mink's convention: a weight multiplies the residual, so the cost scales with
its square (``||W r||^2``).

Construction checks shapes (cheap); it does not copy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robots.errors import InputError

__all__ = ["Bounds", "Constraint", "Equality", "LeastSquares", "Objective", "sum_objectives"]


def _check_matrix(owner: str, name: str, value: np.ndarray) -> None:
    if not isinstance(value, np.ndarray) or value.ndim != 2:
        raise InputError(f"{owner}.{name}: expected a 2-D numpy array, got {np.shape(value)}")


def _check_vector(owner: str, name: str, value: np.ndarray, length: int) -> None:
    if not isinstance(value, np.ndarray) or value.shape != (length,):
        raise InputError(f"{owner}.{name}: expected shape ({length},), got {np.shape(value)}")


@dataclass(frozen=True)
class Objective:
    """Quadratic cost ``1/2 dq^T H dq + c^T dq + const`` over the joint velocity.

    Attributes:
        H: (n, n) symmetric positive semi-definite Hessian.
        c: (n,) linear term.
        const: constant term (does not change the minimiser; kept so that ``value`` equals the
            least-squares cost it came from).
    """

    H: np.ndarray
    c: np.ndarray
    const: float = 0.0

    def __post_init__(self) -> None:
        _check_matrix("Objective", "H", self.H)
        n = self.H.shape[0]
        if self.H.shape != (n, n):
            raise InputError(f"Objective.H: expected a square matrix, got {self.H.shape}")
        _check_vector("Objective", "c", self.c, n)

    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.c.shape[0]

    def value(self, dq: np.ndarray) -> float:
        """Cost at ``dq`` (n,)."""
        return float(0.5 * dq @ self.H @ dq + self.c @ dq + self.const)

    def scaled(self, factor: float) -> Objective:
        """The cost multiplied by ``factor`` (>= 0)."""
        return Objective(self.H * factor, self.c * factor, self.const * factor)

    def __add__(self, other: Objective) -> Objective:
        if not isinstance(other, Objective):
            return NotImplemented
        if other.n != self.n:
            raise InputError(f"Objective: cannot add sizes {self.n} and {other.n}")
        return Objective(self.H + other.H, self.c + other.c, self.const + other.const)


@dataclass(frozen=True)
class LeastSquares:
    """Residual ``A dq - b`` whose squared norm is a cost.

    Attributes:
        A: (m, n) weighted task matrix.
        b: (m,) weighted target.
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        _check_matrix("LeastSquares", "A", self.A)
        _check_vector("LeastSquares", "b", self.b, self.A.shape[0])

    def residual(self, dq: np.ndarray) -> np.ndarray:
        """(m,) residual ``A dq - b``."""
        return self.A @ dq - self.b

    def objective(self) -> Objective:
        """``||A dq - b||^2`` as ``Objective(2 A^T A, -2 A^T b, b^T b)``."""
        return Objective(
            2.0 * (self.A.T @ self.A), -2.0 * (self.A.T @ self.b), float(self.b @ self.b)
        )


@dataclass(frozen=True)
class Constraint:
    """Linear inequalities ``G dq <= h``.

    Attributes:
        G: (m, n) matrix (m may be 0).
        h: (m,) right-hand side.
    """

    G: np.ndarray
    h: np.ndarray

    def __post_init__(self) -> None:
        _check_matrix("Constraint", "G", self.G)
        _check_vector("Constraint", "h", self.h, self.G.shape[0])

    def __len__(self) -> int:
        return self.h.shape[0]

    def violation(self, dq: np.ndarray) -> np.ndarray:
        """(m,) ``max(0, G dq - h)`` per row."""
        return np.maximum(self.G @ dq - self.h, 0.0)


@dataclass(frozen=True)
class Equality:
    """Linear equalities ``A dq = b``.

    Attributes:
        A: (m, n) matrix.
        b: (m,) right-hand side.
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        _check_matrix("Equality", "A", self.A)
        _check_vector("Equality", "b", self.b, self.A.shape[0])

    def __len__(self) -> int:
        return self.b.shape[0]

    def residual(self, dq: np.ndarray) -> np.ndarray:
        """(m,) ``A dq - b``."""
        return self.A @ dq - self.b


@dataclass(frozen=True)
class Bounds:
    """Box ``lower <= dq <= upper``, rad/s.

    Attributes:
        lower: (n,) lower bounds.
        upper: (n,) upper bounds, ``>= lower`` element-wise.

    Raises:
        InputError: on a shape mismatch, a NaN, or ``lower > upper`` anywhere.
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.lower, np.ndarray) or self.lower.ndim != 1:
            raise InputError(f"Bounds.lower: expected shape (n,), got {np.shape(self.lower)}")
        _check_vector("Bounds", "upper", self.upper, self.lower.shape[0])
        if not (self.lower <= self.upper).all():  # also catches NaN
            bad = np.flatnonzero(~(self.lower <= self.upper)).tolist()
            raise InputError(f"Bounds: lower > upper (or NaN) at indices {bad}")

    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.lower.shape[0]

    def contains(self, dq: np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``lower - tol <= dq <= upper + tol`` holds everywhere."""
        return bool(((dq >= self.lower - tol) & (dq <= self.upper + tol)).all())


def sum_objectives(*objectives: Objective) -> Objective:
    """Sum of objectives of the same size.

    Raises:
        InputError: when none is given or their sizes differ.
    """
    if not objectives:
        raise InputError("sum_objectives: need at least one Objective")
    n = objectives[0].n
    H = objectives[0].H.copy()
    c = objectives[0].c.copy()
    const = objectives[0].const
    for index, objective in enumerate(objectives[1:], start=1):
        if objective.n != n:
            raise InputError(
                f"sum_objectives: objective {index} has size {objective.n}, expected {n}"
            )
        H += objective.H
        c += objective.c
        const += objective.const
    return Objective(H, c, const)
