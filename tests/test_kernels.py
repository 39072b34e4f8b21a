"""Compiled kernels (tasks.kernels, robots.kernels) against the numpy implementations they
replaced, kept here as ``_reference_*``: same results to 1e-12 on random and adversarial inputs."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from robots import load_robot
from tasks.geometry import CLOUD_PAIRS, region_distances
from tasks.joint_limits import JointLimits, braking_speed
from tasks.obstacles import ObstacleSet
from tasks.repulsion import RepulsionParams, closest_repulsion, influence_radius
from tasks.velocity_damper import DamperParams, velocity_damper

TOL = 1e-12

# --------------------------------------------------------------------------- references


def _reference_perpendicular(axis: np.ndarray) -> np.ndarray:
    out = np.zeros_like(axis)
    out[:, 2] = 1.0
    norm = np.linalg.norm(axis, axis=1)
    ok = norm > 0.0
    if ok.any():
        u = axis[ok] / norm[ok, None]
        helper = np.zeros_like(u)
        helper[np.arange(u.shape[0]), np.argmin(np.abs(u), axis=1)] = 1.0
        perp = np.cross(u, helper)
        out[ok] = perp / np.linalg.norm(perp, axis=1)[:, None]
    return out


def _reference_distances(a, b, radius, obstacles, spheres=False):
    """The numpy dense path: (dist, t, p_robot (K, M, 3), normal (K, M, 3))."""
    po = obstacles.position_m
    k_count, m_count = a.shape[0], po.shape[0]
    if spheres:
        t = np.zeros((k_count, m_count))
        p_robot = np.empty((3, k_count, m_count))
        p_robot[...] = a.T[:, :, None]
    else:
        ab = b - a
        inv_ab_sq = 1.0 / np.maximum(np.vecdot(ab, ab), 1e-20)
        t = ab @ po.T
        t -= np.vecdot(a, ab)[:, None]
        t *= inv_ab_sq[:, None]
        t = np.clip(t, 0.0, 1.0)
        p_robot = np.multiply(ab.T[:, :, None], t) + a.T[:, :, None]
    diff = p_robot - po.T[:, None, :]
    centre = np.sqrt((diff * diff).sum(axis=0))
    coincident = centre <= 1e-12
    diff = diff / np.where(coincident, 1.0, centre)
    if coincident.any():
        kk, jj = np.nonzero(coincident)
        diff[:, kk, jj] = _reference_perpendicular(b - a)[kk].T
    dist = centre - radius[:, None] - obstacles.radius_m
    return dist, t, p_robot.transpose(1, 2, 0), diff.transpose(1, 2, 0)


def _reference_cloud_distances(a, b, radius, obstacles):
    """The numpy cloud path: |a - P_o|^2 + 2t ab.(a - P_o) + t^2 |ab|^2 from matrix products."""
    po = obstacles.position_m
    ab = b - a
    sq = -2.0 * (a @ po.T) + np.vecdot(a, a)[:, None] + np.vecdot(po, po)[None, :]
    ab_sq = np.vecdot(ab, ab)
    ab_po = ab @ po.T
    ab_a = np.vecdot(ab, a)
    t = np.clip((ab_po - ab_a[:, None]) / np.maximum(ab_sq, 1e-20)[:, None], 0.0, 1.0)
    sq += 2.0 * t * (ab_a[:, None] - ab_po) + t * t * ab_sq[:, None]
    dist = np.sqrt(np.maximum(sq, 0.0)) - radius[:, None] - obstacles.radius_m
    return dist, t


def _reference_influence_radius(normal, velocity, params):
    speed = np.maximum(np.vecdot(normal, velocity), 0.0)
    return np.minimum(speed * params.t_react_s + params.r0_m, params.r_max_m)


def _reference_pick(dist, r_eff, d_crit):
    """(flat index, activation) of the old closest_repulsion, or None."""
    s = (dist.ravel() - d_crit) / (r_eff.ravel() - d_crit)
    best = int(np.argmin(s))
    if s[best] >= 1.0:
        return None
    if s[best] <= 0.0:
        return int(np.argmin(dist.ravel())), 1.0
    return best, 0.5 * (1.0 + math.cos(math.pi * float(s[best])))


def _reference_damper(dist, t, normal, velocity, jac_fn, params, r_eff):
    """(G, h, flat) of the old velocity_damper (argpartition cap, padding)."""
    flat = np.flatnonzero(dist < r_eff)
    cap = params.max_rows
    if cap is not None and flat.size > cap:
        keep = np.argpartition(dist.ravel()[flat], cap - 1)[:cap] if cap else flat[:0]
        flat = flat[np.sort(keep)]
    m = dist.shape[1]
    kk, jj = np.divmod(flat, m)
    p = flat.size
    n_rows = cap if params.pad else p
    jac = jac_fn(kk, t.ravel()[flat])
    n = normal[kk, jj]
    g = -np.matmul(n[:, None, :], jac)[:, 0, :]
    d, r = dist.ravel()[flat], r_eff.ravel()[flat]
    h = (d - params.d_safe_m) * (params.xi_m_s / (r - params.d_safe_m))
    h -= np.vecdot(n, velocity[jj])
    G = np.zeros((n_rows, jac.shape[2]))
    G[:p] = g
    hh = np.ones(n_rows)
    hh[:p] = h
    return G, hh, flat


def _reference_bounds(lim: JointLimits, q, dq_prev):
    k, dt = lim.gamma / lim.dt_s, lim.dt_s
    lower, upper = [], []
    for i in range(lim.n):
        hi = max(lim.q_max_rad[i] - q[i], 0.0)
        lo = max(q[i] - lim.q_min_rad[i], 0.0)
        rh, rl = hi * k, lo * k
        a = float(lim.ddq_max_rad_s2[i])
        if lim.braking:
            rh, rl = min(rh, braking_speed(a, dt, hi)), min(rl, braking_speed(a, dt, lo))
        up, down = min(rh, lim.dq_max_rad_s[i]), min(rl, lim.dq_max_rad_s[i])
        upper.append(min(up, max(dq_prev[i] + a * dt, -down)))
        lower.append(max(-down, min(dq_prev[i] - a * dt, up)))
    return np.array(lower), np.array(upper)


def _reference_point_jacobian(robot, k, t):
    """(1 - t) J_a + t J_b from pinocchio's frame Jacobians (the old path)."""
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    ea, eb = robot._ia[k], robot._ib[k]
    ja = pin.getFrameJacobian(robot.model, robot.data, robot._endpoint_ids[ea], lwa)[:3]
    jb = pin.getFrameJacobian(robot.model, robot.data, robot._endpoint_ids[eb], lwa)[:3]
    return (1.0 - t) * ja + t * jb


# --------------------------------------------------------------------------- scenes


def _scene(rng, k=9, m=7, spheres=3):
    a = rng.uniform(-1.0, 1.0, (k, 3))
    b = a + rng.uniform(-0.5, 0.5, (k, 3))
    b[:spheres] = a[:spheres]
    obstacles = ObstacleSet.from_points(
        rng.uniform(-1.2, 1.2, (m, 3)),
        rng.normal(0.0, 0.3, (m, 3)),
        rng.uniform(0.0, 0.1, m),
    )
    return a, b, rng.uniform(0.0, 0.1, k), obstacles


def _adversarial():
    """Coincident centres (on an endpoint, mid-axis, on a sphere region), zero-length
    segments, an axis along a coordinate axis, obstacles at the safety distance."""
    a = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.2, -0.3, 0.5], [0.0, 0.0, 0.0]])
    b = np.array([[0.5, 0.0, 0.0], [1.0, 1.0, 1.0], [0.2, -0.3, 0.9], [0.3, 0.4, 0.0]])
    radius = np.array([0.05, 0.04, 0.0, 0.02])
    centres = np.array(
        [
            [0.0, 0.0, 0.0],  # on region 0's (and 3's) endpoint a
            [0.25, 0.0, 0.0],  # on region 0's axis
            [1.0, 1.0, 1.0],  # on the sphere region 1
            [0.5, 0.0, 0.0],  # on region 0's endpoint b
            [0.2, -0.3, 0.7],  # on region 2's axis
            [0.25, 0.03 + 0.05 + 0.01, 0.0],  # region 0 at exactly d_safe = 0.03
        ]
    )
    velocity = np.array([[0.1, 0.0, 0.0], [0.0, -0.2, 0.0], [0.0, 0.0, 0.3]] * 2)
    obstacles = ObstacleSet(centres, velocity, np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.01]))
    return a, b, radius, obstacles


SCENES = [
    pytest.param(lambda: _scene(np.random.default_rng(1)), id="random"),
    pytest.param(lambda: _scene(np.random.default_rng(2), k=15, m=40), id="random-15x40"),
    pytest.param(_adversarial, id="adversarial"),
]


def _check_distances(got, a, b, radius, obstacles, spheres=False):
    dist, t, p, n = _reference_distances(a, b, radius, obstacles, spheres)
    np.testing.assert_allclose(got.dist_m, dist, rtol=0, atol=TOL)
    np.testing.assert_allclose(got.t, t, rtol=0, atol=TOL)
    np.testing.assert_allclose(got.p_robot_m, p, rtol=0, atol=TOL)
    np.testing.assert_allclose(got.normal, n, rtol=0, atol=TOL)
    assert got.closest() == divmod(int(np.argmin(dist)), dist.shape[1])


# --------------------------------------------------------------------------- tests


@pytest.mark.parametrize("make", SCENES)
def test_dense_distances_equal_the_numpy_reference(make) -> None:
    a, b, radius, obstacles = make()
    _check_distances(region_distances(a, b, radius, obstacles), a, b, radius, obstacles)
    # every region a sphere: the same array object for both ends
    _check_distances(region_distances(a, a, radius, obstacles), a, a, radius, obstacles, True)


def test_adversarial_normals_are_unit_and_perpendicular_when_coincident() -> None:
    a, b, radius, obstacles = _adversarial()
    got = region_distances(a, b, radius, obstacles)
    np.testing.assert_allclose(np.linalg.norm(got.normal, axis=-1), 1.0, atol=TOL)
    # centre on region 0's axis: the normal is perpendicular to the axis (+x)
    assert abs(got.normal[0, 1] @ np.array([1.0, 0.0, 0.0])) < TOL
    assert np.array_equal(got.normal[1, 2], [0.0, 0.0, 1.0])  # zero-length region: +z
    assert got.dist_m[0, 5] == pytest.approx(0.03, abs=TOL)


def _cloud(rng, k, m):
    a = rng.uniform(-0.5, 0.5, (k, 3))
    b = a + rng.uniform(-0.3, 0.3, (k, 3))
    b[0] = a[0]
    pts = rng.uniform(-1.0, 1.0, (m, 3))
    pts[:k] = a  # points exactly on every region's endpoint a ...
    pts[k : 2 * k] = b  # ... and b
    vel = np.zeros((m, 3))
    vel[: m // 3] = rng.normal(0.0, 0.5, (m // 3, 3))  # a third of the points move
    return a, b, rng.uniform(0.0, 0.1, k), ObstacleSet.from_points(pts, vel)


def test_cloud_distances_equal_the_dense_reference_and_the_old_cloud_path() -> None:
    rng = np.random.default_rng(3)
    k = 14
    a, b, radius, obstacles = _cloud(rng, k, CLOUD_PAIRS // k + 100)
    got = region_distances(a, b, radius, obstacles)
    assert got._normal is None  # the cloud path: normals left to pair_normals
    _check_distances(got, a, b, radius, obstacles)
    # The old cloud path expands |P_r - P_o|^2 and loses ~sqrt(eps) where a point sits on
    # an endpoint (the kernel takes P_r - P_o itself); elsewhere it agrees to 1e-12.
    dist_old, t_old = _reference_cloud_distances(a, b, radius, obstacles)
    on_endpoint = np.zeros(dist_old.shape, bool)
    on_endpoint[:, : 2 * k] = True
    np.testing.assert_allclose(got.dist_m[~on_endpoint], dist_old[~on_endpoint], atol=1e-10)
    np.testing.assert_allclose(got.dist_m[on_endpoint], dist_old[on_endpoint], atol=1e-7)
    np.testing.assert_allclose(got.t, t_old, atol=TOL)
    np.testing.assert_allclose(got.dist_m[np.arange(k), np.arange(k)], -radius, atol=TOL)


@pytest.mark.parametrize("make", SCENES)
def test_influence_radius_and_repulsion_pick_equal_the_reference(make) -> None:
    a, b, radius, obstacles = make()
    params = RepulsionParams(r0_m=0.4, r_max_m=0.8, d_crit_m=0.02)  # many pairs active
    d = region_distances(a, b, radius, obstacles)
    r_eff = influence_radius(d, obstacles, params)
    _, _, _, normal = _reference_distances(a, b, radius, obstacles)
    np.testing.assert_allclose(
        r_eff, _reference_influence_radius(normal, obstacles.velocity_m_s, params), atol=TOL
    )
    rep = closest_repulsion(d, obstacles, lambda k, t: np.zeros((3, 2)), params)
    want = _reference_pick(d.dist_m, r_eff, params.d_crit_m)
    assert rep is not None and want is not None
    assert (rep.region, rep.obstacle) == divmod(want[0], d.dist_m.shape[1])
    assert rep.activation == pytest.approx(want[1], abs=TOL)
    np.testing.assert_allclose(rep.normal, normal[rep.region, rep.obstacle], atol=TOL)


def test_cloud_influence_radius_equals_the_reference_on_the_reachable_pairs() -> None:
    rng = np.random.default_rng(4)
    a, b, radius, obstacles = _cloud(rng, 14, 3000)
    params = RepulsionParams()
    d = region_distances(a, b, radius, obstacles)
    got = influence_radius(d, obstacles, params)
    _, _, _, normal = _reference_distances(a, b, radius, obstacles)
    full = _reference_influence_radius(normal, obstacles.velocity_m_s, params)
    reach = np.minimum(
        params.r0_m + params.t_react_s * np.linalg.norm(obstacles.velocity_m_s, axis=1),
        params.r_max_m,
    )
    own = d.dist_m < reach[None, :]
    assert own.sum() > 50
    np.testing.assert_allclose(got[own], full[own], atol=TOL)
    assert (got[~own] == params.r0_m).all()


@pytest.mark.parametrize("make", SCENES)
@pytest.mark.parametrize("cap", [None, 0, 3, 1000])
def test_damper_rows_equal_the_reference(make, cap) -> None:
    a, b, radius, obstacles = make()
    d = region_distances(a, b, radius, obstacles)
    rng = np.random.default_rng(5)
    jac_all = rng.normal(size=(a.shape[0], 3, 6))

    def jac_fn(kk, t):
        return jac_all[kk] * (1.0 + t)[:, None, None]

    r_eff = np.full(d.dist_m.shape, 0.6)
    r_eff[0, 5 % d.dist_m.shape[1]] = d.dist_m[0, 5 % d.dist_m.shape[1]]  # d == r: no row
    params = DamperParams(xi_m_s=0.5, d_safe_m=0.03, max_rows=cap, pad=cap is not None)
    got = velocity_damper(d, obstacles, jac_fn, params, nq=6, r_eff_m=r_eff)
    _, _, _, normal = _reference_distances(a, b, radius, obstacles)
    G, h, flat = _reference_damper(
        d.dist_m, d.t, normal, obstacles.velocity_m_s, jac_fn, params, r_eff
    )
    np.testing.assert_allclose(got.constraint.G, G, atol=TOL)
    np.testing.assert_allclose(got.constraint.h, h, atol=TOL)
    assert np.array_equal(got.pairs, np.stack(np.divmod(flat, d.dist_m.shape[1]), axis=1))


def test_damper_row_at_the_safety_distance_only_cancels_the_obstacle_speed() -> None:
    a, b, radius, obstacles = _adversarial()
    d = region_distances(a, b, radius, obstacles)
    params = DamperParams(d_safe_m=0.03, r_eff_m=0.15)
    rows = velocity_damper(d, obstacles, lambda k, t: np.ones((k.size, 3, 2)), params)
    (i,) = np.flatnonzero((rows.pairs == [0, 5]).all(axis=1))
    n = d.normal[0, 5]
    assert rows.constraint.h[i] == pytest.approx(-n @ obstacles.velocity_m_s[5], abs=TOL)


def test_capped_damper_keeps_the_closest_pairs_of_a_cloud() -> None:
    rng = np.random.default_rng(6)
    a, b, radius, obstacles = _cloud(rng, 14, 3000)
    d = region_distances(a, b, radius, obstacles)
    params = DamperParams(r_eff_m=0.3, max_rows=8, pad=True)
    rows = velocity_damper(d, obstacles, lambda k, t: np.ones((k.size, 3, 2)), params)
    flat = rows.pairs[:, 0] * d.dist_m.shape[1] + rows.pairs[:, 1]
    assert np.array_equal(flat, np.sort(flat))
    np.testing.assert_array_equal(np.sort(rows.dist_m), np.sort(d.dist_m.ravel())[:8])


@pytest.mark.parametrize("braking", [True, False])
def test_joint_bounds_equal_the_reference(braking) -> None:
    rng = np.random.default_rng(7)
    n = 7
    lim = JointLimits(-np.full(n, 2.0), np.full(n, 2.0), 1.5, 10.0, 0.002, 0.5, braking)
    for q in (
        rng.uniform(-2.2, 2.2, n),  # some outside the range
        np.array([-2.0, 2.0, 0.0, -2.0, 2.0, 1.999, -1.999]),  # on the limits
    ):
        dq = rng.uniform(-2.0, 2.0, n)  # some too fast to stop
        got = lim.velocity_bounds(q, dq)
        lower, upper = _reference_bounds(lim, q, dq)
        np.testing.assert_allclose(got.lower, lower, atol=TOL)
        np.testing.assert_allclose(got.upper, upper, atol=TOL)
        assert (got.lower <= got.upper).all()


@pytest.fixture(scope="module")
def iiwa():
    return load_robot("iiwa14")


def test_region_point_jacobians_equal_frame_jacobians_and_finite_differences(iiwa) -> None:
    rng = np.random.default_rng(8)
    q = iiwa.q_home_rad + rng.uniform(-0.5, 0.5, iiwa.nq)
    iiwa.update(q)
    k_all = np.arange(len(iiwa.region_names))
    t_all = rng.uniform(0.0, 1.0, k_all.size)
    t_all[:2] = [0.0, 1.0]
    batched = iiwa.region_point_jacobians(k_all, t_all)
    a0, b0 = (x.copy() for x in iiwa.region_segments())
    eps = 1e-7
    fd = np.empty_like(batched)
    for i in range(iiwa.nq):
        iiwa.update(q + eps * np.eye(iiwa.nq)[i])
        a1, b1 = iiwa.region_segments()
        fd[:, :, i] = ((a1 - a0) + t_all[:, None] * ((b1 - a1) - (b0 - a0))) / eps
    iiwa.update(q)
    for k, t in zip(k_all, t_all, strict=True):
        want = _reference_point_jacobian(iiwa, k, t)
        np.testing.assert_allclose(iiwa.region_point_jacobian(k, t), want, atol=TOL)
        np.testing.assert_allclose(batched[k], want, atol=TOL)
    np.testing.assert_allclose(batched, fd, atol=1e-6)


def test_region_point_jacobians_reject_bad_indices(iiwa) -> None:
    from robots.errors import InputError

    with pytest.raises(InputError, match="k must be in"):
        iiwa.region_point_jacobians(np.array([0, 99]), np.array([0.5, 0.5]))
    with pytest.raises(InputError, match="t must be"):
        iiwa.region_point_jacobians(np.array([0, 1]), np.array([0.5, np.nan]))


def test_kernels_never_compile_after_warmup(jit_kernels) -> None:
    from tasks import kernels

    kn = kernels.kernels()
    before = {name: len(fn.signatures) for name, fn in vars(kn).items()}
    rng = np.random.default_rng(9)
    a, b, radius, obstacles = _scene(rng)
    ro = a.copy()
    ro.setflags(write=False)  # read-only and strided inputs take the general versions
    d = region_distances(ro, b[:, :][::1], radius, obstacles)
    influence_radius(d, obstacles, RepulsionParams())
    velocity_damper(d, obstacles, lambda k, t: np.zeros((k.size, 3, 2)), DamperParams())
    assert {name: len(fn.signatures) for name, fn in vars(kn).items()} == before
