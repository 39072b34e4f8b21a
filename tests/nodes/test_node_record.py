"""``veer record`` as a process on a real zenoh session, and reading the file back."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from transport import messages as m
from transport.channels import Liveliness
from transport.keys import Keys
from transport.nodes.record import NODE_NAME, Recorder, classify, schema_of
from transport.nodes.replay import RecordingError, read_messages, read_obstacles
from transport.session import SessionConfig

WORKTREE = Path(__file__).resolve().parents[2]
KEYS = Keys(name="rec")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def node_process(module: str, *args: str) -> subprocess.Popen:
    """``python -m <module> args`` in its own process group."""
    env = dict(os.environ, PYTHONPATH=str(WORKTREE))
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        env=env,
        cwd=WORKTREE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )


def kill_group(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)


def publish_session(port: int) -> zenoh.Session:
    return zenoh.open(SessionConfig(connect=(f"tcp/127.0.0.1:{port}",)).to_zenoh_config())


def telemetry(seq: int, stamp: float) -> m.Telemetry:
    return m.Telemetry.new(
        stamp=stamp,
        seq=seq,
        mode="full",
        law="dls",
        solver=None,
        enabled=True,
        scenario=None,
        supervisor="ok",
        min_dist_m=0.2,
        closest_region="forearm",
        slack=0.0,
        tick_us=100.0,
        solve_us=0.0,
        tool_error_m=0.001,
        tool_error_rad=0.0,
        q=[0.0] * 6,
        dq=[0.1] * 6,
        tool_pose=[0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0],
        counters={},
    )


def obstacles(x: float, stamp: float) -> m.Obstacles:
    return m.Obstacles.new(
        stamp=stamp,
        frame="base",
        obstacles=[m.Obstacle(id=1, position=[x, 0.0, 0.3], radius=0.05)],
    )


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict]]:
    """A file recorded by the ``record`` process while this fixture published to it."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    port = free_port()
    proc = node_process(
        "transport.nodes.record",
        str(path),
        "--name",
        KEYS.name,
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--duration",
        "30",
    )
    session = None
    try:
        session = publish_session(port)
        with Liveliness(session, KEYS) as live:
            assert live.wait(NODE_NAME, True, 10.0) is not None, proc.stderr
        # The subscriber is declared before the token, but give the route a moment.
        time.sleep(0.2)
        t0 = 1.0e9
        sent = {"joint_state": 0, "telemetry": 0, "obstacles": 0}
        for i in range(20):
            stamp = t0 + 0.01 * i
            session.put(
                KEYS.joint_state,
                m.encode(m.JointState.new(stamp=stamp, q=[0.01 * i] * 6, dq=[0.0] * 6)),
            )
            session.put(KEYS.telemetry, m.encode(telemetry(i, stamp)))
            sent["joint_state"] += 1
            sent["telemetry"] += 1
            if i % 4 == 0:
                session.put(KEYS.obstacle_source("cam"), m.encode(obstacles(0.1 * i, stamp)))
                session.put(KEYS.obstacles, m.encode(obstacles(-0.1 * i, stamp)))
                sent["obstacles"] += 2
            time.sleep(0.005)
        session.put(KEYS.root + "/custom/thing", b'{"hello": 1}')
        session.put(KEYS.root + "/custom/garbage", b"not json")
        session.delete(KEYS.telemetry)
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0, proc.stderr.read().decode()
        yield path, sent
    finally:
        if session is not None:
            session.close()
        kill_group(proc)


def test_every_sample_is_recorded_in_order_with_its_stamp(recording: tuple[Path, dict]) -> None:
    path, sent = recording
    msgs = list(read_messages(path))
    by_kind: dict[str, list] = {}
    for msg in msgs:
        by_kind.setdefault(msg.kind, []).append(msg)
    for kind, count in sent.items():
        assert len(by_kind[kind]) == count, kind
    # the custom JSON object is kept on a generic channel; garbage and the DELETE are not
    assert [x.key for x in by_kind["other"]] == [KEYS.root + "/custom/thing"]
    assert [x.log_time_ns for x in msgs] == sorted(x.log_time_ns for x in msgs)
    assert msgs[0].t_s == 0.0 and msgs[-1].t_s > 0.05
    seqs = [m.decode_telemetry(x.payload).seq for x in by_kind["telemetry"]]
    assert seqs == list(range(20))
    for x in by_kind["telemetry"]:
        stamp = m.decode_telemetry(x.payload).stamp
        assert x.publish_time_ns == round(stamp * 1e9)
        # arrival (wall clock now) differs from the synthetic 2001 stamps
        assert x.log_time_ns > x.publish_time_ns + 4e17


def test_obstacles_replay_keeps_sources_and_times(recording: tuple[Path, dict]) -> None:
    path, sent = recording
    items = list(read_obstacles(path))
    assert len(items) == sent["obstacles"]
    assert {src for _, src, _ in items} == {"cam", None}
    times = [t for t, _, _ in items]
    assert times[0] == 0.0 and times == sorted(times) and times[-1] > 0.05
    cam_x = [m.decode_obstacles(p).obstacles[0].position[0] for _, s, p in items if s == "cam"]
    assert cam_x == pytest.approx([0.0, 0.4, 0.8, 1.2, 1.6])


def test_file_is_plain_json_mcap_for_foxglove(recording: tuple[Path, dict]) -> None:
    path, _ = recording
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == sum(1 for _ in read_messages(path))
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {
            KEYS.joint_state,
            KEYS.telemetry,
            KEYS.obstacles,
            KEYS.obstacle_source("cam"),
            KEYS.root + "/custom/thing",
        }
        for c in channels.values():
            assert c.message_encoding == "json"
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema"
            json.loads(schema.data)
        tele = summary.schemas[channels[KEYS.telemetry].schema_id]
        assert tele.name == "veer.Telemetry"
        assert "tool_pose" in tele.data.decode()
        assert channels[KEYS.obstacle_source("cam")].metadata["source"] == "cam"
        assert "source" not in channels[KEYS.obstacles].metadata


def test_classify_refuses_control_keys_and_other_instances() -> None:
    assert classify(KEYS, KEYS.obstacle_source("a")).source == "a"
    assert classify(KEYS, KEYS.source_control("a")).kind == "other"
    assert classify(KEYS, "veer/other/telemetry").kind == "other"
    assert classify(KEYS, KEYS.plan).kind == "plan"
    assert schema_of("other") == {"type": "object"}


def test_recorder_in_memory_and_truncated_file(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with path.open("wb") as f:
        rec = Recorder(f, KEYS)
        assert rec.add(KEYS.plan, b'{"stamp": 2.5}', 10)
        assert rec.add(KEYS.plan, b'{"stamp": "bad"}', 20)
        assert not rec.add(KEYS.plan, b"[1, 2]", 30)
        rec.finish()
    got = list(read_messages(path, kinds=("plan",)))
    assert [(g.publish_time_ns, g.log_time_ns) for g in got] == [(2_500_000_000, 10), (20, 20)]
    assert rec.skipped == {"not_json_object": 1}
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError) as err:
        list(read_messages(tmp_path / "cut.mcap"))
    assert err.value.field == "file"
    with pytest.raises(RecordingError) as err:
        list(read_messages(tmp_path / "missing.mcap"))
    assert err.value.field == "path"


def test_a_plan_published_before_the_recording_is_asked_for(tmp_path: Path) -> None:
    """zenoh keeps no history: a controller that planned before ``veer record`` started
    publishes nothing new, so the recorder asks its ``plan`` queryable and writes that."""
    plan = m.Plan.new(
        stamp=5.0,
        raw=[[0.4, 0.0, 0.3], [0.4, 0.1, 0.3]],
        curve=[[0.4, 0.0, 0.3], [0.4, 0.05, 0.3], [0.4, 0.1, 0.3]],
        duration_s=1.5,
        length_m=0.1,
        goal=[0.4, 0.1, 0.3],
    )
    port = free_port()
    cfg = SessionConfig(listen=(f"tcp/127.0.0.1:{port}",))
    session = zenoh.open(cfg.to_zenoh_config())
    asked = []

    def answer(query: zenoh.Query) -> None:
        asked.append(query.key_expr)
        query.reply(KEYS.plan, m.encode(plan))

    queryable = session.declare_queryable(KEYS.plan, answer)
    path = tmp_path / "late.mcap"
    args = ("--name", KEYS.name, "--connect", f"tcp/127.0.0.1:{port}", "--duration", "30")
    proc = node_process("transport.nodes.record", str(path), *args)
    try:
        with Liveliness(session, KEYS) as live:
            assert live.wait(NODE_NAME, True, 10.0) is not None, proc.stderr
        deadline = time.monotonic() + 10.0
        while not asked and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)  # the reply written
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0, proc.stderr.read().decode()
    finally:
        kill_group(proc)
        queryable.undeclare()
        session.close()
    assert len(asked) == 1  # once answered, never asked again
    got = list(read_messages(path, kinds=("plan",)))
    assert len(got) == 1 and m.decode_plan(got[0].payload) == plan
