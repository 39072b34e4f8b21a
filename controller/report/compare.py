"""``veer compare``: every scenario under every law (and solver), one table."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.errors import ConfigError
from controller.laws import LAW_NAMES, LAWS
from controller.report.metrics import compute_metrics, ee_error_mm, free_ticks
from controller.report.plots import plot_laws_side_by_side
from controller.sim.run import RunResult, run_scenario
from controller.sim.scenario import load_scenario, scenario_names


def _split(arg: str) -> list[str]:
    return [x.strip() for x in arg.split(",") if x.strip()]


def resolve_runs(
    scenarios: str, laws: str, solvers: str | None
) -> list[tuple[str, str, str | None]]:
    """Expand the command-line selections into ``(scenario, law, solver)`` triples.

    ``scenarios="paper"`` selects every shipped ``paper-*`` scenario, ``"adv"`` every
    adversarial ``adv-*`` one. A law that
    takes no solver (``dls``) runs once; the others once per solver (their own
    default when ``solvers`` is None).

    Raises:
        ConfigError: On an unknown scenario, law or solver, listing the valid ones.
    """
    from controller.solvers import available_solvers

    shipped = scenario_names()
    groups = ("paper", "adv")
    names = (
        [n for n in shipped if n.startswith(scenarios + "-")]
        if scenarios in groups
        else _split(scenarios)
    )
    for name in names:
        if name not in shipped and not name.endswith(".toml"):
            raise ConfigError("--scenarios", name, "paper, adv, or " + ", ".join(shipped))
    law_list = _split(laws)
    for law in law_list:
        if law not in LAW_NAMES:
            raise ConfigError("--laws", law, ", ".join(LAW_NAMES))
    solver_list: list[str | None] = [None]
    if solvers is not None:
        solver_list = list(_split(solvers))
        for s in solver_list:
            if s not in available_solvers():
                raise ConfigError("--solvers", s, ", ".join(available_solvers()))
    runs = []
    for name in names:
        for law in law_list:
            for solver in solver_list if LAWS[law].takes_solver else [None]:
                runs.append((name, law, solver))
    return runs


def _fmt(x: Any, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """One readable table: safety, tracking, smoothness and speed of every run."""
    head = (
        "| scenario | law | solver | min dist [m] | inside d_s [s] | max q̇ / limit | "
        "EE rms free [mm] | EE rms [mm] | EE max [mm] | tilt max [°] | RMS jerk [rad/s³] | "
        "goal [s] | tick p50/p99 [µs] | filtered ticks / max corr [rad/s] | "
        "longest stop [s] | events |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        ratio = max(
            s / lim
            for s, lim in zip(r["max_joint_speed_rad_s"], r["joint_speed_limit_rad_s"], strict=True)
        )
        events = sorted({e["kind"] for e in r["supervisor_events"]})
        lines.append(
            f"| {r['scenario']} | {r['law']} | {r['solver'] or '—'} | "
            f"{_fmt(r['min_distance_m'], '.3f')} | {r['time_inside_safety_s']:.3f} | {ratio:.2f} | "
            f"{_fmt(r.get('ee_position_error_free_common_rms_mm'), '.4f')} | "
            f"{r['ee_position_error_rms_mm']:.2f} | "
            f"{r['ee_position_error_max_mm']:.1f} | {r['tilt_deviation_max_deg']:.2f} | "
            f"{r['rms_jerk_rad_s3']:.2f} | {_fmt(r['time_to_goal_s'], '.2f')} | "
            f"{r['tick_time_us']['p50']:.0f}/{r['tick_time_us']['p99']:.0f} | "
            f"{_filter_cell(r)} | {r['protective_stop_longest_s']:.3f} | "
            f"{', '.join(events) or '—'} |"
        )
    return head + "\n".join(lines) + "\n"


def _filter_cell(row: dict[str, Any]) -> str:
    if not row["safety_filter"]:
        return "off"
    return f"{row['filter_ticks']} / {row['filter_max_correction_rad_s']:.3f}"


def _add_common_free_error(rows: list[dict[str, Any]], results: list[RunResult]) -> None:
    """Add ``ee_position_error_free_common_rms_mm`` to every row (``rows[i]`` of ``results[i]``).

    Each run's own "free" ticks depend on how close that law let the obstacle come, so
    the laws are compared on the ticks that are free in every run of the scenario.
    """
    common: dict[str, np.ndarray] = {}
    for result in results:
        name = result.scenario.name
        mask = free_ticks(result)
        common[name] = mask if name not in common else common[name] & mask
    for row, result in zip(rows, results, strict=True):
        err = ee_error_mm(result)[common[result.scenario.name]]
        row["ee_position_error_free_common_rms_mm"] = (
            float(np.sqrt(np.mean(err**2))) if err.size else None
        )


def _progress(i: int, total: int, label: str) -> None:
    width = 30
    done = int(width * i / total)
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {i}/{total} {label:40s}")
    sys.stderr.flush()


def run_compare(
    scenarios: str, laws: str, solvers: str | None, out: Path, *, safety_filter: bool = True
) -> int:
    """Run the comparison and write ``compare.json``, ``compare.md`` and per-scenario plots.

    ``safety_filter=False`` runs every law raw (``--no-filter``), for experiments.
    """
    runs = resolve_runs(scenarios, laws, solvers)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    results: list[RunResult] = []
    by_scenario: dict[str, list[RunResult]] = {}
    for i, (name, law, solver) in enumerate(runs):
        _progress(i, len(runs), f"{name} {law}{'/' + solver if solver else ''}")
        result = run_scenario(
            load_scenario(name), law=law, solver=solver, safety_filter=safety_filter
        )
        rows.append(compute_metrics(result))
        results.append(result)
        by_scenario.setdefault(name, []).append(result)
    _progress(len(runs), len(runs), "done")
    sys.stderr.write("\n")
    _add_common_free_error(rows, results)
    (out / "compare.json").write_text(json.dumps(rows, indent=2) + "\n")
    table = markdown_table(rows)
    (out / "compare.md").write_text(table)
    for name, results in by_scenario.items():
        plot_laws_side_by_side(results, out / f"{name}.png")
    print(table)
    print(f"wrote {out}/compare.json, compare.md and {len(by_scenario)} plot(s)")
    return 0
