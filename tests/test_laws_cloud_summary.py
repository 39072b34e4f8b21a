"""A point cloud's block summary (``tasks.kernels._cloud_core``'s ``near`` counts,
``RegionDistances.near_blocks``): its counts against numpy, and every consumer that skips the
blocks it does not count (the repulsion pick, the QP laws' kernel, the safety filter) giving
exactly what it gives without the summary, on still and moving clouds."""

from __future__ import annotations

import numpy as np
import pytest

from controller.laws import TickState
from controller.laws.dls import DlsLaw
from controller.laws.qp import HqpLaw, QpLaw
from controller.params import ControlParams
from controller.safety_filter import FilterParams, SafetyFilter
from tasks.geometry import CLOUD_PAIRS, region_distances
from tasks.joint_limits import JointLimits
from tasks.kernels import CLOUD_BLOCK, CLOUD_FAR_LIMIT_M
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample
from tasks.repulsion import closest_repulsion, influence_radius

DT = 0.002
PARAMS = ControlParams()
RP = PARAMS.repulsion
GAINS = (RP.r0_m, RP.t_react_s, RP.r_max_m)


def _cloud(robot, rng, count: int, *, moving: bool, spread: float = 0.12) -> ObstacleSet:
    """``count`` points around the arm's regions, a fifth of them moving when ``moving``."""
    a, b = robot.region_segments()
    k = rng.integers(0, a.shape[0], size=count)
    s = rng.uniform(0.0, 1.0, size=(count, 1))
    centres = a[k] + s * (b[k] - a[k]) + rng.normal(scale=spread, size=(count, 3))
    velocity = np.zeros((count, 3))
    if moving:
        some = rng.random(count) < 0.2
        velocity[some] = rng.normal(scale=0.4, size=(int(some.sum()), 3))
    return ObstacleSet.from_points(centres, velocity, 0.0)


def _sparse_cloud(robot, rng, count: int, *, moving: bool) -> ObstacleSet:
    """Mostly far points (0.6-1.5 m off the arm) and, at random indices, a few points at
    gaps of 0-0.32 m from random regions, each alone in its block: a summary that missed
    one of them would change the consumers' pairs."""
    a, b = robot.region_segments()
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    centres = a[-1] + u * rng.uniform(0.6, 1.5, size=(count, 1)) + np.array([0.0, 0.0, 1.2])
    velocity = np.zeros((count, 3))
    slots = rng.choice(count // CLOUD_BLOCK, size=min(12, count // CLOUD_BLOCK), replace=False)
    for slot in slots:
        j = int(slot) * CLOUD_BLOCK + int(rng.integers(CLOUD_BLOCK))
        k = int(rng.integers(a.shape[0]))
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        gap = robot.region_radius_m[k] + rng.uniform(0.0, 0.32)
        centres[j] = 0.5 * (a[k] + b[k]) + gap * v
        if moving and rng.random() < 0.5:
            velocity[j] = -v * rng.uniform(0.0, 0.5)  # approaching: a grown radius
    return ObstacleSet.from_points(centres, velocity, 0.0)


def _scenes(robot, rng, count: int, i: int, *, moving: bool) -> ObstacleSet:
    """A blob around the arm (even ``i``) or a sparse cloud (odd ``i``)."""
    if i % 2:
        return _sparse_cloud(robot, rng, count, moving=moving)
    return _cloud(robot, rng, count, moving=moving, spread=0.08 + 0.02 * (i % 5))


def _both(robot, obstacles):
    """The same distances without and with the summary."""
    a, b = robot.region_segments()
    plain = region_distances(a, b, robot.region_radius_m, obstacles)
    summed = region_distances(a, b, robot.region_radius_m, obstacles, influence=GAINS)
    return plain, summed


def _reference_counts(dist: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """numpy: per block, pairs closer than their obstacle's reach, plus NaN/absurd ones."""
    speed = np.sqrt(np.sum(velocity * velocity, axis=1))
    reach = np.minimum(speed * RP.t_react_s + RP.r0_m, RP.r_max_m)
    counted = (dist < reach[None, :]) | ~(dist < CLOUD_FAR_LIMIT_M)
    k_count, m_count = dist.shape
    blocks = -(-m_count // CLOUD_BLOCK)
    padded = np.zeros((k_count, blocks * CLOUD_BLOCK), dtype=bool)
    padded[:, :m_count] = counted
    return padded.reshape(k_count, blocks, CLOUD_BLOCK).sum(axis=2)


@pytest.mark.parametrize("moving", [False, True])
def test_summary_counts_and_argmin_match_numpy(robot_factory, moving):
    robot = robot_factory("iiwa14", None)
    rng = np.random.default_rng(41)
    found = 0
    for i in range(12):
        robot.update(robot.q_home_rad + rng.uniform(-0.5, 0.5, robot.nq))
        count = 300 + 97 * i  # block tails of every length
        obstacles = _cloud(robot, rng, count, moving=moving, spread=0.12 + 0.05 * (i % 3))
        plain, summed = _both(robot, obstacles)
        assert summed.dist_m.size > CLOUD_PAIRS
        np.testing.assert_array_equal(summed.dist_m, plain.dist_m)
        np.testing.assert_array_equal(summed.t, plain.t)
        near = summed.near_blocks(*GAINS)
        np.testing.assert_array_equal(near, _reference_counts(plain.dist_m, obstacles.velocity_m_s))
        assert summed.closest() == plain.closest()
        found += summed._argmin >= 0  # found by the summary, not by np.argmin afterwards
    assert found > 0


def test_summary_counts_absurd_distances_and_leaves_the_argmin_to_numpy(robot_factory):
    robot = robot_factory("iiwa14", None)
    rng = np.random.default_rng(2)
    robot.update(robot.q_home_rad)
    obstacles = _cloud(robot, rng, 400, moving=False)
    position = obstacles.position_m.copy()
    position[77] = [1e120, 0.0, 0.0]  # distance ~1e120 m: finite, absurd
    far = ObstacleSet.from_points(position, None, 0.0)
    plain, summed = _both(robot, far)
    near = summed.near_blocks(*GAINS)
    np.testing.assert_array_equal(near, _reference_counts(plain.dist_m, far.velocity_m_s))
    assert (near[:, 77 // CLOUD_BLOCK] >= 1).all()  # every region's block with it counts it
    assert summed._argmin == -1  # not trusted with an absurd distance: numpy's argmin
    assert summed.closest() == plain.closest()


def test_summary_leaves_the_argmin_to_numpy_when_nothing_is_near(robot_factory):
    robot = robot_factory("iiwa14", None)
    robot.update(robot.q_home_rad)
    rng = np.random.default_rng(9)
    centres = rng.uniform(-1.0, 1.0, size=(500, 3)) + np.array([5.0, 0.0, 0.0])
    plain, summed = _both(robot, ObstacleSet.from_points(centres, None, 0.0))
    assert not summed.near_blocks(*GAINS).any()
    assert summed._argmin == -1
    assert summed.closest() == plain.closest()


def test_near_blocks_only_for_the_gains_it_was_taken_with(robot_factory):
    robot = robot_factory("iiwa14", None)
    robot.update(robot.q_home_rad)
    rng = np.random.default_rng(3)
    plain, summed = _both(robot, _cloud(robot, rng, 400, moving=True))
    assert summed.near_blocks(*GAINS) is not None
    assert summed.near_blocks(RP.r0_m, RP.t_react_s, RP.r_max_m + 0.01) is None
    assert summed.near_blocks(RP.r0_m + 0.01, RP.t_react_s, RP.r_max_m) is None
    assert plain.near_blocks(*GAINS) is None  # computed without a summary
    a, b = robot.region_segments()
    few = ObstacleSet.from_points(rng.normal(size=(3, 3)), None, 0.0)
    dense = region_distances(a, b, robot.region_radius_m, few, influence=GAINS)
    assert dense.near_blocks(*GAINS) is None  # a small scene has no summary


@pytest.mark.parametrize("robot_name", ["ur5", "iiwa14"])
@pytest.mark.parametrize("moving", [False, True])
def test_repulsion_pick_is_the_same_with_the_summary(robot_factory, robot_name, moving):
    robot = robot_factory(robot_name, None)
    rng = np.random.default_rng(17)
    active = 0
    for i in range(30):
        robot.update(robot.q_home_rad + rng.uniform(-0.6, 0.6, robot.nq))
        obstacles = _scenes(robot, rng, 250 + 40 * i, i, moving=moving)
        plain, summed = _both(robot, obstacles)
        jac = robot.region_point_jacobian
        r_eff = influence_radius(plain, obstacles, RP)
        want = closest_repulsion(plain, obstacles, jac, RP, r_eff_m=r_eff)
        got = closest_repulsion(summed, obstacles, jac, RP)
        assert (got is None) == (want is None)
        if want is None:
            continue
        active += 1
        assert (got.region, got.obstacle, got.t) == (want.region, want.obstacle, want.t)
        assert (got.r_eff_m, got.activation) == (want.r_eff_m, want.activation)
        assert got.dist_m == want.dist_m
        np.testing.assert_array_equal(got.velocity_m_s, want.velocity_m_s)
        np.testing.assert_array_equal(got.jacobian, want.jacobian)
    assert active > 10


def _tick_state(robot, rng, q, distances, obstacles, mode="full") -> TickState:
    T = robot.T_world_tool()
    ref = ReferenceSample(
        T[:3, 3] + rng.normal(scale=0.02, size=3), T[:3, :3], rng.normal(scale=0.1, size=3),
        np.zeros(3),
    )  # fmt: skip
    dq_prev = rng.normal(scale=0.05, size=robot.nq)
    return TickState(0.0, DT, q, dq_prev, robot, ref, obstacles, distances, mode, None)


@pytest.mark.parametrize("law_cls", [QpLaw, HqpLaw, DlsLaw])
@pytest.mark.parametrize("moving", [False, True])
def test_laws_give_the_same_command_with_the_summary(robot_factory, law_cls, moving):
    """Bit for bit: the same candidate pairs in the same order, so the same problem (one law
    per side: a warm solver's answer depends on the ticks before)."""
    robot = robot_factory("iiwa14", None)
    rng = np.random.default_rng(23)
    kwargs = {} if law_cls is DlsLaw else {"solver": "daqp"}
    laws = [law_cls(robot, PARAMS, **kwargs) for _ in range(2)]
    rows = 0
    for i in range(16):
        q = robot.q_home_rad + rng.uniform(-0.5, 0.5, robot.nq)
        robot.update(q)
        obstacles = _scenes(robot, rng, 400 + 60 * i, i, moving=moving)
        plain, summed = _both(robot, obstacles)
        seed = int(rng.integers(1 << 30))
        mode = "reduced" if i % 4 == 3 else "full"
        states = [
            _tick_state(robot, np.random.default_rng(seed), q, d, obstacles, mode)
            for d in (plain, summed)
        ]
        want, got = (law.compute(state) for law, state in zip(laws, states, strict=True))
        assert got.status is want.status
        np.testing.assert_array_equal(got.dq, want.dq)
        assert got.slack == want.slack
        rows = max(rows, want.info.get("active_damper_rows", 1 if "activation" in want.info else 0))
    assert rows > 0


@pytest.mark.parametrize("moving", [False, True])
def test_safety_filter_gives_the_same_result_with_the_summary(robot_factory, moving):
    robot = robot_factory("iiwa14", None)
    rng = np.random.default_rng(31)
    limits = JointLimits(
        robot.q_min_rad, robot.q_max_rad, robot.dq_max_rad_s, robot.ddq_max_rad_s2, DT, 0.5
    )
    flt = SafetyFilter(robot, FilterParams(), limits)
    intervened = 0
    for i in range(16):
        q = robot.q_home_rad + rng.uniform(-0.5, 0.5, robot.nq)
        robot.update(q)
        obstacles = _scenes(robot, rng, 300 + 50 * i, i, moving=moving)
        plain, summed = _both(robot, obstacles)
        dq_prev = rng.uniform(-0.2, 0.2, robot.nq) * robot.dq_max_rad_s
        dq_law = dq_prev + rng.normal(scale=0.3, size=robot.nq)
        kw = dict(q=q, dq_prev=dq_prev, dt_s=DT, obstacles=obstacles, r_eff_m=None, repulsion=RP)
        want, got = (flt.apply(dq_law, distances=d, **kw) for d in (plain, summed))
        np.testing.assert_array_equal(got.dq, want.dq)
        assert (got.feasible, got.intervened, got.n_rows) == (
            want.feasible, want.intervened, want.n_rows,
        )  # fmt: skip
        intervened += want.intervened
    assert intervened > 0
