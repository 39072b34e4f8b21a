"""sim + controller + scripted obstacles as separate processes reach the goal of the paper's
Test 1 (UR5, Full mode) without entering d_s; measures the command rate and tick p99."""

from __future__ import annotations

import time

import numpy as np

from controller.sim.scenario import load_scenario
from robots import load_robot
from transport.keys import Keys

SCENARIO = "paper-test1"
GOAL_TOL_M = 0.005


def test_demo_reaches_goal_outside_safety_distance(hub, procs, collect) -> None:
    sc = load_scenario(SCENARIO)
    robot = load_robot(sc.robot, tool=sc.tool)
    robot.update(sc.q_start_rad)
    goal = robot.T_world_tool()[:3, 3] + sc.goal_offset_m
    keys = Keys("arm")
    tel = collect(keys.telemetry)
    cmds = collect(keys.joint_command, kind="command")
    procs.start("sim", "sim", "--robot", "ur5", "--scenario", SCENARIO, *hub.client_args())
    procs.start(
        "controller",
        "controller",
        "--robot",
        "ur5",
        "--scenario",
        SCENARIO,
        "--enable",
        *hub.client_args(),
    )
    procs.start("obstacles", "obstacles", "--scenario", SCENARIO, *hub.client_args())
    deadline = time.monotonic() + 90.0  # bounded; a loaded machine runs it slower
    reached_at = None
    while time.monotonic() < deadline and reached_at is None:
        procs.alive()
        time.sleep(0.1)
        cmds.update()
        for t in tel.update():
            err = np.linalg.norm(np.asarray(t.tool_pose[:3]) - goal)
            if t.supervisor == "OK" and err < GOAL_TOL_M:
                reached_at = t.stamp
                break
    assert reached_at is not None, f"goal not reached; last: {tel.items[-1:]}"
    cmds.update()
    ticking = [t for t in tel.items if t.tick_us > 0.0]
    dists = [t.min_dist_m for t in ticking if t.min_dist_m is not None]
    d_s = sc.params.d_safe_m
    # The hand came within the influence radius (the test exercises avoidance) ...
    assert min(dists) < sc.params.r0_m
    # ... and the arm never entered d_s.
    assert min(dists) > d_s
    assert not any(t.supervisor == "PROTECTIVE_STOP" for t in ticking)
    stamps = np.array([c.stamp for c in cmds.items])
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    p99 = float(np.percentile([t.tick_us for t in ticking], 99))
    print(
        f"\ncommands {len(stamps)} at {rate:.0f} Hz; telemetry tick_us p99 {p99:.0f} us; "
        f"min distance {min(dists):.3f} m"
    )
    assert rate > 300.0  # the sim states at 500 Hz; one command each
    assert all(np.isfinite(c.dq).all() for c in cmds.items)
    # SIGTERM: the controller decelerates, sends a zero command and exits 0.
    assert procs.stop("controller") == 0
    time.sleep(0.2)
    cmds.update()
    assert not any(cmds.items[-1].dq)
