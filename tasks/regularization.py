"""Regularisation objectives over the joint velocity dq (n,), rad/s.

- damping: ``lam^2 ||dq||^2`` (the QP's counterpart of DLS damping),
- posture: ``||w (dq - k_p (q_home - q))||^2`` (drift towards the home pose),
- smoothness: ``||w (dq - dq_prev)||^2`` (penalise changes between ticks),
- ``regularization_objective``: the three summed in one pass (the per-tick fast path).

As everywhere in ``tasks``, a weight multiplies the residual (mink's convention), so the cost
scales with its square. Weights may be a scalar or one per joint (n,).
"""

from __future__ import annotations

import eigenpy
import numpy as np
from numpy.typing import ArrayLike

from robots.errors import InputError
from tasks.base import Objective, sum_objectives

__all__ = [
    "damping_objective",
    "null_space_posture_objective",
    "posture_objective",
    "regularization_objective",
    "smoothness_objective",
    "sum_objectives",
]


def _weights_sq(function: str, weight: ArrayLike, n: int) -> np.ndarray | float:
    """Squared weight: a float for a scalar weight, else an (n,) array."""
    if isinstance(weight, (float, int)):
        if not weight >= 0.0:
            raise InputError(f"{function}: weight must be >= 0, got {weight}")
        return float(weight) * float(weight)
    w = np.asarray(weight, dtype=np.float64)
    if w.ndim == 0:
        return _weights_sq(function, float(w), n)
    if w.shape != (n,):
        raise InputError(f"{function}: weight must be a scalar or shape ({n},), got {w.shape}")
    if not (w >= 0.0).all():
        raise InputError(f"{function}: weight must be >= 0, got {w}")
    return w * w


def _diagonal_target(w_sq: np.ndarray | float, target: np.ndarray) -> Objective:
    """``sum_i w_sq_i (dq_i - target_i)^2`` as an Objective."""
    n = target.shape[0]
    if isinstance(w_sq, float):
        H = np.zeros((n, n))
        H.flat[:: n + 1] = 2.0 * w_sq
        return Objective(H, target * (-2.0 * w_sq), w_sq * float(target @ target))
    H = np.diag(2.0 * w_sq)
    return Objective(H, -2.0 * w_sq * target, float(w_sq @ (target * target)))


def damping_objective(n: int, lam: float) -> Objective:
    """``lam^2 ||dq||^2``: H = 2 lam^2 I, c = 0.

    Args:
        n: number of joints.
        lam: damping, >= 0 (unit 1/(rad/s) so that the cost is dimensionless).
    """
    if not lam >= 0.0:
        raise InputError(f"damping_objective: lam must be >= 0, got {lam}")
    H = np.zeros((n, n))
    H.flat[:: n + 1] = 2.0 * lam * lam
    return Objective(H, np.zeros(n))


def posture_objective(
    q: np.ndarray, q_home: np.ndarray, k_p: float, weight: ArrayLike = 1.0
) -> Objective:
    """``||w (dq - k_p (q_home - q))||^2``: drift towards the home pose.

    Args:
        q: (n,) current joint positions, rad.
        q_home: (n,) home joint positions, rad.
        k_p: posture gain, 1/s (>= 0).
        weight: scalar or (n,) residual weight, >= 0.
    """
    if q.shape != q_home.shape or q.ndim != 1:
        raise InputError(
            f"posture_objective: q and q_home must both have shape (n,), got {q.shape}, "
            f"{q_home.shape}"
        )
    if not k_p >= 0.0:
        raise InputError(f"posture_objective: k_p must be >= 0 (1/s), got {k_p}")
    w_sq = _weights_sq("posture_objective", weight, q.shape[0])
    return _diagonal_target(w_sq, k_p * (q_home - q))


def smoothness_objective(dq_prev: np.ndarray, weight: ArrayLike = 1.0) -> Objective:
    """``||w (dq - dq_prev)||^2``: penalise the change from the previous command.

    Args:
        dq_prev: (n,) previous joint velocity command, rad/s.
        weight: scalar or (n,) residual weight, >= 0.
    """
    if dq_prev.ndim != 1:
        raise InputError(f"smoothness_objective: dq_prev must have shape (n,), got {dq_prev.shape}")
    w_sq = _weights_sq("smoothness_objective", weight, dq_prev.shape[0])
    return _diagonal_target(w_sq, dq_prev)


def regularization_objective(
    q: np.ndarray,
    q_home: np.ndarray,
    dq_prev: np.ndarray,
    *,
    lam: float = 0.0,
    k_p: float = 0.0,
    posture_weight: ArrayLike = 0.0,
    smoothness_weight: ArrayLike = 0.0,
) -> Objective:
    """Damping, posture and smoothness summed into one diagonal Objective, in one pass.

    Same value as ``sum_objectives(damping_objective(n, lam), posture_objective(q, q_home,
    k_p, posture_weight), smoothness_objective(dq_prev, smoothness_weight))`` at a fraction of
    the cost (one Hessian instead of three).

    Args:
        q, q_home: (n,) joint positions and home pose, rad.
        dq_prev: (n,) previous joint velocity command, rad/s.
        lam: damping, >= 0.
        k_p: posture gain, 1/s (>= 0).
        posture_weight, smoothness_weight: scalar or (n,) residual weights, >= 0.
    """
    n = q.shape[0]
    if q.ndim != 1 or q_home.shape != (n,) or dq_prev.shape != (n,):
        raise InputError(
            f"regularization_objective: q, q_home, dq_prev must have shape (n,), got "
            f"{q.shape}, {q_home.shape}, {dq_prev.shape}"
        )
    if not (lam >= 0.0 and k_p >= 0.0):
        raise InputError(f"regularization_objective: lam and k_p must be >= 0, got {lam}, {k_p}")
    w_post = _weights_sq("regularization_objective", posture_weight, n)
    w_smooth = _weights_sq("regularization_objective", smoothness_weight, n)
    posture_target = (q_home - q) * k_p
    weighted = w_post * posture_target
    weighted += w_smooth * dq_prev
    diagonal = np.empty(n)
    diagonal[:] = w_post + w_smooth + lam * lam
    H = np.zeros((n, n))
    H.flat[:: n + 1] = diagonal
    H *= 2.0
    weighted *= -2.0
    const = float(np.vdot(w_post * posture_target, posture_target))
    const += float(np.vdot(w_smooth * dq_prev, dq_prev))
    return Objective(H, weighted, const)


#: Damping of the pseudo-inverse inside the null-space projector (keeps it finite at a
#: singularity, where the projector then leaks slightly into the task directions).
_PROJECTOR_DAMPING = 1e-8


def null_space_posture_objective(
    J: np.ndarray, q: np.ndarray, q_home: np.ndarray, k_p: float, weight: float
) -> Objective:
    """Posture in the redundant directions only: ``||w N (dq - k_p (q_home - q))||^2``.

    ``N = I - J⁺J`` projects onto the null space of the task Jacobian ``J``, so the
    posture cannot pull the task away from its target however large ``w`` is; on a
    non-redundant arm (J square or tall) the term is zero.

    Args:
        J: (m, n) task Jacobian, m ≤ n (the tool Jacobian: its null space is the arm's
            self-motion).
        q, q_home: (n,) joint positions and home pose, rad.
        k_p: posture gain, 1/s (>= 0).
        weight: residual weight, >= 0.
    """
    m, n = J.shape
    if q.shape != (n,) or q_home.shape != (n,):
        raise InputError(
            f"null_space_posture_objective: q and q_home must have shape ({n},), got "
            f"{q.shape}, {q_home.shape}"
        )
    if not (k_p >= 0.0 and weight >= 0.0):
        raise InputError(
            f"null_space_posture_objective: k_p and weight must be >= 0, got {k_p}, {weight}"
        )
    if m >= n:  # no redundant direction (a full-rank square J): N = 0
        return Objective(np.zeros((n, n)), np.zeros(n))
    A = J @ J.T
    A.flat[:: m + 1] += _PROJECTOR_DAMPING
    N = -(eigenpy.LLT(A).solve(J).T @ J)
    N.flat[:: n + 1] += 1.0
    H = N.T @ N
    H *= 2.0 * weight * weight
    target = (q_home - q) * k_p
    c = H @ target
    return Objective(H, -c, 0.5 * float(target @ c))
