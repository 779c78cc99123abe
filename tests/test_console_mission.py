"""Missions in the console (issue 18 item 6): numbered waypoint markers, drag to move, click to
insert, delete, the mission list with the current item highlighted, zones drawn and drawn by
clicks.

The view logic is driven server-side (ConsoleView methods, synthetic rays) on a real runtime;
one test drags a marker in Debian's headless Chromium and sees the new route in /api/state.
"""

from __future__ import annotations

import math
import time
import types

import numpy as np
import pytest
from _helpers import free_port as _free_port  # noqa: E402,I001

from test_browser import CHROMIUM, browser, console  # noqa: F401 - the browser test's fixtures

from console.live.runtime import CommandError, ConsoleRuntime
from console.web import instruments as ins
from console.web import viewframe as vf
from console.web.scene import (
    C_KEEP_OUT,
    ConsoleView,
    hatch_segments,
    insert_index,
    mission_active,
    zone_dicts,
)

viser = pytest.importorskip("viser")


# ------------------------------------------------------------------------------ pure parts
def test_insert_index_nearest_leg_or_append():
    pts = [(2, (0.0, 0.0)), (3, (10.0, 0.0)), (5, (10.0, 10.0))]
    assert insert_index(pts, (5.0, 0.3)) == 3            # on the leg 2 -> 3
    assert insert_index(pts, (10.4, 6.0)) == 5           # on the leg 3 -> 5
    assert insert_index(pts, (5.0, 5.0)) is None         # far from every leg: append
    assert insert_index(pts, (-3.0, 0.2)) is None        # no leg before the first point ...
    assert insert_index(pts, (-3.0, 0.2), start=(-6.0, 0.0)) == 2  # ... unless from the vessel
    assert insert_index([], (1.0, 1.0)) is None


def test_hatch_stays_inside_the_polygon():
    sq = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]])
    h = hatch_segments(sq, 0.5)
    assert h.shape[1:] == (2, 2) and len(h) >= 8
    assert np.all(h[..., 0] >= -1e-9) and np.all(h[..., 0] <= 4 + 1e-9)
    assert np.all(h[..., 1] >= -1e-9) and np.all(h[..., 1] <= 2 + 1e-9)
    d = h[:, 1] - h[:, 0]
    np.testing.assert_allclose(np.abs(d[:, 0]), np.abs(d[:, 1]), atol=1e-9)  # 45°
    # a concave U: no hatch line crosses the notch (x in 1..3, y > 1)
    u = np.array([[0, 0], [4, 0], [4, 3], [3, 3], [3, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    mids = hatch_segments(u, 0.2).mean(axis=1)
    assert len(mids) > 20
    assert not np.any((mids[:, 0] > 1.05) & (mids[:, 0] < 2.95) & (mids[:, 1] > 1.05))
    assert len(hatch_segments(sq[:2], 0.5)) == 0


def test_mission_list_and_zone_labels():
    m = {"items": [{"kind": "waypoint", "xy": [1.0, 2.0]},
                   {"kind": "waypoint", "xy": [3.0, 4.0], "speed_mps": 0.2},
                   {"kind": "station_keep", "xy": [5.0, 6.0], "duration_s": 30.0},
                   {"kind": "wait"}],
         "index": 1, "count": 4, "status": "transit"}
    html = ins.mission_list_html(m, draft=[(7.0, 8.0)], selected=("mission", 2))
    assert html.count("data-usv-item=") == 4
    assert 'data-usv-item="0" data-usv-state="done"' in html
    assert 'data-usv-item="1" data-usv-state="current"' in html and "#ffe08a" in html
    assert "item 2/4" in html and "0.20 m/s" in html and "station keep (5.0, 6.0) · 30 s" in html
    assert "wait · until told" in html
    row2 = html.split('data-usv-item="2"')[1].split("</tr>")[0]
    assert "outline" in row2  # the selected item
    assert "draft (1 waypoint, not sent" in html and "(7.0, 8.0)" in html
    done = dict(m, index=4, status="done")
    assert "current" not in ins.mission_list_html(done) and "no mission" in ins.mission_list_html(None)
    ko = {"kind": "keep_out", "polygon": [[0, 0], [1, 0], [1, 1]], "name": "dock"}
    sl = types.SimpleNamespace(kind="speed_limit", polygon=((0, 0), (2, 0), (2, 2)),
                               speed_mps=0.15, name="")
    assert ins.zone_label(ko) == "keep out · dock" and ins.zone_label(sl) == "≤ 0.15 m/s"
    assert zone_dicts([ko, sl]) == [
        {"kind": "keep_out", "polygon": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], "name": "dock"},
        {"kind": "speed_limit", "polygon": [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]], "speed_mps": 0.15}]


# ------------------------------------------------------------------------------ the live view
@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The view on a runtime at wall speed (×1: a mission lasts long enough to be edited)."""
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    rt = ConsoleRuntime("known-static", speed=1.0, recordings=tmp_path_factory.mktemp("rec"))
    view = ConsoleView(rt, server)
    for part in (rt, view):
        part.start()
    rt.wait_for(lambda s: s.pose is not None, 30)
    yield rt, view
    view.stop()
    server.stop()
    rt.shutdown()


def _click(view, xy):
    view.handle_click(vf.world_to_view(xy, z=12.0), (0.0, 0.0, -1.0))


def _xys(s):
    return [tuple(it["xy"]) for it in s.mission["items"] if it.get("xy") is not None]


def _frame(view, n=2):
    """Wait for ``n`` frames of the view's own thread (the only one that draws)."""
    f0 = view.frames
    view._mark_dirty()
    t0 = time.monotonic()
    while view.frames < f0 + n:
        assert time.monotonic() - t0 < 20, "the view thread drew no frame"
        time.sleep(0.02)


def test_edit_a_running_mission(live):
    """Markers numbered per item; move, insert, select + delete re-send the items still to
    come; a refused edit says why and changes nothing."""
    rt, view = live
    h = view.handles
    items = [{"kind": "waypoint", "xy": [14.0, 3.0]}, {"kind": "waypoint", "xy": [18.0, 4.0]},
             {"kind": "station_keep", "xy": [20.0, 3.0], "duration_s": 5.0}]
    seq, _ = rt.set_mission_items(items)
    assert rt.wait_applied(seq, 10) == "applied"
    s = rt.wait_for(lambda s: mission_active(s) and len(s.path) > 1, 30)
    _frame(view)
    for k in range(3):
        m = h[f"/plan/mission/m{k}"]
        np.testing.assert_allclose(m.position[:2], vf.world_to_view(items[k]["xy"])[:2], atol=1e-6)
    assert tuple(h["/plan/mission/m0"].color) == (255, 120, 0)  # current item: orange
    assert "/plan/waypoints" not in h  # the plain dots gave way to the markers
    lst = view.mission_list(s)
    assert 'data-usv-item="0" data-usv-state="current"' in lst and lst.count("data-usv-item=") == 3

    # drag item 2 (a drop in the viewer frame, as viser reports it, no camera: straight down)
    view.drag_marker(("mission", 1), "update", vf.world_to_view([16.0, 2.0], z=0.06))
    np.testing.assert_allclose(h["/plan/mission/m1"].position[:2], [2.0, 16.0], atol=1e-6)
    view.drag_marker(("mission", 1), "end", vf.world_to_view([17.0, 2.5], z=0.06))
    assert view.message.startswith("✓ item 2 moved to (17.00, 2.50)"), view.message
    s = rt.wait_for(lambda s: (17.0, 2.5) in _xys(s), 10)
    assert _xys(s)[-1] == (20.0, 3.0) and len(_xys(s)) == 3

    # refused: outside the map -> the reason, the mission unchanged, the marker back
    n = view.edits
    before = rt.snapshot().mission["items"]
    view.drag_marker(("mission", 1), "end", vf.world_to_view([400.0, 2.5], z=0.06))
    assert view.message.startswith("⚠") and "outside the map" in view.message, view.message
    assert view.edits == n and rt.snapshot().mission["items"] == before
    _frame(view)
    np.testing.assert_allclose(h["/plan/mission/m1"].position[:2], vf.world_to_view([17.0, 2.5])[:2],
                               atol=1e-6)

    # click to insert: near the leg 2 -> 3, it goes between them; far away, at the end
    h["click_mode"].value = "edit mission"
    _click(view, [18.5, 2.7])
    s = rt.wait_for(lambda s: len(_xys(s)) == 4, 10)
    idx = s.mission["index"]
    assert _xys(s)[-2:] == [(18.5, 2.7), (20.0, 3.0)], _xys(s)
    _click(view, [22.0, 6.0])
    s = rt.wait_for(lambda s: len(_xys(s)) == 5 - idx, 10)
    assert _xys(s)[-1] == (22.0, 6.0)

    # a click on a marker selects it (nothing inserted), delete selected re-sends without it
    k = next(i for i, it in enumerate(s.mission["items"]) if it["xy"] == [18.5, 2.7])
    _click(view, [18.55, 2.75])
    assert view.selected == ("mission", k) and "selected mission item" in view.message
    _frame(view)
    assert tuple(h[f"/plan/mission/m{k}"].color) == (21, 101, 192)
    assert "outline" in view.mission_list(rt.snapshot())
    h["delete_wp"].value = True  # a server-side press
    s = rt.wait_for(lambda s: (18.5, 2.7) not in _xys(s), 10)
    assert (22.0, 6.0) in _xys(s) and view.selected is None

    # an item already done cannot be edited; with nothing selected, delete says what to do
    if s.mission["index"] > 0:
        with pytest.raises(CommandError, match="is done"):
            view.move_waypoint(("mission", 0), 15.0, 3.0)
    h["delete_wp"].value = True
    assert "nothing selected" in view.message

    # abort: the mission ends; markers are faded and not draggable any more
    h["abort_mission"].value = True
    s = rt.wait_for(lambda s: not mission_active(s), 10)
    _frame(view)
    assert tuple(h["/plan/mission/m0"].color) == (150, 135, 175)
    with pytest.raises(CommandError, match="no mission is running"):
        view.move_waypoint(("mission", 0), 15.0, 3.0)
    h["click_mode"].value = "set goal"


def test_draft_waypoints_are_markers_too(live):
    rt, view = live
    h = view.handles
    if mission_active(rt.snapshot()):  # the scenario's own mission, when this runs first
        rt.mission_control("abort")
        rt.wait_for(lambda s: not mission_active(s), 5)
    h["click_mode"].value = "waypoints"
    _click(view, [12.0, 3.0])
    _click(view, [18.0, 4.0])
    _frame(view)
    assert view.pending_waypoints == [(12.0, 3.0), (18.0, 4.0)], view.message
    assert "/plan/draft/m1" in h and "draft (2 waypoints" in view.mission_list(rt.snapshot())
    view.drag_marker(("draft", 1), "end", vf.world_to_view([17.0, 2.5], z=0.06))
    assert view.pending_waypoints == [(12.0, 3.0), (17.0, 2.5)]
    h["click_mode"].value = "edit mission"  # no mission running: inserts into the draft
    _click(view, [14.5, 2.9])
    assert view.pending_waypoints[1] == (14.5, 2.9), view.message
    _click(view, [14.55, 2.9])  # picks the marker
    assert view.selected == ("draft", 1)
    h["delete_wp"].value = True
    assert view.pending_waypoints == [(12.0, 3.0), (17.0, 2.5)]
    h["clear"].value = True
    _frame(view)
    assert view.pending_waypoints == [] and "/plan/draft/m0" not in h
    h["click_mode"].value = "set goal"


def test_zones_drawn_and_drawn_by_clicks(live):
    """Zones set through the runtime are drawn (keep-out hatched inside its outline, the speed
    limit labelled); click mode *draw zone* + *close zone* sends a new one after them."""
    rt, view = live
    if not hasattr(rt, "set_zones"):
        pytest.skip("this runtime has no zones yet (console/gnc/zones.py)")
    h = view.handles
    rt.set_zones([{"kind": "keep_out", "polygon": [[10, -1], [12, -1], [12, 1], [10, 1]],
                   "name": "pier"},
                  {"kind": "speed_limit", "polygon": [[15, -2], [19, -2], [19, 0], [15, 0]],
                   "speed_mps": 0.1}])
    rt.wait_for(lambda s: len(getattr(s, "zones", ())) == 2, 10)
    _frame(view)
    ko = h["/zones/keep_out"].points
    assert len(ko) > 4 and np.all(np.asarray(h["/zones/keep_out"].colors) == C_KEEP_OUT)
    w = vf.view_to_world(ko.reshape(-1, 3))
    assert w[:, 0].min() >= 10 - 1e-4 and w[:, 0].max() <= 12 + 1e-4  # the hatch stays inside
    assert len(h["/zones/speed_limit"].points) == 4
    assert h["/zones/label0"].text == "keep out · pier" and h["/zones/label1"].text == "≤ 0.10 m/s"

    h["click_mode"].value = "draw zone"
    for xy in ([13.0, 5.0], [14.0, 5.0], [14.0, 6.0]):
        _click(view, xy)
    assert len(view.zone_draft) == 3 and "close zone" in view.message, view.message
    _frame(view)
    assert len(h["/zones/draft"].points) == 2
    h["zone_kind"].value = "speed limit"
    h["zone_speed"].value = 0.25
    h["zone_close"].value = True
    s = rt.wait_for(lambda s: len(s.zones) == 3, 10)
    kind, poly, sp, _ = ins.zone_fields(s.zones[-1])
    assert kind == "speed_limit" and sp == pytest.approx(0.25) and len(poly) == 3
    assert ins.zone_fields(s.zones[0])[3] == "pier"  # the zones before it kept, names too
    _frame(view)
    assert view.zone_draft == [] and "/zones/draft" not in h
    h["zone_close"].value = True  # nothing clicked: refused with the reason
    assert "at least 3 vertices, 0 clicked" in view.message
    h["zone_clear"].value = True
    rt.wait_for(lambda s: len(s.zones) == 0, 10)
    _frame(view)
    assert "/zones/keep_out" not in h and "/zones/label0" not in h
    h["click_mode"].value = "set goal"


class _Client:
    """Stands in for a viser ClientHandle (its ``gui`` is the server's: the same API)."""

    def __init__(self, server, client_id: int) -> None:
        self.client_id = client_id
        self.gui = server.gui

    def add_notification(self, *a, **kw):
        pass


def test_each_viewer_has_its_own_panel_and_last_click(live):
    """Loopback, no token: each connected browser's controls are its own (issue 21 item 5);
    its View folder shows the coordinates of its last click (item 2: viser sends no hover)."""
    rt, view = live
    a, b = _Client(view.server, 901), _Client(view.server, 902)
    for c in (a, b):
        view._on_client_connect(c)
    pa, pb = view.panel_of(a), view.panel_of(b)
    assert pa is not pb and pa is not view.handles and pa["click_mode"].value == "set goal"
    pa["click_mode"].value = "measure"
    assert pb["click_mode"].value == "set goal"
    assert view.handles["click_mode"].value == "measure"  # the server's hidden one follows
    view.handle_click(vf.world_to_view([13.0, 3.0], z=12.0), (0.0, 0.0, -1.0), client=a)
    assert view.ruler[0] == (13.0, 3.0) and "ruler from" in view.message
    assert view._views[901]["cursor"].content == "last click: x 13.00 N · y 3.00 E m"
    assert view._views[902]["cursor"].content == view.CURSOR_NOTE
    view.handle_click(vf.world_to_view([14.0, 3.0], z=12.0), (0.0, 0.0, -1.0), client=b)
    assert view.message.startswith("✓ goal set to (14.00, 3.00)"), view.message
    for c in (a, b):
        view._on_client_disconnect(c)
    assert all(p is not pa and p is not pb for p in view._panels_now())
    view.handles["click_mode"].value = "set goal"


def test_a_locked_viewer_cannot_drag(live):
    """With a token required, a viewer that has not unlocked its controls cannot move a
    waypoint by dragging: refused to it alone, the mission unchanged."""
    from console.api.auth import AuthPolicy

    rt, _view = live
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    view = ConsoleView(rt, server, auth=AuthPolicy(token="a-console-token-0123456789"))
    try:
        seq, _ = rt.set_mission_items([{"kind": "waypoint", "xy": [14.0, 3.0]},
                                       {"kind": "waypoint", "xy": [18.0, 4.0]}])
        rt.wait_applied(seq, 10)
        before = rt.snapshot().mission["items"]
        stranger = _Client(server, 77)
        view.drag_marker(("mission", 1), "end", vf.world_to_view([17.0, 2.5], z=0.06),
                         client=stranger)
        assert view.message == "" and view.edits == 0  # nothing in the shared line
        assert rt.snapshot().mission["items"] == before
        view.unlock(stranger)
        view.drag_marker(("mission", 1), "end", vf.world_to_view([17.0, 2.5], z=0.06),
                         client=stranger)
        assert view.edits == 1 and [17.0, 2.5] in [it["xy"] for it in rt.snapshot().mission["items"]]
    finally:
        server.stop()
    rt.mission_control("abort")


def test_the_survey_folder_starts_stops_and_saves_a_survey(live):
    """Issue 20 item 3: the console's Survey folder drives POST /api/survey's runtime calls;
    a refusal (a bad name) is the message line, and nothing is written."""
    rt, view = live
    h = view.handles
    h["survey_drive"].value = "teleop"
    view._guarded(lambda ev: view._cmd_survey(h, "start"), h)(None)
    assert view.message.endswith("survey started (teleop)"), view.message
    assert rt.survey_status()["active"] and rt.scenario.prior_map.data.max() == -1
    h["survey_name"].value = "../etc"
    view._guarded(lambda ev: view._cmd_survey(h, "save"), h)(None)
    assert "name:" in view.message and rt.survey_status()["saved"] == []
    view._guarded(lambda ev: view._cmd_survey(h, "stop"), h)(None)
    assert "survey stopped" in view.message and not rt.survey_status()["active"]
    h["survey_name"].value = "folder-test"
    view._guarded(lambda ev: view._cmd_survey(h, "save"), h)(None)
    assert "survey saved: " in view.message, view.message  # the map, PNG, report (+ transform)
    assert any(p.endswith("folder-test.yaml") for p in rt.survey_status()["saved"])
    view._cmd_reset()  # back to the scenario's own map for whatever runs next
    assert rt.wait_for(lambda s: True, 1) and not rt.survey_status()["active"]


# ------------------------------------------------------------------------------ in a browser
@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get "
                    "install chromium); .ci/run installs it")
@pytest.mark.xdist_group("browser")  # one Chromium at a time: two at once on 2 cores
def test_browser_drag_moves_a_waypoint_and_controls_are_per_browser(browser, console):  # noqa: F811
    """Debian's headless Chromium: drag waypoint 3's marker with the mouse; the mission in
    /api/state has the new point and the planned path ends there.  A second browser is open
    meanwhile: the click mode picked in the first does not change the second's (issue 21
    item 5, on a loopback console without a token)."""
    from test_browser import (ARTIFACTS, BROWSER_TIMEOUT_MS, LOW_RES, open_console, select_click_mode,
                              wait_state)

    rt, view = console.runtime, console.view
    rt.wait_for(lambda s: s.pose is not None, 60)
    x0, y0 = view.home_xy
    wps = [[x0 - 2.0, y0 - 2.0], [x0 + 1.0, y0 - 2.5], [x0 + 3.0, y0 + 1.0]]
    rt.set_mission_items([{"kind": "waypoint", "xy": p} for p in wps])
    rt.wait_for(lambda s: mission_active(s), 30)
    rt.set_paused(True)  # a still scene: the software-rendered pages answer the mouse sooner
    page, frame = open_console(browser, console)  # browser A
    t0 = time.monotonic()
    while len(view.server.get_clients()) < 1 or "/plan/mission/m2" not in view.handles:
        assert time.monotonic() - t0 < 60, "no marker / no client"
        time.sleep(0.1)
    (client,) = view.server.get_clients().values()
    canvas = frame.locator("canvas").first
    t0 = time.monotonic()
    while client.camera.update_timestamp == 0.0 or view.tilted(client.camera.position,
                                                               client.camera.look_at):
        assert time.monotonic() - t0 < 60, "the camera never settled on the top view"
        time.sleep(0.1)
    target = np.array([x0 + 3.0, y0 - 1.5])

    def screen(xy):
        """The pixel of world point ``xy`` on this browser's (north-up, top-down) camera."""
        box = canvas.bounding_box()
        cam = client.camera
        look, pos = np.asarray(cam.look_at, float), np.asarray(cam.position, float)
        f = 0.5 * box["height"] / math.tan(0.5 * float(cam.fov))
        p = vf.world_to_view(np.asarray(xy, float), z=0.06)
        k = f / (pos[2] - p[2])
        return (box["x"] + 0.5 * box["width"] + (p[0] - look[0]) * k,
                box["y"] + 0.5 * box["height"] - (p[1] - look[1]) * k)

    a, b = screen(wps[2]), screen(target)
    page.mouse.move(*a)
    page.mouse.down()
    for s in np.linspace(0.2, 1.0, 5):
        page.mouse.move(a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]))
        time.sleep(0.06)
    time.sleep(0.2)
    page.mouse.up()
    st = wait_state(console, lambda s: s["mission"] and np.hypot(
        *(np.asarray(s["mission"]["items"][-1]["xy"]) - target)) < 0.3, timeout=60)
    items = st["mission"]["items"]
    assert len(items) >= 2 and np.allclose(items[-2]["xy"], wps[1])  # the others kept
    assert view.edits >= 1 and view.message.startswith("✓ item 3 moved")
    rt.set_paused(False)  # the plan through the new point comes with the next guidance tick
    wait_state(console, lambda s: s["path"] and np.hypot(
        *(np.asarray(s["path"][-1][:2]) - np.asarray(s["mission"]["items"][-1]["xy"]))) < 0.3)

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console-mission-drag.png"))

    # per-browser controls: B opens (a small window: less to render in software), A picks a
    # click mode, B's dropdown stays where it was, in B's page and on the server
    rt.set_paused(True)
    other = browser.new_page(viewport={"width": 900, "height": 560})
    other.set_default_timeout(BROWSER_TIMEOUT_MS)
    other.goto(console.url + "/" + LOW_RES, wait_until="domcontentloaded")
    b_frame = other.frame_locator("#viewer")
    b_frame.get_by_label("click mode").first.wait_for(state="visible")
    select_click_mode(frame, "remove obstacle", console)
    (b_id,) = [i for i in view.server.get_clients() if i != client.client_id]
    assert view.panel_of(client)["click_mode"].value == "remove obstacle"
    assert view._own[b_id]["click_mode"].value == "set goal"
    assert b_frame.get_by_label("click mode").first.input_value() == "set goal"
    rt.set_paused(False)
    page.close()
    other.close()
