"""Issue 21 items 1-4: the console as an operator's instrument.

Fast tests of the formatting and alert rules (console/web/instruments.py) on real snapshots,
of the view's feedback line, DW fan, pause labels and 2-D lock without a browser; and one
browser test (Debian's chromium) that reads the readouts after a goal, sees the STOP banner
in the top bar appear and clear on resume, finds the STOP in the event log, and left-drags
the map without tipping it out of the north-up 2-D view.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time

import httpx
import numpy as np
import pytest
import viser

from _helpers import free_port
from console.gnc.types import Event
from console.live.runtime import ConsoleRuntime
from console.web import instruments as ins
from console.web.scene import RUN_CONTINUE, RUN_PAUSE, ConsoleView
from console.web.viewframe import world_to_view


@pytest.fixture(scope="module")
def rt():
    r = ConsoleRuntime("open-water", speed=0, autostart=False)
    yield r
    r.shutdown()


# ----------------------------------------------------------------------------- formatting
def test_numbers_units_and_dashes():
    assert ins.fmt(-0.0004, 2, "m") == "0.00 m"  # never "-0.00"
    assert ins.fmt(1.234, 1, "m/s") == "1.2 m/s"
    assert ins.fmt(None) == ins.fmt(math.nan) == ins.fmt(math.inf) == ins.DASH
    assert ins.deg360(-math.pi / 2) == pytest.approx(270.0)
    assert ins.deg360(2 * math.pi - 1e-5) == 0.0
    assert ins.course_deg([0.0, 0.5]) == pytest.approx(90.0)  # due east
    assert ins.course_deg([0.001, 0.0]) is None  # standing still: no course
    # along the path from the nearest point on: 1 m off the first leg, 3 m + 4 m to go
    path = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    assert ins.remaining_path_m(path, [1.0, 1.0]) == pytest.approx(1.0 + 3.0 + 4.0)
    assert ins.remaining_path_m(path[:1], [1.0, 1.0]) is None
    assert ins.clearance_m(np.array([[3.0, 0.0], [0.0, 2.0]]), [0.0, 0.0], 0.5) == pytest.approx(1.5)
    assert ins.clearance_m(np.zeros((0, 2)), [0.0, 0.0], 0.5) is None
    assert ins.range_bearing_text((0.0, 0.0), (3.0, -3.0), short=True) == "4.24 m · 315°"
    assert ins.scale_bar(0.05) == (5.0, 100.0)  # 5 m drawn 100 px long at 5 cm a pixel
    assert ins.scale_bar(math.nan) == (0.0, 0.0)


def test_nice_ranges_read_well():
    lo, hi = ins.nice_range(np.array([-4e-4, 3e-4]), 0.1)  # today's "0, 0, -0" axis
    assert hi - lo >= 0.1 and lo < 0 < hi
    assert ins.nice_range(np.array([0.0, 98.0]), 0.1) == (0.0, 100.0)
    assert ins.nice_range(np.array([0.15, 0.2]), 0.1, floor=0.0) == (0.0, 0.2)
    assert ins.nice_range(np.array([-1.0, math.nan]), 0.5, floor=0.0)[0] == 0.0
    # kept while the data fits, replaced when it leaves it
    assert ins.nice_range(np.array([0.1, 0.3]), 0.1, current=(0.0, 0.5)) == (0.0, 0.5)
    assert ins.nice_range(np.array([0.1, 0.9]), 0.1, current=(0.0, 0.5)) != (0.0, 0.5)


# ----------------------------------------------------------------------------- alerts
def test_alerts_badge_and_readouts_follow_their_causes(rt):
    snap = rt.snapshot()
    assert [a.key for a in ins.alerts(snap)] == []
    held = dataclasses.replace(snap, stopped=True, mode="following")
    assert ins.mode_badge(held) == ("STOPPED", ins.RED)  # never "following" during STOP
    assert ins.motion_held(held) and not ins.motion_held(snap)
    health = dict(snap.health, navigation=dict(snap.health["navigation"], failsafe=True),
                  safety=dict(snap.health["safety"], latched="predicted collision"))
    many = dataclasses.replace(held, health=health, faults=("lidar: link lost",),
                               recording={"on": True, "name": "x.mcap", "messages": 3})
    keys = [a.key for a in ins.alerts(many)]
    assert keys == ["STOP", "FAILSAFE", "SAFETY", "REC"]
    assert "lidar: link lost" in ins.alerts(many)[1].detail
    failed = dataclasses.replace(snap, recording={"on": False, "last": {
        "name": "y.mcap", "why": "recording FAILED: disk full"}})
    assert [a.key for a in ins.alerts(failed)] == ["REC_ERROR"]
    wd = dict(snap.health["safety"]["watchdog"], running=True, heartbeat_age_s=0.9,
              deadline_s=0.25, tripped=False)
    late = dataclasses.replace(snap, health=dict(snap.health, safety=dict(
        snap.health["safety"], watchdog=wd)))
    assert [a.key for a in ins.alerts(late)] == ["LOOP"]
    assert [a.key for a in ins.alerts(dataclasses.replace(late, paused=True))] == []
    page = ins.instrument_html(many) + ins.alerts_html(ins.alerts(many))
    assert "⛔" not in page and "STOPPED" in page  # no emoji: Debian's chromium has no font
    assert dict(ins.readouts(snap))["position"] == ins.DASH  # no pose before the first tick
    moving = dataclasses.replace(
        snap, mode="following", pose=np.array([2.0, 3.0, -0.1]), velocity=np.array([0.3, 0.0]),
        goal=np.array([10.0, 3.0]), path=np.array([[2.0, 3.0], [10.0, 3.0]]), cross_track_m=-0.0001)
    rows = dict(ins.readouts(moving))
    assert rows["position"] == "x 2.00 N · y 3.00 E m"
    assert rows["speed (SOG)"] == "0.30 m/s" and rows["course / heading"] == "000° / 354°"
    assert rows["to goal"] == "8.00 m · 27 s" and rows["cross-track"] == "0.00 m"
    assert ins.mode_badge(moving) == ("FOLLOWING", ins.GREEN)


def test_event_log_newest_first_filtered_and_reset():
    log = ins.EventLog(keep=4)
    evs = (Event(1.0, "plan", "plan: 3 nodes"), Event(2.0, "operator", "STOP pressed"),
           Event(3.0, "safety_stop", "safety stop: too close"))
    assert log.feed(evs, 3.0) and not log.feed(evs, 3.1)  # seen ones are not added twice
    text = ins.events_html(log.items)
    assert text.index("safety stop: too close") < text.index("STOP pressed") < text.index("plan:")
    only = ins.events_html(log.items, "operator")
    assert "STOP pressed" in only and "plan:" not in only
    assert "STOP pressed" not in ins.events_html(log.items, "alerts")
    log.feed((Event(0.5, "mission", "mission set"),), 0.5)  # time went back: a new run
    assert [e.kind for e in log.items] == ["mission"]


# ----------------------------------------------------------------------------- the view
def test_view_feedback_line_dw_fan_pause_label_and_2d_lock(rt):
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        view = ConsoleView(rt, server)
        h = view.handles
        view._notify("scenario thesis-7.5.1-crossing loaded", error=False)
        view.redraw(force=True)
        assert "loaded" in h["message"].content  # fresh: shown
        view._message_scenario = "thesis-7.5.1-crossing"  # ... then another scenario runs
        view.redraw(force=True)
        assert view.message == "" and h["message"].content == ""
        # the DW fan is not drawn while the thrusters are held at zero
        tr = np.cumsum(np.full((12, 10, 2), 0.05), axis=1) + np.arange(12)[:, None, None] * 0.01
        fan = dataclasses.replace(rt.snapshot(), dw_trajectories=tr.astype(np.float32),
                                  dw_admissible=np.arange(12) % 2 == 0, dw_best=4, dw_phase=(3, 4, 3))
        view._draw_dw(fan)
        assert "/dw/candidates" in h and "/dw/best" in h
        view._draw_dw(dataclasses.replace(fan, stopped=True))
        assert "/dw/candidates" not in h and "/dw/best" not in h
        rt.stop()
        view.redraw(force=True)
        assert "STOP" in h["alerts"].content and "STOPPED" in h["instruments"].content
        rt.resume()
        view.redraw(force=True)
        assert h["alerts"].content == "" and "STOPPED" not in h["instruments"].content
        # after pause the button offers "continue", never "start"
        assert h["pause"].label == RUN_PAUSE
        view._cmd_pause(h)
        assert rt.snapshot().paused and h["pause"].label == RUN_CONTINUE
        view._cmd_pause(h)
        assert not rt.snapshot().paused and h["pause"].label == RUN_PAUSE
        # the 2-D lock's test: straight above (a hair south) is the chart; tilted is not
        look = np.array([3.0, 12.0, 0.0])
        pos, lk = view._home_camera(look, 20.0)
        assert not ConsoleView.tilted(pos, lk)
        assert ConsoleView.tilted(pos + np.array([0.0, -3.0, 0.0]), lk)  # tipped south
        assert ConsoleView.tilted(pos + np.array([0.5, 0.02, 0.0]), lk)  # turned
        # the ruler: two clicks in click mode "measure", range and bearing between them
        h["click_mode"].value = "measure"
        for xy in ((4.0, 3.0), (7.0, 7.0)):
            view.handle_click(world_to_view(np.array(xy), z=10.0), (0.0, 0.0, -1.0))
        assert view.ruler == ((4.0, 3.0), (7.0, 7.0))
        assert view.message == "✓ ruler: 5.00 m, bearing 053° from (4.00, 3.00) to (7.00, 7.00)"
        view.redraw(force=True)
        assert "/plan/ruler" in h and h["/plan/ruler_label"].text == "5.00 m · 053°"
        cell, section = ConsoleView.grid_steps(25.0)
        assert (cell, section) == (1.0, 5.0)
        assert any(k.startswith("/axes/grid_label_x") for k in h)
    finally:
        server.stop()


def test_one_operator_in_control_stop_works_everywhere():
    """Item 5 (token required): the first unlocked browser to command is in control; another
    is refused until it takes control; STOP works from both; a locked one cannot take it."""
    from viser._gui_handles import GuiEvent

    from console.api.auth import AuthPolicy
    from test_auth import FREE, TOKEN, FakeClient, _ray

    rt = ConsoleRuntime("open-water", speed=0)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        view = ConsoleView(rt, server, auth=AuthPolicy(token=TOKEN))
        a, b, c = (FakeClient(server, i) for i in (1, 2, 3))
        for cl in (a, b, c):
            view._on_client_connect(cl)
        assert view.try_unlock(a, TOKEN) and view.try_unlock(b, TOKEN)
        pa, pb = view._unlocked[1], view._unlocked[2]

        def press(ctl, key, client):
            for cb in ctl[key]._impl.update_cb:
                cb(GuiEvent(client=client, client_id=client.client_id, target=ctl[key]))

        assert "nobody in control" in pa["control_note"].content
        np.testing.assert_allclose(view.handle_click(*_ray(FREE), client=a), FREE)  # a takes it
        goal = rt.snapshot().goal
        assert view.handle_click(*_ray((12.0, 4.0)), client=b) is None  # b only watches
        np.testing.assert_allclose(rt.snapshot().goal, goal)
        assert any("in control" in body for _, body in b.notes)
        view.redraw(force=True)
        assert "you are in control" in pa["control_note"].content
        assert "browser #1 is in control" in pb["control_note"].content
        press(pb, "pause", b)
        assert not rt.snapshot().paused  # refused: b is not in control
        press(pb, "stop", b)
        assert rt.snapshot().stopped  # STOP from the watching browser works
        rt.resume()
        press(pb, "take", b)
        assert view._controller == 2 and "took control" in view.message
        press(pb, "pause", b)
        assert rt.snapshot().paused
        press(pa, "pause", a)
        assert rt.snapshot().paused  # a watches now
        with pytest.raises(Exception):
            view.take_control(c)  # c never unlocked
        view._on_client_disconnect(b)
        assert view._controller is None
        press(pa, "pause", a)  # the controller left: a's next command takes control
        assert view._controller == 1 and not rt.snapshot().paused
    finally:
        server.stop()
        rt.shutdown()


# ----------------------------------------------------------------------------- browser
from test_browser import BROWSER_TIMEOUT_MS, CHROMIUM, LOW_RES, browser, console  # noqa: E402,F401


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
@pytest.mark.xdist_group("browser")  # one Chromium at a time: two at once on 2 cores
def test_browser_readouts_banner_event_log_and_2d_lock(browser, console):  # noqa: F811
    page = browser.new_page(viewport={"width": 1280, "height": 720})
    page.set_default_timeout(BROWSER_TIMEOUT_MS)
    try:
        page.goto(console.url + "/" + LOW_RES, wait_until="domcontentloaded")
        frame = page.frame_locator("#viewer")
        frame.locator("canvas").first.wait_for(state="visible")
        frame.get_by_label("click mode").first.wait_for(state="visible")
        home = console.view.home_xy
        start = console.runtime.snapshot().pose
        assert start is not None  # the console fixture's loop has ticked
        start = np.array(start, float)
        r = httpx.post(f"{console.url}/api/goal", json={"x": float(home[0]) + 2.0,
                                                        "y": float(home[1])}, timeout=10)
        assert r.status_code == 200, r.text
        panel = frame.locator('[data-usv="instruments"]').first
        t0 = time.monotonic()
        while True:  # the boat gets under way: a speed over ground, a distance to the goal
            text = panel.inner_text()  # one read of the whole panel (a busy page is slow)
            m = re.search(r"speed \(SOG\)\s+(\d+\.\d\d) m/s", text)
            if m and float(m.group(1)) > 0.03:
                break
            assert time.monotonic() - t0 < 90, text
            time.sleep(0.5)
        s = console.runtime.snapshot()
        assert float(m.group(1)) < 1.0 and "FOLLOWING" in text, text
        x, y = (float(v) for v in re.search(r"x (-?\d+\.\d\d) N · y (-?\d+\.\d\d) E m",
                                             text).groups())
        # the readout is the pose of some moment between the start and now (a loaded page
        # renders late: CI saw it 1.2 m behind at 0.16 m/s), never a pose off that track
        lo, hi = sorted((float(start[0]), float(s.pose[0])))
        assert lo - 0.3 < x < hi + 0.3, (text, start, s.pose)
        lo, hi = sorted((float(start[1]), float(s.pose[1])))
        assert lo - 0.3 < y < hi + 0.3, (text, start, s.pose)
        goal = re.search(r"to goal\s+(\d+\.\d\d) m · ([^\n]+)", text)
        assert goal and 0.0 < float(goal.group(1)) < 30.0 and goal.group(2).endswith(" s"), text
        assert page.locator("#alerts .alert").count() == 0

        # a 60 px left drag does not tip the chart: the browser's camera is put back on top
        box = frame.locator("canvas").first.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx, cy - 60, steps=6)
        page.mouse.up()
        t0 = time.monotonic()
        while True:
            time.sleep(0.5)
            cams = [c.camera for c in console.viser.get_clients().values()]
            if cams and not any(ConsoleView.tilted(c.position, c.look_at) for c in cams):
                break
            assert time.monotonic() - t0 < 20, "the view stayed tilted after a left drag"

        # STOP from the top bar: the banner and the badge; resume: both gone, no stale line
        page.locator("#stop-button").click()
        page.locator("#alerts .alert", has_text="STOP").wait_for(state="visible")
        frame.locator(".usv-mode", has_text="STOPPED").first.wait_for(state="visible")
        # the event log (its latest entries under the instruments) has the operator's STOP
        frame.locator('[data-usv="events"]', has_text="STOP pressed").first.wait_for(
            state="visible")
        httpx.post(f"{console.url}/api/resume", timeout=10)
        page.locator("#alerts .alert").first.wait_for(state="detached")
        t0 = time.monotonic()
        while page.locator("#stop-status").inner_text().strip():
            assert time.monotonic() - t0 < 30, page.locator("#stop-status").inner_text()
            time.sleep(0.3)
        frame.locator(".usv-mode", has_text="STOPPED").first.wait_for(state="detached")
    finally:
        page.close()
