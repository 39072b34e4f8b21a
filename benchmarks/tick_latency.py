"""Latency of one whole control tick, per robot × law × solver × obstacle scene, mink beside ours.

A tick is one call of :meth:`controller.tick.Controller.tick` (kinematic update, distances and
the closest pair, law, supervisor), the same tick the offline run and the service run,
in closed loop: the robot starts at its home pose, the reference is a
:class:`~controller.planning.reference.LinearReference` along a 0.3 m line (world +y) at 0.1 m/s
from the tool's home position, the obstacles move slowly, and ``q += cmd.dq · dt`` (dt = 2 ms)
with the supervisor's output. The reference sample, the obstacle set and the integration happen
outside the tick (the sample is handed in). The phases are the tick's own
:class:`~controller.tick.TickTimings`; the thread's CPU time over the call is recorded too, so
that time the process spent descheduled on a shared machine can be told apart from work.

Scenes, per robot, placed around the arm as it sweeps along the reference in an obstacle-free
``dls`` run (sampled every 0.1 s), so that no obstacle sits on the arm's way:

- 1, 4, 16, 64 spheres (radius 2-8 cm) oscillating ±2 cm at 0.3 Hz. Up to 8 sit 6-11 cm
  (surface gap) from the tool at points of its path or from inner links at mid-run,
  alternately, so that several (region, obstacle) pairs are inside the influence radius
  r0 = 15 cm; the others are scattered over the workspace at least 12 cm from the swept arm.
- 1,000 and 10,000 points of radius 0 as a depth camera gives them (velocity unknown, 0): a
  hand-sized blob (a quarter of the points, σ = 2 cm, ±5 cm) at least 7 cm from the tool's
  mid-run position on the freest side of its path, moving ±2 cm towards it, plus a static
  background filling a box from the floor to the tool's height over the arm's reach, at least
  10 cm from the swept arm.

Every law runs the identical scene from the identical start: ours (``dls``; ``qp`` and ``hqp``
per solver) and the mink peer in two rows, each with its default solver daqp and with each
solver of ours, so the ratios mink / ours are measured in one run:

- ``mink``: :class:`~controller.laws.mink_law.MinkLaw` on veer's own safety geometry (the
  robot's safety regions as MuJoCo capsules/spheres, 15 on the iiwa 14), the geometry our
  laws keep away from the obstacles;
- ``mink-links``: ``MinkLaw(geometry="links")``, the scene as mink's arm examples build it:
  one capsule per URDF link collision cylinder (7 on the iiwa 14).

Both: ``FrameTask`` on the tool site, ``ConfigurationLimit``, ``VelocityLimit``,
``CollisionAvoidanceLimit`` (every robot geom × every obstacle sphere, a mocap body each),
mink's QP as ``mink.solve_ik`` builds it, handed to ``qpsolvers.solve_problem`` with the joint
limits as bounds and without the inert collision rows (``MinkLaw``'s docstring). For mink,
"solve" is all of it (what ``mink.solve_ik`` would be). The ratio columns
(mink / ours) take, column by column, the faster of the two mink rows. mink + proxqp is
skipped when mink would hand proxqp more than :data:`PROXQP_MAX_ROWS` inequality rows
(proxsuite aborts the process there).

The tick runs as the service runs it at 1 kHz: with a budget, counted from the tick's start, of
``--budget-us`` (default :data:`DEFAULT_BUDGET_US` = 500 µs, the service's ``budget_s = 0.5
· dt_s`` at a 1 ms control period; ``--budget-us 0``: none, as offline runs). Every solve gets
what is left of it as its time limit, and a law that fails or runs past it is replaced for
that tick by the DLS law's command (a fallback, counted: ``fb``; ``fbt`` of them for time, a
solve stopped by its limit or a law past the budget). The closed loop still integrates at
dt = 2 ms: only the budget is the 1 kHz service's.

Each case runs ``--warmup`` ticks (default 200), then ``--ticks`` timed ticks (default 2000;
``--quick``: 300). Slow cases are capped to ``--case-budget-s`` of wall time (default 4 s; the
warm-up gets at most a fifth, at least ``MIN_TICKS`` ticks are timed unless the case passes three
budgets); the table shows the ticks actually timed.

The garbage collector is kept out of the timed ticks, as a real-time loop keeps it:
``gc.collect()`` then ``gc.freeze()`` after the warm-up (the objects built so far are never
scanned again), :data:`SETTLE_TICKS` untimed ticks (the collection leaves the caches cold),
``gc.disable()`` during the timed ticks, and ``gc.collect(0)`` (the youngest
generation) every :data:`GC_EVERY` ticks between two ticks, outside the timed block; the
collector is re-enabled (and unfrozen) after the case. ``--gc-on`` leaves it on throughout
(``gc.collect()`` before every case only), so its pauses land in the timed ticks.

    .venv/bin/python benchmarks/tick_latency.py [--json FILE] [--ticks N] [--quick]
        [--robots ur5,iiwa14] [--laws dls,qp,hqp,mink,mink-links] [--solvers osqp,proxqp,daqp]
        [--obstacles 1,4,16,64] [--points 1000,10000] [--mode full|reduced]
        [--case-budget-s 4] [--budget-us 500] [--gc-on]

``--profile LAW`` (``mink-links`` too) runs one case instead (first robot of ``--robots``,
default iiwa14; first solver of ``--solvers``, default daqp; first of ``--points`` if given,
else of ``--obstacles``, default 4 spheres): the ticks once unprofiled (phase means), then
once under cProfile, enabled for the timed block only (``--profile-cpu``: on the thread's CPU
clock), and prints the ``--top`` (15) functions by own time, per tick.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import json
import platform
import pstats
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from controller.laws import LAW_NAMES, LawStatus, make_law
from controller.params import MODES, ControlParams, Mode
from controller.planning.reference import LinearReference
from controller.realtime import keep_heap
from controller.solvers import available_solvers
from controller.tick import Controller, ControllerConfig, PreparedConfig, TickInput, TickOutput
from robots import RobotModel, load_robot
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet

REPO_ROOT = Path(__file__).resolve().parents[1]
DT_S = 0.002
"""Control period, s (500 Hz, the simulation default)."""
LINE_M = np.array([0.0, 0.3, 0.0])
"""Reference: the tool moves 0.3 m along world +y, ..."""
LINE_SPEED_M_S = 0.1
"""... at 0.1 m/s, ..."""
LINE_ACCEL_M_S2 = 0.5
"""... with this acceleration limit (rest to rest), orientation held."""
NEAR_MAX = 8
"""Most spheres placed close to the arm; the others are background."""
NEAR_GAP_M = (0.06, 0.11)
"""Surface gap of a close sphere to its region (inside r0 = 0.15 m, outside d_crit = 0.06 m)."""
FAR_GAP_M = 0.12
"""Least gap of a background sphere to the arm at home and to the tool's path."""
BLOB_GAP_M = 0.07
"""Least gap of a blob (hand) point to the arm at home and to the tool's path."""
BACKGROUND_GAP_M = 0.10
"""Least gap of a background point to the arm at home and to the tool's path."""
SWEEP_PERIOD_S = 0.1
"""Sampling period of the obstacle-free run that scenes are placed around, s."""
SWEEP_CHUNK = 500
"""Points per region_distances call while placing a cloud (bounds memory)."""
MOTION_AMPLITUDE_M = 0.02
MOTION_FREQUENCY_HZ = 0.3
BLOB_FRACTION = 0.25
BLOB_SIGMA_M = 0.02
BLOB_HALF_WIDTH_M = 0.05
MIN_TICKS = 20
"""Least timed ticks of a case, unless it exceeds three budgets."""
WARMUP_SHARE = 0.2
"""Share of a case's budget the warm-up may use."""
PROXQP_MAX_ROWS = 25_000
"""proxsuite 0.8's dense QP aborts the process (std::terminate) with 30,000 inequality rows
and 8 variables (25,000 solved); mink passes one row per (region, obstacle geom) pair."""
DEFAULT_SEED = 7

DEFAULT_ROBOTS = ("ur5", "iiwa14")
DEFAULT_LAWS = ("dls", "qp", "hqp", "mink", "mink-links")
MINK_ROWS = {"mink": "regions", "mink-links": "links"}
"""Benchmark rows of the mink peer → ``MinkLaw(geometry=...)``."""
BENCH_LAWS = (*LAW_NAMES, "mink-links")
"""Names ``--laws`` accepts: the registry's laws and the second mink row."""
GC_EVERY = 100
"""Timed ticks between two ``gc.collect(0)`` (outside the timed block) while the GC is off."""
SETTLE_TICKS = 5
"""Untimed ticks between the full collection that starts the timed block and its first tick."""
DEFAULT_SOLVERS = ("osqp", "proxqp", "daqp")
DEFAULT_OBSTACLES = (1, 4, 16, 64)
DEFAULT_POINTS = (1000, 10000)
MINK_DEFAULT_SOLVER = "daqp"
SERVICE_PERIOD_S = 0.001
"""Control period of the service this benchmark's budget mirrors (1 kHz)."""
DEFAULT_BUDGET_US = 0.5 * SERVICE_PERIOD_S * 1e6
"""The law's budget per tick, µs: the service's ``budget_s = 0.5 · dt_s`` at 1 kHz."""


# --------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class Scene:
    """Obstacles that oscillate about fixed centres: ``p(t) = p0 + A sin(ω t + φ)``.

    Attributes:
        robot: Robot name.
        count: Number of obstacles M.
        points: True for a point cloud (radius 0, velocity unknown = 0).
        center_m: (M, 3) centres, world, m.
        amplitude_m: (M, 3) motion amplitudes, m (zero rows are static).
        phase_rad: (M,) motion phases.
        radius_m: (M,) radii, m.
    """

    robot: str
    count: int
    points: bool
    center_m: np.ndarray
    amplitude_m: np.ndarray
    phase_rad: np.ndarray
    radius_m: np.ndarray

    @property
    def label(self) -> str:
        return f"{self.count} pts" if self.points else f"{self.count} sph"

    def at(self, t_s: float) -> ObstacleSet:
        """The obstacle set at ``t_s``: positions, velocities (zero for points), radii."""
        w = 2.0 * np.pi * MOTION_FREQUENCY_HZ
        arg = w * t_s + self.phase_rad
        position = self.center_m + self.amplitude_m * np.sin(arg)[:, None]
        if self.points:
            velocity = np.zeros_like(position)
        else:
            velocity = self.amplitude_m * (w * np.cos(arg))[:, None]
        return ObstacleSet(position, velocity, self.radius_m)


def make_reference(robot: RobotModel) -> LinearReference:
    """0.3 m line from the tool's home position, 0.1 m/s, home orientation held."""
    robot.update(robot.q_home_rad)
    T = robot.T_world_tool()
    p0 = T[:3, 3].copy()
    return LinearReference(p0, p0 + LINE_M, LINE_SPEED_M_S, LINE_ACCEL_M_S2, T[:3, :3].copy())


@dataclass(frozen=True)
class Sweep:
    """The arm's regions along an obstacle-free run of the reference, stacked.

    Attributes:
        a_m, b_m: (S·K, 3) region axis endpoints at S sampled configurations, world, m.
        radius_m: (S·K,) region radii, m.
        samples: S.
    """

    a_m: np.ndarray
    b_m: np.ndarray
    radius_m: np.ndarray
    samples: int

    def region(self, s: int, k: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Axis endpoints and radius of region ``k`` at sample ``s``."""
        i = s * (len(self.radius_m) // self.samples) + k
        return self.a_m[i], self.b_m[i], float(self.radius_m[i])

    def gap(self, p_m: np.ndarray, r_m: np.ndarray) -> np.ndarray:
        """(P,) least surface gap of spheres (p_m (P, 3), r_m (P,)) to the swept arm, m."""
        out = np.empty(len(p_m))
        for i in range(0, len(p_m), SWEEP_CHUNK):
            p, r = p_m[i : i + SWEEP_CHUNK], r_m[i : i + SWEEP_CHUNK]
            obs = ObstacleSet(p, np.zeros_like(p), r)
            d = region_distances(self.a_m, self.b_m, self.radius_m, obs).dist_m
            out[i : i + SWEEP_CHUNK] = d.min(axis=0)
        return out


def make_sweep(robot: RobotModel, params: ControlParams) -> Sweep:
    """Run the ``dls`` law without obstacles along the reference; sample every SWEEP_PERIOD_S."""
    reference = make_reference(robot)
    controller = Controller(robot, ControllerConfig(law="dls", params=params), dt_s=DT_S)
    q = robot.q_home_rad.copy()
    empty = ObstacleSet.empty()
    a_all, b_all = [], []
    every = round(SWEEP_PERIOD_S / DT_S)
    for i in range(round((reference.duration_s + 0.2) / DT_S) + 1):
        t = i * DT_S
        out = controller.tick(TickInput(t, q, reference.sample(t), empty))
        if i % every == 0:
            a, b = robot.region_segments()  # the robot is at q after the tick
            a_all.append(np.array(a))
            b_all.append(np.array(b))
        q = q + out.command.dq * DT_S
    robot.update(robot.q_home_rad)
    samples = len(a_all)
    radius = np.tile(np.asarray(robot.region_radius_m), samples)
    return Sweep(np.concatenate(a_all), np.concatenate(b_all), radius, samples)


def _unit_perpendicular(rng: np.random.Generator, axis: np.ndarray) -> np.ndarray:
    v = rng.standard_normal(3)
    norm = np.linalg.norm(axis)
    if norm > 0.0:
        u = axis / norm
        v -= (v @ u) * u
    return v / np.linalg.norm(v)


def make_scene(
    robot: RobotModel, sweep: Sweep, count: int, points: bool, seed: int = DEFAULT_SEED
) -> Scene:
    """Place ``count`` spheres (or points) around the swept arm (see the module docstring)."""
    rng = np.random.default_rng(seed + count + (1 if points else 0))
    reach = float(np.max(np.linalg.norm(sweep.b_m, axis=1))) + 0.3
    if points:
        return _point_scene(robot, sweep, count, rng, reach)
    k_tool = len(robot.region_radius_m) - 1
    mid = sweep.samples // 2
    inner = np.linspace(1, k_tool - 1, 4).round().astype(int)
    slots: list[tuple[np.ndarray, np.ndarray, float]] = []  # (anchor, axis, region radius)
    tool_fractions = (0.5, 0.15, 0.85, 0.35)
    for i in range(NEAR_MAX):
        if i % 2 == 0:
            s = round(tool_fractions[i // 2] * (sweep.samples - 1))
            a, b, r_region = sweep.region(s, k_tool)
            slots.append((0.5 * (a + b), LINE_M, r_region))
        else:
            a, b, r_region = sweep.region(mid, int(inner[i // 2]))
            slots.append((0.5 * (a + b), b - a, r_region))
    centers, rads = [], []
    for anchor, axis, r_region in slots[: min(count, NEAR_MAX)]:
        for _ in range(200):
            rho = rng.uniform(0.03, 0.05)
            gap = rng.uniform(*NEAR_GAP_M)
            p = anchor + _unit_perpendicular(rng, axis) * (r_region + rho + gap)
            if sweep.gap(p[None], np.array([rho]))[0] >= NEAR_GAP_M[0] - 1e-9:
                break
        centers.append(p)
        rads.append(rho)
    for _ in range(100 * count):
        if len(centers) == count:
            break
        p = rng.uniform((-reach, -reach, 0.0), (reach, reach, reach))
        rho = rng.uniform(0.02, 0.08)
        if sweep.gap(p[None], np.array([rho]))[0] >= FAR_GAP_M:
            centers.append(p)
            rads.append(rho)
    else:
        raise RuntimeError(f"only {len(centers)} of {count} spheres fit around the arm")
    center = np.array(centers).reshape(-1, 3)
    directions = rng.standard_normal((count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return Scene(
        robot.name,
        count,
        False,
        center,
        MOTION_AMPLITUDE_M * directions,
        rng.uniform(0.0, 2.0 * np.pi, count),
        np.array(rads),
    )


def _draw(count: int, sample, sweep: Sweep, gap_m: float, what: str) -> np.ndarray:
    """(count, 3) points from ``sample(size)`` kept when at least ``gap_m`` from the swept arm.

    Raises:
        RuntimeError: Nothing was kept from 20 draws (the region is inside the arm).
    """
    kept: list[np.ndarray] = []
    n = 0
    for _ in range(20):
        p = sample(max(2 * (count - n), 64))
        p = p[sweep.gap(p, np.zeros(len(p))) >= gap_m]
        kept.append(p)
        n += len(p)
        if n >= count:
            return np.concatenate(kept)[:count]
    raise RuntimeError(f"cloud {what}: only {n} of {count} points {gap_m} m clear of the arm")


def _point_scene(
    robot: RobotModel, sweep: Sweep, count: int, rng: np.random.Generator, reach: float
) -> Scene:
    """A hand-sized blob near the middle of the tool's path plus a static background."""
    n_blob = round(BLOB_FRACTION * count)
    a, b, tool_r = sweep.region(sweep.samples // 2, len(robot.region_radius_m) - 1)
    # The hand comes from the side of the path with the most room (a blob on the arm's side
    # would be inside the arm).
    sides = np.array([_unit_perpendicular(rng, LINE_M) for _ in range(32)])
    offset = tool_r + BLOB_GAP_M + BLOB_HALF_WIDTH_M
    side = sides[np.argmax(sweep.gap(0.5 * (a + b) + offset * sides, np.zeros(len(sides))))]
    blob_center = 0.5 * (a + b) + offset * side

    def blob_points(size: int) -> np.ndarray:
        spread = rng.normal(0.0, BLOB_SIGMA_M, (size, 3))
        return blob_center + np.clip(spread, -BLOB_HALF_WIDTH_M, BLOB_HALF_WIDTH_M)

    blob_p = _draw(n_blob, blob_points, sweep, BLOB_GAP_M, "blob")
    # A box from the floor to the tool's height, spanning the arm's reach.
    k_tool = len(robot.region_radius_m) - 1
    top = float(np.max(sweep.b_m[k_tool :: k_tool + 1, 2]))
    low, high = np.array([-reach, -reach, 0.0]), np.array([reach, reach, top])
    back_p = _draw(
        count - n_blob,
        lambda size: rng.uniform(low, high, (size, 3)),
        sweep,
        BACKGROUND_GAP_M,
        "background",
    )
    amplitude = np.zeros((count, 3))
    amplitude[:n_blob] = MOTION_AMPLITUDE_M * side  # the hand moves towards and away
    return Scene(
        robot.name,
        count,
        True,
        np.concatenate([blob_p, back_p]),
        amplitude,
        np.zeros(count),
        np.zeros(count),
    )


# --------------------------------------------------------------------------- one case


@dataclass(frozen=True)
class CaseResult:
    """Timings of one robot × law × solver × scene case, µs (tick = the whole timed block).

    ``p50_us``/``p99_us``/``p999_us`` (p99.9)/``max_us``: wall time (perf_counter_ns) of the
    tick; ``cpu_*``: the
    thread's CPU time over the same block (time the process was descheduled is left out);
    the ``*_mean_us`` phases add up to ``mean_us``. ``fallbacks``: ticks whose command came
    from the DLS fallback, ``fallbacks_time`` of them because of the budget (a solve stopped
    by its time limit, or the law past the budget); ``budget_us``: the tick's budget (None:
    none). Timings are None for a skipped case (``note`` says why).
    """

    robot: str
    law: str
    solver: str | None
    obstacles: int
    points: bool
    ticks: int = 0
    p50_us: float | None = None
    p99_us: float | None = None
    p999_us: float | None = None
    max_us: float | None = None
    cpu_p50_us: float | None = None
    cpu_p99_us: float | None = None
    cpu_p999_us: float | None = None
    cpu_max_us: float | None = None
    mean_us: float | None = None
    solve_mean_us: float | None = None
    kin_mean_us: float | None = None
    dist_mean_us: float | None = None
    law_mean_us: float | None = None
    sup_mean_us: float | None = None
    pairs_mean: float | None = None
    failures: int = 0
    fallbacks: int = 0
    fallbacks_time: int = 0
    stops: int = 0
    min_dist_mm: float | None = None
    mink_ratio_p50: float | None = None
    mink_ratio_p99: float | None = None
    mink_ratio_cpu_p99: float | None = None
    mink_daqp_ratio_p99: float | None = None
    gc_on: bool = False
    budget_us: float | None = None
    note: str = ""


def make_controller(
    name: str,
    robot: RobotModel,
    params: ControlParams,
    solver: str | None,
    scene: Scene,
    mode: Mode,
    budget_us: float | None = DEFAULT_BUDGET_US,
) -> tuple[Controller, str | None]:
    """The controller for one case, mink's MuJoCo model sized to the scene up front (no
    rebuild mid-run: a rebuild inside a timed tick would be a one-off of a few ms), the law
    given ``budget_us`` per tick (None: no budget).

    Returns:
        The controller, and why the case cannot run at all (None when it can).
    """
    law_name = "mink" if name in MINK_ROWS else name
    config = ControllerConfig(mode=mode, law=law_name, solver=solver, params=params)
    budget_s = None if budget_us is None else budget_us * 1e-6
    controller = Controller(robot, config, dt_s=DT_S, budget_s=budget_s)
    if name not in MINK_ROWS:
        return controller, None
    from controller.laws.mink_law import MinkLaw

    law = MinkLaw(
        robot, params, solver=config.solver, n_obstacles=scene.count, geometry=MINK_ROWS[name]
    )
    fallback = make_law("dls", robot, params)  # as Controller.prepare gives every QP law
    controller.submit(PreparedConfig(config, law, controller.supervisor, fallback))
    if config.solver == "proxqp":
        rows = law.collision_pairs + 4 * robot.nq
        if rows > PROXQP_MAX_ROWS:
            return (
                controller,
                f"skipped: mink hands proxqp {rows} rows (> {PROXQP_MAX_ROWS} aborts it)",
            )
    return controller, None


class _Loop:
    """The closed loop of one case: state, reference, scene and the controller."""

    def __init__(self, controller: Controller, scene: Scene, params: ControlParams) -> None:
        self.controller, self.scene, self.params = controller, scene, params
        self.robot = controller.robot
        self.reference = make_reference(self.robot)
        self.q = self.robot.q_home_rad.copy()
        self.i = 0
        self.profiler: cProfile.Profile | None = None

    def tick(self, phases: np.ndarray) -> tuple[TickOutput, float]:
        """One tick; fills ``phases`` (5,): kinematics, distances, law, supervisor wall µs and
        the thread's CPU µs over the call.

        Returns:
            The tick's output and the number of pairs with d < r0.
        """
        t = self.i * DT_S
        obs = self.scene.at(t)
        inp = TickInput(t, self.q, self.reference.sample(t), obs)
        if self.profiler is not None:
            self.profiler.enable()
        c0 = time.thread_time_ns()
        out = self.controller.tick(inp)
        c1 = time.thread_time_ns()
        if self.profiler is not None:
            self.profiler.disable()
        tt = out.timings
        phases[:] = (
            tt.kinematics_us,
            tt.distances_us,
            tt.law_us,
            tt.supervisor_us,
            (c1 - c0) * 1e-3,
        )
        self.q = self.q + out.command.dq * DT_S
        self.i += 1
        d = out.distances
        pairs = 0.0 if d is None else float(np.count_nonzero(d.dist_m < self.params.r0_m))
        return out, pairs


def run_case(
    robot: RobotModel,
    law_name: str,
    solver: str | None,
    scene: Scene,
    params: ControlParams,
    mode: Mode,
    *,
    ticks: int,
    warmup: int,
    budget_s: float,
    gc_on: bool = False,
    tick_budget_us: float | None = DEFAULT_BUDGET_US,
) -> CaseResult:
    """Warm up, then time up to ``ticks`` ticks, fewer when they would exceed ``budget_s``
    (the case's wall time; ``tick_budget_us`` is each tick's budget until its command's
    proposal is ready, None: none).

    The warm-up stops early after a fifth of the budget; the timed ticks stop once the
    budget is spent and ``MIN_TICKS`` were timed, or at three budgets whatever the count.
    The garbage collector is off during the timed ticks unless ``gc_on`` (module docstring).
    """
    controller, reason = make_controller(
        law_name, robot, params, solver, scene, mode, tick_budget_us
    )
    if reason is not None:
        return CaseResult(
            robot.name,
            law_name,
            solver,
            scene.count,
            scene.points,
            budget_us=tick_budget_us,
            note=reason,
        )
    loop = _Loop(controller, scene, params)
    stamps = np.zeros(5)
    gc.collect()
    start = time.perf_counter()
    # Each warm-up tick's output lives until the next tick has run, as in the timed loop:
    # a tick then allocates its point cloud's (K, M) arrays while the previous tick's are
    # alive, so the warm-up touches both sets of pages (else the second timed tick faulted
    # 2.4 MB in, ~1.2 ms at 10,000 points).
    out = None
    for _ in range(warmup):
        out = loop.tick(stamps)
        if time.perf_counter() - start > WARMUP_SHARE * budget_s:
            break
    with _collector_out(gc_on):
        # The full collection before the timed ticks walks the whole heap and leaves the
        # caches cold (the first tick after it measured 2-6 times the next ones' kinematics):
        # a start-up cost the service pays once, not a tick's.
        for _ in range(SETTLE_TICKS):
            out = loop.tick(stamps)
        del out
        result = _timed(loop, stamps, law_name, solver, scene, ticks, budget_s, start, gc_on)
    return replace(result, budget_us=tick_budget_us)


@contextmanager
def _collector_out(gc_on: bool) -> Iterator[None]:
    """Collect and freeze what exists, disable the GC; re-enable and unfreeze on exit.

    A no-op when ``gc_on``.
    """
    if gc_on:
        yield
        return
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def _timed(
    loop: _Loop,
    stamps: np.ndarray,
    law_name: str,
    solver: str | None,
    scene: Scene,
    ticks: int,
    budget_s: float,
    start: float,
    gc_on: bool,
) -> CaseResult:
    """The timed ticks of :func:`run_case` and their statistics."""
    robot = loop.robot
    phases = np.zeros((ticks, 4))
    cpu = np.zeros(ticks)
    solve = np.zeros(ticks)
    pairs = np.zeros(ticks)
    failures = stops = fallbacks = fallbacks_time = 0
    min_dist = np.inf
    n = 0
    while n < ticks:
        out, pairs[n] = loop.tick(stamps)
        phases[n] = stamps[:4]
        cpu[n] = stamps[4]
        solve[n] = out.timings.solve_us
        failures += out.law_output.status is not LawStatus.OK
        if out.fallback:
            fallbacks += 1
            fallbacks_time += _for_time(out.fallback)
        stops += out.command.stopping
        min_dist = min(min_dist, out.min_dist_m)
        n += 1
        if not gc_on and n % GC_EVERY == 0:
            gc.collect(0)  # between two ticks, outside the timed block
        elapsed = time.perf_counter() - start
        if (elapsed > budget_s and n >= MIN_TICKS) or elapsed > 3.0 * budget_s:
            break
    phases, cpu, solve, pairs = phases[:n], cpu[:n], solve[:n], pairs[:n]
    total = phases.sum(axis=1)
    return CaseResult(
        robot=robot.name,
        law=law_name,
        solver=solver,
        obstacles=scene.count,
        points=scene.points,
        ticks=n,
        p50_us=float(np.percentile(total, 50)),
        p99_us=float(np.percentile(total, 99)),
        p999_us=float(np.percentile(total, 99.9)),
        max_us=float(total.max()),
        cpu_p50_us=float(np.percentile(cpu, 50)),
        cpu_p99_us=float(np.percentile(cpu, 99)),
        cpu_p999_us=float(np.percentile(cpu, 99.9)),
        cpu_max_us=float(cpu.max()),
        mean_us=float(total.mean()),
        solve_mean_us=float(solve.mean()),
        kin_mean_us=float(phases[:, 0].mean()),
        dist_mean_us=float(phases[:, 1].mean()),
        law_mean_us=float(phases[:, 2].mean()),
        sup_mean_us=float(phases[:, 3].mean()),
        pairs_mean=float(pairs.mean()),
        failures=failures,
        fallbacks=fallbacks,
        fallbacks_time=fallbacks_time,
        stops=stops,
        min_dist_mm=min_dist * 1e3,
        gc_on=gc_on,
    )


def _for_time(fallback: str) -> bool:
    """A fallback caused by the budget: a solve stopped by its time limit (or with no time
    left to start), or a law that returned past the budget (``TickOutput.fallback``)."""
    return "time_limit_reached" in fallback or "past the budget" in fallback


def _div(minks: list[CaseResult], den: CaseResult, key: str) -> float | None:
    """The faster (smallest ``key``) of the mink rows ``minks``, over ``den``'s ``key``.

    A mink row whose commands came from the DLS fallback on more than half of its ticks
    measures the fallback, not mink: it is left out (None when no row is left)."""
    values = [
        getattr(m, key) for m in minks if getattr(m, key) is not None and 2 * m.fallbacks <= m.ticks
    ]
    if not values or getattr(den, key) is None:
        return None
    return min(values) / getattr(den, key)


def with_ratios(group: list[CaseResult]) -> list[CaseResult]:
    """Add mink / ours ratios to our rows (same solver; and against mink's default daqp).

    Each ratio takes the faster of the mink rows (``mink``, ``mink-links``) in its own
    column: the peer is given its best geometry for every statistic.
    """
    minks: dict[str | None, list[CaseResult]] = {}
    for r in group:
        if r.law in MINK_ROWS:
            minks.setdefault(r.solver, []).append(r)
    out = []
    for r in group:
        if r.law in MINK_ROWS:
            out.append(r)
            continue
        same = minks.get(r.solver if r.solver is not None else MINK_DEFAULT_SOLVER, [])
        default = minks.get(MINK_DEFAULT_SOLVER, [])
        out.append(
            replace(
                r,
                mink_ratio_p50=_div(same, r, "p50_us"),
                mink_ratio_p99=_div(same, r, "p99_us"),
                mink_ratio_cpu_p99=_div(same, r, "cpu_p99_us"),
                mink_daqp_ratio_p99=_div(default, r, "p99_us"),
            )
        )
    return out


# --------------------------------------------------------------------------- output

_COLUMNS: tuple[tuple[str, str, int, str], ...] = (
    # (header, CaseResult field, width, format)
    ("law", "law", 10, "{}"),
    ("solver", "solver", 6, "{}"),
    ("ticks", "ticks", 5, "{}"),
    ("p50", "p50_us", 6, "{:.0f}"),
    ("p99", "p99_us", 6, "{:.0f}"),
    ("p99.9", "p999_us", 6, "{:.0f}"),
    ("max", "max_us", 6, "{:.0f}"),
    ("cpu50", "cpu_p50_us", 6, "{:.0f}"),
    ("cpu99", "cpu_p99_us", 6, "{:.0f}"),
    ("cpu99.9", "cpu_p999_us", 7, "{:.0f}"),
    ("kin", "kin_mean_us", 5, "{:.0f}"),
    ("dist", "dist_mean_us", 6, "{:.0f}"),
    ("law_t", "law_mean_us", 7, "{:.0f}"),
    ("solve", "solve_mean_us", 7, "{:.0f}"),
    ("sup", "sup_mean_us", 4, "{:.0f}"),
    ("pairs", "pairs_mean", 6, "{:.0f}"),
    ("fail", "failures", 4, "{}"),
    ("fb", "fallbacks", 4, "{}"),
    ("fbt", "fallbacks_time", 4, "{}"),
    ("stop", "stops", 4, "{}"),
    ("dmin", "min_dist_mm", 5, "{:.0f}"),
    ("mk50", "mink_ratio_p50", 5, "{:.1f}"),
    ("mk99", "mink_ratio_p99", 5, "{:.1f}"),
    ("mkc99", "mink_ratio_cpu_p99", 5, "{:.1f}"),
    ("mkd99", "mink_daqp_ratio_p99", 5, "{:.1f}"),
)


def format_group(group: list[CaseResult]) -> str:
    """A Markdown-style table of one robot × scene group."""
    r0 = group[0]
    kind = "points (radius 0)" if r0.points else ("sphere" if r0.obstacles == 1 else "spheres")
    lines = [f"\n## {r0.robot}, {r0.obstacles} {kind}"]
    lines.append(" ".join(f"{head:>{w}}" for head, _, w, _ in _COLUMNS))
    for r in group:
        cells = []
        for _, key, w, fmt in _COLUMNS:
            v = getattr(r, key)
            text = "-" if v is None else (v if isinstance(v, str) else fmt.format(v))
            cells.append(f"{text:>{w}}")
        line = " ".join(cells)
        if r.note:
            line = " ".join(cells[:3]) + "  " + r.note
        lines.append(line)
    return "\n".join(lines)


LEGEND = """\
Times in µs. p50/p99/p99.9/max: wall time of the whole tick (kinematics + distances + law +
supervisor); cpu50/cpu99/cpu99.9: the thread's CPU time over the same block (preemption by
other processes left out). kin, dist, law_t, sup: mean wall time of each phase; solve: mean
LawOutput.solve_time_s (for mink the whole solve_ik call). pairs: mean (region, obstacle) pairs
with d < r0. fail: ticks whose command's proposal reported a failure (the DLS fallback's
too); fb: ticks whose command came from the DLS fallback (the law failed, or ran past its
budget), fbt: those of them for time (a solve stopped by its time limit, or the law past the
budget); stop: ticks the supervisor turned into a stop; dmin: least surface distance over the
run, mm. Ratios mink / ours, same solver (daqp for
dls), each against the faster of the rows mink and mink-links in that statistic: mk50 wall p50,
mk99 wall p99, mkc99 CPU p99; mkd99: mink with daqp (its default) / ours, wall p99; a mink
row that fell back to DLS on more than half its ticks is left out ("-" when none is left).
mink: on veer's safety regions; mink-links: one capsule per URDF link (as mink's examples)."""


# --------------------------------------------------------------------------- main


def _csv(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def _ints(text: str) -> list[int]:
    return [int(x) for x in _csv(text)] if text.strip() else []


def _check(kind: str, values: list[str], valid: tuple[str, ...]) -> list[str]:
    bad = [v for v in values if v not in valid]
    if bad:
        raise SystemExit(f"--{kind}: unknown {bad}; valid: {', '.join(valid)}")
    return values


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, help="write the rows to this JSON file")
    p.add_argument("--ticks", type=int, default=None, help="timed ticks per case (default 2000)")
    p.add_argument("--warmup", type=int, default=200, help="untimed ticks first (default 200)")
    p.add_argument("--quick", action="store_true", help="300 timed ticks per case")
    p.add_argument("--robots", default=None, help="comma list (default ur5,iiwa14)")
    p.add_argument("--laws", default=",".join(DEFAULT_LAWS), help="comma list")
    p.add_argument("--solvers", default=None, help="comma list (default osqp,proxqp,daqp)")
    p.add_argument("--obstacles", default=None, help="sphere counts (default 1,4,16,64)")
    p.add_argument("--points", default=None, help="point-cloud sizes (default 1000,10000)")
    p.add_argument("--mode", default="full", choices=MODES)
    p.add_argument(
        "--case-budget-s",
        type=float,
        default=4.0,
        help="wall time cap per case, s (slow cases time fewer ticks; default 4)",
    )
    p.add_argument(
        "--budget-us",
        type=float,
        default=DEFAULT_BUDGET_US,
        help=(
            "each tick's budget until its command's proposal is ready, µs, from the tick's "
            "start; what is left of it, less the DLS fallback's recent time, is the solvers' "
            "time limit (default "
            f"{DEFAULT_BUDGET_US:g}: the service's half period at 1 kHz; 0: none)"
        ),
    )
    p.add_argument(
        "--gc-on",
        action="store_true",
        help="leave the garbage collector on during the timed ticks (default: off, frozen)",
    )
    p.add_argument("--profile", metavar="LAW", help="cProfile one case of this law instead")
    p.add_argument("--top", type=int, default=15, help="functions listed by --profile")
    p.add_argument(
        "--profile-cpu",
        action="store_true",
        help="--profile on the thread's CPU clock (default wall; CPU is fairer under load)",
    )
    return p.parse_args(argv)


def tick_budget_us(args: argparse.Namespace) -> float | None:
    """The law's budget per tick from ``--budget-us``, µs (None for 0: no budget).

    Raises:
        SystemExit: A negative budget.
    """
    if args.budget_us < 0.0:
        raise SystemExit(f"--budget-us: {args.budget_us:g}; valid: 0 (none) or a time > 0 µs")
    return args.budget_us if args.budget_us > 0.0 else None


def _budget_text(budget_us: float | None) -> str:
    return "none" if budget_us is None else f"{budget_us:g} µs"


def profile(args: argparse.Namespace, params: ControlParams) -> None:
    """cProfile the timed block of one case and print the top functions by tottime."""
    robot_name = _csv(args.robots)[0] if args.robots else "iiwa14"
    law_name = _check("profile", [args.profile], BENCH_LAWS)[0]
    solver = None
    if law_name != "dls":
        solver = _csv(args.solvers)[0] if args.solvers else "daqp"
    if args.points:
        count, points = _ints(args.points)[0], True
    else:
        count, points = (_ints(args.obstacles)[0] if args.obstacles else 4), False
    ticks = args.ticks or (300 if args.quick else 2000)
    robot = load_robot(robot_name)
    scene = make_scene(robot, make_sweep(robot, params), count, points)
    budget_us = tick_budget_us(args)
    controller, reason = make_controller(
        law_name, robot, params, solver, scene, args.mode, budget_us
    )
    if reason is not None:
        raise SystemExit(reason)
    loop = _Loop(controller, scene, params)
    stamps = np.zeros(5)
    for _ in range(args.warmup):
        loop.tick(stamps)
    phases = np.zeros((ticks, 4))
    solve = np.zeros(ticks)
    cpu = np.zeros(ticks)
    # The CPU clock leaves out time the process is descheduled (a loaded machine charges
    # it to whatever function was running), at a higher cost per profiler event.
    prof = cProfile.Profile(time.thread_time_ns, 1e-9) if args.profile_cpu else cProfile.Profile()
    profiled = np.zeros(ticks)
    fallbacks = [0, 0]  # unprofiled, profiled
    with _collector_out(args.gc_on):
        for i in range(ticks):
            out = loop.tick(stamps)[0]
            phases[i] = stamps[:4]
            cpu[i] = stamps[4]
            solve[i] = out.timings.solve_us
            fallbacks[0] += bool(out.fallback)
        loop.profiler = prof  # on for the timed block only
        for i in range(ticks):
            out = loop.tick(stamps)[0]
            profiled[i] = out.timings.total_us
            fallbacks[1] += bool(out.fallback)
    kin, dist, law_t, sup = phases.mean(axis=0)
    print(
        f"# profile: {robot_name} / {law_name} / {solver or '-'} / {scene.label}, mode "
        f"{args.mode}, {args.warmup} warm-up ticks, GC {'on' if args.gc_on else 'off'}, "
        f"profiler clock {'thread CPU' if args.profile_cpu else 'wall'}\n"
        f"# {ticks} ticks unprofiled: p50 {np.median(phases.sum(axis=1)):.0f} µs (CPU "
        f"{np.median(cpu):.0f} µs); mean wall µs: "
        f"kinematics {kin:.1f}, distances {dist:.1f}, law {law_t:.1f} (of which solve "
        f"{solve.mean():.1f}), supervisor {sup:.1f}\n"
        f"# then {ticks} ticks under cProfile: p50 {np.median(profiled):.0f} µs (the profiler "
        "inflates cheap Python calls)\n"
        f"# law budget {_budget_text(budget_us)}: DLS fallbacks {fallbacks[0]} unprofiled, "
        f"{fallbacks[1]} profiled (--budget-us 0 profiles the law alone)"
    )
    print(format_profile(pstats.Stats(prof), ticks, args.top))


def _short_path(filename: str) -> str:
    """A file name relative to the repository or to site-packages (no machine paths)."""
    path = Path(filename)
    for root in (REPO_ROOT, *(p for p in path.parents if p.name == "site-packages")):
        if path.is_relative_to(root):
            return str(path.relative_to(root))
    return filename  # built-ins: "~" or "<...>"


def format_profile(stats: pstats.Stats, ticks: int, top: int) -> str:
    """The ``top`` functions by own time, per tick in µs, with the share of all profiled time."""
    rows = []
    total = 0.0
    for (filename, line, name), (_, ncalls, tottime, cumtime, _) in stats.stats.items():
        total += tottime
        where = name if filename == "~" else f"{_short_path(filename)}:{line}({name})"
        rows.append((tottime, cumtime, ncalls, where))
    rows.sort(reverse=True)
    scale = 1e6 / ticks
    lines = [
        f"{'calls/tick':>10} {'own µs/tick':>11} {'own %':>6} {'cum µs/tick':>11}  function",
    ]
    for tottime, cumtime, ncalls, where in rows[:top]:
        lines.append(
            f"{ncalls / ticks:>10.1f} {tottime * scale:>11.1f} {100 * tottime / total:>6.1f} "
            f"{cumtime * scale:>11.1f}  {where}"
        )
    lines.append(f"# profiled total {total * scale:.0f} µs/tick over {len(rows)} functions")
    return "\n".join(lines)


def _rounded(row: dict) -> dict:
    """Floats rounded to 3 decimals (µs to 1 ns, ratios to 0.001)."""
    return {k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    # qpsolvers warns (once) that mink's dense matrices are converted for OSQP: the cost of
    # that conversion is part of mink/osqp's tick, the message is noise.
    warnings.filterwarnings("ignore", message="Converted matrix")
    # As the controller node does: large freed blocks stay in the heap (controller.realtime).
    heap_kept = keep_heap()
    params = ControlParams()
    if args.profile:
        profile(args, params)
        return
    robots = _csv(args.robots) if args.robots else list(DEFAULT_ROBOTS)
    laws = _check("laws", _csv(args.laws), BENCH_LAWS)
    installed = available_solvers()
    solvers = _check("solvers", _csv(args.solvers or ",".join(DEFAULT_SOLVERS)), installed)
    spheres = _ints(args.obstacles) if args.obstacles is not None else list(DEFAULT_OBSTACLES)
    clouds = _ints(args.points) if args.points is not None else list(DEFAULT_POINTS)
    ticks = args.ticks or (300 if args.quick else 2000)
    warmup = args.warmup
    mink_solvers = list(dict.fromkeys([MINK_DEFAULT_SOLVER, *solvers]))
    budget_us = tick_budget_us(args)

    print(
        f"# tick_latency: python {platform.python_version()}, numpy {np.__version__}, "
        f"{platform.machine()}, dt {DT_S * 1e3:g} ms, mode {args.mode}, {ticks} ticks "
        f"after {warmup} warm-up per case (budget {args.case_budget_s:g} s per case), GC "
        f"{'on' if args.gc_on else f'off in the timed ticks (gen-0 every {GC_EVERY})'}, "
        f"heap kept {heap_kept}, law budget per tick {_budget_text(budget_us)}"
    )
    print(LEGEND)
    rows: list[CaseResult] = []
    started = time.perf_counter()
    for robot_name in robots:
        robot = load_robot(robot_name)
        sweep = make_sweep(robot, params)
        scenes = [make_scene(robot, sweep, m, False) for m in spheres]
        scenes += [make_scene(robot, sweep, m, True) for m in clouds]
        for scene in scenes:
            cases: list[tuple[str, str | None]] = []
            for law_name in laws:
                if law_name == "dls":
                    cases.append(("dls", None))
                elif law_name in MINK_ROWS:
                    cases += [(law_name, s) for s in mink_solvers]
                else:
                    cases += [(law_name, s) for s in solvers]
            group = [
                run_case(
                    robot,
                    law_name,
                    solver,
                    scene,
                    params,
                    args.mode,
                    ticks=ticks,
                    warmup=warmup,
                    budget_s=args.case_budget_s,
                    gc_on=args.gc_on,
                    tick_budget_us=budget_us,
                )
                for law_name, solver in cases
            ]
            group = with_ratios(group)
            rows += group
            print(format_group(group), flush=True)
    print(f"\n# total wall time {time.perf_counter() - started:.0f} s")
    if args.json:
        data = [_rounded(asdict(r)) for r in rows]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(data, indent=1) + "\n")
        print(f"# wrote {len(rows)} rows to {args.json}")


if __name__ == "__main__":
    main()
