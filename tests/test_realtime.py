"""Real-time settings (controller/realtime.py): refused permissions fall back with a reason,
bad arguments are refused, and where SCHED_FIFO is permitted the threads started afterwards
inherit it while a helper goes back to normal scheduling on every CPU.

Each case that changes scheduling runs in a child interpreter, so the test process itself
never runs real-time or locked."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from controller.realtime import RealtimeStatus, enter_realtime, normal_thread

ROOT = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux")


def _child(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; the JSON it prints on its last line."""
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_describe_names_what_is_in_force_and_why_not() -> None:
    rt = RealtimeStatus(0, False, None, ("SCHED_FIFO priority 10 refused: no permission",))
    assert not rt.fifo
    assert rt.describe() == (
        "normal scheduling, memory not locked (SCHED_FIFO priority 10 refused: no permission)"
    )
    rt = RealtimeStatus(10, True, (1,), ())
    assert rt.fifo and rt.describe() == "real-time priority 10, memory locked, CPUs 1"


@pytest.mark.parametrize("priority", [-1, 100, 2.5, True])
def test_priority_out_of_range_is_refused(priority: object) -> None:
    with pytest.raises(ValueError, match="priority"):
        enter_realtime(priority)  # type: ignore[arg-type]


@pytest.mark.parametrize("latency", [-1, 0.5, True])
def test_cpu_latency_must_be_a_count_of_microseconds(latency: object) -> None:
    with pytest.raises(ValueError, match="cpu_latency_us"):
        enter_realtime(0, lock_memory=False, cpu_latency_us=latency)  # type: ignore[arg-type]


@pytest.mark.skipif(
    not os.access("/dev/cpu_dma_latency", os.W_OK), reason="no write access to the PM QoS device"
)
def test_cpu_latency_request_is_held_while_the_process_runs() -> None:
    got = _child(
        """
        import json, struct
        from controller.realtime import enter_realtime
        rt = enter_realtime(0, lock_memory=False, cpu_latency_us=7)
        with open("/dev/cpu_dma_latency", "rb") as f:
            in_force = struct.unpack("i", f.read(4))[0]
        print(json.dumps({"latency": rt.cpu_latency_us, "in_force": in_force,
                          "reasons": list(rt.reasons), "text": rt.describe()}))
        """
    )
    assert got["latency"] == 7 and got["reasons"] == []
    assert got["in_force"] <= 7, "the system's target is at most our request"
    assert got["text"].endswith("CPU wake-up latency <= 7 us")


@pytest.mark.skipif(not LINUX, reason="CPU affinity is Linux's")
def test_cpus_outside_the_allowed_set_are_refused() -> None:
    allowed = os.sched_getaffinity(0)
    with pytest.raises(ValueError, match="cpus"):
        enter_realtime(0, lock_memory=False, cpus=[max(allowed) + 1])
    with pytest.raises(ValueError, match="cpus"):
        enter_realtime(0, lock_memory=False, cpus=[])
    assert os.sched_getaffinity(0) == allowed, "nothing changed"


def test_priority_zero_changes_nothing() -> None:
    before = os.sched_getscheduler(0) if LINUX else None
    rt = enter_realtime(0, lock_memory=False)
    assert rt.reasons == () and rt.cpus is None and not rt.memory_locked
    if LINUX:
        assert os.sched_getscheduler(0) == before
        assert rt.fifo == (before in (os.SCHED_FIFO, os.SCHED_RR))
    assert not normal_thread() or before in (os.SCHED_FIFO, os.SCHED_RR)


@pytest.mark.skipif(not LINUX, reason="SCHED_FIFO and rlimits are Linux's")
def test_refused_permission_falls_back_with_the_reason() -> None:
    # Without privileges (as nobody when run as root, RLIMIT_RTPRIO 0, memlock limited)
    # nothing changes, and the status says why for each part.
    got = _child(
        """
        import json, os, resource
        from controller.realtime import enter_realtime  # imported before the uid changes
        if os.geteuid() == 0:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        soft, hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        if soft == resource.RLIM_INFINITY:
            resource.setrlimit(resource.RLIMIT_MEMLOCK, (1 << 16, 1 << 16))
        rt = enter_realtime(10, cpu_latency_us=0)
        print(json.dumps({"priority": rt.priority, "locked": rt.memory_locked,
                          "latency": rt.cpu_latency_us,
                          "reasons": list(rt.reasons), "text": rt.describe(),
                          "policy": os.sched_getscheduler(0)}))
        """
    )
    assert got["priority"] == 0 and got["policy"] == os.SCHED_OTHER
    assert not got["locked"] and got["latency"] is None
    fifo, lock, latency = got["reasons"]
    assert "SCHED_FIFO priority 10 refused" in fifo and "RLIMIT_RTPRIO is 0" in fifo
    assert "memory not locked" in lock and "RLIMIT_MEMLOCK" in lock
    assert latency.startswith("CPU wake-up latency not requested: /dev/cpu_dma_latency")
    assert got["text"].startswith("normal scheduling, memory not locked (")


def _fifo_permitted() -> bool:
    return bool(
        _child(
            """
            import json, os
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
                ok = True
            except PermissionError:
                ok = False
            print(json.dumps({"ok": ok}))
            """
        )["ok"]
    )


@pytest.mark.skipif(not LINUX, reason="SCHED_FIFO is Linux's")
def test_threads_inherit_it_and_a_helper_goes_back_to_normal() -> None:
    if not _fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here (no CAP_SYS_NICE, RLIMIT_RTPRIO 0)")
    got = _child(
        """
        import json, os, threading
        from controller.realtime import enter_realtime, normal_thread
        allowed = sorted(os.sched_getaffinity(0))
        rt = enter_realtime(5, lock_memory=False, cpus=[allowed[-1]])
        seen = {}
        def worker():
            seen["worker"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
                              sorted(os.sched_getaffinity(0)))
        def helper():
            seen["changed"] = normal_thread()
            seen["again"] = normal_thread()
            seen["helper"] = (os.sched_getscheduler(0), sorted(os.sched_getaffinity(0)))
        for target in (worker, helper):
            t = threading.Thread(target=target)
            t.start()
            t.join()
        print(json.dumps({"priority": rt.priority, "cpus": rt.cpus, "allowed": allowed,
                          "reasons": list(rt.reasons), **seen}))
        """
    )
    assert got["priority"] == 5 and got["reasons"] == []
    assert got["cpus"] == [got["allowed"][-1]]
    assert got["worker"] == [os.SCHED_FIFO, 5, [got["allowed"][-1]]], "inherited"
    assert got["changed"] and not got["again"]
    assert got["helper"] == [os.SCHED_OTHER, got["allowed"]]
