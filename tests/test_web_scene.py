"""The viser view of the live console: frame flip, map colouring, scene handles, clicks.

No browser: the scene is checked through the handles ConsoleView keeps, and clicks are
synthetic rays fed to the click handler.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from _helpers import free_port as _free_port  # noqa: E402,I001

from console.live.runtime import ConsoleRuntime, MapLayers
from console.web import viewframe as vf
from console.web.scene import (
    CLASS_NAMES,
    LEGEND,
    ConsoleView,
    map_classes,
    map_placement,
    map_rgb,
    ray_to_world,
)

viser = pytest.importorskip("viser")


# ------------------------------------------------------------------------------ viewframe
def test_world_to_view_known_point():
    np.testing.assert_allclose(vf.world_to_view([2.0, 5.0]), [5.0, 2.0, 0.0])
    np.testing.assert_allclose(vf.world_to_view([2.0, 5.0], z=0.3), [5.0, 2.0, 0.3])
    # 3-D world points: z is down in the world, up in the view
    np.testing.assert_allclose(vf.world_to_view([2.0, 5.0, 1.5]), [5.0, 2.0, -1.5])
    np.testing.assert_allclose(vf.view_to_world([5.0, 2.0, 7.0]), [2.0, 5.0])


def test_round_trips_vectorised():
    rng = np.random.default_rng(1)
    xy = rng.normal(size=(4, 7, 2)) * 10
    v = vf.world_to_view(xy)
    assert v.shape == (4, 7, 3)
    np.testing.assert_allclose(vf.view_to_world(v), xy)
    p3 = rng.normal(size=(5, 3))
    back = vf.world_to_view(vf.view_to_world(p3))
    np.testing.assert_allclose(back[:, :2], p3[:, :2])
    psi = rng.uniform(-np.pi, np.pi, size=9)
    np.testing.assert_allclose(vf.view_to_heading(vf.heading_to_view(psi)), psi)
    assert vf.heading_to_view(0.0) == pytest.approx(math.pi / 2)  # north = viser +y


def test_flip_is_a_proper_rotation():
    R = vf.VIEW_FROM_WORLD
    np.testing.assert_allclose(R @ R.T, np.eye(3))
    assert np.linalg.det(R) == pytest.approx(1.0)  # nothing mirrored
    np.testing.assert_allclose(vf.world_to_view(np.array([0.3, -1.2, 0.7])), R @ [0.3, -1.2, 0.7])


def test_handedness_positive_turn_is_clockwise_from_above():
    # world +90 deg (x -> y, north -> east) must look like a clockwise turn from above (+z)
    a = vf.world_to_view([1.0, 0.0])  # north
    b = vf.world_to_view([0.0, 1.0])  # east
    np.testing.assert_allclose(a, [0, 1, 0])
    np.testing.assert_allclose(b, [1, 0, 0])
    assert np.cross(a, b)[2] < 0  # clockwise seen from +z
    # the heading conversion agrees with the point flip
    for psi in (0.0, 0.4, math.pi / 2, -2.0, 3.0):
        th = vf.heading_to_view(psi)
        d_view = np.array([math.cos(th), math.sin(th), 0.0])
        np.testing.assert_allclose(d_view, vf.world_to_view([math.cos(psi), math.sin(psi)]), atol=1e-12)


def test_heading_quaternion_turns_local_x_to_heading():
    for psi in (0.0, 0.7, -1.9):
        w, x, y, z = vf.heading_wxyz(psi)
        assert x == 0 and y == 0
        # rotate local +x by the quaternion about +z
        ang = 2 * math.atan2(z, w)
        d = np.array([math.cos(ang), math.sin(ang), 0.0])
        np.testing.assert_allclose(d, vf.world_to_view([math.cos(psi), math.sin(psi)]), atol=1e-12)
    assert vf.heading_wxyz(np.zeros(3)).shape == (3, 4)


def test_ray_to_world():
    o = vf.world_to_view([4.0, -2.0], z=10.0)
    np.testing.assert_allclose(ray_to_world(o, (0, 0, -1)), [4.0, -2.0])
    # oblique ray
    d = np.array([0.5, 0.25, -1.0])
    p = ray_to_world(o, d)
    np.testing.assert_allclose(vf.world_to_view(p), o + 10.0 * d, atol=1e-12)
    assert ray_to_world(o, (0, 0, 1)) is None  # away from the water
    assert ray_to_world(o, (1, 0, 0)) is None  # parallel


# ------------------------------------------------------------------------------ map colours
def _tiny_map() -> MapLayers:
    prior = np.full((8, 6), -1, dtype=np.int8)
    prior[:, 3:] = 0          # free half
    prior[6, 5] = 100         # a known obstacle
    sensor = np.full((8, 6), -1, dtype=np.int8)
    sensor[0, 0] = 0          # unknown in the prior, seen free by the LIDAR
    sensor[2, 4] = 100        # sensor-added hit in free water
    sensor[6, 5] = 100        # hit on the known obstacle: stays "occupied"
    virtual = np.zeros((8, 6), dtype=bool)
    virtual[4, 1] = True
    return MapLayers(1, 0.5, (10.0, -3.0), prior, sensor, virtual, inflation_radius_m=0.5)


def test_map_colouring_legend_classes():
    m = _tiny_map()
    cls = map_classes(m)
    name = {i: n for i, n in enumerate(CLASS_NAMES)}
    assert name[cls[0, 1]] == "unknown"
    assert name[cls[0, 0]] == "free"          # seen free
    assert name[cls[0, 4]] == "free"
    assert name[cls[6, 5]] == "occupied"
    assert name[cls[6, 4]] == "inflated"      # next to the obstacle (1-cell inflation)
    assert name[cls[2, 4]] == "sensor"
    assert name[cls[4, 1]] == "virtual"
    img = map_rgb(m)
    assert img.shape == (8, 6, 3) and img.dtype == np.uint8
    for (i, j), key in {(0, 1): "unknown", (0, 4): "free", (6, 5): "occupied", (6, 4): "inflated",
                        (2, 4): "sensor", (4, 1): "virtual"}.items():
        assert tuple(img[i, j]) == LEGEND[key], key
    assert LEGEND["unknown"] != LEGEND["free"] != LEGEND["occupied"]


def test_map_image_lines_up_with_world_cells():
    """viser draws image row r at local +y (growing with r), column c at local +x; the
    placement must put every cell's pixel at the view position of that cell's centre."""
    m = _tiny_map()
    pos, w, h = map_placement(m)
    nx, ny = m.shape
    res = m.resolution
    assert (w, h) == (ny * res, nx * res)
    for ix, iy in ((0, 0), (7, 5), (3, 2)):
        px = pos[0] - w / 2 + (iy + 0.5) * res
        py = pos[1] - h / 2 + (ix + 0.5) * res
        cell = np.array([m.origin[0] + (ix + 0.5) * res, m.origin[1] + (iy + 0.5) * res])
        np.testing.assert_allclose([px, py], vf.world_to_view(cell)[:2])
    assert pos[2] < 0  # just below the water plane


def test_big_maps_are_pooled_keeping_obstacles():
    prior = np.zeros((2100, 300), dtype=np.int8)
    prior[1001, 7] = 100
    m = MapLayers(1, 0.1, (0.0, 0.0), prior, np.full_like(prior, -1), np.zeros(prior.shape, bool), 0.0)
    img = map_rgb(m, max_cells=1024)
    assert img.shape == (700, 100, 3)
    assert tuple(img[1001 // 3, 7 // 3]) == LEGEND["occupied"]


# ------------------------------------------------------------------------------ landing page
def test_landing_page_formats():
    html = (Path(__file__).resolve().parents[1] / "console" / "web" / "landing.html").read_text()
    out = html.format(viewer_url="http://127.0.0.1:8081")
    assert 'id="viewer"' in out and 'src="http://127.0.0.1:8081"' in out
    assert 'id="stop-button"' in out and "/api/stop" in out and "POST" in out
    assert 'href="/docs"' in out and 'href="/api/state"' in out and "usv-console" in out
    assert "{viewer_url}" not in out and "{{" not in out


# ------------------------------------------------------------------------------ live view


T0: dict[str, float] = {}


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    rt = ConsoleRuntime("known-static", speed=0, recordings=tmp_path_factory.mktemp("rec"))
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    view = ConsoleView(rt, server)
    rt.start()
    seq0 = rt.snapshot().seq
    view.start()
    T0["view"] = time.monotonic()
    time.sleep(1.5)
    yield rt, server, view, seq0
    view.stop()
    server.stop()
    rt.shutdown()
    assert not view.running


def test_scene_handles_exist(live):
    rt, server, view, _ = live
    h = view.handles
    for key in ("map", "/plan/path", "vessel", "hull", "heading", "/dw/candidates", "/dw/best",
                "/plan/goal", "/scan/hits", "/obstacles/outlines", "status", "stop", "plot_speed"):
        assert key in h, key
    assert view.running and view.frames >= 5
    snap = rt.snapshot()
    np.testing.assert_allclose(h["vessel"].position[:2], vf.world_to_view(snap.pose[:2])[:2], atol=0.5)
    segs = h["/dw/candidates"].points
    assert segs.ndim == 3 and segs.shape[1:] == (2, 3) and len(segs) > 100
    # the fan's segment budget (a GPU-less browser renders ~1700 segments at ~2 fps); the
    # kept phase boundaries add at most 3 samples per candidate
    n_cand = len(snap.dw_trajectories)
    assert len(segs) <= view.DW_MAX_SEGMENTS + 3 * n_cand, (len(segs), n_cand)
    assert h["stop"].color == "red"
    assert "known-static" in h["status"].content
    # camera: top view over the middle of the free water of the mclab map
    np.testing.assert_allclose(view.home_xy, [12.25, 3.2], atol=0.1)
    cam = server.initial_camera
    np.testing.assert_allclose(cam.look_at, vf.world_to_view(view.home_xy))
    ray = cam.look_at - cam.position
    assert ray[2] < 0 and math.hypot(ray[0], ray[1]) < 1e-2 * abs(ray[2])  # straight down
    np.testing.assert_allclose(ray_to_world(cam.position, ray), view.home_xy, atol=1e-9)


def test_the_dw_score_plot_shows_the_chosen_candidates_weighted_terms(live):
    """Issue 21 item 4: the terms of eq. 6.18 for the candidate the DW chose, each times its
    weight, so their sum is that candidate's score G."""
    rt, server, view, _ = live
    snap = rt.wait_for(lambda s: s.dw_terms is not None, 20)
    dw = rt.stack.guidance.dw if rt.stack.guidance is not None else None
    assert set(snap.dw_terms) == {"heading", "distance", "velocity", "colregs"}
    if dw is not None and dw.best >= 0:  # the same sum as the DW's own total, on its tick
        terms = {k: dw.weights[k] * dw.terms[k][dw.best] for k in dw.terms}
        assert math.isclose(sum(terms.values()), float(dw.total[dw.best]), rel_tol=1e-9, abs_tol=1e-9)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 10:
        (t, *ys), lo_hi = view.plot_data()["plot_dw"]
        if len(t) > 3 and np.isfinite(ys[0]).any():
            break
        time.sleep(0.2)
    assert len(ys) == 4 and np.isfinite(ys[0]).any() and np.isfinite(ys[1]).any()
    assert lo_hi[0] <= np.nanmin(ys[0]) and np.nanmax(ys[0]) <= lo_hi[1]
    assert "plot_dw" in view.handles


def test_map_redrawn_only_on_new_versions_and_rarely(live):
    rt, server, view, seq0 = live
    ticks = rt.snapshot().seq - seq0
    n = view.map_redraws
    vers = view.map_redraw_versions
    assert n >= 1
    assert all(a != b for a, b in zip(vers, vers[1:])), "redrawn without a version change"
    assert n <= len(view.map_versions_seen)
    # the map changes every guidance tick; the image at most once per MAP_PERIOD_S of wall
    # time (a ratio to the ticks would depend on how fast a loaded machine runs the loop)
    wall = time.monotonic() - T0["view"]
    assert n <= 2 + wall / view.MAP_PERIOD_S, (n, wall)
    assert len(view.map_versions_seen) >= 2 and ticks > n, (ticks, n)
    # paused: the version stands still, so the image is not sent again
    rt.set_paused(True)
    try:
        time.sleep(0.2)
        v0 = rt.snapshot().map.version
        time.sleep(ConsoleView.MAP_PERIOD_S + 0.2)  # a redraw held back by the throttle is done
        n0 = view.map_redraws
        time.sleep(1.0)
        assert rt.snapshot().map.version == v0
        assert view.map_redraws == n0
    finally:
        rt.set_paused(False)


def test_click_sets_goal_and_refuses_obstacle(live):
    rt, server, view, _ = live
    view.handles["click_mode"].value = "set goal"
    p = view.handle_click(vf.world_to_view([12.0, 3.5], z=15.0), (0.0, 0.0, -1.0))
    np.testing.assert_allclose(p, [12.0, 3.5])
    s = rt.wait_for(lambda s: s.goal is not None and np.allclose(s.goal, [12.0, 3.5]), timeout=30)
    assert view.message.startswith("✓")
    # inside box-1 (in the a-priori map): refused, visible, goal unchanged
    view.handle_click(vf.world_to_view([6.0, 2.6], z=15.0), (0.0, 0.0, -1.0))
    assert view.message.startswith("⚠") and "inside" in view.message
    assert view.handles["message"].content == view.message
    time.sleep(0.2)
    np.testing.assert_allclose(rt.snapshot().goal, s.goal)


def test_gui_refusals_are_messages_not_exceptions(live):
    rt, server, view, _ = live
    view.handles["backend"].value = "hardware"  # runs the callback synchronously
    assert view.message.startswith("⚠") and "hardware" in view.message
    assert view.handles["backend"].value == "sim"
    view.handles["click_mode"].value = "waypoints"
    view.handles["start_mission"].value = True  # a server-side "press": no waypoints yet
    assert view.message.startswith("⚠") and "waypoints" in view.message


def test_waypoint_mission_and_virtual_obstacle(live):
    rt, server, view, _ = live
    view.handles["click_mode"].value = "waypoints"
    for wp in ([10.0, 3.0], [14.0, 4.5]):
        view.handle_click(vf.world_to_view(wp, z=12.0), (0.0, 0.0, -1.0))
    assert len(view.pending_waypoints) == 2
    view.handles["start_mission"].value = True
    rt.wait_for(lambda s: len(s.waypoints) == 2 and np.allclose(s.waypoints[-1], [14.0, 4.5]), timeout=30)
    assert view.pending_waypoints == []
    view.handles["click_mode"].value = "add virtual obstacle"
    view.handles["obs_vy"].value = 0.1
    n0 = len(rt.snapshot().obstacles)
    view.handle_click(vf.world_to_view([18.0, 3.0], z=12.0), (0.0, 0.0, -1.0))
    s = rt.wait_for(lambda s: len(s.obstacles) == n0 + 1, timeout=30)
    new = [o for o in s.obstacles if o.source == "operator"][-1]
    assert new.virtual and new.velocity == (0.0, 0.1)
    view.handles["click_mode"].value = "remove obstacle"
    view.handle_click(vf.world_to_view(new.center, z=12.0), (0.0, 0.0, -1.0))
    rt.wait_for(lambda s: all(o.id != new.id for o in s.obstacles), timeout=30)
    view.handles["click_mode"].value = "set goal"


def test_dw_sliders_and_run_controls(live):
    rt, server, view, _ = live
    sl = view._dw_sliders
    sl["w_v"].value = 0.6
    assert sl["w_t"].value == pytest.approx(0.4)  # follows 1 - w_v
    rt.wait_for(lambda s: s.dw.w_v == pytest.approx(0.6) and s.dw.w_t == pytest.approx(0.4), timeout=30)
    view.handles["dw_preset"].value = "experiments"
    assert sl["alpha"].value == pytest.approx(0.09) and sl["w_v"].value == pytest.approx(0.15)
    rt.wait_for(lambda s: s.dw.preset == "experiments", timeout=30)
    view.handles["speed"].value = "×2"
    rt.wait_for(lambda s: s.speed == 2.0, timeout=30)
    view.handles["speed"].value = "max"
    rt.wait_for(lambda s: s.speed == 0.0, timeout=30)
    view.handles["stop"].value = True
    rt.wait_for(lambda s: s.stopped, timeout=30)
    assert "STOP" in view.message
    view.handles["resume"].value = True
    rt.wait_for(lambda s: not s.stopped, timeout=30)


def test_record_button_toggles_a_recording(live):
    rt, server, view, _ = live
    h = view.handles
    assert h["record"].label == "record"
    h["record"].value = True  # a server-side press
    assert view.message.startswith("✓") and "recording to" in view.message, view.message
    assert h["record"].label == "stop recording" and h["record"].color == "red"
    name = rt.recording_status()["name"]
    t1 = rt.snapshot().t + 2.0
    rt.wait_for(lambda s: s.t >= t1 and s.recording.get("messages", 0) > 0, timeout=30)
    time.sleep(0.5)  # a frame of the view
    assert f"● REC {name}" in h["status"].content and name in h["rec_note"].content
    h["record"].value = True  # press again: stop
    assert "saved" in view.message and h["record"].label == "record"
    st = rt.recording_status()
    assert not st["on"] and st["last"]["name"] == name and st["last"]["messages"] > 100
    assert name in h["rec_note"].content
    snap = rt.wait_for(lambda s: not s.recording.get("on"), timeout=30)
    assert "● REC" not in view.status_markdown(snap)
    assert (rt.recordings.folder / name).stat().st_size > 1000


def test_status_shows_a_blocked_mission_with_its_reason():
    """Issue 18 item 2: the operator's alert when the vessel makes no progress."""
    import dataclasses

    from console.gnc.types import Event

    rt = ConsoleRuntime("open-water", speed=0, autostart=False)
    try:
        snap = rt.snapshot()
        assert "BLOCKED" not in ConsoleView.status_markdown(snap)
        why = "blocked: 0.12 m closer to waypoint 2 in 40 s (needs 0.3 m); holding"
        blocked = dataclasses.replace(snap, mode="blocked",
                                      events=snap.events + (Event(12.0, "blocked", why),))
        text = ConsoleView.status_markdown(blocked)
        assert "BLOCKED" in text and why in text
    finally:
        rt.shutdown()
