"""The law interface: one tick's state in, one joint velocity out."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.params import ControlParams, Mode

if TYPE_CHECKING:
    from robots import RobotModel
    from tasks.geometry import RegionDistances
    from tasks.obstacles import ObstacleSet
    from tasks.reference_sample import ReferenceSample


@dataclass(frozen=True)
class TickState:
    """Everything a law may read in one control tick.

    The robot model has already been updated at ``q`` (one kinematic update per
    tick); ``distances`` were computed from that same state.

    Attributes:
        t_s: Time since the start of the run, s.
        dt_s: Control period, s.
        q: Joint positions, (n,) rad.
        dq_prev: Joint velocity commanded in the previous tick, (n,) rad/s.
        robot: Kinematic model, updated at ``q``.
        reference: Desired tool pose and twist at ``t_s``.
        obstacles: Obstacles in the base frame.
        distances: Region × obstacle distances, or None without obstacles.
        mode: ``"full"`` or ``"reduced"`` (tool orientation held).
        q_posture: Posture the redundant directions drift towards, (n,) rad; None means
            the robot's home pose. The scenario runner uses the start pose.
        deadline_ns: ``time.perf_counter_ns()`` by which the law must have returned (the
            tick's budget, docs/architecture.md §2), or None for no deadline (offline runs).
            A law hands each solver call what is left (:func:`time_left_s`) as its time limit.
    """

    t_s: float
    dt_s: float
    q: np.ndarray
    dq_prev: np.ndarray
    robot: RobotModel
    reference: ReferenceSample
    obstacles: ObstacleSet
    distances: RegionDistances | None
    mode: Mode
    q_posture: np.ndarray | None = None
    deadline_ns: int | None = None


def time_left_s(state: TickState) -> float | None:
    """What is left of the tick's budget now, s (≤ 0 once past it), or None without one."""
    deadline = state.deadline_ns
    if deadline is None:
        return None
    return (deadline - time.perf_counter_ns()) * 1e-9


class LawStatus(StrEnum):
    """How a law's tick ended. Anything but ``OK`` means ``dq`` must not be sent."""

    OK = "ok"
    #: The QP solver failed (infeasible, iteration limit, ...); ``detail`` names it.
    SOLVER_FAILED = "solver_failed"
    #: The law produced a non-finite velocity.
    NON_FINITE = "non_finite"


@dataclass(frozen=True, init=False)
class LawOutput:
    """A law's proposal for this tick, before the supervisor.

    Attributes:
        dq: Joint velocity, (n,) rad/s. May be non-finite if the law failed; the
            supervisor never lets that through.
        slack: Largest constraint slack in use (0 when every hard constraint holds).
        solve_time_s: Time spent in the solver (0 for closed-form laws).
        status: :attr:`LawStatus.OK`, or why the law could not produce a command.
        detail: Human-readable reason when ``status`` is not OK (solver and its status).
        info: Law-specific diagnostics (active constraints, closest region, ...).
    """

    dq: np.ndarray
    slack: float = 0.0
    solve_time_s: float = 0.0
    status: LawStatus = LawStatus.OK
    detail: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    # Every law builds one per tick: set the fields at once instead of one
    # object.__setattr__ per field as the frozen dataclass's own __init__ does (~1 µs).
    def __init__(
        self,
        dq: np.ndarray,
        slack: float = 0.0,
        solve_time_s: float = 0.0,
        status: LawStatus = LawStatus.OK,
        detail: str = "",
        info: dict[str, Any] | None = None,
    ) -> None:
        _set(
            self,
            "__dict__",
            {
                "dq": dq,
                "slack": slack,
                "solve_time_s": solve_time_s,
                "status": status,
                "detail": detail,
                "info": {} if info is None else info,
            },
        )


_set = object.__setattr__


class Law(ABC):
    """A control law maps a :class:`TickState` to a joint velocity.

    Subclasses keep whatever they need between ticks (e.g. a warm-started
    solver) and must not touch the robot model beyond reading it.
    """

    name: str = ""

    def __init__(self, robot: RobotModel, params: ControlParams) -> None:
        self.robot = robot
        self.params = params

    @property
    def solver_name(self) -> str | None:
        """Name of the QP solver in use, or None for closed-form laws."""
        return None

    def reset(self) -> None:  # noqa: B027 - optional hook, most laws keep no state
        """Forget any state kept between ticks."""

    @abstractmethod
    def compute(self, state: TickState) -> LawOutput:
        """Return the joint velocity for this tick."""
