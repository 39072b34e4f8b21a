"""Adversarial scenarios (``adv-*``) under every law with the safety filter on.

What must hold on every run (docs/architecture.md §7):

- While the filter is feasible it keeps every region outside d_s: a run whose filter never
  went infeasible spends no time inside d_s, and on any run no region enters d_s before
  the filter's first infeasible tick.
- Where the filter is infeasible (a ``PROTECTIVE_STOP`` with detail
  ``safety filter: infeasible``) the infeasible ticks are counted and the scenario must be
  one documented in :data:`INFEASIBLE_WHY` below; everywhere else there must be none.
- No ``NON_FINITE``, and no ``LAW_FAILURE`` on a tick the filter could have passed (a law
  stays well-posed at a singularity, at a joint limit and in a pincer; hqp's hard damper
  stage fails only right after the filter did); no joint beyond its position or speed
  limit.

Each (scenario, law) runs once per session (:class:`AdvRuns`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from controller.report.compare import resolve_runs
from controller.report.metrics import compute_metrics
from controller.sim.run import RunResult, run_scenario
from controller.sim.scenario import load_scenario, scenario_names
from robots import load_robot

ADV = tuple(n for n in scenario_names() if n.startswith("adv-"))
LAWS = ("dls", "qp", "hqp", "mink")
INFEASIBLE = "safety filter: infeasible"

#: Scenarios in which the filter may go infeasible, and why. The filter's damper row lets a
#: distance shrink at most at ``xi (d - d_m)/(r_eff - d_m) - n.v_obs``: an obstacle whose
#: approach speed n.v_obs exceeds xi = 0.5 m/s demands, on the tick it enters its influence
#: radius, a retreat speed the arm cannot reach within one tick of its acceleration limit
#: (q_ddot_max dt = 0.008 rad/s on the UR5, 0.01 on the iiwa). The supervisor then stops
#: the arm; once stopped with an obstacle parked inside d_s + margin the row asks for a
#: retreat (h < 0) that one tick from rest cannot give either, so the stop persists (see
#: test_filter_recovers_once_every_obstacle_has_stopped).
INFEASIBLE_WHY: dict[str, str] = {
    "adv-headon-ur5": "1.5 m/s head-on: 3x the damper's xi",
    "adv-headon-iiwa": "1.2 m/s head-on, against the line's own motion",
    "adv-elbow-behind-ur5": "1 m/s onto the upper arm",
    "adv-elbow-behind-iiwa": "1 m/s onto the elbow",
    "adv-pincer-ur5": "three at 0.5 m/s: their sum exceeds what one tick can give",
    "adv-pincer-iiwa": "two at 0.6 m/s from both sides",
    "adv-goal-parked-iiwa": "dropped on the goal at 0.8 m/s",
    "adv-wrist-oscillation-ur5": "peak 1 m/s, reversing every 0.25 s",
    "adv-singular-ur5": "0.6 m/s at the wrist; at q5 = 0 one escape direction is lost",
    "adv-reduced-squeeze-ur5": "0.6 m/s from both sides, orientation locked",
    "adv-sweep-iiwa": "0.6 m/s along the arm, 0 to 1 cm inside d_s of every region",
}
#: Scenarios whose filter must stay feasible throughout, under every law.
ALWAYS_FEASIBLE = tuple(n for n in ADV if n not in INFEASIBLE_WHY)


@dataclass(frozen=True)
class AdvRun:
    """One run and what the tests read of it."""

    result: RunResult
    metrics: dict[str, Any]
    infeasible: np.ndarray  # (T,) bool, ticks of a "safety filter: infeasible" stop


def _ticks_of(result: RunResult, kind: str, detail_prefix: str = "") -> np.ndarray:
    """(T,) True on the ticks covered by ``kind`` spans whose detail starts with the prefix."""
    mask = np.zeros(result.t_s.size, dtype=bool)
    dt = result.scenario.dt_s
    for span in result.events.spans:
        if span["kind"] == kind and span["detail"].startswith(detail_prefix):
            i0 = round(span["t_start_s"] / dt)
            mask[i0 : i0 + span["ticks"]] = True
    return mask


class AdvRuns:
    """Every (scenario, law) at most once per session."""

    def __init__(self) -> None:
        self._runs: dict[tuple[str, str], AdvRun] = {}

    def get(self, name: str, law: str) -> AdvRun:
        """The filtered run of ``name`` under ``law``."""
        key = (name, law)
        if key not in self._runs:
            result = run_scenario(load_scenario(name), law=law, safety_filter=True)
            self._runs[key] = AdvRun(
                result, compute_metrics(result), _ticks_of(result, "PROTECTIVE_STOP", INFEASIBLE)
            )
        return self._runs[key]


@pytest.fixture(scope="module")
def adv_runs() -> AdvRuns:
    """Module cache of the adversarial runs."""
    return AdvRuns()


CASES = [(name, law) for name in ADV for law in LAWS]


# ----------------------------------------------------------------------------- the set


def test_adversarial_set_covers_both_robots_and_stays_short():
    assert len(ADV) >= 9
    robots = {load_scenario(n).robot for n in ADV}
    assert robots == {"ur5", "iiwa14"}
    for name in ADV:
        sc = load_scenario(name)
        assert 2.0 <= sc.duration_s <= 4.0, name
        assert sc.obstacles, f"{name} has no moving obstacle"
    assert {load_scenario(n).mode for n in ADV} == {"full", "reduced"}
    assert load_scenario("adv-singular-ur5").q_start_rad[4] == 0.0


def test_compare_selects_the_adversarial_group():
    runs = resolve_runs("adv", "dls,qp", None)
    assert sorted({name for name, _, _ in runs}) == sorted(ADV)
    assert {law for _, law, _ in runs} == {"dls", "qp"}
    paper = {name for name, _, _ in resolve_runs("paper", "dls", None)}
    assert paper and all(n.startswith("paper-") for n in paper)


def test_documented_scenarios_exist():
    assert set(INFEASIBLE_WHY) <= set(ADV)


# ----------------------------------------------------------------------------- the runs


@pytest.mark.parametrize(("name", "law"), CASES)
def test_filter_keeps_d_s_while_it_is_feasible(adv_runs, name, law):
    run = adv_runs.get(name, law)
    res, m = run.result, run.metrics
    d_s = res.scenario.params.d_safe_m
    inside = res.min_dist_m < d_s
    n_infeasible = int(run.infeasible.sum())
    if n_infeasible == 0:
        assert m["time_inside_safety_s"] == 0.0, f"{name}/{law}: inside d_s with a feasible filter"
        assert m["min_distance_m"] is None or m["min_distance_m"] >= d_s
    else:
        # Nothing enters d_s before the filter first gave up.
        first_infeasible = int(np.argmax(run.infeasible))
        if inside.any():
            assert int(np.argmax(inside)) >= first_infeasible, f"{name}/{law}"
    # With the filter on, a protective stop only ever comes from the filter.
    for span in res.events.spans:
        if span["kind"] == "PROTECTIVE_STOP":
            assert span["detail"].startswith("safety filter: "), span


@pytest.mark.parametrize(("name", "law"), CASES)
def test_infeasibility_only_where_documented(adv_runs, name, law):
    run = adv_runs.get(name, law)
    n_infeasible = int(run.infeasible.sum())
    if name not in INFEASIBLE_WHY:
        assert n_infeasible == 0, f"{name}/{law}: {n_infeasible} infeasible ticks"
        return
    # Where it is documented it happens only once an obstacle has moved: the robot alone
    # (its reference, its limits) never makes the filter infeasible.
    res = run.result
    speed = np.linalg.norm(np.diff(res.obstacles[:, :, :3], axis=0), axis=2).max(axis=1)
    first_motion = int(np.argmax(speed > 0.0)) if (speed > 0.0).any() else res.t_s.size
    if n_infeasible:
        assert int(np.argmax(run.infeasible)) >= first_motion, f"{name}/{law}"


@pytest.mark.parametrize(("name", "law"), CASES)
def test_no_law_failure_and_joints_within_limits(adv_runs, name, law):
    run = adv_runs.get(name, law)
    res = run.result
    kinds = {span["kind"] for span in res.events.spans}
    assert "NON_FINITE" not in kinds and "WORLD_UNKNOWN" not in kinds, (name, law, kinds)
    # A law failure stops the arm before the filter is consulted, so a failing tick's filter
    # feasibility is unknown. hqp's hard damper stage is the filter's damper rows again: it
    # fails (primal infeasible) only where the filter just did, taking the stop over.
    failed = _ticks_of(res, "LAW_FAILURE")
    starts = np.flatnonzero(failed & ~np.roll(failed, 1))
    for i in starts:
        assert i > 0 and run.infeasible[i - 1], f"{name}/{law}: law failure at {res.t_s[i]} s"
    robot = load_robot(res.scenario.robot, tool=res.scenario.tool)
    assert np.all(res.q_rad >= robot.q_min_rad - 1e-9), name
    assert np.all(res.q_rad <= robot.q_max_rad + 1e-9), name
    assert np.all(np.abs(res.dq_rad_s) <= robot.dq_max_rad_s + 1e-9), name
    assert np.all(np.isfinite(res.dq_rad_s))


def test_joint_limit_scenario_reaches_its_limit(adv_runs):
    """The goal of adv-joint-limit-iiwa really is next to q4's limit: some law brings q4
    within 2 deg of -120 deg, and none past it."""
    margins = []
    for law in LAWS:
        res = adv_runs.get("adv-joint-limit-iiwa", law).result
        margins.append(np.rad2deg(res.q_rad[:, 3].min()) + 120.0)
    assert min(margins) < 2.0, margins
    assert min(margins) >= -1e-7


#: Runs in which the last obstacle parks with its surface inside d_s + margin of the arm
#: as the infeasible filter left it. The filter's retreat (no close pair gets any closer,
#: instead of a stop) lets the arm move off again; before it, the stop never ended.
DEADLOCK = [("adv-elbow-behind-ur5", "dls"), ("adv-headon-ur5", "qp"), ("adv-sweep-iiwa", "mink")]


@pytest.mark.parametrize(("name", "law"), DEADLOCK)
def test_filter_recovers_once_every_obstacle_has_stopped(adv_runs, name, law):
    run = adv_runs.get(name, law)
    res = run.result
    moving = np.linalg.norm(np.diff(res.obstacles[:, :, :3], axis=0), axis=2).max(axis=1) > 0.0
    last_motion = int(np.flatnonzero(moving).max()) + 1
    settle = round(0.5 / res.scenario.dt_s)
    assert last_motion + settle < res.t_s.size
    assert not run.infeasible[last_motion + settle :].any()
