"""Fixtures of the browser tests: a fake controller process, the web app, headless Chromium.

Chromium is the system one (``/usr/bin/chromium``, never downloaded). When it is missing the
browser tests FAIL with the install line, unless ``VEER_SKIP_BROWSER=1`` is set (then they
are skipped). Every process a test starts runs in its own session and is killed by its
process group when the test ends, pass or fail; every test gets its own free ports.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "browser"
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
STARTUP_TIMEOUT_S = 30.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


@pytest.fixture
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


def _kill_group(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5.0)
        except ProcessLookupError:
            pass


@pytest.fixture
def zenoh_endpoint() -> str:
    """A fresh loopback endpoint for this test's fake controller."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def fake_controller(zenoh_endpoint: str, tmp_path: Path) -> Iterator[subprocess.Popen]:
    """The fake controller (tests/browser/fake_controller.py) listening on the endpoint."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    log = (tmp_path / "fake.log").open("w")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tests.browser.fake_controller",
            "--listen",
            zenoh_endpoint,
            "--name",
            "ur5",
            "--max-runtime-s",
            "120",
        ],
        cwd=ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        yield proc
    finally:
        _kill_group(proc)
        log.close()


@pytest.fixture
def session(zenoh_endpoint: str, fake_controller: subprocess.Popen) -> Iterator[Any]:
    """A test-side zenoh session connected to the fake controller, once it answers."""
    from transport.session import SessionConfig, open_session

    s = open_session(SessionConfig(connect=(zenoh_endpoint,), mode="peer"))
    try:
        wait_until(lambda: query_json(s, "veer/ur5/fake/log"), STARTUP_TIMEOUT_S, "fake ready")
        yield s
    finally:
        s.close()


@pytest.fixture
def listening_session() -> Iterator[tuple[Any, str]]:
    """A test-side zenoh session listening on its own loopback port, and that endpoint.

    Peers do not relay for each other here (gossip is off), so a test that subscribes to what
    the page publishes lets the page connect to this session directly.
    """
    from transport.session import SessionConfig, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    s = open_session(SessionConfig(listen=(endpoint,), mode="peer"))
    try:
        yield s, endpoint
    finally:
        s.close()


def query_json(session: Any, key: str, timeout_s: float = 1.0) -> Any:
    """The first reply to a GET on ``key`` as JSON, or None."""
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


@pytest.fixture
def make_app(zenoh_endpoint: str, session: Any) -> Iterator[Callable[..., Any]]:
    """Starts web apps in this process, connected to the fake controller; stops them after."""
    from web.app import WebApp, WebConfig

    apps: list[WebApp] = []

    def _make(extra_connect: tuple[str, ...] = (), **options: Any) -> WebApp:
        cfg = WebConfig(
            robot="ur5",
            name="ur5",
            connect=(zenoh_endpoint, *extra_connect),
            port=free_port(),
            lite=True,
            **options,
        )
        app = WebApp(cfg)
        app.start()
        apps.append(app)
        wait_until(lambda: app.snapshot().get("config"), STARTUP_TIMEOUT_S, "app config")
        return app

    try:
        yield _make
    finally:
        for app in apps:
            app.stop()


@pytest.fixture
def browser_context(chromium_path: str, tmp_path: Path) -> Iterator[Any]:
    """A headless Chromium context with a fresh user-data-dir."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"),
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
