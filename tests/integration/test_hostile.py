"""Hostile payloads against the running controller process (real zenoh on loopback).

Hypothesis generates payloads the controller must refuse (``tests/junk_payloads.py``) on
every key it reads: ``joint_state``, ``obstacles``, ``obstacles/<source>`` (the live source
and a new one), ``servo``, and the payloads of ``config`` and ``goal`` queries. The test plays
the robot (a kinematic plant integrating the commands, paused while junk goes out on
``joint_state`` so that each junk state is the newest when the controller polls). Every
payload is accounted for in telemetry: ``rejected_messages`` grows by the number that fail to
decode (a junk joint state that a newer junk one superseded before the controller polled is
counted in ``skipped_states`` instead, and never taken); every junk query gets a refusal.
Afterwards the controller still answers a config query and still commands the arm."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from junk_payloads import hostile, refused
from netharness import Collector, Hub, Procs, wait_for

from controller.sim.plant import KinematicPlant
from controller.sim.scenario import load_scenario
from transport.channels import LatestSubscriber
from transport.keys import Keys
from transport.messages import JointState, decode_joint_command, decode_reply, encode

KEYS = Keys("arm")
SCENARIO = "paper-test1"
N = 6
STATE_RATE_HZ = 250.0
#: Pause between two junk payloads on a published key, s (joint_state: each one the newest).
STATE_GAP_S = 0.003
PUT_GAP_S = 0.001
OBSTACLE_KEYS = (KEYS.obstacle_source("scripted"), KEYS.obstacles, KEYS.obstacle_source("evil"))
TOTALS: dict[str, int] = {}


class Robot:
    """Publishes joint states at STATE_RATE_HZ from a plant that integrates the commands."""

    def __init__(self, session) -> None:
        sc = load_scenario(SCENARIO)
        from robots import load_robot

        r = load_robot(sc.robot, tool=sc.tool)
        self.plant = KinematicPlant(sc.q_start_rad, r.q_min_rad, r.q_max_rad)
        self.pub = session.declare_publisher(KEYS.joint_state)
        self.cmds = LatestSubscriber(session, KEYS.joint_command)
        self.running = threading.Event()
        self.running.set()
        self.done = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        period = 1.0 / STATE_RATE_HZ
        dq = np.zeros(N)
        while not self.done.is_set():
            polled = self.cmds.poll()
            if polled.sample is not None:
                dq = np.asarray(decode_joint_command(polled.sample.payload, n=N).dq)
            if self.running.is_set():
                self.plant.step(dq, period)
                msg = JointState.new(q=self.plant.measure().tolist(), dq=dq.tolist())
                self.pub.put(encode(msg))
                self.sent += 1
            time.sleep(period)

    def close(self) -> None:
        self.done.set()
        self.thread.join(timeout=5.0)
        self.pub.undeclare()
        self.cmds.close()


@pytest.fixture(scope="module")
def system(module_hub: Hub, module_procs: Procs) -> Iterator[tuple[Hub, Robot, Collector, dict]]:
    args = module_hub.client_args()
    module_procs.start(
        "controller", "controller", "--robot", "ur5", "--scenario", SCENARIO, "--enable", *args
    )
    module_procs.start("obstacles", "obstacles", "--scenario", SCENARIO, *args)
    tel = Collector(module_hub.session, KEYS.telemetry)
    robot = Robot(module_hub.session)
    pubs: dict = {}
    try:
        wait_for(
            lambda: (t := tel.latest) is not None and t.supervisor == "OK",
            60.0,
            "a ticking controller with its obstacle source",
            module_procs.alive,
        )
        keys = (KEYS.joint_state, KEYS.servo, *OBSTACLE_KEYS)
        # Blocking: with zenoh's default (drop), a payload over its 64 KiB batch (the
        # oversize junk, sent in fragments) was dropped at this end when the link was busy,
        # before the controller could count it (1 run in ~5).
        block = zenoh.CongestionControl.BLOCK
        pubs = {k: module_hub.session.declare_publisher(k, congestion_control=block) for k in keys}
        yield module_hub, robot, tel, pubs
    finally:
        for pub in pubs.values():
            pub.undeclare()
        robot.close()
        tel.close()


def _counters(tel: Collector) -> dict[str, int]:
    return dict(tel.latest.counters)


def _query(hub: Hub, key: str, payload: bytes):
    replies = list(hub.session.get(key, payload=payload, timeout=10.0))
    assert len(replies) == 1, key
    return decode_reply(replies[0].ok.payload.to_bytes())


@settings(
    max_examples=200,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(data=st.data())
def test_hostile_payloads_are_refused_and_counted(system, data) -> None:
    hub, robot, tel, pubs = system
    draw = data.draw
    states = draw(st.lists(hostile("joint_state", N), min_size=2, max_size=4), label="js")
    obstacles = draw(
        st.lists(
            st.tuples(st.sampled_from(OBSTACLE_KEYS), hostile("obstacles", N)),
            min_size=4,
            max_size=6,
        ),
        label="obstacles",
    )
    servos = draw(st.lists(hostile("servo", N), min_size=2, max_size=4), label="servo")
    configs = draw(st.lists(hostile("config", N), min_size=2, max_size=3), label="config")
    goals = draw(st.lists(hostile("goal", N), min_size=2, max_size=3), label="goal")
    if robot.running.is_set():
        robot.running.clear()  # until the next test: the controller idles (STALE_STATE)
        time.sleep(0.08)  # states in flight are ticked
    tel.clear()
    base = wait_for(lambda: tel.latest, 2.0, "idle telemetry").counters
    for payload in states:
        pubs[KEYS.joint_state].put(payload)
        time.sleep(STATE_GAP_S)
    for key, payload in obstacles:
        pubs[key].put(payload)
        time.sleep(PUT_GAP_S)
    for payload in servos:
        pubs[KEYS.servo].put(payload)
        time.sleep(PUT_GAP_S)
    counted_queries = 0
    for kind, payloads in (("config", configs), ("goal", goals)):
        key = KEYS.config if kind == "config" else KEYS.goal
        for payload in payloads:
            reply = _query(hub, key, payload)
            assert not reply.ok and reply.message, (kind, payload[:200], reply)
            counted_queries += refused(kind, payload, N) == "decode"
    expected = len(states) + len(obstacles) + len(servos) + counted_queries

    def accounted():
        c = _counters(tel)
        rejected = c["rejected_messages"] - base["rejected_messages"]
        skipped = c["skipped_states"] - base["skipped_states"]
        return rejected + skipped == expected and (rejected, skipped)

    try:
        rejected, skipped = wait_for(accounted, 5.0, f"{expected} payloads accounted for")
    except AssertionError as timeout:
        c = _counters(tel)
        sizes = [len(p) for p in (*states, *(p for _, p in obstacles), *servos)]
        deltas = {k: c[k] - base[k] for k in ("rejected_messages", "skipped_states")}
        raise AssertionError(f"{timeout}: counted {deltas}, payload sizes {sizes}") from None
    time.sleep(0.03)
    assert accounted() == (rejected, skipped)  # and no more
    assert skipped <= len(states) - 1  # each skipped junk state was superseded by junk
    for name, value in (("rejected", rejected), ("skipped", skipped)):
        TOTALS[name] = TOTALS.get(name, 0) + value
    sent = len(states) + len(obstacles) + len(servos) + len(configs) + len(goals)
    TOTALS["sent"] = TOTALS.get("sent", 0) + sent
    TOTALS["examples"] = TOTALS.get("examples", 0) + 1


def test_still_answers_and_commands_after_the_hostile_payloads(system, module_procs: Procs) -> None:
    hub, robot, tel, _ = system
    print(f"\nhostile payloads: {TOTALS}")
    assert TOTALS.get("sent", 0) >= 2000  # the test above ran (and sent thousands)
    module_procs.alive()
    robot.running.set()
    reply = hub.query(KEYS.config)
    assert reply.ok and reply.data["enabled"] is True and reply.data["sources"] == ["scripted"]
    cmds = Collector(hub.session, KEYS.joint_command, kind="command")
    try:
        time.sleep(1.0)
        cmds.update()
        assert len(cmds.items) > 0.5 * STATE_RATE_HZ
        assert all(np.isfinite(c.dq).all() for c in cmds.items)
    finally:
        cmds.close()
    t = tel.latest
    assert t.supervisor in ("OK", "STALE_STATE", "STALE_OBSTACLES")
    assert max(abs(x) for x in t.dq) < 10.0
