"""One browser tab's controls: the GUI elements and gizmos of one viser client.

Every client gets its own panel (built by the app's update thread once the client is
connected and, with a token, unlocked), so a client that has not given the token never
gets a control. The callbacks here only put requests on queues (:class:`web.app.WebApp`
consumes them); they never touch shared state. A callback fired by a programmatic value
change (``event.client is None``) is ignored: only a person's change is a request.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

LAW_LABELS: dict[str, str] = {"DLS": "dls", "QP": "qp", "HQP": "hqp", "mink": "mink"}
"""Law dropdown label -> law name on the wire."""
MODE_LABELS: dict[str, str] = {"Full": "full", "Reduced": "reduced"}
"""Mode button label -> mode name on the wire."""
NO_SCENARIO = "(none)"

K_E_RANGE = (0.0, 50.0, 0.5)
"""k_e slider min, max, step (1/s)."""
R0_RANGE = (0.05, 0.5, 0.01)
"""Influence radius slider min, max, step (m)."""
OBSTACLE_RADIUS_RANGE = (0.01, 0.3, 0.01)
"""Obstacle radius slider min, max, step (m)."""
PLOT_ASPECT = 1.6

Request = Callable[[str, Any], None]
"""``request(kind, payload)``: what a callback calls to ask the app for something."""


def _person(event: viser.GuiEvent) -> bool:
    """Whether a GUI event came from a person (not from a programmatic value change)."""
    return event.client is not None


@dataclass
class Panel:
    """The handles of one client's controls.

    Attributes:
        client: The viser client.
        handles: Control label -> GUI handle (``"Mode"``, ``"Law"``, ``"k_e"``, ...).
        obstacle_gizmo, goal_gizmo: This client's transform controls.
        status, banner, error, compare: Text elements.
        dq_plot, dist_plot: uPlot handles.
    """

    client: viser.ClientHandle
    handles: dict[str, Any] = field(default_factory=dict)
    obstacle_gizmo: Any = None
    goal_gizmo: Any = None
    status: Any = None
    banner: Any = None
    error: Any = None
    info: Any = None
    compare: Any = None
    dq_plot: Any = None
    dist_plot: Any = None
    shown: dict[str, Any] = field(default_factory=dict)

    def set_text(self, name: str, handle: Any, content: str) -> None:
        """Set a markdown/html element's content when it changed (saves websocket traffic)."""
        if self.shown.get(name) != content:
            handle.content = content
            self.shown[name] = content


def build_gate(client: viser.ClientHandle, on_unlock: Request) -> list[Any]:
    """The token prompt shown before any control: a text field "Token" and "Unlock"."""
    note = client.gui.add_markdown("**Access token required** to show the controls.")
    text = client.gui.add_text("Token", initial_value="")
    button = client.gui.add_button("Unlock")

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            on_unlock("unlock", text.value)

    return [note, text, button]


def build_panel(
    client: viser.ClientHandle,
    request: Request,
    *,
    solvers: tuple[str, ...],
    scenarios: tuple[str, ...],
    n_joints: int,
    obstacle_position: np.ndarray,
    obstacle_radius_m: float,
    goal_position: np.ndarray,
    publish_obstacle: bool = True,
) -> Panel:
    """Build every control of one client.

    Args:
        client: The viser client.
        request: Called as ``request(kind, payload)`` by the callbacks (kinds: ``"config"``
            with a dict of changes, ``"scenario"``, ``"start"``, ``"pause"``, ``"reset"``,
            ``"goal"`` with a (3,) position in m, ``"obstacle"`` with a (3,) position in m,
            ``"obstacle_radius"`` in m, ``"publish"`` with a bool, ``"download"``).
        solvers: Installed QP solvers for the "Solver" dropdown.
        scenarios: Shipped scenarios of this robot for the "Scenario" dropdown.
        n_joints: Number of joints (plot series).
        obstacle_position: Initial web obstacle centre, (3,) m, base frame.
        obstacle_radius_m: Initial web obstacle radius, m.
        goal_position: Initial goal marker position, (3,) m, base frame.
        publish_obstacle: Initial state of the "Publish obstacle" checkbox.
    """
    gui = client.gui
    p = Panel(client)
    p.banner = gui.add_html("", visible=False)
    p.error = gui.add_markdown("")
    p.info = gui.add_markdown("")

    with gui.add_folder("Control"):
        mode = gui.add_button_group("Mode", tuple(MODE_LABELS))
        law = gui.add_dropdown("Law", tuple(LAW_LABELS), initial_value="DLS")
        solver_options = solvers or ("(none installed)",)
        solver = gui.add_dropdown("Solver", solver_options, disabled=True)
        k_e = gui.add_slider("k_e", *K_E_RANGE, initial_value=5.0)
        r0 = gui.add_slider("Influence radius", *R0_RANGE, initial_value=0.15)
        scenario = gui.add_dropdown("Scenario", (NO_SCENARIO, *scenarios))
        start = gui.add_button("Start", color="green")
        pause = gui.add_button("Pause")
        reset = gui.add_button("Reset", color="red")
    p.handles.update(
        {
            "Mode": mode,
            "Law": law,
            "Solver": solver,
            "k_e": k_e,
            "Influence radius": r0,
            "Scenario": scenario,
            "Start": start,
            "Pause": pause,
            "Reset": reset,
        }
    )

    @mode.on_click
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("config", {"mode": MODE_LABELS[event.target.value]})

    @law.on_update
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("config", {"law": LAW_LABELS[law.value]})

    @solver.on_update
    def _(event: viser.GuiEvent) -> None:
        if _person(event) and solver.value in solvers:
            request("config", {"solver": solver.value})

    @k_e.on_update
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("config", {"k_e": float(k_e.value)})

    @r0.on_update
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("config", {"r0_m": float(r0.value)})

    @scenario.on_update
    def _(event: viser.GuiEvent) -> None:
        if _person(event) and scenario.value != NO_SCENARIO:
            request("scenario", scenario.value)

    start.on_click(lambda event: _person(event) and request("start", None))
    pause.on_click(lambda event: _person(event) and request("pause", None))

    @reset.on_click
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("reset", None if scenario.value == NO_SCENARIO else scenario.value)

    with gui.add_folder("Status"):
        p.status = gui.add_markdown("*waiting for telemetry*")
        xs = np.zeros(2)
        dq_series: list[viser.uplot.Series] = [{"label": "t (s)"}]
        dq_series += [{"label": f"dq{i + 1}", "stroke": _joint_colour(i)} for i in range(n_joints)]
        dq_series += [
            {"label": "+limit", "stroke": "black", "dash": [4, 4]},
            {"label": "-limit", "stroke": "black", "dash": [4, 4]},
        ]
        p.dq_plot = gui.add_uplot(
            tuple([xs] * len(dq_series)),
            tuple(dq_series),
            title="Joint velocities (rad/s)",
            aspect=PLOT_ASPECT,
            scales={"x": {"time": False}},
        )
        dist_series: list[viser.uplot.Series] = [
            {"label": "t (s)"},
            {"label": "min distance", "stroke": "blue", "width": 2},
            {"label": "d_s", "stroke": "red", "dash": [4, 4]},
            {"label": "r0", "stroke": "orange", "dash": [4, 4]},
        ]
        p.dist_plot = gui.add_uplot(
            tuple([xs] * len(dist_series)),
            tuple(dist_series),
            title="Minimum distance (m)",
            aspect=PLOT_ASPECT,
            scales={"x": {"time": False}},
            bands=({"series": (2, 0), "fill": "rgba(255,0,0,0.12)"},),
        )

    with gui.add_folder("Interaction"):
        radius = gui.add_slider(
            "Obstacle radius", *OBSTACLE_RADIUS_RANGE, initial_value=obstacle_radius_m
        )
        publish = gui.add_checkbox("Publish obstacle", initial_value=publish_obstacle)
        go = gui.add_button("Go")
    p.handles.update({"Obstacle radius": radius, "Publish obstacle": publish, "Go": go})

    @publish.on_update
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("publish", bool(publish.value))

    @radius.on_update
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("obstacle_radius", float(radius.value))

    with gui.add_folder("Compare"):
        p.compare = gui.add_markdown("*No runs yet: press Start.*")
        download = gui.add_button("Download CSV")
    p.handles["Download CSV"] = download
    download.on_click(lambda event: _person(event) and request("download", None))

    p.obstacle_gizmo = client.scene.add_transform_controls(
        "/interact/obstacle",
        scale=0.25,
        disable_rotations=True,
        position=tuple(obstacle_position),
    )
    p.goal_gizmo = client.scene.add_transform_controls(
        "/interact/goal", scale=0.15, disable_rotations=True, position=tuple(goal_position)
    )
    client.scene.add_icosphere("/interact/goal/marker", radius=0.02, color=(30, 90, 230))

    @p.obstacle_gizmo.on_update
    def _(event: Any) -> None:
        request("obstacle", np.array(event.target.position, dtype=float))

    @go.on_click
    def _(event: viser.GuiEvent) -> None:
        if _person(event):
            request("goal", np.array(p.goal_gizmo.position, dtype=float))

    return p


def _joint_colour(i: int) -> str:
    palette = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")
    return palette[i % len(palette)]
