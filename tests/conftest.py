"""Shared fixtures: each (scenario, law, solver) runs once; each robot model loads once."""

from __future__ import annotations

import os

# Every call of an ahead-of-time kernel checked against its manifest (robots.aot): a wrong
# dtype fails the test instead of being reinterpreted. Set before any kernel is loaded; the
# processes the tests start inherit it.
os.environ.setdefault("VEER_KERNEL_CHECKS", "1")

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest

from controller.report.metrics import compute_metrics
from controller.sim.run import RunResult, run_scenario
from controller.sim.scenario import load_scenario
from robots import RobotModel, load_robot


@dataclass(frozen=True)
class ScenarioRun:
    """One simulated run of a shipped scenario and its metrics."""

    result: RunResult
    metrics: dict[str, Any]


class ScenarioRuns:
    """Runs shipped scenarios on demand, each (scenario, law, solver) at most once per session."""

    def __init__(self) -> None:
        self._runs: dict[tuple[str, str | None, str | None], ScenarioRun] = {}

    def get(self, name: str, law: str | None = None, solver: str | None = None) -> ScenarioRun:
        """The run of scenario ``name`` (law and solver as shipped when None)."""
        key = (name, law, solver)
        if key not in self._runs:
            result = run_scenario(load_scenario(name), law=law, solver=solver)
            self._runs[key] = ScenarioRun(result, compute_metrics(result))
        return self._runs[key]


@pytest.fixture(scope="session")
def scenario_runs() -> ScenarioRuns:
    """Session cache of scenario runs: ``scenario_runs.get("paper-test1")``."""
    return ScenarioRuns()


@pytest.fixture(scope="session")
def robot_factory() -> Callable[[str, str | None], RobotModel]:
    """``robot_factory(name, tool)``: a robot model, loaded once per session.

    The model is stateful (``update(q)``); tests run one at a time, so sharing it is safe as
    long as every tick calls ``update`` before reading it.
    """
    cache: dict[tuple[str, str | None], RobotModel] = {}

    def get(name: str, tool: str | None = None) -> RobotModel:
        if (name, tool) not in cache:
            cache[(name, tool)] = load_robot(name, tool=tool)
        return cache[(name, tool)]

    return get


@pytest.fixture
def jit_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every module's ``kernels()`` served by numba's JIT (its dispatchers) for one test,
    instead of the ahead-of-time extension (robots.aot); objects built during the test use
    them."""
    import importlib

    from robots import aot

    for name in aot.KERNEL_MODULES:
        module = importlib.import_module(name)
        monkeypatch.setitem(aot._served, name, module.jit_kernels())
