"""PNG figures of a run, like the paper's (joint space, Cartesian path, distance)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controller.sim.run import RunResult


def plot_joints(result: RunResult, path: Path) -> None:
    """Joint angles (deg) and velocities (rad/s) over time, with the speed limits."""
    fig, (ax_q, ax_dq) = plt.subplots(1, 2, figsize=(12, 4.2))
    t = result.t_s
    for i in range(result.q_rad.shape[1]):
        ax_q.plot(t, np.degrees(result.q_rad[:, i]), label=f"q{i + 1}")
        ax_dq.plot(t, result.dq_rad_s[:, i], label=f"dq{i + 1}")
    ax_q.set(xlabel="t [s]", ylabel="joint angle [deg]", title="Joint rotations")
    ax_dq.set(xlabel="t [s]", ylabel="joint velocity [rad/s]", title="Joint velocities")
    for ax in (ax_q, ax_dq):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.suptitle(_title(result))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_cartesian(result: RunResult, path: Path) -> None:
    """Tool x, y, z against the obstacle-free reference, with the obstacles."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    t = result.t_s
    for c, ax in enumerate(axes):
        ax.plot(t, result.ref_m[:, c], "k--", label="obstacle-free reference")
        ax.plot(t, result.ee_m[:, c], "r", label="tool")
        for k, oid in enumerate(result.obstacle_ids):
            ax.plot(t, result.obstacles[:, k, c], ":", label=oid, alpha=0.8)
        ax.set(xlabel="t [s]", ylabel=f"{'xyz'[c]} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(_title(result) + " — Cartesian path")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_distance(result: RunResult, path: Path) -> None:
    """Smallest region–obstacle distance over time with the safety band."""
    fig, ax = plt.subplots(figsize=(7, 4))
    d = np.where(np.isfinite(result.min_dist_m), result.min_dist_m, np.nan)
    p = result.scenario.params
    ax.axhspan(0.0, p.d_safe_m, color="orange", alpha=0.35, label=f"safety d_s = {p.d_safe_m} m")
    ax.axhline(p.r0_m, color="grey", ls="--", lw=0.8, label=f"influence r0 = {p.r0_m} m")
    ax.plot(result.t_s, d, "b", label="min distance")
    ax.set(
        xlabel="t [s]",
        ylabel="distance [m]",
        ylim=(0.0, max(0.5, np.nanmax(d) if np.any(np.isfinite(d)) else 0.5)),
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(_title(result) + " — robot–obstacle distance")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(result: RunResult, out_dir: Path) -> list[Path]:
    """Write ``joints.png``, ``cartesian.png`` and ``distance.png`` into ``out_dir``."""
    paths = [out_dir / "joints.png", out_dir / "cartesian.png", out_dir / "distance.png"]
    plot_joints(result, paths[0])
    plot_cartesian(result, paths[1])
    plot_distance(result, paths[2])
    return paths


def plot_laws_side_by_side(results: Sequence[RunResult], path: Path) -> None:
    """One scenario under several laws: distance, tool error and joint speed, one column each."""
    fig, axes = plt.subplots(3, len(results), figsize=(4.2 * len(results), 8), squeeze=False)
    for col, res in enumerate(results):
        p = res.scenario.params
        d = np.where(np.isfinite(res.min_dist_m), res.min_dist_m, np.nan)
        ax = axes[0, col]
        ax.axhspan(0.0, p.d_safe_m, color="orange", alpha=0.35)
        ax.plot(res.t_s, d, "b")
        ax.set(
            title=f"{res.law}" + (f" / {res.solver}" if res.solver else ""), ylabel="min dist [m]"
        )
        ax = axes[1, col]
        ax.plot(res.t_s, np.linalg.norm(res.ee_m - res.ref_m, axis=1) * 1e3, "r")
        ax.set(ylabel="tool error [mm]")
        ax = axes[2, col]
        ax.plot(res.t_s, res.dq_rad_s)
        ax.set(ylabel="dq [rad/s]", xlabel="t [s]")
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
    fig.suptitle(results[0].scenario.name if results else "")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _title(result: RunResult) -> str:
    solver = f"/{result.solver}" if result.solver else ""
    return (
        f"{result.scenario.name}: {result.robot_name} {result.scenario.mode} {result.law}{solver}"
    )
