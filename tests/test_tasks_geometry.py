"""Region/obstacle distances against brute force, and degenerate cases."""

import timeit

import numpy as np
import pytest

from tasks.geometry import RegionDistances, region_distances, segment_point_closest
from tasks.obstacles import ObstacleSet


def _random_scene(rng, k=9, m=7, sphere_regions=3):
    a = rng.uniform(-1.0, 1.0, (k, 3))
    b = a + rng.uniform(-0.5, 0.5, (k, 3))
    b[:sphere_regions] = a[:sphere_regions]  # sphere regions
    radius = rng.uniform(0.0, 0.1, k)
    obstacles = ObstacleSet.from_points(
        rng.uniform(-1.2, 1.2, (m, 3)), radius_m=rng.uniform(0, 0.1, m)
    )
    return a, b, radius, obstacles


def _brute_force(a, b, radius, obstacles, samples=20001):
    s = np.linspace(0.0, 1.0, samples)
    points = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]  # (K, S, 3)
    gaps = np.linalg.norm(
        points[:, :, None, :] - obstacles.position_m[None, None], axis=-1
    )  # K,S,M
    best = gaps.argmin(axis=1)  # (K, M)
    dist = gaps.min(axis=1) - radius[:, None] - obstacles.radius_m[None, :]
    return dist, s[best]


def test_distances_match_dense_sampling_of_the_axis():
    rng = np.random.default_rng(1)
    a, b, radius, obstacles = _random_scene(rng)
    got = region_distances(a, b, radius, obstacles)
    dist_bf, t_bf = _brute_force(a, b, radius, obstacles)
    # exact minimum <= every sample; samples 1/20000 apart along <= 0.87 m
    assert (got.dist_m <= dist_bf + 1e-12).all()
    np.testing.assert_allclose(got.dist_m, dist_bf, atol=1e-8)
    moving = np.linalg.norm(b - a, axis=1) > 0
    np.testing.assert_allclose(got.t[moving], t_bf[moving], atol=2e-3)


def test_points_normals_and_parameter_are_consistent():
    rng = np.random.default_rng(2)
    a, b, radius, obstacles = _random_scene(rng)
    got = region_distances(a, b, radius, obstacles)
    assert got.dist_m.shape == (9, 7)
    assert got.p_robot_m.shape == got.normal.shape == (9, 7, 3)
    assert ((got.t >= 0.0) & (got.t <= 1.0)).all()
    np.testing.assert_allclose(
        got.p_robot_m, a[:, None] + got.t[..., None] * (b - a)[:, None], atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.norm(got.normal, axis=-1), 1.0, atol=1e-12)
    offset = got.p_robot_m - obstacles.position_m[None]
    np.testing.assert_allclose(
        offset, got.normal * np.linalg.norm(offset, axis=-1)[..., None], atol=1e-12
    )
    # sphere regions: distance from the centre
    np.testing.assert_allclose(
        got.dist_m[:3],
        np.linalg.norm(a[:3, None] - obstacles.position_m[None], axis=-1)
        - radius[:3, None]
        - obstacles.radius_m[None],
    )


def test_closed_form_capsule_cases():
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0]])
    obstacles = ObstacleSet.from_points(
        [[0.3, 0.5, 0.0], [-0.4, 0.0, 0.3], [1.6, 0.8, 0.0]], radius_m=[0.1, 0.0, 0.2]
    )
    got = region_distances(a, b, 0.05, obstacles)
    np.testing.assert_allclose(got.dist_m[0], [0.5 - 0.15, 0.5 - 0.05, 1.0 - 0.25])
    np.testing.assert_allclose(got.t[0], [0.3, 0.0, 1.0])
    np.testing.assert_allclose(got.normal[0, 0], [0.0, -1.0, 0.0])
    np.testing.assert_allclose(got.normal[0, 1], [0.8, 0.0, -0.6])


def test_all_sphere_shortcut_matches_the_general_path():
    rng = np.random.default_rng(6)
    a = rng.uniform(-1, 1, (14, 3))
    obstacles = ObstacleSet.from_points(rng.uniform(-1, 1, (5, 3)), radius_m=0.03)
    obstacles_and_centre = ObstacleSet.from_points(np.vstack([obstacles.position_m, a[3]]))
    for obs in (obstacles, obstacles_and_centre):
        fast = region_distances(a, a, 0.08, obs)  # same object: spheres
        general = region_distances(a, a.copy(), 0.08, obs)
        for name in ("dist_m", "t", "p_robot_m", "normal"):
            np.testing.assert_allclose(getattr(fast, name), getattr(general, name), atol=1e-15)


def test_penetration_is_negative():
    got = region_distances([[0, 0, 0]], [[0, 0, 1]], 0.1, ObstacleSet.from_points([0.05, 0, 0.5]))
    np.testing.assert_allclose(got.dist_m, [[-0.05]])


def test_coincident_point_gives_unit_normal_perpendicular_to_the_axis():
    a = np.array([[0.0, 0.0, 0.0], [0.2, 0.2, 0.2]])
    b = np.array([[0.0, 0.0, 1.0], [0.2, 0.2, 0.2]])  # a capsule and a sphere region
    obstacles = ObstacleSet.from_points([[0.0, 0.0, 0.4], [0.2, 0.2, 0.2]], radius_m=0.01)
    got = region_distances(a, b, [0.1, 0.05], obstacles)
    for array in (got.dist_m, got.t, got.p_robot_m, got.normal):
        assert np.isfinite(array).all()
    np.testing.assert_allclose(np.linalg.norm(got.normal, axis=-1), 1.0)
    assert abs(got.normal[0, 0] @ [0.0, 0.0, 1.0]) < 1e-12
    np.testing.assert_allclose(got.dist_m[0, 0], -0.11)
    np.testing.assert_allclose(got.dist_m[1, 1], -0.06)


def test_degenerate_and_tiny_segments_have_no_nan():
    a = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    b = a + np.array([[0.0, 0.0, 0.0], [1e-160, 0.0, 1e-170], [1e-13, 1e-14, 0.0]])
    assert (b != a).any(axis=1)[1:].all()
    obstacles = ObstacleSet.from_points([[0.0, 0.0, 0.0], [1.0, 2.0, 1.0], [3.0, -1.0, 2.0]])
    got = region_distances(a, b, 0.0, obstacles)
    for array in (got.dist_m, got.t, got.p_robot_m, got.normal):
        assert np.isfinite(array).all()
    expected = np.linalg.norm(a[:, None] - obstacles.position_m[None], axis=-1)
    np.testing.assert_allclose(got.dist_m, expected, atol=1e-12)


def test_no_obstacles_gives_empty_arrays_and_closest_raises():
    got = region_distances(np.zeros((4, 3)), np.ones((4, 3)), 0.1, ObstacleSet.empty())
    assert got.dist_m.shape == (4, 0)
    assert got.normal.shape == (4, 0, 3)
    with pytest.raises(ValueError, match="no"):
        got.closest()


def test_closest_is_the_argmin():
    rng = np.random.default_rng(3)
    a, b, radius, obstacles = _random_scene(rng)
    got = region_distances(a, b, radius, obstacles)
    k, j = got.closest()
    assert got.dist_m[k, j] == got.dist_m.min()


def test_segment_point_closest_broadcasts_and_matches_brute_force():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(5, 3))
    b = rng.normal(size=(5, 3))
    p = rng.normal(size=(5, 3))
    t, closest = segment_point_closest(a, b, p)
    np.testing.assert_allclose(closest, a + t[:, None] * (b - a))
    s = np.linspace(0, 1, 100001)
    for i in range(5):
        line = a[i] + s[:, None] * (b[i] - a[i])
        best = np.linalg.norm(line - p[i], axis=1).min()
        assert abs(np.linalg.norm(closest[i] - p[i]) - best) < 1e-8
    t0, c0 = segment_point_closest(np.zeros(3), np.zeros(3), np.ones(3))
    assert t0 == 0.0
    np.testing.assert_array_equal(c0, np.zeros(3))


def test_scales_to_ten_thousand_points():
    rng = np.random.default_rng(5)
    a, b, radius, _ = _random_scene(rng, k=14, m=1, sphere_regions=7)
    cloud = ObstacleSet.from_points(rng.uniform(-1.5, 1.5, (10_000, 3)))
    got = region_distances(a, b, radius, cloud)
    assert got.dist_m.shape == (14, 10_000)
    subset = ObstacleSet.from_points(cloud.position_m[::500])
    dist_bf, _ = _brute_force(a, b, radius, subset, samples=4001)
    np.testing.assert_allclose(got.dist_m[:, ::500], dist_bf, atol=1e-6)
    seconds = min(timeit.repeat(lambda: region_distances(a, b, radius, cloud), number=3, repeat=3))
    assert seconds / 3 < 0.1  # generous: measured ~3.5 ms on a 2-core machine


@pytest.mark.parametrize(
    ("a", "b", "r", "match"),
    [
        (np.zeros((2, 2)), np.zeros((2, 2)), 0.1, "seg_a_m"),
        (np.zeros((2, 3)), np.zeros((3, 3)), 0.1, "seg_b_m"),
        (np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(3), "region_radius_m"),
    ],
)
def test_bad_shapes_raise(a, b, r, match):
    with pytest.raises(ValueError, match=match):
        region_distances(a, b, r, ObstacleSet.from_points([0.0, 0.0, 0.0]))


def test_region_distances_rejects_inconsistent_shapes():
    with pytest.raises(ValueError, match="normal"):
        RegionDistances(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3, 3)), np.zeros((2, 3)))


def test_point_cloud_path_matches_the_dense_path():
    """Above CLOUD_PAIRS pairs only dist and t are eager; every value must agree."""
    from tasks.geometry import CLOUD_PAIRS

    rng = np.random.default_rng(7)
    k = 7
    a = rng.uniform(-0.5, 0.5, (k, 3))
    b = a + rng.uniform(-0.3, 0.3, (k, 3))
    b[2] = a[2]  # one sphere region
    r = rng.uniform(0.05, 0.1, k)
    m = CLOUD_PAIRS // k + 50
    pts = rng.uniform(-1.0, 1.0, (m, 3))
    pts[0] = a[3]  # a point on an axis: coincident pair
    cloud = ObstacleSet.from_points(pts, radius_m=0.01)
    far = region_distances(a, b, r, cloud)
    assert far._normal is None  # the cloud path was taken
    # The dense path on the same data, 100 obstacles at a time.
    for start in range(0, m, 100):
        part = ObstacleSet.from_points(pts[start : start + 100], radius_m=0.01)
        near = region_distances(a, b, r, part)
        cols = slice(start, start + 100)
        np.testing.assert_allclose(far.dist_m[:, cols], near.dist_m, atol=1e-9)
        np.testing.assert_allclose(far.t[:, cols], near.t, atol=1e-9)
        np.testing.assert_allclose(far.p_robot_m[:, cols], near.p_robot_m, atol=1e-9)
        ok = np.abs(near.dist_m + r[:, None] + 0.01) > 1e-9  # normals of coincident pairs differ
        np.testing.assert_allclose(far.normal[:, cols][ok], near.normal[ok], atol=1e-7)
    kk, jj = np.nonzero(far.dist_m < 0.2)
    np.testing.assert_allclose(far.pair_normals(kk, jj), far.normal[kk, jj], atol=1e-12)
    assert np.allclose(np.linalg.norm(far.normal, axis=2), 1.0)


def test_point_cloud_path_for_an_all_sphere_robot():
    from tasks.geometry import CLOUD_PAIRS

    rng = np.random.default_rng(8)
    a = rng.uniform(-0.5, 0.5, (14, 3))
    r = np.full(14, 0.08)
    pts = rng.uniform(-1.0, 1.0, (CLOUD_PAIRS // 14 + 10, 3))
    cloud = ObstacleSet.from_points(pts, radius_m=0.02)
    far = region_distances(a, a, r, cloud)
    brute = np.linalg.norm(a[:, None, :] - pts[None, :, :], axis=2) - 0.08 - 0.02
    np.testing.assert_allclose(far.dist_m, brute, atol=1e-9)
    np.testing.assert_array_equal(far.t, 0.0)
    kk, jj = np.nonzero(far.dist_m < 0.1)
    expected = a[kk] - pts[jj]
    expected /= np.linalg.norm(expected, axis=1)[:, None]
    np.testing.assert_allclose(far.pair_normals(kk, jj), expected, atol=1e-12)


@pytest.mark.parametrize(
    ("name", "tool"), [("ur5", "gripper_210mm"), ("ur5", None), ("iiwa14", None)]
)
@pytest.mark.parametrize("m", [1, 4, 400])  # 400 obstacles: the cloud path
def test_distances_from_the_robots_frames_equal_those_from_its_segments(
    robot_factory, name, tool, m
):
    """The tick's path (endpoints gathered in the kernel) is bit for bit the public one."""
    from tasks.geometry import CLOUD_PAIRS, frame_region_distances

    robot = robot_factory(name, tool)
    inputs = robot.region_distance_inputs()
    assert inputs is not None  # both robots have the live view: the fast path is the tick's
    rng = np.random.default_rng(m)
    for _ in range(5):
        q = rng.uniform(robot.q_min_rad, robot.q_max_rad)
        robot.update(q)
        a, b = robot.region_segments()
        obstacles = ObstacleSet.from_points(
            rng.uniform(-0.8, 0.8, (m, 3)), radius_m=rng.uniform(0.0, 0.05, m)
        )
        obstacles = ObstacleSet(
            np.vstack([obstacles.position_m[:-1], a[2:3]]),  # one centre on a region's axis end
            obstacles.velocity_m_s,
            obstacles.radius_m,
        )
        want = region_distances(a, b, robot.region_radius_m, obstacles)
        got = frame_region_distances(*inputs, obstacles)
        assert (len(a) * m > CLOUD_PAIRS) == (got._p3 is None)
        np.testing.assert_array_equal(got.dist_m, want.dist_m)
        np.testing.assert_array_equal(got.t, want.t)
        np.testing.assert_array_equal(got.normal, want.normal)
        np.testing.assert_array_equal(got.p_robot_m, want.p_robot_m)
        np.testing.assert_array_equal(got._seg_a, a)
        assert got.closest() == want.closest()
