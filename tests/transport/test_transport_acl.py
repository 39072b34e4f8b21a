"""transport/acl_example.json5 enforced by a real zenoh router on loopback."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from transport.keys import Keys
from transport.session import SessionConfig, config_value

OpenZenoh = Callable[[zenoh.Config], zenoh.Session]
EXAMPLE = Path(__file__).resolve().parents[2] / "transport" / "acl_example.json5"
KEYS = Keys(name="arm")
USERS = {"controller": "ctrl-pw", "alice": "alice-pw", "rogue": "rogue-pw", "robot": "robot-pw"}


@pytest.fixture
def router(open_zenoh: OpenZenoh, port: int, tmp_path: Path) -> str:
    """The example's router on a free loopback port; returns its endpoint."""
    credentials = tmp_path / "credentials.txt"
    credentials.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    endpoint = f"tcp/127.0.0.1:{port}"
    config = SessionConfig(config_file=EXAMPLE, listen=(endpoint,)).to_zenoh_config()
    assert config_value(config, "mode") == "router"
    assert config_value(config, "access_control/enabled") is True
    config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(credentials)))
    open_zenoh(config)
    return endpoint


def _client(
    open_zenoh: OpenZenoh, endpoint: str, user: str | None, password: str | None = None
) -> zenoh.Session:
    config = SessionConfig(mode="client", connect=(endpoint,)).to_zenoh_config()
    if user is not None:
        usrpwd = {"user": user, "password": USERS[user] if password is None else password}
        config.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return open_zenoh(config)


def test_only_the_controller_commands_and_only_operators_query_config(
    open_zenoh: OpenZenoh, router: str
) -> None:
    controller = _client(open_zenoh, router, "controller")
    alice = _client(open_zenoh, router, "alice")
    rogue = _client(open_zenoh, router, "rogue")
    robot = _client(open_zenoh, router, "robot")
    spoofer = _client(open_zenoh, router, "rogue")  # a second rogue session, serving config

    commands: list[bytes] = []
    robot.declare_subscriber(KEYS.joint_command, lambda s: commands.append(s.payload.to_bytes()))
    states: list[bytes] = []
    controller.declare_subscriber(KEYS.joint_state, lambda s: states.append(s.payload.to_bytes()))
    controller.declare_queryable(KEYS.config, lambda q: q.reply(KEYS.config, b'{"from":"ctrl"}'))
    spoofer.declare_queryable(KEYS.config, lambda q: q.reply(KEYS.config, b'{"from":"rogue"}'))

    deadline = time.monotonic() + 1.5
    while not commands and time.monotonic() < deadline:  # until declarations propagate
        controller.put(KEYS.joint_command, b"ctrl")
        time.sleep(0.01)
    assert commands and set(commands) == {b"ctrl"}
    robot.put(KEYS.joint_state, b"state")  # anyone may publish joint states
    rogue.put(KEYS.joint_command, b"rogue")
    controller.put(KEYS.joint_command, b"ctrl-last")
    assert _wait(lambda: b"ctrl-last" in commands and b"state" in states)
    time.sleep(0.05)
    assert b"rogue" not in commands

    alice_replies = [r.ok.payload.to_bytes() for r in alice.get(KEYS.config, timeout=1.0) if r.ok]
    assert alice_replies == [b'{"from":"ctrl"}'], "only the controller may serve config"
    t0 = time.monotonic()
    rogue_replies = list(rogue.get(KEYS.config, timeout=1.0))
    elapsed = time.monotonic() - t0
    assert rogue_replies == [], "a denied query gets no reply, not even an error"
    print(f"denied config query ended after {elapsed * 1e3:.2f} ms with no reply")


def _wait(predicate: Callable[[], bool], timeout_s: float = 1.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.005)
    return predicate()


def test_wrong_password_and_unknown_user_are_refused(open_zenoh: OpenZenoh, router: str) -> None:
    with pytest.raises(zenoh.ZError):
        _client(open_zenoh, router, "controller", password="guess")
    config = SessionConfig(mode="client", connect=(router,)).to_zenoh_config()
    config.insert_json5("transport/auth/usrpwd", json.dumps({"user": "eve", "password": "x"}))
    with pytest.raises(zenoh.ZError):
        open_zenoh(config)


def test_client_without_credentials_is_refused(open_zenoh: OpenZenoh, router: str) -> None:
    with pytest.raises(zenoh.ZError):
        _client(open_zenoh, router, None)
