"""The paper's DLS laws against their closed forms (docs/architecture.md §5)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controller.laws.base import TickState
from controller.laws.dls import (
    DlsLaw,
    additive_law,
    damped_inverse,
    reduced_law,
    task_priority_law,
    variable_damping,
)
from controller.laws.dls_kernels import kernels
from controller.params import ControlParams
from robots.errors import InputError
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

EPS, LAM = 0.04, 0.04
TOL = 1e-12
ROBOTS = ("ur5", "iiwa14")


def _random_jacobian(rng: np.random.Generator, m: int, n: int, sigmas: np.ndarray) -> np.ndarray:
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = np.zeros((m, n))
    S[np.arange(m), np.arange(m)] = sigmas
    return U @ S @ V.T


@pytest.mark.parametrize("n", [6, 7])
def test_well_conditioned_inverse_is_the_pseudo_inverse(n: int) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        J = _random_jacobian(rng, 6, n, rng.uniform(0.2, 1.5, 6))
        inv = damped_inverse(J, EPS, LAM)
        assert inv.lambda_sq == 0.0
        np.testing.assert_allclose(inv.matrix, np.linalg.pinv(J), atol=1e-10)
        np.testing.assert_allclose(J @ inv.matrix, np.eye(6), atol=1e-10)


@pytest.mark.parametrize("n", [6, 7])
def test_ill_conditioned_inverse_matches_closed_form_and_stays_finite(n: int) -> None:
    rng = np.random.default_rng(2)
    for sigma_min in (0.03, 1e-3, 1e-9, 0.0):
        sig = np.array([1.2, 0.9, 0.7, 0.5, 0.3, sigma_min])
        J = _random_jacobian(rng, 6, n, sig)
        inv = damped_inverse(J, EPS, LAM)
        lam_sq = (1.0 - (sigma_min / EPS) ** 2) * LAM**2
        assert inv.lambda_sq == pytest.approx(lam_sq, rel=1e-6, abs=1e-15)
        closed = J.T @ np.linalg.inv(J @ J.T + lam_sq * np.eye(6))
        np.testing.assert_allclose(inv.matrix, closed, atol=1e-9)
        assert np.all(np.isfinite(inv.matrix))
        # Damping bounds the gain along the weakest direction: at most 1/(2λ).
        assert np.linalg.norm(inv.matrix, 2) <= 1.0 / (2.0 * np.sqrt(lam_sq)) + 1e-9


def test_damping_is_continuous_at_epsilon_and_maximal_at_zero() -> None:
    assert variable_damping(EPS, EPS, LAM) == 0.0
    assert variable_damping(EPS * (1 - 1e-9), EPS, LAM) < 1e-10
    assert variable_damping(0.0, EPS, LAM) == pytest.approx(LAM**2)
    assert variable_damping(2 * EPS, EPS, LAM) == 0.0


def test_additive_law_is_eq21() -> None:
    rng = np.random.default_rng(3)
    J = _random_jacobian(rng, 6, 6, rng.uniform(0.2, 1.0, 6))
    J0p = rng.normal(size=(3, 6))
    x_c, x_0 = rng.normal(size=6), rng.normal(size=3)
    dq = additive_law(np.linalg.inv(J), x_c, np.linalg.pinv(J0p), x_0)
    np.testing.assert_allclose(dq, np.linalg.solve(J, x_c) + np.linalg.pinv(J0p) @ x_0, atol=1e-10)


def test_reduced_law_pushes_the_point_and_holds_the_tool_rotation() -> None:
    rng = np.random.default_rng(4)
    J = _random_jacobian(rng, 6, 6, rng.uniform(0.3, 1.0, 6))
    J0p = rng.normal(size=(3, 6))
    x_c, x_0 = np.zeros(6), rng.normal(size=3)
    J_R = np.vstack([J0p, J[3:]])
    JR_star = damped_inverse(J_R, EPS, LAM).matrix
    dq = reduced_law(np.linalg.inv(J), x_c, JR_star, x_0)
    np.testing.assert_allclose(J0p @ dq, x_0, atol=1e-8)
    np.testing.assert_allclose(J[3:] @ dq, 0.0, atol=1e-8)


def test_task_priority_keeps_the_primary_task_and_uses_the_null_space() -> None:
    rng = np.random.default_rng(5)
    J = _random_jacobian(rng, 6, 7, rng.uniform(0.3, 1.0, 6))
    J0p = rng.normal(size=(3, 7))
    x_c, x_0 = rng.normal(size=6), rng.normal(size=3)
    J_star = damped_inverse(J, EPS, LAM).matrix
    dq = task_priority_law(J, J_star, x_c, J0p, x_0, EPS, LAM)
    # Primary task exact (J well conditioned, so no damping).
    np.testing.assert_allclose(J @ dq, x_c, atol=1e-9)
    # Secondary through the 1-D null space: J_0p N has rank 1, so its σ_min is 0 and the
    # damping is at its maximum λ_max².
    Jp = np.linalg.pinv(J)
    M = J0p @ (np.eye(7) - Jp @ J)
    M_star = M.T @ np.linalg.inv(M @ M.T + LAM**2 * np.eye(3))
    expected = Jp @ x_c + M_star @ (x_0 - J0p @ Jp @ x_c)
    np.testing.assert_allclose(dq, expected, atol=1e-7)
    # The secondary motion lives in the null space of the primary task.
    np.testing.assert_allclose(J @ (dq - Jp @ x_c), 0.0, atol=1e-9)


# ----------------------------------------------------- the compiled law against its reference path


def _random_q(robot, rng):
    lo, hi = robot.q_min_rad, robot.q_max_rad
    return rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0))


def _random_state(robot, rng, mode, obstacles_kind):
    q = _random_q(robot, rng)
    robot.update(q)
    T = robot.T_world_tool()
    ref = ReferenceSample(
        T[:3, 3] + rng.normal(0, 0.05, 3),
        pin.exp3(rng.normal(0, 0.5, 3)) @ T[:3, :3],
        rng.normal(0, 0.1, 3),
        rng.normal(0, 0.1, 3),
    )
    obstacles, d = ObstacleSet.empty(), None
    if obstacles_kind != "none":
        a, b = robot.region_segments()
        m = 3000 if obstacles_kind == "cloud" else int(rng.integers(1, 5))
        centres = a[rng.integers(len(a), size=m)] + rng.normal(0, 0.12, (m, 3))
        radius = 0.0 if obstacles_kind == "cloud" else 0.05
        obstacles = ObstacleSet.from_points(
            centres, velocity_m_s=rng.normal(0, 0.5, (m, 3)), radius_m=radius
        )
        d = region_distances(a, b, robot.region_radius_m, obstacles)
    return TickState(0.0, 0.002, q, np.zeros(robot.nq), robot, ref, obstacles, d, mode)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_law_with_kernels_equals_the_reference_path(robot_factory, robot_name, mode) -> None:
    robot = robot_factory(robot_name, None)
    rng = np.random.default_rng(9)
    law = DlsLaw(robot, ControlParams())
    repelled = 0
    for kind in ("none", "dense", "dense", "cloud"):
        for _ in range(40 if kind != "cloud" else 5):
            state = _random_state(robot, rng, mode, kind)
            got, want = law.compute(state), law.compute_reference(state)
            scale = 1.0 + float(np.abs(want.dq).max())
            np.testing.assert_allclose(got.dq, want.dq, rtol=0, atol=TOL * scale)
            assert got.info.keys() == want.info.keys()
            for key, value in want.info.items():
                assert type(got.info[key]) is type(value), key
                assert got.info[key] == pytest.approx(value, abs=TOL), key
            repelled += "activation" in want.info
    assert repelled > 30


def test_law_near_singular_configurations_equals_the_reference(robot_factory) -> None:
    """Stretched arm (the tool Jacobian loses rank) with an obstacle at the elbow."""
    for name in ROBOTS:
        robot = robot_factory(name, None)
        law = DlsLaw(robot, ControlParams())
        damped = 0
        for q_scale in (0.0, 1e-6, 1e-3, 0.05):
            q = np.clip(np.zeros(robot.nq) + q_scale, robot.q_min_rad, robot.q_max_rad)
            robot.update(q)
            T = robot.T_world_tool()
            ref = ReferenceSample(T[:3, 3] + 0.01, T[:3, :3], np.full(3, 0.1), np.zeros(3))
            a, b = robot.region_segments()
            k = len(a) // 2
            obstacles = ObstacleSet.from_points(a[k] + [0.1, 0.0, 0.0], velocity_m_s=[-0.3, 0, 0])
            d = region_distances(a, b, robot.region_radius_m, obstacles)
            for mode in ("full", "reduced"):
                state = TickState(0.0, 0.002, q, np.zeros(robot.nq), robot, ref, obstacles, d, mode)
                got, want = law.compute(state), law.compute_reference(state)
                scale = 1.0 + float(np.abs(want.dq).max())
                np.testing.assert_allclose(got.dq, want.dq, rtol=0, atol=TOL * scale)
                assert got.info["lambda_sq"] == pytest.approx(want.info["lambda_sq"], abs=TOL)
                damped += want.info["lambda_sq"] > 0.0
        assert damped > 0  # the damping was exercised


@pytest.mark.parametrize("robot_name", ROBOTS)
def test_the_law_never_compiles_inside_a_tick(robot_factory, robot_name, jit_kernels) -> None:
    robot = robot_factory(robot_name, None)
    kn = kernels()
    before = {name: len(getattr(kn, name).signatures) for name in vars(kn)}
    law = DlsLaw(robot, ControlParams())
    rng = np.random.default_rng(11)
    for kind in ("none", "dense", "cloud"):
        for mode in ("full", "reduced"):
            law.compute(_random_state(robot, rng, mode, kind))
    after = {name: len(getattr(kn, name).signatures) for name in vars(kn)}
    assert after == before


@pytest.mark.parametrize("name", ["paper-test4", "paper-test2"])  # iiwa Full, UR5 Reduced
def test_closed_loop_paper_run_equals_the_reference_path(monkeypatch, name) -> None:
    from controller.sim.run import run_scenario
    from controller.sim.scenario import load_scenario

    scenario = load_scenario(name)
    kernel_compute = DlsLaw.compute
    per_tick: list[float] = []
    repelled = 0

    def both(self, state):
        nonlocal repelled
        got = kernel_compute(self, state)
        want = self.compute_reference(state)
        per_tick.append(float(np.abs(got.dq - want.dq).max()))
        assert got.info == pytest.approx(want.info, abs=1e-12)
        repelled += "activation" in want.info
        return got

    monkeypatch.setattr(DlsLaw, "compute", both)
    fast = run_scenario(scenario)
    monkeypatch.setattr(DlsLaw, "compute", DlsLaw.compute_reference)
    slow = run_scenario(scenario)
    assert repelled > 100  # the repulsion acted on many ticks
    # along the kernel run, tick by tick, and the two closed loops against each other
    assert max(per_tick) <= 1e-12
    np.testing.assert_allclose(fast.dq_rad_s, slow.dq_rad_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.min_dist_m, slow.min_dist_m, rtol=0, atol=1e-9)
    assert fast.events.counts == slow.events.counts
    spans = [
        [(e["kind"], e["t_start_s"], e["ticks"]) for e in r.events.spans] for r in (fast, slow)
    ]
    assert spans[0] == spans[1]


def test_law_takes_any_reference_layout_and_refuses_what_the_reference_refuses(robot_factory):
    robot = robot_factory("iiwa14", None)
    law = DlsLaw(robot, ControlParams())
    q = robot.q_home_rad + 0.3
    robot.update(q)
    T = robot.T_world_tool()
    a, b = robot.region_segments()
    obstacles = ObstacleSet.from_points(a[8] + [0.1, 0.0, 0.0], radius_m=0.05)
    d = region_distances(a, b, robot.region_radius_m, obstacles)

    def frozen(x):
        x = np.array(x)
        x.setflags(write=False)
        return x

    p, R, zero = T[:3, 3] + 0.01, T[:3, :3], np.zeros(3)
    refs = (
        ReferenceSample(p, np.asfortranarray(R), zero, zero),  # Fortran-ordered rotation
        ReferenceSample(frozen(p), frozen(R), frozen(zero), frozen(zero)),  # read-only
        ReferenceSample(np.repeat(p, 2)[::2], R, zero, zero),  # strided
        ReferenceSample(p.astype(np.float32), R.astype(np.float32), zero, zero),  # float32
    )
    for ref in refs:
        state = TickState(0.0, 0.002, q, np.zeros(robot.nq), robot, ref, obstacles, d, "full")
        got, want = law.compute(state), law.compute_reference(state)
        np.testing.assert_allclose(got.dq, want.dq, rtol=0, atol=1e-12)
        assert got.info == pytest.approx(want.info, abs=1e-12)
    ref = refs[0]
    wrong = ObstacleSet.from_points(np.zeros((2, 3)))  # 2 obstacles, distances for 1
    state = TickState(0.0, 0.002, q, np.zeros(robot.nq), robot, ref, wrong, d, "full")
    with pytest.raises(InputError, match="2 obstacles"):
        law.compute(state)
    short = ReferenceSample(np.zeros(2), R, zero, zero)
    state = TickState(0.0, 0.002, q, np.zeros(robot.nq), robot, short, obstacles, d, "full")
    with pytest.raises(ValueError):
        law.compute_reference(state)
    with pytest.raises(ValueError):
        law.compute(state)
    with pytest.raises(InputError, match="k_e"):
        DlsLaw(robot, ControlParams(k_e=-1.0)).compute(state)
