"""Issue 20 item 3: the survey mode — frontier exploration of an unknown basin with the
in-loop SLAM, and the products a later mission redeploys on (map + motion-capture transform).
"""

from __future__ import annotations

import tomllib
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from console.apps import survey
from console.config import Config, config_from_dict
from console.gnc import explore
from console.gnc.grid import MapError, OccupancyGrid
from console.gnc.mapping import WorldModel
from console.missions.maps import movingai_map
from console.missions.scenario import load_scenario

from _helpers import data_file


# ----------------------------------------------------------------- frontiers (pure)
def test_frontier_mask_marks_known_water_next_to_unknown_and_ignores_speckles():
    free = np.zeros((20, 10), bool)
    free[:10] = True                      # known water on the left half
    unknown = ~free
    unknown[4, 4] = True                  # one unseen cell between beams inside the water
    free[4, 4] = False
    m = explore.frontier_mask(free, unknown, np.ones_like(free))
    assert m[9].all() and m.sum() == 10   # the edge column only; the speckle is no frontier
    # with speckles kept, the cells round the single unknown cell count too
    m0 = explore.frontier_mask(free, unknown, np.ones_like(free), speckle_cells=0)
    assert m0[4, 3] and m0[3, 4] and m0.sum() == 14
    # a frontier the planner may not use is none
    nav = np.ones_like(free)
    nav[9, :5] = False
    assert explore.frontier_mask(free, unknown, nav).sum() == 5
    with pytest.raises(ValueError, match="shapes"):
        explore.frontier_mask(free, unknown[:5], nav)


def _dijkstra_reference(nav: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """8-connected, 1 / √2, no corner cutting — scipy's Dijkstra on an explicit graph."""
    nx, ny = nav.shape
    rows, cols, w = [], [], []
    for i in range(nx):
        for j in range(ny):
            if not nav[i, j]:
                continue
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if (di, dj) == (0, 0) or not (0 <= a < nx and 0 <= b < ny) or not nav[a, b]:
                        continue
                    if di and dj and not (nav[i + di, j] and nav[i, j + dj]):
                        continue
                    rows.append(i * ny + j)
                    cols.append(a * ny + b)
                    w.append(np.sqrt(2.0) if di and dj else 1.0)
    g = coo_matrix((w, (rows, cols)), shape=(nx * ny, nx * ny)).tocsr()
    return dijkstra(g, indices=start[0] * ny + start[1]).reshape(nx, ny)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_geodesic_distance_equals_an_independent_dijkstra(seed):
    rng = np.random.default_rng(seed)
    nav = rng.random((23, 17)) > 0.3
    nav[3, 4] = True
    d = explore.geodesic_distance(nav, (3, 4))
    ref = _dijkstra_reference(nav, (3, 4))
    assert np.array_equal(np.isfinite(d), np.isfinite(ref))
    assert np.allclose(d[np.isfinite(d)], ref[np.isfinite(ref)], atol=1e-9)
    with pytest.raises(ValueError, match="outside"):
        explore.geodesic_distance(nav, (30, 0))


def test_choose_frontier_takes_the_nearest_reachable_and_skips_given_up_targets():
    free = np.zeros((40, 10), bool)
    free[5:35] = True
    nav = free.copy()
    nav[20] = False                       # a wall across: the right part is unreachable
    unknown = ~free
    fronts = explore.frontiers(free, unknown, nav, min_cells=3)
    assert len(fronts) == 2               # columns 5 and 34 (the grid's rows 0/9 are edges)
    d = explore.geodesic_distance(nav, (10, 5))
    f = explore.choose_frontier(fronts, d)
    assert f is not None and f.target[0] == 5
    assert explore.choose_frontier(fronts, d, exclude={f.target}) is None  # the other is walled off
    nav[20, 5] = True                     # a gap: now reachable, and next
    d = explore.geodesic_distance(nav, (10, 5))
    g = explore.choose_frontier(fronts, d, exclude={f.target})
    assert g is not None and g.target[0] == 34


def test_global_blocked_lets_the_vessel_use_once_unknown_water_the_slam_update_filled():
    """With unknown_is_free = false, once-unknown cells filled as free by the SLAM map update
    (extend_prior) were still blocked by the inflation of the unknown around them, so the
    survey's vessel was boxed in (a survey of the Moving AI arena stopped at 34 %)."""
    cfg = config_from_dict({"planner": {"unknown_is_free": False, "inflation_radius_m": 0.3}})
    g = OccupancyGrid(np.full((60, 60), -1, np.int8), 0.1, (0.0, 0.0))
    w = WorldModel(g, cfg)
    vals = np.full(g.shape, -1, np.int8)
    vals[10:50, 10:50] = 0
    assert w.extend_prior(vals) == 1600
    blocked = w.global_blocked()
    assert not blocked[12, 30] and not blocked[30, 30]   # filled water next to unknown: usable
    assert blocked[5, 30] and blocked[55, 30]            # still-unknown cells block
    assert Config().planner.unknown_is_free  # (the default keeps unknown as water)


# ----------------------------------------------------------------- the Moving AI world
def test_movingai_map_is_drawn_as_in_the_file_and_bad_files_are_refused(tmp_path):
    g = movingai_map(str(data_file("movingai", "arena.map")), 0.5)
    assert g.shape == (255, 255) and g.resolution == 0.1
    rows = data_file("movingai", "arena.map").read_text().splitlines()[4:]
    # character (col 3, row 3) is water; it lands at x ≈ 3.25 m, y = (48 − 3 + 0.5) · 0.5 m
    assert rows[3][3] == "."
    assert g.data[tuple(g.world_to_cell(np.array([3 * 0.5 + 0.25, (48 - 3) * 0.5 + 0.25])))] == 0
    assert rows[0][0] == "T" and g.data[tuple(g.world_to_cell(np.array([0.25, 48 * 0.5 + 0.25])))] == 100
    bad = tmp_path / "bad.map"
    bad.write_text("type octile\nheight 2\nwidth 3\nmap\n...\n")
    with pytest.raises(MapError, match="expected 2 rows"):
        movingai_map(str(bad), 0.5)
    with pytest.raises(MapError, match="whole multiple"):
        movingai_map(str(data_file("movingai", "arena.map")), 0.25 + 0.01)


# ----------------------------------------------------------------- a survey of the basin
@pytest.fixture(scope="module")
def basin(tmp_path_factory):
    res = survey.run_survey(load_scenario("open-water"), seed=0)
    out = tmp_path_factory.mktemp("survey") / "basin"
    paths = survey.write_products(res, out)
    return res, out, paths


def test_basin_survey_explores_everything_and_its_walls_match_the_true_map(basin):
    res, _, _ = basin
    r = res.report
    assert r["outcome"] == "complete" and r["why"].startswith("no reachable frontier")
    assert not r["collided"] and r["min_clearance_m"] > 0.3
    assert r["coverage"] >= 0.95 and r["time_to_95_s"] is not None
    q = r["map_quality"]                  # the SLAM map, in its own frame
    assert q["wall_matched"] >= 0.95, q
    assert q["wall_offset_m"]["mean"] <= 0.1
    # the coverage series is monotone-ish and ends where the report says
    cov = np.array(r["coverage_over_time"])
    assert cov[-1, 1] >= 0.95 and cov[0, 1] < 0.6
    # the transform: the simulator's motion capture is the world frame, so mocap -> SLAM map
    # is close to identity (the in-loop SLAM starts at the first fused pose)
    a = r["alignment"]
    assert a["pairs"] > 100 and abs(a["rotation_deg"]) < 1.0
    assert np.hypot(*a["mocap_to_world"][:2]) < 0.15


def test_survey_products_load_as_a_later_missions_map_and_config(basin):
    res, out, paths = basin
    names = {p.name for p in paths}
    assert {"basin.yaml", "basin.pgm", "basin.mocap.toml"} <= names
    g = OccupancyGrid.load(out.with_name("basin.yaml"))
    assert g.shape == res.map.shape and np.array_equal(g.data >= 50, res.map.data >= 50)
    cfg = tomllib.loads(out.with_name("basin.mocap.toml").read_text())
    c = config_from_dict(cfg)
    assert np.allclose(c.hardware.mocap_to_world, res.mocap_to_world, atol=1e-6)


def test_survey_cli_refuses_bad_input_with_one_line(tmp_path, capsys):
    def run(**kw):
        ns = SimpleNamespace(scenario="open-water", map=None, cell_m=0.5, start=None, seed=0,
                             time_limit=5.0, out=None, report=None)
        for k, v in kw.items():
            setattr(ns, k, v)
        return survey.main(ns)

    for kw, msg in [({"seed": -1}, "--seed"), ({"start": "1,x"}, "--start"),
                    ({"start": "-5,3"}, "not in open water"), ({"out": str(tmp_path / "no/x")}, "no such"),
                    ({"map": str(tmp_path / "missing.yaml")}, "missing"),
                    ({"scenario": "no-such"}, "unknown scenario"),
                    ({"time_limit": -1.0}, "time limit")]:
        assert run(**kw) == 2, kw
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and msg in err, (kw, err)


def test_a_frontier_the_vessel_cannot_reach_is_looked_at_from_a_reachable_cell_near_it():
    """The basin's far corners lie inside the walls' inflation: their frontier cells are not
    navigable, so a survey that needed them reachable left them unseen (walls matched 93 %
    in one seed of eight)."""
    free = np.zeros((30, 30), bool)
    free[:20] = True
    unknown = ~free
    nav = free.copy()
    nav[15:] = False                       # the last 5 known columns: inside an inflation
    fronts = explore.frontiers(free, unknown, None, min_cells=3)
    assert len(fronts) == 1 and fronts[0].cells[:, 0].max() == 19
    d = explore.geodesic_distance(nav, (2, 15))
    assert explore.choose_frontier(fronts, d) is None                  # unreachable itself
    f = explore.choose_frontier(fronts, d, view_cells=6.0)
    assert f is not None and np.isfinite(d[f.target]) and f.target[0] == 14
    assert explore.choose_frontier(fronts, d, view_cells=4.0) is None  # too far to look from


def test_the_gain_rule_prefers_a_large_frontier_a_little_further_away():
    free = np.zeros((60, 40), bool)
    free[10:50, 10:30] = True
    unknown = np.zeros_like(free)
    unknown[50:, 10:30] = True             # the far side: open, unexplored
    unknown[5:10, 18:22] = True            # a short gap in the near wall
    fronts = explore.frontiers(free, unknown, None, min_cells=3)  # (no obstacle-interior test)
    assert sorted(f.size for f in fronts) == [4, 20]
    d = explore.geodesic_distance(free, (14, 20))
    near = explore.choose_frontier(fronts, d)
    gain = explore.choose_frontier(fronts, d, gain_offset_cells=20.0)
    assert near is not None and near.size == 4 and near.target[0] == 10   # the gap, 4 cells off
    assert gain is not None and gain.size == 20 and gain.target[0] == 49  # the open side
