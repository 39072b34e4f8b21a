"""``veer natnet`` against a small fake NatNet 4.1 server, in a private network namespace.

The natnet client binds its unicast data socket to every interface, so the node, the fake
server and the zenoh subscriber all run inside ``unshare -rn`` (a user + network namespace
where only loopback exists): this file run as a script is that harness. The test starts it
in its own process group, kills the group on the way out, and checks the JSON it prints.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from transport import messages as m
from transport.nodes.natnet_node import (
    Body,
    RigidBodyTracker,
    TrackerConfigError,
    check_transform,
    load_transform,
    parse_radius_of,
)

WORKTREE = Path(__file__).resolve().parents[2]
NAT_CONNECT, NAT_SERVERINFO, NAT_FRAMEOFDATA = 0, 1, 7
FRAME_DT_S = 0.01
TRACKED_FRAMES = 40
EMPTY_FRAMES = 20
SPEED_M_S = 0.5
# tracker -> base: 90 deg about z, then 1 m along base x
T_BASE_TRACKER = [[0, -1, 0, 1.0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


# ---------------------------------------------------------------- fake NatNet 4.1 server


def server_info_packet() -> bytes:
    body = b"FakeMotive".ljust(256, b"\0") + bytes((4, 1, 0, 0)) + bytes((4, 1, 0, 0))
    return struct.pack("<HH", NAT_SERVERINFO, len(body)) + body


def frame_packet(number: int, bodies: list[tuple[int, tuple, bool]], timestamp: float) -> bytes:
    """A NatNet 4.1 frame of data: rigid bodies only (every other list empty)."""
    empty = struct.pack("<II", 0, 0)  # count, data size (4.1)
    rbs = b"".join(
        struct.pack("<I3f4ffH", i, *pos, 0.0, 0.0, 0.0, 1.0, 0.001, 1 if valid else 0)
        for i, pos, valid in bodies
    )
    out = struct.pack("<I", number) + empty + empty  # prefix, marker sets, unlabeled
    out += struct.pack("<II", len(bodies), len(rbs)) + rbs
    out += empty * 5  # skeletons, assets, labeled markers, force plates, devices
    out += struct.pack("<IIdQQQH", 0, 0, timestamp, 0, 0, 0, 0)
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(out)) + out


class FakeNatNetServer:
    """Answers the connect request with ServerInfo, then streams frames to that client:
    body 1 moving along tracker x at SPEED_M_S, body 2 never tracked, then empty frames."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self) -> None:
        deadline = time.monotonic() + 20.0
        while self.client is None and not self.stop.is_set() and time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            if struct.unpack_from("<H", data)[0] == NAT_CONNECT:
                self.client = addr
                self.sock.sendto(server_info_packet(), addr)
        time.sleep(0.5)  # let the node reach its loop
        for n in range(TRACKED_FRAMES + EMPTY_FRAMES):
            if self.stop.is_set() or self.client is None:
                return
            t = n * FRAME_DT_S
            bodies = [(1, (SPEED_M_S * t, 0.2, 0.3), True), (2, (0.0, 0.0, 0.0), False)]
            packet = frame_packet(n, bodies if n < TRACKED_FRAMES else [], 10.0 + t)
            self.sock.sendto(packet, self.client)
            time.sleep(FRAME_DT_S)


def harness(tmp: Path) -> dict:
    """Inside the namespace: fake server, the node, and a subscriber; the collected result."""
    import zenoh

    from transport.channels import FifoSubscriber
    from transport.keys import Keys
    from transport.session import SessionConfig

    keys = Keys(name="nat")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        zport = s.getsockname()[1]
    transform = tmp / "T.json"
    transform.write_text(json.dumps({"T_base_tracker": T_BASE_TRACKER}))
    server = FakeNatNetServer()
    server.thread.start()
    session = zenoh.open(SessionConfig(listen=(f"tcp/127.0.0.1:{zport}",)).to_zenoh_config())
    sub = FifoSubscriber(session, keys.obstacle_source("natnet"), 1024)
    node = subprocess.Popen(  # same process group as this harness: the test kills both
        [
            sys.executable,
            "-m",
            "transport.nodes.natnet_node",
            "--server",
            "127.0.0.1",
            "--command-port",
            str(server.port),
            "--transform",
            str(transform),
            "--radius-of",
            "1=0.25",
            "--name",
            keys.name,
            "--connect",
            f"tcp/127.0.0.1:{zport}",
            "--duration",
            "20",
        ],
        env=dict(os.environ, PYTHONPATH=str(WORKTREE)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    messages = []
    try:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and len(messages) < TRACKED_FRAMES + EMPTY_FRAMES:
            got = sub.recv(0.2)
            if got is not None:
                messages.append(json.loads(got.payload))
        node.send_signal(signal.SIGTERM)
        rc = node.wait(10)
    finally:
        server.stop.set()
        if node.poll() is None:
            node.kill()
            node.wait(5)
        sub.close()
        session.close()
    return {"rc": rc, "messages": messages, "stderr": node.stderr.read()[-2000:]}


# ---------------------------------------------------------------- tests


def _unshare_works() -> bool:
    try:
        return subprocess.run(["unshare", "-rn", "true"], timeout=10).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


@pytest.fixture(scope="module")
def natnet_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    if not _unshare_works():
        pytest.skip("needs `unshare -rn` (user + network namespaces)")
    tmp = tmp_path_factory.mktemp("natnet")
    script = f"ip link set lo up && exec {sys.executable} {Path(__file__).resolve()} {tmp}"
    proc = subprocess.Popen(
        ["unshare", "-rn", "sh", "-c", script],
        env=dict(os.environ, PYTHONPATH=str(WORKTREE)),
        cwd=WORKTREE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_node_publishes_one_message_per_frame_in_the_base_frame(natnet_run: dict) -> None:
    assert natnet_run["rc"] == 0, natnet_run["stderr"]
    msgs = [m.decode_obstacles(json.dumps(x).encode()) for x in natnet_run["messages"]]
    assert len(msgs) == TRACKED_FRAMES + EMPTY_FRAMES
    tracked, empty = msgs[:TRACKED_FRAMES], msgs[TRACKED_FRAMES:]
    assert all(x.frame == "base" for x in msgs)
    assert all(len(x.obstacles) == 1 for x in tracked)  # body 2 (not tracked) dropped
    assert all(x.obstacles == [] for x in empty)
    for n, x in enumerate(tracked):
        ob = x.obstacles[0]
        assert ob.id == 1 and ob.radius == 0.25
        # tracker (0.5 t, 0.2, 0.3) -> base (1 - 0.2, 0.5 t, 0.3)
        assert ob.position == pytest.approx([0.8, SPEED_M_S * n * FRAME_DT_S, 0.3], abs=1e-6)
    assert tracked[0].obstacles[0].velocity is None
    for x in tracked[1:]:
        assert x.obstacles[0].velocity == pytest.approx([0.0, SPEED_M_S, 0.0], abs=1e-4)


def test_tracker_velocity_gap_and_limits() -> None:
    tr = RigidBodyTracker(radius=0.1)
    tr.update([Body(5, (0.0, 0.0, 0.0), True)], 0.0)
    out = tr.update([Body(5, (0.01, 0.0, 0.0), True)], 0.01)
    assert out.obstacles[0].velocity == pytest.approx([1.0, 0.0, 0.0])
    out = tr.update([Body(5, (0.02, 0.0, 0.0), True)], 0.5)  # after a 0.49 s gap
    assert out.obstacles[0].velocity is None
    out = tr.update([Body(5, (5.0, 0.0, 0.0), True)], 0.51)  # 498 m/s: not a velocity
    assert out.obstacles[0].velocity is None
    out = tr.update([Body(5, (200.0, 0.0, 0.0), True), Body(6, (0, 0, 0), False)], 0.52)
    assert out.obstacles == [] and tr.dropped == {"out_of_range": 1, "not_tracked": 1}


def test_transform_and_radius_files_are_checked(tmp_path: Path) -> None:
    assert check_transform(T_BASE_TRACKER)[0] == (0.0, -1.0, 0.0, 1.0)
    text = tmp_path / "T.txt"
    text.write_text("\n".join(" ".join(str(v) for v in row) for row in T_BASE_TRACKER))
    assert load_transform(text) == check_transform(T_BASE_TRACKER)
    scaled = [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    mirrored = [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    for bad in (scaled, mirrored, [[1, 0], [0, 1]], [[1, 0, 0, 0]] * 4):
        with pytest.raises(TrackerConfigError) as err:
            check_transform(bad)
        assert err.value.field == "transform"
    with pytest.raises(TrackerConfigError):
        load_transform(tmp_path / "missing.json")
    assert parse_radius_of(["3=0.2", "4=0"]) == {3: 0.2, 4: 0.0}
    for bad in ("3", "x=1", "3=-1", "3=11"):
        with pytest.raises(TrackerConfigError) as err:
            parse_radius_of([bad])
        assert err.value.field == "radius_of"


if __name__ == "__main__":
    print(json.dumps(harness(Path(sys.argv[1]))))
