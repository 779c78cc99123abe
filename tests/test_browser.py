"""The console in a real browser: Debian's headless Chromium driven by Playwright.

Opens the landing page, clicks the map to set a goal and sees goal and path appear (checked
through /api/state, screenshot saved under out/test-artifacts/), adds a virtual obstacle by
clicking, and presses STOP.
"""

from __future__ import annotations

import shutil
import socket
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).resolve().parents[1] / "out" / "test-artifacts"

pytestmark = [pytest.mark.skipif(
    CHROMIUM is None,
    reason="Debian's chromium is not installed (apt-get install chromium); .ci/run installs it",
), pytest.mark.slow]

CHROME_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]


def free_port_pair() -> int:
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p < 65000:
            with socket.socket() as s2:
                try:
                    s2.bind(("127.0.0.1", p + 1))
                except OSError:
                    continue
            return p
    raise RuntimeError("no free port pair")


@pytest.fixture(scope="module")
def console():
    from console.apps.server import ConsoleServer

    port = free_port_pair()
    srv = ConsoleServer(scenario="open-water", port=port, quiet=True, speed=1.0)
    srv.start()
    srv.wait_ready()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROME_ARGS)
        yield b
        b.close()


def state(console) -> dict:
    return httpx.get(f"{console.url}/api/state", timeout=5).json()


def wait_state(console, pred, timeout=90.0) -> dict:  # a loaded page answers late
    t0 = time.monotonic()
    while True:
        s = state(console)
        if pred(s):
            return s
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"state condition not reached; last state: { {k: s.get(k) for k in ('mode', 'goal', 'message', 'stopped')} }")
        time.sleep(0.2)


LOW_RES = "?fixedDpr=0.5"
"""The console page's option for a machine without a GPU: the 3-D view at half resolution (a
quarter of the pixels to draw in software, ~3x the frame rate here). The tests' pages use it;
what they click and read is the same at any resolution."""

BROWSER_TIMEOUT_MS = 120_000
"""Bound of every page action: a software-rendered WebGL page on two busy cores can take tens
of seconds to answer a click (the actions return as soon as the page does)."""


def open_console(browser, console):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(BROWSER_TIMEOUT_MS)
    page.goto(console.url + "/" + LOW_RES, wait_until="domcontentloaded")
    # the landing page passed the option on to the viewer frame
    assert "fixedDpr=0.5" in (page.locator("#viewer").get_attribute("src") or "")
    frame = page.frame_locator("#viewer")
    frame.locator("canvas").first.wait_for(state="visible")
    # the scene and the GUI arrive over the viewer's websocket: wait for the GUI's controls
    frame.get_by_label("click mode").first.wait_for(state="visible")
    return page, frame


def click_canvas_at_home(page, frame):
    canvas = frame.locator("canvas").first
    box = canvas.bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)


def click_until(page, frame, console, pred, tries: int = 3, wait_s: float = 30.0) -> dict:
    """Click the map's centre until ``pred(state)`` holds, as an operator clicks again when
    nothing happened: a software-rendered page on two loaded cores can drop a click (CI at
    load 9: one click, no obstacle in 90 s, while the page answered other input)."""
    for k in range(tries):
        click_canvas_at_home(page, frame)
        try:
            return wait_state(console, pred, timeout=wait_s if k < tries - 1 else 90.0)
        except AssertionError:
            if k == tries - 1:
                raise
    raise AssertionError("unreachable")


def select_click_mode(frame, label: str, console=None):
    """Pick a click mode in the viewer's GUI dropdown, as an operator would; with
    ``console``, wait until the server has the choice (a click on the water acts by it)."""
    frame.get_by_label("click mode").first.click()
    frame.get_by_role("option", name=label).first.click()
    if console is None:
        time.sleep(0.5)
        return
    t0 = time.monotonic()
    while console.view.handles["click_mode"].value != label:
        assert time.monotonic() - t0 < 60, "the click mode did not reach the server"
        time.sleep(0.05)


@pytest.mark.xdist_group("browser")  # one Chromium at a time: two at once on 2 cores
def test_click_sets_goal_and_path_appears(browser, console):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, frame = open_console(browser, console)
    before = state(console)
    home = console.view.home_xy
    s = click_until(page, frame, console, lambda s: s["goal"] is not None and s["path"]
                    and np.hypot(s["goal"]["x"] - home[0], s["goal"]["y"] - home[1]) < 0.5)
    assert s["goal"] != before["goal"]
    assert len(s["path"]) >= 2
    # the path ends at the clicked goal
    assert np.hypot(s["path"][-1][0] - s["goal"]["x"], s["path"][-1][1] - s["goal"]["y"]) < 0.2
    time.sleep(1.0)
    page.screenshot(path=str(ARTIFACTS / "console-goal.png"))
    page.close()


@pytest.mark.xdist_group("browser")  # one Chromium at a time: two at once on 2 cores
def test_click_adds_virtual_obstacle_then_stop(browser, console):
    # the goal test before sent the boat to the map's centre, where this test clicks; an
    # obstacle on the vessel is refused (issue 17), so the run starts over: the boat at its
    # start, the centre clear
    console.runtime.reset()
    console.runtime.wait_for(lambda s: s.t < 5.0 and s.pose is not None
                             and np.hypot(*(s.pose[:2] - console.view.home_xy)) > 3.0, 60)
    page, frame = open_console(browser, console)
    n0 = len(state(console)["obstacles"])
    select_click_mode(frame, "add virtual obstacle", console)
    s = click_until(page, frame, console, lambda s: len(s["obstacles"]) > n0)
    ob = s["obstacles"][-1]
    assert ob["virtual"] and ob["source"] == "operator"
    home = console.view.home_xy
    assert np.hypot(ob["center"][0] - home[0], ob["center"][1] - home[1]) < 1.0
    page.screenshot(path=str(ARTIFACTS / "console-obstacle.png"))
    page.locator("#stop-button").click()
    s = wait_state(console, lambda s: s["stopped"], timeout=30)
    assert s["stopped"]
    assert np.all(console.runtime.backend.f_cmd == 0)
    page.screenshot(path=str(ARTIFACTS / "console-stopped.png"))
    page.close()
