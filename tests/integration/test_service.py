"""ControlService in process, in lockstep (no zenoh): obstacle sources and their staleness,
NO_OBSTACLE_SOURCE, the web source, hold deceleration, config validation, tracker frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.service import (
    CONFIG_RANGES,
    ControlService,
    ServiceInputError,
    check_transform,
)
from controller.sim.plant import KinematicPlant
from transport.messages import GoalRequest, Obstacle, Obstacles

DT = 0.002


def _obs(*positions, frame="base", velocity=None) -> Obstacles:
    items = [
        Obstacle(id=f"o{i}", position=list(p), radius=0.04, velocity=velocity)
        for i, p in enumerate(positions)
    ]
    return Obstacles.new(frame=frame, obstacles=items)


FAR = (2.0, 2.0, 2.0)


@pytest.fixture(scope="module")
def service_factory():
    made = []

    def make(**kw) -> ControlService:
        s = ControlService("ur5", "paper-test1", **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


@pytest.fixture(scope="module")
def shared_service(service_factory) -> ControlService:
    return service_factory()


def _run(service, plant, t0, n, sources=("scripted",), every=1):
    """n lockstep ticks from t0; each source speaks every ``every`` ticks."""
    out = None
    for i in range(n):
        now = t0 + i * DT
        if i % every == 0:
            for name in sources:
                service.on_obstacles(name, _obs(FAR), now)
        out = service.on_joint_state(plant.measure(), now)
        plant.step(out.dq, DT)
        if i == 0:
            service.wait_idle()
    return out, t0 + n * DT


def _plant(service):
    r = service.robot
    return KinematicPlant(service.scenario.q_start_rad, r.q_min_rad, r.q_max_rad)


def test_no_obstacle_source_holds_and_web_does_not_count(service_factory) -> None:
    s = service_factory(enabled=True)
    plant = _plant(s)
    out, t = _run(s, plant, 10.0, 5, sources=())
    assert out.telemetry["supervisor"] == "NO_OBSTACLE_SOURCE"
    out, t = _run(s, plant, t, 400, sources=("web",))
    assert out.telemetry["supervisor"] == "NO_OBSTACLE_SOURCE"
    assert not out.dq.any()  # held still although the plan would have moved by now
    out, t = _run(s, plant, t, 50, sources=("cam",))
    assert out.telemetry["supervisor"] == "OK"
    assert np.abs(out.dq).max() > 0.0
    assert s.obstacle_age_s(t)[1] == "OK"
    # The web source going silent changes nothing; the only tracker going silent stops.
    out, t = _run(s, plant, t, 40, sources=("cam",))
    assert out.telemetry["supervisor"] == "OK"


def test_no_obstacles_flag_runs_without_a_source(service_factory) -> None:
    s = service_factory(enabled=True, no_obstacles=True)
    out, _ = _run(s, _plant(s), 10.0, 400, sources=())
    assert out.telemetry["supervisor"] == "OK"
    assert np.abs(out.dq).max() > 0.0


def test_staleness_is_per_source_and_liveliness_is_immediate(service_factory) -> None:
    s = service_factory(enabled=True)
    plant = _plant(s)
    _, t = _run(s, plant, 10.0, 20, sources=("a", "b"))
    # b falls silent: stale once its age passes 50 ms, although a keeps speaking.
    states = []
    for _ in range(40):
        s.on_obstacles("a", _obs(FAR), t)
        out = s.on_joint_state(plant.measure(), t)
        plant.step(out.dq, DT)
        states.append(out.telemetry["supervisor"])
        t += DT
    first_stale = states.index("STALE_OBSTACLES")
    assert 24 <= first_stale <= 27  # 50 ms / 2 ms after b's last message
    assert s.obstacle_age_s(t)[0] > 0.05
    s.apply_config({"drop_source": "b"})
    out, t = _run(s, plant, t, 2, sources=("a",))
    assert out.telemetry["supervisor"] == "OK"
    # a's liveliness token goes away: stale at the very next tick, while it still publishes.
    s.on_liveliness("a", False, t)
    out, t = _run(s, plant, t, 1, sources=())
    assert out.telemetry["supervisor"] == "STALE_OBSTACLES"
    assert math.isinf(s.obstacle_age_s(t)[0])
    s.on_liveliness("a", True, t)
    out, t = _run(s, plant, t, 1, sources=("a",))
    assert out.telemetry["supervisor"] == "OK"
    assert out.telemetry["counters"]["stale_periods"] == 2  # b silent, then a gone


def test_disable_decelerates_within_the_acceleration_limit(service_factory) -> None:
    s = service_factory(enabled=True)
    plant = _plant(s)
    out, t = _run(s, plant, 10.0, 1200, every=5)
    dq = out.dq
    assert np.abs(dq).max() > 0.05  # moving along the plan
    assert s.apply_config({"enabled": False})["enabled"] is False
    a_max = s.robot.ddq_max_rad_s2
    for k in range(500):
        out, t = _run(s, plant, t, 1, every=5)
        step = np.abs(out.dq - dq)
        assert np.all(step <= a_max * DT * (1 + 1e-9) + 1e-12), k
        dq = out.dq
        if not dq.any():
            break
    assert not dq.any()
    assert out.telemetry["supervisor"] == "DISABLED" and out.telemetry["enabled"] is False


def test_a_gap_in_the_states_restarts_the_acceleration_limit_from_the_measured_velocity(
    service_factory,
) -> None:
    s = service_factory(enabled=True)
    plant = _plant(s)
    out, t = _run(s, plant, 10.0, 1200, every=5)
    dq = out.dq
    assert np.abs(dq).max() > 0.05  # moving along the plan
    gaps = out.telemetry["counters"]["state_gaps"]
    step = s.robot.ddq_max_rad_s2 * DT * (1 + 1e-9) + 1e-12
    # A state on time is held to the last command.
    t += DT
    out = s.on_joint_state(plant.measure(), t, dq_measured=np.zeros_like(dq))
    assert np.all(np.abs(out.dq - dq) <= step)
    assert out.telemetry["counters"]["state_gaps"] == gaps
    dq = out.dq
    # The next one comes 30 ms later (state_timeout 20 ms), the arm stopped meanwhile (a
    # driver's own stop): the limit starts from the measured velocity, not the last command.
    t += 0.03
    s.on_obstacles("scripted", _obs(FAR), t)
    out = s.on_joint_state(plant.measure(), t, dq_measured=np.zeros_like(dq))
    assert np.all(np.abs(out.dq) <= step)
    assert np.abs(out.dq - dq).max() > step.max()
    assert out.telemetry["counters"]["state_gaps"] == gaps + 1


@pytest.mark.parametrize("key", sorted(CONFIG_RANGES))
def test_config_ranges_refuse_out_of_range_and_change_nothing(shared_service, key) -> None:
    svc = shared_service
    before = svc.get_config()
    lo, hi, lo_in, _, _ = CONFIG_RANGES[key]
    bad = [hi * 1.5 + 1.0, lo - 1.0, "x", True]
    if not lo_in:
        bad.append(lo)
    for value in bad:
        with pytest.raises(ConfigError) as err:
            svc.apply_config({key: value, "mode": "reduced"})
        assert err.value.field == key, value
        assert svc.get_config() == before
    if key not in ("d_crit_m", "r0_m", "r_max_m", "d_safe_m"):  # ordered among themselves
        assert svc.apply_config({key: hi})[key] == hi
        svc.apply_config({key: before[key]})
    assert svc.get_config() == before


def test_config_refusals_name_the_field(service_factory) -> None:
    s = service_factory()
    before = s.get_config()
    for changes, field in (
        ({"law": "foo"}, "law"),
        ({"mode": "half"}, "mode"),
        ({"enabled": 1}, "enabled"),
        ({"scenario": "nope"}, "scenario"),
        ({"scenario": "paper-test5"}, "scenario"),  # the iiwa's
        ({"scenario": "paper-test2"}, "scenario"),  # another tool
        ({"drop_source": "ghost"}, "drop_source"),
        ({"k_e": 2.0, "d_crit_m": 0.5}, "gains"),
        ({"bogus": 1}, "gains.bogus"),
    ):
        with pytest.raises(ConfigError) as err:
            s.apply_config(changes)
        assert err.value.field == field, changes
    assert s.get_config() == before
    new = s.apply_config({"scenario": "paper-test3", "k_e": 7.0})
    assert new["scenario"] == "paper-test3" and new["k_e"] == 7.0


def test_tracker_frame_needs_a_transform(service_factory) -> None:
    s = service_factory()
    with pytest.raises(ServiceInputError) as err:
        s.on_obstacles("cam", _obs((0.1, 0.2, 0.3), frame="tracker"), 1.0)
    assert err.value.field == "frame"
    assert s.counters["rejected_messages"] == 1
    assert "cam" not in s.sources
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90° about z
    T[:3, 3] = [1.0, 0.0, 0.5]
    t_svc = service_factory(tracker_transform=T)
    t_svc.on_obstacles("cam", _obs((0.1, 0.2, 0.3), frame="tracker", velocity=[1, 0, 0]), 1.0)
    world = t_svc._world_set()
    np.testing.assert_allclose(world.position_m[-1], [0.8, 0.1, 0.8])
    np.testing.assert_allclose(world.velocity_m_s[-1], [0.0, 1.0, 0.0])
    with pytest.raises(ConfigError):
        check_transform(np.diag([1.0, 1.0, -1.0, 1.0]))


def test_velocity_estimated_from_successive_positions(service_factory) -> None:
    s = service_factory()
    s.on_obstacles("cam", _obs((0.0, 0.0, 1.0)), 1.0)
    s.on_obstacles("cam", _obs((0.01, 0.0, 1.0)), 1.02)
    np.testing.assert_allclose(s._world_set().velocity_m_s[-1], [0.5, 0.0, 0.0])


def test_goal_beyond_reach_refused(service_factory) -> None:
    s = service_factory()
    assert 0.9 < s.reach_m < 1.1  # UR5 with its tool: about 1 m
    with pytest.raises(ConfigError) as err:
        s.request_goal(GoalRequest.new(position=[0.0, 0.0, 1.5]))
    assert err.value.field == "position"
