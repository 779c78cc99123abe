"""Missions through the REST API (issue 18 items 1 and 5): items, progress in the state,
pause / resume / skip / proceed / abort with the loop's verdict, refusals as 4xx."""

from __future__ import annotations

import time

import pytest

WPS = [[6.0, 1.5], [11.0, 5.0], [16.0, 1.5], [18.0, 4.5]]


@pytest.fixture
def live():
    from _helpers import live_api_client

    yield from live_api_client()


def _state(c) -> dict:
    return c.get("/api/state").json()


def _wait(c, pred, timeout=120.0) -> dict:
    t0 = time.monotonic()
    while True:
        s = _state(c)
        if pred(s):
            return s
        assert time.monotonic() - t0 < timeout, (s["mode"], s["mission"], s["events"][-4:])
        time.sleep(0.05)


@pytest.mark.slow
def test_four_waypoints_with_a_virtual_obstacle_on_leg_2_arrive(live):
    rt, c = live
    r = c.post("/api/mission", json={"waypoints": WPS})
    assert r.status_code == 200
    seq = r.json()["seq"]
    s = _wait(c, lambda s: s["applied_seq"] >= seq and s["mission"] is not None)
    assert s["mission"]["count"] == 4 and s["mission"]["index"] == 0
    # on leg 2 once the vessel is past waypoint 0
    _wait(c, lambda s: s["mission"]["index"] >= 1)
    r = c.post("/api/obstacles", json={"kind": "circle", "center": [9.5, 3.95], "radius": 0.3,
                                       "virtual": True, "name": "buoy"})
    assert r.status_code == 201, r.text
    # past the obstacle's leg and on to the next: the index never goes back (before the fix a
    # re-plan went through waypoint 0 again and the vessel stalled there)
    seen = []

    def on_leg_3(s):
        seen.append(s["mission"]["index"])
        return s["mode"] in ("no_path", "failsafe") or s["mission"]["index"] >= 3

    s = _wait(c, on_leg_3, timeout=240.0)
    assert s["mission"]["index"] >= 3, (s["mode"], s["events"][-6:])
    assert seen == sorted(seen) and min(seen) >= 1, seen
    assert rt.stack.replans >= 1  # the obstacle made it re-plan (else the test shows nothing)
    stuck = [e for e in rt.stack.events if "lookahead point unchanged" in e.message]
    assert not stuck, stuck


def test_items_progress_and_control(live):
    rt, c = live
    items = [{"kind": "waypoint", "xy": [5.0, 3.2], "speed_mps": 0.3},
             {"kind": "station_keep", "xy": [7.0, 3.2]},  # until told
             {"kind": "waypoint", "xy": [9.0, 2.0]}, {"kind": "waypoint", "xy": [11.0, 3.0]}]
    r = c.post("/api/mission", json={"items": items})
    assert r.status_code == 200, r.text
    assert r.json()["waypoints"] == [[5.0, 3.2], [7.0, 3.2], [9.0, 2.0], [11.0, 3.0]]
    s = _wait(c, lambda s: s["mode"] == "holding")
    m = s["mission"]
    assert m["index"] == 1 and m["status"] == "holding" and m["hold_left_s"] is None
    assert m["items"][0] == items[0]
    # "not now": resume while not paused is the loop's verdict, a 409 with the reason
    r = c.post("/api/mission/control", json={"action": "resume"})
    assert r.status_code == 409 and "not paused" in r.json()["detail"]
    r = c.post("/api/mission/control", json={"action": "proceed"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["mission"]["index"] == 2 and body["mission"]["status"] == "transit"
    assert _state(c)["applied_seq"] >= body["seq"]
    _wait(c, lambda s: s["mode"] == "following")
    r = c.post("/api/mission/control", json={"action": "pause"})
    assert r.status_code == 200 and r.json()["mission"]["status"] == "paused"
    assert _state(c)["mode"] == "paused"
    r = c.post("/api/mission/control", json={"action": "resume"})
    assert r.status_code == 200 and r.json()["mission"]["status"] == "transit"
    r = c.post("/api/mission/control", json={"action": "skip", "index": 3})
    assert r.status_code == 200 and r.json()["mission"]["index"] == 3
    r = c.post("/api/mission/control", json={"action": "abort"})
    assert r.status_code == 200 and r.json()["mission"]["status"] == "aborted"
    assert _state(c)["mode"] == "aborted"
    r = c.post("/api/mission/control", json={"action": "pause"})
    assert r.status_code == 409 and "no mission in progress" in r.json()["detail"]


@pytest.mark.parametrize("body, status, msg", [
    ({"action": "fly"}, 422, ""),
    ({"action": "skip"}, 422, "skip needs index"),
    ({"action": "skip", "index": 9}, 422, "no mission item 9"),
    ({"action": "pause", "index": 1}, 422, "takes no index"),
    ({"action": "skip", "index": True}, 422, ""),
])
def test_bad_mission_control_is_refused(live, body, status, msg):
    rt, c = live
    c.post("/api/mission", json={"waypoints": WPS[:2]})
    _wait(c, lambda s: s["mission"] is not None)
    r = c.post("/api/mission/control", json=body)
    assert r.status_code == status, r.text
    assert msg in str(r.json()["detail"])


@pytest.mark.parametrize("body, msg", [
    ({}, "exactly one of waypoints or items"),
    ({"waypoints": [[5, 3]], "items": [{"kind": "waypoint", "xy": [5, 3]}]}, "exactly one"),
    ({"items": [{"kind": "waypoint", "xy": [50.0, 3.0]}]}, "mission item 0"),
    ({"items": [{"kind": "heading"}]}, "heading_rad is required"),
    ({"items": [{"kind": "wait", "duration_s": -2}]}, "duration_s must be"),
    ({"items": [{"kind": "waypoint", "xy": [5, 3]}], "speed_mps": 0.2}, "per item"),
])
def test_bad_mission_items_are_refused_and_change_nothing(live, body, msg):
    rt, c = live
    def mission(s):
        return {k: s["mission"][k] for k in ("items", "index", "count")}

    before = mission(_state(c))
    r = c.post("/api/mission", json=body)
    assert r.status_code == 422, r.text
    assert msg in str(r.json()["detail"])
    assert mission(_state(c)) == before


def test_mode_is_an_enum_in_the_schema(live):
    _, c = live
    spec = c.get("/openapi.json").json()
    mode = spec["components"]["schemas"]["StateOut"]["properties"]["mode"]
    assert set(mode["enum"]) >= {"idle", "following", "reached", "holding", "paused", "aborted"}
    assert "/api/mission/control" in spec["paths"]
    assert "409" in spec["paths"]["/api/mission/control"]["post"]["responses"]


# ------------------------------------------------------------------------------ honest answers
def test_a_goal_that_cannot_be_reached_is_refused_in_metres_and_the_mission_kept(live):
    rt, c = live
    r = c.post("/api/mission", json={"waypoints": WPS[:2]})
    assert r.status_code == 200
    _wait(c, lambda s: s["applied_seq"] >= r.json()["seq"])
    before = _state(c)["waypoints"]
    # beyond the basin's side wall, inside the map (unexplored, free for A*): no water
    # connects it to the vessel
    for path, body in (("/api/goal", {"x": 10.0, "y": 9.0}),
                       ("/api/mission", {"waypoints": [[8.0, 3.0], [12.0, 12.0]]}),
                       ("/api/mission", {"items": [{"kind": "station_keep", "xy": [5.0, 8.0]}]})):
        r = c.post(path, json=body)
        assert r.status_code == 422, (path, r.text)
        detail = r.json()["detail"]
        assert "cannot be reached" in detail and " m clear" in detail, detail
        assert "cell" not in detail  # metres, not grid cells
        assert _state(c)["waypoints"] == before and _state(c)["mode"] != "no_path"
    # a goal in the wall's inflated margin is still fine: it is snapped, as A* does
    assert c.post("/api/goal", json={"x": 10.0, "y": 0.2}).status_code == 200


def test_backend_refused_by_the_loop_is_a_409_not_a_200():
    from _helpers import live_api_client
    from console.live import runtime as R

    def broken(cfg, clock):
        raise OSError("could not open port /dev/ttyUSB0: No such file or directory")

    orig = R.ConsoleRuntime.__init__

    def init(self, *a, **kw):
        kw["hardware_factory"] = broken
        orig(self, *a, **kw)

    R.ConsoleRuntime.__init__ = init
    try:
        gen = live_api_client()
        rt, c = next(gen)
        r = c.post("/api/backend", json={"backend": "hardware"})
        assert r.status_code == 409, r.text
        assert "/dev/ttyUSB0" in r.json()["detail"]
        assert _state(c)["backend"] == "sim" and rt.running
        gen.close()
    finally:
        R.ConsoleRuntime.__init__ = orig


def test_the_state_shows_a_new_scenario_when_the_answer_comes(live):
    _, c = live
    for name in ("known-static", "open-water", "thesis-7.3-static"):
        r = c.post("/api/scenario", json={"name": name})
        assert r.status_code == 200 and r.json()["scenario"] == name
        assert _state(c)["scenario"] == name  # no wait, no race


def test_nested_builtin_scenarios_resolve_by_folder_and_name():
    from console.missions.scenario import ScenarioError, load_scenario, resolve_scenario_path

    p = resolve_scenario_path("encounters/head-on")
    assert p.name == "head-on.toml" and p.parent.name == "encounters"
    assert load_scenario("encounters/head-on").moving_obstacles
    for bad in ("encounters/suite", "encounters/../open-water", "encounters/nope"):
        with pytest.raises(ScenarioError, match="unknown scenario"):
            resolve_scenario_path(bad)
