"""Closed-loop runs of the built-in scenarios: simulated time, seeded, from a clean clone."""

import numpy as np
import pytest

from console.apps.runner import run_scenario
from console.missions.scenario import load_scenario

WALL_KEYS = {"loop_ms", "wall_s", "realtime_factor", "events", "tick_parts_ms"}


@pytest.fixture(scope="module")
def open_water():
    return run_scenario(load_scenario("open-water"), seed=1)


@pytest.mark.parametrize("name", ["open-water", "known-static"])
def test_reaches_goal_without_collision(name, open_water):
    res = open_water if name == "open-water" else run_scenario(load_scenario(name), seed=1)
    r = res.report
    assert r["reached_goal"], r
    assert not r["collided"]
    assert r["min_clearance_m"] > 0.05
    assert r["goal_error_m"] <= load_scenario(name).config.los.goal_radius_m + 1e-9
    assert r["time_s"] < load_scenario(name).time_limit_s
    # travelled distance is at least the straight line and not absurdly longer than the plan
    sc = load_scenario(name)
    straight = float(np.hypot(*(sc.goal - sc.start[:2])))
    assert straight - 0.5 <= r["path_length_m"] <= 1.3 * r["planned_path_length_m"] + 1.0


@pytest.mark.slow
def test_known_static_goes_around_the_obstacles():
    sc = load_scenario("known-static")
    res = run_scenario(sc, seed=3)
    t = np.array(res.trace_rows)
    xy = t[:, 1:3]
    d = sc.world().signed_distance(xy, 0.0)
    assert d.min() > sc.config.vessel.hull_radius_m  # hull never touches an obstacle
    assert res.report["planned_path_length_m"] > float(np.hypot(*(sc.goal - sc.start[:2]))) + 0.3


@pytest.mark.slow
def test_same_seed_same_report():
    from dataclasses import replace

    # 25 s: the path planned, the first obstacle in the LIDAR's view (the whole run is
    # test_known_static_goes_around_the_obstacles)
    sc = replace(load_scenario("known-static"), time_limit_s=25.0)
    a = run_scenario(sc, seed=7)
    b = run_scenario(sc, seed=7)
    ra = {k: v for k, v in a.report.items() if k not in WALL_KEYS}
    rb = {k: v for k, v in b.report.items() if k not in WALL_KEYS}
    assert ra == rb
    assert a.trace_rows == b.trace_rows
    # the seed does reach the sensors: another seed differs within the first 10 s already
    c = run_scenario(replace(sc, time_limit_s=10.0), seed=8)
    assert 10 < len(c.trace_rows) < len(a.trace_rows)
    assert c.trace_rows != a.trace_rows[:len(c.trace_rows)]


def test_trace_has_moving_obstacle_columns():
    sc = load_scenario("thesis-7.3-static")
    from dataclasses import replace

    from console.missions.obstacles import Obstacle

    mover = Obstacle(kind="circle", center=(12.0, 1.0), radius=0.2, velocity=(0.0, 0.05))
    sc2 = replace(sc, obstacles=sc.obstacles + (mover,), time_limit_s=5.0)
    res = run_scenario(sc2, seed=0)
    assert res.trace_header[-2:] == ["obs0_x", "obs0_y"]
    last = res.trace_rows[-1]
    assert last[-1] == pytest.approx(1.0 + 0.05 * last[0])


def test_unknown_static_scenario_reaches_its_goal_in_both_profiles():
    # The boxes are not in the map: the local planner takes the vessel round them.
    for profile in ("thesis", "default"):
        r = run_scenario(load_scenario("thesis-7.3-static", profile=profile), seed=0).report
        assert r["outcome"] == "reached_goal", (profile, r["outcome"], r["reason"])
        assert r["profile"] == profile and r["min_clearance_m"] > 0.1
