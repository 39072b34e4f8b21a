"""``veer record FILE.mcap``: every sample of one veer instance into an MCAP file.

One MCAP channel per key, topic = the zenoh key (``veer/ur5/telemetry``), message encoding
``json`` (the payload bytes as received), schema encoding ``jsonschema`` derived from the
msgspec Struct of the key's message type (a generic ``{"type": "object"}`` for keys of no
known type), so Foxglove opens the file as is. Log time = arrival time (``time.time_ns()``),
publish time = the message's ``stamp`` (s, turned into ns; arrival time when it has none).
Each channel's metadata holds ``key``, ``root``, ``kind`` and, for obstacles, ``source``, which
:mod:`transport.nodes.replay` reads back.

Payloads that are not a JSON object and DELETE samples are not written (counted and logged).
A plan the controller published before the recording started is asked of its ``plan``
queryable in the first seconds (zenoh keeps no history) and written like a received one.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec

from transport import messages as m
from transport.errors import KeyExprError
from transport.keys import Keys
from transport.nodes import (
    add_session_arguments,
    node_keys,
    run_main,
    session_config,
    stop_on_signals,
)

log = logging.getLogger(__name__)

MCAP_PROFILE = ""
"""No ROS profile: plain JSON channels."""
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
GENERIC_SCHEMA = {"type": "object"}
MAX_DURATION_S = 7 * 24 * 3600.0
"""Longest ``--duration`` accepted, s."""
NODE_NAME = "record"
"""The liveliness token the recorder holds while it records (``<root>/alive/record``)."""
RING_CAPACITY = 8192
"""Samples the subscriber buffers between two drains."""
PLAN_QUERY_TIMEOUT_S = 0.5
"""How long one query waits for the controller's plan (on loopback it answers in ms)."""
PLAN_QUERY_TRIES = 5
"""Queries for a plan published before the recording started, :data:`PLAN_QUERY_PERIOD_S`
apart, until one is written."""
PLAN_QUERY_PERIOD_S = 1.0
"""Time between two of those queries, s."""

KIND_TYPES: dict[str, type[m.Message]] = {
    "joint_state": m.JointState,
    "joint_command": m.JointCommand,
    "obstacles": m.Obstacles,
    "servo": m.Servo,
    "telemetry": m.Telemetry,
    "plan": m.Plan,
}
"""The message type recorded under each kind of key."""


@dataclass(frozen=True)
class KeyInfo:
    """What a key of one instance carries.

    Attributes:
        kind: ``"joint_state"``, ``"obstacles"``, ``"telemetry"``, ... or ``"other"``.
        source: For obstacles, the source name (None for the bare ``obstacles`` key).
    """

    kind: str
    source: str | None = None


def classify(keys: Keys, key: str) -> KeyInfo:
    """The kind of ``key`` within the instance ``keys`` (``"other"`` for unknown keys)."""
    head = keys.root + "/"
    if not key.startswith(head):
        return KeyInfo("other")
    rest = key[len(head) :]
    if rest == "obstacles" or rest.startswith("obstacles/"):
        try:
            return KeyInfo("obstacles", keys.source_of(key))
        except KeyExprError:
            return KeyInfo("other")
    if rest in KIND_TYPES:
        return KeyInfo(rest)
    return KeyInfo("other")


def schema_of(kind: str) -> dict[str, Any]:
    """The JSON schema recorded for ``kind`` (from the msgspec Struct when known)."""
    message_type = KIND_TYPES.get(kind)
    return msgspec.json.schema(message_type) if message_type else dict(GENERIC_SCHEMA)


def _stamp_ns(obj: dict[str, Any]) -> int | None:
    stamp = obj.get("stamp")
    if isinstance(stamp, bool) or not isinstance(stamp, int | float):
        return None
    if not (math.isfinite(stamp) and 0.0 <= stamp <= m.MAX_STAMP_S):
        return None
    return round(stamp * 1e9)


@dataclass
class Recorder:
    """Writes samples of one instance to an open MCAP stream.

    Args:
        stream: A binary stream opened for writing.
        keys: The instance recorded (for the channel metadata).

    Attributes:
        written: Messages written, by key.
        skipped: Samples not written, by reason (``"delete"``, ``"not_json_object"``).
    """

    stream: IO[bytes]
    keys: Keys
    written: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from mcap.writer import Writer

        self._writer = Writer(self.stream)
        self._writer.start(profile=MCAP_PROFILE, library="veer-record")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._finished = False

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is not None:
            return channel
        info = classify(self.keys, key)
        schema = self._schemas.get(info.kind)
        if schema is None:
            name = f"veer.{KIND_TYPES[info.kind].__name__}" if info.kind in KIND_TYPES else "json"
            schema = self._writer.register_schema(
                name=name,
                encoding=SCHEMA_ENCODING,
                data=json.dumps(schema_of(info.kind)).encode(),
            )
            self._schemas[info.kind] = schema
        metadata = {"key": key, "root": self.keys.root, "kind": info.kind}
        if info.source is not None:
            metadata["source"] = info.source
        channel = self._writer.register_channel(
            topic=key, message_encoding=MESSAGE_ENCODING, schema_id=schema, metadata=metadata
        )
        self._channels[key] = channel
        return channel

    def add(self, key: str, payload: bytes, log_time_ns: int, *, delete: bool = False) -> bool:
        """Write one sample; returns whether it was written.

        Args:
            key: The sample's key expression.
            payload: Its JSON bytes.
            log_time_ns: Arrival time, ns since the Unix epoch.
            delete: A DELETE sample (never written).
        """
        reason = None
        obj: Any = None
        if delete:
            reason = "delete"
        else:
            try:
                obj = msgspec.json.decode(payload)
            except (msgspec.DecodeError, UnicodeDecodeError, RecursionError):
                obj = None
            if not isinstance(obj, dict):
                reason = "not_json_object"
        if reason is not None:
            self.skipped[reason] = self.skipped.get(reason, 0) + 1
            return False
        publish = _stamp_ns(obj)
        self._writer.add_message(
            channel_id=self._channel(key),
            log_time=log_time_ns,
            data=payload,
            publish_time=log_time_ns if publish is None else publish,
            sequence=self.written.get(key, 0),
        )
        self.written[key] = self.written.get(key, 0) + 1
        return True

    def finish(self) -> None:
        """Write the summary and footer (idempotent); the stream stays open."""
        if not self._finished:
            self._writer.finish()
            self._finished = True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``veer record``."""
    parser.add_argument("file", type=Path, help="MCAP file to write")
    parser.add_argument(
        "--keys", default=None, help="key expression to record (default <prefix>/<name>/**)"
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    add_session_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Record until SIGINT/SIGTERM or ``--duration``; the file is finished either way."""
    import zenoh

    from transport.channels import FifoSubscriber, RateLimitedLog, declare_alive, query_plan
    from transport.session import open_session

    duration = args.duration
    if duration is not None and not 0.0 < duration <= MAX_DURATION_S:
        log.error("--duration=%r: expected 0 < S <= %g", duration, MAX_DURATION_S)
        return 2
    keys = node_keys(args)
    pattern = args.keys or f"{keys.root}/**"
    limiter = RateLimitedLog(log)
    session = open_session(session_config(args))
    try:
        with (
            stop_on_signals() as stop,
            args.file.open("wb") as stream,
            FifoSubscriber(session, pattern, RING_CAPACITY) as sub,
        ):
            recorder = Recorder(stream, keys)
            token = declare_alive(session, keys, NODE_NAME)
            # The controller's queryable may be routed a moment after the session opens:
            # asked up to PLAN_QUERY_TRIES times, until a plan is written either way.
            wants_plan = zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(keys.plan))
            plan_tries = PLAN_QUERY_TRIES if wants_plan else 0
            next_plan_query = time.monotonic()
            deadline = None if duration is None else time.monotonic() + duration
            try:
                while not stop.is_set():
                    if deadline is not None and time.monotonic() >= deadline:
                        break
                    if plan_tries and recorder.written.get(keys.plan):
                        plan_tries = 0  # one was published since
                    if plan_tries and time.monotonic() >= next_plan_query:
                        plan_tries -= 1
                        next_plan_query = time.monotonic() + PLAN_QUERY_PERIOD_S
                        got = query_plan(session, keys, PLAN_QUERY_TIMEOUT_S)
                        if got is not None:
                            recorder.add(keys.plan, got[0], time.time_ns())
                            plan_tries = 0
                    first = sub.recv(0.05)
                    if first is None:
                        continue
                    for sample in (first, *sub.drain()):
                        recorder.add(
                            sample.key, sample.payload, time.time_ns(), delete=sample.kind != "put"
                        )
                    if sub.saturations:
                        limiter.log("overflow", "recording fell behind: samples were lost")
            finally:
                recorder.finish()
                token.undeclare()
            total = sum(recorder.written.values())
            log.info("wrote %d messages on %d keys to %s", total, len(recorder.written), args.file)
            if recorder.skipped:
                log.warning("not recorded: %s", recorder.skipped)
    finally:
        session.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m transport.nodes.record``: the node without the ``veer`` command."""
    return run_main("veer record", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
