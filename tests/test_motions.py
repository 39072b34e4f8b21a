"""Scripted obstacle motions: positions and their velocities agree."""

from __future__ import annotations

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.sim.motions import ScriptedObstacle, motion_from_dict, obstacles_at


@pytest.mark.parametrize(
    "spec",
    [
        {
            "motion": "waypoints",
            "times_s": [0.5, 1.0, 2.0],
            "positions_m": [[0, 0, 0], [0.1, 0, 0], [0.1, 0.2, 0.3]],
        },
        {
            "motion": "linear",
            "start_m": [0, 0, 1],
            "velocity_m_s": [0.3, 0, -0.1],
            "t_start_s": 1.0,
            "t_end_s": 2.0,
        },
        {
            "motion": "oscillation",
            "center_m": [0, 0, 1],
            "amplitude_m": [0, 0.1, 0.05],
            "period_s": 1.5,
        },
    ],
)
def test_velocity_is_the_derivative_of_position(spec: dict) -> None:
    motion = motion_from_dict(spec, "obstacles[0]")
    h = 1e-6
    for t in np.linspace(0.0, 2.5, 37):
        p_plus, _ = motion.state(t + h)
        p_minus, _ = motion.state(t - h)
        _, v = motion.state(t)
        fd = (p_plus - p_minus) / (2 * h)
        if np.allclose(motion.state(t + 2 * h)[1], motion.state(t - 2 * h)[1]):
            np.testing.assert_allclose(v, fd, atol=1e-5)


def test_linear_motion_ends_where_expected() -> None:
    motion = motion_from_dict(
        {
            "motion": "linear",
            "start_m": [0, 0, 1],
            "velocity_m_s": [0.2, 0, 0],
            "t_start_s": 1.0,
            "t_end_s": 3.0,
        },
        "o",
    )
    np.testing.assert_allclose(motion.state(10.0)[0], [0.4, 0, 1])
    np.testing.assert_allclose(motion.state(0.0)[0], [0, 0, 1])


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        ({"motion": "teleport"}, "obstacles[0].motion"),
        ({"motion": "static", "position_m": [0, 1]}, "obstacles[0].position_m"),
        (
            {"motion": "waypoints", "times_s": [1.0, 0.5], "positions_m": [[0, 0, 0], [1, 1, 1]]},
            "obstacles[0].times_s",
        ),
        (
            {
                "motion": "oscillation",
                "center_m": [0, 0, 0],
                "amplitude_m": [0, 0, 1],
                "period_s": 0,
            },
            "obstacles[0].period_s",
        ),
    ],
)
def test_bad_motion_names_the_field(spec: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        motion_from_dict(spec, "obstacles[0]")
    assert err.value.field == field
    if field.endswith("motion"):
        assert "waypoints" in str(err.value) and "oscillation" in str(err.value)


def test_obstacles_at_stacks_every_obstacle() -> None:
    obs = [
        ScriptedObstacle("a", 0.05, motion_from_dict({"position_m": [1, 2, 3]}, "a")),
        ScriptedObstacle("b", 0.0, motion_from_dict({"position_m": [0, 0, 0]}, "b")),
    ]
    s = obstacles_at(obs, 0.3)
    assert len(s) == 2 and s.ids == ("a", "b")
    np.testing.assert_allclose(s.radius_m, [0.05, 0.0])
    assert len(obstacles_at([], 0.0)) == 0
