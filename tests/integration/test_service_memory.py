"""The controller's per-tick path allocates no native memory it keeps (issue: +9 MB/min RSS at
1 kHz from ``pin.Quaternion(R)`` in telemetry, 80 B leaked per call with eigenpy 3.13).

In process, no zenoh: the node's own input path (``take_state``, ``take_obstacles``) and the
encoding of the command and the telemetry, as ``veer controller`` runs them per tick; glibc's
``mallinfo2`` (bytes in use in malloc's arenas) before and after a few thousand ticks.
"""

from __future__ import annotations

import logging

import numpy as np
import pinocchio as pin
import pytest

from controller.service import ControlService, quat_wxyz
from controller.sim.plant import KinematicPlant
from transport.channels import RateLimitedLog
from transport.keys import Keys
from transport.messages import JointCommand, JointState, Obstacle, Obstacles, Telemetry, encode
from transport.nodes._memtrace import mallinfo2
from transport.nodes.controller_node import take_obstacles, take_state

SCENARIO_TOML = """
name = "mem-ur5"
description = "UR5, 0.2 m tool line back and forth"
robot = "ur5"
duration_s = 4.0
[start]
q_deg = [0, -90, 90, -90, -90, 0]
[goal]
offset_m = [0.0, 0.2, 0.0]
[reference]
v_max_m_s = 0.15
a_max_m_s2 = 0.6
t_hold_s = 0.2
"""
DT_S = 0.002
WARMUP = 1000
TICKS = 4000
#: What a per-tick leak of 40 B (half the one fixed) would keep over TICKS, bytes.
LEAK_LIMIT_B = 40 * TICKS


def test_quaternion_matches_eigen() -> None:
    rng = np.random.default_rng(3)
    rotations = [pin.exp3(rng.normal(size=3) * s) for s in (0.1, 1.0, 3.0) for _ in range(300)]
    rotations += [np.diag(d) for d in ([1.0, -1, -1], [-1.0, 1, -1], [-1.0, -1, 1], [1.0, 1, 1])]
    for R in rotations:
        q = pin.Quaternion(np.asfortranarray(R))  # Fortran order: the copy-free path
        np.testing.assert_allclose(quat_wxyz(R), [q.w, q.x, q.y, q.z], atol=1e-12)


@pytest.mark.skipif(not mallinfo2(), reason="glibc's mallinfo2 is needed")
def test_ticks_keep_no_native_memory(tmp_path) -> None:
    path = tmp_path / "mem-ur5.toml"
    path.write_text(SCENARIO_TOML)
    service = ControlService("ur5", path, enabled=True)
    try:
        keys = Keys("mem")
        ratelog = RateLimitedLog(logging.getLogger("test"))
        robot = service.robot
        plant = KinematicPlant(service.scenario.q_start_rad, robot.q_min_rad, robot.q_max_rad)
        dq = np.zeros(robot.nq)
        states: dict[str, int] = {}

        def ticks(first: int, count: int) -> None:
            nonlocal dq
            for i in range(first, first + count):
                now = i * DT_S
                if i % 4 == 0:
                    y = 0.3 + 0.1 * np.sin(now)
                    obs = [Obstacle(id=1, position=[0.5, float(y), 0.3], radius=0.05)]
                    msg = encode(Obstacles.new(frame="base", obstacles=obs))
                    take_obstacles(service, keys, keys.obstacle_source("cam"), msg, now, ratelog)
                plant.step(dq, DT_S)
                state = JointState.new(q=plant.measure().tolist(), dq=dq.tolist())
                taken = take_state(service, encode(state), now, ratelog)
                assert taken is not None
                out, stamp = taken
                dq = out.dq
                cmd = JointCommand.new(
                    seq=i, dq=dq.tolist(), mode="full", law="dls", state_stamp=stamp
                )
                encode(cmd)
                encode(Telemetry.new(seq=i, **out.telemetry))
                sup = out.telemetry["supervisor"]
                states[sup] = states.get(sup, 0) + 1

        ticks(0, WARMUP)
        service.wait_idle()
        before = mallinfo2()["uordblks"]
        ticks(WARMUP, TICKS)
        service.wait_idle()
        grown = mallinfo2()["uordblks"] - before
    finally:
        service.close()
    assert states.get("OK", 0) > TICKS // 2, states  # the ticks did run the laws
    print(f"\n{TICKS} ticks: malloc in use {grown / 1e3:+.1f} kB ({grown / TICKS:.1f} B/tick)")
    assert grown < LEAK_LIMIT_B, f"{grown} B kept over {TICKS} ticks"
