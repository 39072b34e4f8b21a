"""Law registry: every law maps one tick's state to a joint velocity.

Laws are created by name; the QP and mink laws import their solvers lazily so
the baseline runs without them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from controller.errors import ConfigError
from controller.laws.base import Law, LawOutput, TickState
from controller.params import ControlParams

if TYPE_CHECKING:
    from robots import RobotModel

LAW_NAMES: tuple[str, ...] = ("dls", "qp", "hqp", "mink")


def make_law(
    name: str, robot: RobotModel, params: ControlParams, *, solver: str | None = None
) -> Law:
    """Create the law called ``name`` for ``robot``.

    Args:
        name: One of :data:`LAW_NAMES`.
        robot: The kinematic model the law reads each tick.
        params: Gains and thresholds.
        solver: QP solver name for ``qp``/``hqp``/``mink`` (None = the law's default).

    Raises:
        ConfigError: Unknown law (listing the valid ones), or a solver given to ``dls``.
    """
    if name == "dls":
        if solver is not None:
            raise ConfigError("solver", solver, "no solver: law 'dls' is closed-form")
        from controller.laws.dls import DlsLaw

        return DlsLaw(robot, params)
    if name in ("qp", "hqp"):
        from controller.laws.qp import HqpLaw, QpLaw

        cls = QpLaw if name == "qp" else HqpLaw
        return cls(robot, params, solver=solver)
    if name == "mink":
        from controller.laws.mink_law import MinkLaw

        return MinkLaw(robot, params, solver=solver)
    raise ConfigError("law", name, ", ".join(LAW_NAMES))


__all__ = ["LAW_NAMES", "Law", "LawOutput", "TickState", "make_law"]
