"""The controller node's input path in lockstep, without zenoh: the node's own decode-and-hand
functions (``take_state``, ``take_obstacles``, ``take_servo`` of
``transport/nodes/controller_node.py``) feed :class:`controller.service.ControlService` one
valid stream of joint states and obstacles at fixed times, once clean and once with
hypothesis-generated hostile payloads interleaved on every key. Each hostile payload is refused
and counted, and the commands are bitwise identical with and without them."""

from __future__ import annotations

import concurrent.futures
import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from junk_payloads import hostile

from controller.service import ControlService
from controller.sim.motions import obstacles_at
from controller.sim.plant import KinematicPlant
from controller.sim.scenario import load_scenario
from transport.channels import RateLimitedLog
from transport.keys import Keys
from transport.messages import JointState, Obstacle, Obstacles, encode
from transport.nodes.controller_node import take_obstacles, take_servo, take_state

DT = 0.002
TICKS = 900  # 1.8 s: the hold, then the plan with the scripted hand closing in
T0 = 100.0
#: Script time of the hand at the first tick, s: it arrives in front of the tool by the end.
SCRIPT_OFFSET_S = 1.2
KEYS = Keys("arm")
SCENARIO = "paper-test1"
N = 6
#: Keys a hostile payload is sent on (key kind, key expression).
JUNK_KEYS = (
    ("joint_state", KEYS.joint_state),
    ("obstacles", KEYS.obstacle_source("scripted")),
    ("obstacles", KEYS.obstacles),
    ("obstacles", KEYS.obstacle_source("intruder")),
    ("servo", KEYS.servo),
)
RATELOG = RateLimitedLog(logging.getLogger("test.lockstep"), period_s=60.0)


def _obstacle_payload(sc, t: float) -> bytes:
    """The scripted hand of the scenario at script time ``t``, plus a far sphere."""
    obs = obstacles_at(sc.obstacles, t)
    items = [
        Obstacle(
            id=ob.id,
            position=obs.position_m[k].tolist(),
            radius=float(obs.radius_m[k]),
            velocity=obs.velocity_m_s[k].tolist(),
        )
        for k, ob in enumerate(sc.obstacles)
    ]
    items.append(Obstacle(id=7, position=[1.5, 1.5, 1.5], radius=0.1))
    return encode(Obstacles.new(frame="base", obstacles=items, stamp=t))


def _run(
    service: ControlService, junk: dict[int, list[tuple[str, str, bytes]]]
) -> tuple[np.ndarray, float]:
    """TICKS lockstep ticks; ``junk[i]`` is fed before tick i. (The commands (TICKS, n) rad/s,
    the least robot-obstacle distance m)."""
    sc = service.scenario
    r = service.robot
    plant = KinematicPlant(sc.q_start_rad, r.q_min_rad, r.q_max_rad)
    out = np.zeros((TICKS, N))
    least = np.inf
    for i in range(TICKS):
        now = T0 + i * DT
        for kind, key, payload in junk.get(i, ()):
            if kind == "joint_state":
                taken = take_state(service, payload, now, RATELOG) is not None
            elif kind == "obstacles":
                taken = take_obstacles(service, KEYS, key, payload, now, RATELOG)
            else:
                taken = take_servo(service, payload, now, RATELOG)
            if taken:
                raise AssertionError(f"{kind} payload taken: {payload[:200]!r}")
        if i % 4 == 0:  # obstacles at 125 Hz
            payload = _obstacle_payload(sc, SCRIPT_OFFSET_S + i * DT)
            key = KEYS.obstacle_source("scripted")
            if not take_obstacles(service, KEYS, key, payload, now, RATELOG):
                raise AssertionError("the valid obstacles were refused")
        state = encode(JointState.new(q=plant.measure().tolist(), dq=plant.dq.tolist(), stamp=now))
        taken_state = take_state(service, state, now, RATELOG)
        if taken_state is None:
            raise AssertionError(f"the valid state of tick {i} was refused")
        tick, stamp = taken_state
        if stamp != now:
            raise AssertionError(f"state stamp {stamp} came back as {now}")
        out[i] = tick.dq
        least = min(least, tick.output.min_dist_m)
        plant.step(tick.dq, DT)
    return out, least


def service_r0() -> float:
    """r0 of the scenario, m."""
    return load_scenario(SCENARIO).params.r0_m


class _InlineExecutor:
    """Runs each planning job at once on the calling thread.

    The service plans on its own thread and installs the plan at the next tick boundary, so
    whether the first plan is in place for tick 0 or only for tick 1 depends on thread
    scheduling (a 2 ms shift of the reference). Lockstep runs compared bitwise plan inline.
    """

    def submit(self, fn, *args, **kwargs) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()
        fut.set_result(fn(*args, **kwargs))
        return fut

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        pass


def _service() -> ControlService:
    service = ControlService("ur5", SCENARIO, enabled=True)
    service._executor.shutdown()
    service._executor = _InlineExecutor()
    return service


@pytest.fixture(scope="module")
def clean() -> tuple[np.ndarray, dict]:
    service = _service()
    try:
        dq, least = _run(service, {})
        return dq, dict(service.counters), least
    finally:
        service.close()


def test_clean_run_moves_and_meets_the_hand(clean) -> None:
    dq, counters, least = clean
    assert np.abs(dq).max() > 0.05  # the plan is followed
    peak = np.abs(dq).max()
    print(f"\nclean lockstep run: peak |dq| {peak:.3f} rad/s, least distance {least:.3f} m")
    assert least < service_r0()  # the hand is within the influence radius: repulsion acts
    assert counters["rejected_messages"] == 0
    assert counters["stale_periods"] == 0


@settings(
    max_examples=8,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(data=st.data())
def test_hostile_payloads_change_no_command(clean, data) -> None:
    dq_clean, counters_clean, _ = clean
    ticks = data.draw(st.lists(st.integers(0, TICKS - 1), min_size=40, max_size=80), label="ticks")
    junk: dict[int, list[tuple[str, str, bytes]]] = {}
    for i in ticks:
        kind, key = data.draw(st.sampled_from(JUNK_KEYS), label="key")
        junk.setdefault(i, []).append((kind, key, data.draw(hostile(kind, N), label=kind)))
    sent = sum(len(v) for v in junk.values())
    service = _service()
    try:
        dq, _ = _run(service, junk)
        counters = dict(service.counters)
    finally:
        service.close()
    assert counters["rejected_messages"] == sent
    assert np.array_equal(dq, dq_clean)  # bitwise
    assert {k: v for k, v in counters.items() if k != "rejected_messages"} == {
        k: v for k, v in counters_clean.items() if k != "rejected_messages"
    }
