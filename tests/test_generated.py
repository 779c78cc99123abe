"""The generated encounter suite (issue 23 items 3-4): sim/encounter_gen.py and
``usv-console suite generated``."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

import sim.encounter_gen as gen
from console.apps.suite import (
    SuiteError,
    run_generated,
    summarize_generated,
    worst,
)
from console.gnc.colregs import classify
from console.missions.scenario import scenario_from_dict

CI_SEED = 0
CI_COUNT = 40
CI_CHUNK = 10
COMPLIED_FLOOR = 0.5
"""The compliance floor of the CI subset (per chunk of 10): what the default planner does
today with margin (docs/benchmarks.md has the 500-situation figures); raise it with the
planner."""


# ------------------------------------------------------------------------------ generator
def test_situations_are_deterministic_and_a_prefix_of_the_full_set():
    a = gen.generate(12, seed=3)
    b = gen.generate(5, seed=3, start=7)
    assert a[7:] == b
    assert gen.situation(3, 4) == a[4]
    assert gen.situation(4, 4) != a[4]
    with pytest.raises(ValueError):
        gen.generate(0)


def test_population_is_balanced_and_every_target_is_the_type_drawn():
    sits = gen.generate(150, seed=11)
    n = Counter(len(s.targets) for s in sits)
    assert set(n) == {1, 2, 3} and min(n.values()) >= 25, n
    types = Counter(t.type for s in sits for t in s.targets)
    total = sum(types.values())
    assert set(types) == set(gen.GEN_TYPES)
    assert min(types.values()) >= 0.12 * total, types   # ~0.2 each
    x0, y0, psi0 = gen.OWN_START
    own_v = gen.OWN_SPEED * np.array([math.cos(psi0), math.sin(psi0)])
    for s in sits:
        for t in s.targets:
            # independent checks of the geometry: on a collision course within the miss
            # distance, from the bearing sector of its type, at its speed ratio
            p_meet = np.array(t.start) + np.array(t.velocity) * t.t_meet
            own_meet = np.array([x0, y0]) + own_v * t.t_meet
            assert np.hypot(*(p_meet - own_meet)) <= gen.MISS_MAX_M + 1e-6
            rel = np.array(t.start) - np.array([x0, y0])
            beta = math.degrees(math.atan2(rel[1], rel[0]) - psi0)
            beta = (beta + 180.0) % 360.0 - 180.0
            lo, hi = {"head_on": (-5, 5), "crossing_give_way": (5, 112.5),
                      "crossing_stand_on": (-112.5, -5), "overtaking": (-67.5, 67.5)}.get(
                t.type, (-180, 180))
            assert lo - 1e-6 <= beta <= hi + 1e-6, (t.type, beta)
            if t.type == "overtaken":
                assert abs(beta) >= 112.5 - 1e-6
            assert abs(np.hypot(*t.velocity) / gen.OWN_SPEED - t.speed_ratio) < 1e-9
            tc = max(0.0, t.t_meet - 20.0)
            e = classify(np.array([x0, y0]) + own_v * tc, own_v, psi0,
                         np.array(t.start) + np.array(t.velocity) * tc, np.array(t.velocity))
            assert e.type == t.type
        sc = scenario_from_dict(s.scenario_dict(), source=s.name)
        assert len(sc.moving_obstacles) == len(s.targets)


def _target(start, velocity, radius=0.3, ty="head_on"):
    return gen.Target(ty, start, velocity, radius, 1.0, 20.0, 0.0, 0.0)


def test_escape_oracle_on_hand_built_targets():
    x0, y0, _ = gen.OWN_START
    # a target sitting on the start: nothing escapes
    ok, v = gen.escape_exists((_target((x0, y0), (0.0, 0.0)),))
    assert not ok and v is None
    # one coming straight at the start, fast: staying put is no escape, moving aside is
    ok, v = gen.escape_exists((_target((x0 + 8.0, y0), (-0.4, 0.0)),))
    assert ok and abs(v[1]) > 0.05, v
    # far away and going away: staying put is fine
    ok, v = gen.escape_exists((_target((x0 + 10.0, y0 + 10.0), (0.2, 0.2)),))
    assert ok
    # boxed in by a wall of fast targets from every side at once: no escape
    ring = tuple(_target((x0 + 6 * math.cos(a), y0 + 6 * math.sin(a)),
                         (-0.3 * math.cos(a), -0.3 * math.sin(a)), radius=0.45)
                 for a in np.linspace(0, 2 * np.pi, 16, endpoint=False))
    assert gen.escape_exists(ring)[0] is False


def test_generated_situations_mostly_have_an_escape():
    sits = gen.generate(100, seed=5)
    unavoidable = [s for s in sits if not s.escape]
    assert len(unavoidable) <= 2, [s.name for s in unavoidable]


# ------------------------------------------------------------------------------ summaries
def _run(name, *, collided=False, complied=True, clearance=0.5, n=1, escape=True,
         reached=True, t=60.0, types=("head_on",)):
    return {"scenario": name, "config": "scenario", "collided": collided, "complied": complied,
            "min_clearance_m": clearance, "n_targets": n, "escape": escape,
            "reached_goal": reached, "reached_in_2x": reached and t <= 100.0,
            "time_loss_s": t - 50.0 if reached else None, "path_loss_m": 0.5 if reached else None,
            "loop_ms": {"p50": 3.0, "p99": 6.0, "max": 9.0}, "type_matched": True,
            "encounters": [{"judged_as": ty, "complied": complied, "collided": collided}
                           for ty in types], "generated": [0, 0]}


def test_generated_summary_counts_unavoidable_apart_and_worst_orders_runs():
    runs = [_run("a"), _run("b", complied=False, clearance=0.2, types=("overtaken",)),
            _run("c", collided=True, clearance=0.0, escape=False, n=2,
                 types=("head_on", "crossing_give_way")),
            _run("d", clearance=0.05, n=3, reached=False, types=("crossing_stand_on",) * 3),
            {"scenario": "e", "config": "scenario", "error": "ValueError: x"}]
    s = summarize_generated(runs)
    assert s["n"] == 4 and s["errors"] == 1 and s["with_escape"] == 3
    assert s["unavoidable"] == ["c"] and s["collisions"] == 0 and s["collisions_unavoidable"] == 1
    assert s["collided"] == ["c"]
    assert s["min_clearance_m"] == 0.05 and s["below_0.1_m"] == 1
    assert s["complied"] == 3 and s["reached_in_2x"] == 3
    assert s["by_targets"]["1"]["n"] == 2 and s["by_targets"]["3"]["complied"] == 1
    assert s["by_type"]["overtaken"]["complied"] == 0
    assert s["worst_type_complied_fraction"] == 0.0
    assert s["time_loss_s"]["p50"] == 10.0
    assert [r["scenario"] for r in worst(runs, 3)] == ["c", "b", "d"]


# ------------------------------------------------------------------------------ runs
@pytest.mark.parametrize("chunk", range(CI_COUNT // CI_CHUNK))
def test_ci_subset_has_no_collision_and_complies_above_the_floor(chunk):
    """The seeded CI subset: situations 0-39 of seed 0 with the default planner, in chunks
    of 10 so that the test workers share them; each run ends once its targets have cleared
    (half the cost; the goal figures are the 500-situation run's, docs/benchmarks.md)."""
    rep = run_generated(CI_CHUNK, CI_SEED, start=chunk * CI_CHUNK, progress=False,
                        until_clear=True)
    s = rep["summary"]
    bad = [(r["scenario"], r.get("label"), r.get("error") or r["reasons"])
           for r in rep["runs"] if "error" in r or r["collided"]]
    assert s["errors"] == 0 and s["collisions"] == 0, bad
    assert s["min_clearance_m"] is None or s["min_clearance_m"] >= 0.05, s
    assert s["complied_fraction"] >= COMPLIED_FLOOR, (s, [(r["scenario"], r["label"], r["reasons"])
                                                          for r in rep["runs"] if not r["complied"]])
    assert rep["until_clear"] and all(r["until_clear"] for r in rep["runs"])
    for r in rep["runs"]:
        assert r["expected"] == list(gen.situation(CI_SEED, r["generated"][1]).types)


def test_cli_generated_with_variants_and_figures(tmp_path):
    out = tmp_path / "rep.json"
    fig = tmp_path / "worst"
    p = subprocess.run([sys.executable, "-m", "console", "suite", "generated", "--count", "1",
                        "--start", "5", "--seed", "2", "--config", "thesis-dw", "--until-clear",
                        "--figures", str(fig), "--report", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["configs"] == ["thesis-dw"] and rep["count"] == 1
    assert rep["runs"][0]["scenario"] == "gen-2-0005"
    assert "[thesis-dw] 1 situations" in p.stderr
    assert len(rep["worst"]) == 1 and (fig / "01-gen-2-0005-thesis-dw" / "map.png").stat().st_size > 10_000


@pytest.mark.parametrize("argv, msg", [
    (["--count", "0"], "--count must be >= 1"),
    (["--seed", "-1"], "--seed and --start must be >= 0"),
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--config", "/nonexistent/x.toml"], "x.toml"),
])
def test_cli_generated_bad_input(argv, msg):
    p = subprocess.run([sys.executable, "-m", "console", "suite", "generated"] + argv,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and msg in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_run_generated_rejects_bad_counts():
    with pytest.raises(SuiteError):
        run_generated(0)


def test_generated_suite_on_a_local_dask_cluster(tmp_path):
    """Issue 23 item 3: the generated suite on local processes or the Dask path the sweep
    uses; the same situations give the same scores either way."""
    distributed = pytest.importorskip("distributed", reason="the Dask test needs 'distributed' "
                                                            "(extra 'dask')")
    from console.apps.suite import SuiteError, run_generated

    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1,
                                  host="127.0.0.1", dashboard_address=":0") as cluster:
        rep = run_generated(2, 0, start=0, dask=cluster.scheduler_address, progress=False,
                            until_clear=True)
    local = run_generated(2, 0, start=0, jobs=1, progress=False, until_clear=True)
    key = ("scenario", "collided", "complied", "min_clearance_m", "time_s")
    assert [tuple(r[k] for k in key) for r in rep["runs"]] == \
        [tuple(r[k] for k in key) for r in local["runs"]]
    with pytest.raises(SuiteError, match="cannot connect"):
        run_generated(1, 0, dask="tcp://127.0.0.1:9", progress=False)
