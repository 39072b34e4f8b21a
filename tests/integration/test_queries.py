"""The controller's queryables and servo over the network: config (valid and refused), goal
(replans and gets there; out of reach refused before any motion), servo (tool velocity as
commanded, halt after the timeout). One sim + controller + obstacle source for the module."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from netharness import Collector, Hub, Procs, wait_for

from transport.keys import Keys
from transport.messages import Servo, encode

KEYS = Keys("arm")
SCENARIO_TOML = """
name = "net-short"
description = "UR5, short line, no scripted obstacle"
robot = "ur5"
duration_s = 5.0
[start]
q_deg = [0, -90, 90, -90, -90, 0]
[goal]
offset_m = [0.0, 0.1, 0.0]
[reference]
v_max_m_s = 0.1
a_max_m_s2 = 0.3
[[static_obstacles]]
center_m = [-0.2, 0.3, 0.1]
radius_m = 0.05
influence_radius_m = 0.12
"""
START_M = np.array([-0.4869, -0.10915, 0.431859])  # tool at q_deg above


@pytest.fixture(scope="module")
def system(module_hub: Hub, module_procs: Procs, tmp_path_factory) -> Iterator[Hub]:
    path = tmp_path_factory.mktemp("scenario") / "net-short.toml"
    path.write_text(SCENARIO_TOML)
    args = module_hub.client_args()
    module_procs.start("sim", "sim", "--robot", "ur5", "--scenario", str(path), *args)
    module_procs.start("controller", "controller", "--robot", "ur5", "--scenario", str(path), *args)
    module_procs.start("obstacles", "obstacles", "--scenario", str(path), *args)
    tel = Collector(module_hub.session, KEYS.telemetry)
    try:
        wait_for(
            lambda: (t := tel.latest) is not None and t.supervisor == "DISABLED",
            30.0,
            "a ticking, disabled controller with an obstacle source",
            module_procs.alive,
        )
    finally:
        tel.close()
    yield module_hub


@pytest.fixture
def tel(system: Hub) -> Iterator[Collector]:
    c = Collector(system.session, KEYS.telemetry)
    yield c
    c.close()


def test_config_read_and_refusals_change_nothing(system: Hub) -> None:
    before = system.query(KEYS.config)
    assert before.ok and before.data["mode"] == "full" and before.data["enabled"] is False
    for bad, field in (
        ({"k_e": -1}, "k_e"),
        ({"law": "foo"}, "law"),
        ({"k_e": 3.0, "law": "foo"}, "law"),
        ({"d_safe_m": 0.5}, "d_safe_m"),
        ({"enabled": "yes"}, "enabled"),
        ({"scenario": "paper-test5"}, "scenario"),  # the iiwa's
    ):
        reply = system.query(KEYS.config, bad)
        assert not reply.ok, bad
        assert reply.error is not None and reply.error.field == field, (bad, reply)
        assert reply.message
    after = system.query(KEYS.config)
    assert after.data == before.data


def test_mode_change_shows_in_telemetry(system: Hub, tel: Collector) -> None:
    reply = system.query(KEYS.config, {"mode": "reduced", "k_e": 4.0})
    assert reply.ok and reply.data["mode"] == "reduced" and reply.data["k_e"] == 4.0
    wait_for(lambda: (t := tel.latest) is not None and t.mode == "reduced", 2.0, "reduced")
    reply = system.query(KEYS.config, {"mode": "full"})
    assert reply.ok and reply.data["mode"] == "full" and reply.data["k_e"] == 4.0
    wait_for(lambda: (t := tel.latest) is not None and t.mode == "full", 2.0, "full")


def test_goal_replans_and_the_robot_gets_there(system: Hub, tel: Collector) -> None:
    assert system.query(KEYS.config, {"enabled": True}).ok
    goal = START_M + np.array([0.05, 0.1, -0.05])
    reply = system.query(KEYS.goal, {"version": 1, "stamp": time.time(), "position": list(goal)})
    assert reply.ok, reply
    assert reply.data["length_m"] == pytest.approx(np.linalg.norm([0.05, 0.1, -0.05]), rel=0.2)
    duration = reply.data["duration_s"]
    assert duration > 0.5
    t = wait_for(
        lambda: (
            (t := tel.latest) is not None
            and np.linalg.norm(np.asarray(t.tool_pose[:3]) - goal) < 0.005
            and t
        ),
        duration + 5.0,
        "the tool at the goal",
    )
    assert t.supervisor == "OK"


def test_goal_out_of_reach_refused_before_any_motion(system: Hub, tel: Collector) -> None:
    def settled():
        tel.update()
        last = tel.items[-25:]
        ok = len(last) == 25 and all(
            t.supervisor == "OK" and np.abs(t.dq).max() < 1e-5 for t in last
        )
        return ok and last[-1]

    q0 = np.asarray(wait_for(settled, 10.0, "the arm at rest at the goal").q)
    for position, words in (
        ([2.0, 0.0, 0.5], "within"),
        ([-0.2, 0.3, 0.12], "static obstacle"),
    ):
        reply = system.query(KEYS.goal, {"version": 1, "stamp": time.time(), "position": position})
        assert not reply.ok
        assert reply.error.field == "position"
        assert words in reply.error.valid
    time.sleep(0.3)
    tel.clear()
    t = tel.latest_after(0.2)
    assert np.abs(np.asarray(t.q) - q0).max() < 1e-4
    assert np.abs(t.dq).max() < 1e-4  # a new plan would reach ~0.1 rad/s within 0.5 s


def _servo(
    system: Hub, linear, angular, seconds: float, rate_hz: float = 100.0
) -> tuple[float, float]:
    """Publish one twist for ``seconds``; (time.time() of the last message, longest gap s)."""
    pub = system.session.declare_publisher(KEYS.servo)
    lin, ang = [float(x) for x in linear], [float(x) for x in angular]
    try:
        end = time.monotonic() + seconds
        sent = [time.time()]
        while time.monotonic() < end:
            pub.put(encode(Servo.new(frame="base", linear=lin, angular=ang)))
            sent.append(time.time())
            time.sleep(1.0 / rate_hz)
        return sent[-1], float(np.diff(sent).max())
    finally:
        pub.undeclare()


def test_servo_moves_the_tool_at_the_commanded_velocity_then_halts(
    system: Hub, tel: Collector
) -> None:
    v_cmd = np.array([0.0, 0.04, 0.0])
    # A run in which the machine starved a process (a stale state or obstacle stops the arm,
    # as it should; a servo gap past the timeout halts the reference) measures nothing about
    # the servo: try again, at most three times.
    for _attempt in range(3):
        v_cmd = -v_cmd  # back and forth, so the arm stays in its workspace
        tel.clear()
        t_last, gap = _servo(system, v_cmd, [0.0, 0.0, 0.0], 2.0)
        time.sleep(1.5)
        tel.update()
        stamps = np.array([t.stamp for t in tel.items])
        pos = np.array([t.tool_pose[:3] for t in tel.items])
        t_first = stamps[0]
        steady = (stamps > t_first + 0.8) & (stamps < t_last - 0.1)
        if gap < 0.05 and all(t.supervisor == "OK" for t in tel.items):
            break
        print(f"\nservo attempt {_attempt}: publisher gap {gap * 1e3:.0f} ms or a stale state")
    assert steady.sum() > 100
    v = np.polyfit(stamps[steady] - t_first, pos[steady], 1)[0]
    print(f"\nservo: commanded {v_cmd} m/s, measured {np.round(v, 4)} m/s")
    assert np.linalg.norm(v - v_cmd) < 0.1 * np.linalg.norm(v_cmd)
    # After the last message: the reference halts (100 ms timeout, then a ramp down) and holds.
    at_stop = pos[np.searchsorted(stamps, t_last)]
    after = stamps > t_last + 0.6
    assert after.sum() > 100
    v_after = np.polyfit(stamps[after] - t_first, pos[after], 1)[0]
    assert np.linalg.norm(v_after) < 0.05 * np.linalg.norm(v_cmd)  # halted (tracking settles)
    assert np.abs(pos[after] - pos[after][0]).max() < 0.002
    overshoot = np.linalg.norm(pos[after][0] - at_stop)
    assert overshoot < 0.04 * (0.1 + 0.2) + 0.005  # v·(timeout + ramp) plus tracking lag


def test_servo_angular_part_ignored_in_reduced_mode(system: Hub, tel: Collector) -> None:
    assert system.query(KEYS.config, {"mode": "reduced"}).ok
    tel.clear()
    _servo(system, [0.0, 0.0, 0.0], [0.0, 0.0, 0.3], 0.3)
    time.sleep(0.1)
    tel.update()
    assert any(t.servo_angular_ignored for t in tel.items if t.mode == "reduced")
    assert system.query(KEYS.config, {"mode": "full"}).ok
