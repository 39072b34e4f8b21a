"""``veer plot FILE.mcap --out DIR``: the figures of a scenario run, from a recording.

Builds a :class:`controller.sim.run.RunResult` from the recorded telemetry (q, dq, tool pose,
min distance, closest region, slack, tick time, supervisor verdicts), the obstacles (base
frame, sample-and-hold at each telemetry message) and the last plan (goal, raw APF path), and
draws it with :func:`controller.report.plots.plot_run`: ``joints.png``, ``cartesian.png``,
``distance.png``. A recording holds no reference sample, so the reference curves are left
empty (NaN). The safety band is ``--scenario``'s gains when given, else the defaults of
:class:`controller.params.ControlParams`.

Time axis: the telemetry stamps (the controller's clock) from the first telemetry message.
Obstacles are placed on it by arrival time at the recorder (one clock for every key).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from transport import messages as m
from transport.errors import TransportError
from transport.nodes import run_main

if TYPE_CHECKING:
    from controller.sim.run import RunResult

log = logging.getLogger(__name__)

FIGURES = ("joints.png", "cartesian.png", "distance.png")


class PlotInputError(TransportError, ValueError):
    """A recording that cannot be plotted.

    Attributes:
        field: ``"telemetry"`` (none valid, or joints of varying length) or ``"robot"``.
        value: The offending value.
    """

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"invalid {field}={value!r}: {reason}")


def _tool_z(pose: Sequence[float]) -> list[float]:
    """The z axis of the tool, from a pose (x, y, z, qw, qx, qy, qz)."""
    w, x, y, z = pose[3:7]
    return [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]


def run_result_from_recording(
    path: Path | str, *, robot: str | None = None, scenario: str | None = None
) -> RunResult:
    """The RunResult equivalent of a ``veer record`` file.

    Args:
        path: The MCAP file.
        robot: Robot name to load for joint speed limits and region names; None: limits
            unknown (inf) and regions as the telemetry names them.
        scenario: A scenario (name or .toml) whose name, robot and gains label the figures.

    Raises:
        PlotInputError: No valid telemetry, or its joint count changes.
        RecordingError: The file is not a readable recording.
    """
    import numpy as np

    from controller.params import ControlParams
    from controller.sim.run import RunResult
    from controller.sim.scenario import Scenario, load_scenario
    from controller.supervisor import EventLog
    from transport.nodes.replay import read_messages

    tele: list[tuple[int, m.Telemetry]] = []
    obstacle_msgs: list[tuple[int, str, m.Obstacles]] = []
    plan: m.Plan | None = None
    rejected = 0
    for rec in read_messages(path, kinds=("telemetry", "obstacles", "plan")):
        try:
            if rec.kind == "telemetry":
                tele.append((rec.log_time_ns, m.decode_telemetry(rec.payload)))
            elif rec.kind == "plan":
                plan = m.decode_plan(rec.payload)
            else:
                obs = m.decode_obstacles(rec.payload)
                if obs.frame == "base":
                    obstacle_msgs.append((rec.log_time_ns, rec.source or "default", obs))
        except m.MessageError:
            rejected += 1
    if rejected:
        log.warning("%d recorded messages were not valid and are left out", rejected)
    if not tele:
        raise PlotInputError("telemetry", str(path), "at least one valid Telemetry message")
    n = len(tele[0][1].q)
    if any(len(t.q) != n or len(t.dq) != n for _, t in tele):
        raise PlotInputError("telemetry", str(path), f"q and dq of {n} joints in every message")

    stamps = np.array([t.stamp for _, t in tele])
    t_s = stamps - stamps[0]
    log_t = np.array([lt for lt, _ in tele], dtype=np.int64)
    q = np.array([t.q for _, t in tele], dtype=float).reshape(len(tele), n)
    dq = np.array([t.dq for _, t in tele], dtype=float).reshape(len(tele), n)
    pose = np.array([t.tool_pose for _, t in tele], dtype=float)
    dist = np.array([np.inf if t.min_dist_m is None else t.min_dist_m for _, t in tele])

    sc = load_scenario(scenario) if scenario else None
    robot_name = robot or (sc.robot if sc else "recorded")
    if robot or sc:
        from robots import load_robot

        model = load_robot(robot_name, tool=None if robot else sc.tool)  # type: ignore[union-attr]
        if model.nq != n:
            raise PlotInputError("robot", robot_name, f"a robot of {n} joints (the telemetry's)")
        regions = tuple(model.region_names)
        limits = model.dq_max_rad_s.copy()
    else:
        regions = tuple(dict.fromkeys(t.closest_region for _, t in tele if t.closest_region))
        limits = np.full(n, np.inf)
    region_index = {name: i for i, name in enumerate(regions)}
    closest = np.array([region_index.get(t.closest_region or "", -1) for _, t in tele])

    # Obstacles: the latest message of each source at each telemetry arrival, by id.
    ids: dict[str, int] = {}
    for _, source, obs in obstacle_msgs:
        for ob in obs.obstacles:
            ids.setdefault(f"{source}:{ob.id}", len(ids))
    obstacles = np.full((len(tele), len(ids), 4), np.nan)
    latest: dict[str, m.Obstacles] = {}
    k = 0
    for i, lt in enumerate(log_t):
        while k < len(obstacle_msgs) and obstacle_msgs[k][0] <= lt:
            latest[obstacle_msgs[k][1]] = obstacle_msgs[k][2]
            k += 1
        for source, obs in latest.items():
            for ob in obs.obstacles:
                obstacles[i, ids[f"{source}:{ob.id}"]] = (*ob.position, ob.radius)

    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.002
    dt = dt if dt > 0 else 0.002
    events = EventLog()
    for ti, (_, t) in zip(t_s, tele, strict=True):
        if t.supervisor != "ok":
            events.record(float(ti), {"supervisor": t.supervisor}, dt)
    last = tele[-1][1]
    mode = last.mode if last.mode in ("full", "reduced") else "full"
    goal = np.array(plan.goal if plan else [np.nan] * 3, dtype=float)
    if sc is None:
        sc = Scenario(
            name=last.scenario or Path(path).stem,
            description=f"recorded in {Path(path).name}",
            robot=robot_name,
            tool=None,
            mode=mode,  # type: ignore[arg-type]
            law=last.law,
            solver=last.solver,
            duration_s=float(t_s[-1]),
            dt_s=dt,
            q_start_rad=q[0].copy(),
            goal_position_m=goal,
            goal_offset_m=None,
            v_max_m_s=0.0,
            a_max_m_s2=0.0,
            t_hold_s=0.0,
            static_obstacles=(),
            obstacles=(),
            params=ControlParams(),
            source=str(path),
        )
    nan3 = np.full((len(tele), 3), np.nan)
    return RunResult(
        scenario=sc,
        law=last.law,
        solver=last.solver,
        safety_filter=True,
        t_s=t_s,
        q_rad=q,
        dq_rad_s=dq,
        ee_m=pose[:, :3].copy(),
        ref_m=nan3,
        tool_z=np.array([_tool_z(p) for p in pose]),
        ref_z=nan3.copy(),
        obstacles=obstacles,
        obstacle_ids=tuple(ids),
        min_dist_m=dist,
        closest_region=closest,
        slack=np.array([t.slack for _, t in tele]),
        filter_correction=np.zeros(len(tele)),
        tick_us=np.array([t.tick_us for _, t in tele]),
        events=events,
        goal_m=goal,
        plan_raw_m=np.array(plan.raw if plan else np.empty((0, 3)), dtype=float).reshape(-1, 3),
        robot_name=robot_name,
        joint_speed_limit_rad_s=limits,
        region_names=regions,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``veer plot``."""
    parser.add_argument("file", type=Path, help="a recording made by veer record")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default FILE stem)")
    parser.add_argument("--robot", default=None, help="robot model for limits and region names")
    parser.add_argument("--scenario", default=None, help="scenario whose gains set the band")


def run(args: argparse.Namespace) -> int:
    """Write the figures of ``args.file`` into ``args.out``."""
    from controller.report.plots import plot_run

    result = run_result_from_recording(args.file, robot=args.robot, scenario=args.scenario)
    out = args.out or args.file.with_suffix("")
    out.mkdir(parents=True, exist_ok=True)
    paths = plot_run(result, out)
    finite = result.min_dist_m[result.min_dist_m < float("inf")]
    dist = f"{finite.min():.3f} m" if finite.size else "n/a"
    print(
        f"{args.file.name}: {result.t_s.size} telemetry messages over {result.t_s[-1]:.2f} s, "
        f"{len(result.obstacle_ids)} obstacle(s), min distance {dist}; "
        f"wrote {', '.join(str(p) for p in paths)}"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m transport.nodes.plot``: the command without ``veer``."""
    return run_main("veer plot", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
