"""veer's error root and the robots package's domain error.

Every error veer raises on purpose derives from :class:`VeerError`, so a caller (the CLI, a
node runner) catches veer's own errors and nothing else. It lives in the lowest layer
(``robots``) so that every package, ``transport`` included, can derive from it without
importing the kinematics.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class VeerError(Exception):
    """Base class of every error veer raises on purpose."""


class InputError(VeerError, ValueError):
    """A value handed to a function does not fit; the message names the argument and what
    would have been accepted."""


class RobotConfigError(VeerError, ValueError):
    """A robot name, tool, frame, joint or ``robot.toml`` entry that does not fit the robot.

    Attributes:
        field: What was wrong, as it is spelled in ``robot.toml`` or in the call
            (``"robot"``, ``"tool"``, ``"flange_frame"``, ``"regions[2].frame"``, ...).
        value: The offending value (``None`` when the field is missing).
        valid: The accepted values, when there is a finite list of them (else empty).
        source: The file the value came from, when there is one.
    """

    def __init__(
        self,
        message: str,
        *,
        field: str,
        value: object = None,
        valid: Iterable[str] = (),
        source: Path | None = None,
    ) -> None:
        self.field = field
        self.value = value
        self.valid = tuple(valid)
        self.source = source
        text = message if source is None else f"{source}: {message}"
        super().__init__(text)


def join_names(names: Iterable[str]) -> str:
    """``"a, b, c"`` from names, in order, for error messages (``"(none)"`` when empty)."""
    listed = list(names)
    return ", ".join(listed) if listed else "(none)"
