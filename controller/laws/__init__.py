"""Law registry: every law maps one tick's state to a joint velocity.

Each law declares here whether it takes a QP solver, which ones and which is its default,
so that rule lives in one place (:func:`resolve_solver`); the CLI, the scenario runner, the
comparison and the service all ask it. Laws are created by name; the QP and mink laws
import their solvers lazily so the baseline runs without them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from controller.errors import ConfigError
from controller.laws.base import Law, LawOutput, LawStatus, TickState
from controller.params import ControlParams

if TYPE_CHECKING:
    from robots import RobotModel


def _qp_backends() -> tuple[str, ...]:
    from controller.solvers import available_solvers

    return available_solvers()


def _qpsolvers_backends() -> tuple[str, ...]:
    import qpsolvers

    return tuple(s for s in ("daqp", "osqp", "proxqp") if s in qpsolvers.available_solvers)


@dataclass(frozen=True)
class LawInfo:
    """What the registry knows of one law before it is built.

    Attributes:
        name: The law's name on the command line and the wire.
        module, class_name: Where the class lives (imported on first use).
        default_solver: The solver used when none is asked for; None for a law that takes
            no solver (closed-form).
        solvers: Lists the installed solvers the law accepts (empty for closed-form laws).
    """

    name: str
    module: str
    class_name: str
    default_solver: str | None
    solvers: Callable[[], tuple[str, ...]] = tuple

    @property
    def takes_solver(self) -> bool:
        """True when the law solves a QP (and so accepts ``solver``)."""
        return self.default_solver is not None


LAWS: dict[str, LawInfo] = {
    "dls": LawInfo("dls", "controller.laws.dls", "DlsLaw", None),
    "qp": LawInfo("qp", "controller.laws.qp", "QpLaw", "daqp", _qp_backends),
    "hqp": LawInfo("hqp", "controller.laws.qp", "HqpLaw", "daqp", _qp_backends),
    "mink": LawInfo("mink", "controller.laws.mink_law", "MinkLaw", "daqp", _qpsolvers_backends),
}
LAW_NAMES: tuple[str, ...] = tuple(LAWS)


def law_info(name: str) -> LawInfo:
    """The registry entry of law ``name``.

    Raises:
        ConfigError: Unknown law, listing the valid ones.
    """
    info = LAWS.get(name)
    if info is None:
        raise ConfigError("law", name, ", ".join(LAW_NAMES))
    return info


def resolve_solver(law: str, solver: str | None) -> str | None:
    """The solver law ``law`` runs with when ``solver`` is asked for (None = its default).

    Raises:
        ConfigError: Unknown law; a solver given to a law that takes none; a solver the law
            does not accept or that is not installed (listing the valid ones).
    """
    info = law_info(law)
    if not info.takes_solver:
        if solver is not None:
            raise ConfigError("solver", solver, f"no solver: law '{law}' is closed-form")
        return None
    if solver is None:
        return info.default_solver
    valid = info.solvers()
    if solver not in valid:
        raise ConfigError("solver", solver, ", ".join(valid))
    return solver


def make_law(
    name: str, robot: RobotModel, params: ControlParams, *, solver: str | None = None
) -> Law:
    """Create the law called ``name`` for ``robot``.

    Args:
        name: One of :data:`LAW_NAMES`.
        robot: The kinematic model the law reads each tick.
        params: Gains and thresholds.
        solver: QP solver for a law that takes one (None = the law's default).

    Raises:
        ConfigError: See :func:`resolve_solver`.
    """
    info = law_info(name)
    chosen = resolve_solver(name, solver)
    cls = getattr(importlib.import_module(info.module), info.class_name)
    if info.takes_solver:
        return cls(robot, params, solver=chosen)
    return cls(robot, params)


def warm_laws(robot: RobotModel, params: ControlParams) -> None:
    """Build every closed-form and QP law once for ``robot`` and drop them, so that their
    compiled kernels (some compile for the robot's own array types when a law is first
    built) are loaded, or compiled by numba's JIT, now: a later law switch then never waits
    for a compiler (on a fresh machine without the ahead-of-time kernels that can take a
    minute). The mink peer is left out: it compiles no kernel, and its MuJoCo model is built
    when it is chosen.
    """
    for name, info in LAWS.items():
        if name != "mink":
            make_law(name, robot, params, solver=info.default_solver)


__all__ = [
    "LAWS",
    "LAW_NAMES",
    "Law",
    "LawInfo",
    "LawOutput",
    "LawStatus",
    "TickState",
    "law_info",
    "make_law",
    "resolve_solver",
    "warm_laws",
]
