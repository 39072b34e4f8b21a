"""Control parameters shared by every law, with validation against unknown keys."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from controller.errors import ConfigError
from tasks.repulsion import RepulsionParams

Mode = Literal["full", "reduced"]
MODES: tuple[str, ...] = ("full", "reduced")


@dataclass(frozen=True)
class DlsParams:
    """Variable damping of the damped least-squares inverse (docs/architecture.md §5).

    Attributes:
        epsilon: Smallest singular value below which damping starts (same units
            as the Jacobian: m/rad for linear rows).
        lambda_max: Damping factor reached at a singular value of zero.
    """

    epsilon: float = 0.04
    lambda_max: float = 0.04


@dataclass(frozen=True)
class QpWeights:
    """Weights of the QP laws' soft tasks (docs/architecture.md §6).

    Attributes:
        position: Weight on the EE linear rows, 1/(m/s).
        orientation: Weight on the EE angular rows, 1/(rad/s).
        repulsion: Weight of the paper-faithful soft repulsion task (0 disables it).
        null_repulsion: Weight of the same repulsion in hqp's last level, in the tracked
            rows' null space (0 disables it): the redundant arm yields before the damper
            has to act, at no cost to the tool's motion.
        damping: Constant floor of λ² in the regulariser ‖q̇‖²; the law adds the DLS
            laws' variable damping on top, so it is damped like DLS near a singularity.
        posture: Weight of the posture task, which acts in the tool task's null space
            only (the 7-DOF arm's self-motion), so it never pulls on the tracking.
        smoothness: Weight of ‖q̇ − q̇_prev‖² (small for the same reason).
        slack: Penalty on the velocity-damper slack (heavy: the slack is a last resort).
    """

    position: float = 1.0
    orientation: float = 0.5
    repulsion: float = 0.0
    null_repulsion: float = 1.0
    damping: float = 1e-7
    posture: float = 1e-2
    smoothness: float = 1e-6
    slack: float = 1e4


@dataclass(frozen=True)
class ControlParams:
    """Every gain and threshold of one control run.

    Distances are surface distances between a safety region and an obstacle, in m.

    Attributes:
        k_e: CLIK gain on the pose error, 1/s (K = k_e I, paper eq. 20).
        k_o: Gain of the Reduced-mode orientation lock, 1/s.
        k_p: Posture gain towards the home pose, 1/s.
        v_rep_m_s: Magnitude of the repulsive velocity of the closest control point.
        d_safe_m: Safety distance d_s the robot must never cross.
        d_crit_m: Distance below which the repulsion is fully active.
        r0_m: Influence radius of a control point for a still obstacle.
        r_max_m: Largest influence radius.
        t_react_s: Look-ahead that grows the influence radius with approach speed.
        xi_m_s: Velocity-damper gain ξ: the largest closing speed allowed at the
            influence radius, m/s.
        gamma: Fraction of the distance to a joint position limit allowed per tick.
        max_damper_rows: Largest number of (region, obstacle) damper rows per tick.
        dls: Variable-damping parameters.
        qp: Weights of the QP laws.
    """

    k_e: float = 5.0
    k_o: float = 5.0
    k_p: float = 0.5
    v_rep_m_s: float = 0.6
    d_safe_m: float = 0.03
    d_crit_m: float = 0.06
    r0_m: float = 0.15
    r_max_m: float = 0.30
    t_react_s: float = 0.3
    xi_m_s: float = 0.5
    gamma: float = 0.5
    max_damper_rows: int = 16
    dls: DlsParams = field(default_factory=DlsParams)
    qp: QpWeights = field(default_factory=QpWeights)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float | int) and not math.isfinite(value):
                raise ConfigError(f"gains.{f.name}", value, "a finite number")
        if not 0.0 <= self.d_safe_m < self.d_crit_m < self.r0_m <= self.r_max_m:
            raise ConfigError(
                "gains",
                (self.d_safe_m, self.d_crit_m, self.r0_m, self.r_max_m),
                "0 <= d_safe_m < d_crit_m < r0_m <= r_max_m",
            )
        if not 0.0 < self.gamma <= 1.0:
            raise ConfigError("gains.gamma", self.gamma, "a number in (0, 1]")
        if self.max_damper_rows < 1:
            raise ConfigError("gains.max_damper_rows", self.max_damper_rows, "an integer >= 1")

    @functools.cached_property
    def repulsion(self) -> RepulsionParams:
        """The repulsion task's parameters drawn from these gains."""
        return RepulsionParams(
            v_rep_m_s=self.v_rep_m_s,
            r0_m=self.r0_m,
            r_max_m=self.r_max_m,
            t_react_s=self.t_react_s,
            d_crit_m=self.d_crit_m,
        )

    def with_overrides(self, overrides: Mapping[str, Any]) -> ControlParams:
        """Return a copy with ``overrides`` applied; nested tables ``dls`` and ``qp``.

        Raises:
            ConfigError: On an unknown key, naming it and listing the valid ones.
        """
        return _replace(self, overrides, "gains")


def _replace(obj: Any, overrides: Mapping[str, Any], where: str) -> Any:
    valid = {f.name: f for f in dataclasses.fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        if key not in valid:
            raise ConfigError(f"{where}.{key}", value, ", ".join(sorted(valid)))
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}.{key}", value, "a table")
            changes[key] = _replace(current, value, f"{where}.{key}")
        elif isinstance(current, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}.{key}", value, "a number")
        else:
            changes[key] = type(current)(value)
    return dataclasses.replace(obj, **changes)


def check_mode(mode: str) -> Mode:
    """Validate a mode name.

    Raises:
        ConfigError: When ``mode`` is not one of :data:`MODES`.
    """
    if mode not in MODES:
        raise ConfigError("mode", mode, ", ".join(MODES))
    return mode  # type: ignore[return-value]
