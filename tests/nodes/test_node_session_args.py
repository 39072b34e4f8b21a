"""Every node takes the same network flags from one helper (``transport.nodes``)."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

import pytest

from transport import nodes
from transport.session import DEFAULT_ENDPOINT

NETWORK_FLAGS = {"--name", "--prefix", "--listen", "--connect", "--zenoh-mode", "--zenoh-config"}
#: Nodes without a zenoh session.
OFFLINE = {"plot"}


def _parser(command: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"veer {command}")
    importlib.import_module(nodes.NODES[command]).add_arguments(parser)
    return parser


def _flags(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--")}


@pytest.mark.parametrize("command", sorted(set(nodes.NODES) - OFFLINE))
def test_every_node_has_the_same_network_flags(command: str) -> None:
    assert NETWORK_FLAGS <= _flags(_parser(command))


def test_the_second_helper_is_gone() -> None:
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("transport.nodes._session_args")


def test_hub_endpoint_is_the_session_default() -> None:
    assert nodes.DEFAULT_ENDPOINT == DEFAULT_ENDPOINT


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (["controller", "--robot", "iiwa14", "--scenario", "x"], "iiwa14"),
        (["controller", "--robot", "iiwa14", "--scenario", "x", "--name", "left"], "left"),
        (["sim", "--robot", "iiwa14"], "iiwa14"),
        (["record", "out.mcap"], nodes.DEFAULT_NAME),
        (["record", "out.mcap", "--name", "right"], "right"),
        (["ur-rtde", "--fake"], "ur5"),
        (["natnet", "--server", "127.0.0.1", "--name", "cam"], "cam"),
    ],
)
def test_name_defaults_to_the_robot(argv: list[str], name: str) -> None:
    args = _parser(argv[0]).parse_args(argv[1:])
    keys = nodes.node_keys(args)
    assert keys.name == name
    assert keys.root == f"veer/{name}"


def test_prefix_and_mode_reach_the_session_config() -> None:
    args = _parser("record").parse_args(
        ["f.mcap", "--prefix", "lab", "--connect", "tcp/127.0.0.1:9000", "--zenoh-mode", "client"]
    )
    cfg = nodes.session_config(args)
    assert cfg.mode == "client"
    assert cfg.connect == ("tcp/127.0.0.1:9000",)
    assert cfg.listen == ()
    assert nodes.node_keys(args).root == f"lab/{nodes.DEFAULT_NAME}"


def test_router_listens_on_the_default_unless_told(tmp_path: Path) -> None:
    parser = _parser("router")
    cfg = nodes.session_config(parser.parse_args([]), mode="router")
    assert (cfg.listen, cfg.mode) == ((DEFAULT_ENDPOINT,), "router")
    cfg = nodes.session_config(parser.parse_args(["--listen", "tcp/127.0.0.1:9001"]), mode="router")
    assert cfg.listen == ("tcp/127.0.0.1:9001",)
    # A config file brings its own endpoints: the default is not added on top.
    file = tmp_path / "z.json5"
    file.write_text("{}")
    cfg = nodes.session_config(parser.parse_args(["--zenoh-config", str(file)]), mode="router")
    assert cfg.listen == () and cfg.config_file == file


def test_zenoh_mode_flag_wins_over_the_node_default() -> None:
    args = _parser("sim").parse_args(["--robot", "ur5", "--zenoh-mode", "client"])
    assert nodes.session_config(args, mode="peer").mode == "client"
    args = _parser("sim").parse_args(["--robot", "ur5"])
    assert nodes.session_config(args, mode="peer").mode == "peer"
    assert nodes.session_config(args).mode is None


def test_run_forwards_the_network_flags() -> None:
    args = _parser("run").parse_args([])
    assert args.listen is None and args.prefix == "veer"
    assert nodes.session_config(args).listen == (DEFAULT_ENDPOINT,)


def test_web_takes_the_same_network_flags() -> None:
    from web import node as web_node

    parser = argparse.ArgumentParser(prog="veer web")
    web_node.add_arguments(parser)
    assert NETWORK_FLAGS <= _flags(parser)
    args = parser.parse_args(["--robot", "iiwa14"])
    assert web_node._instance_name(args) == "iiwa14", "the name defaults to the robot's"
    cfg = nodes.session_config(args)
    assert cfg.connect == (web_node.DEFAULT_CONNECT,) and cfg.listen == ()
    assert cfg.mode is None  # peer, as before
    argv = ["--name", "left", "--prefix", "lab", "--connect", "tcp/127.0.0.1:9002"]
    args = parser.parse_args([*argv, "--zenoh-mode", "client"])
    assert web_node._instance_name(args) == "left" and args.prefix == "lab"
    cfg = nodes.session_config(args)
    assert (cfg.connect, cfg.mode) == (("tcp/127.0.0.1:9002",), "client")
