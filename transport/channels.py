"""Subscribers the node runners poll from their own loops, a liveliness watcher and a log limiter.

Received samples are buffered by zenoh in a :class:`zenoh.handlers.RingChannel` (drop-oldest
when full, never blocking zenoh's network threads) and taken out by ``poll``/``drain``/
``recv`` from the caller's thread, so no Python code runs per sample on zenoh's threads.
Zenoh 1.10's handler has only ``try_recv()`` (non-blocking) and ``recv()`` (blocks with no
timeout; it releases the GIL and wakes every 100 ms to run signal handlers), so the bounded
``recv(timeout_s)`` here polls ``try_recv`` with short sleeps (:data:`POLL_INTERVAL_S`).
Measured on loopback TCP between two sessions of one process: put to ``recv`` return about
0.3 ms median with 0.2 ms sleeps (0.6 ms with 0.5 ms sleeps), against about 0.03 ms for a
zenoh callback; an empty :meth:`LatestSubscriber.poll` costs about 1 us.

A :class:`LatestSubscriber` made with ``wake=True`` (the controller's joint states) instead
blocks in the ring's own ``recv()``, which releases the GIL, so it returns as soon as zenoh
hands the sample over. That ``recv()`` has no timeout, so a timer thread ends the wait at
its deadline with an empty put that only this session sees (``allowed_destination`` session-
local) and that carries a random attachment no remote sender knows; the timer sleeps
until the deadline the waiting ``recv`` posted, so it wakes at most once per timeout period
(50 Hz for the controller) while samples flow. Measured between two processes at 1 kHz
(the controller node and the e2e benchmark's robot, iiwa, machine load 2-4): state published
→ taken out p50 200-300 us against 325-450 us with the 0.2 ms sleep-poll; an idle controller
(no states, 50 Hz fallback telemetry, its query worker no longer polling either) uses 3 % of
a core against 12 %. ``wake`` needs a key without wildcards (the timer puts on it).

The controller also takes its obstacles while it waits for the next joint state, not just
before the tick that state starts: a :class:`FifoSubscriber` given ``notify`` has a thread
of its own blocked in its ring's ``recv()`` that moves each sample into a buffer as it
arrives and then calls ``notify``, here the state subscriber's :meth:`LatestSubscriber.wake`
(another session-local put, with its own attachment), so the controller's wait returns,
takes the obstacles and waits again. Measured in the e2e benchmark (iiwa, four spheres at
120 Hz, 1 kHz states): decoding and storing an obstacle message cost 60-200 us of the
answering tick's path for about one state in eight before.

Each sample is stamped with ``time.monotonic()`` when it is taken out of the channel; that
arrival time is what freshness is judged by. It is at most one poll period (or
POLL_INTERVAL_S in ``recv``) later than the moment zenoh received the sample, so ages are
underestimated by at most that much.

Why no :class:`zenoh.handlers.FifoChannel`: it blocks zenoh's thread when full, so one stalled
consumer would hold up every key of the session (joint states included). :class:`FifoSubscriber`
uses a large ring instead and reports overflow.
"""

from __future__ import annotations

import collections
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, Self

import zenoh

from transport.errors import KeyExprError
from transport.keys import Keys
from transport.messages import MessageError, Plan, decode_plan

POLL_INTERVAL_S = 0.0002
"""Sleep between ``try_recv`` attempts in the bounded ``recv(timeout_s)``."""
MAX_RECV_TIMEOUT_S = 60.0
"""Longest timeout ``recv`` accepts (longer waits should loop and check for shutdown)."""
_TIMER_PARK_S = 1.0
"""Longest a woken subscriber's timer sleeps while no ``recv`` waits (it is kicked sooner)."""


@dataclass(frozen=True)
class Received:
    """One sample taken out of a channel.

    Attributes:
        key: The sample's key expression (``"veer/arm/obstacles/cam"``).
        payload: Its payload bytes (empty for a DELETE).
        kind: ``"put"`` or ``"delete"``.
        arrival: ``time.monotonic()`` when it was taken out of the channel, s.
    """

    key: str
    payload: bytes
    kind: Literal["put", "delete"]
    arrival: float


class Polled(NamedTuple):
    """What :meth:`LatestSubscriber.poll` found.

    Attributes:
        sample: The newest sample, or None when nothing arrived since the last poll.
        skipped: Older samples taken out and discarded with it.
        saturated: The ring was full, so zenoh may have dropped further samples uncounted.
        woken: :meth:`LatestSubscriber.wake` was called since the last poll (another input
            is waiting to be taken); with ``sample`` None, that is why ``recv`` returned.
    """

    sample: Received | None
    skipped: int
    saturated: bool
    woken: bool = False


def _to_received(sample: zenoh.Sample, arrival: float) -> Received:
    kind: Literal["put", "delete"] = "delete" if sample.kind == zenoh.SampleKind.DELETE else "put"
    return Received(str(sample.key_expr), sample.payload.to_bytes(), kind, arrival)


def _check_timeout(timeout_s: float) -> float:
    if not 0.0 <= timeout_s <= MAX_RECV_TIMEOUT_S:
        raise ValueError(f"timeout_s={timeout_s!r}: expected 0..{MAX_RECV_TIMEOUT_S} s")
    return timeout_s


def _wait_for(try_recv: Callable[[], Any], timeout_s: float) -> Any:
    """The first item ``try_recv`` returns within ``timeout_s``, or None."""
    item = try_recv()
    if item is not None:
        return item
    deadline = time.monotonic() + _check_timeout(timeout_s)
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            return None
        time.sleep(min(POLL_INTERVAL_S, remaining))
        item = try_recv()
        if item is not None:
            return item


#: Least size of a zenoh ring that is more than the subscriber's buffer: the hand-off to a
#: :class:`FifoSubscriber`'s taking thread, or a :class:`LatestSubscriber`'s ring shared with
#: its wake-ups (one per :meth:`LatestSubscriber.wake`, e.g. per obstacle message).
HEADROOM_RING_MIN = 256


class _RingSubscriber:
    def __init__(
        self, session: zenoh.Session, key: str, capacity: int, *, ring: int | None = None
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity={capacity!r}: expected >= 1")
        self.key = key
        self.capacity = capacity
        #: Size of zenoh's ring: past it zenoh drops the oldest sample, uncounted.
        self.ring = capacity if ring is None else ring
        self.saturations = 0
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(self.ring))

    def _take(self, limit: int) -> list[zenoh.Sample]:
        out: list[zenoh.Sample] = []
        while len(out) < limit:
            sample = self._sub.try_recv()
            if sample is None:
                break
            out.append(sample)
        if len(out) >= self.ring:
            self.saturations += 1
        return out

    def close(self) -> None:
        """Undeclare the subscriber (idempotent)."""
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None  # type: ignore[assignment]

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LatestSubscriber(_RingSubscriber):
    """Keeps only the newest sample of a key (joint states, telemetry).

    Args:
        session: An open zenoh session.
        key: Key expression to subscribe to.
        capacity: Ring size (with ``wake``, at least :data:`HEADROOM_RING_MIN`: the wake-ups
            share the ring). With a ring > 1 a poll can count the samples it skipped; when
            the ring fills, zenoh drops the oldest without counting (``saturated``).
        wake: :meth:`recv` blocks in the ring's own ``recv()`` and returns as soon as a sample
            arrives, instead of polling every :data:`POLL_INTERVAL_S`; a timer thread ends the
            wait at its timeout (see the module docstring).

    Attributes:
        saturations: Polls that found the ring full.
    """

    def __init__(
        self, session: zenoh.Session, key: str, capacity: int = 16, *, wake: bool = False
    ) -> None:
        # With wake, the wake-ups share zenoh's ring: headroom keeps a burst of them (one per
        # obstacle message) from pushing a state out uncounted.
        ring = max(HEADROOM_RING_MIN, capacity) if wake else None
        super().__init__(session, key, capacity, ring=ring)
        self._handler: Any = None
        self._woken = False  # a wake() token was taken out since the last poll/recv
        if not wake:
            return
        if "*" in key or "$" in key:
            self.close()
            raise ValueError(f"key={key!r}: wake=True needs a key without wildcards")
        self._handler = self._sub.handler
        # The timer's wake-up: an empty put carrying this attachment, delivered only inside
        # this session; nobody else knows the attachment, so no remote sample passes for it.
        # wake() puts the other one.
        self._token = secrets.token_bytes(16)
        self._wake_token = secrets.token_bytes(16)
        self._waker: Any = session.declare_publisher(
            key, allowed_destination=zenoh.Locality.SESSION_LOCAL
        )
        self._deadline = -math.inf  # when the blocked recv() gives up (time.monotonic(), s)
        self._blocked = False  # recv() is blocked in the ring
        self._parked = False  # the timer waits for a new deadline
        self._kick = threading.Event()
        self._closing = False
        self._timer = threading.Thread(target=self._timer_loop, name=f"wake {key}", daemon=True)
        self._timer.start()

    def _is_token(self, sample: zenoh.Sample) -> bool:
        """Whether ``sample`` is a wake-up of this subscriber (timer or :meth:`wake`); a
        :meth:`wake` token also sets ``_woken``."""
        attachment = sample.attachment
        if attachment is None:
            return False
        data = attachment.to_bytes()
        if data == self._wake_token:
            self._woken = True
            return True
        return data == self._token

    def _try_recv(self) -> zenoh.Sample | None:
        while (sample := self._sub.try_recv()) is not None:
            if self._handler is None or not self._is_token(sample):
                return sample
        return None

    def _take_woken(self) -> bool:
        woken, self._woken = self._woken, False
        return woken

    def wake(self) -> None:
        """End a blocked :meth:`recv` now, from any thread: it returns without a sample and
        with ``woken`` set (when no ``recv`` waits, the next one returns at once so). For a
        node that waits for its joint states but must also take another input as soon as
        it arrives (see :class:`FifoSubscriber`'s ``notify``). Needs ``wake=True``.

        Raises:
            ValueError: The subscriber was made without ``wake=True``.
        """
        if self._handler is None:
            raise ValueError(f"{self.key}: wake() needs a subscriber made with wake=True")
        if self._closing:
            return
        try:
            self._waker.put(b"", attachment=self._wake_token)
        except zenoh.ZError:
            return  # the session closed: recv() fails on the closed ring itself

    def _take(self, limit: int) -> list[zenoh.Sample]:
        out: list[zenoh.Sample] = []
        while len(out) < limit and (sample := self._try_recv()) is not None:
            out.append(sample)
        if len(out) >= self.ring:
            self.saturations += 1
        return out

    def _timer_loop(self) -> None:
        """Put the wake-up token when a blocked recv() reaches its deadline."""
        while not self._closing:
            now = time.monotonic()
            deadline = self._deadline
            if now < deadline:
                self._kick.wait(deadline - now)
                self._kick.clear()
                continue
            if self._blocked:
                try:
                    self._waker.put(b"", attachment=self._token)
                except zenoh.ZError:
                    return  # the session closed: recv() fails on the closed ring itself
            # Park until recv() posts a later deadline (it kicks when it sees _parked).
            self._parked = True
            if self._deadline == deadline and not self._closing:
                self._kick.wait(_TIMER_PARK_S)
            self._kick.clear()
            self._parked = False

    def _block(self, timeout_s: float) -> zenoh.Sample | None:
        """The first sample within ``timeout_s``, blocked in the ring, or None (timed out,
        or woken by :meth:`wake`)."""
        first = self._try_recv()
        if first is not None or self._woken:
            return first
        deadline = time.monotonic() + _check_timeout(timeout_s)
        if timeout_s == 0.0:
            return None
        self._deadline = deadline
        self._blocked = True
        if self._parked:
            self._kick.set()
        try:
            while True:
                sample = self._handler.recv()  # GIL released while it waits
                if not self._is_token(sample):
                    return sample
                if self._woken or time.monotonic() >= deadline:
                    return None
                # a late timer token of an earlier wait: keep waiting
        except zenoh.ZError:
            return None  # channel closed: undeclared, or the session closed
        finally:
            self._blocked = False

    def poll(self) -> Polled:
        """The newest sample since the last call and how many were skipped; never blocks."""
        samples = self._take(self.ring)
        if not samples:
            return Polled(None, 0, False, self._take_woken())
        arrival = time.monotonic()
        return Polled(
            _to_received(samples[-1], arrival),
            len(samples) - 1,
            len(samples) >= self.ring,
            self._take_woken(),
        )

    def recv(self, timeout_s: float) -> Polled:
        """Like :meth:`poll`, but waits up to ``timeout_s`` s (at most MAX_RECV_TIMEOUT_S) for
        a sample; ``sample`` is None when none came."""
        if self._handler is None:
            first = _wait_for(self._sub.try_recv, timeout_s)
        else:
            first = self._block(timeout_s)
        if first is None:
            return Polled(None, 0, False, self._take_woken())
        later = self._take(self.ring)
        arrival = time.monotonic()
        newest = later[-1] if later else first
        saturated = len(later) + 1 >= self.ring
        return Polled(_to_received(newest, arrival), len(later), saturated, self._take_woken())

    def close(self) -> None:
        """Undeclare the subscriber and end the timer thread (idempotent)."""
        if self._handler is not None and not self._closing:
            self._closing = True
            self._kick.set()
            self._timer.join(timeout=1.0)
            self._waker.undeclare()
        super().close()


class FifoSubscriber(_RingSubscriber):
    """Delivers every sample of a key in order (obstacles from several sources, servo).

    Args:
        session: An open zenoh session.
        key: Key expression to subscribe to (a wildcard is fine).
        capacity: Ring size; if more samples arrive between two drains, the oldest are lost
            and ``saturations`` counts the drains that found the ring full.
        notify: Called (from a thread of this subscriber) after each sample arrives, e.g.
            the :meth:`LatestSubscriber.wake` of the joint states a node waits for, so that
            the node takes this input while it waits instead of just before its next tick.
            The thread blocks in the ring's own ``recv()`` (GIL released), takes each sample
            out as it arrives (stamping its arrival then) into a buffer of ``capacity``
            samples (oldest dropped when full) that :meth:`drain` empties.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        capacity: int = 256,
        *,
        notify: Callable[[], None] | None = None,
    ) -> None:
        # With a taking thread, zenoh's ring is only the hand-off to it: headroom there keeps
        # a short stall of that thread (the GIL, load) from losing samples uncounted; the
        # ``capacity`` bound and its count apply to the buffer the thread fills.
        ring = capacity if notify is None else max(HEADROOM_RING_MIN, 4 * capacity)
        super().__init__(session, key, capacity, ring=ring)
        self._taken: collections.deque[Received] = collections.deque()
        self._overflowed = False
        self._forwarder: threading.Thread | None = None
        if notify is not None:
            self._forwarder = threading.Thread(
                target=self._forward,
                args=(self._sub.handler, notify),
                name=f"take {key}",
                daemon=True,
            )
            self._forwarder.start()

    def _forward(self, handler: Any, notify: Callable[[], None]) -> None:
        """Take samples out as they arrive and notify (the thread of ``notify``)."""
        while True:
            try:
                sample = handler.recv()  # GIL released while it waits
            except zenoh.ZError:
                return  # undeclared, or the session closed
            if len(self._taken) >= self.capacity:
                self._taken.popleft()
                self._overflowed = True
            self._taken.append(_to_received(sample, time.monotonic()))
            notify()

    def drain(self, limit: int | None = None) -> list[Received]:
        """Every buffered sample (at most ``limit``), oldest first; never blocks."""
        limit = self.capacity if limit is None else limit
        if self._forwarder is None:
            samples = self._take(limit)
            arrival = time.monotonic()
            return [_to_received(s, arrival) for s in samples]
        out: list[Received] = []
        while len(out) < limit and self._taken:
            out.append(self._taken.popleft())
        if self._overflowed:
            self._overflowed = False
            self.saturations += 1
        return out

    def recv(self, timeout_s: float) -> Received | None:
        """The oldest buffered sample, waiting up to ``timeout_s`` s for one; None if none."""
        if self._forwarder is not None:
            got = _wait_for(lambda: self._taken.popleft() if self._taken else None, timeout_s)
            return got
        sample = _wait_for(self._sub.try_recv, timeout_s)
        return None if sample is None else _to_received(sample, time.monotonic())

    def close(self) -> None:
        """Undeclare the subscriber and end its thread (idempotent)."""
        super().close()
        if self._forwarder is not None:
            self._forwarder.join(timeout=1.0)


@dataclass(frozen=True)
class LivelinessEvent:
    """A node's liveliness token appeared (``alive``) or went away.

    Attributes:
        node: The node name (last chunk of ``<root>/alive/<node>``).
        alive: True for PUT (token declared), False for DELETE (undeclared, or its session
            closed or lost).
        arrival: ``time.monotonic()`` when the event was taken out of the channel, s.
    """

    node: str
    alive: bool
    arrival: float


class Liveliness:
    """Tracks which nodes of one veer instance hold a liveliness token.

    Declares a liveliness subscriber on ``keys.alive_wildcard`` with ``history=True``, so
    tokens declared before it are reported too. Call :meth:`poll` from the node's loop.

    Args:
        session: An open zenoh session.
        keys: The instance's keys.
        capacity: Ring size for events.

    Attributes:
        alive: Nodes currently alive, with the arrival time of their latest PUT.
        ignored: Events on keys that are not ``<root>/alive/<node>`` (skipped).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, capacity: int = 256) -> None:
        self.keys = keys
        self.alive: dict[str, float] = {}
        self.ignored = 0
        self._sub: Any = session.liveliness().declare_subscriber(
            keys.alive_wildcard, zenoh.handlers.RingChannel(capacity), history=True
        )

    def poll(self) -> list[LivelinessEvent]:
        """Events since the last call, oldest first; updates :attr:`alive`. Never blocks."""
        events: list[LivelinessEvent] = []
        while (sample := self._sub.try_recv()) is not None:
            events.append(self._event(sample))
        return [e for e in events if e.node]

    def wait(self, node: str, alive: bool, timeout_s: float) -> LivelinessEvent | None:
        """Poll until ``node`` is (``alive=True``) or is not alive, for up to ``timeout_s``.

        Returns the event that made it so, a synthetic event stamped now if it already was,
        or None on timeout.
        """
        self.poll()
        if (node in self.alive) == alive:
            return LivelinessEvent(node, alive, time.monotonic())
        deadline = time.monotonic() + _check_timeout(timeout_s)
        while True:
            for event in self.poll():
                if event.node == node and event.alive == alive:
                    return event
            if time.monotonic() >= deadline:
                return None
            time.sleep(POLL_INTERVAL_S)

    def _event(self, sample: zenoh.Sample) -> LivelinessEvent:
        arrival = time.monotonic()
        try:
            node = self.keys.node_of(str(sample.key_expr))
        except KeyExprError:
            self.ignored += 1
            return LivelinessEvent("", False, arrival)
        is_alive = sample.kind == zenoh.SampleKind.PUT
        if is_alive:
            self.alive[node] = arrival
        else:
            self.alive.pop(node, None)
        return LivelinessEvent(node, is_alive, arrival)

    def close(self) -> None:
        """Undeclare the liveliness subscriber (idempotent)."""
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None

    def __enter__(self) -> Liveliness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def declare_alive(session: zenoh.Session, keys: Keys, node: str) -> zenoh.LivelinessToken:
    """Declare ``node``'s liveliness token; undeclare it (or close the session) to go away."""
    return session.liveliness().declare_token(keys.alive(node))


def query_plan(session: zenoh.Session, keys: Keys, timeout_s: float) -> tuple[bytes, Plan] | None:
    """The controller's current plan, asked of its ``plan`` queryable.

    For a node that subscribes to ``plan`` after the controller published it: zenoh keeps no
    history, so that publication never reaches the new subscriber.

    Returns:
        The reply's payload and the ``Plan`` it decodes to; None when no controller
        answered within ``timeout_s``, it has no plan yet, or its answer is not a plan.
    """
    for reply in session.get(keys.plan, timeout=_check_timeout(timeout_s)):
        if reply.ok is None:
            continue
        payload = reply.ok.payload.to_bytes()
        try:
            return payload, decode_plan(payload)
        except MessageError:  # "no plan yet" (a refusal), or not a plan
            continue
    return None


class RateLimitedLog:
    """Logs at most one line per reason every ``period_s``, counting the ones it held back.

    The first occurrence of a reason is logged at once; later ones within ``period_s`` are
    counted, and the next line logged for that reason ends with
    ``"(N more since <t> s ago)"``.

    Args:
        logger: Where to log.
        period_s: Shortest interval between two lines of the same reason, s.
        level: Logging level of the lines.
        clock: Monotonic time source, s (for tests).
    """

    def __init__(
        self,
        logger: logging.Logger,
        period_s: float = 5.0,
        level: int = logging.WARNING,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not period_s >= 0.0:
            raise ValueError(f"period_s={period_s!r}: expected >= 0")
        self.logger = logger
        self.period_s = period_s
        self.level = level
        self.clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, reason: str, message: str, *args: object) -> bool:
        """Log ``message % args`` for ``reason`` unless one was logged within ``period_s``.

        Returns whether a line was written.
        """
        now = self.clock()
        last = self._last.get(reason)
        if last is not None and now - last < self.period_s:
            self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
            return False
        held = self._suppressed.pop(reason, 0)
        if held and last is not None:
            message = f"{message} ({held} more since {now - last:.1f} s ago)"
        self._last[reason] = now
        self.logger.log(self.level, message, *args)
        return True

    def suppressed(self, reason: str) -> int:
        """Lines held back for ``reason`` since its last logged line."""
        return self._suppressed.get(reason, 0)
