"""The transport package's domain errors."""

from __future__ import annotations

from robots.errors import VeerError


class TransportError(VeerError):
    """Base class of every error the transport package raises on purpose."""


class KeyExprError(TransportError, ValueError):
    """A prefix, instance name, source or node name that cannot be a key-expression chunk.

    Attributes:
        field: Which argument was wrong (``"prefix"``, ``"name"``, ``"source"``, ``"node"``,
            ``"key"``).
        value: The offending value.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"invalid {field}={value!r}: expected {allowed}")


class EndpointError(TransportError, ValueError):
    """A listen or connect endpoint that is malformed or not allowed.

    Attributes:
        field: ``"listen"``, ``"connect"``, ``"mode"`` or ``"config_file"``.
        value: The offending endpoint (or value).
    """

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"invalid {field}={value!r}: {reason}")
