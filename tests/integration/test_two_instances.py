"""Two instances (``--name left`` UR5, ``--name right`` iiwa 14) on one network do not see
each other's keys: the right arm holds still while the left one moves, and neither
controller refuses a joint state (a cross-talk state would have the other arm's length)."""

from __future__ import annotations

import time

import numpy as np
from netharness import Collector, wait_for

from transport.keys import Keys


def test_two_instances_do_not_see_each_other(hub, procs) -> None:
    left, right = Keys("left"), Keys("right")
    tel_l = Collector(hub.session, left.telemetry)
    tel_r = Collector(hub.session, right.telemetry)
    cmd_l = Collector(hub.session, left.joint_command, kind="command")
    cmd_r = Collector(hub.session, right.joint_command, kind="command")
    try:
        for name, robot, scenario, enable in (
            ("left", "ur5", "paper-test1", ["--enable"]),
            ("right", "iiwa14", "paper-test5", []),
        ):
            args = hub.client_args(name)
            procs.start(f"sim-{name}", "sim", "--robot", robot, "--scenario", scenario, *args)
            procs.start(
                f"controller-{name}",
                "controller",
                "--robot",
                robot,
                "--scenario",
                scenario,
                "--no-obstacles",
                *enable,
                *args,
            )
        wait_for(
            lambda: (
                (a := tel_l.latest) is not None
                and (b := tel_r.latest) is not None
                and a.supervisor == "OK"
                and b.supervisor == "DISABLED"
            ),
            40.0,
            "both controllers ticking",
            procs.alive,
        )
        q_r0 = np.asarray(tel_r.latest.q)
        q_l0 = np.asarray(tel_l.latest.q)
        time.sleep(2.0)
        a, b = tel_l.latest, tel_r.latest
        assert np.abs(np.asarray(a.q) - q_l0).max() > 0.01  # the left arm moved
        assert np.abs(np.asarray(b.q) - q_r0).max() < 1e-9  # the right one did not
        assert a.counters["rejected_messages"] == 0
        assert b.counters["rejected_messages"] == 0
        cmd_l.update()
        cmd_r.update()
        assert cmd_l.items and all(len(c.dq) == 6 for c in cmd_l.items)
        assert cmd_r.items and all(len(c.dq) == 7 and not any(c.dq) for c in cmd_r.items)
        assert len(a.q) == 6 and len(b.q) == 7
    finally:
        for c in (tel_l, tel_r, cmd_l, cmd_r):
            c.close()
