"""The web page in headless Chromium, against the fake controller over real Zenoh.

Each test starts its own fake controller process and web app (own ports), opens the page,
acts on it like a person (clicks, keys, a real gizmo drag with the mouse) and checks what
reached the controller (the fake's request log), what the page shows and the app's scene
state. Every test saves a screenshot under out/browser/.
"""

from __future__ import annotations

import io
import re
import time
from typing import Any

import numpy as np
import pytest
from PIL import Image

from tests.browser.conftest import query_json, wait_until
from transport.channels import FifoSubscriber
from transport.keys import Keys
from transport.messages import decode_obstacles

PAGE_TIMEOUT_MS = 20_000
LOG_KEY = "veer/ur5/fake/log"


def open_page(context: Any, app: Any) -> Any:
    """A page on the app, once its controls (or the token prompt) are shown."""
    page = context.new_page()
    page.goto(app.url)
    page.locator("canvas").first.wait_for(timeout=PAGE_TIMEOUT_MS)
    if app.cfg.token is None:
        page.get_by_role("button", name="Start").wait_for(timeout=PAGE_TIMEOUT_MS)
        wait_until(lambda: app.snapshot()["unlocked"] == 1, 10.0, "the panel")
    return page


def control_id(page: Any, label: str) -> str:
    """The DOM id of the input a GUI label belongs to."""
    pattern = re.compile(rf"^{re.escape(label)}$")
    return page.locator("label").filter(has_text=pattern).first.get_attribute("for")


def slider_thumb(page: Any, label: str) -> Any:
    return page.locator(f'[id="{control_id(page, label)}"] [role="slider"]')


def fake_log(session: Any) -> dict[str, list[Any]]:
    return query_json(session, LOG_KEY) or {}


def panel_controls(app: Any) -> dict[str, Any]:
    (controls,) = app.snapshot()["controls"].values()
    return controls


def test_page_loads_with_canvas_robot_and_one_object_per_region(
    make_app: Any, browser_context: Any, screenshot: Any
) -> None:
    app = make_app()
    page = open_page(browser_context, app)
    wait_until(lambda: app.snapshot()["telemetry"], 10.0, "telemetry")
    time.sleep(1.0)  # let the canvas draw a few frames
    screenshot(page)
    state = app.snapshot()
    robot = app.robot
    assert set(state["regions"]) == set(robot.region_names)
    assert all(r["kind"] == "capsule" for r in state["regions"].values())  # UR5: capsules
    # Every region object sits on the arm at the home pose and is green (nothing near).
    robot.update(robot.q_home_rad)
    a, b = (np.asarray(x) for x in robot.region_segments())
    for k, name in enumerate(robot.region_names):
        np.testing.assert_allclose(state["regions"][name]["position"], (a[k] + b[k]) / 2, atol=1e-9)
        assert state["regions"][name]["color"] == [40, 180, 60]
    assert state["q"] == pytest.approx(list(robot.q_home_rad))
    assert state["telemetry"]["law"] == "dls"
    # The 3-D canvas really rendered something (not one flat colour).
    png = page.locator("canvas").first.screenshot()
    colours = Image.open(io.BytesIO(png)).convert("RGB").getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 200


def test_every_labelled_control_is_present(
    make_app: Any, browser_context: Any, screenshot: Any
) -> None:
    app = make_app()
    page = open_page(browser_context, app)
    for name in ("Full", "Reduced", "Start", "Pause", "Reset", "Go", "Download CSV"):
        assert page.get_by_role("button", name=name, exact=True).count() == 1, name
    labels = ("Mode", "Law", "Solver", "k_e", "Influence radius", "Scenario", "Obstacle radius")
    for label in labels:
        assert control_id(page, label), label
    assert page.get_by_text("Compare", exact=True).count() >= 1
    assert slider_thumb(page, "k_e").get_attribute("aria-valuenow") == "5"
    assert slider_thumb(page, "Influence radius").get_attribute("aria-valuenow") == "0.15"
    solver = page.locator(f'[id="{control_id(page, "Solver")}"]')
    assert solver.is_disabled()  # DLS takes no solver
    page.locator(f'[id="{control_id(page, "Law")}"]').click()
    options = page.get_by_role("option")
    options.first.wait_for(timeout=5000)
    assert [t.strip() for t in options.all_inner_texts()] == ["DLS", "QP", "HQP", "mink"]
    screenshot(page)
    page.get_by_role("option", name="QP", exact=True).click()
    wait_until(lambda: app.snapshot()["config"].get("law") == "qp", 10.0, "law qp")
    wait_until(lambda: not solver.is_disabled(), 10.0, "solver enabled for QP")
    page.locator(f'[id="{control_id(page, "Scenario")}"]').click()
    names = [t.strip() for t in page.get_by_role("option").all_inner_texts()]
    assert names == ["(none)", "paper-fig4", "paper-test1", "paper-test2", "paper-test3"]


def test_reduced_sends_a_config_change_the_controller_reports_back(
    make_app: Any, browser_context: Any, session: Any, screenshot: Any
) -> None:
    app = make_app()
    page = open_page(browser_context, app)
    assert app.snapshot()["telemetry"]["mode"] == "full"
    page.get_by_role("button", name="Reduced", exact=True).click()
    wait_until(lambda: {"mode": "reduced"} in fake_log(session)["config"], 10.0, "config sent")
    wait_until(
        lambda: (app.snapshot()["telemetry"] or {}).get("mode") == "reduced", 10.0, "telemetry"
    )
    page.get_by_text(re.compile(r"Mode\s+reduced")).first.wait_for(timeout=PAGE_TIMEOUT_MS)
    assert app.snapshot()["config"]["mode"] == "reduced"
    assert app.snapshot()["last_error"] is None
    screenshot(page)


def test_invalid_k_e_shows_the_error_and_the_slider_snaps_back(
    make_app: Any, browser_context: Any, session: Any, screenshot: Any
) -> None:
    app = make_app()
    page = open_page(browser_context, app)
    thumb = slider_thumb(page, "k_e")
    assert thumb.get_attribute("aria-valuenow") == "5"
    thumb.focus()
    page.keyboard.press("Home")  # k_e = 0: outside the controller's (0, 50]
    wait_until(lambda: {"k_e": 0.0} in fake_log(session)["config"], 10.0, "k_e=0 sent")
    error = page.get_by_text(re.compile(r"refused.*k_e")).first
    error.wait_for(timeout=PAGE_TIMEOUT_MS)
    assert "(0, 50]" in error.inner_text()
    wait_until(lambda: thumb.get_attribute("aria-valuenow") == "5", 10.0, "snap back to 5")
    assert panel_controls(app)["k_e"] == 5.0
    assert app.snapshot()["config"]["k_e"] == 5.0
    assert "k_e" in app.snapshot()["last_error"]
    screenshot(page)


def _project(p: np.ndarray, camera: Any, box: dict[str, float]) -> tuple[float, float]:
    """Pixel of world point p (3,) m for viser's perspective camera (vertical fov)."""
    pos, target = np.asarray(camera.position), np.asarray(camera.look_at)
    forward = (target - pos) / np.linalg.norm(target - pos)
    right = np.cross(forward, np.asarray(camera.up_direction))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = p - pos
    t = np.tan(camera.fov / 2.0)
    nx = (d @ right) / ((d @ forward) * t * box["width"] / box["height"])
    ny = (d @ up) / ((d @ forward) * t)
    return box["x"] + (nx + 1) / 2 * box["width"], box["y"] + (1 - ny) / 2 * box["height"]


def test_dragging_the_obstacle_gizmo_publishes_on_obstacles_web(
    make_app: Any,
    browser_context: Any,
    session: Any,
    listening_session: tuple[Any, str],
    screenshot: Any,
) -> None:
    listener, endpoint = listening_session
    app = make_app(extra_connect=(endpoint,))
    page = open_page(browser_context, app)
    start = np.array(app.snapshot()["web_obstacle"]["position"])
    with FifoSubscriber(listener, Keys("ur5").obstacle_source("web")) as sub:
        first = wait_until(lambda: sub.recv(1.0), 5.0, "an obstacles/web message")
        msg = decode_obstacles(first.payload)
        assert msg.frame == "base"
        np.testing.assert_allclose(msg.obstacles[0].position, start, atol=1e-9)
        camera = next(iter(app._server.get_clients().values())).camera
        wait_until(lambda: np.allclose(camera.position, (1.3, -1.5, 1.1), atol=1e-3), 5.0, "camera")
        box = page.locator("canvas").first.bounding_box()
        # Grab the gizmo's x arrow (scale 0.25 m) and pull it 0.2 m further along x.
        x0, y0 = _project(start + np.array([0.2, 0.0, 0.0]), camera, box)
        x1, y1 = _project(start + np.array([0.4, 0.0, 0.0]), camera, box)
        page.mouse.move(x0 - 5, y0)
        page.mouse.move(x0, y0)  # hover first: the gizmo highlights the arrow under it
        time.sleep(0.2)
        page.mouse.down()
        for i in range(1, 11):
            page.mouse.move(x0 + (x1 - x0) * i / 10, y0 + (y1 - y0) * i / 10)
            time.sleep(0.03)
        page.mouse.up()
        wait_until(
            lambda: app.snapshot()["web_obstacle"]["position"][0] > start[0] + 0.1, 5.0, "drag"
        )
        time.sleep(0.3)
        sub.drain()
        latest = decode_obstacles(wait_until(lambda: sub.recv(1.0), 5.0, "after drag").payload)
    moved = np.array(latest.obstacles[0].position)
    assert moved[0] == pytest.approx(start[0] + 0.2, abs=0.05)  # dragged ~0.2 m along x
    np.testing.assert_allclose(moved[1:], start[1:], atol=1e-6)  # only along the arrow
    np.testing.assert_allclose(app.snapshot()["web_obstacle"]["position"], moved, atol=0.02)
    # The (fake) controller received the moved obstacle too.
    seen = wait_until(lambda: fake_log(session)["obstacles"].get("web/web"), 5.0, "fake got it")
    assert seen[0] > start[0] + 0.1
    screenshot(page)


def test_obstacle_near_the_arm_turns_regions_red_and_the_fake_sees_it(
    make_app: Any, browser_context: Any, screenshot: Any
) -> None:
    app = make_app()
    page = open_page(browser_context, app)
    tool = np.array(app.robot.T_world_tool()[:3, 3])
    app.set_obstacle_position(tool + np.array([0.0, 0.0, 0.12]))  # 0.12 m above the tool point
    state = wait_until(
        lambda: (s := app.snapshot())["regions"]["F-G"]["color"] == [230, 30, 30] and s,
        5.0,
        "F-G red",
    )
    assert state["regions"]["F-G"]["distance_m"] < 0.03
    assert state["influence"]["region"] in ("F-G", "E-F")
    assert state["regions"]["A-B"]["color"] == [40, 180, 60]
    tel = wait_until(
        lambda: (t := app.snapshot()["telemetry"]) and t["supervisor"] != "ok" and t,
        5.0,
        "the fake's supervisor banner",
    )
    page.get_by_text(f"Supervisor: {tel['supervisor']}").first.wait_for(timeout=PAGE_TIMEOUT_MS)
    time.sleep(0.5)
    screenshot(page)


def test_go_sends_the_goal_and_draws_the_plan(
    make_app: Any, browser_context: Any, session: Any, screenshot: Any
) -> None:
    app = make_app()
    page = open_page(browser_context, app)
    page.get_by_role("button", name="Go", exact=True).click()
    wait_until(lambda: fake_log(session)["goal"], 10.0, "goal sent")
    expected = np.array(app.robot.T_world_tool()[:3, 3]) + np.array([0.0, 0.3, 0.0])
    np.testing.assert_allclose(fake_log(session)["goal"][0], expected, atol=1e-6)
    plan = wait_until(lambda: app.snapshot()["plan"], 5.0, "plan drawn")
    assert plan["curve_points"] == 40 and plan["raw_points"] == 10
    assert plan["length_m"] == pytest.approx(0.3, abs=1e-6)
    page.get_by_text(re.compile("goal accepted: length_m 0.3")).first.wait_for(timeout=5000)
    screenshot(page)


def test_scenario_start_reset_records_a_compare_row_and_downloads_csv(
    make_app: Any, browser_context: Any, session: Any, screenshot: Any
) -> None:
    app = make_app()
    page = open_page(browser_context, app)
    page.locator(f'[id="{control_id(page, "Scenario")}"]').click()
    page.get_by_role("option", name="paper-test1", exact=True).click()
    wait_until(lambda: {"scenario": "paper-test1"} in fake_log(session)["source"], 10.0, "source")
    wait_until(lambda: app.snapshot()["config"]["scenario"] == "paper-test1", 5.0, "scenario")
    page.get_by_role("button", name="Start", exact=True).click()
    wait_until(lambda: (app.snapshot()["compare_live"] or {}).get("samples", 0) > 40, 10.0, "run")
    page.get_by_role("button", name="Reset", exact=True).click()
    wait_until(lambda: app.snapshot()["compare_rows"], 10.0, "a finished run")
    wait_until(lambda: {"restart": True} in fake_log(session)["source"], 10.0, "restart sent")
    log = fake_log(session)
    assert {"enabled": True} in log["config"] and {"enabled": False} in log["config"]
    assert log["config"][-1] == {"scenario": "paper-test1"}  # replanned last
    np.testing.assert_allclose(log["sim"][-1]["q"], np.deg2rad([0, -90, 90, -90, -90, 0]))
    row = app.snapshot()["compare_rows"][0]
    assert (row["scenario"], row["law"], row["mode"]) == ("paper-test1", "dls", "full")
    assert row["samples"] > 40
    assert 0.0 < row["max_speed_ratio"] <= 0.3 / 3.14 + 1e-6  # the fake sways at <= 0.3 rad/s
    assert 100.0 < row["tick_p99_us"] <= 171.0  # the fake reports 150 +- 20 us
    page.get_by_role("cell", name="paper-test1", exact=True).first.wait_for(timeout=5000)
    with page.expect_download(timeout=10_000) as info:
        page.get_by_role("button", name="Download CSV", exact=True).click()
    text = open(info.value.path(), encoding="utf-8").read()
    assert text.splitlines()[0].startswith("scenario,law,solver,mode,samples,min_dist_m")
    assert "paper-test1,dls,-,full," in text
    screenshot(page)


def test_with_a_token_the_controls_appear_only_after_unlocking(
    make_app: Any, browser_context: Any, screenshot: Any
) -> None:
    app = make_app(token="s3cret-token")
    page = open_page(browser_context, app)
    page.get_by_role("button", name="Unlock").wait_for(timeout=PAGE_TIMEOUT_MS)
    assert page.get_by_role("button", name="Start").count() == 0
    # viser 1.1.1's text input label points at an id the input does not carry: find it by
    # its class instead (the only text input on the locked page).
    token = page.locator(".mantine-TextInput-input:visible")
    assert token.count() == 1
    token.fill("wrong-token")
    token.press("Enter")
    page.get_by_role("button", name="Unlock").click()
    page.get_by_text(re.compile("Wrong token")).wait_for(timeout=5000)
    assert page.get_by_role("button", name="Start").count() == 0
    token.fill("s3cret-token")
    token.press("Enter")
    page.get_by_role("button", name="Unlock").click()
    page.get_by_role("button", name="Start").wait_for(timeout=PAGE_TIMEOUT_MS)
    assert app.snapshot()["unlocked"] == 1
    screenshot(page)
