"""The ``veer`` command line, in process (``controller.cli.main``) and as the console script."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.report.metrics import METRIC_KEYS
from controller.sim.scenario import load_scenario, scenario_names

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _veer() -> list[str]:
    """The installed console script next to this interpreter, else ``python -m controller.cli``."""
    script = Path(sys.executable).with_name("veer")
    found = shutil.which("veer", path=str(script.parent))
    return [found] if found else [sys.executable, "-m", "controller.cli"]


def _run_veer(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [*_veer(), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path
    assert len(data) > 1000, path  # an actual figure, not an empty canvas


@pytest.fixture(scope="module")
def test3_run(tmp_path_factory) -> Path:
    """``veer scenario run paper-test3 --out DIR``, in process, once for this module."""
    out = tmp_path_factory.mktemp("run") / "paper-test3"
    assert main(["scenario", "run", "paper-test3", "--out", str(out)]) == 0
    return out


def test_scenario_list_names_every_shipped_scenario(capsys) -> None:
    assert main(["scenario", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list(scenario_names())
    for line, name in zip(lines, scenario_names(), strict=True):
        sc = load_scenario(name)
        assert line.split()[1:3] == [sc.robot, sc.mode]


def test_console_script_lists_the_scenarios(tmp_path: Path) -> None:
    proc = _run_veer("scenario", "list", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    listed = [line.split()[0] for line in proc.stdout.splitlines()]
    assert listed == list(scenario_names())


def test_run_writes_metrics_with_every_key(test3_run: Path) -> None:
    metrics = json.loads((test3_run / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["scenario"] == "paper-test3"
    assert metrics["law"] == "dls" and metrics["solver"] is None
    assert metrics["mode"] == "reduced" and metrics["robot"] == "ur5"
    assert metrics["time_inside_safety_s"] == 0.0


def test_run_writes_the_documented_trajectory_csv(test3_run: Path) -> None:
    sc = load_scenario("paper-test3")
    with (test3_run / "trajectory.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    header = ["t"] + [f"q{i}" for i in range(1, 7)] + [f"dq{i}" for i in range(1, 7)]
    header += ["ee_x", "ee_y", "ee_z", "ref_x", "ref_y", "ref_z"]
    header += ["obs1_x", "obs1_y", "obs1_z", "obs1_radius"]
    assert rows[0] == header
    table = np.array(rows[1:], dtype=float)
    assert table.shape == (round(sc.duration_s / sc.dt_s) + 1, len(header))
    np.testing.assert_allclose(np.diff(table[:, 0]), sc.dt_s, atol=1e-9)
    np.testing.assert_allclose(table[0, 1:7], sc.q_start_rad, atol=1e-9)
    # The hand (r = 4 cm) is the scenario's only obstacle, at its first waypoint at t = 0.
    np.testing.assert_allclose(table[0, 19:23], [-0.53, -0.109, 0.0, 0.04], atol=1e-9)
    # The tool starts on its reference and ends 20 cm lower (goal offset [0, 0, -0.2]).
    np.testing.assert_allclose(table[0, 13:16], table[0, 16:19], atol=1e-6)
    np.testing.assert_allclose(table[-1, 13:16] - table[0, 13:16], [0, 0, -0.2], atol=5e-3)


def test_run_writes_three_pngs(test3_run: Path) -> None:
    for name in ("joints.png", "cartesian.png", "distance.png"):
        _assert_png(test3_run / name)


def test_plan_writes_plan_png(tmp_path: Path, capsys) -> None:
    assert main(["plan", "paper-fig4", "--out", str(tmp_path)]) == 0
    _assert_png(tmp_path / "plan.png")
    assert "paper-fig4" in capsys.readouterr().out


BAD_INPUT = [
    (["scenario", "run", "paper-test99"], "paper-test99"),
    (["scenario", "run", "paper-test3", "--law", "lqr"], "lqr"),
    (["scenario", "run", "paper-test3", "--solver", "quadprog"], "quadprog"),
    (["scenario", "run", "paper-test3", "--mode", "sideways"], "sideways"),
    (["scenario", "run", "paper-test3", "--speed", "2"], "--speed"),
    (["plan", "paper-test99"], "paper-test99"),
    (["compare", "--scenarios", "paper-test3", "--laws", "dls,lqr", "--out", "x"], "lqr"),
    (["compare", "--scenarios", "nope", "--laws", "dls", "--out", "x"], "nope"),
    (["compare", "--laws", "dls", "--solvers", "quadprog", "--out", "x"], "quadprog"),
]


def _assert_one_line_naming(stderr: str, bad: str) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert bad in lines[0]
    assert "Traceback" not in stderr


@pytest.mark.parametrize(("args", "bad"), BAD_INPUT)
def test_bad_input_is_one_line_on_stderr_and_a_failure(
    tmp_path: Path, monkeypatch, capsys, args: list[str], bad: str
) -> None:
    monkeypatch.chdir(tmp_path)
    try:
        code = main(args)
    except SystemExit as exc:  # argparse errors exit from inside main()
        code = exc.code
    assert code not in (0, None)
    captured = capsys.readouterr()
    _assert_one_line_naming(captured.err, bad)
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize(("args", "bad"), [BAD_INPUT[0], BAD_INPUT[1], BAD_INPUT[4]])
def test_console_script_reports_bad_input_in_one_line(
    tmp_path: Path, args: list[str], bad: str
) -> None:
    proc = _run_veer(*args, cwd=tmp_path)
    assert proc.returncode != 0
    _assert_one_line_naming(proc.stderr, bad)
    assert list(tmp_path.iterdir()) == []


def test_run_with_a_qp_solver_records_it(tmp_path: Path) -> None:
    out = tmp_path / "qp"
    args = ["scenario", "run", "paper-test3", "--law", "qp", "--solver", "daqp", "--out", str(out)]
    assert main(args) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["law"] == "qp" and metrics["solver"] == "daqp"
    assert metrics["goal_reached"]
    assert metrics["time_inside_safety_s"] == 0.0


def test_mode_override_is_applied(tmp_path: Path) -> None:
    out = tmp_path / "full"
    assert main(["scenario", "run", "paper-test3", "--mode", "full", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["mode"] == "full"


@pytest.fixture(scope="module")
def compare_out(tmp_path_factory) -> Path:
    """``veer compare --scenarios paper-test3 --laws dls,qp --out DIR`` (console script), once."""
    root = tmp_path_factory.mktemp("compare")
    out = root / "cmp"
    args = ["compare", "--scenarios", "paper-test3", "--laws", "dls,qp", "--out", str(out)]
    proc = _run_veer(*args, cwd=root)
    assert proc.returncode == 0, proc.stderr
    return out


def _cells(line: str) -> list[str]:
    """Cells of a Markdown table row (a literal ``|`` inside a cell must be escaped ``\\|``)."""
    inner = line.strip()[1:-1].replace("\\|", "\0")
    return [c.strip().replace("\0", "|") for c in inner.split("|")]


def test_compare_writes_json_markdown_and_a_plot(compare_out: Path) -> None:
    rows = json.loads((compare_out / "compare.json").read_text())
    assert isinstance(rows, list)
    assert [(r["scenario"], r["law"]) for r in rows] == [
        ("paper-test3", "dls"),
        ("paper-test3", "qp"),
    ]
    for row in rows:
        assert set(METRIC_KEYS) <= set(row)
    assert rows[1]["solver"] == "daqp"  # the QP law's default solver
    table = (compare_out / "compare.md").read_text().strip().splitlines()
    assert table[0].startswith("| scenario | law |")
    assert set(table[1].replace("|", "")) <= {"-"}
    body = table[2:]
    assert len(body) == len(rows)
    for line, row in zip(body, rows, strict=True):
        cells = _cells(line)
        assert cells[:2] == [row["scenario"], row["law"]]
        assert cells[3] == f"{row['min_distance_m']:.3f}"
    pngs = sorted(compare_out.glob("*.png"))
    assert [p.name for p in pngs] == ["paper-test3.png"]
    _assert_png(pngs[0])


def test_compare_markdown_rows_all_have_the_header_cell_count(compare_out: Path) -> None:
    table = (compare_out / "compare.md").read_text().strip().splitlines()
    counts = {len(_cells(line)) for line in table}
    assert len(counts) == 1, counts
