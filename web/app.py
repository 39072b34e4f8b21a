"""The veer web UI: a viser app that is a Zenoh client of the controller like any other node.

Threads (docs/architecture.md):

* viser's own threads run the GUI callbacks (:mod:`web.panel`). They only put requests on
  queues: Zenoh queries on :attr:`WebApp._requests`, everything else on
  :attr:`WebApp._events`.
* One Zenoh worker thread (:meth:`WebApp._work`) takes the requests in order and runs the
  queries (``config``, ``goal``, ``plan``, ``sim/control``, ``obstacles/<source>/control``);
  their results go back on the events queue. ``plan`` is asked at most each second while
  the page's plan is not the one the controller's telemetry names (``plan_seq``): one
  published before the page subscribed, or lost on the way, never comes again.
* One update thread (:meth:`WebApp._update`) owns the scene and every GUI element: at
  ``scene_hz`` (30 Hz) it takes the events, polls the subscribers (telemetry, joint state,
  plan, obstacles), redraws, publishes the page's own obstacle on ``obstacles/web`` and
  builds a fresh :attr:`WebApp.state` snapshot.

Test and debug hook: :meth:`WebApp.snapshot` returns that snapshot (a plain dict, never
mutated after it is published) and the queryable ``<prefix>/<name>/web/state`` answers it as
JSON, so a test in another process can read the page's scene state too. Its keys: ``robot``,
``q``, ``regions`` (name -> kind, colour, distance_m, position), ``closest_region``,
``influence``, ``obstacles`` (``source/id`` -> position, radius, velocity),
``web_obstacle``, ``config``, ``telemetry``, ``plan``, ``last_error``, ``last_info``,
``compare_rows``, ``compare_live``, ``clients``, ``unlocked``, ``controls`` (client id ->
control label -> value), ``counters``.
"""

from __future__ import annotations

import hmac
import html
import importlib.util
import json
import logging
import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
import viser
import yourdfpy
from viser.extras import ViserUrdf

from robots import load_robot
from robots.errors import VeerError
from transport.channels import FifoSubscriber, LatestSubscriber, query_plan
from transport.errors import KeyExprError
from transport.keys import Keys
from transport.messages import (
    GoalRequest,
    MessageError,
    Obstacle,
    Obstacles,
    Reply,
    decode_joint_state,
    decode_json_object,
    decode_obstacles,
    decode_plan,
    decode_reply,
    decode_telemetry,
    encode,
)
from transport.session import SessionConfig, is_loopback_endpoint, open_session
from web import compare, geometry
from web.panel import LAW_LABELS, NO_SCENARIO, Panel, build_gate, build_panel
from web.scenarios import ScenarioInfo, scenarios_for

log = logging.getLogger(__name__)

WEB_SOURCE = "web"
"""Obstacle source name of the page's draggable obstacle."""
SOLVER_MODULES: dict[str, str] = {"daqp": "daqp", "proxqp": "proxsuite", "osqp": "osqp"}
"""Solver name -> the Python module that provides it (checked with find_spec, not imported)."""
WORKER_KINDS = frozenset(
    {"config", "config_get", "plan_get", "scenario", "start", "pause", "reset", "goal"}
)
MAX_UNLOCK_ATTEMPTS = 5
SOURCE_TIMEOUT_S = 1.0
"""An obstacle source silent this long is no longer drawn."""
PLOT_WINDOW_S = 10.0
PLOT_POINTS = 200
TRAIL_POINTS = 150
TRAIL_STEP_M = 0.002
MAX_CLOUD_DRAWN = 20_000
MAX_EVENTS_PER_STEP = 500
DEFAULT_D_SAFE_M = 0.03
DEFAULT_R0_M = 0.15
OBSTACLE_START_M = (-0.3, -0.8, 0.9)
"""Where the page's obstacle starts: out of reach of both shipped arms at their home poses."""
REGION_OPACITY = 0.45


class WebConfigError(VeerError, ValueError):
    """A web app option that is not allowed.

    Attributes:
        field: The option (``"token"``, ``"scene_hz"``, ...).
        value: Its value.
    """

    def __init__(self, field: str, value: object, valid: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"invalid {field}={value!r}: expected {valid}")


@dataclass(frozen=True)
class WebConfig:
    """How the web app runs.

    Attributes:
        robot: Robot name (``"ur5"``, ``"iiwa14"``) or directory, as for ``load_robot``.
        name: Instance name of the controller (``veer/<name>/...``).
        connect: Zenoh endpoints of the controller.
        host, port: Where the page is served (loopback unless ``token`` is given).
        token: Access token the page asks for before showing controls; required off
            loopback.
        prefix: Key prefix.
        tool: Robot tool (None: flange), as for ``load_robot``.
        scripted_source: Obstacle source name of the scripted obstacles node.
        query_timeout_s: Timeout of each Zenoh query, s.
        scene_hz: Update thread rate, Hz (scene, GUI, obstacle publishing).
        lite: Cheap rendering for software WebGL (no environment map, no shadows); the
            browser tests use it.
    """

    robot: str
    name: str
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    host: str = "127.0.0.1"
    port: int = 8080
    token: str | None = None
    prefix: str = "veer"
    tool: str | None = None
    scripted_source: str = "scripted"
    query_timeout_s: float = 2.0
    scene_hz: float = 30.0
    lite: bool = False

    def __post_init__(self) -> None:
        if not 1.0 <= self.scene_hz <= 120.0:
            raise WebConfigError("scene_hz", self.scene_hz, "1..120 Hz")
        if not 0.05 <= self.query_timeout_s <= 30.0:
            raise WebConfigError("query_timeout_s", self.query_timeout_s, "0.05..30 s")
        if not 0 <= self.port <= 65535:
            raise WebConfigError("port", self.port, "0..65535")
        if self.token is not None and len(self.token) < 8:
            raise WebConfigError("token", "<hidden>", "at least 8 characters")
        if not self.loopback and self.token is None:
            raise WebConfigError(
                "token", None, f"a token (--token) to serve the page on {self.host!r}, off loopback"
            )

    @property
    def loopback(self) -> bool:
        """Whether the page is served on loopback only."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return is_loopback_endpoint(f"tcp/{host}:{self.port}")


def installed_solvers() -> tuple[str, ...]:
    """QP solvers whose Python module is installed (daqp, proxqp, osqp), in that order."""
    return tuple(
        name
        for name, module in SOLVER_MODULES.items()
        if importlib.util.find_spec(module) is not None
    )


def _reply_text(reply: Reply) -> str:
    """A refusal as one line: the message and the field, value and valid values."""
    text = reply.message or "refused"
    if reply.error is not None:
        e = reply.error
        text += f" (field {e.field}={e.value!r}; valid: {e.valid})"
    return text


class WebApp:
    """The web UI process: viser server + Zenoh session + worker and update threads.

    Args:
        cfg: Options.
        session_cfg: How to open the Zenoh session; None = peer connecting to
            ``cfg.connect`` and listening on nothing.
    """

    def __init__(self, cfg: WebConfig, session_cfg: SessionConfig | None = None) -> None:
        self.cfg = cfg
        self.keys = Keys(cfg.name, cfg.prefix)
        self.state_key = f"{self.keys.root}/web/state"
        self._session_cfg = session_cfg or SessionConfig(connect=cfg.connect, mode="peer")
        self.robot = load_robot(cfg.robot, tool=cfg.tool)
        self.scenarios: dict[str, ScenarioInfo] = scenarios_for(self.robot.name)
        self.solvers = installed_solvers()
        self._requests: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=256)
        self._events: queue.Queue[tuple[Any, ...]] = queue.Queue(maxsize=4096)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._state_lock = threading.Lock()
        self._state: dict[str, Any] = {}
        self._session: Any = None
        self._server: viser.ViserServer | None = None
        self._subs: list[Any] = []
        self._queryable: Any = None
        # Everything below is owned by the update thread once started.
        self._panels: dict[int, Panel] = {}
        self._gates: dict[int, list[Any]] = {}
        self._attempts: dict[int, int] = {}
        self._config: dict[str, Any] = {}
        self._telemetry: Any = None
        self._q = np.array(self.robot.q_home_rad, dtype=float)
        self._plan: Any = None
        self._sources: dict[str, tuple[float, Obstacles]] = {}
        self._obstacle_nodes: dict[str, Any] = {}
        self._cloud_nodes: dict[str, Any] = {}
        self._arrow_count = -1
        self._web_pos = np.array(OBSTACLE_START_M, dtype=float)
        self._web_prev: tuple[float, np.ndarray] | None = None
        self._web_vel = np.zeros(3)
        self._web_radius = 0.05
        self._web_published = 0
        self._web_enabled = True
        self._have_joint_state = False
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._history: deque[tuple[float, list[float], float]] = deque(maxlen=4000)
        self._run: compare.RunRecorder | None = None
        self._rows: list[dict[str, object]] = []
        self._last_error: str | None = None
        self._last_info: str | None = None
        self._last_config_refresh = 0.0
        self._last_plan_query = 0.0
        self._step_count = 0
        self._frame_errors = 0  # frames viser failed to take (see _update)
        self._counters = {"rejected": 0, "telemetry": 0, "queries": 0}
        self._regions: dict[str, Any] = {}
        self._region_len = np.zeros(0)

    # ------------------------------------------------------------------ lifecycle

    @property
    def port(self) -> int:
        """The port the page is served on (after :meth:`start`)."""
        if self._server is None:
            raise WebConfigError("port", None, "a started app (call start() first)")
        return self._server.get_port()

    @property
    def url(self) -> str:
        """``http://host:port/`` of the page."""
        host = f"[{self.cfg.host}]" if ":" in self.cfg.host else self.cfg.host
        return f"http://{host}:{self.port}/"

    def start(self) -> None:
        """Open the session and the viser server, build the scene, start both threads."""
        if not self.cfg.loopback:
            log.warning(
                "serving the veer web UI on %s: reachable from other machines; "
                "controls need the token",
                self.cfg.host,
            )
        self._session = open_session(self._session_cfg)
        k = self.keys
        self._sub_telemetry = FifoSubscriber(self._session, k.telemetry, capacity=1024)
        self._sub_joint = LatestSubscriber(self._session, k.joint_state)
        self._sub_plan = LatestSubscriber(self._session, k.plan, capacity=4)
        self._sub_obstacles = FifoSubscriber(self._session, k.obstacles_wildcard, capacity=512)
        self._subs = [self._sub_telemetry, self._sub_joint, self._sub_plan, self._sub_obstacles]
        self._publisher = self._session.declare_publisher(k.obstacle_source(WEB_SOURCE))
        self._queryable = self._session.declare_queryable(self.state_key, self._answer_state)

        server = viser.ViserServer(host=self.cfg.host, port=self.cfg.port, verbose=False)
        self._server = server
        server.gui.configure_theme(control_width="large", show_logo=False)
        server.scene.set_up_direction("+z")
        if self.cfg.lite:
            server.scene.configure_environment_map(hdri=None)
            server.scene.configure_default_lights(enabled=True, cast_shadow=False)
            server.scene.add_light_ambient("/ambient", intensity=1.5)
        self._build_scene(server)
        server.on_client_connect(lambda client: self._put_event(("connect", client)))
        server.on_client_disconnect(lambda client: self._put_event(("disconnect", client)))
        self._publish_state()
        for target, name in ((self._work, "web-zenoh"), (self._update, "web-update")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self) -> None:
        """Stop the threads, the server and the session (idempotent)."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self._threads.clear()
        if self._server is not None:
            self._server.stop()
            self._server = None
        if self._queryable is not None:
            self._queryable.undeclare()
            self._queryable = None
        for sub in self._subs:
            sub.close()
        self._subs = []
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> WebApp:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def snapshot(self) -> dict[str, Any]:
        """The latest published scene state (a plain dict; do not mutate it)."""
        with self._state_lock:
            return self._state

    def set_obstacle_position(self, position_m: np.ndarray) -> None:
        """Move the page's obstacle as a drag would (for scripts and tests), (3,) m base."""
        self._put_event(("request", -1, "obstacle", np.asarray(position_m, dtype=float)))

    # ------------------------------------------------------------------ callbacks (viser)

    def _put_event(self, event: tuple[Any, ...]) -> None:
        try:
            self._events.put_nowait(event)
        except queue.Full:
            log.warning("web UI event queue full, dropped %s", event[0])

    def _route(self, client_id: int, kind: str, payload: Any) -> None:
        """A panel's request: queries to the Zenoh worker, the rest to the update thread."""
        if kind in WORKER_KINDS:
            try:
                self._requests.put_nowait((kind, payload))
            except queue.Full:
                self._put_event(("error", f"too many pending requests, dropped {kind}"))
        self._put_event(("request", client_id, kind, payload))

    def _answer_state(self, query: Any) -> None:
        """Queryable ``<root>/web/state``: the snapshot as JSON (runs on a zenoh thread)."""
        query.reply(self.state_key, json.dumps(self.snapshot(), default=str).encode())

    # ------------------------------------------------------------------ Zenoh worker

    def _query(self, key: str, payload: bytes | None) -> Reply:
        """One query; a missing, unreadable or non-Reply answer becomes a refusal Reply."""
        self._counters["queries"] += 1
        replies = self._session.get(key, payload=payload, timeout=self.cfg.query_timeout_s)
        for reply in replies:
            if reply.ok is None:
                text = reply.err.payload.to_bytes().decode("utf-8", "replace")
                return Reply.new(ok=False, message=f"{key}: error reply: {text[:200]}")
            data = reply.ok.payload.to_bytes()
            try:
                return decode_reply(data)
            except MessageError as e:
                try:
                    obj = decode_json_object(data, kind="reply")
                except MessageError:
                    return Reply.new(ok=False, message=f"{key}: unreadable reply: {e}")
                return Reply.new(ok=True, data=obj)
        return Reply.new(ok=False, message=f"{key}: no reply within {self.cfg.query_timeout_s} s")

    def _config_change(self, changes: dict[str, Any]) -> bool:
        reply = self._query(self.keys.config, json.dumps(changes).encode())
        if reply.ok:
            if reply.data is not None:
                self._put_event(("config", reply.data))
            return True
        self._put_event(("error", f"config {json.dumps(changes)} refused: {_reply_text(reply)}"))
        self._config_get()
        return False

    def _config_get(self) -> None:
        reply = self._query(self.keys.config, None)
        if reply.ok and reply.data is not None:
            self._put_event(("config", reply.data))
        elif not reply.ok:  # shown as status: the update thread retries while it has none
            self._put_event(("info", f"reading config: {_reply_text(reply)}"))

    def _plan_get(self) -> None:
        """Ask the controller's ``plan`` queryable for its plan: one published before this
        page subscribed never reaches it otherwise (zenoh keeps no history)."""
        self._counters["queries"] += 1
        got = query_plan(self._session, self.keys, self.cfg.query_timeout_s)
        if got is not None:
            self._put_event(("plan", got[1]))

    def _control(self, key: str, body: dict[str, Any], what: str) -> None:
        reply = self._query(key, json.dumps(body).encode())
        if not reply.ok:
            self._put_event(("error", f"{what} {json.dumps(body)}: {_reply_text(reply)}"))

    def _work(self) -> None:
        """The Zenoh worker thread: runs queued requests in order until stopped."""
        k = self.keys
        source_control = k.source_control(self.cfg.scripted_source)
        while not self._stop.is_set():
            try:
                kind, payload = self._requests.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind == "config_get":
                self._config_get()
            elif kind == "plan_get":
                self._plan_get()
            elif kind == "config":
                self._config_change(payload)
            elif kind == "start":
                self._config_change({"enabled": True})
            elif kind == "pause":
                self._config_change({"enabled": False})
            elif kind == "scenario":
                if self._config_change({"scenario": payload}):
                    self._control(source_control, {"scenario": payload}, "scripted obstacles")
            elif kind == "reset":
                self._reset(payload)
            elif kind == "goal":
                self._goal(payload)

    def _reset(self, scenario: str | None) -> None:
        """Disable, put the arm at the scenario's start, restart the obstacles, replan."""
        if not self._config_change({"enabled": False}):
            return
        info = self.scenarios.get(scenario) if scenario else None
        q = list(info.q_start_rad) if info and info.q_start_rad else list(self.robot.q_home_rad)
        self._control(self.keys.sim_control, {"q": q}, "sim")
        if scenario:
            source_control = self.keys.source_control(self.cfg.scripted_source)
            self._control(source_control, {"restart": True}, "scripted obstacles")
            self._config_change({"scenario": scenario})
        self._put_event(("info", "reset done"))

    def _goal(self, position: np.ndarray) -> None:
        msg = GoalRequest.new(position=[float(v) for v in position])
        reply = self._query(self.keys.goal, encode(msg))
        if reply.ok:
            data = reply.data or {}
            parts = [
                f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in data.items()
            ]
            self._put_event(("info", "goal accepted: " + (", ".join(parts) or "ok")))
        else:
            self._put_event(("error", f"goal refused: {_reply_text(reply)}"))

    # ------------------------------------------------------------------ scene

    def _build_scene(self, server: viser.ViserServer) -> None:
        scene = server.scene
        scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, plane="xy")
        robot = self.robot
        self._urdf: ViserUrdf | None = None
        if robot.urdf_path is not None:
            urdf = yourdfpy.URDF.load(str(robot.urdf_path), load_meshes=True)
            root = scene.add_frame("/robot", show_axes=False)
            base = robot.base_frame
            if base != urdf.base_link:
                T = np.linalg.inv(urdf.get_transform(base, urdf.base_link))
                root.position = T[:3, 3]
                root.wxyz = _matrix_wxyz(T[:3, :3])
            self._urdf = ViserUrdf(server, urdf, root_node_name="/robot")
            self._urdf_joints = self._urdf.get_actuated_joint_names()
        a, b = robot.region_segments()
        self._region_len = np.linalg.norm(np.asarray(b) - np.asarray(a), axis=1)
        for k, name in enumerate(robot.region_names):
            r = float(robot.region_radius_m[k])
            node = f"/regions/{name}"
            if self._region_len[k] < 1e-9:
                handle = scene.add_icosphere(
                    node, radius=r, color=geometry.GREEN, opacity=REGION_OPACITY
                )
                kind = "sphere"
            else:
                mesh = trimesh.creation.capsule(height=float(self._region_len[k]), radius=r)
                handle = scene.add_mesh_simple(
                    node,
                    vertices=np.asarray(mesh.vertices, dtype=np.float32),
                    faces=np.asarray(mesh.faces, dtype=np.uint32),
                    color=geometry.GREEN,
                    opacity=REGION_OPACITY,
                )
                kind = "capsule"
            self._regions[name] = {"handle": handle, "kind": kind, "color": geometry.GREEN}
        self._influence = scene.add_icosphere(
            "/influence", radius=0.2, color=(255, 160, 0), opacity=0.15, visible=False
        )
        self._web_sphere = scene.add_icosphere(
            "/web_obstacle", radius=self._web_radius, color=(200, 0, 200), position=self._web_pos
        )
        self._tool_frame = scene.add_frame("/tool", axes_length=0.08, axes_radius=0.004)
        self._ghost = scene.add_frame("/goal", axes_length=0.06, axes_radius=0.003, visible=False)
        # The pose the controller tracks this tick (Telemetry.ref_pose): thin axes the tool's
        # own frame chases.
        self._ref_frame = scene.add_frame(
            "/reference", axes_length=0.05, axes_radius=0.002, visible=False
        )
        self._arrows: Any = None
        self._plan_nodes: list[Any] = []
        self._trail_node: Any = None
        self._update_robot_scene()

    def _update_robot_scene(self) -> tuple[np.ndarray, np.ndarray]:
        robot = self.robot
        robot.update(self._q)
        if self._urdf is not None:
            by_name = dict(zip(robot.joint_names, self._q, strict=True))
            self._urdf.update_cfg(np.array([by_name.get(j, 0.0) for j in self._urdf_joints]))
        a, b = (np.array(x) for x in robot.region_segments())
        for k, name in enumerate(robot.region_names):
            handle = self._regions[name]["handle"]
            handle.position = (a[k] + b[k]) / 2.0
            if self._regions[name]["kind"] == "capsule":
                handle.wxyz = geometry.z_to_vector_wxyz(b[k] - a[k])
        T = robot.T_world_tool()
        self._tool_frame.position = T[:3, 3]
        self._tool_frame.wxyz = _matrix_wxyz(T[:3, :3])
        tip = np.array(T[:3, 3])
        if not self._trail or np.linalg.norm(tip - self._trail[-1]) > TRAIL_STEP_M:
            self._trail.append(tip)
        return a, b

    def _obstacle_spheres(self, now: float) -> tuple[list[tuple[str, Obstacle, str]], list]:
        """Live obstacles (key, obstacle, frame) and clouds (source, Cloud, frame)."""
        spheres: list[tuple[str, Obstacle, str]] = []
        clouds: list[Any] = []
        for source, (arrival, msg) in list(self._sources.items()):
            if now - arrival > SOURCE_TIMEOUT_S:
                del self._sources[source]
                continue
            for o in msg.obstacles:
                spheres.append((f"{source}/{o.id}", o, msg.frame))
            if msg.cloud is not None:
                clouds.append((source, msg.cloud, msg.frame))
        web = Obstacle(
            id=WEB_SOURCE,
            position=[float(v) for v in self._web_pos],
            radius=self._web_radius,
            velocity=[float(v) for v in self._web_vel],
        )
        if self._publish_enabled():
            spheres.append((f"{WEB_SOURCE}/{WEB_SOURCE}", web, "base"))
        return spheres, clouds

    def _publish_enabled(self) -> bool:
        return self._web_enabled

    def _update_obstacles_scene(
        self, spheres: list[tuple[str, Obstacle, str]], clouds: list
    ) -> None:
        scene = self._server.scene  # type: ignore[union-attr]
        live = set()
        arrows = []
        for key, o, frame in spheres:
            if key.startswith(f"{WEB_SOURCE}/"):
                continue
            live.add(key)
            colour = (255, 120, 0) if frame == "base" else (150, 150, 150)
            node = self._obstacle_nodes.get(key)
            if node is None or node.radius != o.radius:
                if node is not None:
                    node.remove()
                node = scene.add_icosphere(
                    f"/obstacles/{key}", radius=max(o.radius, 1e-3), color=colour
                )
                self._obstacle_nodes[key] = node
            node.position = tuple(o.position)
            if o.velocity is not None and any(o.velocity):
                c = np.array(o.position)
                arrows.append([c, c + 0.5 * np.array(o.velocity)])
        for key in set(self._obstacle_nodes) - live:
            self._obstacle_nodes.pop(key).remove()
        if self._web_vel.any() and self._publish_enabled():
            arrows.append([self._web_pos.copy(), self._web_pos + 0.5 * self._web_vel])
        if len(arrows) != self._arrow_count:
            if self._arrows is not None:
                self._arrows.remove()
                self._arrows = None
            self._arrow_count = len(arrows)
        if arrows:
            pts = np.asarray(arrows, dtype=np.float32)
            if self._arrows is None:
                self._arrows = scene.add_line_segments(
                    "/obstacles/velocity",
                    points=pts,
                    colors=(255, 0, 0),
                    thickness=3.0,
                    thickness_units="screen",
                )
            else:
                self._arrows.points = pts
        seen = set()
        for source, cloud, _frame in clouds:
            seen.add(source)
            xyz = np.asarray(cloud.xyz, dtype=np.float32).reshape(-1, 3)
            if len(xyz) > MAX_CLOUD_DRAWN:
                xyz = xyz[:: math.ceil(len(xyz) / MAX_CLOUD_DRAWN)]
            self._cloud_nodes[source] = scene.add_point_cloud(
                f"/clouds/{source}",
                points=xyz,
                colors=(120, 120, 255),
                point_size=max(2.0 * cloud.radius, 0.005),
            )
        for source in set(self._cloud_nodes) - seen:
            self._cloud_nodes.pop(source).remove()
        self._web_sphere.position = self._web_pos
        self._web_sphere.radius = self._web_radius
        self._web_sphere.visible = self._publish_enabled()

    def _update_distances(
        self, a: np.ndarray, b: np.ndarray, spheres: list[tuple[str, Obstacle, str]], clouds: list
    ) -> dict[str, Any]:
        base = [o for _, o, frame in spheres if frame == "base"]
        centers = [np.array(o.position) for o in base]
        radii = [o.radius for o in base]
        for _, cloud, frame in clouds:
            if frame != "base":
                continue
            xyz = np.asarray(cloud.xyz, dtype=float).reshape(-1, 3)
            if len(xyz) > MAX_CLOUD_DRAWN:
                xyz = xyz[:: math.ceil(len(xyz) / MAX_CLOUD_DRAWN)]
            centers.extend(xyz)
            radii.extend([cloud.radius] * len(xyz))
        c = np.array(centers, dtype=float).reshape(-1, 3)
        r = np.array(radii, dtype=float)
        d, closest, _ = geometry.region_distances(
            a, b, np.asarray(self.robot.region_radius_m), c, r
        )
        d_safe, r0 = self._d_safe(), self._r0()
        regions: dict[str, Any] = {}
        for k, name in enumerate(self.robot.region_names):
            colour = geometry.distance_colour(float(d[k]), d_safe, r0)
            entry = self._regions[name]
            if entry["color"] != colour:
                entry["handle"].color = colour
                entry["color"] = colour
            regions[name] = {
                "kind": entry["kind"],
                "color": list(colour),
                "distance_m": float(d[k]) if np.isfinite(d[k]) else None,
                "position": [float(v) for v in (a[k] + b[k]) / 2.0],
            }
        influence = None
        if c.shape[0]:
            k = int(np.argmin(d))
            radius = float(self.robot.region_radius_m[k]) + r0
            self._influence.position = closest[k]
            self._influence.radius = radius
            self._influence.visible = True
            name = self.robot.region_names[k]
            influence = {"region": name, "center": closest[k].tolist(), "radius_m": radius}
        else:
            self._influence.visible = False
        return {"regions": regions, "influence": influence}

    def _update_plan_scene(self) -> None:
        plan = self._plan
        scene = self._server.scene  # type: ignore[union-attr]
        for node in self._plan_nodes:
            node.remove()
        self._plan_nodes = []
        for name, points, colour in (
            ("raw", plan.raw, (150, 150, 150)),
            ("curve", plan.curve, (20, 120, 255)),
        ):
            p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
            if len(p) >= 2:
                segments = np.stack([p[:-1], p[1:]], axis=1)
                self._plan_nodes.append(
                    scene.add_line_segments(
                        f"/plan/{name}",
                        points=segments,
                        colors=colour,
                        thickness=2.5,
                        thickness_units="screen",
                    )
                )
        self._ghost.position = tuple(plan.goal)
        self._ghost.visible = True

    def _update_trail(self) -> None:
        if len(self._trail) < 2:
            return
        p = np.asarray(self._trail, dtype=np.float32)
        segments = np.stack([p[:-1], p[1:]], axis=1)
        fade = np.linspace(0.0, 1.0, len(segments))[:, None]
        light, dark = np.array([235, 235, 235]), np.array([20, 20, 120])
        colours = (light + fade * (dark - light)).astype(np.uint8)
        colours = np.repeat(colours[:, None, :], 2, axis=1)
        if self._trail_node is not None:
            self._trail_node.remove()
        self._trail_node = self._server.scene.add_line_segments(  # type: ignore[union-attr]
            "/trail", points=segments, colors=colours, thickness=2.0, thickness_units="screen"
        )

    # ------------------------------------------------------------------ update thread

    def _update(self) -> None:
        period = 1.0 / self.cfg.scene_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self._step()
            except RuntimeError as e:
                # viser 1.1 pulses its asyncio.Event from this thread too (its message
                # buffer's push), which races the event loop's own use of it ("deque mutated
                # during iteration"). The frame is redrawn whole from the state next step;
                # letting the error end this thread froze the page for good.
                self._frame_errors += 1
                log.warning("web: a frame failed in viser (%s); drawing the next one", e)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:
                next_t = time.monotonic()
            self._stop.wait(max(0.0, delay))

    def _step(self) -> None:
        now = time.monotonic()
        self._step_count += 1
        for _ in range(MAX_EVENTS_PER_STEP):
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                break
            self._handle_event(event)
        self._poll(now)
        if not self._config and now - self._last_config_refresh > 1.0:
            self._last_config_refresh = now
            self._enqueue(("config_get", None))
        # The controller has a plan this page lacks: published before the page subscribed,
        # or lost on the way (a new plan is published once).
        if self._plan_missing():
            if now - self._last_plan_query > 1.0:
                self._last_plan_query = now
                self._enqueue(("plan_get", None))
        a, b = self._update_robot_scene()
        tel = self._telemetry
        if tel is not None and tel.ref_pose is not None:  # once a step, not per telemetry
            self._ref_frame.position = tuple(tel.ref_pose[:3])
            self._ref_frame.wxyz = tuple(tel.ref_pose[3:])
            self._ref_frame.visible = True
        spheres, clouds = self._obstacle_spheres(now)
        self._update_obstacles_scene(spheres, clouds)
        scene_state = self._update_distances(a, b, spheres, clouds)
        self._publish_web_obstacle(now)
        slow = self._step_count % 3 == 0
        if slow:
            self._update_trail()
            self._update_panels()
        self._publish_state(scene_state, spheres)

    def _plan_missing(self) -> bool:
        """Whether the controller (by its telemetry) has a plan this page has not got: none
        yet, or another than the one the telemetry's ``plan_seq`` names."""
        tel = self._telemetry
        if tel is None:
            return False
        if self._plan is None:
            return True
        return tel.plan_seq is not None and self._plan.plan_seq != tel.plan_seq

    def _newer_plan(self, plan: Any) -> bool:
        """Whether a queried ``plan`` should replace the page's: it is the one the telemetry
        names (a restarted controller counts from 1 again), or newer than the page's (one
        published while the query was out is at least as new)."""
        held, tel = self._plan, self._telemetry
        if held is None:
            return True
        if plan.plan_seq is None:
            return False
        if tel is not None and tel.plan_seq == plan.plan_seq:
            return True
        return held.plan_seq is None or plan.plan_seq > held.plan_seq

    def _poll(self, now: float) -> None:
        k = self.keys
        n = self.robot.nq
        for sample in self._sub_telemetry.drain():
            try:
                tel = decode_telemetry(sample.payload, n=n)
            except MessageError:
                self._counters["rejected"] += 1
                continue
            self._on_telemetry(tel)
        polled = self._sub_joint.poll().sample
        if polled is not None:
            try:
                self._q = np.array(decode_joint_state(polled.payload, n=n).q)
                self._have_joint_state = True
            except MessageError:
                self._counters["rejected"] += 1
        polled = self._sub_plan.poll().sample
        if polled is not None:
            try:
                self._plan = decode_plan(polled.payload)
                self._update_plan_scene()
            except MessageError:
                self._counters["rejected"] += 1
        for sample in self._sub_obstacles.drain():
            try:
                source = k.source_of(sample.key) or "default"
            except KeyExprError:
                continue  # a control key, also matched by the wildcard
            if sample.kind == "delete":
                self._sources.pop(source, None)
                continue
            if source == WEB_SOURCE:
                continue  # the page's own obstacle, drawn from local state
            try:
                self._sources[source] = (sample.arrival, decode_obstacles(sample.payload))
            except MessageError:
                self._counters["rejected"] += 1

    def _on_telemetry(self, tel: Any) -> None:
        self._counters["telemetry"] += 1
        self._telemetry = tel
        if not self._have_joint_state:
            self._q = np.array(tel.q)
        min_d = math.nan if tel.min_dist_m is None else tel.min_dist_m
        self._history.append((tel.stamp, list(tel.dq), min_d))
        run = self._run
        if run is not None:
            if (tel.law, tel.solver or "-", tel.scenario or "-") != (
                run.law,
                run.solver,
                run.scenario,
            ):
                self._end_run()
            elif tel.enabled:
                run.add(tel.stamp, tel.min_dist_m, list(tel.dq), tel.tool_error_m, tel.tick_us)
        c = self._config
        stale = any(
            key in c and c[key] != value
            for key, value in (
                ("mode", tel.mode),
                ("law", tel.law),
                ("enabled", tel.enabled),
                ("scenario", tel.scenario),
            )
        )
        now = time.monotonic()
        if stale and now - self._last_config_refresh > 1.0:
            self._last_config_refresh = now
            self._enqueue(("config_get", None))

    def _enqueue(self, request: tuple[str, Any]) -> None:
        """Queue a request for the Zenoh worker (dropped with a log line when full)."""
        try:
            self._requests.put_nowait(request)
        except queue.Full:
            log.warning("web UI request queue full, dropped %s", request[0])

    def _new_run(self) -> None:
        tel = self._telemetry
        if tel is None:
            c = self._config
            law, solver = str(c.get("law", "-")), str(c.get("solver") or "-")
            scenario, mode = str(c.get("scenario") or "-"), str(c.get("mode", "-"))
        else:
            law, solver = tel.law, tel.solver or "-"
            scenario, mode = tel.scenario or "-", tel.mode
        self._run = compare.RunRecorder(scenario=scenario, law=law, solver=solver, mode=mode)

    def _end_run(self) -> None:
        run, self._run = self._run, None
        if run is not None and len(run) >= 2:
            self._rows.append(run.row(np.asarray(self.robot.dq_max_rad_s), self._d_safe()))

    def _d_safe(self) -> float:
        value = self._config.get("d_safe_m", DEFAULT_D_SAFE_M)
        return float(value) if isinstance(value, int | float) else DEFAULT_D_SAFE_M

    def _r0(self) -> float:
        value = self._config.get("r0_m", DEFAULT_R0_M)
        return float(value) if isinstance(value, int | float) else DEFAULT_R0_M

    def _handle_event(self, event: tuple[Any, ...]) -> None:
        kind = event[0]
        if kind == "connect":
            self._on_connect(event[1])
        elif kind == "disconnect":
            cid = event[1].client_id
            self._panels.pop(cid, None)
            self._gates.pop(cid, None)
        elif kind == "config":
            self._config = dict(event[1])
            self._apply_config()
        elif kind == "plan":
            if self._newer_plan(event[1]):  # not one published since the query was sent
                self._plan = event[1]
                self._update_plan_scene()
        elif kind == "error":
            self._show_message(event[1], error=True)
        elif kind == "info":
            self._show_message(event[1], error=False)
        elif kind == "request":
            self._on_request(event[1], event[2], event[3])

    def _on_request(self, client_id: int, kind: str, payload: Any) -> None:
        if kind == "unlock":
            self._unlock(client_id, payload)
        elif kind == "start":
            if self._run is None:
                self._new_run()
        elif kind == "reset":
            self._end_run()
            self._new_run()
        elif kind in ("config", "scenario") and (
            kind == "scenario" or {"law", "solver"} & set(payload)
        ):
            self._end_run()
        elif kind == "obstacle":
            self._web_pos = np.asarray(payload, dtype=float)
            for cid, panel in self._panels.items():
                if cid != client_id and panel.obstacle_gizmo is not None:
                    panel.obstacle_gizmo.position = tuple(self._web_pos)
        elif kind == "obstacle_radius":
            self._web_radius = float(payload)
        elif kind == "publish":
            self._web_enabled = bool(payload)
            for panel in self._panels.values():
                panel.handles["Publish obstacle"].value = self._web_enabled
        elif kind == "download":
            panel = self._panels.get(client_id)
            if panel is not None:
                rows = self._rows + ([self._live_row()] if self._run is not None else [])
                panel.client.send_file_download(
                    "veer-compare.csv", compare.rows_csv(rows).encode(), save_immediately=True
                )

    def _on_connect(self, client: viser.ClientHandle) -> None:
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = (1.3, -1.5, 1.1)
        client.camera.look_at = (0.0, 0.0, 0.35)
        if self.cfg.token is None:
            self._build_panel(client)
        else:
            self._gates[client.client_id] = build_gate(
                client, lambda kind, text: self._route(client.client_id, kind, text)
            )

    def _unlock(self, client_id: int, text: str) -> None:
        gate = self._gates.get(client_id)
        if gate is None or self.cfg.token is None:
            return
        attempts = self._attempts.get(client_id, 0) + 1
        self._attempts[client_id] = attempts
        if attempts > MAX_UNLOCK_ATTEMPTS:
            gate[0].content = "**Too many wrong tokens.** Reload the page to try again."
            return
        if not hmac.compare_digest(text.encode(), self.cfg.token.encode()):
            gate[0].content = f"**Wrong token** (attempt {attempts} of {MAX_UNLOCK_ATTEMPTS})."
            return
        for handle in self._gates.pop(client_id):
            handle.remove()
        client = self._server.get_clients().get(client_id)  # type: ignore[union-attr]
        if client is not None:
            self._build_panel(client)

    def _build_panel(self, client: viser.ClientHandle) -> None:
        goal = np.array(self.robot.T_world_tool()[:3, 3]) + np.array([0.0, 0.3, 0.0])
        if self._plan is not None:
            goal = np.array(self._plan.goal)
        cid = client.client_id
        panel = build_panel(
            client,
            lambda kind, payload: self._route(cid, kind, payload),
            solvers=self.solvers,
            scenarios=tuple(self.scenarios),
            n_joints=self.robot.nq,
            obstacle_position=self._web_pos,
            obstacle_radius_m=self._web_radius,
            goal_position=goal,
            publish_obstacle=self._web_enabled,
        )
        self._panels[cid] = panel
        self._apply_config(only=panel)

    def _apply_config(self, only: Panel | None = None) -> None:
        """Set every panel's controls to the controller's config (the snap-back)."""
        c = self._config
        for panel in [only] if only is not None else list(self._panels.values()):
            h = panel.handles
            law = c.get("law")
            labels = {v: k for k, v in LAW_LABELS.items()}
            if law in labels:
                h["Law"].value = labels[law]
            h["Solver"].disabled = law == "dls" or not self.solvers
            if c.get("solver") in h["Solver"].options:
                h["Solver"].value = c["solver"]
            for label, key in (("k_e", "k_e"), ("Influence radius", "r0_m")):
                value = c.get(key)
                if isinstance(value, int | float) and not isinstance(value, bool):
                    s = h[label]
                    s.value = float(min(max(value, s.min), s.max))
            scenario = c.get("scenario")
            if scenario in h["Scenario"].options:
                h["Scenario"].value = scenario
            elif scenario is None:
                h["Scenario"].value = NO_SCENARIO

    def _show_message(self, text: str, *, error: bool) -> None:
        if error:
            self._last_error = text
            log.info("web UI: %s", text)
        else:
            self._last_info = text
        for panel in self._panels.values():
            if error:
                panel.set_text("error", panel.error, f"**Error:** {text}")
                panel.client.add_notification("Refused", text, color="red", auto_close_seconds=10.0)
            else:
                panel.set_text("info", panel.info, text)

    def _publish_web_obstacle(self, now: float) -> None:
        if self._web_prev is not None:
            t0, p0 = self._web_prev
            if now > t0:
                v = (self._web_pos - p0) / (now - t0)
                self._web_vel = 0.6 * self._web_vel + 0.4 * v
                if np.linalg.norm(self._web_vel) < 1e-3:
                    self._web_vel = np.zeros(3)
                speed = float(np.linalg.norm(self._web_vel))
                if speed > 10.0:
                    self._web_vel *= 10.0 / speed
        self._web_prev = (now, self._web_pos.copy())
        if not self._publish_enabled():
            return
        obstacles = [
            Obstacle(
                id=WEB_SOURCE,
                position=[float(v) for v in self._web_pos],
                radius=self._web_radius,
                velocity=[float(v) for v in self._web_vel],
            )
        ]
        self._publisher.put(encode(Obstacles.new(frame="base", obstacles=obstacles)))
        self._web_published += 1

    def _live_row(self) -> dict[str, object]:
        row = self._run.row(np.asarray(self.robot.dq_max_rad_s), self._d_safe())  # type: ignore[union-attr]
        row["scenario"] = f"{row['scenario']} (running)"
        return row

    def _update_panels(self) -> None:
        tel = self._telemetry
        if tel is None:
            status = "*waiting for telemetry*"
            supervisor = "ok"
        else:
            supervisor = tel.supervisor
            md = "-" if tel.min_dist_m is None else f"{tel.min_dist_m * 1000:.0f} mm"
            status = (
                f"**Mode** {tel.mode} · **Law** {tel.law} · **Solver** {tel.solver or '-'}  \n"
                f"**Supervisor** {tel.supervisor} · **Enabled** {'yes' if tel.enabled else 'no'}"
                f" · **Scenario** {tel.scenario or '-'}  \n"
                f"tick {tel.tick_us:.0f} us · solve {tel.solve_us:.0f} us  \n"
                f"tool error {tel.tool_error_m * 1000:.1f} mm / {tel.tool_error_rad:.3f} rad  \n"
                f"min distance {md} ({tel.closest_region or '-'})"
            )
        banner = ""
        if supervisor.lower() != "ok":
            banner = (
                '<div style="background:#c62828;color:white;padding:6px 10px;'
                f'border-radius:4px;font-weight:bold">Supervisor: {html.escape(supervisor)}</div>'
            )
        rows = self._rows + ([self._live_row()] if self._run is not None else [])
        table = compare.rows_markdown(rows)
        dq_data, dist_data = self._plot_data()
        for panel in self._panels.values():
            panel.set_text("status", panel.status, status)
            panel.set_text("banner", panel.banner, banner)
            panel.banner.visible = bool(banner)
            panel.set_text("compare", panel.compare, table)
            if dq_data is not None and self._step_count % 9 == 0:
                panel.dq_plot.data = dq_data
                panel.dist_plot.data = dist_data

    def _plot_data(self) -> tuple[Any, Any]:
        if len(self._history) < 2:
            return None, None
        t_last = self._history[-1][0]
        window = [h for h in self._history if h[0] >= t_last - PLOT_WINDOW_S]
        if len(window) > PLOT_POINTS:
            window = window[:: math.ceil(len(window) / PLOT_POINTS)]
        t = np.array([h[0] - t_last for h in window])
        dq = np.array([h[1] for h in window]).reshape(len(window), -1)
        limit = np.full_like(t, float(np.max(self.robot.dq_max_rad_s)))
        dq_data = (t, *dq.T, limit, -limit)
        d = np.array([h[2] for h in window])
        dist_data = (t, d, np.full_like(t, self._d_safe()), np.full_like(t, self._r0()))
        return dq_data, dist_data

    def _publish_state(
        self,
        scene_state: dict[str, Any] | None = None,
        spheres: list[tuple[str, Obstacle, str]] | None = None,
    ) -> None:
        tel = self._telemetry
        controls: dict[str, dict[str, Any]] = {}
        for cid, panel in self._panels.items():
            controls[str(cid)] = {
                label: getattr(h, "value", None)
                for label, h in panel.handles.items()
                if label not in ("Start", "Pause", "Reset", "Go", "Download CSV")
            }
            controls[str(cid)]["Solver.disabled"] = panel.handles["Solver"].disabled
        state = {
            "robot": self.robot.name,
            "q": [float(v) for v in self._q],
            "regions": {},
            "influence": None,
            **(scene_state or {}),
            "obstacles": {
                key: {
                    "position": list(o.position),
                    "radius": o.radius,
                    "velocity": None if o.velocity is None else list(o.velocity),
                    "frame": frame,
                }
                for key, o, frame in (spheres or [])
            },
            "web_obstacle": {
                "position": [float(v) for v in self._web_pos],
                "radius": self._web_radius,
                "published": self._web_published,
            },
            "config": dict(self._config),
            "telemetry": None
            if tel is None
            else {
                "seq": tel.seq,
                "mode": tel.mode,
                "law": tel.law,
                "solver": tel.solver,
                "enabled": tel.enabled,
                "scenario": tel.scenario,
                "supervisor": tel.supervisor,
                "ref_pose": None if tel.ref_pose is None else list(tel.ref_pose),
            },
            "plan": None
            if self._plan is None
            else {
                "raw_points": len(self._plan.raw),
                "curve_points": len(self._plan.curve),
                "duration_s": self._plan.duration_s,
                "length_m": self._plan.length_m,
            },
            "trail_points": len(self._trail),
            "last_error": self._last_error,
            "last_info": self._last_info,
            "compare_rows": list(self._rows),
            "compare_live": None if self._run is None else self._live_row(),
            "clients": len(self._panels) + len(self._gates),
            "unlocked": len(self._panels),
            "controls": controls,
            "counters": dict(self._counters),
            "steps": self._step_count,
            "frame_errors": self._frame_errors,
        }
        with self._state_lock:
            self._state = state


def _matrix_wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    w, x, y, z = viser.transforms.SO3.from_matrix(np.asarray(R)).wxyz
    return (float(w), float(x), float(y), float(z))
