"""``usv-console bench --scaling --quick`` through the CLI (issue 24 item 4).

One run of the quick sweep: the JSON has every axis and key, every figure is finite, the
PNG is written, and what must grow does grow — in work done, never in time (no timing
asserts: the machine is shared).  Bad ``--out`` values fail before the sweep starts.
"""

from __future__ import annotations

import json
import math

import pytest

from console.apps import bench_scaling
from console.cli import main


def _numbers(x):
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return
    if isinstance(x, (int, float)):
        yield float(x)
    elif isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _numbers(v)


def test_quick_sweep_through_the_cli(tmp_path, capsys):
    png = tmp_path / "scaling.png"
    assert main(["bench", "--scaling", "--quick", "--json", "--out", str(png)]) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)  # stdout is the JSON alone; progress went to stderr
    assert "bench --scaling: map 256 x 256" in cap.err and "plot written" in cap.err

    q = bench_scaling.QUICK
    assert res["quick"] is True and res["plot"] == str(png)
    assert [r["n"] for r in res["map_size"]] == list(q["maps"])
    assert [r["vessels"] for r in res["tracks"]] == list(q["tracks"])
    assert [r["accel_steps"] for r in res["dw_candidates"]] == list(q["dw_steps"])
    for key in ("map_n_tick_p50_over_period", "map_n_tick_p99_over_period",
                "map_n_startup_tick_over_period", "vessels_tick_p99_over_5ms",
                "dw_candidates_tick_p99_over_5ms"):
        assert key in res["thresholds"]
    runs = ([r["stack"] for r in res["map_size"]] + [r["stack"] for r in res["tracks"]]
            + [r["stack"] for r in res["dw_candidates"]])
    for s in runs:
        assert set(s["parts_mean_ms"]) == set(bench_scaling.TICK_PARTS)
        assert {"p50", "p99", "max", "startup_max", "steady_p50", "steady_p99"} <= set(s["tick_ms"])
        assert s["outcome"] != "collided"
        assert s["guidance_ticks"] == int(q["run_s"] / 0.2) + 1
        assert s["tick_ms"]["steady_p50"] > 0 and s["sim_ms_per_control_tick"] > 0
    nums = list(_numbers(res))
    assert nums and all(math.isfinite(v) for v in nums)

    # the same run at every map size: the arrays grow, the vessel does the same
    m = res["map_size"]
    assert len({tuple(r["stack"]["final_xy"]) for r in m}) == 1
    assert [r["slam"]["cells"] for r in m] == [n * n for n in q["maps"]]
    # more cells: A* on the snake grid expands more (and its cost grows with the edge)
    exp = [r["astar"]["expanded"] for r in m]
    assert all(b > 2 * a for a, b in zip(exp, exp[1:]))
    assert all(r["astar"]["found"] for r in m)
    # more vessels: more confirmed tracks; more accel_steps: more DW candidates
    tr = [r["stack"]["tracks_max"] for r in res["tracks"]]
    assert tr[0] == 0 and all(b > a for a, b in zip(tr, tr[1:]))
    cand = [r["candidates"] for r in res["dw_candidates"]]
    assert cand[0] == 87 and all(b > a for a, b in zip(cand, cand[1:]))

    raw = png.read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n" and 10_000 < len(raw) < 200_000

    # the table renders from the same figures, one row per point
    txt = bench_scaling.table(res)
    assert txt.count("\n| 256² |") == 1 and "where real time ends" in txt

    # bad --out: one line, before any measuring, nothing written
    for bad, why in ((tmp_path / "nope" / "x.png", "does not exist"),
                     (tmp_path / "x.svg", "must end in .png"), (tmp_path, "is a directory")):
        assert main(["bench", "--scaling", "--out", str(bad)]) == 2
        err = capsys.readouterr().err
        assert why in err and "bench --scaling: map" not in err
    assert main(["bench", "--out", str(png)]) == 2
    assert "give --scaling too" in capsys.readouterr().err
    assert not (tmp_path / "x.svg").exists()


def test_embedded_grid_keeps_the_base_map():
    from console.missions.maps import mclab

    base = mclab()
    with pytest.raises(ValueError, match="smaller than the base map"):
        bench_scaling.embedded_grid(base, 128)
    big = bench_scaling.embedded_grid(base, 512)
    assert big.shape == (512, 512) and big.origin == base.origin
    assert (big.data[:256, :256] == base.data).all() and (big.data[256:, :] == -1).all()


def test_crossing_extrapolates_in_logs_and_says_beyond_for_a_nearly_flat_curve():
    """CI, session 16: the tick at 512² and 1024² came out 3.7478 and 3.7539 ms (a slope of
    0.002), and the 200 ms crossing, (200 / 3.75) ** (1 / 0.002), overflowed a float and
    failed the whole `bench --scaling`. A crossing that far out is "beyond"; a near one is
    the log-log extrapolation; one inside the sweep is the measured point."""
    from console.apps.bench_scaling import _crossing

    flat = _crossing([256.0, 512.0, 1024.0], [3.345, 3.7478, 3.7539], 200.0)
    assert flat["at"] is None and flat["beyond"] and not flat["measured"]
    near = _crossing([256.0, 512.0], [50.0, 100.0], 200.0)  # slope 1: doubles to 1024
    assert near["at"] == 1024.0 and near["slope"] == 1.0 and not near["measured"]
    assert _crossing([256.0, 512.0], [50.0, 300.0], 200.0) == {
        "at": 512.0, "measured": True, "first": False}
    assert _crossing([256.0, 512.0], [5.0, 4.0], 200.0) == {"at": None, "measured": False}
