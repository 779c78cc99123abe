"""Issue 20 item 3b: teleoperation — the operator drives, the dead-man stops the vessel when
the commands stop, the safety layer stays in charge, and the API answers honestly."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from console.gnc.stack import Mode
from console.missions.scenario import load_scenario
from console.runtime.commands import CommandError, Teleop, from_dict, validate, CommandContext
from console.runtime.session import Session


def _session():
    s = Session.simulated(load_scenario("open-water"), seed=0)
    for _ in range(60):          # 1.2 s: a fix, the mission planned and started
        s.loop.step()
    return s


def _drive(s, seconds, v, rate=0.0, frame="world", every=0.1):
    """Send a teleop command every ``every`` s of simulated time for ``seconds``."""
    st, lp = s.stack, s.loop
    t_end = s.backend.t + seconds
    next_cmd = s.backend.t
    while s.backend.t < t_end - 1e-9:
        if s.backend.t >= next_cmd - 1e-9:
            st.teleop(s.backend.t, np.array(v, float), rate, frame)
            next_cmd += every
        lp.step()


def test_teleop_drives_ends_the_mission_and_the_deadman_stops_it():
    s = _session()
    st = s.stack
    assert st.mode == Mode.FOLLOWING
    p0 = s.backend.state.eta.copy()
    _drive(s, 6.0, (0.0, 0.2))                      # across the basin, +y
    assert st.mode == Mode.TELEOP and st.mission is None
    assert any(e.kind == "teleop" and "mission ended" in e.message for e in st.events)
    p1 = s.backend.state.eta.copy()
    assert p1[1] - p0[1] > 0.5 and abs(p1[0] - p0[0]) < 0.3, (p0, p1)
    t_last = st._teleop_cmd[0]
    # silence: the dead-man fires at the control rate, the command is zero at once
    while not any(e.kind == "teleop_deadman" for e in st.events):
        s.loop.step()
        assert s.backend.t - t_last < 1.0
    dead = next(e for e in st.events if e.kind == "teleop_deadman")
    assert dead.t - t_last <= st.config.teleop.deadman_s + 0.021
    assert np.all(st.guidance.velocity_xy == 0.0)
    for _ in range(400):                            # 8 s: the vessel comes to rest, holds
        s.loop.step()
    v = s.backend.truth_velocity_world()
    assert float(np.hypot(*v)) < 0.02
    assert st.mode == Mode.TELEOP
    # a new mission ends teleoperation
    st.set_mission(np.array([[20.0, 3.2]]), s.backend.t)
    s.loop.step()
    assert st.mode in (Mode.WAITING, Mode.FOLLOWING)


def test_teleop_body_frame_turn_rate_and_limits():
    s = _session()
    st = s.stack
    psi0 = float(s.backend.state.eta[2])
    _drive(s, 4.0, (5.0, 0.0), rate=math.radians(500.0), frame="body")
    tc = st.config.teleop
    _, v, r, frame = st._teleop_cmd
    assert frame == "body" and np.hypot(*v) == pytest.approx(tc.max_speed_mps)
    assert r == pytest.approx(math.radians(tc.max_rate_dps))
    # the heading reference turned at the clamped rate (4 s, less one guidance tick)
    turned = (st._teleop_psi - psi0 + math.pi) % (2 * math.pi) - math.pi
    assert math.radians(tc.max_rate_dps) * 3.5 <= turned <= math.radians(tc.max_rate_dps) * 4.1
    with pytest.raises(Exception, match="frame"):
        st.teleop(s.backend.t, np.zeros(2), 0.0, "north")
    with pytest.raises(Exception, match="finite"):
        st.teleop(s.backend.t, np.array([np.nan, 0.0]), 0.0)


def test_teleop_into_the_wall_is_stopped_by_the_safety_layer():
    s = _session()
    _drive(s, 25.0, (0.0, -0.25))                   # straight at the basin's side wall (y = 0)
    assert not s.backend.collided
    assert any(e.kind == "safety_stop" or e.kind == "safety_slow" for e in s.stack.events), \
        [e.kind for e in s.stack.events]
    assert s.backend.min_clearance_m > 0.05


def test_teleop_commands_are_checked_and_round_trip():
    c = Teleop((0.1, -0.2), 5.0, "body")
    assert from_dict(c.to_dict()) == c
    ctx = CommandContext(snapshot=None)
    for bad, msg in [(Teleop((math.inf, 0.0)), "finite"), (Teleop((0.0, 0.0), 0.0, "north"), "frame"),
                     (Teleop(("a", 0.0)), "numbers")]:
        with pytest.raises(CommandError, match=msg):
            validate(bad, ctx)
    with pytest.raises(CommandError):
        from_dict({"kind": "teleop", "args": {"velocity": [1.0]}})


@pytest.mark.xdist_group("realtime")
def test_api_teleop_in_real_time_and_the_deadman_within_half_a_second():
    """The console at real-time speed: a client drives at 10 Hz, goes silent, and the state
    shows a zero velocity command within 0.5 s of its last command."""
    import warnings

    from console.api.app import create_app
    from console.live.runtime import ConsoleRuntime

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    rt = ConsoleRuntime("open-water", speed=1.0)
    rt.start()
    try:
        with TestClient(create_app(rt)) as c:
            t0 = time.monotonic()
            while c.get("/api/state").json()["mode"] != "following":
                assert time.monotonic() - t0 < 20
                time.sleep(0.05)
            for _ in range(15):
                r = c.post("/api/teleop", json={"velocity": [0.0, 0.15], "rate_dps": 0.0})
                assert r.status_code == 200, r.text
                assert r.json()["mode"] == "teleop" and r.json()["deadman_s"] == 0.3
                time.sleep(0.1)
            # (a loaded machine may leave > 0.3 s between two of those, and the dead-man is
            # right to fire then: check the command right after one)
            assert c.post("/api/teleop", json={"velocity": [0.0, 0.15]}).status_code == 200
            last = time.monotonic()
            s = c.get("/api/state").json()
            assert s["mode"] == "teleop"
            assert s["velocity_cmd"]["vy"] == pytest.approx(0.15) or time.monotonic() - last > 0.3
            while True:
                s = c.get("/api/state").json()
                if s["velocity_cmd"]["vx"] == 0.0 and s["velocity_cmd"]["vy"] == 0.0:
                    break
                assert time.monotonic() - last < 0.5, s["velocity_cmd"]
                time.sleep(0.01)
            assert any(e["kind"] == "teleop_deadman" for e in s["events"])
            # STOP holds: a teleop command after it does not move the vessel again
            assert c.post("/api/stop").status_code == 200
            for _ in range(3):
                c.post("/api/teleop", json={"velocity": [0.2, 0.0]})
                time.sleep(0.05)
            s = c.get("/api/state").json()
            assert s["stopped"] is True
            assert rt.backend.f_cmd.tolist() == [0.0, 0.0, 0.0]
            for body, code in [({"velocity": [0.1]}, 422), ({"velocity": [0.1, 0.0], "frame": "x"}, 422),
                               ({"velocity": [0.1, 0.0], "rate_dps": "fast"}, 422)]:
                assert c.post("/api/teleop", json=body).status_code == code
    finally:
        rt.shutdown()


@pytest.mark.xdist_group("realtime")
def test_browser_teleop_page_drives_and_a_silent_browser_stops_the_vessel_within_half_a_second(tmp_path):
    """The /teleop page in Debian's chromium: a held key drives the vessel; the tab closed with
    the key still down (no key-up, no last zero command) — the dead-man stops it."""
    import shutil

    import httpx

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Debian's chromium is not installed (apt-get install chromium); .ci/run installs it")
    from playwright.sync_api import sync_playwright

    from console.apps.server import ConsoleServer
    from test_browser import CHROME_ARGS, free_port_pair

    srv = ConsoleServer(scenario="open-water", port=free_port_pair(), quiet=True, speed=1.0)
    srv.start()
    srv.wait_ready()

    def state():
        return httpx.get(f"{srv.url}/api/state", timeout=5).json()

    try:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=chromium, headless=True, args=CHROME_ARGS)
            page = b.new_page(viewport={"width": 1000, "height": 420})
            page.goto(f"{srv.url}/teleop")
            t0 = time.monotonic()
            while state()["pose"] is None:
                assert time.monotonic() - t0 < 20
                time.sleep(0.05)
            x0 = state()["pose"]["x"]
            page.keyboard.down("KeyD")                  # world +x, held
            time.sleep(2.0)
            s = state()
            assert s["mode"] == "teleop" and s["velocity_cmd"]["vx"] > 0.1, s["velocity_cmd"]
            assert page.locator("#link").inner_text() == "driving"
            page.screenshot(path=str(tmp_path / "teleop.png"))
            page.close()                                # silent: no key-up reaches the console
            closed = time.monotonic()
            while True:
                s = state()
                if s["velocity_cmd"]["vx"] == 0.0 and s["velocity_cmd"]["vy"] == 0.0:
                    break
                assert time.monotonic() - closed < 0.5, s["velocity_cmd"]
                time.sleep(0.01)
            assert s["pose"]["x"] > x0 + 0.1
            b.close()
    finally:
        srv.stop()
