"""The planner with obstacle prediction and the COLREGS bias (issue 8 items 2-3), scored by
console.apps.suite from the simulated truth (the scoring is tested on hand-built traces in
tests/test_suite.py, so it is checked independently of the planner)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from console.config import config_from_dict
from console.apps.runner import run_scenario
from console.apps.suite import score_trace
from console.missions.scenario import builtin_scenario_dir, load_scenario

STATIC = {"dw": {"predict_moving": False}}


def _run(name_or_file: str, overrides: dict | None = None, seed: int = 0):
    sc = load_scenario(name_or_file, profile="default")  # ours; the thesis profile: test_thesis.py
    if overrides:
        sc = replace(sc, config=config_from_dict(overrides, sc.config))
    r = run_scenario(sc, seed=seed)
    return sc, r


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])
def test_crossing_passes_astern_with_prediction_where_the_static_dw_crosses_ahead(seed):
    """Thesis 7.5.1: the static-frame DW sees the box frozen each frame and crosses ahead of
    it (the thesis' own observation); predicting the track it passes astern, farther off."""
    _, stat = _run("thesis-7.5.1-crossing", STATIC, seed)
    _, pred = _run("thesis-7.5.1-crossing", None, seed)
    s_stat = score_trace(stat.trace_header, stat.trace_rows, ["crossing_give_way"], report=stat.report)
    s_pred = score_trace(pred.trace_header, pred.trace_rows, ["crossing_give_way"], report=pred.report)
    assert not pred.report["collided"] and pred.report["reached_goal"]
    assert s_pred["complied"], s_pred["encounters"][0]["reasons"]
    assert any("astern" in r for r in s_pred["encounters"][0]["reasons"])
    assert not s_stat["complied"]
    assert any("ahead" in r for r in s_stat["encounters"][0]["reasons"])
    assert pred.report["min_clearance_m"] > stat.report["min_clearance_m"] + 0.1


def test_head_on_ends_port_to_port():
    f = builtin_scenario_dir() / "encounters" / "head-on.toml"
    _, r = _run(str(f))
    s = score_trace(r.trace_header, r.trace_rows, ["head_on"], report=r.report)
    assert r.report["reached_goal"] and not r.report["collided"]
    assert s["complied"], s["encounters"][0]["reasons"]
    assert any("port to port" in x for x in s["encounters"][0]["reasons"])


def test_static_frame_option_keeps_moving_returns_in_the_map():
    """predict_moving = false is the thesis' DW: no movers handed to the DW."""
    sc, r = _run("thesis-7.5.1-crossing", STATIC)
    kinds = {e["kind"] for e in r.report["events"]}
    assert "mission" in kinds
    # a replan on the blocked path happens (the box is drawn in the static map each frame)
    assert r.report["replans"] >= 2
