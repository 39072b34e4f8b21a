"""``veer plot``: the run figures from a recording made over a real zenoh session."""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from transport import messages as m
from transport.channels import Liveliness
from transport.keys import Keys
from transport.nodes import plot
from transport.nodes.plot import PlotInputError, run_result_from_recording
from transport.nodes.record import NODE_NAME, Recorder
from transport.session import SessionConfig

WORKTREE = Path(__file__).resolve().parents[2]
KEYS = Keys(name="plt")
TICKS = 60
DT = 0.01


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def telemetry(i: int, stamp: float) -> m.Telemetry:
    angle = 0.5 * i * DT  # rotation about base x, rad
    return m.Telemetry.new(
        stamp=stamp,
        seq=i,
        mode="full",
        law="qp",
        solver="daqp",
        enabled=True,
        scenario="synthetic",
        supervisor="ok" if i < 40 else "speed_limited",
        min_dist_m=None if i < 10 else 0.3 - 0.005 * i,
        closest_region="forearm" if i % 2 else "wrist",
        slack=0.0,
        tick_us=120.0 + i,
        solve_us=30.0,
        tool_error_m=0.001,
        tool_error_rad=0.0,
        q=[0.01 * i, -0.5, 0.5, 0.0, 0.2, 0.0],
        dq=[1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        tool_pose=[0.4 + 0.001 * i, 0.1, 0.3, math.cos(angle / 2), math.sin(angle / 2), 0, 0],
        counters={"fallbacks": 0},
    )


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Synthetic telemetry, a plan and obstacles, published to a ``record`` process."""
    path = tmp_path_factory.mktemp("plot") / "session.mcap"
    port = free_port()
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "transport.nodes.record", str(path), "--name", KEYS.name),
            *("--listen", f"tcp/127.0.0.1:{port}", "--duration", "30"),
        ],
        env=dict(os.environ, PYTHONPATH=str(WORKTREE)),
        cwd=WORKTREE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    session = zenoh.open(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",)).to_zenoh_config())
    try:
        with Liveliness(session, KEYS) as live:
            assert live.wait(NODE_NAME, True, 10.0) is not None
        time.sleep(0.2)
        t0 = time.time()
        plan = m.Plan.new(
            raw=[[0.4, 0.1, 0.3], [0.45, 0.0, 0.3], [0.5, -0.1, 0.3]],
            curve=[[0.4, 0.1, 0.3], [0.5, -0.1, 0.3]],
            duration_s=2.0,
            length_m=0.22,
            goal=[0.5, -0.1, 0.3],
        )
        session.put(KEYS.plan, m.encode(plan))
        for i in range(TICKS):
            if i == 20:  # a camera obstacle appears: held until the next message
                obs = [m.Obstacle(id="ball", position=[0.6, 0.0, 0.3], radius=0.05)]
                session.put(
                    KEYS.obstacle_source("cam"),
                    m.encode(m.Obstacles.new(frame="base", obstacles=obs)),
                )
                time.sleep(0.02)
            if i == 45:
                session.put(
                    KEYS.obstacle_source("cam"),
                    m.encode(m.Obstacles.new(frame="base", obstacles=[])),
                )
                time.sleep(0.02)
            session.put(KEYS.telemetry, m.encode(telemetry(i, t0 + i * DT)))
            time.sleep(0.003)
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0, proc.stderr.read().decode()
        yield path
    finally:
        session.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def test_run_result_matches_what_was_published(recording: Path) -> None:
    r = run_result_from_recording(recording)
    assert r.t_s.shape == (TICKS,)
    assert r.t_s == pytest.approx(np.arange(TICKS) * DT, abs=1e-6)  # from the stamps
    assert r.q_rad[:, 0] == pytest.approx(0.01 * np.arange(TICKS))
    assert r.ee_m[:, 0] == pytest.approx(0.4 + 0.001 * np.arange(TICKS))
    # tool z after a rotation of a about x is (0, -sin a, cos a)
    a = 0.5 * 59 * DT
    assert r.tool_z[59] == pytest.approx([0.0, -math.sin(a), math.cos(a)])
    assert np.all(np.isinf(r.min_dist_m[:10])) and r.min_dist_m[10] == pytest.approx(0.25)
    assert r.region_names == ("wrist", "forearm")
    assert list(r.closest_region[:3]) == [0, 1, 0]
    assert r.obstacle_ids == ("cam:ball",)
    ball = r.obstacles[:, 0]
    assert np.all(np.isnan(ball[:20])) and np.all(np.isnan(ball[45:]))
    assert ball[20:45] == pytest.approx(np.tile([0.6, 0.0, 0.3, 0.05], (25, 1)))
    assert r.goal_m == pytest.approx([0.5, -0.1, 0.3]) and r.plan_raw_m.shape == (3, 3)
    assert r.events.counts == {"supervisor": 20}
    assert r.scenario.name == "synthetic" and (r.law, r.solver) == ("qp", "daqp")
    assert np.all(np.isnan(r.ref_m))


def test_plot_writes_the_three_figures(recording: Path, tmp_path: Path, capsys) -> None:
    args = argparse.Namespace(file=recording, out=tmp_path / "figs", robot=None, scenario=None)
    assert plot.run(args) == 0
    for name in plot.FIGURES:
        png = tmp_path / "figs" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 10_000
    assert "60 telemetry messages" in capsys.readouterr().out


def test_a_recording_without_telemetry_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    with path.open("wb") as f:
        rec = Recorder(f, KEYS)
        rec.add(KEYS.telemetry, b'{"version": 1, "stamp": 1.0}', 5)  # not a valid Telemetry
        rec.finish()
    with pytest.raises(PlotInputError) as err:
        run_result_from_recording(path)
    assert err.value.field == "telemetry"
