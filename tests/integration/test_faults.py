"""Faults of a running system (sim + controller + obstacle source, separate processes, real
zenoh on loopback): the obstacle stream stops (SIGSTOP) → the commands decelerate to zero
within the acceleration limit, STALE_OBSTACLES, and motion resumes on SIGCONT; the joint
states stop → no command, STALE_STATE; the source is SIGKILLed → its liveliness loss stops the
arm at once (timed against a 1 s obstacle timeout), and a restarted source lets it move
again; the controller is SIGKILLed → the sim's watchdog stops the arm within its command
timeout plus the deceleration (docs/architecture.md §7)."""

from __future__ import annotations

import itertools
import os
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh
from netharness import Collector, Hub, Procs, wait_for

from robots import load_robot
from transport.channels import FifoSubscriber, Received
from transport.keys import Keys
from transport.messages import decode_joint_state

KEYS = Keys("arm")
SCENARIO_TOML = """
name = "net-faults"
description = "UR5, 0.2 m tool line back and forth, an obstacle source with nothing in it"
robot = "ur5"
duration_s = 5.0
[start]
q_deg = [0, -90, 90, -90, -90, 0]
[goal]
offset_m = [0.0, 0.2, 0.0]
[reference]
v_max_m_s = 0.15
a_max_m_s2 = 0.6
t_hold_s = 0.2
"""
DT_S = 0.002  # the controller's tick period (the scenario's dt), s
COMMAND_TIMEOUT_S = 0.05  # the sim's watchdog (its default)
MOVING_RAD_S = 0.02
OBSTACLE_RATE_HZ = 120.0  # the obstacle source's default rate
TOL = 1e-9


@pytest.fixture(scope="module")
def scenario_path(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("scenario") / "net-faults.toml"
    path.write_text(SCENARIO_TOML)
    return str(path)


def _start(procs: Procs, hub: Hub, name: str, scenario: str) -> None:
    args = hub.client_args()
    if name == "sim":
        procs.start("sim", "sim", "--robot", "ur5", "--scenario", scenario, *args)
    elif name == "controller":
        procs.start(
            "controller", "controller", "--robot", "ur5", "--scenario", scenario, "--enable", *args
        )
    else:
        procs.start("obstacles", "obstacles", "--scenario", scenario, *args)


@pytest.fixture(scope="module")
def system(module_hub: Hub, module_procs: Procs, scenario_path: str) -> Iterator[Hub]:
    for name in ("sim", "controller", "obstacles"):
        _start(module_procs, module_hub, name, scenario_path)
    yield module_hub


@pytest.fixture
def running(system: Hub, module_procs: Procs, scenario_path: str) -> Iterator[Hub]:
    """The system with every process alive (restarted if a test killed it) and moving."""
    for name in ("sim", "controller", "obstacles"):
        proc = module_procs.procs[name]
        if proc.poll() is not None:
            _start(module_procs, system, name, scenario_path)
    tel = Collector(system.session, KEYS.telemetry)
    try:
        _wait_moving(tel, 60.0, module_procs)
    finally:
        tel.close()
    yield system


def _wait_moving(tel: Collector, timeout_s: float, procs: Procs):
    def moving():
        t = tel.latest
        return t is not None and t.supervisor == "OK" and max(map(abs, t.dq)) > MOVING_RAD_S and t

    return wait_for(moving, timeout_s, "the arm moving under an OK supervisor", procs.alive)


def _signal(procs: Procs, name: str, sig: int) -> float:
    """Send ``sig`` to the group of ``name``; the time.time() just before."""
    t = time.time()
    os.killpg(procs.procs[name].pid, sig)
    return t


def _check_decelerations(cmds: list, a_max: np.ndarray) -> int:
    """Every pair of consecutive commands (by seq) within the acceleration limit; the pairs."""
    pairs = 0
    for a, b in itertools.pairwise(cmds):
        if b.seq != a.seq + 1:
            continue
        step = np.abs(np.asarray(b.dq) - np.asarray(a.dq))
        assert np.all(step <= a_max * DT_S + TOL), (a.seq, step, a_max * DT_S)
        pairs += 1
    return pairs


def test_obstacle_stream_stops_then_resumes(running: Hub, module_procs: Procs) -> None:
    a_max = load_robot("ur5").ddq_max_rad_s2
    tel = Collector(running.session, KEYS.telemetry)
    cmds = Collector(running.session, KEYS.joint_command, kind="command")
    try:
        _wait_moving(tel, 10.0, module_procs)
        cmds.clear()
        tel.clear()
        t_stop = _signal(module_procs, "obstacles", signal.SIGSTOP)
        try:
            stale = wait_for(
                lambda: next((t for t in tel.update() if t.supervisor == "STALE_OBSTACLES"), None),
                3.0,
                "STALE_OBSTACLES",
            )

            def stopped():
                cmds.update()
                tail = cmds.items[-20:]
                return len(tail) == 20 and all(not any(c.dq) for c in tail)

            wait_for(stopped, 3.0, "20 zero commands in a row")
            t_zero = next(c.stamp for c in cmds.items if c.stamp > stale.stamp and not any(c.dq))
            peak = max(max(map(abs, c.dq)) for c in cmds.items if c.stamp <= stale.stamp)
            pairs = _check_decelerations(cmds.items, a_max)
            # The window holds the commands of the timeout before STALE_OBSTACLES (~20 at
            # 500 Hz), the deceleration and the 20 zeros: over 40 consecutive pairs, fewer
            # when a loaded machine skips states (one full-suite run had exactly 50).
            assert pairs > 30
            print(
                f"\nobstacles stopped: STALE_OBSTACLES after {(stale.stamp - t_stop) * 1e3:.0f}"
                f" ms, zero command {(t_zero - stale.stamp) * 1e3:.0f} ms later (from "
                f"{peak:.3f} rad/s; {pairs} command pairs within ddq_max*dt)"
            )
            assert peak > MOVING_RAD_S  # it was moving when the data went stale
            # Not before the timeout after the last message, sent up to one period before.
            assert stale.stamp - t_stop >= 0.05 - 1.0 / OBSTACLE_RATE_HZ - 0.002
            cmds.clear()
        finally:
            _signal(module_procs, "obstacles", signal.SIGCONT)
        _wait_moving(tel, 10.0, module_procs)
        cmds.update()
        _check_decelerations(cmds.items, a_max)  # the restart is within the limit too
    finally:
        tel.close()
        cmds.close()


def test_joint_states_stop_no_command_stale_state(running: Hub, module_procs: Procs) -> None:
    tel = Collector(running.session, KEYS.telemetry)
    cmds = Collector(running.session, KEYS.joint_command, kind="command")
    try:
        t_stop = _signal(module_procs, "sim", signal.SIGSTOP)
        try:
            stale = wait_for(
                lambda: next((t for t in tel.update() if t.supervisor == "STALE_STATE"), None),
                3.0,
                "STALE_STATE",
            )
            time.sleep(0.1)  # commands already in flight arrive
            cmds.update()
            before = len(cmds.items)
            tel.clear()
            time.sleep(0.6)
            cmds.update()
            tel.update()
            assert len(cmds.items) == before  # no new command without a state
            assert len(tel.items) >= 15  # idle telemetry at about 50 Hz ...
            assert all(t.supervisor == "STALE_STATE" for t in tel.items)  # ... saying so
            assert all(not any(t.dq) for t in tel.items)
            print(f"\nsim stopped: STALE_STATE after {(stale.stamp - t_stop) * 1e3:.0f} ms")
        finally:
            _signal(module_procs, "sim", signal.SIGCONT)
        wait_for(lambda: cmds.update(), 5.0, "commands again once the states return")
        _wait_moving(tel, 10.0, module_procs)
    finally:
        tel.close()
        cmds.close()


def test_source_killed_liveliness_stops_at_once(
    running: Hub, module_procs: Procs, scenario_path: str
) -> None:
    # With a 1 s obstacle timeout, only the source's liveliness loss can stop it within 100 ms.
    # Two parts: the killed process's teardown (the kernel closes its socket only after
    # unmapping its memory; the hub's zenoh then drops the token at once, seen here by a
    # liveliness callback on the hub), then the controller (the DELETE routed to it, taken
    # out with the next joint state, the tick that reports STALE_OBSTACLES).
    assert running.query(KEYS.config, {"obstacle_timeout_s": 1.0}).ok
    tel = Collector(running.session, KEYS.telemetry)
    gone: list[float] = []

    def on_token(sample) -> None:
        deleted = sample.kind == zenoh.SampleKind.DELETE
        if deleted and str(sample.key_expr) == KEYS.alive("scripted"):
            gone.append(time.time())

    watcher = running.session.liveliness().declare_subscriber(KEYS.alive_wildcard, on_token)
    try:
        _wait_moving(tel, 10.0, module_procs)
        tel.clear()
        t_kill = _signal(module_procs, "obstacles", signal.SIGKILL)
        stale = wait_for(
            lambda: next((t for t in tel.update() if t.supervisor == "STALE_OBSTACLES"), None),
            3.0,
            "STALE_OBSTACLES after the source's kill",
        )
        latency = stale.stamp - t_kill
        assert gone, "the hub never saw the source's token go"
        teardown = gone[0] - t_kill
        ok_between = [t for t in tel.items if t.stamp < stale.stamp]
        print(
            f"\nsource SIGKILLed: STALE_OBSTACLES in telemetry {latency * 1e3:.1f} ms later "
            f"(token gone at the hub after {teardown * 1e3:.1f} ms; {len(ok_between)} OK "
            "telemetry in between)"
        )
        # The controller's part: a few state periods at most, whatever the load.
        assert latency - teardown < 0.05, (latency, teardown)
        assert latency < 0.1, f"{latency * 1e3:.0f} ms, of which teardown {teardown * 1e3:.0f} ms"
        module_procs.procs["obstacles"].wait(timeout=5.0)
        _start(module_procs, running, "obstacles", scenario_path)
        _wait_moving(tel, 30.0, module_procs)  # a restarted source: it moves again
    finally:
        watcher.undeclare()
        tel.close()
        assert running.query(KEYS.config, {"obstacle_timeout_s": 0.05}).ok


def test_controller_killed_sim_stops_within_its_timeout(running: Hub, module_procs: Procs) -> None:
    a_max = load_robot("ur5").ddq_max_rad_s2
    states = FifoSubscriber(running.session, KEYS.joint_state, capacity=8192)
    period = 1.0 / 500.0  # the sim's default rate
    try:
        # Kill while the arm moves clearly (not while it slows down at a leg's end).
        recent: list[Received] = []
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            recent = states.drain() or recent
            if (
                recent
                and np.abs(decode_joint_state(recent[-1].payload).dq).max() > 2 * MOVING_RAD_S
            ):
                break
            time.sleep(0.01)
        t_kill = _signal(module_procs, "controller", signal.SIGKILL)
        time.sleep(1.0)
        msgs = [decode_joint_state(r.payload) for r in [*recent[-1:], *states.drain()]]
    finally:
        states.close()
    dq = np.array([m.dq for m in msgs])
    stamps = np.array([m.stamp for m in msgs])
    at_kill = np.abs(dq[stamps <= t_kill][-1])
    assert at_kill.max() > MOVING_RAD_S  # it was moving
    still = ~np.abs(dq).any(axis=1)
    last_moving = np.nonzero(~still)[0][-1]
    assert still[last_moving + 1 :].all() and last_moving + 1 < len(msgs)
    t_still = stamps[last_moving + 1]
    braking_s = float((at_kill / a_max).max())
    took = t_still - t_kill
    print(
        f"\ncontroller SIGKILLed: the sim's dq is zero {took * 1e3:.0f} ms later (from "
        f"{at_kill.max():.3f} rad/s: command timeout {COMMAND_TIMEOUT_S * 1e3:.0f} ms + braking "
        f"{braking_s * 1e3:.0f} ms)"
    )
    # Within the watchdog timeout, the braking at the acceleration limit and a few periods.
    assert took <= COMMAND_TIMEOUT_S + braking_s + 10 * period + 0.02
    after = stamps > t_kill
    steps = np.abs(np.diff(dq[after], axis=0))
    assert np.all(steps <= a_max * period * (1 + 1e-6) + TOL)  # the watchdog's braking
