"""Reading a ``veer record`` MCAP file back, in log-time (arrival) order.

:func:`read_obstacles` feeds ``veer obstacles --replay FILE``; :func:`read_messages` gives
every recorded message with its kind. The kind and obstacle source come from the channel
metadata :mod:`transport.nodes.record` writes; for a channel without it (a file from another
writer) the kind is ``"other"`` unless ``keys`` is given to classify its topic.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

from transport.errors import TransportError
from transport.keys import Keys
from transport.nodes.record import MESSAGE_ENCODING, classify


class RecordingError(TransportError, ValueError):
    """A file that is not a readable MCAP recording.

    Attributes:
        field: ``"path"`` (cannot open), ``"file"`` (not MCAP or truncated) or ``"kinds"``.
        value: The offending value.
    """

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"invalid {field}={value!r}: {reason}")


@dataclass(frozen=True)
class RecordedMessage:
    """One recorded sample.

    Attributes:
        t_s: Log time relative to the first message yielded, s (>= 0, non-decreasing).
        log_time_ns: Arrival time at the recorder, ns since the Unix epoch.
        publish_time_ns: The message's ``stamp`` in ns (its arrival time when it had none).
        key: The zenoh key it was published on.
        kind: ``"joint_state"``, ``"obstacles"``, ``"telemetry"``, ``"plan"``, ... or
            ``"other"``.
        source: For obstacles, the source (None for the bare ``obstacles`` key).
        payload: The JSON bytes as received.
    """

    t_s: float
    log_time_ns: int
    publish_time_ns: int
    key: str
    kind: str
    source: str | None
    payload: bytes


def read_messages(
    path: Path | str, kinds: Collection[str] | None = None, *, keys: Keys | None = None
) -> Iterator[RecordedMessage]:
    """Every JSON message of the recording at ``path`` (of ``kinds`` only, when given), in
    log-time order; ``t_s`` counts from the first message yielded.

    Raises:
        RecordingError: The file cannot be opened or is not a complete MCAP file.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    if isinstance(kinds, str):
        raise RecordingError("kinds", kinds, "a collection of kinds, not one string")
    wanted = None if kinds is None else frozenset(kinds)
    try:
        stream = Path(path).open("rb")
    except OSError as e:
        raise RecordingError("path", str(path), f"cannot open: {e.strerror}") from None
    with stream:
        t0: int | None = None
        try:
            reader = make_reader(stream)
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                if channel.message_encoding != MESSAGE_ENCODING:
                    continue
                kind = channel.metadata.get("kind")
                source = channel.metadata.get("source")
                if kind is None:
                    info = classify(keys, channel.topic) if keys else None
                    kind = info.kind if info else "other"
                    source = info.source if info else None
                if wanted is not None and kind not in wanted:
                    continue
                if t0 is None:
                    t0 = message.log_time
                yield RecordedMessage(
                    t_s=(message.log_time - t0) * 1e-9,
                    log_time_ns=message.log_time,
                    publish_time_ns=message.publish_time,
                    key=channel.topic,
                    kind=kind,
                    source=source,
                    payload=bytes(message.data),
                )
        except (McapError, EOFError) as e:
            raise RecordingError("file", str(path), f"not a complete MCAP file: {e}") from None


def read_obstacles(path: Path | str) -> Iterator[tuple[float, str | None, bytes]]:
    """``(t_s, source, payload)`` of every recorded Obstacles message, in time order.

    ``t_s`` is the arrival time relative to the first obstacles message, s; ``source`` is
    the obstacle source (None for the bare ``obstacles`` key, which callers name
    ``"default"``); ``payload`` the JSON bytes as published (decode with
    :func:`transport.messages.decode_obstacles`).

    Raises:
        RecordingError: As :func:`read_messages`.
    """
    for msg in read_messages(path, kinds=("obstacles",)):
        yield msg.t_s, msg.source, msg.payload
