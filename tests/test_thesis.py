"""The thesis profile (issue 19 item 1): the thesis' own system runs chapter 7's scenarios and
shows the thesis' behaviours; the default profile is ours. Closed-loop runs are seeded and in
simulated time; each assertion names the outcome it expects."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from console.apps.runner import run_scenario
from console.apps.suite import score_trace
from console.config import (THESIS_PROFILE, Config, ConfigError, apply_profile, config_from_dict,
                            load_config)
from console.missions.scenario import ScenarioError, load_scenario, scenario_from_dict


# ------------------------------------------------------------------ the profile mechanics
def test_thesis_profile_sets_the_thesis_system_and_default_undoes_it():
    th = apply_profile("thesis")
    assert th.profile.name == "thesis"
    assert not th.dw.predict_moving and not th.dw.colregs and not th.dw.evade
    assert not th.replan.blocked_path and not th.los.switch_on_pass
    assert th.dw.preset == "experiments" and th.dw.alpha == pytest.approx(0.09)
    back = apply_profile("default", th)
    assert back == Config()  # every key the thesis profile sets comes back to our default
    # a key outside the profile survives a profile switch
    tuned = dataclasses.replace(th, map=dataclasses.replace(th.map, weigh_max=3.0))
    assert apply_profile("default", tuned).map.weigh_max == 3.0


def test_every_thesis_profile_key_differs_from_the_default():
    d = Config()
    same = [f"{sec}.{k}" for sec, keys in THESIS_PROFILE.items() for k, v in keys.items()
            if getattr(getattr(d, sec), k) == v]
    assert not same, f"thesis profile keys equal to the default: {same}"


def test_preset_keeps_the_profile_keys():
    # the D.1 column sets only the weights: a preset over the thesis profile stays static-frame
    cfg = config_from_dict({"dw": {"preset": "simulations"}}, apply_profile("thesis"))
    assert cfg.dw.preset == "simulations" and cfg.dw.alpha == pytest.approx(0.25)
    assert not cfg.dw.predict_moving and cfg.profile.name == "thesis"


def test_profile_in_a_config_table_and_a_bad_name(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[profile]\nname = "thesis"\n[dw]\ngamma = 10.0\n')
    cfg = load_config(f)
    assert cfg.profile.name == "thesis" and not cfg.dw.predict_moving and cfg.dw.gamma == 10.0
    f.write_text('[profile]\nname = "thesys"\n')
    with pytest.raises(ConfigError, match="profile.name: must be 'default' or 'thesis'"):
        load_config(f)


def test_scenario_profile_and_the_command_line_override():
    assert load_scenario("thesis-7.5.1-crossing").config.profile.name == "thesis"
    assert load_scenario("open-water").config.profile.name == "default"
    ours = load_scenario("thesis-7.5.1-crossing", profile="default").config
    assert ours.profile.name == "default" and ours.dw.predict_moving
    assert ours.dw.preset == "experiments"  # the scenario's own [config] still applies on top
    base = {"map": {"builtin": "mclab"}, "start": {"pose": [2.0, 3.2, 0.0]},
            "goal": {"position": [6.0, 3.2]}}
    with pytest.raises(ScenarioError, match=r"profile\.name: must be"):
        scenario_from_dict({**base, "profile": {"name": "old"}})
    with pytest.raises(ScenarioError, match=r"profile.*unknown key"):
        scenario_from_dict({**base, "profile": {"nmae": "thesis"}})


def test_cli_profile_reaches_the_report(tmp_path, capsys):
    from console.cli import main

    rep = tmp_path / "r.json"
    sc = tmp_path / "s.toml"
    sc.write_text('time_limit_s = 3.0\n[profile]\nname = "thesis"\n[map]\nbuiltin = "mclab"\n'
                  '[start]\npose = [2.0, 3.2, 0.0]\n[goal]\nposition = [6.0, 3.2]\n')
    import json

    assert main(["run", str(sc), "--report", str(rep)]) == 0
    assert json.loads(rep.read_text())["profile"] == "thesis"
    assert main(["run", str(sc), "--report", str(rep), "--profile", "default"]) == 0
    assert json.loads(rep.read_text())["profile"] == "default"
    with pytest.raises(SystemExit):
        main(["run", str(sc), "--profile", "nope"])


# ------------------------------------------------------------------ chapter 7's behaviours
def _run(name: str, profile: str | None, seed: int):
    sc = load_scenario(name, profile=profile)
    return sc, run_scenario(sc, seed=seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 11])
def test_751_thesis_profile_crosses_ahead_of_the_box(seed):
    """Thesis 7.5.1 (fig. 7.17 c-d): the static-frame DW brings the vessel into the box's
    course and crosses ahead of it; the collision is avoided and the path re-planned."""
    _, res = _run("thesis-7.5.1-crossing", None, seed)
    r = res.report
    assert r["profile"] == "thesis"
    assert r["reached_goal"] and not r["collided"], r["outcome"]
    s = score_trace(res.trace_header, res.trace_rows, ["crossing_give_way"], report=r)
    assert any(x.startswith("crossed ahead") for x in s["encounters"][0]["reasons"]), s
    assert r["replans"] >= 1 and "blocked_path" not in r["replans_by_trigger"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3])
def test_73_thesis_profile_replans_on_cross_track_error(seed):
    """Thesis 7.3 (fig. 7.9): avoiding the second box drives the vessel off the path, and the
    cross-track error makes the re-planner act; the goal is reached."""
    _, res = _run("thesis-7.3-static", None, seed)
    r = res.report
    assert r["reached_goal"] and not r["collided"], r["outcome"]
    assert r["replan_triggers"], "no re-plan"
    assert r["replan_triggers"][0]["trigger"] == "cross_track", r["replan_triggers"]
    assert r["replan_triggers"][0]["why"].startswith("cross-track error")


@pytest.mark.slow
def test_76_default_profile_tracks_the_virtual_box():
    """Thesis 7.6 in our profile: the moving virtual box is tracked like a real obstacle, so
    it is predicted instead of being re-drawn as a static wall every scan (11 re-plans and
    0.21 m before the virtual returns reached the tracker)."""
    _, res = _run("thesis-7.6-virtual", "default", 0)
    r = res.report
    assert r["profile"] == "default"
    assert r["reached_goal"] and not r["collided"]
    assert r["replans"] <= 2, r["replans_by_trigger"]
    assert r["min_clearance_m"] > 0.4


def test_suite_thesis_command_prints_both_profiles(tmp_path, capsys, monkeypatch):
    # the command's plumbing on two short runs (the six full runs: docs/thesis-comparison.md)
    import json

    from console.apps import thesis_suite
    from console.cli import main

    monkeypatch.setattr(thesis_suite, "THESIS_SCENARIOS", ("thesis-7.5.1-crossing",))
    real = thesis_suite.run_one

    def short(name, profile, seed, figures=None):
        import console.missions.scenario as ms

        orig = ms.load_scenario
        monkeypatch.setattr(ms, "load_scenario", lambda n, profile=None: dataclasses.replace(
            orig(n, profile=profile), time_limit_s=8.0))
        try:
            return real(name, profile, seed, figures)
        finally:
            monkeypatch.setattr(ms, "load_scenario", orig)

    monkeypatch.setattr(thesis_suite, "run_one", short)
    out = tmp_path / "t.json"
    assert main(["suite", "thesis", "--report", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert [(r["scenario"], r["profile"]) for r in rep["runs"]] == [
        ("thesis-7.5.1-crossing", "thesis"), ("thesis-7.5.1-crossing", "default")]
    err = capsys.readouterr().err
    assert "| 7.5.1-crossing | thesis | time_limit |" in err
    assert "| 7.5.1-crossing | default | time_limit |" in err


def test_profile_named_in_a_config_file_keeps_the_scenario_config(tmp_path):
    # a --config file that names a profile: the scenario is built in that profile, its own
    # [config] on top, the file's keys last; --profile on the command line wins
    from console.cli import _load

    f = tmp_path / "c.toml"
    f.write_text('[profile]\nname = "default"\n[dw]\ngamma = 30.0\n')
    sc = _load("thesis-7.3-static", str(f))
    assert sc.config.profile.name == "default" and sc.config.dw.predict_moving
    assert sc.config.dw.preset == "experiments"  # the scenario's [config.dw] survives
    assert sc.config.dw.gamma == 30.0
    th = _load("thesis-7.3-static", str(f), "thesis")
    assert th.config.profile.name == "thesis" and not th.config.dw.predict_moving
    assert th.config.dw.gamma == 30.0


def test_serve_profile_applies_to_every_scenario_loaded_later():
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime("open-water", speed=0, autostart=False, profile="thesis")
    try:
        assert rt.config.profile.name == "thesis"
        assert rt.config.lidar.blind_sectors_deg == ()  # open-water's own lidar, not 7.2's
        rt.load_scenario("thesis-7.5.1-crossing", wait_s=0.0)  # queued: loaded in "thesis"
    finally:
        rt.shutdown()


# ------------------------------------------- 7.4: partially known map, SLAM map update
def test_map_unknown_regions_start_unexplored_and_bad_ones_are_one_line_errors():
    from console.gnc.mapping import region_mask

    sc = load_scenario("thesis-7.4-thin-moving")
    rect = np.array([[9.5, -0.5], [16.5, -0.5], [16.5, 7.0], [9.5, 7.0]])
    m = region_mask(sc.truth_map, [rect])
    assert (sc.prior_map.data[m] == -1).all()  # walls and water of the region: unexplored
    assert (sc.truth_map.data[m] == 100).sum() > 100 and (sc.truth_map.data[m] == 0).sum() > 4000
    assert (sc.prior_map.data[~m] == sc.truth_map.data[~m]).all()  # the rest stays known
    base = {"map": {"builtin": "mclab", "unknown": []}, "start": {"pose": [2.0, 3.2, 0.0]},
            "goal": {"position": [6.0, 3.2]}}
    poly = scenario_from_dict({**base, "map": {"builtin": "mclab",
                                               "unknown": [[[3.0, 1.0], [5.0, 1.0], [4.0, 3.0]]]}})
    assert poly.prior_map.data[poly.prior_map.world_to_cell(np.array([4.0, 1.5]))[0],
                               poly.prior_map.world_to_cell(np.array([4.0, 1.5]))[1]] == -1
    for bad, msg in [([[5.0, 1.0, 4.0, 3.0]], r"map\.unknown\[0\]: a rectangle is \[x0, y0, x1, y1\]"),
                     ([[[0.0, 0.0], [1.0, 1.0]]], r"map\.unknown\[0\]: a polygon needs 3"),
                     ([[100.0, 100.0, 101.0, 101.0]], r"map\.unknown\[0\]: covers no cell"),
                     ([[1.0, 2.0, 3.0]], r"map\.unknown\[0\]: expected a list of 4 numbers"),
                     ("all", r"map\.unknown: expected a list of"),
                     ([[0.0, 0.0, "x", 1.0]], r"map\.unknown\[0\]\[2\]")]:
        with pytest.raises(ScenarioError, match=msg) as e:
            scenario_from_dict({**base, "map": {"builtin": "mclab", "unknown": bad}})
        assert "\n" not in str(e.value)
    with pytest.raises(ScenarioError, match=r"map\.unknown: needs known = true"):
        scenario_from_dict({**base, "map": {"builtin": "mclab", "known": False,
                                            "unknown": [[0.0, 0.0, 1.0, 1.0]]}})


BAR_HALF = np.array([0.05, 0.2])  # thesis-7.4-thin-moving's bag: 0.1 m x 0.4 m


def _bar_distance(xy, bar_center):
    d = np.maximum(np.abs(np.asarray(xy, float) - bar_center) - BAR_HALF, 0.0)
    return np.hypot(d[..., 0], d[..., 1])


def _bar_at(rows, t):
    k = min(int(np.searchsorted(rows[:, 0], t)), len(rows) - 1)
    return rows[k, 6:8]


def _lasting_writes(report):
    """Cells the known-map update marked occupied and never cleared: {(x, y): t written}."""
    cur: dict[tuple, float] = {}
    for w in report["slam"]["known_map_writes"]:
        for p in w["occupied_xy"]:
            cur[tuple(p)] = w["t"]
        for p in w["cleared_xy"]:
            cur.pop(tuple(p), None)
    return cur


def _one_cell_views(sc, rows):
    """Guidance ticks at which the simulated LIDAR, at the run's true pose, sees the bag as at
    most one map cell while it would see >= 3 without the mount's blind sectors."""
    from console.missions.obstacles import ObstacleWorld
    from sim.lidar import Lidar

    w = ObstacleWorld(sc.obstacles)
    lc = sc.config.lidar
    blind, open_ = Lidar(lc, None, w), Lidar(dataclasses.replace(lc, blind_sectors_deg=()), None, w)

    def cells(lidar, pose, t):
        r = lidar.true_ranges(pose, t)
        r = np.where(np.isfinite(r) & (r > 0.2), r, np.inf)  # not the pillars (0.08 m)
        return len({tuple(c) for c in np.floor(lidar.points(pose, r) / 0.1).astype(int)})

    return [row[0] for row in rows if _bar_distance(row[1:3], row[6:8]) < 3.5
            and cells(blind, row[1:4], row[0]) <= 1 and cells(open_, row[1:4], row[0]) >= 3]


@pytest.mark.slow
def test_74_thesis_profile_writes_the_thin_bag_into_the_known_map_and_must_replan():
    """Thesis 7.4 (fig. 7.13): the bag, in the unexplored part, is seen as one cell (the blind
    spot); the redeployed SLAM map maps it and the update writes it into the known map; the
    bag moves on, the bad obstacle stays on the path, and the goal is reached only after a
    re-plan (one of the three criteria of 6.7)."""
    sc = load_scenario("thesis-7.4-thin-moving")
    assert sc.config.profile.name == "thesis" and sc.config.slam.known_map_write_once
    res = run_scenario(sc, seed=0)
    r, rows = res.report, np.array(res.trace_rows)
    assert r["slam"]["source"] == "hector" and r["slam"]["redeployed"]
    assert r["reached_goal"] and not r["collided"], r["outcome"]
    # the blind spot: the bag ahead seen as a single cell
    one = _one_cell_views(sc, rows)
    assert one and one[0] < 50.0, one
    # the bad obstacle: cells marked occupied next to the bag where it was when they were
    # written, never cleared, in water (the truth is free there), the bag far from them at the
    # end, and on the first plan's straight line (within hull radius + local inflation)
    bad = {p: t for p, t in _lasting_writes(r).items()
           if _bar_distance(p, _bar_at(rows, t)) < 0.15 and _bar_distance(p, rows[-1, 6:8]) > 0.8}
    assert len(bad) >= 2, _lasting_writes(r)
    xy = np.array(list(bad))
    truth = sc.truth_map
    assert all(truth.data[tuple(truth.world_to_cell(p))] == 0 for p in xy)
    reach = sc.config.vessel.hull_radius_m + sc.config.map.local_inflation_m
    assert (np.abs(xy[:, 1] - 3.2) < reach).any()
    t_bad = min(bad.values())
    # when the vessel comes near the bad cells the bag itself is off the route: what it
    # meets there is the bad obstacle (the same run without the update needs no re-plan, 4
    # of 4 seeds: docs/thesis-comparison.md, 7.4 — not run here, to keep the test cheap)
    d_bad = np.array([np.hypot(*(xy - row[1:3]).T).min() for row in rows])
    k = int(np.argmax(d_bad < 1.5))
    assert d_bad[k] < 1.5 and rows[k, 0] > t_bad
    assert _bar_distance(np.array([rows[k, 6], 3.2]), rows[k, 6:8]) > reach, rows[k]
    # the re-plan: after that, by one of the thesis' own criteria; then the goal
    trig = r["replan_triggers"]
    assert trig and trig[0]["t"] > rows[k, 0], (trig, rows[k, 0])
    assert {x["trigger"] for x in trig} <= {"cross_track", "along_track", "lookahead_timeout"}


@pytest.mark.slow
def test_74_default_profile_clears_what_the_bag_left_in_the_known_map():
    """Ours: the update takes only cells the SLAM is sure of, not within a tracked obstacle,
    and a once-unknown cell keeps following the SLAM map, so nothing of the bag stays and no
    re-plan is needed (slower: half speed while the course points into a blind sector)."""
    sc = load_scenario("thesis-7.4-thin-moving", profile="default")
    assert not sc.config.slam.known_map_write_once
    res = run_scenario(sc, seed=0)
    r, rows = res.report, np.array(res.trace_rows)
    assert r["reached_goal"] and not r["collided"] and r["replans"] == 0, r["replan_triggers"]
    assert r["slam"]["known_map_updates"] > 0  # the unexplored part was filled in
    def near_bag(p):
        return bool((_bar_distance(p, rows[:, 6:8]) < 0.15).any())

    written = [p for w in r["slam"]["known_map_writes"] for p in w["occupied_xy"] if near_bag(p)]
    assert written, "the SLAM map never showed the bag"  # it did reach the known map ...
    left = [p for p in _lasting_writes(r) if near_bag(p)]
    assert left == [], left  # ... and was cleared again


def test_known_map_update_guard_2_holds_it_while_a_source_is_switched_out():
    """6.6.2's second guard alone (guard 1 off): while motion capture is frozen and switched
    out of the fusion, the SLAM keeps mapping but nothing reaches the known map."""
    d = {"name": "guard-2", "time_limit_s": 24.0, "profile": {"name": "thesis"},
         "map": {"builtin": "mclab", "unknown": [[4.0, -0.5, 12.0, 7.0]]},
         "start": {"pose": [2.0, 3.2, 0.0]}, "goal": {"position": [10.0, 3.2]},
         "sensors": {"mocap_freezes": [[8.0, 16.0]]},
         "config": {"navigation": {"slam": "hector"}, "slam": {"offset_guard_m": 0.0}}}
    r = run_scenario(scenario_from_dict(d), seed=0).report
    ev = {e["kind"]: e for e in reversed(r["events"])}  # the first of each kind
    out, back = ev["source_out"]["t"], ev["source_in"]["t"]
    assert ev["source_out"]["message"].startswith("mocap switched out") and 8.0 <= out < back
    held = ev["known_map_held"]
    assert held["t"] == out and held["message"].endswith("mocap switched out of the fusion (guard 2)")
    assert not any("guard 1" in e["message"] for e in r["events"])
    ts = [w["t"] for w in r["slam"]["known_map_writes"]]
    assert any(t < out for t in ts) and any(t > back for t in ts)
    assert not any(out <= t < back for t in ts), ts


# ------------------------------------------- item 5: an independent in-loop SLAM
def _mid_basin_with_mocap_drift(guess_motion: str, drift_mps: float, t_end: float):
    """The in-loop SLAM in the basin's middle (both end walls beyond the 6 m range: the
    along-basin position is unobservable from a scan) while motion capture drifts along x
    from 10 s on; the real stack, simulator and loop, the drift added to the mocap samples."""
    from console.gnc.stack import GNCStack
    from console.runtime.loop import GNCLoop, SimClock
    from sim.backend import SimBackend

    sc = scenario_from_dict({
        "name": "mocap-drift", "map": {"builtin": "mclab"}, "start": {"pose": [6.5, 3.2, 0.0]},
        "goal": {"position": [16.0, 3.2]},
        "config": {"navigation": {"slam": "hector"}, "slam": {"guess_motion": guess_motion}}})
    clock = SimClock()
    be = SimBackend(sc, sc.config, clock, seed=0)
    read = be.read

    def drifting():
        f = read()
        if f.pose is not None and be.t > 10.0:
            f = dataclasses.replace(f, pose=np.asarray(f.pose, float)
                                    + np.array([drift_mps * (be.t - 10.0), 0.0, 0.0]))
        return f

    be.read = drifting
    st = GNCStack(sc.config, sc.prior_map)
    st.set_mission(sc.waypoints, 0.0)
    GNCLoop(st, be, clock, sc.config).run(t_end)
    return [e for e in st.events if e.kind == "source_out"]


@pytest.mark.slow
def test_independent_slam_lets_the_deviation_check_see_motion_capture_drift():
    """Eq. 6.35-6.36 compare motion capture with the SLAM. Seeded by the fused estimate, the
    SLAM copied it along the unobservable direction and the check compared motion capture
    with itself: 2 cm/s of drift went unnoticed (the SLAM 0.56 m off after 40 s). Seeded by
    its own pose and its own observer's motion it dead-reckons there (0.05 m off after 40 s,
    drift or not) and the drift is caught."""
    own = _mid_basin_with_mocap_drift("own", 0.02, 28.0)
    assert own and own[0].message == "slam switched out (mean_deviation)", own
    assert 12.0 < own[0].t < 28.0  # 0.15 m of mean deviation: after ~8-16 s of drift
    assert _mid_basin_with_mocap_drift("fused", 0.02, 28.0) == []
