"""Figure of an off-line plan like the paper's Fig. 4: APF path (black), Bézier (red)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from controller.planning.apf import StaticObstacle
from controller.planning.reference import Plan


def _sphere(center: np.ndarray, radius: float, n: int = 24) -> tuple[np.ndarray, ...]:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2))
    return (
        center[0] + radius * np.cos(u) * np.sin(v),
        center[1] + radius * np.sin(u) * np.sin(v),
        center[2] + radius * np.cos(v),
    )


def plot_plan(
    plan: Plan,
    obstacles: Sequence[StaticObstacle],
    out_png: Path,
    title: str = "Off-line plan: potential field (black) and Bézier (red)",
) -> Path:
    """Write a PNG with a 3-D view and an XY top view of a plan.

    Shows the raw potential-field path (black), the smoothed curve (red, joints marked),
    each obstacle's influence sphere (and body, if it has a radius), start and goal.
    Rendered with the Agg backend (no display needed). Returns ``out_png``.
    """
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(11, 5), dpi=110)
    FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    raw = np.asarray(plan.raw_path)
    smooth = plan.curve.sample(200)
    joints = plan.curve.joints_m
    for ob in obstacles:
        c = np.asarray(ob.center_m)
        ax3.plot_wireframe(*_sphere(c, ob.influence_radius_m), color="tab:blue", alpha=0.15, lw=0.5)
        ax2.add_patch(Circle(c[:2], ob.influence_radius_m, color="tab:blue", alpha=0.15))
        ax2.add_patch(Circle(c[:2], ob.influence_radius_m, fill=False, color="tab:blue", lw=0.8))
        if ob.radius_m > 0:
            ax3.plot_surface(*_sphere(c, ob.radius_m, 16), color="tab:gray", alpha=0.5)
            ax2.add_patch(Circle(c[:2], ob.radius_m, color="tab:gray", alpha=0.6))
        ax3.scatter(*c, color="tab:blue", s=12)
        ax2.plot(c[0], c[1], "+", color="tab:blue")
    ax3.plot(*raw.T, color="black", lw=1.2, label="APF path")
    ax3.plot(*smooth.T, color="red", lw=1.8, label=f"Bézier ({plan.curve.n_pieces} pieces)")
    ax2.plot(raw[:, 0], raw[:, 1], color="black", lw=1.2, label="APF path")
    ax2.plot(smooth[:, 0], smooth[:, 1], color="red", lw=1.8, label="Bézier")
    if len(joints) > 2:
        ax2.plot(joints[1:-1, 0], joints[1:-1, 1], "o", color="red", ms=4, label="joints")
    for ax_pts, marker, label in ((raw[0], "o", "start S"), (raw[-1], "*", "goal G")):
        ax3.scatter(*ax_pts, color="green", marker=marker, s=50)
        ax2.plot(ax_pts[0], ax_pts[1], marker, color="green", ms=9, label=label)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    lo = np.minimum(raw.min(axis=0), smooth.min(axis=0))
    hi = np.maximum(raw.max(axis=0), smooth.max(axis=0))
    for ob in obstacles:
        lo = np.minimum(lo, np.asarray(ob.center_m) - ob.influence_radius_m)
        hi = np.maximum(hi, np.asarray(ob.center_m) + ob.influence_radius_m)
    mid, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 1e-3
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(mid[2] - half, mid[2] + half)
    ax3.legend(loc="upper left", fontsize=8)
    ax2.set_aspect("equal")
    ax2.set_xlim(mid[0] - half, mid[0] + half)
    ax2.set_ylim(mid[1] - half, mid[1] + half)
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("top view (XY)")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png)
    return out_png
