"""Joint velocity bounds: closed forms, never inverted, viability, empty-set resolution."""

import numpy as np
import pytest

from tasks.joint_limits import JointLimits, joint_velocity_bounds, scale_to_limits

N = 7
Q_MIN = np.full(N, -2.0)
Q_MAX = np.full(N, 2.0)
DQ_MAX = np.linspace(1.0, 2.5, N)
DDQ_MAX = np.full(N, 10.0)
DT = 0.002
GAMMA = 0.5


def _bounds(q, dq_prev, **kwargs):
    return joint_velocity_bounds(q, dq_prev, Q_MIN, Q_MAX, DQ_MAX, DDQ_MAX, DT, GAMMA, **kwargs)


def test_far_from_limits_the_acceleration_window_inside_the_speed_limit():
    dq_prev = np.linspace(-0.9, 2.4, N)
    bounds = _bounds(np.zeros(N), dq_prev)
    np.testing.assert_allclose(bounds.lower, np.maximum(dq_prev - 10 * DT, -DQ_MAX))
    np.testing.assert_allclose(bounds.upper, np.minimum(dq_prev + 10 * DT, DQ_MAX))


def test_without_braking_equals_design_intersection_when_it_is_not_empty():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(2000):
        q = rng.uniform(-2.0, 2.0, N)
        dq_prev = rng.uniform(-1.0, 1.0, N) * DQ_MAX
        lo = np.max([-DQ_MAX, (Q_MIN - q) * GAMMA / DT, dq_prev - DDQ_MAX * DT], axis=0)
        hi = np.min([DQ_MAX, (Q_MAX - q) * GAMMA / DT, dq_prev + DDQ_MAX * DT], axis=0)
        ok = lo <= hi
        bounds = _bounds(q, dq_prev, braking=False)
        np.testing.assert_allclose(bounds.lower[ok], lo[ok])
        np.testing.assert_allclose(bounds.upper[ok], hi[ok])
        checked += ok.sum()
    assert checked > 1000


def test_random_inputs_never_invert_and_respect_speed_and_position():
    rng = np.random.default_rng(1)
    for _ in range(3000):
        q = rng.uniform(-3.0, 3.0, N)  # includes joints outside their range
        dq_prev = rng.uniform(-3.0, 3.0, N) * DQ_MAX  # includes speeds above the limit
        braking = bool(rng.integers(2))
        bounds = _bounds(q, dq_prev, braking=braking)
        assert (bounds.lower <= bounds.upper).all()
        assert (bounds.lower >= -DQ_MAX - 1e-12).all()
        assert (bounds.upper <= DQ_MAX + 1e-12).all()
        inside = (q >= Q_MIN) & (q <= Q_MAX)
        for dq in (bounds.lower, bounds.upper):
            q_next = q + dq * DT
            assert (q_next[inside] <= Q_MAX[inside] + 1e-12).all()
            assert (q_next[inside] >= Q_MIN[inside] - 1e-12).all()
        # outside the range: never further out
        above, below = q > Q_MAX, q < Q_MIN
        assert (bounds.upper[above] <= 1e-12).all()
        assert (bounds.lower[below] >= -1e-12).all()


def test_too_fast_to_stop_collapses_to_the_position_bound():
    q = np.full(N, 1.999)  # 1 mrad from q_max
    dq_prev = 0.9 * DQ_MAX  # cannot decelerate to the position bound in one tick
    for braking in (False, True):
        bounds = _bounds(q, dq_prev, braking=braking)
        np.testing.assert_allclose(bounds.lower, bounds.upper)
        assert (bounds.upper <= (Q_MAX - q) * GAMMA / DT + 1e-12).all()
        assert (bounds.upper < dq_prev - DDQ_MAX * DT).all()  # the acceleration limit gives way
    # mirrored at q_min
    bounds = _bounds(-q, -dq_prev)
    np.testing.assert_allclose(bounds.lower, bounds.upper)
    assert (bounds.lower >= (Q_MIN + q) * GAMMA / DT - 1e-12).all()


def test_speed_limit_wins_over_the_acceleration_window():
    dq_prev = 2.0 * DQ_MAX
    bounds = _bounds(np.zeros(N), dq_prev)
    np.testing.assert_allclose(bounds.lower, DQ_MAX)
    np.testing.assert_allclose(bounds.upper, DQ_MAX)


def _drive_into_limit(braking):
    """Command the upper bound every tick, as a greedy law would, and integrate."""
    q = np.zeros(N)
    dq = np.zeros(N)
    worst_jump = 0.0
    worst_q = -np.inf
    for _ in range(3000):
        bounds = _bounds(q, dq, braking=braking)
        new = bounds.upper
        worst_jump = max(worst_jump, float(np.max(np.abs(new - dq) - DDQ_MAX * DT)))
        dq = new
        q = q + dq * DT
        worst_q = max(worst_q, float(np.max(q - Q_MAX)))
    return worst_jump, worst_q, q


def test_braking_bound_stops_at_the_limit_within_the_acceleration_limit():
    worst_jump, worst_q, q = _drive_into_limit(braking=True)
    assert worst_jump <= 1e-9  # the acceleration limit never had to give way
    assert worst_q <= 1e-12
    np.testing.assert_allclose(q, Q_MAX, atol=1e-3)


def test_without_braking_the_limit_is_kept_by_breaking_the_acceleration_limit():
    worst_jump, worst_q, _ = _drive_into_limit(braking=False)
    assert worst_q <= 1e-12
    assert worst_jump > 1.0  # a hard stop: the reason braking is on by default


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 0.0}, "dt"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma": 1.5}, "gamma"),
        ({"dq_max": -1.0}, "dq_max"),
        ({"ddq_max": 0.0}, "ddq_max"),
        ({"q_min": np.full(N, 3.0)}, "q_min"),
        ({"dq_prev": np.zeros(N - 1)}, "dq_prev"),
        ({"dq_prev": np.full(N, np.nan)}, "NaN"),
        ({"q": np.full(N, np.nan)}, "NaN"),
    ],
)
def test_validation(kwargs, match):
    args = {
        "q": np.zeros(N),
        "dq_prev": np.zeros(N),
        "q_min": Q_MIN,
        "q_max": Q_MAX,
        "dq_max": DQ_MAX,
        "ddq_max": DDQ_MAX,
        "dt": DT,
        "gamma": GAMMA,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        joint_velocity_bounds(**args)


def test_scale_to_limits_keeps_direction():
    rng = np.random.default_rng(2)
    for _ in range(100):
        dq = rng.normal(size=N) * 3
        scaled, scale = scale_to_limits(dq, DQ_MAX)
        assert 0.0 < scale <= 1.0
        np.testing.assert_allclose(scaled, scale * dq)
        assert (np.abs(scaled) <= DQ_MAX + 1e-12).all()
        if scale < 1.0:
            assert np.max(np.abs(scaled) / DQ_MAX) == pytest.approx(1.0)
    inside = 0.5 * DQ_MAX
    scaled, scale = scale_to_limits(inside, DQ_MAX)
    assert scale == 1.0
    np.testing.assert_array_equal(scaled, inside)
    scaled, scale = scale_to_limits(np.zeros(N), 1.0)
    assert scale == 1.0
    with pytest.raises(ValueError, match="finite"):
        scale_to_limits(np.full(N, np.inf), DQ_MAX)
    with pytest.raises(ValueError, match="dq_max"):
        scale_to_limits(np.ones(N), 0.0)


def test_joint_limits_object_matches_the_function_and_broadcasts_scalars():
    limits = JointLimits(Q_MIN, Q_MAX, 1.5, 10.0, DT, GAMMA)
    np.testing.assert_array_equal(limits.dq_max_rad_s, np.full(N, 1.5))
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.uniform(-2.5, 2.5, N)
        dq_prev = rng.uniform(-2.0, 2.0, N)
        got = limits.velocity_bounds(q, dq_prev)
        ref = joint_velocity_bounds(q, dq_prev, Q_MIN, Q_MAX, 1.5, 10.0, DT, GAMMA)
        np.testing.assert_array_equal(got.lower, ref.lower)
        np.testing.assert_array_equal(got.upper, ref.upper)
    with pytest.raises(ValueError, match="dq_max_rad_s"):
        JointLimits(Q_MIN, Q_MAX, np.ones(3), 10.0, DT, GAMMA)
    with pytest.raises(ValueError, match="shape"):
        limits.velocity_bounds(np.zeros(3), np.zeros(3))
