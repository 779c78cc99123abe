"""The scan-matching SLAM in the closed loop (issue 5 items 2-3): it replaces the simulated
SLAM pose as the fusion's second source, redeploys on the known map, extends the known map
under the two guards of ch. 6.6.2, and runs the thesis' whole set-up."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from console.config import config_from_dict
from console.gnc.grid import OCCUPIED_THRESHOLD
from console.apps.runner import run_scenario
from console.missions.maps import mclab
from console.missions.scenario import load_scenario, scenario_from_dict
from sim.slam_survey import survey_map

HECTOR = {"navigation": {"slam": "hector"}}


def _with(sc, overrides):
    return replace(sc, config=config_from_dict(overrides, sc.config))


def test_in_loop_slam_feeds_the_fusion_and_stays_near_the_truth():
    """open-water: redeployed on the known basin map; bound 0.2 m (measured 0.04 m RMS, 0.14 m
    max, the worst in the basin's middle where the end walls are beyond the 6 m range)."""
    sc = _with(load_scenario("open-water"), HECTOR)
    rep = run_scenario(sc, seed=0).report
    assert rep["reached_goal"]
    assert rep["slam"]["source"] == "hector" and rep["slam"]["redeployed"]
    assert rep["slam"]["scans"] > 500
    err = rep["source_error_m"]["slam"]
    assert err["n"] > 500 and err["rms"] < 0.08 and err["max"] < 0.2, err
    assert rep["source_outages"]["slam"]["count"] == 0, rep["source_outages"]
    assert rep["pose_error_m"]["max"] < 0.1


def test_slam_carries_the_navigation_through_a_mocap_freeze():
    sc = _with(load_scenario("nav-mocap-freeze"), HECTOR)
    rep = run_scenario(sc, seed=0).report
    assert rep["reached_goal"] and rep["failsafe_stops"] == 0
    assert rep["source_outages"]["mocap"]["count"] >= 1  # the freeze was detected ...
    assert rep["source_outages"]["slam"]["count"] == 0   # ... and SLAM held the estimate
    assert rep["pose_error_m"]["max"] < 0.15


def test_survey_map_matches_the_basin():
    truth = mclab()
    m = survey_map(truth, seed=0)
    assert m.shape == truth.shape and m.origin == truth.origin
    water = truth.data == 0
    walls = truth.data > OCCUPIED_THRESHOLD
    # wall cells that face the water (what a LIDAR in the basin can see)
    from scipy.ndimage import binary_dilation

    seen_walls = walls & binary_dilation(water, iterations=1)
    occ = m.data > OCCUPIED_THRESHOLD
    # within one cell (the survey map's hits land on either side of the true wall face)
    near_occ = binary_dilation(occ, iterations=1)
    assert near_occ[seen_walls].mean() > 0.95
    assert (m.data[water] == 0).mean() > 0.9
    open_water = water & ~binary_dilation(walls, iterations=1)
    assert occ[open_water].mean() < 0.005


@pytest.mark.slow
def test_thesis_setup_scenario_fuses_mocap_and_redeployed_slam():
    sc = load_scenario("thesis-setup")
    assert sc.config.navigation.slam == "hector"
    assert (sc.prior_map.data != sc.truth_map.data).any()  # the survey's map, not the truth
    rep = run_scenario(sc, seed=0).report
    assert rep["reached_goal"] and not rep["collided"]
    assert rep["slam"]["redeployed"]
    assert rep["source_outages"]["slam"]["count"] == 0
    assert rep["source_error_m"]["slam"]["max"] < 0.2


UNKNOWN = {
    "name": "unknown-basin", "time_limit_s": 60.0,
    "map": {"builtin": "mclab", "known": False},
    "start": {"pose": [2.0, 3.2, 0.0]}, "goal": {"position": [8.0, 3.2]},
    "config": {"navigation": {"slam": "hector"},
               "slam": {"known_map_update_s": 2.0}},
}


def test_known_map_is_extended_from_the_slam_map_while_the_guards_hold():
    sc = scenario_from_dict(UNKNOWN)
    assert (sc.prior_map.data < 0).all()
    from console.gnc.stack import GNCStack
    from console.runtime.loop import GNCLoop, SimClock
    from sim.backend import SimBackend

    def run(overrides):
        cfg = config_from_dict(overrides, sc.config)
        clock = SimClock()
        be = SimBackend(sc, cfg, clock, seed=0)
        st = GNCStack(cfg, sc.prior_map)
        st.set_mission(sc.waypoints, 0.0)
        GNCLoop(st, be, clock, cfg).run(20.0)
        return st

    st = run({})
    assert st.slam is not None and not st.slam.has_prior  # nothing known: an empty SLAM map
    assert st.slam_map_updates >= 2
    known = st.world.prior.data >= 0
    assert known.sum() > 2000
    truth = sc.truth_map.data
    agree = (st.world.prior.data[known] > OCCUPIED_THRESHOLD) == (truth[known] > OCCUPIED_THRESHOLD)
    assert agree.mean() > 0.97
    assert any(e.kind == "known_map_update" for e in st.events)
    # guard 1: an offset allowed to drift by nothing at all blocks every update
    st2 = run({"slam": {"offset_guard_m": 1e-9}})
    assert st2.slam_map_updates == 0 and (st2.world.prior.data < 0).all()


@pytest.mark.parametrize("bad", ["bogus", 3])
def test_navigation_slam_mode_is_checked(bad):
    from console.config import ConfigError

    with pytest.raises(ConfigError, match="navigation.slam"):
        config_from_dict({"navigation": {"slam": bad}})


def test_slam_pose_in_the_console_snapshot():
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime(_with(load_scenario("open-water"), HECTOR), speed=0)
    rt.start()
    try:
        s = rt.wait_for(lambda s: s.t > 5.0 and s.slam_pose is not None, timeout=30)
        assert np.hypot(*(s.slam_pose[:2] - s.truth_pose[:2])) < 0.2
    finally:
        rt.shutdown()
