"""``veer controller``: the control service on the network (docs/architecture.md §2).

Ticks once per arriving joint state (the newest; skipped ones are counted), publishes the
command and the telemetry of that tick, and answers the ``config``, ``goal`` and ``plan``
queries on a worker thread (so building a law or planning never holds up a tick). While no
joint state arrives it publishes telemetry only (STALE_STATE after ``state_timeout``, at
50 Hz) and no command. SIGINT/SIGTERM: decelerate to zero, publish the zero command, exit 0.

Real time (docs/architecture.md §9): before it opens its session the node puts its control
thread under ``SCHED_FIFO`` (``--realtime-priority``, default 10) where the system permits
it, so zenoh's network threads inherit it, and locks its memory
(:func:`controller.realtime.enter_realtime`); the query worker and the planner go back to
normal scheduling. Where it is not permitted the node logs why and runs as before.
``--cpus`` binds it to chosen CPUs; ``--cpu-latency-us 0`` keeps the CPUs from halting
while it runs (opt-in). Obstacles are taken as they arrive, between two ticks
(:class:`transport.channels.FifoSubscriber` with ``notify``), so a state seldom waits for
them.

With ``VEER_PATHTRACE=<file.npy>`` in the environment the node records the stamps of each
tick's path (:mod:`transport.nodes._pathtrace`) and saves them when it stops.
"""

from __future__ import annotations

import argparse
import gc
import logging
import queue
import sys
import threading
import time
from typing import Any

from transport.nodes import ROBOTS, add_session_arguments

log = logging.getLogger("veer.controller")

#: The collector's standard thresholds (allocations for the young generation, collections
#: of the younger one for the older two), applied between two ticks.
GC_THRESHOLDS = (700, 10, 10)
#: Fallback telemetry period while no joint state arrives, s (50 Hz).
IDLE_PERIOD_S = 0.02
#: Longest the shutdown waits for states to decelerate on, s.
SHUTDOWN_S = 3.0
#: Longest the query worker waits for a query before it checks for shutdown, s.
QUERY_WAIT_S = 0.25
#: SCHED_FIFO priority by default (the value of ``controller.realtime.DEFAULT_PRIORITY``,
#: repeated here so that parsing options imports nothing of the controller).
REALTIME_PRIORITY = 10
#: The interpreter's GIL switch interval in the node, s (Python's default is 5 ms).
GIL_SWITCH_S = 0.0005


def _priority(text: str) -> int:
    """``--realtime-priority``: 0 (off) or a SCHED_FIFO priority 1..99."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(
            f"--realtime-priority {text!r}: expected 0 (off) or a priority 1..99"
        )
    return value


def _latency(text: str) -> int:
    """``--cpu-latency-us``: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"--cpu-latency-us {text!r}: expected an integer >= 0")
    return value


def _cpu_list(text: str) -> list[int]:
    """``"0,1"`` as CPU numbers, else argparse.ArgumentTypeError."""
    try:
        cpus = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        cpus = []
    if not cpus or min(cpus) < 0:
        raise argparse.ArgumentTypeError(f"--cpus {text!r}: expected CPU numbers like 1 or 0,1")
    return cpus


def _collect_between_ticks() -> None:
    """What the disabled automatic collector would do now, run after a tick's command went
    out: the young generation past its threshold, an older one with it when due."""
    young, middle, old = gc.get_count()
    if young <= GC_THRESHOLDS[0]:
        return
    if middle <= GC_THRESHOLDS[1]:
        gc.collect(0)
    elif old <= GC_THRESHOLDS[2]:
        gc.collect(1)
    else:
        gc.collect(2)


def _plan_payload(info: Any) -> bytes:
    """The ``plan`` message of the service's current plan (``ControlService.plan_info``): what
    the controller publishes when it changes and answers on its ``plan`` queryable."""
    from transport.messages import Plan, encode

    plan = Plan.new(
        raw=info.raw.tolist(),
        curve=info.curve.tolist(),
        duration_s=info.duration_s,
        length_m=info.length_m,
        goal=info.goal.tolist(),
        plan_seq=info.version,
    )
    return encode(plan)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``veer controller``."""
    parser.add_argument("--robot", choices=ROBOTS, required=True, help="the robot")
    parser.add_argument("--scenario", required=True, help="a shipped scenario or a .toml path")
    parser.add_argument("--law", default=None, help="override the scenario's law")
    parser.add_argument("--mode", choices=("full", "reduced"), default=None, help="mode")
    parser.add_argument("--solver", default=None, help="QP solver of qp/hqp/mink")
    parser.add_argument(
        "--no-obstacles",
        action="store_true",
        help="run without any obstacle source (warns: nothing is watched)",
    )
    parser.add_argument("--enable", action="store_true", help="start enabled (default: hold)")
    parser.add_argument(
        "--tracker-transform",
        default=None,
        metavar="FILE",
        help="JSON/TOML 4x4 T_base_tracker: accept obstacles in frame 'tracker'",
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="exit 0 after this many seconds"
    )
    parser.add_argument(
        "--realtime-priority",
        type=_priority,
        default=REALTIME_PRIORITY,
        metavar="N",
        help="SCHED_FIFO priority 1-99 of the control and network threads where permitted "
        f"(else logged, normal scheduling); 0: leave the scheduling (default {REALTIME_PRIORITY})",
    )
    parser.add_argument(
        "--cpu-latency-us",
        type=_latency,
        default=None,
        metavar="US",
        help="while the node runs, keep every CPU out of idle states slower than this to wake "
        "(/dev/cpu_dma_latency, needs root; 0: CPUs poll when idle, costing power or a VM "
        "host's CPU); default: no request",
    )
    parser.add_argument(
        "--cpus",
        type=_cpu_list,
        default=None,
        metavar="LIST",
        help="bind the node to these CPUs, e.g. 1 or 0,1 (default: every CPU it may use)",
    )
    add_session_arguments(parser)


class _Queries:
    """Answers config / goal / plan queries on its own thread.

    One thread per queryable blocks in its ring's ``recv()`` (GIL released) and hands the
    queries to the worker through a queue, so nothing polls: the control thread is not
    interrupted by a worker waking every few milliseconds to look for queries.
    """

    def __init__(self, session: Any, keys: Any, service: Any, ratelog: Any) -> None:
        import zenoh

        self.keys = keys
        self.service = service
        self.ratelog = ratelog
        self.rejected = 0
        self._qs = {
            "config": session.declare_queryable(keys.config, zenoh.handlers.RingChannel(32)),
            "goal": session.declare_queryable(keys.goal, zenoh.handlers.RingChannel(32)),
            "plan": session.declare_queryable(keys.plan, zenoh.handlers.RingChannel(32)),
        }
        self._inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._pumps = [
            threading.Thread(
                target=self._pump, args=(kind, q.handler), name=f"query {kind}", daemon=True
            )
            for kind, q in self._qs.items()
        ]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="queries", daemon=True)

    def start(self) -> None:
        for pump in self._pumps:
            pump.start()
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=PLAN_JOIN_S)
        for q in self._qs.values():
            q.undeclare()  # ends the pumps' recv()
        for pump in self._pumps:
            pump.join(timeout=1.0)

    def _pump(self, kind: str, handler: Any) -> None:
        import zenoh

        while True:
            try:
                query = handler.recv()
            except zenoh.ZError:
                return  # undeclared, or the session closed
            self._inbox.put((kind, query))

    def _loop(self) -> None:
        from controller.realtime import normal_thread

        normal_thread()  # building a law or planning a goal may take long: not real-time
        while not self._stop.is_set():
            try:
                kind, query = self._inbox.get(timeout=QUERY_WAIT_S)
            except queue.Empty:
                continue
            self._answer(kind, query)

    def _answer(self, kind: str, query: Any) -> None:
        from controller.errors import ConfigError, PlanningError
        from controller.service import planning_error_text
        from transport.messages import (
            MessageError,
            decode_goal,
            decode_json_object,
        )
        from transport.nodes import error_reply, ok_reply, reply

        key = getattr(self.keys, kind)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            if kind == "config":
                changes = decode_json_object(payload)
                data = (
                    self.service.get_config()
                    if changes is None
                    else self.service.apply_config(changes)
                )
                out = ok_reply(data)
            elif kind == "goal":
                out = ok_reply(self.service.request_goal(decode_goal(payload)))
            else:
                info = self.service.plan_info
                if info is None:
                    out = error_reply("plan", None, "a plan (none yet)", "no plan yet")
                else:
                    out = _plan_payload(info)
        except MessageError as e:
            self.rejected += 1
            self.ratelog.log(f"{kind}-bad", "refused %s query: %s", kind, e)
            out = error_reply(e.field, None, e.reason, str(e))
        except ConfigError as e:
            self.ratelog.log(f"{kind}-config", "refused %s query: %s", kind, e)
            out = error_reply(e.field, e.value, e.valid, str(e))
        except PlanningError as e:
            out = error_reply(
                "position",
                [round(float(x), 4) for x in e.position_m],
                "a goal the planner reaches",
                planning_error_text(e),
            )
        reply(query, key, out)


def take_obstacles(
    service: Any, keys: Any, key: str, payload: bytes, arrival: float, ratelog: Any
) -> bool:
    """Decode one sample of the obstacles wildcard and hand it to ``service``.

    The node's whole input path for obstacles, zenoh-free so that a lockstep test runs the
    very same code. A source's control key (matched by the wildcard) is ignored; a payload
    that does not decode is counted (``service.reject``) and logged, as is a frame the
    service refuses (counted by the service).

    Returns:
        Whether the service took the message.
    """
    from controller.service import ServiceInputError
    from transport.errors import KeyExprError
    from transport.messages import MessageError, decode_obstacles

    try:
        source = keys.source_of(key)
    except KeyExprError:
        return False  # a source's control key, matched by the wildcard
    try:
        service.on_obstacles(source, decode_obstacles(payload), arrival)
    except MessageError as e:
        service.reject()
        ratelog.log("obstacles", "refused obstacles on %s: %s", key, e)
        return False
    except ServiceInputError as e:
        ratelog.log("obstacles-frame", "refused obstacles on %s: %s", key, e)
        return False
    return True


def take_servo(service: Any, payload: bytes, arrival: float, ratelog: Any) -> bool:
    """Decode one servo payload and hand it to ``service`` (refusals counted and logged)."""
    from transport.messages import MessageError, decode_servo

    try:
        service.on_servo(decode_servo(payload), arrival)
    except MessageError as e:
        service.reject()
        ratelog.log("servo", "refused servo: %s", e)
        return False
    return True


def take_state(
    service: Any, payload: bytes, arrival: float, ratelog: Any
) -> tuple[Any, float] | None:
    """Decode one joint_state payload and tick ``service`` on it.

    Returns:
        (the :class:`controller.service.ServiceTick`, the state's ``stamp`` s), or None when
        the payload was refused (counted and logged).
    """
    import numpy as np

    from controller.service import ServiceInputError
    from transport.messages import MessageError, decode_joint_state

    try:
        msg = decode_joint_state(payload, n=service.robot.nq)
        out = service.on_joint_state(np.asarray(msg.q), arrival, np.asarray(msg.dq))
    except MessageError as e:
        service.reject()
        ratelog.log("joint_state", "refused joint_state: %s", e)
        return None
    except ServiceInputError as e:
        ratelog.log("joint_state-q", "refused joint_state: %s", e)
        return None
    return out, msg.stamp


PLAN_JOIN_S = 6.0


def run(args: argparse.Namespace) -> int:
    """Run the controller node until SIGINT/SIGTERM (or ``--duration``)."""
    import math

    import numpy as np

    from controller.errors import ConfigError, VeerError
    from controller.realtime import enter_realtime, keep_heap
    from controller.service import ControlService, load_tracker_transform
    from transport.channels import (
        FifoSubscriber,
        LatestSubscriber,
        Liveliness,
        RateLimitedLog,
        declare_alive,
    )
    from transport.messages import JointCommand, Telemetry, encode
    from transport.nodes import node_keys, session_config, stop_event
    from transport.nodes._memtrace import MemProbe
    from transport.nodes._pathtrace import PathTrace
    from transport.session import open_session

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    stop = stop_event()
    ratelog = RateLimitedLog(log, period_s=5.0)
    if args.no_obstacles:
        log.warning("--no-obstacles: no obstacle source is required, nothing is watched")
    try:
        T = (
            None
            if args.tracker_transform is None
            else load_tracker_transform(args.tracker_transform)
        )
        service = ControlService(
            args.robot,
            args.scenario,
            law=args.law,
            mode=args.mode,
            solver=args.solver,
            enabled=args.enable,
            no_obstacles=args.no_obstacles,
            tracker_transform=T,
        )
    except VeerError as e:
        log.error("%s", e)
        return 2
    heap_kept = keep_heap()  # before the first tick: large freed blocks stay for reuse
    keys = node_keys(args)
    n = service.robot.nq
    try:
        # Before the session opens, so that zenoh's network threads inherit it.
        rt = enter_realtime(
            args.realtime_priority,
            lock_memory=args.realtime_priority > 0,
            cpus=args.cpus,
            cpu_latency_us=args.cpu_latency_us,
        )
    except ValueError as e:
        service.close()
        log.error("%s", e)
        return 2
    session = open_session(session_config(args))
    token = declare_alive(session, keys, "controller")
    # Woken as soon as a joint state arrives (no polling delay); the timeout is the
    # fallback telemetry period.
    state_sub = LatestSubscriber(session, keys.joint_state, wake=True)
    # Taken as they arrive, while the loop waits for a state (it wakes it).
    obs_sub = FifoSubscriber(session, keys.obstacles_wildcard, capacity=512, notify=state_sub.wake)
    servo_sub = FifoSubscriber(session, keys.servo, capacity=64)
    live = Liveliness(session, keys)
    cmd_pub = session.declare_publisher(keys.joint_command, express=True)
    tel_pub = session.declare_publisher(keys.telemetry)
    plan_pub = session.declare_publisher(keys.plan)
    queries = _Queries(session, keys, service, ratelog)
    queries.start()
    probe = MemProbe()  # off unless VEER_MEMTRACE is set
    trace = PathTrace.from_env()  # off unless VEER_PATHTRACE is set
    seq = 0
    tel_seq = 0
    plan_version = 0
    last_stamp = 0.0
    t_end = math.inf if args.duration is None else time.monotonic() + args.duration
    log.info(
        "controller %s on %s: %s, %s, heap %s, %s",
        args.robot,
        keys.root,
        service.scenario.name,
        "enabled" if args.enable else "disabled (hold)",
        "kept (mallopt)" if heap_kept else "default (mallopt unavailable)",
        rt.describe(),
    )

    def drain_inputs() -> None:
        for ev in live.poll():
            service.on_liveliness(ev.node, ev.alive, ev.arrival)
        for rec in obs_sub.drain():
            if rec.kind == "put":
                take_obstacles(service, keys, rec.key, rec.payload, rec.arrival, ratelog)
        for rec in servo_sub.drain():
            take_servo(service, rec.payload, rec.arrival, ratelog)

    def publish_telemetry(fields: dict[str, Any]) -> None:
        nonlocal tel_seq
        fields = dict(fields)
        fields["counters"] = {
            **fields["counters"],
            "rejected_messages": fields["counters"]["rejected_messages"] + queries.rejected,
        }
        fields["plan_seq"] = plan_version or None  # the last plan published, if any
        tel_pub.put(encode(Telemetry.new(seq=tel_seq, **fields)))
        tel_seq += 1

    def publish_command(dq: np.ndarray) -> None:
        nonlocal seq
        cfg = service.controller.config
        if not np.isfinite(dq).all():  # never a non-finite command
            dq = np.zeros(n)
        cmd_pub.put(
            encode(
                JointCommand.new(
                    seq=seq, dq=dq.tolist(), mode=cfg.mode, law=cfg.law, state_stamp=last_stamp
                )
            )
        )
        seq += 1

    def tick_on(polled: Any) -> bool:
        nonlocal last_stamp, plan_version
        service.counters["skipped_states"] += polled.skipped
        t0 = time.perf_counter()
        m0 = time.monotonic()
        c0 = time.thread_time() if trace.enabled else 0.0
        taken = take_state(service, polled.sample.payload, polled.sample.arrival, ratelog)
        if taken is None:
            return False
        out, last_stamp = taken
        c1 = time.thread_time() if trace.enabled else 0.0
        t1 = time.perf_counter()
        publish_command(out.dq)
        t2 = time.perf_counter()
        publish_telemetry(out.telemetry)
        if trace.enabled:
            trace.add(
                last_stamp,
                polled.sample.arrival,
                m0,
                m0 + (t1 - t0),
                m0 + (t2 - t0),
                time.monotonic(),
                out.output.timings.total_us,
                (c1 - c0) * 1e6,
                polled.skipped,
            )
        if probe.enabled:
            # Transport costs outside the tick: state published → taken out of the ring
            # (same clock on one machine), decoding and the service around the tick, the
            # command's encode + put, the telemetry's.
            t3 = time.perf_counter()
            tick_us = out.telemetry["tick_us"]
            probe.time_us("state_to_take", (time.time() - (t3 - t0) - last_stamp) * 1e6)
            probe.time_us("tick", tick_us)
            probe.time_us("take_state_minus_tick", (t1 - t0) * 1e6 - tick_us)
            probe.time_us("publish_command", (t2 - t1) * 1e6)
            probe.time_us("publish_telemetry", (t3 - t2) * 1e6)
        info = service.plan_info
        if info is not None and info.version != plan_version:
            plan_version = info.version
            plan_pub.put(_plan_payload(info))
        return True

    # The garbage collector stays out of the ticks: what start-up built is frozen (never
    # scanned again), automatic collection is off, and the collector runs right after a
    # command went out, with the standard thresholds (or in full while no state arrives).
    gc.collect()
    gc.freeze()
    gc.disable()
    # A helper thread that holds the GIL when a state arrives (the planner, at normal
    # priority) gives it up within this, not Python's default 5 ms.
    sys.setswitchinterval(GIL_SWITCH_S)
    try:
        idle_due = time.monotonic() + IDLE_PERIOD_S
        while not stop.is_set() and time.monotonic() < t_end:
            probe.maybe_dump()
            polled = state_sub.recv(max(0.0, idle_due - time.monotonic()))
            drain_inputs()
            if polled.sample is None:
                if polled.woken and time.monotonic() < idle_due:
                    continue  # obstacles came and were taken: wait on for the state
                publish_telemetry(service.idle_telemetry(time.monotonic()))
                gc.collect()
                idle_due = time.monotonic() + IDLE_PERIOD_S
                continue
            tick_on(polled)
            # What came in during the tick is taken now, before the next state arrives.
            drain_inputs()
            _collect_between_ticks()
            idle_due = time.monotonic() + IDLE_PERIOD_S
        # Shutdown: decelerate on the states that still arrive, then a zero command.
        service.stop()
        deadline = time.monotonic() + SHUTDOWN_S
        while time.monotonic() < deadline:
            polled = state_sub.recv(0.1)
            drain_inputs()
            if polled.sample is None:
                if polled.woken:
                    continue
                break
            if tick_on(polled) and not service.dq_prev.any():
                break
        publish_command(np.zeros(n))
        log.info("controller stopped after %d commands", seq)
    except ConfigError as e:
        log.error("%s", e)
        return 1
    finally:
        trace.save()
        gc.enable()
        queries.close()
        service.close()
        for closable in (state_sub, obs_sub, servo_sub, live):
            closable.close()
        token.undeclare()
        session.close()
    return 0
