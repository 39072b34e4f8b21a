"""The controller node alone, the test playing the robot: STALE_STATE telemetry at 50 Hz and
no command without joint states; bad input counted; each state answered once (with its
stamp), skipped or refused; SIGTERM ends with a zero command and exit 0. Its log says which
scheduling it runs under, and with VEER_PATHTRACE it saves one row of stamps per answered
state, in the order of its path."""

from __future__ import annotations

import itertools
import time

import numpy as np
from netharness import Collector, wait_for

from controller.sim.scenario import load_scenario
from transport.keys import Keys
from transport.messages import JointState, encode
from transport.nodes._pathtrace import COLUMNS

KEYS = Keys("arm")


def test_controller_node_without_and_with_states(hub, procs, tmp_path) -> None:
    tel = Collector(hub.session, KEYS.telemetry)
    cmds = Collector(hub.session, KEYS.joint_command, kind="command")
    try:
        procs.start(
            "controller",
            "controller",
            "--robot",
            "ur5",
            "--scenario",
            "paper-test1",
            "--enable",
            "--no-obstacles",
            *hub.client_args(),
            env={"VEER_PATHTRACE": str(tmp_path / "trace.npy")},
        )
        wait_for(lambda: tel.latest is not None, 30.0, "telemetry", procs.alive)
        tel.clear()
        time.sleep(1.0)
        tel.update()
        stamps = [t.stamp for t in tel.items]
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert 35.0 < rate < 55.0, rate
        assert all(t.supervisor == "STALE_STATE" for t in tel.items)
        cmds.update()
        assert not cmds.items
        pub = hub.session.declare_publisher(KEYS.joint_state)
        q = load_scenario("paper-test1").q_start_rad.tolist()
        pub.put(b"{not json")
        time.sleep(0.1)  # the newest state wins: let each bad one be the newest
        pub.put(encode(JointState.new(q=q[:5], dq=[0.0] * 5)))
        time.sleep(0.1)
        sent = []
        for _ in range(40):
            msg = JointState.new(q=q, dq=[0.0] * 6)
            sent.append(msg.stamp)
            pub.put(encode(msg))
            time.sleep(0.005)

        def accounted():
            # Every state is answered by one command, skipped (a newer one arrived before the
            # controller polled) or refused: nothing is lost and nothing answered twice.
            cmds.update()
            last = tel.latest
            c = last.counters
            return len(cmds.items) + c["skipped_states"] + c["rejected_messages"] == 42 and last

        last = wait_for(accounted, 10.0, "every state answered, skipped or refused")
        answered = [c.state_stamp for c in cmds.items]
        assert len(set(answered)) == len(answered) and set(answered) <= set(sent)
        assert len(answered) >= 5
        assert all(np.isfinite(c.dq).all() for c in cmds.items)
        assert last.counters["rejected_messages"] == 2
        pub.undeclare()
        assert procs.stop("controller") == 0
        time.sleep(0.2)
        cmds.update()
        assert not any(cmds.items[-1].dq)
        # Either "real-time priority N" or "normal scheduling" with the reason it was refused.
        log = procs.log("controller")
        assert "real-time priority 10" in log or "SCHED_FIFO priority 10 refused" in log, log
        rows = np.load(tmp_path / "trace.npy")
        col = {name: rows[:, i] for i, name in enumerate(COLUMNS)}
        assert sorted(col["state_stamp"]) == sorted(answered), "one row per answered state"
        path = [col[k] for k in ("arrival", "start", "ticked", "command_out", "telemetry_out")]
        assert all((a <= b).all() for a, b in itertools.pairwise(path))
        assert (col["tick_us"] > 0).all() and (col["tick_us"] * 1e-6 <= path[2] - path[1]).all()
    finally:
        tel.close()
        cmds.close()
