"""The safety filter's compiled kernels (controller.filter_kernels) against the numpy filter
they replaced, kept here verbatim as :class:`_ReferenceFilter`: the same rows, bounds, H, f
and the same FilterResult (bit-identical on pass-through, to 1e-12 otherwise) on random
states of both robots and on adversarial inputs."""

from __future__ import annotations

import dataclasses
import math

import daqp
import numpy as np
import pytest
import qpsolvers

import controller.filter_kernels as fk
from controller.errors import ConfigError
from controller.laws.base import LawStatus
from controller.safety_filter import (
    _DAQP_EXIT_INFEASIBLE,
    _DAQP_EXIT_OPTIMAL,
    _DAQP_INF,
    _SENSE_EQUALITY,
    _SENSE_INEQUALITY,
    REASON_INACCURATE,
    REASON_INFEASIBLE,
    REASON_NON_FINITE,
    REASON_OK,
    REASON_RETREAT,
    REASON_SOLVER,
    FilterParams,
    FilterResult,
    SafetyFilter,
    build_filter_problem,
)
from controller.supervisor import Supervisor, World, _sum_finite
from robots import RobotModel
from robots.errors import InputError
from tasks.geometry import RegionDistances, region_distances
from tasks.joint_limits import JointLimits
from tasks.obstacles import ObstacleSet
from tasks.orientation_lock import orientation_lock
from tasks.reference_sample import ReferenceSample
from tasks.repulsion import RepulsionParams, influence_radius

DT = 0.002
GAMMA = 0.5
ROBOTS = ("ur5", "iiwa14")
PARAMS = FilterParams()
REPULSION = RepulsionParams()
TOL = 1e-12
#: A solved command is DAQP's answer on rows and a Hessian equal to TOL, not bit for bit
#: (numpy's BLAS sums in another order): the answer moves by up to cond(H) · that, and H
#: spans μ = 1e-3 to the slack weight 1e4. Observed here: at most 4.3e-12 rad/s.
SOLVED_TOL = 1e-10

# ----------------------------------------------------------------------------- reference


def _finite(x: np.ndarray) -> bool:
    """Every entry of the contiguous ``x`` finite: ``x · x`` is NaN/inf iff one is (or |x| is
    beyond 1e154, which no joint velocity, distance or radius is: failing safe)."""
    flat = x.ravel()
    return math.isfinite(np.dot(flat, flat))


class _ReferenceFilter:
    """The numpy filter the kernels replaced (controller/safety_filter.py before them).

    Args:
        robot: Kinematic model; :meth:`apply` reads it as last updated (at ``q``).
        params: Filter parameters.
        limits: Joint limits (built for the control period; rebuilt, cached, if
            :meth:`apply` is called with another ``dt_s``).
    """

    def __init__(self, robot: RobotModel, params: FilterParams, limits: JointLimits) -> None:
        self.robot = robot
        self.params = params
        n = robot.nq
        if limits.n != n:
            raise ConfigError("filter.limits", limits.n, f"limits for {n} joints")
        self.limits = limits
        self.n = n
        rows = params.max_rows + 3  # damper rows, then the orientation lock
        # Variables x = [q̇ (n); s]: simple bounds on all n + 1, then the rows.
        m = n + 1 + rows
        self._w_rows = np.array([params.w_position] * 3 + [params.w_orientation] * 3)[:, None]
        self._Jw = np.empty((6, n))
        self._H = np.zeros((n + 1, n + 1))
        self._H[n, n] = 2.0 * params.slack_weight
        self._f = np.empty(n + 1)
        self._f[n] = params.slack_weight
        self._C = np.zeros((rows, n + 1))  # [damper rows; lock rows], last column: slack
        self._bupper = np.empty(m)
        self._blower = np.empty(m)
        self._blower[n + 1 :] = -_DAQP_INF
        self._sense = np.zeros(m, dtype=np.intc)
        self._Cx = np.empty(rows)
        # Each damper row's ξ(d − d_m)/(r_eff − d_m) term (negative inside the margin).
        self._dterm = np.zeros(rows)
        self._settings = {
            "primal_tol": params.primal_tol,
            "iter_limit": params.iter_limit,
        }

    # ------------------------------------------------------------------ per tick

    def _limits_for(self, dt_s: float) -> JointLimits:
        if self.limits.dt_s != dt_s:
            self.limits = dataclasses.replace(self.limits, dt_s=dt_s)
        return self.limits

    def _fill(
        self,
        dq_law: np.ndarray,
        q: np.ndarray,
        dq_prev: np.ndarray,
        dt_s: float,
        distances: RegionDistances | None,
        obstacles: ObstacleSet | None,
        r_eff_m: np.ndarray | float | None,
        mode: str,
        reference: ReferenceSample | None,
    ) -> tuple[np.ndarray, np.ndarray, int, int] | None:
        """Write the tick's constraint rows into the buffers; None on a non-finite input.

        Returns:
            (lower, upper, p, e): joint bounds (n,) rad/s, damper rows p (``C[:p]``,
            ``bupper[n+1:n+1+p]``) and lock rows e (``C[p:p+e]``, ``bupper[n+1+p:n+1+p+e]``);
            ``C``'s last column is the slack's (−1 on the soft damper rows).
        """
        params = self.params
        n = self.n
        if mode != "full" and mode != "reduced":
            raise ConfigError("filter.mode", mode, "'full' or 'reduced'")
        if not (
            math.isfinite(dt_s)
            and dt_s > 0.0
            and _finite(dq_law)
            and _finite(q)
            and _finite(dq_prev)
        ):
            return None
        bounds = self._limits_for(dt_s).velocity_bounds(q, dq_prev)
        C, bupper = self._C, self._bupper
        bupper[:n] = bounds.upper
        self._blower[:n] = bounds.lower
        bupper[n] = 0.0  # no damper row, no slack
        self._blower[n] = 0.0
        o = n + 1  # the rows' first index in bupper
        p = 0
        if distances is not None and obstacles is not None and len(obstacles) > 0:
            if r_eff_m is None:
                raise ConfigError("filter.r_eff_m", None, "influence radii with obstacles")
            dist = distances.dist_m
            # dist − r_eff: NaN/inf in a distance (an obstacle's position or radius) or in a
            # radius (an obstacle's velocity) shows here; a NaN would otherwise drop its row.
            gap = dist - r_eff_m
            velocity = obstacles.velocity_m_s
            if not (_finite(gap) and _finite(velocity)):
                return None
            flat = np.flatnonzero(gap < 0.0)
            p = flat.size
            cap = params.max_rows
            if p > cap:
                keep = np.argpartition(dist.ravel().take(flat), cap - 1)[:cap] if cap else flat[:0]
                keep.sort()
                flat = flat.take(keep)
                p = cap
            if p:
                m_count = dist.shape[1]
                kk, jj = np.divmod(flat, m_count)
                jac = self.robot.region_point_jacobians(kk, distances.t.ravel().take(flat))
                normal = distances.pair_normals(kk, jj)  # (P, 3) obstacle centre -> robot
                G = C[:p, :n]
                np.matmul(normal[:, None, :], jac, out=G[:, None, :])
                np.negative(G, out=G)
                d_m = params.d_margin_m
                h = bupper[o : o + p]
                pair_dist = dist.ravel().take(flat)
                # The slack relaxes the rows of pairs outside d_s + margin only.
                np.copyto(C[:p, n], np.where(pair_dist >= d_m, -1.0, 0.0))
                np.subtract(pair_dist, d_m, out=h)
                if np.ndim(r_eff_m):
                    span = np.asarray(r_eff_m, dtype=np.float64).ravel().take(flat)
                    span -= d_m
                    worst = float(span.min())
                else:
                    span = worst = float(r_eff_m) - d_m
                if not worst > 0.0:
                    raise ConfigError("filter.r_eff_m", worst + d_m, f"> d_s + margin = {d_m} m")
                h *= params.xi_m_s
                h /= span
                self._dterm[:p] = h
                # The slack may relax a soft row only so far that its pair still cannot
                # cross d_s + margin within this tick: ḋ ≥ −(d − d_m)/dt. Shared by the
                # soft rows, it is capped by the tightest of them.
                soft = pair_dist >= d_m
                if soft.any():
                    room = (pair_dist - d_m) / dt_s - h
                    bupper[n] = min(params.slack_max_m_s, float(room[soft].min()))
                else:
                    bupper[n] = 0.0
                h -= np.vecdot(normal, velocity.take(jj, axis=0))
                if not _finite(h):
                    return None
        e = 0
        if mode == "reduced":
            if reference is None:
                raise ConfigError("filter.reference", None, "a reference sample in Reduced mode")
            J = self.robot.tool_jacobian()
            T = self.robot.T_world_tool()
            lock = orientation_lock(J[3:], T[:3, :3], reference.R, reference.w_rad_s, params.k_o)
            if not _finite(lock.b):
                return None
            C[p : p + 3, :n] = lock.A
            C[p : p + 3, n] = 0.0
            bupper[o + p : o + p + 3] = lock.b
            e = 3
        return bounds.lower, bounds.upper, p, e

    def _objective(self, dq_law: np.ndarray) -> None:
        """``H = 2 (J_toolᵀ W² J_tool + μ I)``, ``f = −H q̇_law`` into the buffers."""
        n = self.n
        Jw, H = self._Jw, self._H[:n, :n]
        np.multiply(self.robot.tool_jacobian(), self._w_rows, out=Jw)
        np.matmul(Jw.T, Jw, out=H)
        H[np.diag_indices(n)] += self.params.mu
        H *= 2.0
        f = self._f[:n]
        np.matmul(H, dq_law, out=f)
        np.negative(f, out=f)

    def _fallback(self, q: np.ndarray, dq_prev: np.ndarray, dt_s: float) -> np.ndarray:
        """The joint box's point nearest to rest; zeros when the box cannot be computed."""
        if not (math.isfinite(dt_s) and dt_s > 0.0 and _finite(q) and _finite(dq_prev)):
            return np.zeros(self.n)
        bounds = self._limits_for(dt_s).velocity_bounds(q, dq_prev)
        return np.clip(0.0, bounds.lower, bounds.upper)

    def _violation(self, dq: np.ndarray, p: int, e: int, slack: float = 0.0) -> float:
        """Largest violation of the damper rows (with ``slack`` m/s) and the lock by ``dq``,
        m/s or rad/s."""
        if not p + e:
            return 0.0
        n = self.n
        Cx = self._Cx[: p + e]
        np.matmul(self._C[: p + e, :n], dq, out=Cx)
        if slack:
            Cx += self._C[: p + e, n] * slack
        Cx -= self._bupper[n + 1 : n + 1 + p + e]
        worst = float(Cx[:p].max()) if p else 0.0
        if e:
            worst = max(worst, float(np.abs(Cx[p:]).max()))
        return worst

    def _solve(
        self, rows: int, m: int, blower: np.ndarray, sense: np.ndarray
    ) -> tuple[np.ndarray, int]:
        """DAQP on the buffers: ``rows`` constraint rows, ``m`` bounds in all."""
        x, _, exitflag, _ = daqp.solve(
            self._H, self._f, self._C[:rows], self._bupper[:m], blower, sense, **self._settings
        )
        return x, exitflag

    def apply(
        self,
        dq_law: np.ndarray,
        *,
        q: np.ndarray,
        dq_prev: np.ndarray,
        dt_s: float,
        distances: RegionDistances | None,
        obstacles: ObstacleSet | None,
        r_eff_m: np.ndarray | float | None,
        mode: str = "full",
        reference: ReferenceSample | None = None,
    ) -> FilterResult:
        """Filter one proposal.

        Args:
            dq_law: (n,) the law's joint velocity, rad/s (may be non-finite: then
                ``feasible=False``).
            q: (n,) joint positions, rad; the robot must already be updated at ``q``.
            dq_prev: (n,) previous command, rad/s.
            dt_s: Control period, s.
            distances: (K, M) region/obstacle distances at ``q`` (``tasks.geometry``), or
                None without obstacles.
            obstacles: The M obstacles the distances came from (their velocities are used).
            r_eff_m: (K, M) influence radii (``tasks.repulsion.influence_radius``) or a
                scalar, m (> ``d_safe_m + margin_m``); None only without obstacles.
            mode: ``"full"`` or ``"reduced"`` (orientation lock as an equality).
            reference: Desired tool motion (``R``, ``w_rad_s`` used), Reduced mode only.
        """
        filled = self._fill(
            dq_law, q, dq_prev, dt_s, distances, obstacles, r_eff_m, mode, reference
        )
        if filled is None:
            return FilterResult(
                self._fallback(q, dq_prev, dt_s), False, True, math.inf, 0, REASON_NON_FINITE
            )
        lower, upper, p, e = filled
        tol = self.params.tol
        # Fast path: a proposal that already holds every constraint passes bit for bit.
        if (
            (dq_law >= lower - tol).all()
            and (dq_law <= upper + tol).all()
            and self._violation(dq_law, p, e) <= tol
        ):
            return FilterResult(dq_law.copy(), True, False, 0.0, p, REASON_OK)
        self._objective(dq_law)
        n = self.n
        o = n + 1
        m = o + p + e
        sense = self._sense[:m]
        sense[: o + p] = _SENSE_INEQUALITY
        sense[o + p :] = _SENSE_EQUALITY
        blower = self._blower[:m]
        blower[o + p :] = self._bupper[o + p : m]  # equality: lower = upper = b
        x, exitflag = self._solve(p + e, m, blower, sense)
        reason = REASON_OK
        if exitflag == _DAQP_EXIT_INFEASIBLE and p:
            # No command keeps every close pair retreating at the damper's rate (an obstacle
            # faster than ξ, or parked inside the margin with the arm at rest): ask only that
            # no close pair gets closer, ḋ ≥ 0, and let the soft rows and the law's proposal
            # pull the rest. Stopping instead would leave the arm frozen next to the obstacle.
            hard = self._C[:p, n] == 0.0
            rows = self._bupper[o : o + p]
            relax = np.where(hard, np.minimum(self._dterm[:p], 0.0), 0.0)
            rows -= relax
            x, exitflag = self._solve(p + e, m, blower, sense)
            reason = REASON_RETREAT
        blower[o + p :] = -_DAQP_INF
        if exitflag != _DAQP_EXIT_OPTIMAL or not _finite(x):
            reason = REASON_INFEASIBLE if exitflag == _DAQP_EXIT_INFEASIBLE else REASON_SOLVER
            return FilterResult(self._fallback(q, dq_prev, dt_s), False, True, math.inf, p, reason)
        dq = x[:n]
        slack = max(float(x[n]), 0.0)
        np.clip(dq, lower, upper, out=dq)  # moves q̇ by at most DAQP's primal tolerance
        if self._violation(dq, p, e, slack) > self.params.accept_tol:
            return FilterResult(
                self._fallback(q, dq_prev, dt_s), False, True, math.inf, p, REASON_INACCURATE
            )
        correction = float(np.abs(dq - dq_law).max())
        return FilterResult(dq.copy(), True, True, correction, p, reason, slack)


def _reference_problem(robot, params, limits, dq_law, **kw) -> qpsolvers.Problem:
    """build_filter_problem as it was, on the reference filter."""
    filt = _ReferenceFilter(robot, params, limits)
    filled = filt._fill(dq_law, **kw)
    assert filled is not None
    _, _, p, e = filled
    filt._objective(dq_law)
    o = filt.n + 1
    A = b = None
    if e:
        A = filt._C[p : p + e].copy()
        b = filt._bupper[o + p : o + p + e].copy()
    return qpsolvers.Problem(
        filt._H.copy(),
        filt._f.copy(),
        filt._C[:p].copy(),
        filt._bupper[o : o + p].copy(),
        A,
        b,
        filt._blower[:o].copy(),
        filt._bupper[:o].copy(),
    )


# ----------------------------------------------------------------------------- helpers


def _limits(robot: RobotModel) -> JointLimits:
    return JointLimits(
        robot.q_min_rad, robot.q_max_rad, robot.dq_max_rad_s, robot.ddq_max_rad_s2, DT, GAMMA
    )


def _random_q(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    lo = np.maximum(robot.q_min_rad, -np.pi)
    hi = np.minimum(robot.q_max_rad, np.pi)
    return (lo + hi) / 2 + 0.45 * (hi - lo) * rng.uniform(-1.0, 1.0, robot.nq)


def _spheres_near(robot: RobotModel, rng: np.random.Generator, count: int, *, cloud=False):
    """``count`` obstacles near random region axis points: gaps from inside d_s to beyond
    the largest radius, some moving (a cloud: points of radius 0, a few moving)."""
    a, b = robot.region_segments()
    k = rng.integers(len(robot.region_names), size=count)
    t = rng.uniform(size=count)
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    radius = np.zeros(count) if cloud else rng.uniform(0.0, 0.05, count)
    gap = rng.uniform(-0.01, 0.35, count)
    centre = a[k] + t[:, None] * (b[k] - a[k])
    centre += u * (robot.region_radius_m[k] + radius + gap)[:, None]
    velocity = rng.normal(size=(count, 3)) * 0.3
    if cloud:
        velocity[rng.uniform(size=count) < 0.9] = 0.0
    return ObstacleSet(centre, velocity, radius)


def _state(robot: RobotModel, rng: np.random.Generator, count: int, *, cloud=False):
    q = _random_q(robot, rng)
    robot.update(q)
    obstacles = _spheres_near(robot, rng, count, cloud=cloud)
    a, b = robot.region_segments()
    distances = region_distances(a, b, robot.region_radius_m, obstacles)
    dq_prev = rng.uniform(-0.2, 0.2, robot.nq) * robot.dq_max_rad_s
    return q, dq_prev, obstacles, distances


def _proposals(robot: RobotModel, rng: np.random.Generator, dq_prev: np.ndarray):
    """A proposal inside the acceleration window (often passes), one just at its edge, one
    far outside (the QP runs)."""
    a_dt = robot.ddq_max_rad_s2 * DT
    return (
        dq_prev + rng.uniform(-0.5, 0.5, robot.nq) * a_dt,
        dq_prev + a_dt,
        rng.uniform(-1.0, 1.0, robot.nq) * robot.dq_max_rad_s,
    )


def _hold_reference(robot: RobotModel, rng: np.random.Generator) -> ReferenceSample:
    import pinocchio as pin

    T = robot.T_world_tool()
    R_d = pin.exp3(rng.normal(size=3) * 0.02) @ T[:3, :3]
    return ReferenceSample(T[:3, 3].copy(), R_d, np.zeros(3), rng.normal(size=3) * 0.05)


def _outcome(fn):
    """(result, None) or (None, (exception type, its fields or message))."""
    try:
        return fn(), None
    except ConfigError as err:
        return None, (ConfigError, err.field, err.value, err.valid)
    except InputError as err:
        return None, (InputError, str(err))


def _assert_same_result(got: FilterResult, want: FilterResult) -> None:
    assert (got.reason, got.feasible, got.intervened, got.n_rows) == (
        want.reason,
        want.feasible,
        want.intervened,
        want.n_rows,
    )
    if not want.intervened or not want.feasible:
        assert got.dq.tolist() == want.dq.tolist()  # bit for bit
        assert got.correction_rad_s == want.correction_rad_s
    else:
        np.testing.assert_allclose(got.dq, want.dq, rtol=0.0, atol=SOLVED_TOL)
        assert got.correction_rad_s == pytest.approx(want.correction_rad_s, abs=SOLVED_TOL)
    assert got.slack_m_s == pytest.approx(want.slack_m_s, abs=SOLVED_TOL)


def _compare(robot, params, dq_law, **kw) -> FilterResult:
    """The kernel filter against the reference on one tick: buffers, objective, result."""
    limits = _limits(robot)
    new, ref = SafetyFilter(robot, params, limits), _ReferenceFilter(robot, params, limits)
    if np.isfinite(kw["q"]).all():
        robot.update(kw["q"])
    got, got_err = _outcome(lambda: new._fill(dq_law, **kw))
    want, want_err = _outcome(lambda: ref._fill(dq_law, **kw))
    assert got_err == want_err
    if want_err is not None:
        assert _outcome(lambda: new.apply(dq_law, **kw))[1] == want_err
        return None
    assert (got is None) == (want is None)
    if want is not None:
        assert got[0].tolist() == want[0].tolist() and got[1].tolist() == want[1].tolist()
        p, e = want[2], want[3]
        assert (got[2], got[3]) == (p, e)
        o = robot.nq + 1
        np.testing.assert_allclose(new._C[: p + e], ref._C[: p + e], rtol=0.0, atol=TOL)
        np.testing.assert_allclose(new._bupper[: o + p + e], ref._bupper[: o + p + e], atol=TOL)
        assert new._blower[:o].tolist() == ref._blower[:o].tolist()
        np.testing.assert_allclose(new._dterm[:p], ref._dterm[:p], rtol=0.0, atol=TOL)
        if np.isfinite(dq_law).all():
            new._objective(dq_law)
            ref._objective(dq_law)
            np.testing.assert_allclose(new._H, ref._H, rtol=TOL, atol=TOL)
            np.testing.assert_allclose(new._f, ref._f, rtol=TOL, atol=TOL)
    result = new.apply(dq_law, **kw)
    _assert_same_result(result, ref.apply(dq_law, **kw))
    assert np.isfinite(result.dq).all()
    return result


def _kw(q, dq_prev, distances, obstacles, r_eff, mode="full", reference=None, dt_s=DT):
    return dict(
        q=q,
        dq_prev=dq_prev,
        dt_s=dt_s,
        distances=distances,
        obstacles=obstacles,
        r_eff_m=r_eff,
        mode=mode,
        reference=reference,
    )


# ----------------------------------------------------------------------------- random states


@pytest.mark.parametrize("name", ROBOTS)
def test_random_states_give_the_reference_rows_and_results(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(11 if name == "ur5" else 12)
    reasons = set()
    for _ in range(25):
        q, dq_prev, obstacles, distances = _state(robot, rng, int(rng.integers(1, 6)))
        r_eff = influence_radius(distances, obstacles, REPULSION)
        for dq_law in _proposals(robot, rng, dq_prev):
            res = _compare(robot, PARAMS, dq_law, **_kw(q, dq_prev, distances, obstacles, r_eff))
            reasons.add((res.reason, res.intervened))
    # the states reach the pass-through, the QP, its retreat and its infeasibility
    assert {(REASON_OK, False), (REASON_OK, True)} <= reasons
    assert reasons & {(REASON_RETREAT, True), (REASON_INFEASIBLE, True)}


@pytest.mark.parametrize("name", ROBOTS)
def test_radii_computed_in_the_kernel_are_influence_radius(name, robot_factory):
    """``repulsion=`` instead of ``r_eff_m``: the same rows bit for bit, so the same result."""
    robot = robot_factory(name)
    rng = np.random.default_rng(21)
    limits = _limits(robot)
    a_flt, b_flt = SafetyFilter(robot, PARAMS, limits), SafetyFilter(robot, PARAMS, limits)
    # spheres (dense), 100 points (stored normals, K M in (1024, 2048]), 400 points (cloud),
    # with a few moving points and with none
    for count, cloud, still in ((3, False, False), (100, True, False), (400, True, False),
                                (100, True, True), (400, True, True)):  # fmt: skip
        for _ in range(3):
            q, dq_prev, obstacles, distances = _state(robot, rng, count, cloud=cloud)
            if still:
                obstacles = ObstacleSet(
                    obstacles.position_m, 0.0 * obstacles.velocity_m_s, obstacles.radius_m
                )
                a, b = robot.region_segments()
                distances = region_distances(a, b, robot.region_radius_m, obstacles)
            r_eff = influence_radius(distances, obstacles, REPULSION)
            given = a_flt._fill(dq_prev, **_kw(q, dq_prev, distances, obstacles, r_eff))
            kw = _kw(q, dq_prev, distances, obstacles, None)
            computed = b_flt._fill(dq_prev, **kw, repulsion=REPULSION)
            p = given[2]
            assert computed[2] == p and p > 0
            assert np.array_equal(a_flt._C[:p], b_flt._C[:p])
            assert np.array_equal(
                a_flt._bupper[: robot.nq + 1 + p], b_flt._bupper[: robot.nq + 1 + p]
            )
            for dq_law in _proposals(robot, rng, dq_prev):
                want = _compare(
                    robot, PARAMS, dq_law, **_kw(q, dq_prev, distances, obstacles, r_eff)
                )
                got = b_flt.apply(dq_law, **kw, repulsion=REPULSION)
                assert got.dq.tolist() == want.dq.tolist()
                assert (got.reason, got.n_rows, got.intervened) == (
                    want.reason,
                    want.n_rows,
                    want.intervened,
                )


@pytest.mark.parametrize("name", ROBOTS)
def test_reduced_mode_gives_the_reference(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(31)
    for _ in range(8):
        q, dq_prev, obstacles, distances = _state(robot, rng, 2)
        r_eff = influence_radius(distances, obstacles, REPULSION)
        ref = _hold_reference(robot, rng)
        for dq_law in (*_proposals(robot, rng, dq_prev), np.zeros(robot.nq)):
            kw = _kw(q, dq_prev, distances, obstacles, r_eff, "reduced", ref)
            _compare(robot, PARAMS, dq_law, **kw)
        # without obstacles too
        _compare(robot, PARAMS, dq_prev, **_kw(q, dq_prev, None, None, None, "reduced", ref))


@pytest.mark.parametrize("name", ROBOTS)
def test_built_problem_is_the_reference_problem(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(41)
    for mode in ("full", "reduced"):
        q, dq_prev, obstacles, distances = _state(robot, rng, 4)
        r_eff = influence_radius(distances, obstacles, REPULSION)
        kw = _kw(q, dq_prev, distances, obstacles, r_eff, mode, _hold_reference(robot, rng))
        dq_law = rng.uniform(-1.0, 1.0, robot.nq)
        got = build_filter_problem(robot, PARAMS, _limits(robot), dq_law, **kw)
        want = _reference_problem(robot, PARAMS, _limits(robot), dq_law, **kw)
        for field in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
            g, w = getattr(got, field), getattr(want, field)
            assert (g is None) == (w is None), field
            if w is not None:
                assert g.shape == w.shape, field
                np.testing.assert_allclose(g, w, rtol=TOL, atol=TOL, err_msg=field)


# ----------------------------------------------------------------------------- adversarial


def _hand_distances(robot, rng, m_count, fill=0.5):
    """Hand-built (K, M) distances with stored unit normals and axis parameters."""
    k_count = len(robot.region_names)
    dist = np.full((k_count, m_count), fill)
    t = rng.uniform(size=(k_count, m_count))
    normal = rng.normal(size=(k_count, m_count, 3))
    normal /= np.linalg.norm(normal, axis=2)[..., None]
    return dist, t, normal


def _obstacles(m_count, velocity=None):
    v = np.zeros((m_count, 3)) if velocity is None else velocity
    return ObstacleSet(np.zeros((m_count, 3)), v, np.zeros(m_count))


@pytest.mark.parametrize("name", ROBOTS)
def test_distances_exactly_at_the_margin_the_radius_and_d_s(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(51)
    q = _random_q(robot, rng)
    robot.update(q)
    d_m = PARAMS.d_margin_m
    dist, t, normal = _hand_distances(robot, rng, 3)
    dist[0, 0] = d_m  # exactly at d_s + margin: a soft row (slack column −1)
    dist[1, 1] = 0.15  # exactly at the radius: no row
    dist[2, 2] = PARAMS.d_safe_m  # inside the margin: a hard row
    dist[3, 0] = 0.0
    dist[4, 1] = -0.01  # penetration
    dist[5, 2] = np.nextafter(0.15, 0.0)  # just inside the radius
    t[0, 0], t[1, 1], t[2, 2] = 0.0, 1.0, 0.5
    distances = RegionDistances(dist, t, np.zeros((*dist.shape, 3)), normal)
    obstacles = _obstacles(3, rng.normal(size=(3, 3)) * 0.01)
    for r_eff in (0.15, np.full(dist.shape, 0.15)):
        for dq_prev in (np.zeros(robot.nq), rng.uniform(-0.1, 0.1, robot.nq)):
            kw = _kw(q, dq_prev, distances, obstacles, r_eff)
            for dq_law in _proposals(robot, rng, dq_prev):
                res = _compare(robot, PARAMS, dq_law, **kw)
                assert res.n_rows == 5
    flt = SafetyFilter(robot, PARAMS, _limits(robot))
    _, _, p, _ = flt._fill(
        np.zeros(robot.nq), **_kw(q, np.zeros(robot.nq), distances, obstacles, 0.15)
    )
    # rows in flat order: (0,0) soft, (2,2) hard, (3,0) hard, (4,1) hard, (5,2) soft
    assert p == 5 and flt._C[:p, robot.nq].tolist() == [-1.0, 0.0, 0.0, 0.0, -1.0]


@pytest.mark.parametrize("name", ROBOTS)
def test_coincident_points_and_zero_length_segments(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(61)
    q = _random_q(robot, rng)
    robot.update(q)
    a, b = robot.region_segments()
    # obstacle centres exactly on region axis endpoints (t = 0: the pair is coincident)
    centres = np.array([a[1], a[-1], b[-2], a[-1] + np.array([0.0, 0.0, 0.04])])
    velocity = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, -0.2, 0.0], [0.0, 0.0, -0.3]])
    for radius in (np.zeros(4), np.full(4, 0.01)):
        obstacles = ObstacleSet(centres, velocity, radius)
        distances = region_distances(a, b, robot.region_radius_m, obstacles)
        r_eff = influence_radius(distances, obstacles, REPULSION)
        dq_prev = rng.uniform(-0.1, 0.1, robot.nq)
        for dq_law in _proposals(robot, rng, dq_prev):
            _compare(robot, PARAMS, dq_law, **_kw(q, dq_prev, distances, obstacles, r_eff))
    # a cloud (no stored normals) with points on the axes, and zero-length segments
    k_count = len(robot.region_names)
    # (distinct points: a sphere's a and b coincide, and two points at one place would tie
    # at the row cap, where the reference's argpartition picks either)
    on_axes = np.unique(np.concatenate([a, b]), axis=0)
    points = np.concatenate([on_axes, rng.normal(size=(300, 3)) * 0.3 + a[-1]])
    v = np.zeros_like(points)
    v[:k_count] = rng.normal(size=(k_count, 3))  # points moving from on the axes
    cloud = ObstacleSet(points, v, np.zeros(len(points)))
    for seg_b in (b, a):  # a: every region a zero-length segment
        distances = region_distances(a, seg_b, robot.region_radius_m, cloud)
        assert not distances.has_stored_normals()
        r_eff = influence_radius(distances, cloud, REPULSION)
        dq_prev = np.zeros(robot.nq)
        for dq_law in _proposals(robot, rng, dq_prev):
            _compare(robot, PARAMS, dq_law, **_kw(q, dq_prev, distances, cloud, r_eff))


@pytest.mark.parametrize("cap", [0, 1, 3, 7])
def test_more_pairs_than_rows_keep_the_closest_in_pair_order(cap, robot_factory):
    robot = robot_factory("iiwa14")
    rng = np.random.default_rng(71 + cap)
    params = dataclasses.replace(PARAMS, max_rows=cap)
    for _ in range(5):
        q, dq_prev, obstacles, distances = _state(robot, rng, 6)
        r_eff = influence_radius(distances, obstacles, REPULSION)
        assert (distances.dist_m < r_eff).sum() > cap
        for dq_law in _proposals(robot, rng, dq_prev):
            res = _compare(robot, params, dq_law, **_kw(q, dq_prev, distances, obstacles, r_eff))
            assert res.n_rows == cap or not res.feasible
    # ties at the cap: the lower flat index is kept (argpartition leaves it unspecified)
    q = _random_q(robot, rng)
    robot.update(q)
    dist, t, normal = _hand_distances(robot, rng, 2)
    dist[[2, 5, 7, 9], [1, 0, 1, 0]] = 0.1
    dist[3, 0] = 0.05
    distances = RegionDistances(dist, t, np.zeros((*dist.shape, 3)), normal)
    flt = SafetyFilter(robot, dataclasses.replace(PARAMS, max_rows=3), _limits(robot))
    _, _, p, _ = flt._fill(np.zeros(7), **_kw(q, np.zeros(7), distances, _obstacles(2), 0.15))
    assert p == 3 and flt._iwork[:p].tolist() == [2 * 2 + 1, 3 * 2 + 0, 5 * 2 + 0]


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("name", ROBOTS)
def test_non_finite_anywhere_is_the_reference_stop(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(81)
    n = robot.nq
    q, dq_prev, obstacles, distances = _state(robot, rng, 3)
    r_eff = influence_radius(distances, obstacles, REPULSION)
    dq_law = dq_prev.copy()
    results = []
    for bad in (np.nan, np.inf, -np.inf, 1e200):
        for which in ("dq_law", "q", "dq_prev"):
            arrays = {"dq_law": dq_law.copy(), "q": q.copy(), "dq_prev": dq_prev.copy()}
            arrays[which][int(rng.integers(n))] = bad
            kw = _kw(arrays["q"], arrays["dq_prev"], distances, obstacles, r_eff)
            results.append(_compare(robot, PARAMS, arrays["dq_law"], **kw))
        for dt in (bad, 0.0, -DT):
            kw = _kw(q, dq_prev, distances, obstacles, r_eff, dt_s=dt)
            results.append(_compare(robot, PARAMS, dq_law, **kw))
        r_bad = r_eff.copy()
        r_bad[0, 0] = bad
        results.append(
            _compare(robot, PARAMS, dq_law, **_kw(q, dq_prev, distances, obstacles, r_bad))
        )
        results.append(
            _compare(robot, PARAMS, dq_law, **_kw(q, dq_prev, distances, obstacles, bad))
        )
        dist, t, normal = _hand_distances(robot, rng, 2, fill=0.1)
        dist[int(rng.integers(dist.shape[0])), 1] = bad
        hand = RegionDistances(dist, t, np.zeros((*dist.shape, 3)), normal)
        kw = _kw(q, dq_prev, hand, _obstacles(2), 0.15)
        results.append(_compare(robot, PARAMS, dq_law, **kw))
        # a velocity the obstacle set would refuse, forced in
        fast = _obstacles(3)
        v = obstacles.velocity_m_s.copy()
        v[1, 2] = bad
        object.__setattr__(fast, "velocity_m_s", v)
        kw = _kw(q, dq_prev, distances, fast, r_eff)
        results.append(_compare(robot, PARAMS, dq_law, **kw))
        nan_normal = normal.copy()
        nan_normal[0, 0, 0] = bad
        close = np.full(dist.shape, 0.05)
        hand = RegionDistances(close, t, np.zeros((*dist.shape, 3)), nan_normal)
        results.append(
            _compare(robot, PARAMS, dq_law, **_kw(q, dq_prev, hand, _obstacles(2), 0.15))
        )
    stops = [r for r in results if r is not None and r.reason == REASON_NON_FINITE]
    assert len(stops) >= 30 and not any(r.feasible for r in stops)


@pytest.mark.parametrize("name", ROBOTS)
def test_bad_radii_and_regions_raise_as_the_reference(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(91)
    q, dq_prev, obstacles, distances = _state(robot, rng, 3)
    d_m = PARAMS.d_margin_m
    for r_eff in (d_m, np.full(distances.dist_m.shape, d_m), None, 0.01):
        _compare(robot, PARAMS, dq_prev, **_kw(q, dq_prev, distances, obstacles, r_eff))
    # a pair of a region the robot does not have, and an axis parameter outside [0, 1]
    dist, t, normal = _hand_distances(robot, rng, 2)
    extra = np.full((1, 2), 0.1)
    big = RegionDistances(
        np.vstack([dist, extra]),
        np.vstack([t, np.zeros((1, 2))]),
        np.zeros((dist.shape[0] + 1, 2, 3)),
        np.concatenate([normal, normal[:1]]),
    )
    _compare(robot, PARAMS, dq_prev, **_kw(q, dq_prev, big, _obstacles(2), 0.15))
    t_bad = t.copy()
    t_bad[:, 0] = 1.5
    dist[:, 0] = 0.1
    bad_t = RegionDistances(dist, t_bad, np.zeros((*dist.shape, 3)), normal)
    _compare(robot, PARAMS, dq_prev, **_kw(q, dq_prev, bad_t, _obstacles(2), 0.15))


def test_odd_input_types_are_converted(robot_factory):
    robot = robot_factory("ur5")
    rng = np.random.default_rng(101)
    q, dq_prev, obstacles, distances = _state(robot, rng, 2)
    r_eff = influence_radius(distances, obstacles, REPULSION)
    flt = SafetyFilter(robot, PARAMS, _limits(robot))
    want = flt.apply(dq_prev.copy(), **_kw(q, dq_prev, distances, obstacles, r_eff))
    read_only = dq_prev.copy()
    read_only.setflags(write=False)
    strided = np.repeat(q, 2)[::2]
    as_f32 = dq_prev.astype(np.float32).astype(np.float64)
    for dq_law, qq, prev in ((read_only, q, dq_prev), (dq_prev, strided, read_only)):
        got = flt.apply(dq_law, **_kw(qq, prev, distances, obstacles, r_eff))
        assert got.dq.tolist() == want.dq.tolist() and got.reason == want.reason
    got = flt.apply(dq_prev.astype(np.float32), **_kw(q, as_f32, distances, obstacles, r_eff))
    assert got.feasible
    with pytest.raises(InputError, match="dq_law"):
        flt.apply(np.zeros(robot.nq + 1), **_kw(q, dq_prev, distances, obstacles, r_eff))


# ----------------------------------------------------------------------------- supervisor


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_supervisor_finite_check_is_numpys_sum():
    rng = np.random.default_rng(111)
    big = [1e308, -1e308, 1.7e308, np.nan, np.inf, -np.inf, 1.0, -1.0, 0.0]
    for n in range(1, 10):
        for _ in range(300):
            x = rng.choice(big, size=n)
            want = math.isfinite(float(np.sum(x)))
            assert _sum_finite(x) == want, x


def test_supervisor_with_the_kernel_radii_sends_what_the_array_radii_give(robot_factory):
    robot = robot_factory("iiwa14")
    rng = np.random.default_rng(121)
    flt = SafetyFilter(robot, PARAMS, _limits(robot))
    args = (robot.q_min_rad, robot.q_max_rad, robot.dq_max_rad_s, robot.ddq_max_rad_s2)
    own = Supervisor(*args, PARAMS.d_safe_m, safety_filter=flt, repulsion=REPULSION)
    other = Supervisor(*args, PARAMS.d_safe_m, safety_filter=flt, repulsion=REPULSION)
    other._own_filter = False  # the path of any other filter: influence_radius, apply()
    assert own._own_filter
    kinds = set()
    for _ in range(20):
        q, dq_prev, obstacles, distances = _state(robot, rng, 3)
        world = World(distances, obstacles, "full", None)
        for dq_law in _proposals(robot, rng, dq_prev):
            kw = dict(
                status=LawStatus.OK,
                slack=0.0,
                dq_prev=dq_prev,
                q=q,
                dt_s=DT,
                min_dist_m=float(distances.dist_m.min()),
                world=world,
            )
            a, b = own.check(dq_law, **kw), other.check(dq_law, **kw)
            assert a.dq.tolist() == b.dq.tolist()
            assert (a.events, a.stopping, a.correction_rad_s) == (
                b.events,
                b.stopping,
                b.correction_rad_s,
            )
            kinds.update(a.events)
    assert len(kinds) >= 2


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("name", ROBOTS)
def test_still_cloud_blocks_and_huge_gaps_give_the_reference(name, robot_factory):
    """The one-radius scan in blocks (a cloud wider than a block), with gaps past the block
    test's bound (the exact loop then decides: a squared sum that stays finite, one that
    overflows), NaN and inf, in blocks and in a row's tail."""
    robot = robot_factory(name)
    rng = np.random.default_rng(171)
    m_count = 2 * fk._BLOCK + 37
    kinds = set()
    for value in (None, 1e120, 1e150, 1e160, 1e200, np.nan, np.inf, -np.inf):
        for j in (5, fk._BLOCK + 3, m_count - 2):
            q, dq_prev, obstacles, distances = _state(robot, rng, m_count, cloud=True)
            if value is not None:
                distances.dist_m[1, j] = value
            for dq_law in _proposals(robot, rng, dq_prev)[1:]:
                kw = _kw(q, dq_prev, distances, obstacles, REPULSION.r0_m)
                result = _compare(robot, PARAMS, dq_law, **kw)
                kinds.add(None if result is None else (result.reason, result.n_rows > 0))
    assert ("non_finite", False) in kinds and any(k and k[1] for k in kinds), kinds


@pytest.mark.parametrize("name", ROBOTS)
def test_kernel_objective_is_the_models_tool_jacobians(name, robot_factory):
    """When the proposal does not pass, the fill kernel writes H, f from data.J and the
    tool's position: the numbers _objective builds from RobotModel.tool_jacobian()."""
    robot = robot_factory(name)
    rng = np.random.default_rng(141)
    flt = SafetyFilter(robot, PARAMS, _limits(robot))
    assert flt._check_flags & fk.FLAG_OBJECTIVE and flt._ip[3] >= 0
    solved = 0
    for count in (0, 3, 400):
        for _ in range(6):
            q, dq_prev, obstacles, distances = _state(robot, rng, max(count, 1), cloud=count > 3)
            if not count:
                distances = None
            for dq_law in _proposals(robot, rng, dq_prev):
                flt._H[:-1, :-1] = np.nan
                flt._f[:-1] = np.nan
                code = flt._kernel_fill(
                    dq_law, q, dq_prev, DT, distances, obstacles, None, REPULSION, True
                )
                if code & 1:
                    assert np.isnan(flt._f[:-1]).all()  # passed: no objective written
                    continue
                H, f = flt._H.copy(), flt._f.copy()
                flt._objective(dq_law)
                np.testing.assert_allclose(H, flt._H, rtol=TOL, atol=TOL)
                np.testing.assert_allclose(f, flt._f, rtol=TOL, atol=TOL)
                solved += 1
    assert solved >= 10


@pytest.mark.parametrize("name", ROBOTS)
def test_kernel_by_address_fills_what_the_full_argument_kernel_fills(name, robot_factory):
    robot = robot_factory(name)
    rng = np.random.default_rng(151)
    by_address = SafetyFilter(robot, PARAMS, _limits(robot))
    full = SafetyFilter(robot, PARAMS, _limits(robot))
    assert by_address._fx is not None
    full._pos_live = None
    full._set_fixed()
    assert full._fx is None
    for count, cloud in ((3, False), (5, False), (400, True), (900, True)):
        for _ in range(4):
            q, dq_prev, obstacles, distances = _state(robot, rng, count, cloud=cloud)
            for dq_law in _proposals(robot, rng, dq_prev):
                a = by_address._apply(
                    dq_law, q, dq_prev, DT, distances, obstacles, None, "full", None, REPULSION
                )
                b = full._apply(
                    dq_law, q, dq_prev, DT, distances, obstacles, None, "full", None, REPULSION
                )
                _assert_same_result(a, b)
                assert a.dq.tolist() == b.dq.tolist()
                assert by_address._ws.tolist() == full._ws.tolist()
                assert by_address._iwork[: a.n_rows].tolist() == full._iwork[: b.n_rows].tolist()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_supervisor_one_call_path_is_the_general_path(robot_factory):
    """The own filter's usual tick (one call into the filter) against the general path, on
    passing, filtered, non-finite, huge and stopped proposals."""
    robot = robot_factory("iiwa14")
    rng = np.random.default_rng(161)
    flt = SafetyFilter(robot, PARAMS, _limits(robot))
    args = (robot.q_min_rad, robot.q_max_rad, robot.dq_max_rad_s, robot.ddq_max_rad_s2)
    sup = Supervisor(*args, PARAMS.d_safe_m, safety_filter=flt, repulsion=REPULSION)
    kinds = set()
    for i in range(24):
        q, dq_prev, obstacles, distances = _state(robot, rng, 3)
        world = World(distances, obstacles, "full", None)
        odd = [np.full(robot.nq, np.nan), np.full(robot.nq, 1e200), np.full(robot.nq, 1e308)]
        for dq_law in [*_proposals(robot, rng, dq_prev), odd[i % 3]]:
            status = LawStatus.OK if i % 8 else LawStatus.SOLVER_FAILED
            pos = (dq_law, status, 0.0, dq_prev, q, DT, float(distances.dist_m.min()))
            tail = (0.2 if i % 5 == 0 else 0.0, "", world, i % 7 == 0)
            a, b = sup._check(*pos, *tail), sup._general(*pos, *tail)
            assert a.dq.tolist() == b.dq.tolist()
            assert (a.events, a.stopping, a.correction_rad_s) == (
                b.events,
                b.stopping,
                b.correction_rad_s,
            )
            kinds.update(a.events)
    assert {"FILTERED", "NON_FINITE", "WORLD_UNKNOWN", "HOLD", "LAW_FAILURE"} <= kinds, kinds


# ----------------------------------------------------------------------------- compilation


def test_kernels_are_compiled_before_the_tick_and_never_in_it(robot_factory, jit_kernels):
    kn = fk.kernels()
    before = {name: len(fn.signatures) for name, fn in vars(kn).items()}
    robot = robot_factory("iiwa14")
    rng = np.random.default_rng(131)
    flt = SafetyFilter(robot, PARAMS, _limits(robot))
    for count, cloud in ((3, False), (400, True)):
        q, dq_prev, obstacles, distances = _state(robot, rng, count, cloud=cloud)
        for dq_law in _proposals(robot, rng, dq_prev):
            flt.apply(dq_law, **_kw(q, dq_prev, distances, obstacles, None), repulsion=REPULSION)
    assert {name: len(fn.signatures) for name, fn in vars(kn).items()} == before
    assert all(not fn._can_compile for fn in vars(kn).values())


def test_fast_constructors_build_the_frozen_dataclasses():
    from controller.safety_filter import _result
    from controller.supervisor import SupervisedCommand, _command

    dq = np.arange(3.0)
    got = _result(dq, True, False, 0.5, 2, REASON_OK, 0.25)
    assert type(got) is FilterResult and got == FilterResult(dq, True, False, 0.5, 2, "ok", 0.25)
    assert dataclasses.replace(got, n_rows=4).n_rows == 4 and got.dq is dq
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.reason = "x"
    cmd = _command(dq, {"FILTERED": "x"}, False, 0.5)
    assert type(cmd) is SupervisedCommand and cmd == SupervisedCommand(
        dq, {"FILTERED": "x"}, False, 0.5
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.stopping = True
