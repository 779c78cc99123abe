"""Closed loop with the local planner: every thesis chapter-7 scenario reaches its goal
without collision (simulated time, seeded), and a gap narrower than the hull is never
driven through."""

import numpy as np
import pytest

from console.apps.runner import run_scenario
from console.apps.thesis_suite import THESIS_SCENARIOS
from console.missions.scenario import load_scenario, scenario_from_dict

THESIS = list(THESIS_SCENARIOS)


@pytest.mark.parametrize("name", THESIS)
def test_thesis_scenario_reaches_goal_without_collision(name):
    sc = load_scenario(name)
    r = run_scenario(sc, seed=11).report
    assert not r["collided"], r
    assert r["reached_goal"], r
    assert r["min_clearance_m"] > 0.0
    # the chapter-7 scenarios run the thesis' system: its re-plan triggers only (ch. 6.7)
    assert r["profile"] == "thesis"
    assert set(r["replans_by_trigger"]) <= {"cross_track", "along_track", "lookahead_timeout"}, r


def test_unknown_static_obstacles_are_sensed_and_avoided():
    sc = load_scenario("thesis-7.3-static")
    res = run_scenario(sc, seed=2)
    xy = np.array(res.trace_rows)[:, 1:3]
    # the straight line runs through box-1: the vessel must have left it
    box1 = sc.obstacles[0]
    assert np.min(np.abs(xy[:, 1] - box1.center[1])[np.abs(xy[:, 0] - box1.center[0]) < 0.3]) > 0.3


def _gap_scenario(gap_m: float, second_gap: bool):
    # an unknown wall across the basin at x = 8 m with a gap at y = 3.2 m
    half = gap_m / 2
    obstacles = [
        {"kind": "box", "center": [8.0, (3.2 - half) / 2], "size": [0.2, 3.2 - half]},
    ]
    top_len = 6.45 - (3.2 + half)
    if second_gap:  # a wide second opening near the far wall
        top_len -= 2.05  # leaves a 2 m opening: "wide" for the risk-averse DW
        obstacles.append({"kind": "box", "center": [8.0, 3.2 + half + top_len / 2], "size": [0.2, top_len]})
    else:
        obstacles.append({"kind": "box", "center": [8.0, 3.2 + half + (top_len + 0.2) / 2],
                          "size": [0.2, top_len + 0.2]})
    return scenario_from_dict({
        "name": f"gap-{gap_m}-{'two' if second_gap else 'one'}",
        "time_limit_s": 200.0,
        "map": {"builtin": "mclab"},
        "start": {"pose": [3.0, 3.2, 0.0]},
        "goal": {"position": [13.0, 3.2]},
        "obstacles": obstacles,
    })


@pytest.mark.slow
def test_gap_narrower_than_hull_is_never_driven_through():
    sc = _gap_scenario(0.4, second_gap=False)
    r = run_scenario(sc, seed=0).report
    assert not r["collided"], r
    assert not r["reached_goal"]
    assert r["outcome"] in ("no_path", "time_limit")
    kinds = {e["kind"] for e in r["events"]}
    assert "no_path" in kinds or "dw_none" in kinds  # it said why it stopped
    assert r["final_pose"][0] < 8.0  # still on the near side of the wall


def test_narrow_gap_with_a_wider_one_elsewhere_replans_through_the_wide_one():
    sc = _gap_scenario(0.4, second_gap=True)
    res = run_scenario(sc, seed=0)
    r = res.report
    assert not r["collided"], r
    assert r["reached_goal"], r
    assert r["replans"] >= 1
    xy = np.array(res.trace_rows)[:, 1:3]
    crossing = xy[np.argmin(np.abs(xy[:, 0] - 8.0))]
    assert crossing[1] > 4.4  # went through the wide gap near the far wall
