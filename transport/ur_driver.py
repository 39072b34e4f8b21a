"""A thin interface to a Universal Robots arm for the ``veer ur-rtde`` node.

:class:`UrDriver` is all the node needs: velocity control (``speedJ``/``speedStop``), the
measured joints, the safety state and the controller-clock period. :class:`RtdeDriver`
implements it over the ``ur_rtde`` package (``rtde_control``/``rtde_receive``, imported when
one is made; optional extra ``veer[ur]``); :class:`FakeUrDriver` is a kinematic stand-in for
tests and dry runs. Neither imports zenoh.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol

from transport.errors import TransportError

SafetyStatus = Literal["ok", "protective_stop", "emergency_stop"]
"""What :attr:`transport.messages.JointState.status` carries."""

UR_JOINTS = 6

# UR safety modes as RTDE reports them (``safety_mode``, UR RTDE guide): 1 NORMAL, 2 REDUCED,
# 3 PROTECTIVE_STOP, 4 RECOVERY, 5 SAFEGUARD_STOP, 6 SYSTEM_EMERGENCY_STOP,
# 7 ROBOT_EMERGENCY_STOP, 8 VIOLATION, 9 FAULT, ... Anything but NORMAL or REDUCED stops the
# arm; the two emergency stops are reported as such, every other stop as protective_stop.
_SAFETY_OK = frozenset({1, 2})
_SAFETY_EMERGENCY = frozenset({6, 7})


def safety_status_of(mode: int) -> SafetyStatus:
    """The JointState status of a UR ``safety_mode`` number (unknown numbers stop the arm)."""
    if mode in _SAFETY_OK:
        return "ok"
    if mode in _SAFETY_EMERGENCY:
        return "emergency_stop"
    return "protective_stop"


class DriverError(TransportError, RuntimeError):
    """The robot refused a call or is unreachable.

    Attributes:
        field: The call or setting (``"host"``, ``"speed_j"``, ``"qd"``).
        value: The offending value.
    """

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"{field}={value!r}: {reason}")


class UrDriver(Protocol):
    """What the ur-rtde node calls on the arm, once per period, from one thread."""

    def speed_j(self, qd: Sequence[float], accel: float, time_s: float) -> None:
        """Accelerate to joint speeds ``qd`` (n,) rad/s at ``accel`` rad/s² (leading axis);
        ``time_s`` is the time before the call returns on the robot, s."""
        ...

    def speed_stop(self) -> None:
        """Decelerate to rest (the driver's default deceleration) and leave speed mode."""
        ...

    def actual_q(self) -> list[float]:
        """Measured joint positions, (n,) rad."""
        ...

    def actual_qd(self) -> list[float]:
        """Measured joint velocities, (n,) rad/s."""
        ...

    def safety_status(self) -> SafetyStatus:
        """``"ok"``, ``"protective_stop"`` or ``"emergency_stop"``."""
        ...

    def init_period(self) -> Any:
        """Start of one control period (an opaque time for :meth:`wait_period`)."""
        ...

    def wait_period(self, t: Any) -> None:
        """Sleep until one period after ``t`` (from :meth:`init_period`)."""
        ...

    def close(self) -> None:
        """Stop the robot's control script and disconnect (idempotent)."""
        ...


class RtdeDriver:
    """:class:`UrDriver` over ``ur_rtde`` (``RTDEControlInterface``/``RTDEReceiveInterface``).

    Args:
        host: The robot's IP address or host name.
        frequency_hz: RTDE frequency, Hz (500 for e-Series, 125 for CB3).
        deceleration: ``speedStop`` deceleration of the leading axis, rad/s².

    Raises:
        DriverError: ``ur_rtde`` is not installed or the robot cannot be reached.
    """

    def __init__(self, host: str, frequency_hz: float = 500.0, deceleration: float = 10.0) -> None:
        try:
            import rtde_control
            import rtde_receive
        except ImportError:
            raise DriverError(
                "host", host, "the ur_rtde package is missing: pip install 'veer[ur]'"
            ) from None
        try:
            self._control = rtde_control.RTDEControlInterface(host, frequency_hz)
            self._receive = rtde_receive.RTDEReceiveInterface(host, frequency_hz)
        except RuntimeError as e:
            raise DriverError("host", host, f"cannot connect over RTDE: {e}") from None
        self.deceleration = deceleration
        self._closed = False

    def speed_j(self, qd: Sequence[float], accel: float, time_s: float) -> None:
        if not self._control.speedJ(list(qd), accel, time_s):
            raise DriverError("speed_j", list(qd), "refused by the robot")

    def speed_stop(self) -> None:
        self._control.speedStop(self.deceleration)

    def actual_q(self) -> list[float]:
        return list(self._receive.getActualQ())

    def actual_qd(self) -> list[float]:
        return list(self._receive.getActualQd())

    def safety_status(self) -> SafetyStatus:
        return safety_status_of(int(self._receive.getSafetyMode()))

    def init_period(self) -> Any:
        return self._control.initPeriod()

    def wait_period(self, t: Any) -> None:
        self._control.waitPeriod(t)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._control.stopScript()
            self._control.disconnect()
            self._receive.disconnect()


class FakeUrDriver:
    """A kinematic arm: velocity ramps to the commanded ``qd`` at ``accel``, positions
    integrate it; every call is logged in :attr:`calls`.

    Args:
        q0: Initial joint positions, (n,) rad.
        period_s: Control period :meth:`wait_period` waits for, s.
        clock: Time source, s (``time.monotonic`` by default).
        sleep: How :meth:`wait_period` sleeps (``time.sleep``; a no-op for stepped tests).
        deceleration: ``speed_stop`` deceleration, rad/s².

    Attributes:
        status: The safety status reported (set it to simulate a stop; a stop also zeroes the
            velocity at once, as the real arm brakes).
        calls: ``("speed_j", qd)`` and ``("speed_stop", None)`` in call order.
    """

    def __init__(
        self,
        q0: Sequence[float] = (0.0,) * UR_JOINTS,
        *,
        period_s: float = 0.002,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        deceleration: float = 10.0,
    ) -> None:
        self.q = [float(x) for x in q0]
        self.qd = [0.0] * len(self.q)
        self.period_s = period_s
        self.clock = clock
        self.sleep = sleep
        self.deceleration = deceleration
        self.status: SafetyStatus = "ok"
        self.calls: list[tuple[str, list[float] | None]] = []
        self.closed = False
        self._target = [0.0] * len(self.q)
        self._accel = deceleration
        self._t = clock()

    def _advance(self) -> None:
        now = self.clock()
        dt = max(0.0, now - self._t)
        self._t = now
        if self.status != "ok":
            self.qd = [0.0] * len(self.q)
            self._target = [0.0] * len(self.q)
            return
        step = self._accel * dt
        for i, (v, goal) in enumerate(zip(self.qd, self._target, strict=True)):
            new = min(goal, v + step) if goal > v else max(goal, v - step)
            self.q[i] += 0.5 * (v + new) * dt
            self.qd[i] = new

    def speed_j(self, qd: Sequence[float], accel: float, time_s: float) -> None:
        if len(qd) != len(self.q):
            raise DriverError("qd", list(qd), f"expected {len(self.q)} joint speeds")
        self._advance()
        self.calls.append(("speed_j", [float(x) for x in qd]))
        if self.status == "ok":
            self._target = [float(x) for x in qd]
            self._accel = accel

    def speed_stop(self) -> None:
        self._advance()
        self.calls.append(("speed_stop", None))
        self._target = [0.0] * len(self.q)
        self._accel = self.deceleration

    def actual_q(self) -> list[float]:
        self._advance()
        return list(self.q)

    def actual_qd(self) -> list[float]:
        self._advance()
        return list(self.qd)

    def safety_status(self) -> SafetyStatus:
        return self.status

    def init_period(self) -> float:
        return self.clock()

    def wait_period(self, t: float) -> None:
        remaining = t + self.period_s - self.clock()
        if remaining > 0.0:
            self.sleep(remaining)

    def close(self) -> None:
        self.closed = True
