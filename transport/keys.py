"""Every Zenoh key expression of one veer instance, in one place.

Layout (``<p>`` is the prefix, ``"veer"`` by default; ``<name>`` the instance name)::

    <p>/<name>/joint_state              robot -> controller      JointState
    <p>/<name>/joint_command            controller -> robot      JointCommand
    <p>/<name>/obstacles                tracker -> controller    Obstacles (the unnamed source)
    <p>/<name>/obstacles/<source>       tracker -> controller    Obstacles (a named source)
    <p>/<name>/obstacles/<source>/control   -> that source       (source-specific commands)
    <p>/<name>/servo                    operator -> controller   Servo
    <p>/<name>/goal                     query                    GoalRequest -> Reply
    <p>/<name>/config                   query                    flat JSON object -> Reply
    <p>/<name>/telemetry                controller -> anyone     Telemetry
    <p>/<name>/plan                     controller -> anyone     Plan
    <p>/<name>/alive/<node>             liveliness token of one node
    <p>/<name>/sim/control              -> the simulator

Zenoh's ``**`` matches zero or more chunks, so :attr:`Keys.obstacles_wildcard`
(``<p>/<name>/obstacles/**``) matches the bare ``obstacles`` key, every
``obstacles/<source>`` key *and* every ``obstacles/<source>/control`` key (checked in
``tests/transport/test_transport_keys.py``). A subscriber on the wildcard must therefore sort
what it receives with :meth:`Keys.source_of`, which refuses control keys.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from transport.errors import KeyExprError

_CHUNK = re.compile(r"[A-Za-z0-9_-]+")
_CHUNK_TEXT = "a non-empty chunk of letters, digits, '_' or '-' ([A-Za-z0-9_-]+)"
_PREFIX_TEXT = "one or more '/'-separated non-empty chunks of [A-Za-z0-9_-]"

DEFAULT_PREFIX = "veer"


def check_chunk(field: str, value: object) -> str:
    """``value`` if it is one key-expression chunk of ``[A-Za-z0-9_-]``, else KeyExprError.

    ``field`` names the argument in the error (``"name"``, ``"source"``, ``"node"``).
    """
    if not isinstance(value, str) or _CHUNK.fullmatch(value) is None:
        raise KeyExprError(field, value, _CHUNK_TEXT)
    return value


def _check_prefix(value: object) -> str:
    if not isinstance(value, str) or not all(_CHUNK.fullmatch(c) for c in value.split("/")):
        raise KeyExprError("prefix", value, _PREFIX_TEXT)
    return value


@dataclass(frozen=True)
class Keys:
    """The key expressions of the veer instance ``name`` under ``prefix``.

    Args:
        name: Instance name, one chunk of ``[A-Za-z0-9_-]`` (no ``/``, ``*``, ``$``, ``?``,
            ``#``).
        prefix: One or more ``/``-separated such chunks; ``"veer"`` by default.

    Raises:
        KeyExprError: ``name`` or ``prefix`` is not of that form (``field`` says which).
    """

    name: str
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        _check_prefix(self.prefix)
        check_chunk("name", self.name)

    @property
    def root(self) -> str:
        """``<prefix>/<name>``: every key of this instance starts with it."""
        return f"{self.prefix}/{self.name}"

    @property
    def joint_state(self) -> str:
        """Robot joint positions and velocities (JointState)."""
        return f"{self.root}/joint_state"

    @property
    def joint_command(self) -> str:
        """Joint velocity commands sent to the robot (JointCommand)."""
        return f"{self.root}/joint_command"

    @property
    def obstacles(self) -> str:
        """Obstacles from the unnamed source (the bare key)."""
        return f"{self.root}/obstacles"

    def obstacle_source(self, source: str) -> str:
        """Obstacles from the named ``source``: ``<root>/obstacles/<source>``."""
        return f"{self.obstacles}/{check_chunk('source', source)}"

    @property
    def obstacles_wildcard(self) -> str:
        """``<root>/obstacles/**``: the bare key, every source, and every source's control key."""
        return f"{self.obstacles}/**"

    def source_control(self, source: str) -> str:
        """Commands to the obstacle source ``source``: ``<root>/obstacles/<source>/control``."""
        return f"{self.obstacle_source(source)}/control"

    @property
    def servo(self) -> str:
        """Cartesian velocity (servo) commands from an operator (Servo)."""
        return f"{self.root}/servo"

    @property
    def goal(self) -> str:
        """Goal queries (GoalRequest, answered with a Reply)."""
        return f"{self.root}/goal"

    @property
    def config(self) -> str:
        """Configuration queries (flat JSON object or empty, answered with a Reply)."""
        return f"{self.root}/config"

    @property
    def telemetry(self) -> str:
        """Controller telemetry (Telemetry)."""
        return f"{self.root}/telemetry"

    @property
    def plan(self) -> str:
        """The current planned path (Plan)."""
        return f"{self.root}/plan"

    def alive(self, node: str) -> str:
        """Liveliness token of ``node``: ``<root>/alive/<node>``."""
        return f"{self.root}/alive/{check_chunk('node', node)}"

    @property
    def alive_wildcard(self) -> str:
        """``<root>/alive/*``: every node's liveliness token."""
        return f"{self.root}/alive/*"

    @property
    def sim_control(self) -> str:
        """Commands to the simulator: ``<root>/sim/control``."""
        return f"{self.root}/sim/control"

    def source_of(self, key: str) -> str | None:
        """The source name of a key received on :attr:`obstacles_wildcard`.

        Returns:
            ``None`` for the bare ``<root>/obstacles`` key (the unnamed source; callers that
            need a name use ``"default"``), ``<source>`` for ``<root>/obstacles/<source>``.

        Raises:
            KeyExprError: ``key`` is not an obstacles data key of this instance (for example a
                ``.../obstacles/<source>/control`` key, which the wildcard also matches).
        """
        key = str(key)
        if key == self.obstacles:
            return None
        head = self.obstacles + "/"
        if key.startswith(head):
            rest = key[len(head) :]
            if _CHUNK.fullmatch(rest):
                return rest
        raise KeyExprError(
            "key", key, f"{self.obstacles} or {self.obstacles}/<source> with one source chunk"
        )

    def node_of(self, key: str) -> str:
        """The node name of a key received on :attr:`alive_wildcard`.

        Raises:
            KeyExprError: ``key`` is not ``<root>/alive/<node>``.
        """
        key = str(key)
        head = f"{self.root}/alive/"
        rest = key[len(head) :] if key.startswith(head) else ""
        if _CHUNK.fullmatch(rest) is None:
            raise KeyExprError("key", key, f"{head}<node> with one node chunk")
        return rest
