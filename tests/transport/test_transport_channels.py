"""Channels: newest-only and every-sample subscribers, liveliness, and the log limiter."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import pytest
import zenoh

from transport import messages as m
from transport.channels import (
    FifoSubscriber,
    LatestSubscriber,
    Liveliness,
    RateLimitedLog,
    declare_alive,
)
from transport.keys import Keys
from transport.session import SessionConfig

OpenZenoh = Callable[[zenoh.Config], zenoh.Session]
KEYS = Keys(name="c")


@pytest.fixture
def local(open_zenoh: OpenZenoh) -> zenoh.Session:
    """One session that listens nowhere: its own puts reach its own subscribers."""
    return open_zenoh(SessionConfig().to_zenoh_config())


@pytest.fixture
def pair(open_zenoh: OpenZenoh, port: int) -> tuple[zenoh.Session, zenoh.Session]:
    """A listening peer and a peer connected to it, on loopback."""
    endpoint = f"tcp/127.0.0.1:{port}"
    a = open_zenoh(SessionConfig(listen=(endpoint,)).to_zenoh_config())
    b = open_zenoh(SessionConfig(connect=(endpoint,)).to_zenoh_config())
    return a, b


def _until(predicate: Callable[[], bool], timeout_s: float = 1.5) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.001)
    return predicate()


def test_latest_subscriber_keeps_the_newest_and_counts_skipped(local: zenoh.Session) -> None:
    with LatestSubscriber(local, KEYS.joint_state, capacity=16) as sub:
        assert sub.poll() == (None, 0, False, False)
        for i in range(5):
            local.put(KEYS.joint_state, str(i).encode())
        before = time.monotonic()
        sample, skipped, saturated, woken = sub.poll()
        assert sample is not None and sample.payload == b"4" and sample.kind == "put"
        assert skipped == 4 and not saturated and not woken
        assert before <= sample.arrival <= time.monotonic()
        assert sub.poll().sample is None


def test_latest_subscriber_reports_saturation(local: zenoh.Session) -> None:
    with LatestSubscriber(local, KEYS.joint_state, capacity=4) as sub:
        for i in range(10):
            local.put(KEYS.joint_state, str(i).encode())
        polled = sub.poll()
        assert polled.sample is not None and polled.sample.payload == b"9"
        assert polled.skipped == 3 and polled.saturated and sub.saturations == 1


def test_recv_times_out_within_bounds(local: zenoh.Session) -> None:
    with LatestSubscriber(local, KEYS.joint_state) as sub:
        t0 = time.monotonic()
        assert sub.recv(0.05).sample is None
        assert 0.05 <= time.monotonic() - t0 < 0.1
        assert sub.recv(0.0).sample is None
        with pytest.raises(ValueError):
            sub.recv(-1.0)
        local.put(KEYS.joint_state, b"x")
        local.delete(KEYS.joint_state)
        polled = sub.recv(0.5)
        assert polled.sample is not None and polled.sample.kind == "delete" and polled.skipped == 1


def _wake_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("wake ")]


def test_woken_subscriber_keeps_the_newest_and_counts_skipped(local: zenoh.Session) -> None:
    with LatestSubscriber(local, KEYS.joint_state, capacity=16, wake=True) as sub:
        assert sub.poll() == (None, 0, False, False)
        for i in range(5):
            local.put(KEYS.joint_state, str(i).encode())
        seen, newest = 0, None
        deadline = time.monotonic() + 2.0
        while newest != b"4" and time.monotonic() < deadline:
            polled = sub.recv(0.5)
            assert polled.sample is not None and not polled.saturated
            seen += polled.skipped + 1
            newest = polled.sample.payload
        assert newest == b"4" and seen == 5, "every sample taken once, the newest last"
        assert sub.poll().sample is None


def test_woken_subscriber_wakes_at_once_and_times_out(
    pair: tuple[zenoh.Session, zenoh.Session],
) -> None:
    a, b = pair
    spy = LatestSubscriber(b, KEYS.joint_state)
    with LatestSubscriber(a, KEYS.joint_state, wake=True) as sub:
        time.sleep(0.2)  # the peers have exchanged their subscriptions
        t0 = time.monotonic()
        assert sub.recv(0.05).sample is None
        assert 0.05 <= time.monotonic() - t0 < 0.1
        time.sleep(0.1)
        assert spy.poll().sample is None, "the timer's wake-up stays inside its session"
        with pytest.raises(ValueError):
            sub.recv(-1.0)
        assert _until(lambda: b.put(KEYS.joint_state, b"ping") or sub.poll().sample is not None)
        time.sleep(0.2)  # pings still in flight arrive
        sub.poll()
        put_at: list[float] = []
        timer = threading.Timer(
            0.1, lambda: (put_at.append(time.monotonic()), b.put(KEYS.joint_state, b"q"))
        )
        timer.start()
        try:
            polled = sub.recv(2.0)
        finally:
            timer.join()
        assert polled.sample is not None and polled.sample.payload == b"q"
        # Woken by the sample, not by a poll period or the timeout (generous for a loaded box).
        assert polled.sample.arrival - put_at[0] < 0.05
    assert not _wake_threads(), "close() ends the wake thread"


def test_wake_ends_a_blocked_recv_from_another_thread(local: zenoh.Session) -> None:
    with LatestSubscriber(local, KEYS.joint_state, wake=True) as sub:
        timer = threading.Timer(0.05, sub.wake)
        t0 = time.monotonic()
        timer.start()
        try:
            polled = sub.recv(2.0)
        finally:
            timer.join()
        assert polled.sample is None and polled.woken
        assert time.monotonic() - t0 < 1.0, "woken, not timed out"
        assert not sub.recv(0.02).woken, "one wake, one woken recv"
        sub.wake()  # no recv waits: the next one returns at once
        t0 = time.monotonic()
        polled = sub.recv(2.0)
        assert polled.sample is None and polled.woken and time.monotonic() - t0 < 1.0
        local.put(KEYS.joint_state, b"s")
        sub.wake()
        polled = sub.recv(1.0)
        assert polled.sample is not None and polled.sample.payload == b"s" and polled.woken
        assert sub.poll() == (None, 0, False, False)


def test_a_burst_of_wake_ups_does_not_push_a_state_out_of_the_ring(local: zenoh.Session) -> None:
    """The wake-ups share the state's ring (one per obstacle message in the controller):
    more of them than ``capacity`` between two takes must not drop the state uncounted."""
    with LatestSubscriber(local, KEYS.joint_state, capacity=16, wake=True) as sub:
        local.put(KEYS.joint_state, b"s")
        for _ in range(100):
            sub.wake()
        polled = sub.recv(1.0)
        assert polled.sample is not None and polled.sample.payload == b"s"
        assert polled.woken and not polled.saturated and sub.saturations == 0


def test_wake_needs_a_woken_subscriber(local: zenoh.Session) -> None:
    with LatestSubscriber(local, KEYS.joint_state) as sub, pytest.raises(ValueError, match="wake"):
        sub.wake()


def test_fifo_subscriber_with_notify_takes_samples_as_they_arrive(local: zenoh.Session) -> None:
    calls: list[int] = []
    with FifoSubscriber(local, KEYS.servo, capacity=4, notify=lambda: calls.append(1)) as sub:
        before = time.monotonic()
        for i in range(3):
            local.put(KEYS.servo, str(i).encode())
        assert _until(lambda: len(calls) == 3), "notified once per sample"
        got = sub.drain()
        assert [r.payload for r in got] == [b"0", b"1", b"2"]
        assert all(before <= r.arrival <= time.monotonic() for r in got)
        assert sub.drain() == [] and sub.saturations == 0
        for i in range(6):
            local.put(KEYS.servo, str(i).encode())
        assert _until(lambda: len(calls) == 9)
        assert [r.payload for r in sub.drain()] == [b"2", b"3", b"4", b"5"], "oldest dropped"
        assert sub.saturations == 1
        local.put(KEYS.servo, b"r")
        received = sub.recv(1.0)
        assert received is not None and received.payload == b"r"
    assert not [t for t in threading.enumerate() if t.name == f"take {KEYS.servo}"]


def test_fifo_notify_wakes_the_state_wait(local: zenoh.Session) -> None:
    with (
        LatestSubscriber(local, KEYS.joint_state, wake=True) as states,
        FifoSubscriber(local, KEYS.obstacles_wildcard, notify=states.wake) as obstacles,
    ):
        timer = threading.Timer(0.05, lambda: local.put(KEYS.obstacle_source("cam"), b"o"))
        timer.start()
        try:
            polled = states.recv(2.0)
        finally:
            timer.join()
        assert polled.sample is None and polled.woken
        assert [r.payload for r in obstacles.drain()] == [b"o"], "taken before the wake"


def test_woken_subscriber_needs_a_concrete_key(local: zenoh.Session) -> None:
    with pytest.raises(ValueError, match="wildcards"):
        LatestSubscriber(local, KEYS.obstacles_wildcard, wake=True)
    assert not _wake_threads()


@pytest.mark.parametrize("wake", [False, True])
def test_subscriber_after_its_session_closed(open_zenoh: OpenZenoh, wake: bool) -> None:
    session = open_zenoh(SessionConfig().to_zenoh_config())
    sub = LatestSubscriber(session, KEYS.joint_state, wake=wake)
    assert len(_wake_threads()) == int(wake)
    session.close()
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):  # the ring is gone, in either mode
        sub.recv(0.5)
    assert time.monotonic() - t0 < 0.1
    sub.close()
    assert not _wake_threads()


def test_fifo_subscriber_gets_every_source_in_order(local: zenoh.Session) -> None:
    with FifoSubscriber(local, KEYS.obstacles_wildcard) as sub:
        msgs = {}
        for i, key in enumerate(
            [KEYS.obstacles, KEYS.obstacle_source("cam"), KEYS.obstacle_source("lidar")] * 2
        ):
            msgs[key] = m.Obstacles.new(stamp=float(i), frame="base", obstacles=[])
            local.put(key, m.encode(msgs[key]))
        local.put(KEYS.source_control("cam"), b'{"enable":false}')
        got = sub.drain()
        assert [r.key for r in got[:6]] == [
            KEYS.obstacles, KEYS.obstacle_source("cam"), KEYS.obstacle_source("lidar")
        ] * 2  # fmt: skip
        assert got[6].key == KEYS.source_control("cam"), "** also matches control keys"
        sources = []
        for r in got:
            try:
                sources.append(KEYS.source_of(r.key))
            except ValueError:
                sources.append("(not obstacles)")
        assert sources == [None, "cam", "lidar"] * 2 + ["(not obstacles)"]
        assert [m.decode_obstacles(r.payload).stamp for r in got[:6]] == [0, 1, 2, 3, 4, 5]
        assert sub.drain() == [] and sub.recv(0.01) is None


def test_fifo_subscriber_overflow_keeps_the_newest(local: zenoh.Session) -> None:
    with FifoSubscriber(local, KEYS.servo, capacity=8) as sub:
        for i in range(20):
            local.put(KEYS.servo, str(i).encode())
        got = sub.drain()
        assert [r.payload for r in got] == [str(i).encode() for i in range(12, 20)]
        assert sub.saturations == 1
        local.put(KEYS.servo, b"a")
        local.put(KEYS.servo, b"b")
        assert [r.payload for r in sub.drain(limit=1)] == [b"a"]
        received = sub.recv(0.1)
        assert received is not None and received.payload == b"b"


def test_closed_subscriber_receives_nothing(local: zenoh.Session) -> None:
    sub = LatestSubscriber(local, KEYS.telemetry)
    sub.close()
    sub.close()
    other = LatestSubscriber(local, KEYS.telemetry)
    local.put(KEYS.telemetry, b"x")
    assert other.poll().sample is not None
    other.close()


def test_liveliness_across_sessions(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = pair
    early = declare_alive(b, KEYS, "early")  # declared before the watcher: seen through history
    with Liveliness(a, KEYS) as watcher:
        assert watcher.wait("early", alive=True, timeout_s=1.5) is not None
        token = declare_alive(b, KEYS, "ui")
        assert watcher.wait("ui", alive=True, timeout_s=1.5) is not None
        assert set(watcher.alive) == {"early", "ui"}
        losses = []
        for i in range(10):
            t0 = time.monotonic()
            token.undeclare()
            gone = watcher.wait("ui", alive=False, timeout_s=1.0)
            assert gone is not None and not gone.alive
            losses.append(gone.arrival - t0)
            if i < 9:
                token = declare_alive(b, KEYS, "ui")
                assert watcher.wait("ui", alive=True, timeout_s=1.0) is not None
        losses.sort()
        print(f"token undeclared -> DELETE seen: median {losses[5] * 1e3:.2f} ms, max "
              f"{losses[-1] * 1e3:.2f} ms")  # fmt: skip
        assert losses[-1] < 0.1
        t0 = time.monotonic()
        b.close()
        gone = watcher.wait("early", alive=False, timeout_s=1.0)
        assert gone is not None
        print(f"peer session closed -> DELETE seen: {(gone.arrival - t0) * 1e3:.2f} ms")
        assert gone.arrival - t0 < 0.1 and watcher.alive == {}
        del early


def test_liveliness_ignores_foreign_keys(local: zenoh.Session) -> None:
    with Liveliness(local, KEYS) as watcher:
        token = local.liveliness().declare_token(KEYS.root + "/alive/x")
        assert _until(lambda: bool(watcher.poll()) or "x" in watcher.alive)
        assert "x" in watcher.alive and watcher.ignored == 0
        token.undeclare()


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_rate_limited_log(caplog: pytest.LogCaptureFixture) -> None:
    clock = _Clock()
    limiter = RateLimitedLog(logging.getLogger("veer.test"), period_s=5.0, clock=clock)
    with caplog.at_level(logging.WARNING, logger="veer.test"):
        assert limiter.log("stale", "joint state stale for %.1f ms", 12.0)
        clock.t += 1.0
        assert not limiter.log("stale", "joint state stale for %.1f ms", 13.0)
        assert not limiter.log("stale", "joint state stale for %.1f ms", 14.0)
        assert limiter.suppressed("stale") == 2
        assert limiter.log("bad", "rejected message")  # another reason is not held back
        clock.t += 4.5
        assert limiter.log("stale", "joint state stale for %.1f ms", 15.0)
        assert limiter.suppressed("stale") == 0
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        "joint state stale for 12.0 ms",
        "rejected message",
        "joint state stale for 15.0 ms (2 more since 5.5 s ago)",
    ]
    with pytest.raises(ValueError):
        RateLimitedLog(logging.getLogger("x"), period_s=-1.0)
