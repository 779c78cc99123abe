"""Missions (issue 18 item 1): items, legs and progress that survive re-planning, station
keeping, pause / resume / skip / abort.

The defect this module keeps fixed: a 4-waypoint mission with one unknown buoy on leg 2 never
arrived, because a re-plan went from the vessel's position through *all* waypoints, the first
(already passed) one included, and the vessel turned back to it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.apps.runner import run_scenario
from console.gnc.mission import (
    ItemKind,
    MissionError,
    MissionItem,
    MissionState,
    MissionStatus,
    items_of,
    waypoint_items,
)
from console.missions.scenario import ScenarioError, scenario_from_dict

WPS = [[6.0, 1.5], [11.0, 5.0], [16.0, 1.5], [18.0, 4.5]]
BUOY = {"name": "buoy", "kind": "circle", "center": [9.5, 3.95], "radius": 0.3}
"""On leg 2 (waypoint 0 -> 1), 70 % along it: seen, and re-planned for, after waypoint 0."""


def _scenario(goal: dict, obstacles=(), limit: float = 300.0):
    d = {"name": "mission-test", "time_limit_s": limit,
         "map": {"builtin": "mclab", "known": True}, "start": {"pose": [2.0, 3.2, 0.0]},
         "goal": goal}
    if obstacles:
        d["obstacles"] = list(obstacles)
    return scenario_from_dict(d)


def _dist(rows, p) -> tuple[np.ndarray, np.ndarray]:
    t = np.array([r[0] for r in rows])
    pts = np.array([[r[1], r[2]] for r in rows])
    return t, np.hypot(*(pts - np.asarray(p)).T)


# ------------------------------------------------------------------------------ closed loop
@pytest.mark.slow
def test_four_waypoints_with_an_unknown_buoy_on_leg_2_arrive():
    """The issue's mission: the buoy is not in the map, is seen on leg 2 and forces a
    re-plan; the vessel must go on to waypoint 2, never back to waypoint 1."""
    res = run_scenario(_scenario({"waypoints": WPS}, [BUOY]), seed=1)
    rep = res.report
    assert rep["outcome"] == "reached_goal", (rep["outcome"], rep["events"][-5:])
    assert rep["replans"] >= 1  # the buoy was found on the way (else the test proves nothing)
    assert rep["mission"] == {"index": 4, "count": 4, "status": "done"}
    t, d0 = _dist(res.trace_rows, WPS[0])
    t_at_wp0 = t[np.argmax(d0 < 1.0)]
    t_replan = next(e["t"] for e in rep["events"] if e["kind"] == "replan")
    assert t_replan > t_at_wp0  # the buoy made the re-plan on leg 2, past waypoint 0
    # once it left waypoint 0 behind (2 m), it never came back to it
    t_left = t[(t > t_at_wp0) & (d0 > 2.0)][0]
    assert d0[t > t_left].min() > 1.0, d0[t > t_left].min()
    assert not rep["collided"] and rep["min_clearance_m"] > 0.1
    replans = [e for e in rep["events"] if e["kind"] == "replan"]
    assert all("lookahead point unchanged" not in e["message"] for e in replans), replans


def test_a_replan_goes_through_the_remaining_items_only():
    """Unit level: after waypoint 0 is passed, ``targets()`` no longer holds it."""
    m = MissionState(waypoint_items(np.array(WPS)))
    assert np.allclose(m.targets(), WPS)
    path = np.array([[2.0, 3.2]] + WPS)  # a straight route through the waypoints
    m.planned(path, path)
    assert m.passed(1.0, np.array([5.0, 2.0]), los_index=0) is None and m.index == 0
    m.passed(2.0, np.array([6.2, 1.6]), los_index=1)  # LOS switched past vertex 1 = wp 0
    assert m.index == 1
    assert np.allclose(m.targets(), WPS[1:])
    # a re-plan from wherever the vessel is now (a detour route with more nodes)
    detour = np.array([[7.0, 2.0], [8.0, 4.5], WPS[1], WPS[2], WPS[3]])
    m.planned(detour, detour)
    m.passed(3.0, np.array([7.5, 3.0]), los_index=1)
    assert m.index == 1  # wp 1 (index 2 of the detour) not yet passed
    m.passed(4.0, np.array([11.0, 5.0]), los_index=2)
    assert m.index == 2


def test_acceptance_radius_moves_on_early():
    items = (MissionItem(ItemKind.WAYPOINT, (6.0, 1.5), accept_m=1.0),
             MissionItem(ItemKind.WAYPOINT, (11.0, 5.0)))
    m = MissionState(items)
    path = np.array([[2.0, 3.2], [4.0, 2.5], [6.0, 1.5], [11.0, 5.0]])
    m.planned(path, path)
    skip = m.passed(1.0, np.array([5.3, 1.9]), los_index=1)  # 0.8 m off, LOS not past yet
    assert m.index == 1 and skip == 2


@pytest.mark.slow
def test_station_keep_holds_within_10_cm_for_60_s():
    items = [{"kind": "waypoint", "xy": [6.0, 3.2]},
             {"kind": "station_keep", "xy": [9.0, 2.0], "duration_s": 60.0,
              "heading_rad": 0.5},
             {"kind": "waypoint", "xy": [13.0, 3.2]}]
    res = run_scenario(_scenario({"items": items}, limit=240.0), seed=3)
    rep = res.report
    assert rep["outcome"] == "reached_goal", rep["events"][-5:]
    ev = rep["events"]
    t_hold = next(e["t"] for e in ev if e["kind"] == "holding")
    t_next = next(e["t"] for e in ev if e["kind"] == "plan" and e["t"] > t_hold)
    assert 59.5 <= t_next - t_hold <= 61.0, (t_hold, t_next)
    rows = np.array([r[:4] for r in res.trace_rows if t_hold + 5.0 <= r[0] <= t_next])
    err = np.hypot(rows[:, 1] - 9.0, rows[:, 2] - 2.0)
    assert len(rows) > 200 and err.max() <= 0.1, err.max()
    assert np.max(np.abs(np.angle(np.exp(1j * (rows[:, 3] - 0.5))))) < math.radians(5)


def test_heading_and_wait_items_hold_where_the_vessel_is():
    items = [{"kind": "heading", "heading_rad": 1.0}, {"kind": "wait", "duration_s": 5.0},
             {"kind": "waypoint", "xy": [5.0, 3.2]}]
    res = run_scenario(_scenario({"items": items}, limit=120.0), seed=2)
    rep = res.report
    assert rep["outcome"] == "reached_goal", rep["events"][-6:]
    kinds = [e["kind"] for e in rep["events"]]
    assert kinds.index("holding") < kinds.index("plan")
    # the heading item's heading is kept on the way to the waypoint
    assert abs(rep["final_pose"][2] - 1.0) < math.radians(5)
    # it turned on the spot: it stayed near the start until the plan
    t_plan = next(e["t"] for e in rep["events"] if e["kind"] == "plan")
    pts = np.array([[r[1], r[2]] for r in res.trace_rows if r[0] <= t_plan])
    assert np.hypot(pts[:, 0] - 2.0, pts[:, 1] - 3.2).max() < 0.15


# ------------------------------------------------------------------------------ operator
def test_pause_resume_skip_abort_on_a_stack():
    from console.runtime.session import Session

    sc = _scenario({"waypoints": WPS})
    s = Session.simulated(sc, seed=1)
    stack, loop = s.stack, s.loop
    loop.run(8.0)
    assert stack.mode.value == "following"
    t = s.backend.t
    stack.pause_mission(t)
    assert stack.mode.value == "paused"
    p0 = s.backend.state.eta[:2].copy()
    loop.run(t + 10.0)
    assert np.hypot(*(s.backend.state.eta[:2] - p0)) < 0.25  # held (it was moving at 0.2 m/s)
    snap = stack.snapshot()
    assert snap.mission.status == MissionStatus.PAUSED and snap.mission.hold_error_m < 0.25
    t = s.backend.t
    stack.resume_mission(t)
    assert stack.mode.value == "following"
    with pytest.raises(MissionError, match="not paused"):
        stack.resume_mission(t)
    stack.skip_mission(t, 3)
    assert stack.mission.index == 3 and np.allclose(stack.mission.targets(), [WPS[3]])
    with pytest.raises(MissionError, match="no mission item 7"):
        stack.skip_mission(t, 7)
    stack.abort_mission(t)
    assert stack.mode.value == "aborted" and stack.snapshot().mission.status.value == "aborted"
    with pytest.raises(MissionError, match="no mission in progress"):
        stack.pause_mission(t)


# ------------------------------------------------------------------------------ items
@pytest.mark.parametrize("bad, msg", [
    ([], "1 to 100 items"),
    ([{"kind": "teleport"}], "kind must be one of"),
    ([{"kind": "waypoint"}], "xy must be"),
    ([{"kind": "waypoint", "xy": [1, math.nan]}], "xy must be"),
    ([{"kind": "waypoint", "xy": [1, 2], "duration_s": 3}], "unknown key"),
    ([{"kind": "waypoint", "xy": [1, 2], "speed_mps": 5}], "speed_mps must be"),
    ([{"kind": "heading"}], "heading_rad is required"),
    ([{"kind": "wait", "duration_s": -1}], "duration_s must be"),
    ([{"kind": "station_keep", "xy": [1, 2], "duration_s": True}], "duration_s must be"),
    (["waypoint"], "expected an object"),
])
def test_bad_items_are_refused_with_the_item_named(bad, msg):
    with pytest.raises(MissionError, match=msg):
        items_of(bad)


def test_items_round_trip_as_plain_data():
    raw = [{"kind": "waypoint", "xy": [1.0, 2.0], "speed_mps": 0.3, "accept_m": 0.5},
           {"kind": "station_keep", "xy": [3.0, 2.0], "duration_s": 10.0, "heading_rad": 0.5},
           {"kind": "heading", "heading_rad": -1.0}, {"kind": "wait"}]
    items = items_of(raw)
    assert [it.to_dict() for it in items] == raw
    assert items_of([it.to_dict() for it in items]) == items


def test_scenario_goal_items_are_checked():
    with pytest.raises(ScenarioError, match="goal.items"):
        _scenario({"items": [{"kind": "wait", "duration_s": 1.0}]})
    with pytest.raises(ScenarioError, match=r"goal.items\[1\].xy.*outside the map"):
        _scenario({"items": [{"kind": "wait", "duration_s": 1.0},
                             {"kind": "waypoint", "xy": [90.0, 1.0]}]})
    with pytest.raises(ScenarioError, match="exactly one of"):
        _scenario({"position": [5.0, 3.0], "items": [{"kind": "waypoint", "xy": [5.0, 3.0]}]})


# ------------------------------------------------------------------------------ no progress
def _weak_thrusters(on_blocked: str):
    """A vessel whose thrusters barely move it (a fouled propeller, a current): it makes no
    progress towards its goal, whatever the planner does."""
    from dataclasses import replace

    sc = _scenario({"waypoints": [[12.0, 3.2]]}, limit=200.0)
    cfg = sc.config
    cfg = replace(cfg, vessel=replace(cfg.vessel, thrust_max_n=0.005),
                  mission=replace(cfg.mission, no_progress_s=15.0, on_blocked=on_blocked,
                                  max_blocked_replans=2))
    return sc, cfg


@pytest.mark.parametrize("action", ["hold", "replan"])
def test_no_progress_is_blocked_with_the_reason_in_metres(action):
    from console.runtime.session import Session

    sc, cfg = _weak_thrusters(action)
    s = Session.simulated(sc, seed=1, config=cfg)
    stack, loop = s.stack, s.loop
    loop.run(60.0)
    ev = [e for e in stack.events if e.kind == "blocked"]
    assert ev, [e.message for e in stack.events][-5:]
    first = ev[0].message
    assert "no progress for 15 s" in first and " m from item 0 at (12.00, 3.20)" in first
    if action == "hold":
        assert "holding position" in first and len(ev) == 1
    else:  # two re-plans, then it holds
        assert "re-planning (1 of 2)" in first and "re-planning (2 of 2)" in ev[1].message
        assert len(ev) == 3 and "holding position" in ev[2].message
        assert stack.replans >= 2
    assert stack.mode.value == "blocked"
    snap = stack.snapshot()
    assert snap.mission.status == MissionStatus.BLOCKED and "holding" in snap.mission.blocked
    p0 = s.backend.state.eta[:2].copy()
    loop.run(80.0)
    assert np.hypot(*(s.backend.state.eta[:2] - p0)) < 0.2  # holds where it was
    # the operator resumes: it tries again
    stack.resume_mission(s.backend.t)
    assert stack.mode.value == "following"


def test_no_progress_can_return_to_the_start():
    from console.runtime.session import Session

    sc, cfg = _weak_thrusters("return")
    s = Session.simulated(sc, seed=1, config=cfg)
    s.loop.run(30.0)
    ev = [e.message for e in s.stack.events if e.kind == "blocked"]
    assert ev and "returning to where the mission started (2.00, 3.20)" in ev[0]
    assert np.allclose(s.stack.mission.targets(), [[2.0, 3.2]], atol=0.05)


def test_the_recording_carries_the_mission_progress(tmp_path):
    pytest.importorskip("mcap")
    import json

    from mcap.reader import make_reader

    items = [{"kind": "heading", "heading_rad": 1.0}, {"kind": "wait", "duration_s": 3.0},
             {"kind": "waypoint", "xy": [4.0, 3.2]}]
    path = tmp_path / "m.mcap"
    rep = run_scenario(_scenario({"items": items}, limit=60.0), seed=2, record=path).report
    assert rep["outcome"] == "reached_goal"
    with open(path, "rb") as f:
        msgs = [json.loads(m.data) for _s, ch, m in make_reader(f).iter_messages()
                if ch.topic == "/mission"]
    seen = [(m["index"], m["status"]) for m in msgs]
    assert seen[0] == (0, "transit") and seen[-1] == (3, "done"), seen
    assert (0, "holding") in seen and (1, "holding") in seen and (2, "transit") in seen
    assert all(m["count"] == 3 and m["items"][0] == items[0] for m in msgs)
