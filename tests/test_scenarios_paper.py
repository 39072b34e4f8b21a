"""The paper's qualitative claims, checked on the shipped scenarios (law as shipped: dls).

Every run comes from the session cache in ``conftest.py``: each scenario is simulated once.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.sim.run import RunResult
from controller.sim.scenario import load_scenario, scenario_names
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet

PAPER = tuple(n for n in scenario_names() if n.startswith("paper-"))
REDUCED = ("paper-test2", "paper-test3")
#: Range of UR5 joint 5 (wrist 2, index 4) allowed in Reduced mode. Measured: 0.0 in both
#: Reduced scenarios, against 2.0 deg in Full mode (paper-test1).
WRIST2_RANGE_MAX_DEG = 0.1
#: The iiwa regions at the tool end: the tool sphere E and the wrist spheres C, C1, C2.
IIWA_TOOL_END_REGIONS = ("E", "C", "C1", "C2")


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T,) angle between the rows of two (T, 3) arrays of unit vectors, deg."""
    cos = np.clip(np.sum(a * b, axis=1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def test_every_paper_scenario_is_shipped() -> None:
    expected = {f"paper-test{i}" for i in range(1, 6)} | {"paper-fig4"}
    expected |= {f"paper-test6-ke{k}" for k in (10, 12, 15)}
    assert set(PAPER) == expected


@pytest.mark.parametrize("name", PAPER)
def test_no_region_enters_the_safety_distance_and_the_goal_is_reached(scenario_runs, name):
    run = scenario_runs.get(name)
    m, res = run.metrics, run.result
    assert res.law == "dls"
    d_s = m["safety_distance_m"]
    assert m["time_inside_safety_s"] == 0.0
    assert m["min_distance_m"] >= d_s
    # Independently of the metric: every logged tick keeps d_s.
    assert np.all(res.min_dist_m >= d_s)
    # Not vacuous: an obstacle came inside the influence radius of some region.
    assert m["min_distance_m"] < res.scenario.params.r0_m
    assert m["goal_reached"]
    assert np.linalg.norm(res.ee_m[-1] - res.goal_m) < 0.005
    assert m["time_to_goal_s"] < res.scenario.duration_s


@pytest.mark.parametrize("name", REDUCED)
def test_reduced_mode_keeps_the_tool_vertical_and_wrist_2_still(scenario_runs, name):
    run = scenario_runs.get(name)
    res = run.result
    assert res.scenario.mode == "reduced"
    assert res.robot_name == "ur5"
    assert run.metrics["tilt_deviation_max_deg"] <= 1.0
    # The tool axis against its own start (the reference holds the start orientation).
    tilt_from_start = _angle_deg(res.tool_z, np.broadcast_to(res.tool_z[0], res.tool_z.shape))
    assert tilt_from_start.max() <= 1.0
    wrist2 = np.degrees(res.q_rad[:, 4])
    assert wrist2.max() - wrist2.min() < WRIST2_RANGE_MAX_DEG
    # The arm did dodge: other joints moved by degrees.
    spans = np.degrees(res.q_rad.max(axis=0) - res.q_rad.min(axis=0))
    assert np.sort(spans)[-2] > 5.0


def test_full_mode_lets_the_tool_tilt(scenario_runs):
    """Contrast with Reduced mode: in Full mode (Test 1) avoidance tilts the tool."""
    run = scenario_runs.get("paper-test1")
    res = run.result
    assert res.scenario.mode == "full"
    assert run.metrics["tilt_deviation_max_deg"] > 1.0
    wrist2 = np.degrees(res.q_rad[:, 4])
    assert wrist2.max() - wrist2.min() > 10 * WRIST2_RANGE_MAX_DEG


def test_test6_rms_jerk_grows_with_the_clik_gain(scenario_runs):
    names = ("paper-test6-ke10", "paper-test6-ke12", "paper-test6-ke15")
    runs = [scenario_runs.get(n) for n in names]
    assert [r.result.scenario.params.k_e for r in runs] == [10.0, 12.0, 15.0]
    jerk = [r.metrics["rms_jerk_rad_s3"] for r in runs]
    print("\nTest 6 RMS jerk [rad/s^3] for k_e = 10, 12, 15:", [round(j, 2) for j in jerk])
    assert jerk[0] < jerk[1] < jerk[2]
    # The same ordering from the logged commands directly.
    dt = runs[0].result.scenario.dt_s
    direct = [
        float(np.sqrt(np.mean((np.diff(r.result.dq_rad_s, n=2, axis=0) / dt**2) ** 2)))
        for r in runs
    ]
    np.testing.assert_allclose(direct, jerk, rtol=1e-12)


def test_test5_tracks_the_tool_while_an_inner_link_dodges(scenario_runs):
    run = scenario_runs.get("paper-test5")
    res, m = run.result, run.metrics
    assert res.robot_name == "iiwa14"
    assert m["ee_position_error_max_mm"] <= 10.0
    i = int(np.argmin(res.min_dist_m))
    closest = res.region_names[res.closest_region[i]]
    print(
        f"\nTest 5: closest region at the nearest approach ({res.min_dist_m[i]:.3f} m): {closest}"
    )
    assert closest not in IIWA_TOOL_END_REGIONS
    # The obstacle was close enough to that inner link for the repulsion to act.
    assert res.min_dist_m[i] < res.scenario.params.r0_m


def test_test5_hqp_avoids_in_the_null_space_first(scenario_runs):
    """hqp's last level carries the paper's repulsion in the tracked rows' null space: the
    elbow yields before the damper has to act, so the tool keeps its line as dls does."""
    hqp = scenario_runs.get("paper-test5", law="hqp").metrics
    dls = scenario_runs.get("paper-test5", law="dls").metrics
    print(
        f"\nTest 5 EE max: hqp {hqp['ee_position_error_max_mm']:.2f} mm, "
        f"dls {dls['ee_position_error_max_mm']:.2f} mm"
    )
    assert hqp["ee_position_error_max_mm"] <= 6.0
    assert hqp["time_inside_safety_s"] == 0.0
    assert hqp["min_distance_m"] > hqp["safety_distance_m"]


def _reference_tool_distance(res: RunResult, tool_radius_m: float) -> np.ndarray:
    """(T,) distance of a sphere of the tool region's radius at the reference tool point, m.

    The tool region (a capsule ending at the tool point) contains that sphere, so on a
    robot tracking the reference exactly its distance would be at most this.
    """
    r_tool = np.array([tool_radius_m])
    out = np.empty(len(res.t_s))
    for i, p in enumerate(res.ref_m):
        obs = ObstacleSet.from_points(res.obstacles[i, :, :3], radius_m=res.obstacles[i, :, 3])
        out[i] = region_distances(p[None], p[None], r_tool, obs).dist_m.min()
    return out


def test_test1_avoids_what_the_reference_alone_would_hit(scenario_runs, robot_factory):
    run = scenario_runs.get("paper-test1")
    res = run.result
    sc = res.scenario
    robot = robot_factory(sc.robot, sc.tool)
    assert robot.region_names[-1] == "F-G"  # the region that ends at the tool point
    d_ref = _reference_tool_distance(res, float(robot.region_radius_m[-1]))
    # Following the reference exactly would bring the tool region inside d_s ...
    assert d_ref.min() < sc.params.d_safe_m
    # ... the controller instead leaves the reference by more than 2 cm near the hand ...
    near = res.min_dist_m < sc.params.r0_m
    deviation = np.linalg.norm(res.ee_m - res.ref_m, axis=1)
    print(
        f"\nTest 1: reference-pose tool distance min {d_ref.min():.3f} m; "
        f"tool off the reference by up to {deviation[near].max() * 1e3:.1f} mm near the hand"
    )
    assert deviation[near].max() > 0.02
    # ... and keeps d_s where the reference would not.
    assert res.min_dist_m[np.argmin(d_ref)] >= sc.params.d_safe_m


@pytest.mark.parametrize("name", PAPER)
def test_joint_speeds_and_positions_stay_inside_the_limits(scenario_runs, robot_factory, name):
    run = scenario_runs.get(name)
    res, m = run.result, run.metrics
    robot = robot_factory(res.scenario.robot, res.scenario.tool)
    speed = np.asarray(m["max_joint_speed_rad_s"])
    limit = np.asarray(m["joint_speed_limit_rad_s"])
    np.testing.assert_array_equal(limit, robot.dq_max_rad_s)
    np.testing.assert_allclose(speed, np.abs(res.dq_rad_s).max(axis=0))
    print(
        f"\n{name} ({res.law}): max |dq| {np.round(speed, 3).tolist()} rad/s, "
        f"max ratio to limit {np.max(speed / limit):.3f}, min distance {m['min_distance_m']:.4f} m"
    )
    assert np.all(speed < limit)
    assert np.all(res.q_rad >= robot.q_min_rad) and np.all(res.q_rad <= robot.q_max_rad)
    accel = np.abs(np.diff(res.dq_rad_s, axis=0)) / res.scenario.dt_s
    assert np.all(accel <= robot.ddq_max_rad_s2 * (1 + 1e-9))


def test_reduced_scenarios_are_loaded_in_reduced_mode() -> None:
    for name in REDUCED:
        assert load_scenario(name).mode == "reduced"
    assert load_scenario("paper-test1").mode == "full"
