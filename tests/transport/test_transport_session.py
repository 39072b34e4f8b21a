"""Session configuration: loopback by default, endpoint checks, and real sessions talking."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from transport import messages as m
from transport.channels import LatestSubscriber
from transport.errors import EndpointError
from transport.keys import Keys
from transport.session import (
    DEFAULT_ENDPOINT,
    SessionConfig,
    config_value,
    is_loopback_endpoint,
    open_session,
)

OpenZenoh = Callable[[zenoh.Config], zenoh.Session]
KEYS = Keys(name="t")


def _listening_sockets() -> list[str]:
    """``host:port`` (hex as in /proc) of TCP sockets this process listens on (Linux)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for table in ("/proc/self/net/tcp", "/proc/self/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if cols[3] == "0A" and cols[9] in inodes:  # 0A: LISTEN
                    found.append(cols[1])
    return found


LOOPBACK_V4_HEX = "0100007F"  # 127.0.0.1 as /proc/net/tcp writes it


def test_default_config_listens_nowhere_and_does_not_scout() -> None:
    config = SessionConfig().to_zenoh_config()
    assert config_value(config, "mode") == "peer"
    assert config_value(config, "listen/endpoints") == []
    assert config_value(config, "connect/endpoints") == []
    assert config_value(config, "scouting/multicast/enabled") is False
    assert config_value(config, "scouting/gossip/enabled") is False
    assert config_value(config, "scouting/delay") == 0


def test_a_router_opens_without_the_scouting_delay(open_zenoh: OpenZenoh, port: int) -> None:
    t0 = time.perf_counter()
    open_zenoh(SessionConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",)).to_zenoh_config())
    assert time.perf_counter() - t0 < 0.3


@pytest.mark.skipif(not Path("/proc/self/net/tcp").exists(), reason="needs Linux /proc")
def test_sockets_opened_are_loopback_only(open_zenoh: OpenZenoh, port: int) -> None:
    before = set(_listening_sockets())
    open_zenoh(SessionConfig().to_zenoh_config())
    assert set(_listening_sockets()) == before, "an empty listen list must open no socket"
    open_zenoh(SessionConfig(listen=(f"tcp/127.0.0.1:{port}",)).to_zenoh_config())
    new = set(_listening_sockets()) - before
    assert new == {f"{LOOPBACK_V4_HEX}:{port:04X}"}


def test_zenoh_own_default_listens_everywhere() -> None:
    """Why SessionConfig never leaves zenoh's defaults in place."""
    endpoints = config_value(zenoh.Config(), "listen/endpoints")
    assert endpoints["peer"] == ["tcp/[::]:0"]


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/127.0.0.1:7447", "tcp/127.3.4.5:0", "tcp/[::1]:7447", "tcp/localhost:1",
     "udp/127.0.0.1:7447", "tcp/127.0.0.1:7447#iface=lo", "unixsock-stream//tmp/veer.sock"],
)  # fmt: skip
def test_loopback_endpoints(endpoint: str) -> None:
    assert is_loopback_endpoint(endpoint)
    SessionConfig(listen=(endpoint,)).to_zenoh_config()


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/0.0.0.0:7447", "tcp/[::]:0", "tcp/192.168.1.5:7447", "tcp/robot.local:7447",
     "tls/10.0.0.1:7447"],
)  # fmt: skip
def test_non_loopback_listen_needs_the_flag(
    endpoint: str, caplog: pytest.LogCaptureFixture
) -> None:
    assert not is_loopback_endpoint(endpoint)
    with pytest.raises(EndpointError) as info:
        SessionConfig(listen=(endpoint,)).to_zenoh_config()
    assert info.value.field == "listen" and "allow_non_loopback" in str(info.value)
    config = SessionConfig(listen=(endpoint,), allow_non_loopback=True).to_zenoh_config()
    assert config_value(config, "listen/endpoints") == [endpoint]
    assert "reachable from other machines" in caplog.text


def test_remote_connect_is_allowed() -> None:
    config = SessionConfig(connect=("tcp/192.168.1.5:7447",)).to_zenoh_config()
    assert config_value(config, "connect/endpoints") == ["tcp/192.168.1.5:7447"]


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        (SessionConfig(listen=("garbage",)), "listen"),
        (SessionConfig(listen=("tcp/127.0.0.1",)), "listen"),
        (SessionConfig(listen=("tcp/::1:7447",)), "listen"),
        (SessionConfig(listen=("tcp/127.0.0.1:70000",)), "listen"),
        (SessionConfig(listen=("carrier-pigeon/127.0.0.1:1",)), "listen"),
        (SessionConfig(listen="tcp/127.0.0.1:1"), "listen"),  # type: ignore[arg-type]
        (SessionConfig(connect=("tcp/127.0.0.1:0",)), "connect"),
        (SessionConfig(mode="client"), "connect"),
        (SessionConfig(mode="client", listen=("tcp/127.0.0.1:1",), connect=(DEFAULT_ENDPOINT,)),
         "listen"),
        (SessionConfig(mode="satellite"), "mode"),  # type: ignore[arg-type]
        (SessionConfig(config_file=Path("/nonexistent/zenoh.json5")), "config_file"),
    ],
)  # fmt: skip
def test_bad_configs_name_the_field(cfg: SessionConfig, field: str) -> None:
    with pytest.raises(EndpointError) as info:
        cfg.to_zenoh_config()
    assert info.value.field == field


def test_config_file_without_listen_keeps_zenoh_default_and_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } } }')
    with pytest.raises(EndpointError, match="allow_non_loopback"):
        SessionConfig(config_file=path).to_zenoh_config()
    config = SessionConfig(config_file=path, listen=("tcp/127.0.0.1:0",)).to_zenoh_config()
    assert config_value(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]


def test_config_file_settings_are_kept(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "z.json5"
    path.write_text(
        '{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:7999"] },'
        ' connect: { endpoints: ["tcp/127.0.0.1:7998"] } }'
    )
    config = SessionConfig(config_file=path).to_zenoh_config()
    assert config_value(config, "mode") == "router"
    assert config_value(config, "listen/endpoints") == ["tcp/127.0.0.1:7999"]
    assert config_value(config, "connect/endpoints") == ["tcp/127.0.0.1:7998"]
    assert "multicast scouting on" in caplog.text
    config = SessionConfig(config_file=path, mode="peer", connect=(DEFAULT_ENDPOINT,))
    zconfig = config.to_zenoh_config()
    assert config_value(zconfig, "mode") == "peer"
    assert config_value(zconfig, "connect/endpoints") == [DEFAULT_ENDPOINT]


def _pair(open_zenoh: OpenZenoh, port: int) -> tuple[zenoh.Session, zenoh.Session]:
    """A listening peer and a peer connected to it, on loopback."""
    endpoint = f"tcp/127.0.0.1:{port}"
    a = open_zenoh(SessionConfig(listen=(endpoint,)).to_zenoh_config())
    b = open_zenoh(SessionConfig(connect=(endpoint,)).to_zenoh_config())
    return a, b


def test_open_session(port: int) -> None:
    session = open_session(SessionConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        assert not session.is_closed()
    finally:
        session.close()


def test_put_reaches_a_latest_subscriber_on_another_session(
    open_zenoh: OpenZenoh, port: int
) -> None:
    a, b = _pair(open_zenoh, port)
    with LatestSubscriber(b, KEYS.joint_state) as sub:
        state = m.JointState.new(q=[0.1] * 7, dq=[0.0] * 7)
        payload = m.encode(state)
        deadline = time.monotonic() + 1.5
        got = None
        while got is None and time.monotonic() < deadline:  # until the subscription propagates
            a.put(KEYS.joint_state, payload)
            got = sub.recv(0.02).sample
        assert got is not None and got.key == KEYS.joint_state
        assert m.decode_joint_state(got.payload, n=7) == state
        latencies = []
        for _ in range(50):
            t0 = time.monotonic()
            a.put(KEYS.joint_state, payload)
            polled = sub.recv(0.5)
            assert polled.sample is not None
            latencies.append(polled.sample.arrival - t0)
        latencies.sort()
        print(f"put -> LatestSubscriber.recv, loopback TCP: median {latencies[25] * 1e6:.0f} us")


def test_query_with_payload_is_answered(open_zenoh: OpenZenoh, port: int) -> None:
    a, b = _pair(open_zenoh, port)
    seen: list[dict[str, object] | None] = []

    def handler(query: zenoh.Query) -> None:
        payload = b"" if query.payload is None else query.payload.to_bytes()
        try:
            config = m.decode_json_object(payload)
        except m.MessageError as e:
            reply = m.Reply.new(ok=False, message=str(e))
        else:
            seen.append(config)
            reply = m.Reply.new(ok=True, data={"mode": "full"} if config is None else config)
        query.reply(KEYS.config, m.encode(reply))

    queryable = a.declare_queryable(KEYS.config, handler)
    try:
        deadline = time.monotonic() + 1.5
        replies: list[zenoh.Reply] = []
        while not replies and time.monotonic() < deadline:
            replies = list(b.get(KEYS.config, payload=b'{"mode":"reduced"}', timeout=0.2))
        assert len(replies) == 1 and replies[0].ok is not None
        reply = m.decode_reply(replies[0].ok.payload.to_bytes())
        assert reply.ok and reply.data == {"mode": "reduced"}
        plain = [m.decode_reply(r.ok.payload.to_bytes()) for r in b.get(KEYS.config, timeout=1)]
        assert plain[0].data == {"mode": "full"} and seen == [{"mode": "reduced"}, None]
        bad = [m.decode_reply(r.ok.payload.to_bytes()) for r in b.get(KEYS.config, payload=b"{")]
        assert not bad[0].ok and "malformed" in (bad[0].message or "")
        times = []
        for _ in range(20):
            t0 = time.perf_counter()
            assert len(list(b.get(KEYS.config, payload=b"{}", timeout=1))) == 1
            times.append(time.perf_counter() - t0)
        times.sort()
        print(
            f"get -> queryable -> reply round trip, loopback TCP: median {times[10] * 1e6:.0f} us"
        )
    finally:
        queryable.undeclare()
