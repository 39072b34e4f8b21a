"""``veer controller``'s scheduling options: defaults, and refusals that name the option."""

from __future__ import annotations

import argparse

import pytest

from controller.realtime import DEFAULT_PRIORITY
from transport.nodes import controller_node

BASE = ["--robot", "ur5", "--scenario", "paper-test1"]


def _parse(*extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(exit_on_error=False)
    controller_node.add_arguments(parser)
    return parser.parse_args([*BASE, *extra])


def test_defaults_ask_for_the_real_time_priority_and_nothing_else() -> None:
    args = _parse()
    assert args.realtime_priority == DEFAULT_PRIORITY == controller_node.REALTIME_PRIORITY
    assert args.cpus is None and args.cpu_latency_us is None


def test_values_are_parsed() -> None:
    args = _parse("--realtime-priority", "0", "--cpus", "1,0", "--cpu-latency-us", "0")
    assert args.realtime_priority == 0 and args.cpus == [1, 0] and args.cpu_latency_us == 0


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--realtime-priority", "100"),
        ("--realtime-priority", "-1"),
        ("--realtime-priority", "high"),
        ("--cpus", "a"),
        ("--cpus", "-1"),
        ("--cpus", ","),
        ("--cpu-latency-us", "-5"),
        ("--cpu-latency-us", "1.5"),
    ],
)
def test_bad_values_are_refused_naming_the_option(option: str, value: str) -> None:
    with pytest.raises(argparse.ArgumentError, match=option):
        _parse(option, value)
