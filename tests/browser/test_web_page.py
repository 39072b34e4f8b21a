"""The web page in headless Chromium against the REAL service over real Zenoh.

One module-wide stack (tests/browser/conftest.py): sim, controller (enabled) and scripted
obstacles as processes, the web app in this process. Each test opens its own page, acts on
it like a person (clicks, keys, a real gizmo drag with the mouse) and checks what the
CONTROLLER reports (its ``config`` query, its telemetry and joint commands) and the app's
own scene state, not pixels. Every test saves a screenshot under out/browser/.
"""

from __future__ import annotations

import io
import itertools
import math
import re
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from PIL import Image

from tests.browser.conftest import SCENARIO, Stack, wait_until
from transport.messages import GoalRequest, decode_reply, encode

PAGE_TIMEOUT_MS = 45_000
#: How far the drag test pulls the obstacle along +x, m (from 0.45 m in front of the tool).
PUSH_M = 0.33
GREEN = [40, 180, 60]
#: Tolerance of the acceleration check, rad/s per tick (float rounding of the wire format).
DDQ_TOL = 1e-6
#: Joint states further apart than this (sim stamps, s; one period is 0.002 s) make a gap.
STATE_GAP_S = 0.003
#: Ticks published further apart than this (s): a state may have arrived late (the hub in
#: this process routes every message) and restarted the limit.
PUBLISH_GAP_S = 0.012


@pytest.fixture
def page(browser_context: Any, app: Any, fresh: Stack) -> Iterator[Any]:
    """A page on the app once its controls are shown; closed (and its panel gone) after."""
    wait_until(lambda: app.snapshot()["clients"] == 0, 10.0, "no page left open")
    p = browser_context.new_page()
    try:
        p.goto(app.url)
        p.locator("canvas").first.wait_for(timeout=PAGE_TIMEOUT_MS)
        p.get_by_role("button", name="Start").wait_for(timeout=PAGE_TIMEOUT_MS)
        wait_until(lambda: app.snapshot()["unlocked"] == 1, 10.0, "the panel")
        yield p
    finally:
        p.close()


def control_id(page: Any, label: str) -> str:
    """The DOM id of the input a GUI label belongs to."""
    pattern = re.compile(rf"^{re.escape(label)}$")
    return page.locator("label").filter(has_text=pattern).first.get_attribute("for")


def slider_thumb(page: Any, label: str) -> Any:
    return page.locator(f'[id="{control_id(page, label)}"] [role="slider"]')


def choose(page: Any, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown ``label``, as a person would."""
    page.locator(f'[id="{control_id(page, label)}"]').click()
    page.get_by_role("option", name=option, exact=True).click()


def panel_controls(app: Any) -> dict[str, Any]:
    (controls,) = app.snapshot()["controls"].values()
    return controls


def _z_axis(pose: list[float]) -> np.ndarray:
    """The z axis of a pose (x, y, z, qw, qx, qy, qz), (3,)."""
    w, x, y, z = pose[3:]
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _tilt_deg(pose: list[float], z0: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(_z_axis(pose) @ z0, -1.0, 1.0))))


def test_page_loads_with_canvas_robot_and_one_object_per_region(
    app: Any, page: Any, stack: Stack, screenshot: Any
) -> None:
    robot = app.robot
    tel = stack.collect()
    try:
        latest = wait_until(lambda: tel.latest, 5.0, "telemetry")
    finally:
        tel.close()
    # The robot drawn is the simulated one: its q follows the controller's telemetry.
    wait_until(lambda: np.allclose(app.snapshot()["q"], latest.q, atol=0.05), 5.0, "robot at sim q")
    time.sleep(1.0)  # let the canvas draw a few frames
    screenshot(page)
    state = app.snapshot()
    assert state["robot"] == "ur5"
    assert set(state["regions"]) == set(robot.region_names)
    assert all(r["kind"] == "capsule" for r in state["regions"].values())  # UR5: capsules
    assert all(r["color"] == GREEN for r in state["regions"].values())  # nothing near
    # Every region object sits on the arm at the drawn q.
    robot.update(np.array(state["q"]))
    a, b = (np.asarray(x) for x in robot.region_segments())
    for k, name in enumerate(robot.region_names):
        np.testing.assert_allclose(state["regions"][name]["position"], (a[k] + b[k]) / 2, atol=1e-9)
    assert state["telemetry"]["law"] == stack.config_now()["law"] == "dls"
    assert len(state["telemetry"]["ref_pose"]) == 7
    assert "scripted/parked" in state["obstacles"]
    # The 3-D canvas really rendered something (not one flat colour).
    png = page.locator("canvas").first.screenshot()
    colours = Image.open(io.BytesIO(png)).convert("RGB").getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 200


def test_every_labelled_control_is_present(
    app: Any, page: Any, stack: Stack, screenshot: Any
) -> None:
    for name in ("Full", "Reduced", "Start", "Pause", "Reset", "Go", "Download CSV"):
        assert page.get_by_role("button", name=name, exact=True).count() == 1, name
    labels = ("Mode", "Law", "Solver", "k_e", "Influence radius", "Scenario", "Obstacle radius")
    for label in labels:
        assert control_id(page, label), label
    assert page.get_by_text("Compare", exact=True).count() >= 1
    k_e = stack.config["k_e"]
    assert float(slider_thumb(page, "k_e").get_attribute("aria-valuenow")) == k_e
    r0 = float(slider_thumb(page, "Influence radius").get_attribute("aria-valuenow"))
    assert r0 == pytest.approx(stack.config["r0_m"])
    solver = page.locator(f'[id="{control_id(page, "Solver")}"]')
    assert solver.is_disabled()  # DLS takes no solver
    page.locator(f'[id="{control_id(page, "Law")}"]').click()
    options = page.get_by_role("option")
    options.first.wait_for(timeout=5000)
    assert [t.strip() for t in options.all_inner_texts()] == ["DLS", "QP", "HQP", "mink"]
    screenshot(page)
    page.get_by_role("option", name="QP", exact=True).click()
    wait_until(lambda: stack.config_now()["law"] == "qp", 10.0, "the controller on qp")
    wait_until(lambda: not solver.is_disabled(), 10.0, "solver enabled for QP")
    assert stack.config_now()["solver"] in app.solvers
    page.locator(f'[id="{control_id(page, "Scenario")}"]').click()
    names = [t.strip() for t in page.get_by_role("option").all_inner_texts()]
    assert names[0] == "(none)" and "paper-test1" in names


def test_reduced_switches_the_controller_and_keeps_the_tool_tilt_within_1_deg(
    app: Any, page: Any, stack: Stack, screenshot: Any
) -> None:
    tel = stack.collect()
    try:
        page.get_by_role("button", name="Reduced", exact=True).click()
        wait_until(lambda: stack.config_now()["mode"] == "reduced", 10.0, "config reduced")
        first = wait_until(
            lambda: next((t for t in tel.update() if t.mode == "reduced"), None),
            10.0,
            "reduced telemetry",
        )
        z0 = _z_axis(first.tool_pose)
        samples: list[Any] = []

        def moved() -> bool:  # at least 3 s and 5 cm of travel (the demo may be at an end)
            samples.extend(t for t in tel.update() if t.seq > first.seq)
            p = np.array([t.tool_pose[:3] for t in samples]).reshape(-1, 3)
            travel = float(np.linalg.norm(np.ptp(p, axis=0))) if len(p) else 0.0
            return len(samples) > 300 and time.monotonic() - t0 > 3.0 and travel > 0.05

        t0 = time.monotonic()
        wait_until(moved, 12.0, "the tool moving 5 cm in Reduced mode")
    finally:
        tel.close()
    page.get_by_text(re.compile(r"Mode\s+reduced")).first.wait_for(timeout=PAGE_TIMEOUT_MS)
    assert len(samples) > 300
    assert all(t.mode == "reduced" for t in samples)
    tilts = [_tilt_deg(t.tool_pose, z0) for t in samples]
    travel = np.ptp(np.array([t.tool_pose[:3] for t in samples]), axis=0)
    print(f"reduced: {len(samples)} samples, max tilt {max(tilts):.3f} deg, travel {travel} m")
    assert max(tilts) <= 1.0
    assert float(np.linalg.norm(travel)) > 0.05  # it moved while the tilt held
    assert app.snapshot()["config"]["mode"] == "reduced"
    assert app.snapshot()["last_error"] is None
    screenshot(page)


def test_dls_then_qp_switch_live_without_stop_or_acceleration_violation(
    app: Any, page: Any, stack: Stack, screenshot: Any
) -> None:
    from controller.sim.scenario import load_scenario

    stack.configure({"law": "hqp"})
    wait_until(lambda: panel_controls(app)["Law"] == "HQP", 10.0, "page shows HQP")
    dt = load_scenario(SCENARIO).dt_s
    ddq_max = np.asarray(app.robot.ddq_max_rad_s2) * np.ones(app.robot.nq)
    tel, cmd = stack.collect(), stack.collect("command")
    try:
        tel.clear()
        cmd.clear()
        # An HQP command collected first: on a loaded machine the subscription's first
        # sample could otherwise arrive after the switch below.
        wait_until(lambda: any(c.law == "hqp" for c in cmd.update()), 10.0, "an hqp command")
        choose(page, "Law", "DLS")
        wait_until(lambda: any(t.law == "dls" for t in tel.update()), 10.0, "dls telemetry")
        time.sleep(1.0)
        choose(page, "Law", "QP")
        wait_until(lambda: stack.config_now()["law"] == "qp", 10.0, "config qp")
        wait_until(lambda: any(t.law == "qp" for t in tel.update()), 10.0, "qp telemetry")
        time.sleep(1.5)
        tel.update()
        cmd.update()
        tels, cmds = list(tel.items), list(cmd.items)
    finally:
        tel.close()
        cmd.close()
    laws = [c.law for c in cmds]
    assert laws[0] == "hqp" and "dls" in laws and laws[-1] == "qp"
    states = {t.supervisor for t in tels}
    # STALE_STATE / STALE_OBSTACLES can happen on a loaded 2-core machine (a late state or
    # obstacle message); a protective stop or a failed law must not.
    assert not states & {"PROTECTIVE_STOP", "LAW_FAILURE"}, states
    stops = {t.counters.get("protective_stops", 0) for t in tels}
    assert len(stops) == 1, stops  # no protective stop while switching
    # Acceleration: consecutive ticks' dq (telemetry dq is the command). A state arriving
    # more than state_timeout_s (0.02 s) after the last restarts the limit from the measured
    # velocity (controller/service.py): a pair with a gap in the input (a skipped or late
    # state: sim stamps further apart than STATE_GAP_S, an idle telemetry between, a gap the
    # controller counted in state_gaps) is not held to the one-tick bound; the count of those
    # is reported.
    stamp_of = {tuple(c.dq): c.state_stamp for c in cmds}
    worst, pairs, gaps, bad = 0.0, 0, 0, []
    for prev, nxt in itertools.pairwise(tels):
        if nxt.seq != prev.seq + 1 or prev.tick_us == 0.0 or nxt.tick_us == 0.0:
            continue  # lost on the way, or an idle telemetry: no pair to compare
        s0, s1 = stamp_of.get(tuple(prev.dq)), stamp_of.get(tuple(nxt.dq))
        skipped = nxt.counters["skipped_states"] - prev.counters["skipped_states"]
        # The controller's own count of states that came past state_timeout: such a gap can
        # hide from the stamps (the control thread stalled between a tick and its telemetry).
        reset = nxt.counters["state_gaps"] - prev.counters["state_gaps"]
        late = nxt.stamp - prev.stamp > PUBLISH_GAP_S
        if s0 is None or s1 is None or s1 - s0 > STATE_GAP_S or skipped or reset or late:
            gaps += 1
            continue
        pairs += 1
        step = np.abs(np.subtract(nxt.dq, prev.dq))
        worst = max(worst, float((step / (ddq_max * dt)).max()))
        if not np.all(step <= ddq_max * dt + DDQ_TOL):
            bad.append(
                (prev.law, nxt.law, round(s1 - s0, 4), round(nxt.stamp - prev.stamp, 4), step.max())
            )
    print(
        f"law switch: {len(tels)} telemetry, {pairs} tick pairs checked, {gaps} after a gap, "
        f"worst |ddq|/limit {worst:.3f}, supervisor states {sorted(states)}"
    )
    assert not bad, bad[:10]
    assert pairs > 300
    screenshot(page)


def test_invalid_k_e_shows_the_controllers_error_and_the_slider_snaps_back(
    app: Any, page: Any, stack: Stack, screenshot: Any
) -> None:
    k_e = stack.config["k_e"]
    thumb = slider_thumb(page, "k_e")
    assert float(thumb.get_attribute("aria-valuenow")) == k_e
    thumb.focus()
    page.keyboard.press("Home")  # k_e = 0: outside the controller's (0, 50]
    error = page.get_by_text(re.compile(r"refused.*k_e")).first
    error.wait_for(timeout=PAGE_TIMEOUT_MS)
    assert "(0, 50]" in error.inner_text()
    wait_until(lambda: float(thumb.get_attribute("aria-valuenow")) == k_e, 10.0, "snap back")
    assert panel_controls(app)["k_e"] == k_e
    assert stack.config_now()["k_e"] == k_e  # the controller kept its value
    assert "k_e" in app.snapshot()["last_error"]
    screenshot(page)


def test_a_run_under_two_laws_fills_two_compare_rows(
    app: Any, page: Any, stack: Stack, screenshot: Any
) -> None:
    rows0 = len(app.snapshot()["compare_rows"])
    start = page.get_by_role("button", name="Start", exact=True)
    for law, label, other in (("dls", "DLS", "QP"), ("qp", "QP", "DLS")):
        if app.snapshot()["telemetry"]["law"] != law:
            choose(page, "Law", label)
            wait_until(lambda law=law: app.snapshot()["telemetry"]["law"] == law, 10.0, law)
        start.click()
        wait_until(
            lambda: (app.snapshot()["compare_live"] or {}).get("samples", 0) > 500, 15.0, "run"
        )
        choose(page, "Law", other)  # a law change ends the run: one row
        n = rows0
        wait_until(lambda n=n: len(app.snapshot()["compare_rows"]) > n, 10.0, "a row")
        rows0 = len(app.snapshot()["compare_rows"])
    rows = app.snapshot()["compare_rows"][-2:]
    assert [r["law"] for r in rows] == ["dls", "qp"]
    print("compare rows:", rows)
    assert all(r["scenario"] == "web-test" and r["samples"] > 500 for r in rows), rows
    assert all(0.0 < r["tick_p99_us"] < 50_000 for r in rows), rows
    assert all(r["min_dist_m"] is None or r["min_dist_m"] > 0.03 for r in rows), rows
    page.get_by_role("cell", name="qp", exact=True).first.wait_for(timeout=5000)
    page.get_by_role("cell", name="dls", exact=True).first.wait_for(timeout=5000)
    with page.expect_download(timeout=10_000) as info:
        page.get_by_role("button", name="Download CSV", exact=True).click()
    text = open(info.value.path(), encoding="utf-8").read()
    assert text.splitlines()[0].startswith("scenario,law,solver,mode,samples,min_dist_m")
    assert ",dls,-,full," in text and ",qp," in text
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


def test_dragging_the_obstacle_at_the_tool_reddens_it_and_the_arm_keeps_clear(
    app: Any, page: Any, stack: Stack, screenshot: Any
) -> None:
    # Park the arm: a goal on its line, then it holds there (no back-and-forth).
    goal = np.array([-0.487, 0.12, 0.432])
    data = encode(GoalRequest.new(position=goal.tolist()))
    (reply,) = list(stack.hub.session.get("veer/ur5/goal", payload=data, timeout=10.0))
    assert decode_reply(reply.ok.payload.to_bytes()).ok
    tel = stack.collect()
    try:

        def parked() -> bool:
            t = tel.latest
            return (
                t is not None
                and np.linalg.norm(np.subtract(t.tool_pose[:3], goal)) < 0.005
                and max(abs(v) for v in t.dq) < 1e-3
            )

        wait_until(parked, 20.0, "the arm parked at the goal")
        tool0 = np.array(tel.latest.tool_pose[:3])
        d_safe = stack.config_now()["d_safe_m"]
        start = tool0 + np.array([-0.45, 0.0, 0.0])  # in front of the tool, out of reach
        app.set_obstacle_position(start)
        camera = next(iter(app._server.get_clients().values())).camera
        wait_until(lambda: np.allclose(camera.position, (1.3, -1.5, 1.1), atol=1e-3), 5.0, "cam")
        wait_until(
            lambda: np.allclose(app.snapshot()["web_obstacle"]["position"], start), 5.0, "start"
        )
        time.sleep(0.5)  # the gizmo moved on the page
        state0 = app.snapshot()
        region = state0["influence"]["region"] if state0["influence"] else None
        tel.clear()
        box = page.locator("canvas").first.bounding_box()
        # Grab the gizmo's x arrow (scale 0.25 m) and pull it 0.33 m along +x, at ~0.1 m/s:
        # the obstacle's centre ends 0.12 m in front of where the tool point was, so its
        # surface is closer than d_s to the tool's region unless the arm gives way.
        x0, y0 = _project(start + np.array([0.2, 0.0, 0.0]), camera, box)
        x1, y1 = _project(start + np.array([0.2 + PUSH_M, 0.0, 0.0]), camera, box)
        page.mouse.move(x0 - 5, y0)
        page.mouse.move(x0, y0)  # hover first: the gizmo highlights the arrow under it
        time.sleep(0.2)
        page.mouse.down()
        colours: dict[str, list[list[int]]] = {}
        steps = 60
        for i in range(1, steps + 1):
            page.mouse.move(x0 + (x1 - x0) * i / steps, y0 + (y1 - y0) * i / steps)
            time.sleep(0.05)
            for name, r in app.snapshot()["regions"].items():
                colours.setdefault(name, []).append(r["color"])
        page.mouse.up()
        time.sleep(1.5)
        for name, r in app.snapshot()["regions"].items():
            colours.setdefault(name, []).append(r["color"])
        screenshot(page)
        end = np.array(app.snapshot()["web_obstacle"]["position"])
        samples = tel.update()
        tool1 = np.array(samples[-1].tool_pose[:3])
    finally:
        tel.close()
    # The arm stays parked at the goal: this test runs after those that need it moving.
    assert end[0] == pytest.approx(start[0] + PUSH_M, abs=0.04), end  # dragged at the tool
    np.testing.assert_allclose(end[1:], start[1:], atol=1e-6)  # only along the arrow
    dists = [t.min_dist_m for t in samples if t.min_dist_m is not None]
    print(
        f"drag: obstacle {start.round(3)} -> {end.round(3)}, tool moved "
        f"{np.linalg.norm(tool1 - tool0) * 1000:.0f} mm, min distance {min(dists) * 1000:.1f} mm"
        f" (d_s {d_safe * 1000:.0f} mm)"
    )
    assert min(dists) >= d_safe  # never inside d_s
    states = {t.supervisor for t in samples}
    assert not states & {"PROTECTIVE_STOP", "LAW_FAILURE"}, states  # stale: a loaded machine
    assert tool1[0] - tool0[0] > 0.005  # the arm gave way (+x, away from the obstacle)
    ticks = [t for t in samples if t.min_dist_m is not None]
    closest = min(ticks, key=lambda t: t.min_dist_m).closest_region
    reddest = max(colours[closest], key=lambda c: c[0] - c[1])
    print(f"drag: region {closest} from {colours[closest][0]} to {reddest} at its reddest")
    assert colours[closest][0] == GREEN or region is not None
    # Towards red (green at r0, red at d_s): more red, less green than at the start.
    assert reddest[0] >= GREEN[0] + 60 and reddest[1] < GREEN[1], reddest
    assert colours["A-B"][-1] == GREEN  # the base region stays far


def test_with_a_token_the_controls_appear_only_after_unlocking(
    browser_context: Any, stack: Stack, screenshot: Any
) -> None:
    from tests.integration.netharness import free_port
    from transport.session import SessionConfig
    from web.app import WebApp, WebConfig

    cfg = WebConfig(
        robot="ur5",
        name="ur5",
        connect=(stack.hub.endpoint,),
        port=free_port(),
        lite=True,
        token="s3cret-token",
    )
    with WebApp(cfg, SessionConfig(connect=cfg.connect, mode="client")) as app:
        page = browser_context.new_page()
        try:
            page.goto(app.url)
            page.get_by_role("button", name="Unlock").wait_for(timeout=PAGE_TIMEOUT_MS)
            assert page.get_by_role("button", name="Start").count() == 0
            # viser 1.1.1's text input label points at an id the input does not carry: find
            # it by its class instead (the only text input on the locked page).
            token = page.locator(".mantine-TextInput-input:visible")
            # The first render can show a transient second input for a frame: wait for the
            # locked page to settle on its one token field.
            wait_until(lambda: token.count() == 1, 5.0, "one token input on the locked page")
            token.fill("wrong-token")
            token.press("Enter")
            page.get_by_role("button", name="Unlock").click()
            page.get_by_text(re.compile("Wrong token")).wait_for(timeout=5000)
            assert page.get_by_role("button", name="Start").count() == 0
            token.fill("s3cret-token")
            token.press("Enter")
            page.get_by_role("button", name="Unlock").click()
            page.get_by_role("button", name="Start").wait_for(timeout=PAGE_TIMEOUT_MS)
            assert app.snapshot()["unlocked"] >= 1  # a reconnecting page may hold a second
            screenshot(page)
        finally:
            page.close()


def test_the_update_thread_survives_a_frame_that_viser_fails(app: Any) -> None:
    """viser 1.1 pulses its asyncio.Event from the pushing thread, which can race its event
    loop and raise in our update thread ("deque mutated during iteration"; once it ended
    that thread and froze the page). One failing frame is counted and the next ones come."""
    real_step = app._step
    failed = threading.Event()

    def failing_once() -> None:
        if not failed.is_set():
            failed.set()
            raise RuntimeError("deque mutated during iteration")
        real_step()

    errors = app.snapshot()["frame_errors"]
    app._step = failing_once  # the update thread looks the method up every frame
    try:
        wait_until(failed.is_set, 5.0, "the failing frame")
        steps = app.snapshot()["steps"]
        wait_until(lambda: app.snapshot()["steps"] > steps + 5, 5.0, "frames after it")
    finally:
        del app._step  # the class's method again
    assert app.snapshot()["frame_errors"] == errors + 1


def test_a_page_started_after_the_plan_was_published_gets_it(stack: Stack) -> None:
    """The controller publishes its plan when it plans; a page that joins later (zenoh
    keeps no history for its subscriber) asks the controller's ``plan`` queryable."""
    from tests.integration.netharness import free_port
    from transport.messages import decode_plan
    from transport.session import SessionConfig
    from web.app import WebApp, WebConfig

    replies = list(stack.hub.session.get("veer/ur5/plan", timeout=10.0))
    assert len(replies) == 1 and replies[0].ok is not None
    plan = decode_plan(replies[0].ok.payload.to_bytes())
    assert plan.plan_seq is not None and plan.plan_seq >= 1  # numbered by the controller
    cfg = WebConfig(
        robot="ur5", name="ur5", connect=(stack.hub.endpoint,), port=free_port(), lite=True
    )
    late = WebApp(cfg, SessionConfig(connect=cfg.connect, mode="client"))
    late.start()
    try:
        wait_until(lambda: late.snapshot().get("plan"), 10.0, "the plan on the late page")
        got = late.snapshot()["plan"]
        assert got["raw_points"] == len(plan.raw) and got["curve_points"] == len(plan.curve)
        assert got["length_m"] == plan.length_m and got["duration_s"] == plan.duration_s
    finally:
        late.stop()


def _fake_telemetry(seq: int, plan_seq: int | None) -> bytes:
    """A controller's telemetry on the UR5 (6 joints), announcing plan ``plan_seq``."""
    from transport.messages import Telemetry

    return encode(
        Telemetry.new(
            seq=seq, mode="full", law="dls", solver=None, enabled=True, scenario=None,
            supervisor="ok", min_dist_m=0.2, closest_region=None, slack=0.0, tick_us=100.0,
            solve_us=0.0, tool_error_m=0.0, tool_error_rad=0.0, q=[0.0] * 6, dq=[0.0] * 6,
            tool_pose=[0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0], counters={}, plan_seq=plan_seq,
        )
    )  # fmt: skip


def test_a_page_that_missed_a_replan_asks_for_it(stack: Stack) -> None:
    """A plan is published once, when it changes: a page that did not get the new one (lost
    on the way) sees from the telemetry's ``plan_seq`` that its plan is old, and asks the
    ``plan`` queryable. A fake controller under its own name plays the controller."""
    from tests.integration.netharness import free_port
    from transport.messages import Plan
    from transport.session import SessionConfig
    from web.app import WebApp, WebConfig

    def plan(seq: int, length_m: float) -> bytes:
        line = [[0.4, 0.0, 0.3], [0.4, 0.1, 0.3], [0.4, 0.2, 0.3]]
        return encode(
            Plan.new(raw=line, curve=line, duration_s=2.0, length_m=length_m, goal=line[-1],
                     plan_seq=seq)
        )  # fmt: skip

    session = stack.hub.session
    asked: list[int] = []
    current = [plan(2, 0.25)]  # what the queryable answers

    def answer(query: Any) -> None:
        asked.append(1)
        query.reply("veer/lost/plan", current[0])

    queryable = session.declare_queryable("veer/lost/plan", answer)
    tel_pub = session.declare_publisher("veer/lost/telemetry")
    plan_pub = session.declare_publisher("veer/lost/plan")
    cfg = WebConfig(
        robot="ur5", name="lost", connect=(stack.hub.endpoint,), port=free_port(), lite=True
    )
    page = WebApp(cfg, SessionConfig(connect=cfg.connect, mode="client"))
    page.start()
    seq = itertools.count()

    def shows(length_m: float, plan_seq: int | None, publish: bool = False) -> bool:
        if plan_seq is not None:
            tel_pub.put(_fake_telemetry(next(seq), plan_seq))
        if publish:
            plan_pub.put(plan(1, 0.2))
        time.sleep(0.05)
        return (page.snapshot().get("plan") or {}).get("length_m") == length_m

    try:
        # Plan 1 arrives as published (no telemetry yet: the page asks nothing) ...
        wait_until(lambda: shows(0.2, None, publish=True), 10.0, "plan 1 on the page")
        # ... and telemetry naming plan 1 for longer than the page's query period: still
        # nothing to ask for.
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            assert shows(0.2, 1)
        assert asked == []
        # Plan 2 is never published (lost): the telemetry names it, the page asks for it.
        wait_until(lambda: shows(0.25, 2), 10.0, "plan 2, asked for")
        assert len(asked) >= 1
        # The controller restarts and counts from 1 again: its plan 1 is older by number,
        # but it is the one the telemetry names.
        current[0] = plan(1, 0.3)
        wait_until(lambda: shows(0.3, 1), 10.0, "the restarted controller's plan 1")
    finally:
        page.stop()
        queryable.undeclare()
        tel_pub.undeclare()
        plan_pub.undeclare()
