"""The ``veer`` command line."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from controller.errors import VeerError
from controller.params import MODES


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _law_names() -> tuple[str, ...]:
    from controller.laws import LAW_NAMES

    return LAW_NAMES


def _solver_names() -> tuple[str, ...]:
    from controller.solvers import available_solvers

    return available_solvers()


def build_parser() -> argparse.ArgumentParser:
    """The full ``veer`` argument parser."""
    parser = _Parser(prog="veer", description="Whole-body velocity control that dodges obstacles.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    scen = sub.add_parser("scenario", help="list or run the scenarios")
    scen_sub = scen.add_subparsers(dest="action", required=True, parser_class=_Parser)
    scen_sub.add_parser("list", help="list the shipped scenarios")
    run = scen_sub.add_parser("run", help="run one scenario in simulation")
    run.add_argument("name", help="a shipped scenario name or a .toml path")
    run.add_argument("--law", choices=_law_names(), help="override the scenario's law")
    run.add_argument("--solver", choices=_solver_names(), help="QP solver of qp/hqp/mink")
    run.add_argument("--mode", choices=MODES, help="override the scenario's mode")
    run.add_argument("--out", type=Path, help="output folder (default out/NAME)")
    run.add_argument(
        "--no-filter",
        action="store_true",
        help="run the law raw: no safety filter, uniform scaling and protective stop only",
    )

    plan = sub.add_parser("plan", help="off-line planner only: APF path and its Bézier fit")
    plan.add_argument("name", nargs="?", default="paper-fig4", help="scenario (default paper-fig4)")
    plan.add_argument("--out", type=Path, help="output folder (default out/NAME-plan)")

    cmp_ = sub.add_parser("compare", help="run scenarios under several laws and solvers")
    cmp_.add_argument(
        "--scenarios", default="paper", help="'paper', 'adv' or comma-separated names"
    )
    cmp_.add_argument("--laws", default="dls,qp,hqp,mink", help="comma-separated laws")
    cmp_.add_argument("--solvers", default=None, help="comma-separated QP solvers (default: one)")
    cmp_.add_argument("--out", type=Path, required=True, help="output folder")
    cmp_.add_argument("--no-filter", action="store_true", help="run every law raw")
    _add_nodes(sub)
    return parser


#: Node runners outside ``transport`` (nothing else may import ``web``; this module may).
_OTHER_NODES: dict[str, str] = {"web": "web.node"}


def _add_nodes(sub: argparse._SubParsersAction) -> None:
    """One sub-command per node runner of :data:`transport.nodes.NODES`, and the web page."""
    from transport.nodes import NODES

    for command, module_path in {**NODES, **_OTHER_NODES}.items():
        module = importlib.import_module(module_path)
        doc = (module.__doc__ or "").strip().splitlines()
        summary = doc[0].split("``: ", 1)[-1] if doc else command
        node = sub.add_parser(command, help=summary, description=(module.__doc__ or None))
        module.add_arguments(node)
        node.set_defaults(_node=module)


def _cmd_list() -> int:
    from controller.sim.scenario import load_scenario, scenario_names

    for name in scenario_names():
        sc = load_scenario(name)
        print(f"{name:20s} {sc.robot:7s} {sc.mode:8s} {sc.description}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from controller.report.metrics import compute_metrics, write_trajectory_csv
    from controller.report.plots import plot_run
    from controller.sim.run import run_scenario
    from controller.sim.scenario import load_scenario

    sc = load_scenario(args.name)
    out = args.out or Path("out") / sc.name
    out.mkdir(parents=True, exist_ok=True)
    result = run_scenario(
        sc, law=args.law, solver=args.solver, mode=args.mode, safety_filter=not args.no_filter
    )
    metrics = compute_metrics(result)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    write_trajectory_csv(result, out / "trajectory.csv")
    plot_run(result, out)
    print(summary_line(metrics))
    print(f"wrote {out}/metrics.json, trajectory.csv, joints.png, cartesian.png, distance.png")
    return 0


def summary_line(m: dict) -> str:
    """A short human summary of one run's metrics."""
    md = m["min_distance_m"]
    solver = f"/{m['solver']}" if m["solver"] else ""
    dist = f"{md:.3f} m" if md is not None else "n/a"
    goal = f"reached at {m['time_to_goal_s']:.2f} s" if m["goal_reached"] else "NOT reached"
    return (
        f"{m['scenario']}: {m['robot']} {m['mode']} {m['law']}{solver} | "
        f"min distance {dist} "
        f"(d_s {m['safety_distance_m']} m, inside {m['time_inside_safety_s']:.3f} s) | "
        f"max |dq| {max(m['max_joint_speed_rad_s']):.3f} rad/s | "
        f"EE error rms {m['ee_position_error_rms_mm']:.1f} mm "
        f"max {m['ee_position_error_max_mm']:.1f} mm | "
        f"tilt max {m['tilt_deviation_max_deg']:.2f} deg | "
        f"goal {goal} | "
        f"tick p50 {m['tick_time_us']['p50']:.0f} us p99 {m['tick_time_us']['p99']:.0f} us"
    )


def _cmd_plan(args: argparse.Namespace) -> int:
    from controller.report.planner_plot import plot_plan
    from controller.sim.scenario import load_scenario, plan_scenario
    from robots import load_robot

    sc = load_scenario(args.name)
    robot = load_robot(sc.robot, tool=sc.tool)
    plan_result, _ = plan_scenario(sc, robot)
    out = args.out or Path("out") / f"{sc.name}-plan"
    out.mkdir(parents=True, exist_ok=True)
    png = out / "plan.png"
    plot_plan(
        plan_result, list(sc.static_obstacles), png, title=f"{sc.name}: APF path and Bézier fit"
    )
    print(
        f"{sc.name}: APF path {len(plan_result.raw_path)} points, "
        f"{len(plan_result.curve.pieces)} Bézier piece(s), "
        f"duration {plan_result.reference.duration_s:.2f} s; wrote {png}"
    )
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from controller.report.compare import run_compare

    return run_compare(
        args.scenarios, args.laws, args.solvers, args.out, safety_filter=not args.no_filter
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``veer`` console script."""
    args = build_parser().parse_args(argv)
    node = getattr(args, "_node", None)
    try:
        if node is not None:
            return node.run(args)
        if args.command == "scenario":
            return _cmd_list() if args.action == "list" else _cmd_run(args)
        if args.command == "plan":
            return _cmd_plan(args)
        return _cmd_compare(args)
    except VeerError as exc:
        print(f"veer: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
