"""Fixtures of the browser tests: the REAL service, the web app, headless Chromium.

One stack per module (starting it costs ~10 s on a loaded 2-core machine): the test's hub
session listens on its own free port; ``veer sim``, ``veer controller --enable`` and
``veer obstacles`` join it as zenoh clients (tests/integration/netharness.py), each in its
own process group, killed by its group when the module ends, pass or fail. The web app runs
in this process as another zenoh client of the hub, so a test reads the app's scene state
directly and what the controller reports over the hub (its ``config`` query, its telemetry
and commands). Each test starts from the controller's scenario config (fixture ``fresh``).

Chromium is the system one (``/usr/bin/chromium``, never downloaded). When it is missing the
browser tests FAIL with the install line, unless ``VEER_SKIP_BROWSER=1`` is set (then they
are skipped).
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.integration.netharness import Collector, Hub, Procs, free_port

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "browser"
SCENARIO = Path(__file__).with_name("web-test.toml")
CHROMIUM = os.environ.get("VEER_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
# Software WebGL on a shared 2-core machine: with viser's environment map the first frames
# took ~20 s (every Playwright click waited for the page to be "stable"); the app's lite
# rendering (no environment map, no shadows) draws at ~30-50 frames/s at once.
INSTALL_HINT = "apt-get install -y chromium (or set VEER_CHROMIUM=/path/to/chromium)"
STARTUP_TIMEOUT_S = 60.0
#: The config every test starts from (the scenario's own).
BASE_CONFIG = {"mode": "full", "law": "dls", "enabled": True}


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """Poll ``predicate`` every 50 ms until it returns a truthy value; fail after timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def chromium_path() -> str:
    """The Chromium executable; fails (or skips with VEER_SKIP_BROWSER=1) when missing."""
    found = shutil.which(CHROMIUM) or (CHROMIUM if Path(CHROMIUM).is_file() else None)
    if found is None:
        if os.environ.get("VEER_SKIP_BROWSER") == "1":
            pytest.skip(f"chromium not found at {CHROMIUM} and VEER_SKIP_BROWSER=1")
        pytest.fail(
            f"browser tests need chromium at {CHROMIUM}: {INSTALL_HINT}; "
            "set VEER_SKIP_BROWSER=1 to skip them"
        )
    return found


@dataclass
class Stack:
    """The running service: the hub, its child processes and the scenario's first config."""

    hub: Hub
    procs: Procs
    config: dict[str, Any]

    def config_now(self) -> dict[str, Any]:
        """The controller's config, read with a ``config`` query."""
        reply = self.hub.query("veer/ur5/config")
        if not reply.ok:
            raise AssertionError(f"config query refused: {reply.message}")
        return dict(reply.data)

    def configure(self, changes: dict[str, Any]) -> dict[str, Any]:
        """Apply ``changes`` with a ``config`` query (fails when refused); the new config."""
        reply = self.hub.query("veer/ur5/config", changes)
        if not reply.ok:
            raise AssertionError(f"config {changes} refused: {reply.message} {reply.error}")
        return dict(reply.data)

    def collect(self, kind: str = "telemetry") -> Collector:
        """A Collector of the controller's telemetry (or ``"command"``: joint_command)."""
        key = "veer/ur5/telemetry" if kind == "telemetry" else "veer/ur5/joint_command"
        return Collector(self.hub.session, key, kind)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """sim + controller (--enable) + scripted obstacles on this module's own free port."""
    from transport.session import SessionConfig, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(SessionConfig(listen=(endpoint,)))
    hub = Hub(session, endpoint)
    procs = Procs(tmp_path_factory.mktemp("logs"))
    try:
        client = hub.client_args("ur5")
        procs.start("sim", "sim", "--robot", "ur5", "--scenario", str(SCENARIO), *client)
        procs.start(
            "controller",
            *("controller", "--robot", "ur5", "--scenario", str(SCENARIO), "--enable"),
            *client,
        )
        procs.start("obstacles", "obstacles", "--scenario", str(SCENARIO), *client)
        tel = Collector(session, "veer/ur5/telemetry")
        try:

            def ready() -> bool:
                procs.alive()
                latest = tel.latest
                return latest is not None and latest.supervisor == "OK" and latest.tick_us > 0

            wait_until(ready, STARTUP_TIMEOUT_S, "the controller's first OK tick")
        finally:
            tel.close()
        config = dict(hub.query("veer/ur5/config").data)
        yield Stack(hub, procs, config)
    finally:
        procs.close()
        session.close()


@pytest.fixture(scope="module")
def app(stack: Stack) -> Iterator[Any]:
    """The web app in this process, a zenoh client of the hub, lite rendering."""
    from transport.session import SessionConfig
    from web.app import WebApp, WebConfig

    cfg = WebConfig(
        robot="ur5", name="ur5", connect=(stack.hub.endpoint,), port=free_port(), lite=True
    )
    web = WebApp(cfg, SessionConfig(connect=cfg.connect, mode="client"))
    web.start()
    try:
        wait_until(lambda: web.snapshot().get("telemetry"), STARTUP_TIMEOUT_S, "app telemetry")
        yield web
    finally:
        web.stop()


@pytest.fixture
def fresh(stack: Stack, app: Any) -> Iterator[Stack]:
    """The controller back at the scenario's config and the page's obstacle parked."""
    from web.app import OBSTACLE_START_M

    stack.procs.alive()
    base = {k: stack.config[k] for k in ("k_e", "r0_m")}
    stack.configure({**BASE_CONFIG, **base})
    app.set_obstacle_position(OBSTACLE_START_M)
    wait_until(
        lambda: (t := app.snapshot()["telemetry"]) and (t["mode"], t["law"]) == ("full", "dls"),
        10.0,
        "telemetry back at full/dls",
    )
    yield stack
    stack.procs.alive()


@pytest.fixture(scope="module")
def browser_context(chromium_path: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A headless Chromium context with a fresh user-data-dir (one per module)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=chromium_path,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1400, "height": 850},
        )
        try:
            yield context
        finally:
            context.close()


@pytest.fixture
def screenshot(request: pytest.FixtureRequest) -> Callable[[Any], Path]:
    """Saves a page's screenshot as out/browser/<test name>.png."""

    def _shot(page: Any, suffix: str = "") -> Path:
        OUT.mkdir(parents=True, exist_ok=True)
        path = OUT / f"{request.node.name}{suffix}.png"
        page.screenshot(path=str(path))
        return path

    return _shot
