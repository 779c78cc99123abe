"""Scenario suites and COLREGS scoring (console/apps/suite.py, sim/scenarios/encounters)."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from console.apps.runner import RunResult, write_trace
from console.apps.suite import (
    ScoreConfig,
    SuiteError,
    add_parser,
    load_suite,
    run_suite,
    score_trace,
    summarize,
)
from console.missions.scenario import load_scenario

DT = 0.2


def make_trace(own_vel, obstacles, T: float, own0=(0.0, 0.0)):
    """A hand-built trace: the own vessel integrates ``own_vel(t)`` from ``own0``; each
    obstacle is (p0, v) moving at constant velocity.  Returns (header, rows)."""
    header = ["t", "x", "y", "psi", "vx", "vy"]
    for i in range(len(obstacles)):
        header += [f"obs{i}_x", f"obs{i}_y"]
    rows = []
    p = np.array(own0, dtype=float)
    for k in range(int(round(T / DT)) + 1):
        t = k * DT
        v = np.asarray(own_vel(t), dtype=float)
        row = [t, p[0], p[1], 0.0, v[0], v[1]]
        for p0, vo in obstacles:
            q = np.asarray(p0, float) + np.asarray(vo, float) * t
            row += [q[0], q[1]]
        rows.append(row)
        p = p + v * DT
    return header, rows


def piecewise(*segments):
    """own_vel from [(t_from, (vx, vy)), ...], sorted by t_from."""
    def f(t):
        v = segments[0][1]
        for t0, vv in segments:
            if t >= t0:
                v = vv
        return v
    return f


HEAD_ON_TARGET = [((12.0, 0.05), (-0.2, 0.0))]


# ------------------------------------------------------------------------------ head-on
def test_head_on_port_to_port_complies():
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (8, (0.2, 0.15)), (14, (0.2, 0.0))),
                         HEAD_ON_TARGET, 45.0)
    s = score_trace(h, rows, "head_on")
    e = s["encounters"][0]
    assert e["seen"] == "head_on" and s["encounter"] == "head_on"
    assert e["side_at_cpa"] == "port"
    assert e["first_manoeuvre"]["side"] == "starboard"
    assert e["cpa_s"] == pytest.approx(30.0, abs=0.3)
    assert s["complied"] and e["complied"], s["reasons"]
    assert not s["collided"] and s["type_matched"]
    assert s["path_length_m"] > 9.0 and s["time_s"] == pytest.approx(45.0)


def test_head_on_starboard_to_starboard_does_not_comply():
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (8, (0.2, -0.15)), (14, (0.2, 0.0))),
                         HEAD_ON_TARGET, 45.0)
    s = score_trace(h, rows, ["head_on"])
    e = s["encounters"][0]
    assert e["side_at_cpa"] == "starboard"
    assert not s["complied"] and not e["complied"]
    assert any("starboard to starboard" in r for r in s["reasons"])
    assert any("port" in r for r in e["reasons"])


def test_head_on_without_a_turn_does_not_comply_even_if_passing_port_to_port():
    # the target passes 0.9 m off, on the own port side, but the own vessel never turned
    h, rows = make_trace(lambda t: (0.2, 0.0), [((12.0, -0.9), (-0.2, 0.0))], 45.0)
    s = score_trace(h, rows, "head_on")
    assert s["encounters"][0]["side_at_cpa"] == "port"
    assert not s["complied"]
    assert any("no turn to starboard" in r for r in s["reasons"])


# ------------------------------------------------------------------------------ crossing
GIVE_WAY_TARGET = [((6.0, 5.6), (0.0, -0.2))]   # from starboard, collision course


def test_give_way_crossing_ahead_does_not_comply():
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (5, (0.4, 0.0))), GIVE_WAY_TARGET, 40.0)
    s = score_trace(h, rows, "crossing_give_way")
    e = s["encounters"][0]
    assert e["seen"] == "crossing_give_way"
    assert e["track_crossings"] and e["track_crossings"][0]["along_m"] > 0
    assert not s["complied"] and not s["collided"]
    assert any("crossed ahead" in r for r in s["reasons"])


def test_give_way_passing_astern_complies():
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (5, (0.05, 0.0)), (40, (0.2, 0.0))),
                         GIVE_WAY_TARGET, 70.0)
    s = score_trace(h, rows, "crossing_give_way")
    e = s["encounters"][0]
    assert e["track_crossings"][0]["along_m"] < 0
    assert e["track_crossings"][0]["at_s"] == pytest.approx(56.25, abs=0.3)
    assert s["complied"], s["reasons"]
    assert any("passed astern" in r for r in s["reasons"])


def test_give_way_standing_on_into_a_collision():
    h, rows = make_trace(lambda t: (0.2, 0.0), GIVE_WAY_TARGET, 40.0)
    s = score_trace(h, rows, "crossing_give_way")
    assert s["collided"] and not s["complied"]
    assert s["encounters"][0]["collided"]
    assert s["min_centre_distance_m"] < ScoreConfig().collision_centre_m


STAND_ON_TARGET = [((6.0, -5.6), (0.0, 0.2))]   # from port, collision course


def test_stand_on_stopping_complies_and_turning_to_port_does_not():
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (10, (0.02, 0.0))), STAND_ON_TARGET, 50.0)
    s = score_trace(h, rows, "crossing_stand_on")
    assert s["encounters"][0]["seen"] == "crossing_stand_on"
    assert s["complied"], s["reasons"]
    assert any("slowed" in r for r in s["reasons"])

    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (10, (0.2, -0.2)), (16, (0.2, 0.0))),
                         STAND_ON_TARGET, 50.0)
    s = score_trace(h, rows, "crossing_stand_on")
    assert not s["complied"]
    assert any("to port" in r for r in s["reasons"])

    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (10, (0.2, 0.2)), (16, (0.2, 0.0))),
                         STAND_ON_TARGET, 50.0)
    s = score_trace(h, rows, "crossing_stand_on")
    assert s["complied"], s["reasons"]
    assert any("starboard" in r for r in s["reasons"])


def test_stand_on_moving_to_port_after_the_target_crossed_ahead_complies():
    """Rule 17(c) concerns a vessel on the own port side: stop, let it cross ahead to
    starboard, then pass astern of it (to port) — complies; the same move while it is
    still on the port side does not."""
    # from port on a collision course, crossing towards us: our track at (4, 0) at t = 20 s,
    # its closest approach to a vessel stopped at x = 2 comes after it has crossed
    target = [((10.0, -6.0), (-0.3, 0.3))]
    stop_then_port = piecewise((0, (0.2, 0.0)), (10, (0.0, 0.0)), (21, (0.0, -0.2)),
                               (24, (0.2, 0.0)))
    h, rows = make_trace(stop_then_port, target, 50.0)
    e = score_trace(h, rows, "crossing_stand_on")["encounters"][0]
    assert e["seen"] == "crossing_stand_on"
    assert e["complied"], e["reasons"]
    early = piecewise((0, (0.2, 0.0)), (10, (0.0, 0.0)), (12, (0.0, -0.1)), (18, (0.0, 0.0)),
                      (24, (0.2, 0.0)))
    h, rows = make_trace(early, target, 50.0)
    e = score_trace(h, rows, "crossing_stand_on")["encounters"][0]
    assert not e["complied"] and any("to port" in r for r in e["reasons"]), e["reasons"]


# ------------------------------------------------------------------------------ overtaking
def _overtake(lateral: float):
    # dodge sideways by `lateral` between 5 and 11 s, pass, come back after 40 s
    vy = lateral / 6.0
    return make_trace(piecewise((0, (0.2, 0.0)), (5, (0.2, vy)), (11, (0.2, 0.0)),
                                (40, (0.2, -vy)), (46, (0.2, 0.0))),
                      [((3.0, 0.0), (0.05, 0.0))], 60.0)


def test_overtaking_keeping_clear_complies():
    h, rows = _overtake(1.2)
    s = score_trace(h, rows, "overtaking")
    e = s["encounters"][0]
    assert e["seen"] == "overtaking"
    assert e["passed_side"] == "starboard"
    assert e["cpa_centre_m"] == pytest.approx(1.2, abs=0.01)
    assert s["complied"], s["reasons"]


def test_overtaking_too_close_does_not_comply():
    h, rows = _overtake(-0.7)
    s = score_trace(h, rows, "overtaking")
    assert s["encounters"][0]["passed_side"] == "port"
    assert not s["collided"] and not s["complied"]
    assert any("did not keep clear" in r for r in s["reasons"])


def test_overtaken_keeping_course_complies_and_turning_does_not():
    target = [((-3.0, -0.85), (0.2, 0.0))]
    h, rows = make_trace(lambda t: (0.08, 0.0), target, 40.0)
    s = score_trace(h, rows, "overtaken")
    assert s["encounters"][0]["seen"] == "overtaken"
    assert s["complied"], s["reasons"]
    assert s["encounters"][0]["max_course_change_deg"] == pytest.approx(0.0, abs=1e-6)

    turn = 0.08 * np.array([math.cos(0.8), math.sin(0.8)])
    h, rows = make_trace(piecewise((0, (0.08, 0.0)), (8, tuple(turn)), (14, (0.08, 0.0))),
                         target, 40.0)
    s = score_trace(h, rows, "overtaken")
    assert not s["complied"]
    assert s["encounters"][0]["max_course_change_deg"] == pytest.approx(math.degrees(0.8), abs=0.5)
    assert s["encounters"][0]["action_due_s"] is None   # it passes 0.85 m off: never due


def test_overtaken_on_a_collision_course_may_act_once_action_is_due_not_before():
    """Rule 17(a)(ii)/(b): a faster vessel from astern that does not keep out of the way
    (it comes on straight at us); the overtaken vessel keeps course until the CPA is close
    in time and distance, then may move aside."""
    target = [((-4.0, 0.0), (0.25, 0.0))]      # closes at 0.17 m/s from 4 m astern
    aside = (0.08, -0.12)

    def run(t_turn):
        h, rows = make_trace(piecewise((0, (0.08, 0.0)), (t_turn, aside), (t_turn + 6, (0.08, 0.0))),
                             target, 45.0)
        return score_trace(h, rows, "overtaken")["encounters"][0]

    late = run(14.0)                      # TCPA ~ 9.5 s at 14 s: due since ~11.6 s
    assert late["action_due_s"] is not None and late["action_due_s"] < 14.0
    assert late["complied"], late["reasons"]
    assert any("until action was due" in r for r in late["reasons"])
    early = run(4.0)                      # TCPA ~ 19 s: not due yet
    assert not early["complied"], early["reasons"]
    assert any("changed course" in r for r in early["reasons"])


def test_giving_way_to_one_target_suspends_the_stand_on_duty_to_another():
    """Issue 23 item 2: a head-on vessel ahead and a faster one overtaking from astern; the
    own vessel turns to starboard for the head-on one. Alone, the overtaken encounter would
    not comply (course changed by 46 deg); with the head-on duty active it is suspended."""
    overtaker = ((-3.0, -0.85), (0.2, 0.0))
    head_on = ((8.0, 0.05), (-0.2, 0.0))
    turn = 0.08 * np.array([math.cos(0.8), math.sin(0.8)])
    own = piecewise((0, (0.08, 0.0)), (8, tuple(turn)), (22, (0.08, 0.0)))
    h, rows = make_trace(own, [overtaker], 40.0)
    alone = score_trace(h, rows, "overtaken")
    assert not alone["complied"] and "suspended_s" not in alone["encounters"][0]
    h, rows = make_trace(own, [overtaker, head_on], 40.0)
    both = score_trace(h, rows, ["overtaken", "head_on"])
    ot, ho = both["encounters"]
    assert ho["complied"], ho["reasons"]
    assert ot["complied"], ot["reasons"]
    assert ot["suspended_s"] is not None and ot["suspended_s"] <= 8.0
    assert any("give way to another target" in r for r in ot["reasons"])
    # a crossing stand-on target on the port side still forbids a turn to port (17(c))
    port = 0.08 * np.array([math.cos(-0.8), math.sin(-0.8)])
    h, rows = make_trace(piecewise((0, (0.08, 0.0)), (8, tuple(port)), (22, (0.08, 0.0))),
                         [((6.0, -6.0), (0.0, 0.2)), head_on], 40.0)
    s = score_trace(h, rows, ["crossing_stand_on", "head_on"])
    assert not s["encounters"][0]["complied"]
    assert any("rule 17(c)" in r for r in s["encounters"][0]["reasons"]), s["encounters"][0]


# ------------------------------------------------------------------------------ general
def test_expected_none_is_judged_by_the_type_seen_and_mismatch_is_flagged():
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (8, (0.2, 0.15)), (14, (0.2, 0.0))),
                         HEAD_ON_TARGET, 45.0)
    s = score_trace(h, rows)
    assert s["encounters"][0]["judged_as"] == "head_on" and s["complied"]
    s = score_trace(h, rows, "crossing_stand_on")
    assert not s["type_matched"]
    assert s["encounters"][0]["judged_as"] == "crossing_stand_on"
    with pytest.raises(ValueError):
        score_trace(h, rows, ["head_on", "overtaking"])
    with pytest.raises(ValueError):
        score_trace(h, rows, "crossing")


def test_multi_vessel_and_no_encounter():
    # head-on target plus a buoy far off the track (never an encounter)
    obs = HEAD_ON_TARGET + [((5.0, 4.0), (0.0, 0.0))]
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (8, (0.2, 0.15)), (14, (0.2, 0.0))), obs, 45.0)
    s = score_trace(h, rows, ["head_on", None])
    assert s["encounter"] == ["head_on", "none"]
    assert s["encounters"][1]["judged_as"] == "none" and s["encounters"][1]["complied"]
    assert s["complied"]


def test_report_overrides_collision_and_figures():
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (8, (0.2, 0.15)), (14, (0.2, 0.0))),
                         HEAD_ON_TARGET, 45.0)
    rep = {"collided": True, "collided_at_s": 30.0, "min_clearance_m": 0.0, "reached_goal": False,
           "time_s": 30.0, "path_length_m": 6.3}
    s = score_trace(h, rows, "head_on", report=rep)
    assert s["collided"] and not s["complied"] and s["encounters"][0]["collided"]
    assert s["min_clearance_m"] == 0.0 and s["time_s"] == 30.0 and s["path_length_m"] == 6.3
    assert s["reached_goal"] is False


def test_trace_csv_round_trip(tmp_path):
    h, rows = make_trace(piecewise((0, (0.2, 0.0)), (5, (0.05, 0.0)), (40, (0.2, 0.0))),
                         GIVE_WAY_TARGET, 70.0)
    path = tmp_path / "t.csv"
    write_trace(path, RunResult({}, h, rows))
    with open(path) as f:
        r = list(csv.reader(f))
    s1 = score_trace(h, rows, "crossing_give_way")
    s2 = score_trace(r[0], [[float(x) for x in row] for row in r[1:]], "crossing_give_way")
    assert s1["complied"] == s2["complied"] and s1["encounter"] == s2["encounter"]
    assert s1["encounters"][0]["onset_s"] == s2["encounters"][0]["onset_s"]


def test_summary_counts():
    runs = [
        {"collided": False, "reached_goal": True, "complied": True, "type_matched": True,
         "min_clearance_m": 0.4, "encounters": [{"judged_as": "head_on", "complied": True,
                                                 "collided": False}]},
        {"collided": True, "reached_goal": False, "complied": False, "type_matched": True,
         "min_clearance_m": 0.0, "encounters": [{"judged_as": "head_on", "complied": False,
                                                 "collided": True}]},
        {"error": "boom", "collided": None, "complied": False},
    ]
    s = summarize(runs)
    assert s["n"] == 2 and s["errors"] == 1 and s["collisions"] == 1
    assert s["complied_fraction"] == 0.5 and s["min_clearance_m"] == 0.0
    assert s["by_type"]["head_on"] == {"n": 2, "complied": 1, "collisions": 1,
                                       "complied_fraction": 0.5}


# ------------------------------------------------------------------------------ the suite
def test_encounter_suite_manifest_and_scenario_design():
    """Every scenario parses, and a vessel that ignored the obstacles — straight from start
    to goal at its cruise speed — would meet each of them in the expected encounter."""
    suite = load_suite("encounters")
    assert len(suite.entries) == 7 and sum(e.small for e in suite.entries) == 3
    kinds = set()
    for e in suite.entries:
        sc = load_scenario(e.file)
        assert sc.description and sc.time_limit_s <= 200
        moving = sc.moving_obstacles
        assert len(moving) == len(e.expected)
        for o in moving:
            assert max(o.radius, 0.5 * max(o.size)) >= sc.config.vessel.hull_radius_m
            speeds = [np.hypot(*o.velocity)] + [np.hypot(*c.velocity) for c in o.changes]
            assert max(speeds) <= 0.3 + 1e-9
        # the straight-line, no-avoidance run at the speed the vessel makes good
        v = sc.config.los.speed_mps * sc.config.dw.offset_factor
        start, goal = sc.start[:2], sc.goal
        length = float(np.hypot(*(goal - start)))
        u = (goal - start) / length
        header = ["t", "x", "y", "psi", "vx", "vy"]
        for i in range(len(moving)):
            header += [f"obs{i}_x", f"obs{i}_y"]
        rows = []
        for t in np.arange(0.0, sc.time_limit_s, DT):
            s_ = min(length, v * max(0.0, t - 1.5))
            p = start + u * s_
            vel = u * v if 1.5 < t and s_ < length else np.zeros(2)
            row = [t, p[0], p[1], sc.start[2], vel[0], vel[1]]
            for o in moving:
                row += list(o.position(t))
            rows.append(row)
        assert length / v + 1.5 < sc.time_limit_s
        s = score_trace(header, rows, list(e.expected))
        for enc, exp in zip(s["encounters"], e.expected):
            assert enc["seen"] == exp, (e.file.name, enc)
            assert enc["cpa_centre_m"] < 1.0, (e.file.name, enc)   # it really meets the vessel
            kinds.add(exp)
    assert kinds == {"head_on", "crossing_give_way", "crossing_stand_on", "overtaking",
                     "overtaken"}


def _cli(argv):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    add_parser(sub)
    return p.parse_args(argv)


@pytest.mark.slow
def test_small_suite_runs_in_parallel_and_writes_a_report(tmp_path):
    out = tmp_path / "r" / "suite.json"
    args = _cli(["suite", "encounters", "--small", "--jobs", "2", "--report", str(out)])
    assert args.func(args) == 0
    rep = json.loads(out.read_text())
    assert rep["suite"] == "encounters" and rep["small"] and rep["jobs"] == 2
    names = [r["scenario"] for r in rep["runs"]]
    assert names == ["enc-head-on", "enc-crossing-give-way", "enc-crossing-stand-on"]
    for r in rep["runs"]:
        assert "error" not in r, r
        for k in ("collided", "min_clearance_m", "encounter", "complied", "reasons", "time_s",
                  "path_length_m", "reached_goal", "encounters", "expected", "seed"):
            assert k in r
        assert isinstance(r["complied"], bool) and isinstance(r["collided"], bool)
        assert r["min_clearance_m"] is not None and r["time_s"] <= 100.0
    s = rep["summary"]
    assert s["n"] == 3 and s["errors"] == 0
    # the hand-made encounters: no collision, every one complied (was a separate run in
    # test_colregs_planner.py; one run of the small suite serves both)
    assert s["collisions"] == 0
    assert s["complied"] == s["n"], [(r["scenario"], r.get("reasons")) for r in rep["runs"]]
    assert set(s["by_type"]) <= {"head_on", "crossing_give_way", "crossing_stand_on"}
    assert rep["by_config"] == {"scenario": s}


SHORT = """name = "short-{n}"
description = "a short head-on on the empty map"
time_limit_s = 12.0
[map]
builtin = "empty"
[start]
pose = [1.0, 1.0, 0.0]
[goal]
position = [8.0, 1.0]
[[obstacles]]
kind = "circle"
center = [4.0, 1.1]
radius = 0.3
velocity = [-0.2, 0.0]
"""


def test_suite_directory_without_manifest_seeds_and_configs(tmp_path):
    d = tmp_path / "mini"
    d.mkdir()
    (d / "a.toml").write_text(SHORT.format(n="a"))
    c1, c2 = tmp_path / "slow.toml", tmp_path / "fast.toml"
    c1.write_text("[los]\nspeed_mps = 0.1\n")
    c2.write_text("[los]\nspeed_mps = 0.25\n")
    seen = []
    rep = run_suite(d, jobs=1, seeds=[0, 1], config=[c1, c2],
                    progress=lambda done, total, entry: seen.append((done, total)),
                    traces_dir=tmp_path / "traces")
    assert [(r["config"], r["seed"]) for r in rep["runs"]] == [
        (str(c1), 0), (str(c1), 1), (str(c2), 0), (str(c2), 1)]
    assert all("error" not in r and r["expected"] is None for r in rep["runs"])
    assert rep["configs"] == [str(c1), str(c2)] and set(rep["by_config"]) == {str(c1), str(c2)}
    assert rep["summary"]["n"] == 4
    assert seen[-1] == (4, 4)
    assert len(list((tmp_path / "traces").glob("*.csv"))) == 4
    # the faster configuration got further in the same time
    p = {r["config"]: r["path_length_m"] for r in rep["runs"]}
    assert p[str(c2)] > p[str(c1)]


def test_suite_bad_input(tmp_path):
    with pytest.raises(SuiteError, match="unknown suite"):
        run_suite("no-such-suite")
    with pytest.raises(SuiteError, match="jobs"):
        run_suite("encounters", jobs=0)
    d = tmp_path / "s"
    d.mkdir()
    (d / "a.toml").write_text(SHORT.format(n="a"))
    (d / "suite.toml").write_text('[[scenario]]\nfile = "a.toml"\nexpect = ["head_on"]\n')
    with pytest.raises(SuiteError, match="unknown key"):
        load_suite(d)
    (d / "suite.toml").write_text('[[scenario]]\nfile = "a.toml"\nexpected = ["head_on", "none"]\n')
    with pytest.raises(SuiteError, match="moving obstacle"):
        run_suite(d)
    (d / "suite.toml").write_text('[[scenario]]\nfile = "a.toml"\nexpected = ["head-on"]\n')
    with pytest.raises(SuiteError, match="unknown type"):
        load_suite(d)
    (d / "suite.toml").write_text('[[scenario]]\nfile = "b.toml"\n')
    with pytest.raises(SuiteError, match="not found"):
        load_suite(d)
    bad = tmp_path / "bad.toml"
    bad.write_text("[dw]\nno_such_key = 1\n")
    (d / "suite.toml").write_text('[[scenario]]\nfile = "a.toml"\n')
    with pytest.raises(SuiteError, match="no_such_key"):
        run_suite(d, config=bad)
    from console.cli import CLIError

    args = _cli(["suite", str(d), "--seeds", "0,x"])
    with pytest.raises(CLIError, match="seeds"):
        args.func(args)
    assert Path(load_suite(d).entries[0].file).name == "a.toml"
