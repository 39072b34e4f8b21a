"""ObstacleSet: construction, defaults and validation."""

import numpy as np
import pytest

from tasks.obstacles import ObstacleSet


def test_from_points_defaults_to_still_points():
    obstacles = ObstacleSet.from_points([[0.1, 0.2, 0.3], [1.0, 0.0, 0.0]])
    assert len(obstacles) == 2
    np.testing.assert_array_equal(obstacles.velocity_m_s, np.zeros((2, 3)))
    np.testing.assert_array_equal(obstacles.radius_m, np.zeros(2))
    assert obstacles.position_m.dtype == np.float64
    assert obstacles.ids == ()


def test_from_points_accepts_one_point_shared_velocity_and_scalar_radius():
    obstacles = ObstacleSet.from_points([1, 2, 3], velocity_m_s=[0.0, 0.0, -1.0], radius_m=0.05)
    assert obstacles.position_m.shape == (1, 3)
    np.testing.assert_array_equal(obstacles.velocity_m_s, [[0.0, 0.0, -1.0]])
    np.testing.assert_array_equal(obstacles.radius_m, [0.05])
    many = ObstacleSet.from_points(np.zeros((4, 3)), velocity_m_s=[1.0, 0.0, 0.0], ids="abcd")
    np.testing.assert_array_equal(many.velocity_m_s, np.tile([1.0, 0.0, 0.0], (4, 1)))
    assert many.ids == ("a", "b", "c", "d")


def test_empty_set():
    empty = ObstacleSet.empty()
    assert len(empty) == 0
    assert empty.position_m.shape == (0, 3)
    assert empty.velocity_m_s.shape == (0, 3)
    assert empty.radius_m.shape == (0,)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (
            {
                "position_m": np.zeros((2, 2)),
                "velocity_m_s": np.zeros((2, 3)),
                "radius_m": np.zeros(2),
            },
            "position_m",
        ),
        (
            {
                "position_m": np.zeros((2, 3)),
                "velocity_m_s": np.zeros((3, 3)),
                "radius_m": np.zeros(2),
            },
            "velocity_m_s",
        ),
        (
            {
                "position_m": np.zeros((2, 3)),
                "velocity_m_s": np.zeros((2, 3)),
                "radius_m": np.zeros(3),
            },
            "radius_m",
        ),
        (
            {
                "position_m": np.full((1, 3), np.nan),
                "velocity_m_s": np.zeros((1, 3)),
                "radius_m": np.zeros(1),
            },
            "position_m",
        ),
        (
            {
                "position_m": np.zeros((1, 3)),
                "velocity_m_s": np.full((1, 3), np.inf),
                "radius_m": np.zeros(1),
            },
            "velocity_m_s",
        ),
        (
            {
                "position_m": np.zeros((1, 3)),
                "velocity_m_s": np.zeros((1, 3)),
                "radius_m": np.array([-0.1]),
            },
            "radius_m",
        ),
        (
            {
                "position_m": np.zeros((1, 3)),
                "velocity_m_s": np.zeros((1, 3)),
                "radius_m": np.array([np.nan]),
            },
            "radius_m",
        ),
        (
            {
                "position_m": np.zeros((1, 3)),
                "velocity_m_s": np.zeros((1, 3)),
                "radius_m": np.array([np.inf]),
            },
            "radius_m",
        ),
        (
            {
                "position_m": np.zeros((2, 3)),
                "velocity_m_s": np.zeros((2, 3)),
                "radius_m": np.zeros(2),
                "ids": ("only-one",),
            },
            "ids",
        ),
    ],
)
def test_invalid_fields_raise_value_error_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ObstacleSet(**kwargs)


def test_non_numeric_position_raises():
    with pytest.raises(ValueError, match="position_m"):
        ObstacleSet.from_points([["a", "b", "c"]])


def test_frozen():
    obstacles = ObstacleSet.from_points([0.0, 0.0, 0.0])
    with pytest.raises(AttributeError):
        obstacles.radius_m = np.ones(1)
