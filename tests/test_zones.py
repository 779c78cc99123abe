"""Zones (issue 18 item 3): keep-out and speed-limit polygons, set through the API, scenario
files and mission files, enforced by the planner, the Dynamic Window and the safety layer
(console/gnc/zones.py, docs/zones.md)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from console.apps.runner import run_scenario
from console.config import Config
from console.gnc.dwa import DynamicWindow
from console.gnc.estimator import NavEstimate
from console.gnc.mission import items_of
from console.gnc.zones import (
    MAX_ZONE_POINTS,
    MAX_ZONES,
    Zone,
    ZoneError,
    contains,
    raster_mask,
    speed_cap_at,
    speed_cap_grid,
    zone_layers,
    zones_of,
)
from console.missions import files as mf
from console.missions.scenario import ScenarioError, scenario_from_dict
from console.runtime.commands import inside_polygon
from console.runtime.safety import SafetyMonitor

KEEP = {"kind": "keep_out", "name": "pier",
        "polygon": [[0.0, 0.0], [3.0, 0.0], [3.0, 2.0], [1.5, 0.8], [0.0, 2.0]]}  # concave
SLOW = {"kind": "speed_limit", "speed_mps": 0.1, "polygon": [[2.0, -1.0], [5.0, -1.0], [5.0, 1.0], [2.0, 1.0]]}


def _scenario(goal, zones=(), start=(2.0, 3.2, 0.0), limit=60.0, **extra):
    d = {"name": "zones-test", "time_limit_s": limit, "map": {"builtin": "mclab", "known": True},
         "start": {"pose": list(start)}, "goal": {"position": list(goal)}, **extra}
    if zones:
        d["zones"] = [dict(z) for z in zones]
    return scenario_from_dict(d)


# ------------------------------------------------------------------------------ the model
def test_zone_model_plain_form_and_vectorised_geometry():
    z = Zone.from_dict(KEEP)
    assert z.to_dict() == KEEP and Zone.from_dict(z.to_dict()) == z
    assert Zone.from_dict(SLOW).speed_mps == 0.1 and "name" not in Zone.from_dict(SLOW).to_dict()
    # point-in-zone against the even-odd reference, over random points (the notch included)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 3.5, size=(400, 2))
    ref = np.array([inside_polygon(p, np.asarray(KEEP["polygon"])) for p in pts])
    assert np.array_equal(z.contains(pts), ref) and 0 < ref.sum() < len(pts)
    assert not z.contains(np.array([1.5, 1.5]))  # in the notch
    assert z.distance(np.array([1.5, -1.0])) == pytest.approx(1.0)
    # rasterising: every cell whose centre is inside is set; "touch" adds the outline's cells
    shape, res, org = (50, 40), 0.1, (-1.0, -1.0)
    inner = raster_mask(z, shape, res, org, touch=False)
    touch = raster_mask(z, shape, res, org)
    ii, jj = np.nonzero(np.ones(shape, bool))
    c = np.stack([org[0] + (ii + 0.5) * res, org[1] + (jj + 0.5) * res], 1)
    assert np.array_equal(inner.ravel(), z.contains(c))
    assert (touch & ~inner).any() and not (inner & ~touch).any()
    extra = (touch & ~inner).ravel()
    assert np.all(z.distance(c[extra]) <= res * math.sqrt(0.5) + 1e-9)
    # speed caps: the lowest where zones overlap, inf outside
    slow2 = dict(SLOW, speed_mps=0.05, polygon=[[4.0, -1.0], [6.0, -1.0], [6.0, 1.0]])
    zs = zones_of([KEEP, SLOW, slow2])
    cap = speed_cap_at(zs, np.array([[3.0, 0.0], [5.5, -0.5], [4.5, -0.7], [9.0, 9.0]]))
    assert cap.tolist() == [0.1, 0.05, 0.05, math.inf]
    assert contains(zs, np.array([[1.0, 0.3], [4.0, 0.0]])).tolist() == [True, False]
    grid = speed_cap_grid(zs, (80, 30), 0.1, (0.0, -1.5))
    assert np.nanmin(grid) == 0.05 and np.isinf(grid).any()
    zl = zone_layers(zs, (80, 60), 0.1, (-1.0, -1.5), global_m=0.4, hull_m=0.274, local_m=0.374)
    assert zl.keep_out.sum() < zl.hull_blocked.sum() < zl.local_blocked.sum() < zl.global_blocked.sum()
    assert zl.outline.sum() < zl.keep_out.sum() and zl.cap_at((3.0, 0.0)) == 0.1
    assert zl.inside_keep_out((1.0, 0.3)) and not zl.inside_keep_out((9.0, 9.0))


@pytest.mark.parametrize("bad, why", [
    ({"kind": "no_go", "polygon": KEEP["polygon"]}, "kind must be one of"),
    ({"kind": "keep_out", "polygon": [[0, 0], [1, 1]]}, "3 to 256 points"),
    ({"kind": "keep_out", "polygon": [[0, 0], [1, 0], [2, 0]]}, "enclose an area"),
    ({"kind": "keep_out", "polygon": [[0, 0], [1, 0], [1, float("nan")]]}, "point 2"),
    ({"kind": "keep_out", "polygon": [[0, 0], [1, 0], [1, True]]}, "point 2"),
    ({"kind": "keep_out", "polygon": [[0, 0], [1, 0], [1, 1]], "speed_mps": 0.1}, "no speed_mps"),
    ({"kind": "speed_limit", "polygon": [[0, 0], [1, 0], [1, 1]]}, "needs speed_mps"),
    ({"kind": "speed_limit", "polygon": [[0, 0], [1, 0], [1, 1]], "speed_mps": 2.0}, "needs speed_mps"),
    ({"kind": "keep_out", "polygon": [[0, 0], [1, 0], [1, 1]], "colour": "red"}, "unknown zone key"),
    ({"kind": "keep_out", "polygon": [[i, i % 2] for i in range(MAX_ZONE_POINTS + 1)]}, "3 to 256"),
    ([1, 2], "must be an object"),
])
def test_bad_zones_are_refused_with_the_reason(bad, why):
    with pytest.raises(ZoneError, match=why):
        zones_of([bad])
    with pytest.raises(ZoneError, match="at most 64 zones"):
        zones_of([KEEP] * (MAX_ZONES + 1))


# ------------------------------------------------------------------------------ the layers
def test_dw_caps_candidates_that_reach_a_speed_limit_zone_and_safety_halts_a_breach():
    cfg = Config()
    dw = DynamicWindow(cfg.dw, cfg.vessel.hull_radius_m)
    obs = np.zeros((100, 60), dtype=bool)
    kw = dict(position=(2.6, 3.0), velocity=(0.15, 0.0), target=(7.0, 3.0), desired_speed=0.2,
              obstacles=obs, resolution=0.1, origin=(0.0, 0.0))
    free = dw.evaluate(**kw)
    cap = speed_cap_grid(zones_of([dict(SLOW, polygon=[[3.0, 0.0], [6.0, 0.0], [6.0, 6.0], [3.0, 6.0]])]),
                         obs.shape, 0.1, (0.0, 0.0))
    capped = dw.evaluate(**kw, speed_cap=cap)
    assert free.speed[free.best] > 0.12 >= 0.1 * cfg.dw.offset_factor
    ok, touching = capped.admissible, np.isfinite(capped.speed_cap)
    assert (ok & touching).any()  # slow candidates into the zone stay (edge ones at the cap)
    assert np.all(capped.speed[ok & touching] <= 0.1 * cfg.dw.offset_factor + 1e-9)
    # the same candidate (the candidate list only grows at its end) is refused under the cap
    assert capped.speed_cap[free.best] == 0.1 and not capped.admissible[free.best]
    assert np.allclose(capped.accelerations[:len(free.accelerations)], free.accelerations)
    far = dw.evaluate(**dict(kw, position=(8.5, 3.0), target=(9.5, 3.0)), speed_cap=cap)
    assert far.speed_cap is None  # nothing capped within reach: the plain window

    # the safety layer: a push into a keep-out zone halts (braking), away from it does not
    sm = SafetyMonitor(cfg)
    zone = (Zone("keep_out", ((3.0, 2.0), (4.0, 2.0), (4.0, 4.0), (3.0, 4.0))),)
    sm.zone_source = lambda: zone

    def nav(x, vx):
        return NavEstimate(0.0, np.array([x, 3.0, 0.0]), np.array([vx, 0.0]), 0.0, True, 0.0)

    f_fwd = sm.allocator.allocate(np.array([8.0, 0.0, 0.0]))
    assert np.array_equal(sm.filter(0.0, f_fwd, nav(2.0, 0.1)), f_fwd)  # 0.73 m short of it
    out = sm.filter(0.02, f_fwd, nav(2.5, 0.25))
    assert sm.latched_kind == "keep_out" and sm.zone_stops == 1 and "keep-out zone" in sm.latched
    assert (sm.allocator.T @ out)[0] < 0  # braking against the motion
    sm2 = SafetyMonitor(cfg)
    sm2.zone_source = lambda: zone
    f_back = sm2.allocator.allocate(np.array([-8.0, 0.0, 0.0]))
    assert np.array_equal(sm2.filter(0.0, f_back, nav(2.6, -0.2)), f_back)  # leaving it
    assert sm2.filter(0.0, np.zeros(3), nav(2.6, 0.0)).tolist() == [0.0, 0.0, 0.0] \
        and not sm2.latched  # standing still next to it


# ------------------------------------------------------------------------------ files
def test_scenario_and_mission_files_carry_zones():
    sc = _scenario((20.0, 3.2), [KEEP | {"polygon": [[9.0, 2.0], [10.0, 2.0], [10.0, 4.0]]}, SLOW])
    assert [z.kind for z in sc.zones] == ["keep_out", "speed_limit"] and sc.zones[0].name == "pier"
    for zones, start, goal, why in [
        ([{"kind": "keep_out", "polygon": [[1, 1], [3, 1], [3, 5]]}], (2.5, 3.0, 0.0), (20.0, 3.2),
         "start.pose.*inside zones\\[0\\]"),
        ([{"kind": "keep_out", "polygon": [[19, 2], [21, 2], [21, 5]]}], (2.0, 3.2, 0.0), (20.5, 3.2),
         "goal.position.*inside zones\\[0\\]"),
        ([{"kind": "keep_out", "polygon": [[90, 90], [91, 90], [91, 91]]}], (2.0, 3.2, 0.0), (20.0, 3.2),
         "zones\\[0\\]: lies outside the map"),
        ([{"kind": "speed_limit", "polygon": [[9, 2], [10, 2], [10, 4]]}], (2.0, 3.2, 0.0), (20.0, 3.2),
         "zones\\[0\\]: a speed_limit zone needs speed_mps"),
    ]:
        with pytest.raises(ScenarioError, match=why):
            _scenario(goal, zones, start=start)
    # mission files: JSON and .plan both keep kind, cap, name and order
    items = items_of([{"kind": "waypoint", "xy": [6.0, 2.0]}])
    m = mf.MissionFile(items, (Zone.from_dict(SLOW).to_dict(), KEEP), mf.Origin(63.4385, 10.3999))
    back = mf.loads(mf.dumps(m))
    assert back.zones == m.zones
    plan = mf.plan_from_mission(m, m.origin)
    assert len(plan["geoFence"]["polygons"]) == 1  # QGroundControl sees the keep-out zone only
    again = mf.mission_from_plan(json.loads(json.dumps(plan)), m.origin)
    assert [z["kind"] for z in again.zones] == ["speed_limit", "keep_out"]
    assert again.zones[0]["speed_mps"] == 0.1 and again.zones[1]["name"] == "pier"
    for a, b in zip(again.zones, m.zones):
        assert np.allclose(a["polygon"], b["polygon"], atol=1e-6)
    jsonschema_rs = pytest.importorskip("jsonschema_rs")
    jsonschema_rs.validate(mf.MISSION_SCHEMA, json.loads(mf.dumps(m)))
    bad = json.loads(mf.dumps(m))
    del bad["zones"][0]["speed_mps"]
    with pytest.raises(jsonschema_rs.ValidationError):
        jsonschema_rs.validate(mf.MISSION_SCHEMA, bad)
    with pytest.raises(mf.MissionFileError, match="needs speed_mps"):
        mf.loads(json.dumps(bad))


# ------------------------------------------------------------------------------ the API
def test_zones_over_the_api_bad_input_is_a_422_and_changes_nothing():
    import warnings

    from console.api.app import create_app
    from console.api.auth import AuthPolicy
    from console.live.runtime import ConsoleRuntime

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    rt = ConsoleRuntime("open-water", speed=0)
    tok = {"Authorization": "Bearer zones-test-token-0123456789"}
    try:
        rt.start()
        rt.wait_for(lambda s: s.pose is not None and s.mode == "following", timeout=60)
        rt.set_paused(True)
        with TestClient(create_app(rt, auth=AuthPolicy(token=tok["Authorization"][7:]))) as c:
            assert c.get("/api/zones", headers=tok).json() == {"zones": [], "seq": 0}
            keep = {"kind": "keep_out", "polygon": [[9.0, 2.0], [10.0, 2.0], [10.0, 4.0], [9.0, 4.0]],
                    "name": "buoy field"}
            assert c.put("/api/zones", json={"zones": [keep]}).status_code == 401  # no token
            bad = [
                ({"zones": [{"kind": "keep_out", "polygon": [[0, 0], [1, 1]]}]}, "polygon"),
                ({"zones": [{"kind": "speed_limit", "polygon": keep["polygon"]}]}, "needs speed_mps"),
                ({"zones": [{"kind": "keep_out", "polygon": [[0, 0], [1, 0], [2, 0]]}]}, "enclose an area"),
                ({"zones": [{"kind": "keep_out", "polygon": [[90, 90], [91, 90], [91, 91]]}]},
                 "zone 0 lies outside the map"),
                ({"zones": [dict(keep, polygon=[[19, 2], [21, 2], [21, 5], [19, 5]])]},
                 "mission item 0 \\(still to come\\) \\(20, 3.2\\) is inside keep-out zone 0"),
                ({"zones": [dict(keep, colour="red")]}, "colour"),
                ({"zones": [dict(keep, polygon=[[9, 2], [10, "2"], [10, 4]])]}, "polygon"),
                ({"zones": [keep] * 65}, "zones"),
                ({"zone": [keep]}, "zone"),
            ]
            seq0 = rt.snapshot().applied_seq
            for body, why in bad:
                r = c.put("/api/zones", json=body, headers=tok)
                assert r.status_code == 422, (body, r.text)
                assert isinstance(r.json()["detail"], str)
                assert re.search(why, r.json()["detail"]), (why, r.json()["detail"])
                assert rt.snapshot().zones == () and rt.snapshot().applied_seq == seq0
                assert c.get("/api/zones").json()["zones"] == []
            slow = {"kind": "speed_limit", "polygon": [[12, 0], [14, 0], [14, 6.4], [12, 6.4]],
                    "speed_mps": 0.1}
            r = c.put("/api/zones", json={"zones": [keep, slow]}, headers=tok)
            assert r.status_code == 200 and r.json()["seq"] > seq0, r.text
            assert c.get("/api/zones").json()["zones"] == [dict(keep, speed_mps=None),
                                                           dict(slow, name="")]
            assert [z.kind for z in rt.snapshot().zones] == ["keep_out", "speed_limit"]
            assert rt.stack.zones == rt.snapshot().zones
            # a goal in a keep-out zone, or one the zones cut off, is refused in metres
            r = c.post("/api/goal", json={"x": 9.5, "y": 3.0}, headers=tok)
            assert r.status_code == 422 and "inside keep-out zone 0 'buoy field'" in r.json()["detail"]
            wall = {"kind": "keep_out", "polygon": [[15, -0.5], [16, -0.5], [16, 7.0], [15, 7.0]]}
            assert c.put("/api/zones", json={"zones": [wall]}, headers=tok).status_code == 200
            r = c.post("/api/goal", json={"x": 17.0, "y": 3.0}, headers=tok)
            assert r.status_code == 422 and "cannot be reached" in r.json()["detail"], r.text
            r = c.delete("/api/zones", headers=tok)
            assert r.status_code == 200 and r.json()["zones"] == [] and rt.snapshot().zones == ()
            spec = c.get("/openapi.json").json()["paths"]["/api/zones"]
            assert {"get", "put", "delete"} <= set(spec) and "422" in spec["put"]["responses"]
            assert all(spec[m]["summary"] for m in ("get", "put", "delete"))
    finally:
        rt.shutdown()


# ------------------------------------------------------------------------------ closed loop
def _random_missions(n: int, seed: int) -> list:
    """Short missions (1.5-2 m) across the basin, each with a keep-out zone square across the
    straight line from start to goal (0.6-1.0 m wide, 0.24-0.5 m deep, at its middle, both
    ends >= 0.6 m from it)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        s = np.array([rng.uniform(1.5, 22.5), rng.uniform(1.3, 5.1)])
        ang = rng.uniform(-np.pi, np.pi)
        length = rng.uniform(1.5, 2.0)
        g = s + length * np.array([np.cos(ang), np.sin(ang)])
        if not (1.3 <= g[0] <= 23.0 and 1.3 <= g[1] <= 5.1):
            continue
        u = (g - s) / length
        nrm = np.array([-u[1], u[0]])
        m = 0.5 * (s + g)
        w, d = rng.uniform(0.3, 0.5), rng.uniform(0.12, 0.25)  # half across, half along
        poly = [m - d * u - w * nrm, m + d * u - w * nrm, m + d * u + w * nrm, m - d * u + w * nrm]
        zone = {"kind": "keep_out", "polygon": [[float(a), float(b)] for a, b in poly]}
        if Zone.from_dict(zone).distance(np.array([s, g])).min() < 0.6:
            continue  # an end within the zone's margin is snapped out of reach (as by a wall)
        out.append(_scenario(g, [zone], start=(float(s[0]), float(s[1]), float(ang)), limit=35.0,
                             config={"los": {"speed_mps": 0.3}}))
    return out


BATCH = 20
"""Missions of the keep-out batch (~19 s simulated each, ~0.8 s of CI time: docs/zones.md has
the figures of 30)."""


@pytest.mark.slow
def test_a_keep_out_zone_across_the_straight_path_is_never_entered():
    """Seeded random missions, each with a keep-out zone across its straight line: the
    vessel's centre (the simulator's truth, every control tick) never enters it; its hull
    stays clear too; (nearly) all arrive (docs/zones.md has the figures)."""
    hull = Config().vessel.hull_radius_m
    arrived, worst, stops = 0, math.inf, 0
    for i, sc in enumerate(_random_missions(BATCH, seed=18)):
        res = run_scenario(sc, seed=i)
        xy = np.array([[r[1], r[2]] for r in res.control_rows])
        z = sc.zones[0]
        assert not z.contains(xy).any(), (i, res.report["outcome"])
        worst = min(worst, float(z.distance(xy).min()))
        arrived += res.report["outcome"] == "reached_goal"
        stops += sum(e["kind"] == "safety_stop" for e in res.report["events"])
        assert res.report["replans"] >= 0 and not res.report["collided"]
    print(f"keep-out batch: {arrived}/{BATCH} arrived, nearest centre {worst:.3f} m, "
          f"{stops} safety stops")
    assert worst > hull  # not even the hull touched a zone
    assert arrived >= BATCH - 2


@pytest.mark.slow
def test_a_speed_limit_zone_is_respected_and_zones_survive_a_recording(tmp_path):
    """Speed over ground (truth) inside a 0.08 m/s zone stays under the cap; a keep-out zone
    beside the path stays clear; the recording re-simulates to the same decisions."""
    from console.recording.replay import resimulate

    slow = {"kind": "speed_limit", "speed_mps": 0.08, "name": "slow",
            "polygon": [[3.5, -0.5], [3.9, -0.5], [3.9, 7.0], [3.5, 7.0]]}
    keep = {"kind": "keep_out", "polygon": [[4.2, 3.8], [4.6, 3.8], [4.6, 4.4], [4.2, 4.4]]}
    sc = _scenario((5.0, 3.2), [slow, keep], start=(2.2, 3.2, 0.0), limit=60.0)
    res = run_scenario(sc, seed=4, record=tmp_path / "zones.mcap")
    assert res.report["outcome"] == "reached_goal", res.report["events"][-3:]
    rows = np.array(res.trace_rows)
    sog = np.hypot(rows[:, 4], rows[:, 5])
    inside = sc.zones[0].contains(rows[:, 1:3])
    assert inside.sum() > 15 and sog[~inside].max() > 0.12  # it went faster outside
    assert sog[inside].max() <= 0.08 + 0.005, sog[inside].max()
    xy = np.array([[r[1], r[2]] for r in res.control_rows])
    assert not sc.zones[1].contains(xy).any()
    rs = resimulate(tmp_path / "zones.mcap")
    assert rs.identical, rs.summary
    assert any(e["kind"] == "zones" for e in rs.events)


@pytest.mark.slow
def test_zones_set_in_the_console_are_recorded_and_re_simulated(tmp_path):
    """SetZones through the runtime: applied by the loop, in the recording's /commands (the
    zones in force when it starts at tick 0, later changes at their ticks), and applied
    again by re-simulation and by a console replay (docs/zones.md: a console recording's
    re-simulation starts without the live estimator's state, so it is not tick-identical)."""
    from console.live.replay import replay_runtime
    from console.live.runtime import CommandError, ConsoleRuntime
    from console.recording.reader import McapLog
    from console.recording.replay import resimulate
    from console.runtime.commands import apply

    rt = ConsoleRuntime("open-water", speed=0, recordings=tmp_path / "rec")
    keep = {"kind": "keep_out", "polygon": [[5.0, 1.6], [5.5, 1.6], [5.5, 3.7], [5.0, 3.7]]}
    slow = {"kind": "speed_limit", "polygon": [[12.0, 0.0], [13.0, 0.0], [13.0, 6.4]],
            "speed_mps": 0.1, "name": "slow"}
    try:
        rt.start()
        seq = rt.set_zones([keep])
        rt.wait_for(lambda s: s.applied_seq >= seq and s.t > 1.0, timeout=60)
        with pytest.raises(CommandError, match="needs speed_mps"):
            rt.set_zones([dict(slow, speed_mps=None)])
        name = rt.start_recording()["name"]
        rt.wait_for(lambda s: s.recording.get("on") and s.t > 2.0, timeout=60)
        seq = rt.set_zones([keep, slow])
        t1 = rt.snapshot().t + 4.0
        rt.wait_for(lambda s: s.applied_seq >= seq and s.t > t1, timeout=120)
        path = rt.snapshot().path
        rt.stop_recording()
    finally:
        rt.shutdown()
    assert len(path) > 2 and not Zone.from_dict(keep).contains(path).any()  # planned round it
    log = McapLog(tmp_path / "rec" / name)
    cmds = [c for c in log.commands() if c["kind"] == "zones"]
    assert [c["tick"] for c in cmds][0] == 0 and [len(c["args"]["zones"]) for c in cmds] == [1, 2]
    rs = resimulate(log)
    assert rs.summary["operator_commands"].get("zones") == 2
    assert [e["message"] for e in rs.events if e["kind"] == "zones"] == [
        "zones set: 1 keep-out, 0 speed-limit", "zones set: 1 keep-out, 1 speed-limit"]
    assert rs.summary["agreement"]["mode"] > 0.9
    rp = replay_runtime(log, speed=0, autostart=False)
    try:
        for cmd in rp._replay_cmds.due(10 ** 9):
            apply(cmd, rp._replay_target)
        assert [z.to_dict() for z in rp.stack.zones] == [keep, slow]
    finally:
        rp.shutdown()


def test_each_layer_alone_keeps_the_vessel_out_of_a_keep_out_zone():
    """A route handed in straight through a keep-out zone (the planner bypassed): with the
    DW, the vessel waits in front of it; with the DW off (LOS straight at it), the safety
    layer halts it on the predicted breach. Neither enters it."""
    from console.runtime.session import Session

    keep = {"kind": "keep_out", "polygon": [[4.5, 2.4], [5.0, 2.4], [5.0, 4.0], [4.5, 4.0]]}
    route = np.stack([np.linspace(3.0, 7.5, 19), np.full(19, 3.2)], 1)
    hull = Config().vessel.hull_radius_m
    for dw in (True, False):
        sc = _scenario((7.5, 3.2), [keep], start=(3.0, 3.2, 0.0), config={"dw": {"enabled": dw}})
        s = Session.simulated(sc, seed=1)
        s.stack.set_mission(sc.waypoints, 0.0, route=route)  # after the zones: followed as is
        xy = []
        while s.loop._k * s.loop.dt_control < 14.0:
            s.loop.step()
            xy.append(s.backend.state.eta[:2].copy())
        xy = np.array(xy)
        z = sc.zones[0]
        assert s.stack.route is not None and len(s.stack.route.points) == 19  # still that route
        assert np.hypot(*(xy[-1] - xy[0])) > 0.5  # it did go towards the zone
        assert not z.contains(xy).any() and z.distance(xy).min() > hull, dw
        stops = s.loop.safety.status()["zone_stops"]
        assert (stops == 0) if dw else (stops >= 1 and s.loop.safety.latched_kind == "keep_out")
