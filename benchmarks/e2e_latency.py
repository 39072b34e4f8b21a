"""End-to-end latency of the networked controller: joint state published → command received.

The controller node runs as its own process (``veer controller``, iiwa 14, law dls or qp) and
a scripted obstacle source as another (``veer obstacles``: four spheres near the arm at
120 Hz); this process is the zenoh hub both connect to as clients, and plays the robot: it
publishes joint states at 500 Hz and 1 kHz (a kinematic plant integrating the newest
command) and receives the commands, matching each command's ``state_stamp`` to the state it
answers. Per case it reports the latency p50 / p99 / max, the share of states answered (the
controller skips states that queue up behind a tick), the age of the newest obstacle message
at the hub when the state was sent (the obstacle data that command used, within one hop),
and the controller's own tick time from telemetry. Then one long run (``--duration``, 300 s
by default) samples the controller's VmRSS every second.

Scheduling, as a robot's driver and its controller would run: this process's robot loop and
its zenoh threads run under ``SCHED_FIFO`` (``--realtime-priority``, default 10, where the
system permits it; the output says what was applied) and the controller applies the same
priority to itself (``veer controller --realtime-priority``, its default). ``--cpus`` binds
both to chosen CPUs (``auto``: the last one; default ``none``): on one core each hop of the
round trip wakes a thread where it already is (a lower p50 when the machine is quiet), but
a busy core then holds up every hop (a higher p99 when other jobs share the machine). The
obstacle source runs at normal priority on every CPU, as does everything that starts and
reaps the children (reaping a child can spin in the kernel on a busy machine).
``--breakdown`` has each controller record its per-tick stamps (``VEER_PATHTRACE``,
``transport/nodes/_pathtrace.py``) and splits every latency into its stages.

Run from the repository root::

    .venv/bin/python benchmarks/e2e_latency.py                 # 4 cases x 20 s, then 300 s RSS
    .venv/bin/python benchmarks/e2e_latency.py --quick         # 4 cases x 5 s, then 20 s RSS
    .venv/bin/python benchmarks/e2e_latency.py --laws qp --rates 1000 --duration 60 --json out.json
    .venv/bin/python benchmarks/e2e_latency.py --no-rss --breakdown --case-duration 15

With ``VEER_MEMTRACE=<file>`` (and ``VEER_MEMTRACE_PERIOD=<s>``) in the environment each
controller appends memory lines (smaps, glibc ``mallinfo2``, object counts; tracemalloc with
``VEER_TRACEMALLOC=1``) and the percentiles of its receive → tick → publish steps to the file
(``transport/nodes/_memtrace.py``).

Everything listens on 127.0.0.1 only; the children run in their own process groups and are
stopped by group (SIGTERM, then SIGKILL) whatever happens.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller.sim.plant import KinematicPlant  # noqa: E402
from controller.sim.scenario import load_scenario  # noqa: E402
from transport.keys import Keys  # noqa: E402
from transport.messages import (  # noqa: E402
    JointState,
    decode_joint_command,
    decode_telemetry,
    encode,
)
from transport.session import SessionConfig, open_session  # noqa: E402

#: The benchmark's scene: the iiwa 14 going 0.4 m back and forth, four spheres near the arm
#: (one static, three oscillating; least distance about 5 cm in an offline run of either law).
SCENARIO_TOML = """
name = "bench-iiwa-4"
description = "iiwa 14, 0.4 m tool line back and forth, four spheres near the arm"
robot = "iiwa14"
mode = "full"
law = "dls"
duration_s = 6.0

[start]
q_deg = [-30, 45, 0, -70, 0, 65, 0]

[goal]
offset_m = [0.0, 0.4, 0.0]

[reference]
v_max_m_s = 0.2
a_max_m_s2 = 0.8
t_hold_s = 0.3

[[obstacles]]
id = "above-tool"
radius_m = 0.05
motion = "oscillation"
center_m = [0.57, -0.13, 0.68]
amplitude_m = [0.0, 0.15, 0.03]
period_s = 3.0

[[obstacles]]
id = "elbow"
radius_m = 0.05
motion = "oscillation"
center_m = [0.30, 0.0, 1.0]
amplitude_m = [0.03, 0.1, 0.0]
period_s = 4.0

[[obstacles]]
id = "front"
radius_m = 0.04
motion = "static"
position_m = [0.86, -0.13, 0.36]

[[obstacles]]
id = "side"
radius_m = 0.05
motion = "oscillation"
center_m = [0.25, -0.55, 0.35]
amplitude_m = [0.0, 0.0, 0.1]
period_s = 2.5
"""
NAME = "bench"
KEYS = Keys(NAME)
OBSTACLE_RATE_HZ = 120.0
#: Time after the first state of a case that is not measured (first plan, warm starts), s.
WARMUP_S = 1.5
STARTUP_TIMEOUT_S = 90.0
TERM_TIMEOUT_S = 5.0
#: The CPUs this process may use at start (the children get all of them).
ALL_CPUS = frozenset(os.sched_getaffinity(0))
#: Stages of one latency (``--breakdown``): name → (end column, start column) of the joined
#: rows, see :func:`breakdown`.
STAGES = (
    ("state encode + put here", "put", "send"),
    ("put → taken out at the controller", "arrival", "put"),
    ("taken out → tick starts", "start", "arrival"),
    ("decode + service + tick", "ticked", "start"),
    ("  of which the tick", "tick", None),
    ("  its thread CPU time", "ticked_cpu", None),
    ("command encode + put", "command_out", "ticked"),
    ("command put → received here", "recv", "command_out"),
    ("total", "recv", "send"),
)


@contextlib.contextmanager
def normal_scheduling() -> Iterator[None]:
    """The calling thread under normal scheduling on every CPU for the block: a child
    started in it inherits neither the real-time priority nor the binding, and reaping a
    child (which can spin in the kernel on a busy machine) never runs at real-time
    priority."""
    policy = os.sched_getscheduler(0)
    param = os.sched_getparam(0)
    cpus = os.sched_getaffinity(0)
    if policy != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.sched_setaffinity(0, ALL_CPUS)
    try:
        yield
    finally:
        os.sched_setaffinity(0, cpus)
        if policy != os.SCHED_OTHER:
            os.sched_setscheduler(0, policy, param)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Child:
    """A ``veer`` sub-command in its own process group, its output in a log file."""

    def __init__(
        self, name: str, args: list[str], log_dir: Path, env: dict[str, str] | None = None
    ) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        env = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
        with self.log_path.open("wb") as out, normal_scheduling():
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "controller.cli", *args],
                cwd=ROOT,
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def check(self) -> None:
        """Fail if the child exited."""
        with normal_scheduling():
            code = self.proc.poll()
        if code is not None:
            log = self.log_path.read_text(errors="replace")[-3000:]
            raise RuntimeError(f"{self.name} exited {self.proc.returncode}:\n{log}")

    def stop(self) -> None:
        """SIGTERM the group, then SIGKILL after TERM_TIMEOUT_S."""
        with normal_scheduling():
            self._stop()

    def _stop(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=TERM_TIMEOUT_S)
            except ProcessLookupError:
                pass
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=TERM_TIMEOUT_S)


def vm_rss_mb(pid: int) -> float:
    """VmRSS of ``pid`` from /proc/<pid>/status, MB (1e6 bytes)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024 / 1e6
    raise RuntimeError(f"no VmRSS for pid {pid}")


def cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid`` so far, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def maps_mention(pid: int, word: str) -> bool:
    """Whether a file mapped into ``pid`` has ``word`` in its path (a loaded library)."""
    return word in Path(f"/proc/{pid}/maps").read_text()


class Recorder:
    """Arrival times (``time.monotonic()``) and payloads of one key, from a zenoh callback."""

    def __init__(self, session: Any, key: str) -> None:
        self.items: list[tuple[float, bytes]] = []
        self.latest: bytes | None = None
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        self.items.append((time.monotonic(), payload))
        self.latest = payload

    def take(self) -> list[tuple[float, bytes]]:
        items, self.items = self.items, []
        return items

    def close(self) -> None:
        self._sub.undeclare()


class Backlog:
    """Every payload of one key, buffered by zenoh (no Python runs per sample here, so the
    controller's 1 kHz telemetry does not compete with the robot loop for this process's
    GIL); :meth:`take` drains it."""

    def __init__(self, session: Any, key: str, capacity: int) -> None:
        import zenoh

        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))

    def take(self) -> list[bytes]:
        out = []
        while (sample := self._sub.try_recv()) is not None:
            out.append(sample.payload.to_bytes())
        return out

    def close(self) -> None:
        self._sub.undeclare()


def _pct(values: Any, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def run_case(
    session: Any,
    law: str,
    rate_hz: float,
    duration_s: float,
    q0: np.ndarray,
    robot: Any,
    controller: Child,
    sample_rss: bool = False,
) -> dict[str, Any]:
    """Play the robot at ``rate_hz`` for ``WARMUP_S + duration_s``; the measured figures."""
    n = robot.nq
    plant = KinematicPlant(q0, robot.q_min_rad, robot.q_max_rad)
    cmds = Recorder(session, KEYS.joint_command)
    # One telemetry per tick, with room to spare.
    tel = Backlog(session, KEYS.telemetry, int((WARMUP_S + duration_s + 5.0) * rate_hz * 1.5))
    obs = Recorder(session, KEYS.obstacle_source("scripted"))
    pub = session.declare_publisher(KEYS.joint_state, express=True)
    period = 1.0 / rate_hz
    sent: dict[float, float] = {}
    put_done: dict[float, float] = {}
    send_times: list[float] = []
    rss: list[tuple[float, float]] = []
    dq = np.zeros(n)
    t_start = time.monotonic()
    t_measure = t_start + WARMUP_S
    wall_measure = time.time() + WARMUP_S  # the same moment on the senders' clock
    t_end = t_measure + duration_s
    next_rss = t_start
    next_t = t_start
    cpu0 = cpu_s(controller.pid)
    try:
        while True:
            now = time.monotonic()
            if now >= t_end:
                break
            latest = cmds.latest
            if latest is not None:
                dq = np.asarray(decode_joint_command(latest, n=n).dq)
            plant.step(dq, period)
            stamp = time.time()
            t_send = time.monotonic()
            pub.put(encode(JointState.new(q=plant.measure().tolist(), dq=dq.tolist(), stamp=stamp)))
            if t_send >= t_measure:
                put_done[stamp] = time.monotonic()
                sent[stamp] = t_send
                send_times.append(t_send)
            if sample_rss and now >= next_rss:
                controller.check()
                rss.append((now - t_start, vm_rss_mb(controller.pid)))
                next_rss += 1.0
            next_t += period
            if next_t < time.monotonic() - 10 * period:
                next_t = time.monotonic()  # far behind (descheduled): do not burst
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        time.sleep(0.2)
        tel_payloads = tel.take()
    finally:
        pub.undeclare()
        for r in (cmds, tel, obs):
            r.close()
    cpu = cpu_s(controller.pid) - cpu0
    controller.check()
    obs_times = np.array([t for t, _ in obs.take()])
    latencies = []
    ages = []
    rows = []  # (state stamp, sent, put returned, command received) per answered state
    for t_recv, payload in cmds.take():
        cmd = decode_joint_command(payload, n=n)
        t_send = sent.get(cmd.state_stamp)
        if t_send is None:
            continue
        latencies.append(t_recv - t_send)
        rows.append((cmd.state_stamp, t_send, put_done[cmd.state_stamp], t_recv))
        k = int(np.searchsorted(obs_times, t_send)) - 1
        if k >= 0:
            ages.append(t_send - obs_times[k])
    tels = [t for t in map(decode_telemetry, tel_payloads) if t.stamp >= wall_measure]
    ticking = [t for t in tels if t.tick_us > 0.0]
    states: dict[str, int] = {}
    for t in ticking:
        states[t.supervisor] = states.get(t.supervisor, 0) + 1
    lat_us = np.array(latencies) * 1e6
    age_ms = np.array(ages) * 1e3
    gaps_ms = np.diff(send_times) * 1e3
    dists = [t.min_dist_m for t in ticking if t.min_dist_m is not None]
    return {
        "law": law,
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "states_sent": len(sent),
        "publish_rate_hz": (len(send_times) - 1) / (send_times[-1] - send_times[0]),
        "publish_gap_p99_ms": _pct(gaps_ms, 99),
        "publish_gap_max_ms": float(gaps_ms.max()) if len(gaps_ms) else float("nan"),
        "answered": len(latencies),
        "answered_share": len(latencies) / max(1, len(sent)),
        "p50_us": _pct(lat_us, 50),
        "p99_us": _pct(lat_us, 99),
        "max_us": float(lat_us.max()) if len(lat_us) else float("nan"),
        "within_1ms_share": float(np.mean(lat_us <= 1000.0)) if len(lat_us) else float("nan"),
        "obstacle_age_p50_ms": _pct(age_ms, 50),
        "obstacle_age_p99_ms": _pct(age_ms, 99),
        "obstacle_age_max_ms": float(age_ms.max()) if len(age_ms) else float("nan"),
        "tick_p50_us": _pct([t.tick_us for t in ticking], 50),
        "tick_p99_us": _pct([t.tick_us for t in ticking], 99),
        "controller_cpu_share": cpu / (WARMUP_S + duration_s + 0.2),
        "supervisor": states,
        "min_dist_m": min(dists) if dists else None,
        "rss_mb": rss,
        "stages_us": None,  # filled in by breakdown() once the controller saved its trace
        "_rows": np.array(rows),
    }


def breakdown(rows: np.ndarray, trace: Path) -> dict[str, dict[str, float]] | None:
    """Each stage's p50 / p90 / p99 (us) over the answered states of one case, and the mean
    of each over the states slower than the total's p99; None without the controller's
    trace (``rows``: state stamp, sent, put returned, received, per answered state)."""
    from transport.nodes._pathtrace import COLUMNS

    if not trace.exists() or not len(rows):
        return None
    ctl = np.load(trace)
    at = {stamp: i for i, stamp in enumerate(ctl[:, COLUMNS.index("state_stamp")])}
    keep = [i for i, stamp in enumerate(rows[:, 0]) if stamp in at]
    if not keep:
        return None
    mine = rows[keep]
    theirs = ctl[[at[stamp] for stamp in mine[:, 0]]]
    col = {
        "send": mine[:, 1],
        "put": mine[:, 2],
        "recv": mine[:, 3],
        **{name: theirs[:, COLUMNS.index(name)] for name in COLUMNS[1:6]},
        "tick": theirs[:, COLUMNS.index("tick_us")] * 1e-6,
        "ticked_cpu": theirs[:, COLUMNS.index("ticked_cpu_us")] * 1e-6,
    }
    total = (col["recv"] - col["send"]) * 1e6
    slow = total > np.percentile(total, 99)
    out: dict[str, dict[str, float]] = {}
    for name, end, start in STAGES:
        v = (col[end] - (0.0 if start is None else col[start])) * 1e6
        out[name] = {
            "p50": _pct(v, 50),
            "p90": _pct(v, 90),
            "p99": _pct(v, 99),
            "slow_mean": float(v[slow].mean()) if slow.any() else float("nan"),
        }
    return out


def start_controller(
    law: str,
    endpoint: str,
    scenario: Path,
    log_dir: Path,
    priority: int,
    cpus: tuple[int, ...] | None,
    trace: Path | None = None,
    cpu_latency_us: int | None = None,
) -> Child:
    """A controller node of ``law`` (wait for it with :func:`wait_for_telemetry`)."""
    args = ["controller", "--robot", "iiwa14", "--scenario", str(scenario), "--law", law]
    args += ["--enable", "--name", NAME, "--connect", endpoint, "--zenoh-mode", "client"]
    args += ["--realtime-priority", str(priority)]
    if cpus is not None:
        args += ["--cpus", ",".join(str(c) for c in cpus)]
    if cpu_latency_us is not None:
        args += ["--cpu-latency-us", str(cpu_latency_us)]
    env = None if trace is None else {"VEER_PATHTRACE": str(trace)}
    return Child(f"controller-{law}", args, log_dir, env)


def wait_for_telemetry(session: Any, child: Child) -> None:
    """Wait until the controller publishes telemetry (it is up and connected)."""
    tel = Recorder(session, KEYS.telemetry)
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not tel.items:
            child.check()
            if time.monotonic() > deadline:
                raise RuntimeError(f"no telemetry from {child.name} in {STARTUP_TIMEOUT_S} s")
            time.sleep(0.05)
    finally:
        tel.close()


def _row(r: dict[str, Any]) -> str:
    sup = ", ".join(f"{k} {v}" for k, v in sorted(r["supervisor"].items()))
    return (
        f"| {r['law']} | {r['rate_hz']:.0f} | {r['publish_rate_hz']:.0f} | "
        f"{r['answered_share'] * 100:.1f} % | {r['p50_us']:.0f} | {r['p99_us']:.0f} | "
        f"{r['max_us']:.0f} | {r['within_1ms_share'] * 100:.1f} % | "
        f"{r['obstacle_age_p50_ms']:.1f} / {r['obstacle_age_p99_ms']:.1f} / "
        f"{r['obstacle_age_max_ms']:.1f} | {r['tick_p50_us']:.0f} / {r['tick_p99_us']:.0f} | "
        f"{r['controller_cpu_share'] * 100:.0f} % | {sup} |"
    )


def _stage_table(r: dict[str, Any]) -> str:
    lines = [
        f"{r['law']} at {r['rate_hz']:.0f} Hz | p50 | p90 | p99 | mean over the slowest 1 %",
        "|---|---|---|---|---|",
    ]
    for name, v in r["stages_us"].items():
        lines.append(
            f"| {name} | {v['p50']:.0f} | {v['p90']:.0f} | {v['p99']:.0f} | {v['slow_mean']:.0f} |"
        )
    return "| " + "\n".join(lines)


def _cpus(text: str) -> tuple[int, ...] | None:
    if text == "none":
        return None
    if text == "auto":
        return (max(ALL_CPUS),)
    try:
        cpus = tuple(sorted({int(c) for c in text.split(",") if c.strip()}))
    except ValueError:
        cpus = ()
    if not cpus or not set(cpus) <= ALL_CPUS:
        raise argparse.ArgumentTypeError(
            f"--cpus {text!r}: expected auto, none or CPUs among {sorted(ALL_CPUS)}"
        )
    return cpus


HEADER = (
    "| law | rate Hz | sent Hz | answered | p50 us | p99 us | max us | <= 1 ms | "
    "obstacle age p50/p99/max ms | tick p50/p99 us | controller CPU | supervisor ticks |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; prints a Markdown table and the RSS summary."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--laws", default="dls,qp", help="comma-separated laws (dls,qp)")
    p.add_argument("--rates", default="500,1000", help="comma-separated state rates, Hz")
    p.add_argument("--case-duration", type=float, default=20.0, help="s per latency case (20)")
    p.add_argument("--duration", type=float, default=300.0, help="s of the RSS run (300)")
    p.add_argument("--rss-law", default="dls", help="law of the RSS run (dls)")
    p.add_argument("--rss-rate", type=float, default=1000.0, help="state rate of the RSS run")
    p.add_argument("--no-rss", action="store_true", help="skip the RSS run")
    p.add_argument("--quick", action="store_true", help="5 s cases and a 20 s RSS run")
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=10,
        help="SCHED_FIFO priority of the robot loop here and of the controller, where "
        "permitted (0: normal scheduling; default 10)",
    )
    p.add_argument(
        "--cpus",
        type=_cpus,
        default="none",
        help="CPUs of the robot loop here and of the controller: auto (the last CPU), none "
        "(no binding) or a list such as 1 (default none)",
    )
    p.add_argument(
        "--cpu-latency-us",
        type=int,
        default=None,
        help="have the controller hold a CPU wake-up latency request (0: CPUs poll when idle; "
        "needs root; default none)",
    )
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="split each latency into its stages (the controller records its stamps)",
    )
    args = p.parse_args(argv)
    if args.quick:
        args.case_duration, args.duration = 5.0, 20.0
    laws = [x for x in args.laws.split(",") if x]
    rates = [float(x) for x in args.rates.split(",") if x]
    load_start = os.getloadavg()
    print(
        f"load average at start: {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}"
        f" on {os.cpu_count()} cores"
    )
    from robots import load_robot

    work = Path(tempfile.mkdtemp(prefix="veer-e2e-"))
    scenario = work / "bench-iiwa-4.toml"
    scenario.write_text(SCENARIO_TOML)
    sc = load_scenario(scenario)
    robot = load_robot(sc.robot, tool=sc.tool)
    from controller.realtime import enter_realtime

    # Before the session opens, so that its zenoh threads inherit it.
    rt = enter_realtime(args.realtime_priority, lock_memory=False, cpus=args.cpus)
    print(f"robot loop here: {rt.describe()}")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(SessionConfig(listen=(endpoint,)))
    children: list[Child] = []
    results: list[dict[str, Any]] = []
    rss_summary: dict[str, Any] | None = None
    try:
        src = Child(
            "obstacles",
            [
                "obstacles",
                "--scenario",
                str(scenario),
                "--rate",
                str(OBSTACLE_RATE_HZ),
                "--name",
                NAME,
                "--connect",
                endpoint,
                "--zenoh-mode",
                "client",
            ],
            work,
        )
        children.append(src)
        for law in laws:
            trace = work / f"trace-{law}.npy" if args.breakdown else None
            ctl = start_controller(
                law,
                endpoint,
                scenario,
                work,
                args.realtime_priority,
                args.cpus,
                trace,
                args.cpu_latency_us,
            )
            children.append(ctl)
            wait_for_telemetry(session, ctl)
            for rate in rates:
                r = run_case(session, law, rate, args.case_duration, sc.q_start_rad, robot, ctl)
                results.append(r)
                print(
                    f"  {law} at {rate:.0f} Hz: p50 {r['p50_us']:.0f} us, "
                    f"p99 {r['p99_us']:.0f} us, answered {r['answered_share'] * 100:.1f} %",
                    flush=True,
                )
                time.sleep(0.5)
            ctl.stop()
            children.remove(ctl)
            for r in results:
                rows = r.pop("_rows", None)
                if trace is not None and rows is not None:
                    r["stages_us"] = breakdown(rows, trace)
        if not args.no_rss:
            ctl = start_controller(
                args.rss_law, endpoint, scenario, work, args.realtime_priority, args.cpus
            )
            children.append(ctl)
            wait_for_telemetry(session, ctl)
            rss_at_start = vm_rss_mb(ctl.pid)
            r = run_case(
                session,
                args.rss_law,
                args.rss_rate,
                args.duration,
                sc.q_start_rad,
                robot,
                ctl,
                sample_rss=True,
            )
            r.pop("_rows", None)
            results.append({**r, "rss_run": True})
            samples = np.array([v for _, v in r["rss_mb"]])
            times = np.array([t for t, _ in r["rss_mb"]])
            late = times >= min(10.0, times[-1] / 2)
            slope = float(np.polyfit(times[late], samples[late], 1)[0]) * 60.0
            rss_summary = {
                "law": args.rss_law,
                "rate_hz": args.rss_rate,
                "duration_s": args.duration,
                "rss_idle_mb": rss_at_start,
                "rss_first_mb": float(samples[0]),
                "rss_min_mb": float(samples.min()),
                "rss_max_mb": float(samples.max()),
                "rss_last_mb": float(samples[-1]),
                "rss_slope_mb_per_min": slope,
                "samples": len(samples),
                "mujoco_loaded": maps_mention(ctl.pid, "mujoco"),
            }
    finally:
        for child in children:
            child.stop()
        session.close()
    load_end = os.getloadavg()
    print()
    print(f"robot loop and controller: {rt.describe()}")
    print(HEADER)
    for r in results:
        print(_row(r) + (" (RSS run)" if r.get("rss_run") else ""))
    for r in results:
        if r.get("stages_us"):
            print()
            print(_stage_table(r))
    if rss_summary is not None:
        s = rss_summary
        print(
            f"\ncontroller VmRSS over {s['duration_s']:.0f} s ({s['law']}, {s['rate_hz']:.0f} Hz,"
            f" {s['samples']} samples): idle {s['rss_idle_mb']:.0f} MB, first "
            f"{s['rss_first_mb']:.0f}, min {s['rss_min_mb']:.0f}, max {s['rss_max_mb']:.0f}, "
            f"last {s['rss_last_mb']:.0f} MB; slope after 10 s "
            f"{s['rss_slope_mb_per_min']:+.2f} MB/min; mujoco mapped: {s['mujoco_loaded']}"
        )
    print(f"load average at end: {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {
                    "cases": results,
                    "rss": rss_summary,
                    "load_start": load_start,
                    "load_end": load_end,
                },
                indent=1,
            )
        )
    return 0


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _interrupt)  # stop the children in main's finally
    sys.exit(main())
