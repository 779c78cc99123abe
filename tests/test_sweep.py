"""Parameter sweeps (issue #9, item 4): the spec, the table, the best settings, a local process
pool and a Dask cluster on loopback running the same sweep."""

from __future__ import annotations

import csv
import json
import os
from concurrent.futures import ThreadPoolExecutor

import pytest

from console.apps.sweep import (
    Objective,
    SweepError,
    best_settings,
    load_spec,
    make_tasks,
    run_sweep,
    spec_from_dict,
    write_table,
)

SPEC = """
scenarios = ["thesis-7.5.1-crossing", "open-water"]
seeds = [1]
time_limit_s = 6.0

[grid]
"dw.alpha" = [0.15, 0.4]
"los.speed_mps" = [0.15, 0.25]

[objectives]
farthest = { maximize = "path_length_m", require = ["no collision"] }
safest = { maximize = "min_clearance_m" }
wall_s = "min"
"""


@pytest.fixture
def spec_file(tmp_path):
    p = tmp_path / "spec.toml"
    p.write_text(SPEC, encoding="utf-8")
    return p


def _read(path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _check_table(rows: list[dict], spec) -> None:
    assert len(rows) == spec.n_runs == 8
    assert sorted(int(r["run"]) for r in rows) == list(range(8))
    combos = {(r["dw.alpha"], r["los.speed_mps"], r["scenario"], r["seed"]) for r in rows}
    assert len(combos) == 8  # one row per run: every setting x scenario x seed once
    for r in rows:
        assert r["error"] == "", r["error"]
        assert r["outcome"] in ("time_limit", "reached_goal", "collided", "no_path", "failsafe")
        assert float(r["time_s"]) == pytest.approx(6.0, abs=0.05)
    # a faster cruise goes farther in the same time (the settings reached the runs)
    by = {(r["scenario"], float(r["los.speed_mps"]), float(r["dw.alpha"])): float(r["path_length_m"])
          for r in rows}
    assert by[("open-water", 0.25, 0.15)] > by[("open-water", 0.15, 0.15)] + 0.1


# ------------------------------------------------------------------------------ spec
def test_spec_grid(spec_file):
    spec = load_spec(spec_file)
    assert spec.mode == "grid" and spec.params == ("dw.alpha", "los.speed_mps")
    assert len(spec.settings) == 4 and spec.n_runs == 8
    assert [o.name for o in spec.objectives] == ["farthest", "safest", "wall_s"]
    tasks = make_tasks(spec)
    assert [t["run"] for t in tasks] == list(range(8))
    assert tasks[0]["params"] == {"dw.alpha": 0.15, "los.speed_mps": 0.15}


def test_spec_random_draws_in_range():
    spec = spec_from_dict({
        "scenarios": ["open-water"], "seeds": [0, 1],
        "random": {"samples": 6, "seed": 4, "dw.alpha": [0.1, 0.5], "dw.beta1": {"log": [50.0, 400.0]},
                   "planner.neighbours": {"choice": [8, 16, 32]}, "dw.accel_steps": [5, 9]},
        "objectives": {"time_s": "min"}})
    assert spec.mode == "random" and len(spec.settings) == 6 and spec.n_runs == 12
    for s in spec.settings:
        assert 0.1 <= s["dw.alpha"] <= 0.5 and 50.0 <= s["dw.beta1"] <= 400.0
        assert s["planner.neighbours"] in (8, 16, 32) and isinstance(s["dw.accel_steps"], int)
    again = spec_from_dict({
        "scenarios": ["open-water"], "seeds": [0, 1],
        "random": {"samples": 6, "seed": 4, "dw.alpha": [0.1, 0.5], "dw.beta1": {"log": [50.0, 400.0]},
                   "planner.neighbours": {"choice": [8, 16, 32]}, "dw.accel_steps": [5, 9]}})
    assert again.settings == spec.settings  # seeded: the same draws


@pytest.mark.parametrize("bad,match", [
    ({"scenarios": ["open-water"], "grid": {"dw.nope": [1]}}, "dw.nope"),
    ({"scenarios": ["open-water"], "grid": {"dw.alpha": []}}, "non-empty"),
    ({"scenarios": [], "grid": {"dw.alpha": [0.2]}}, "scenarios"),
    ({"scenarios": ["open-water"]}, "exactly one of"),
    ({"scenarios": ["open-water"], "grid": {"dw.alpha": [0.2]}, "random": {"samples": 2}}, "exactly one"),
    ({"scenarios": ["open-water"], "grid": {"dw.alpha": [0.2]}, "bogus": 1}, "unknown key"),
    ({"scenarios": ["open-water"], "grid": {"planner.neighbours": [7]}}, "8, 16 or 32"),
    ({"scenarios": ["open-water"], "grid": {"dw.alpha": [0.2]}, "objectives": {"x": "up"}}, "min"),
    ({"scenarios": ["open-water"], "random": {"samples": 0, "dw.alpha": [0, 1]}}, "samples"),
    ({"scenarios": ["open-water"], "seeds": [-1], "grid": {"dw.alpha": [0.2]}}, "seeds"),
])
def test_spec_errors(bad, match):
    with pytest.raises(SweepError, match=match):
        spec_from_dict(bad)


def test_best_settings_respect_the_requirements():
    spec = spec_from_dict({
        "scenarios": ["a", "b"], "grid": {"dw.alpha": [0.1, 0.2, 0.3]},
        "objectives": {"fast": {"minimize": "time_s", "require": ["reached_goal", "no collision"]},
                       "clear": {"maximize": "min_clearance_m", "require": "min_clearance_m >= 0.3"}}})
    rows = []
    data = {0: [(10.0, True, False, 0.5), (12.0, True, False, 0.4)],   # mean 11, ok
            1: [(8.0, True, True, 0.9), (8.0, True, False, 0.9)],      # fastest, but a collision
            2: [(11.5, True, False, 0.2), (11.5, True, False, 0.35)]}  # mean 11.5
    k = 0
    for si, runs in data.items():
        for sc, (t, goal, col, cl) in zip("ab", runs):
            rows.append({"run": k, "setting": si, "scenario": sc, "seed": 0, "time_s": t,
                         "reached_goal": goal, "collided": col, "min_clearance_m": cl, "error": ""})
            k += 1
    best = best_settings(spec, rows)
    assert best["fast"]["setting"] == 0 and best["fast"]["value"] == pytest.approx(11.0)
    assert best["fast"]["feasible_settings"] == 2 and best["fast"]["runner_up"]["setting"] == 2
    assert best["clear"]["setting"] == 1 and best["clear"]["params"] == {"dw.alpha": 0.2}
    assert Objective("o", "x", "min", ("not collided",)).feasible({"collided": False})


# ------------------------------------------------------------------------------ runs
def test_sweep_jobs_2_writes_one_row_per_run(spec_file, tmp_path, capsys):
    from console.cli import main

    out = tmp_path / "table.csv"
    assert main(["sweep", str(spec_file), "--jobs", "2", "--out", str(out)]) == 0
    spec = load_spec(spec_file)
    rows = _read(out)
    _check_table(rows, spec)
    pids = {r["worker_pid"] for r in rows}
    assert str(os.getpid()) not in pids and 1 <= len(pids) <= 2
    best = json.loads((tmp_path / "table.best.json").read_text())
    assert best["runs"] == 8 and best["failed"] == 0
    far = best["objectives"]["farthest"]
    assert far["params"]["los.speed_mps"] == 0.25 and far["feasible_settings"] == 4
    assert set(best["objectives"]) == {"farthest", "safest", "wall_s"}
    assert json.loads(capsys.readouterr().out)["table"] == str(out)


def test_sweep_on_any_executor_and_parquet(spec_file, tmp_path):
    """The one code path takes any concurrent.futures executor (here threads)."""
    spec = load_spec(spec_file)
    with ThreadPoolExecutor(2) as ex:
        rows = run_sweep(spec, executor=ex, progress=False)
    assert [r["run"] for r in rows] == list(range(8))
    p = write_table(rows, tmp_path / "t.csv")
    _check_table(_read(p), spec)
    try:
        import pyarrow.parquet as pq
    except ImportError:
        with pytest.raises(SweepError, match="pyarrow"):
            write_table(rows, tmp_path / "t.parquet")
    else:
        t = pq.read_table(write_table(rows, tmp_path / "t.parquet"))
        assert t.num_rows == 8 and "dw.alpha" in t.column_names


def test_sweep_errors_on_the_command_line(spec_file, tmp_path, capsys):
    from console.cli import main

    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
    assert main(["sweep", str(spec_file), "--jobs", "0"]) == 2
    assert main(["sweep", str(spec_file), "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 8 and json.loads(lines[0])["params"] == {"dw.alpha": 0.15, "los.speed_mps": 0.15}
    assert main(["sweep", str(spec_file), "--dask", "tcp://127.0.0.1:9"]) == 2  # nobody there


def test_sweep_on_a_local_dask_cluster(spec_file, tmp_path):
    distributed = pytest.importorskip("distributed", reason="the Dask test needs 'distributed' "
                                                            "(extra 'dask')")
    from console.cli import main

    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1,
                                  host="127.0.0.1", dashboard_address=":0") as cluster:
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        with distributed.Client(addr) as c:
            worker_pids = set(c.run(os.getpid).values())
        out = tmp_path / "dask.csv"
        assert main(["sweep", str(spec_file), "--dask", addr, "--out", str(out)]) == 0
    rows = _read(out)
    _check_table(rows, load_spec(spec_file))
    assert {int(r["worker_pid"]) for r in rows} <= worker_pids
    best = json.loads((tmp_path / "dask.best.json").read_text())
    assert best["backend"] == f"dask {addr}" and best["failed"] == 0
