"""``veer ur-rtde``: the bridge's decisions on a fake arm, and the node over a real session."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from transport import messages as m
from transport.channels import LatestSubscriber, Liveliness
from transport.keys import Keys
from transport.nodes.ur_rtde_node import NODE_NAME, BridgeParams, UrBridge
from transport.session import SessionConfig
from transport.ur_driver import DriverError, FakeUrDriver, safety_status_of

WORKTREE = Path(__file__).resolve().parents[2]
KEYS = Keys(name="urt")


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def command(dq: list[float], seq: int = 0) -> bytes:
    return m.encode(
        m.JointCommand.new(seq=seq, dq=dq, mode="full", law="dls", state_stamp=time.time())
    )


@pytest.fixture
def rig() -> tuple[UrBridge, FakeUrDriver, Clock]:
    clock = Clock()
    driver = FakeUrDriver(period_s=0.002, clock=clock, sleep=lambda s: None)
    bridge = UrBridge(driver, BridgeParams(period_s=0.002, command_timeout_s=0.05))
    return bridge, driver, clock


def period(
    bridge: UrBridge, clock: Clock, payload: bytes | None = None
) -> tuple[m.JointState, str]:
    """One node period at the fake clock's time, then advance it by 2 ms."""
    state = bridge.read_state()
    if payload is not None:
        bridge.offer(payload, clock.t)
    action = bridge.step(clock.t)
    clock.t += 0.002
    return state, action


def test_the_newest_command_is_applied_through_speed_j(rig) -> None:
    bridge, driver, clock = rig
    dq = [0.2, -0.1, 0.0, 0.0, 0.0, 0.05]
    for _ in range(200):  # 0.4 s at 500 Hz, a command every period
        state, action = period(bridge, clock, command(dq))
        assert action == "speed"
    assert driver.calls[-1] == ("speed_j", dq)
    assert state.status == "ok"
    assert state.dq == pytest.approx(dq, abs=1e-9)  # ramped at 1.4 rad/s² in < 0.15 s
    assert state.q[0] == pytest.approx(0.2 * 0.4, abs=0.02)
    assert not any(name == "speed_stop" for name, _ in driver.calls)


def test_no_command_for_the_timeout_stops_once(rig) -> None:
    bridge, driver, clock = rig
    period(bridge, clock, command([0.1] * 6))
    actions = [period(bridge, clock)[1] for _ in range(40)]  # 80 ms without commands
    # held for 50 ms (25 periods after the one that brought it), then one stop, then idle
    assert actions[:24] == ["speed"] * 24
    assert actions[25] == "stop"
    assert set(actions[26:]) == {"idle"}
    assert [c for c in driver.calls if c[0] == "speed_stop"] == [("speed_stop", None)]
    assert bridge.stops == {"timeout": 1}
    for _ in range(30):
        state, _ = period(bridge, clock)
    assert state.dq == [0.0] * 6  # decelerated to rest


def test_refused_commands_stop_the_arm_and_are_not_applied(rig) -> None:
    bridge, driver, clock = rig
    period(bridge, clock, command([0.1] * 6))
    _, action = period(bridge, clock, command([4.0] + [0.0] * 5))  # faster than pi rad/s
    assert action == "idle"
    assert driver.calls[-1] == ("speed_stop", None)
    period(bridge, clock, command([0.1] * 5))  # 5 joints
    period(bridge, clock, b"{not json")
    assert bridge.rejected == {"too_fast": 1, "invalid dq": 1, "invalid payload": 1}
    assert all(c[1] != [4.0, 0.0, 0.0, 0.0, 0.0, 0.0] for c in driver.calls)
    assert bridge.stops == {"rejected": 1}  # stopped once: it was not moving afterwards


def test_a_robot_stop_is_reported_and_drops_the_command(rig) -> None:
    bridge, driver, clock = rig
    period(bridge, clock, command([0.1] * 6))
    driver.status = "protective_stop"
    state, action = period(bridge, clock)
    assert state.status == "protective_stop" and action == "stop"
    assert driver.calls[-1] == ("speed_stop", None)
    driver.status = "ok"
    state, action = period(bridge, clock)
    assert state.status == "ok" and action == "idle"  # the old command is not resumed
    state, action = period(bridge, clock, command([0.1] * 6))
    assert action == "speed"


def test_speed_j_refused_by_the_robot_stops(rig) -> None:
    bridge, driver, clock = rig

    def refuse(qd, accel, time_s):
        raise DriverError("speed_j", list(qd), "refused by the robot")

    driver.speed_j = refuse  # type: ignore[method-assign]
    _, action = period(bridge, clock, command([0.1] * 6))
    assert action == "stop" and bridge.stops == {"refused": 1}
    assert period(bridge, clock)[1] == "idle"


def test_safety_modes_map_onto_the_joint_state_status() -> None:
    assert [safety_status_of(k) for k in (1, 2, 3, 5, 6, 7, 9, 0, 99)] == [
        "ok",
        "ok",
        "protective_stop",
        "protective_stop",
        "emergency_stop",
        "emergency_stop",
        "protective_stop",
        "protective_stop",
        "protective_stop",
    ]
    with pytest.raises(ValueError, match="command_timeout_s"):
        BridgeParams(command_timeout_s=0.0)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def node() -> Iterator[tuple[subprocess.Popen, int]]:
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "transport.nodes.ur_rtde_node",
            "--fake",
            "--rate",
            "250",
            "--name",
            KEYS.name,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--duration",
            "30",
        ],
        env=dict(os.environ, PYTHONPATH=str(WORKTREE)),
        cwd=WORKTREE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        yield proc, port
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def test_node_over_zenoh_follows_commands_and_stops_without_them(node) -> None:
    proc, port = node
    session = zenoh.open(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",)).to_zenoh_config())
    try:
        with Liveliness(session, KEYS) as live, LatestSubscriber(session, KEYS.joint_state) as sub:
            assert live.wait(NODE_NAME, True, 10.0) is not None
            dq = [0.3, 0.0, 0.0, 0.0, 0.0, -0.3]
            end = time.monotonic() + 0.5
            seq = 0
            while time.monotonic() < end:  # commands at about 200 Hz for 0.5 s
                session.put(KEYS.joint_command, command(dq, seq))
                seq += 1
                time.sleep(0.005)
            moving = m.decode_joint_state(sub.recv(1.0).sample.payload)
            assert moving.dq == pytest.approx(dq, abs=1e-6)
            assert moving.q[0] > 0.05 and moving.q[5] < -0.05
            time.sleep(0.2)  # > command timeout + deceleration from 0.3 rad/s at 10 rad/s²
            sub.poll()
            still = m.decode_joint_state(sub.recv(1.0).sample.payload)
            assert still.dq == [0.0] * 6
            assert still.status == "ok"
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(10) == 0
            assert live.wait(NODE_NAME, False, 5.0) is not None
    finally:
        session.close()
    assert b"timeout" in proc.stderr.read()  # the stop was logged with its reason
