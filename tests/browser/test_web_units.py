"""The web package's pure parts (no browser) and its import rules."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from web import compare, geometry
from web.scenarios import scenarios_for

ROOT = Path(__file__).resolve().parents[2]


def test_region_distance_of_a_capsule_and_a_sphere() -> None:
    a = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    b = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 1.0]])  # a capsule along x, a sphere
    r = np.array([0.1, 0.2])
    centres = np.array([[0.5, 0.5, 0.0], [3.0, 0.0, 0.0]])
    d, closest, nearest = geometry.region_distances(a, b, r, centres, np.array([0.1, 0.1]))
    assert d[0] == pytest.approx(0.5 - 0.1 - 0.1)
    np.testing.assert_allclose(closest[0], [0.5, 0.0, 0.0])
    assert nearest.tolist() == [0, 0]
    assert d[1] == pytest.approx(math.sqrt(0.25 + 0.25 + 1.0) - 0.3)
    d, _, nearest = geometry.region_distances(a, b, r, np.zeros((0, 3)), np.zeros(0))
    assert np.isinf(d).all() and (nearest == -1).all()


def test_distance_colour_goes_from_green_at_r0_to_red_at_d_s() -> None:
    assert geometry.distance_colour(0.2, 0.03, 0.15) == geometry.GREEN
    assert geometry.distance_colour(math.inf, 0.03, 0.15) == geometry.GREEN
    assert geometry.distance_colour(0.03, 0.03, 0.15) == geometry.RED
    assert geometry.distance_colour(-0.01, 0.03, 0.15) == geometry.RED
    mid = geometry.distance_colour(0.09, 0.03, 0.15)
    pairs = zip(geometry.RED, geometry.GREEN, strict=True)
    assert mid == tuple(round((r + g) / 2) for r, g in pairs)


@pytest.mark.parametrize("v", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1), (1, 2, -3)])
def test_z_to_vector_rotates_z_onto_v(v: tuple[float, float, float]) -> None:
    import viser.transforms as tf

    q = geometry.z_to_vector_wxyz(np.array(v, dtype=float))
    z = tf.SO3(np.array(q)).apply(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(z, np.array(v) / np.linalg.norm(v), atol=1e-9)


def test_compare_row_metrics() -> None:
    run = compare.RunRecorder(scenario="s", law="dls", solver="-", mode="full")
    t = np.arange(0.0, 1.0, 0.01)  # 100 samples at 100 Hz
    for ti in t:
        dq = [0.5 * ti**2, 0.0]  # d2(dq)/dt2 = 1 rad/s^3 on joint 1, 0 on joint 2
        run.add(float(ti), 0.02 if ti < 0.5 else 0.1, dq, 0.003, 100.0 + ti)
    run.add(0.5, 0.0, [9.0, 9.0], 0.0, 0.0)  # not newer: ignored
    row = run.row(np.array([1.0, 1.0]), d_safe_m=0.03)
    assert row["samples"] == 100
    assert row["min_dist_m"] == pytest.approx(0.02)
    assert row["time_inside_ds_s"] == pytest.approx(0.5, abs=1e-9)
    assert row["tool_error_rms_m"] == pytest.approx(0.003)
    assert row["max_speed_ratio"] == pytest.approx(0.5 * 0.99**2)
    assert row["rms_jerk_rad_s3"] == pytest.approx(math.sqrt(0.5), rel=1e-6)
    assert 100.9 < row["tick_p99_us"] < 101.0
    text = compare.rows_csv([row])
    assert text.splitlines()[0].split(",") == [k for k, _ in compare.COLUMNS]
    assert "| s | dls | - | full | 100 | 0.02 |" in compare.rows_markdown([row])


def test_scenarios_are_listed_per_robot_from_the_toml_files() -> None:
    ur5 = scenarios_for("ur5")
    paper = [name for name in ur5 if name.startswith("paper-")]
    assert paper == ["paper-fig4", "paper-test1", "paper-test2", "paper-test3"]
    assert "adv-headon-ur5" in ur5 and "adv-headon-iiwa" not in ur5
    assert ur5["paper-test1"].q_start_rad == pytest.approx(np.deg2rad([0, -90, 90, -90, -90, 0]))
    assert set(scenarios_for("iiwa14")) >= {"paper-test4", "paper-test5"}
    assert scenarios_for("no-such-robot") == {}


def test_serving_off_loopback_needs_a_token() -> None:
    from web.app import WebConfig, WebConfigError

    with pytest.raises(WebConfigError, match="token"):
        WebConfig(robot="ur5", name="ur5", host="0.0.0.0")
    assert not WebConfig(robot="ur5", name="ur5", host="0.0.0.0", token="long-token").loopback
    assert WebConfig(robot="ur5", name="ur5", host="localhost").loopback


def test_web_imports_only_transport_and_robots_of_the_project() -> None:
    project = {"controller", "tasks", "robots", "transport", "web", "benchmarks", "zenoh"}
    for path in sorted((ROOT / "web").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                assert top not in project - {"robots", "transport", "web"}, (path.name, name)
    for path in [*ROOT.glob("controller/**/*.py"), *ROOT.glob("transport/**/*.py")]:
        assert "import web" not in path.read_text() and "from web" not in path.read_text()


def test_node_module_imports_no_heavy_module() -> None:
    code = (
        "import sys, web.node; "
        "print(sorted(m for m in ('viser', 'pinocchio', 'zenoh', 'web.app') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONPATH": str(ROOT)},
    )
    assert out.stdout.strip() == "[]"
