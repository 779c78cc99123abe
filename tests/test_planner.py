"""Tests for the global A* planner (console/gnc/planner.py, DESIGN.md §4 "A*").

The references here are written independently of the planner: the 8-neighbour rules are
spelled out by hand, and the cells an edge touches are found by sampling the segment and
adding its exact grid-line crossings, not by the planner's supercover formula.
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import math
from fractions import Fraction

import numpy as np
import pytest
from _helpers import data_file

from console.gnc.planner import (
    PlanningError,
    PlanResult,
    _facets,
    edge_valid,
    neighbour_offsets,
    path_length_cells,
    plan,
    snap_to_free,
    supercover,
    warmup,
)


KING = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
KNIGHT = [(1, 2), (2, 1), (2, -1), (1, -2), (-1, -2), (-2, -1), (-2, 1), (-1, 2)]
REACH3 = [(sx * a, sy * b) for a, b in [(1, 3), (3, 1), (2, 3), (3, 2)]
          for sx in (1, -1) for sy in (1, -1)]
REF_OFFSETS = {8: KING, 16: KING + KNIGHT, 32: KING + KNIGHT + REACH3}


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    warmup()


# ----------------------------------------------------------------- independent references
def _cells_of(v: float, tol: float = 1e-9) -> list[int]:
    """Cells (unit squares centred on integers) whose closed extent contains coordinate v."""
    edge = v + 0.5
    k = round(edge)
    if abs(edge - k) < tol:
        return [k - 1, k]
    return [math.floor(edge)]


def touched_cells(a, b, samples: int = 200) -> set[tuple[int, int]]:
    """Cells the segment from cell centre a to cell centre b touches: points sampled along
    the segment plus every point where it crosses a cell border (a point on a border or a
    corner counts for every cell sharing it)."""
    ax, ay = float(a[0]), float(a[1])
    dx, dy = float(b[0]) - ax, float(b[1]) - ay
    ts = [i / samples for i in range(samples + 1)]
    for p0, d in ((ax, dx), (ay, dy)):
        if d == 0:
            continue
        lo, hi = sorted((p0, p0 + d))
        for k in range(math.floor(lo) - 1, math.ceil(hi) + 2):
            t = (k + 0.5 - p0) / d
            if 0.0 <= t <= 1.0:
                ts.append(t)
    out = set()
    for t in ts:
        for cx in _cells_of(ax + t * dx):
            for cy in _cells_of(ay + t * dy):
                out.add((cx, cy))
    return out


def ref_dijkstra_8(blocked, start, goal, weight=None) -> float:
    """Plain Dijkstra, 8 neighbours, Moving AI rules written out: straight 1, diagonal sqrt(2)
    only when both orthogonal neighbours are free.  Weighted: length * (1 + max weight of the
    start, end and (for diagonals) the two orthogonal cells)."""
    nx, ny = blocked.shape

    def free(x, y):
        return 0 <= x < nx and 0 <= y < ny and not blocked[x, y]

    dist = {start: 0.0}
    pq = [(0.0, start)]
    while pq:
        d, (x, y) = heapq.heappop(pq)
        if (x, y) == goal:
            return d
        if d > dist[(x, y)]:
            continue
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                if dx == dy == 0 or not free(x + dx, y + dy):
                    continue
                cells = [(x, y), (x + dx, y + dy)]
                if dx and dy:
                    if not (free(x + dx, y) and free(x, y + dy)):
                        continue
                    cells += [(x + dx, y), (x, y + dy)]
                w = 0.0 if weight is None else max(weight[c] for c in cells)
                nd = d + math.hypot(dx, dy) * (1.0 + w)
                if nd < dist.get((x + dx, y + dy), math.inf):
                    dist[(x + dx, y + dy)] = nd
                    heapq.heappush(pq, (nd, (x + dx, y + dy)))
    return math.inf


_REL = {}


def ref_dijkstra(blocked, start, goal, n, weight=None) -> float:
    """Plain Dijkstra over REF_OFFSETS[n]; an edge is valid when every cell of
    touched_cells() is in bounds and free; weighted cost = length * (1 + max weight there)."""
    nx, ny = blocked.shape
    rel = {}
    for o in REF_OFFSETS[n]:
        if o not in _REL:
            _REL[o] = sorted(touched_cells((0, 0), o))
        rel[o] = _REL[o]
    dist = {start: 0.0}
    pq = [(0.0, start)]
    while pq:
        d, (x, y) = heapq.heappop(pq)
        if (x, y) == goal:
            return d
        if d > dist[(x, y)]:
            continue
        for o, cells in rel.items():
            ok = True
            wmax = 0.0
            for i, j in cells:
                cx, cy = x + i, y + j
                if not (0 <= cx < nx and 0 <= cy < ny) or blocked[cx, cy]:
                    ok = False
                    break
                if weight is not None:
                    wmax = max(wmax, weight[cx, cy])
            if not ok:
                continue
            nd = d + math.hypot(*o) * (1.0 + wmax)
            v = (x + o[0], y + o[1])
            if nd < dist.get(v, math.inf):
                dist[v] = nd
                heapq.heappush(pq, (nd, v))
    return math.inf


def octile(a, b) -> float:
    dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy)


def random_grid(rng, shape, density):
    return rng.random(shape) < density


def random_free_cell(rng, blocked):
    free = np.argwhere(~blocked)
    return tuple(int(v) for v in free[rng.integers(len(free))])


def assert_path_ok(blocked, res: PlanResult, n: int):
    """Path runs start -> goal, every step is an n-neighbour offset, no edge touches a blocked
    or out-of-bounds cell (independent sampling check), and its length matches its cost."""
    cells = res.cells
    assert cells.dtype == np.int64 and cells.ndim == 2 and cells.shape[1] == 2
    assert tuple(cells[0]) == res.start and tuple(cells[-1]) == res.goal
    allowed = set(REF_OFFSETS[n])
    nx, ny = blocked.shape
    for a, b in zip(cells[:-1], cells[1:]):
        step = (int(b[0] - a[0]), int(b[1] - a[1]))
        assert step in allowed, f"step {step} from {tuple(a)} is not a {n}-neighbour offset"
        for cx, cy in touched_cells(a, b):
            assert 0 <= cx < nx and 0 <= cy < ny, f"edge {tuple(a)}->{tuple(b)} leaves the grid"
            assert not blocked[cx, cy], f"edge {tuple(a)}->{tuple(b)} touches blocked {(cx, cy)}"


# ----------------------------------------------------------------- neighbourhoods, geometry
@pytest.mark.parametrize("n", [8, 16, 32])
def test_neighbour_offsets_match_design(n):
    offs = neighbour_offsets(n)
    assert offs.shape == (n, 2) and np.issubdtype(offs.dtype, np.integer)
    as_set = {tuple(int(v) for v in o) for o in offs}
    assert as_set == set(REF_OFFSETS[n])
    # distinct directions: no two offsets are parallel
    angles = np.round(np.arctan2(offs[:, 1], offs[:, 0]), 12)
    assert len(set(angles.tolist())) == n
    reach = {8: 1, 16: 2, 32: 3}[n]
    rule = {(dx, dy) for dx in range(-3, 4) for dy in range(-3, 4)
            if 0 < max(abs(dx), abs(dy)) <= reach and math.gcd(abs(dx), abs(dy)) == 1}
    assert as_set == rule


def test_neighbour_offsets_32_is_max3_gcd1():
    offs = neighbour_offsets(32)
    assert all(max(abs(a), abs(b)) <= 3 and math.gcd(abs(a), abs(b)) == 1 for a, b in offs)
    assert {(int(a), int(b)) for a, b in neighbour_offsets(16)} < {(int(a), int(b)) for a, b in offs}


@pytest.mark.parametrize("bad", [0, 4, 7, 24, 64, "32", 32.5])
def test_neighbour_offsets_rejects_other_counts(bad):
    with pytest.raises(PlanningError):
        neighbour_offsets(bad)


def test_supercover_known_cases():
    assert {tuple(c) for c in supercover(1, 0)} == {(0, 0), (1, 0)}
    # a diagonal through a corner touches all four cells at that corner
    assert {tuple(c) for c in supercover(1, 1)} == {(0, 0), (1, 0), (0, 1), (1, 1)}
    assert {tuple(c) for c in supercover(2, 1)} == {(0, 0), (1, 0), (1, 1), (2, 1)}
    assert {tuple(c) for c in supercover(-1, 3)} == {
        (0, 0), (0, 1), (-1, 1), (0, 2), (-1, 2), (-1, 3)}


@pytest.mark.parametrize("o", REF_OFFSETS[32])
def test_supercover_matches_sampling(o):
    assert {tuple(int(v) for v in c) for c in supercover(*o)} == touched_cells((0, 0), o)


def test_touched_cells_reference_detects_corner_and_crossing():
    # The independent checker itself must flag what it is meant to flag.
    assert (1, 0) in touched_cells((0, 0), (1, 1)) and (0, 1) in touched_cells((0, 0), (1, 1))
    assert (1, 1) in touched_cells((0, 0), (2, 1))
    assert (0, 1) not in touched_cells((0, 0), (2, 1))


def test_edge_valid_agrees_with_sampling():
    rng = np.random.default_rng(7)
    b = random_grid(rng, (12, 12), 0.25)
    for _ in range(400):
        a = tuple(int(v) for v in rng.integers(0, 12, 2))
        o = REF_OFFSETS[32][rng.integers(32)]
        c = (a[0] + o[0], a[1] + o[1])
        expect = all(0 <= x < 12 and 0 <= y < 12 and not b[x, y]
                     for x, y in touched_cells(a, c))
        assert edge_valid(b, a, c) == expect


def test_edge_valid_corner_cutting():
    b = np.zeros((3, 3), dtype=bool)
    assert edge_valid(b, (0, 0), (1, 1))
    b[1, 0] = True
    assert not edge_valid(b, (0, 0), (1, 1))
    assert not edge_valid(b, (0, 0), (-1, 0))  # out of bounds is blocked


def test_path_length_cells():
    assert path_length_cells(np.zeros((0, 2))) == 0.0
    assert path_length_cells([(3, 3)]) == 0.0
    assert path_length_cells([(0, 0), (3, 4), (3, 5)]) == pytest.approx(6.0, abs=1e-12)


# ----------------------------------------------------------------- 8-neighbour optimality
@pytest.mark.parametrize("start,goal", [((0, 0), (39, 29)), ((5, 20), (30, 2)),
                                        ((10, 10), (10, 25)), ((39, 0), (0, 29)),
                                        ((3, 7), (4, 29))])
def test_empty_grid_costs_octile_distance(start, goal):
    b = np.zeros((40, 30), dtype=bool)
    for heuristic in ("neighbourhood", "euclidean"):
        res = plan(b, start, goal, neighbours=8, heuristic=heuristic)
        assert res.found and res.reason == ""
        assert res.cost == pytest.approx(octile(start, goal), abs=1e-12)
        assert path_length_cells(res.cells) == pytest.approx(res.cost, abs=1e-9)
        assert_path_ok(b, res, 8)


@pytest.mark.parametrize("seed", range(12))
def test_8_neighbour_matches_reference_dijkstra(seed):
    rng = np.random.default_rng(seed)
    b = random_grid(rng, (30, 30), 0.2 + 0.1 * (seed % 3) / 2)
    for _ in range(4):
        s, t = random_free_cell(rng, b), random_free_cell(rng, b)
        ref = ref_dijkstra_8(b, s, t)
        res = plan(b, s, t, neighbours=8)
        assert res.found == math.isfinite(ref)
        if res.found:
            assert res.cost == pytest.approx(ref, abs=1e-9)
            assert_path_ok(b, res, 8)
        else:
            assert res.cost == math.inf and res.cells.shape == (0, 2)


@pytest.mark.parametrize("n", [16, 32])
@pytest.mark.parametrize("seed", range(5))
def test_16_32_match_reference_dijkstra(n, seed):
    rng = np.random.default_rng(100 + seed)
    b = random_grid(rng, (20, 20), 0.2)
    for _ in range(2):
        s, t = random_free_cell(rng, b), random_free_cell(rng, b)
        ref = ref_dijkstra(b, s, t, n)
        res = plan(b, s, t, neighbours=n)
        assert res.found == math.isfinite(ref)
        if res.found:
            assert res.cost == pytest.approx(ref, abs=1e-9)


@pytest.mark.parametrize("n", [16, 32])
@pytest.mark.parametrize("seed", range(6))
def test_16_32_edges_never_touch_blocked_cells(n, seed):
    rng = np.random.default_rng(200 + seed)
    b = random_grid(rng, (40, 40), 0.15 + 0.03 * seed)
    checked = 0
    for _ in range(5):
        s, t = random_free_cell(rng, b), random_free_cell(rng, b)
        res = plan(b, s, t, neighbours=n)
        if res.found:
            assert_path_ok(b, res, n)
            assert path_length_cells(res.cells) == pytest.approx(res.cost, abs=1e-9)
            checked += 1
    assert checked > 0


def test_thin_diagonal_wall_is_not_crossed():
    # A wall of diagonally touching cells: 8-neighbour diagonals may not slip through the
    # corners, and no longer edge may either.
    b = np.zeros((12, 12), dtype=bool)
    for i in range(12):
        b[i, 11 - i] = True
    for n in (8, 16, 32):
        res = plan(b, (0, 0), (11, 11), neighbours=n)
        assert not res.found, n
        assert "goal region unreachable" in res.reason


@pytest.mark.parametrize("seed", range(8))
def test_more_neighbours_never_cost_more(seed):
    rng = np.random.default_rng(300 + seed)
    b = random_grid(rng, (60, 60), 0.1 + 0.03 * seed)
    s, t = random_free_cell(rng, b), random_free_cell(rng, b)
    c8, c16, c32 = (plan(b, s, t, neighbours=n).cost for n in (8, 16, 32))
    if math.isfinite(c8):
        assert c32 <= c16 + 1e-9 and c16 <= c8 + 1e-9
    else:
        # every longer edge's cells form a 4-connected chain: 16/32 cannot connect what 8 cannot
        assert math.isinf(c16) and math.isinf(c32)


def test_more_neighbours_shorter_on_open_water():
    b = np.zeros((50, 50), dtype=bool)
    c8, c16, c32 = (plan(b, (0, 0), (49, 17), neighbours=n).cost for n in (8, 16, 32))
    assert c32 < c16 < c8
    assert c32 >= math.hypot(49, 17) - 1e-9


def test_heuristics_give_the_same_cost():
    rng = np.random.default_rng(5)
    b = random_grid(rng, (80, 80), 0.25)
    s, t = random_free_cell(rng, b), random_free_cell(rng, b)
    for n in (8, 16, 32):
        a = plan(b, s, t, neighbours=n)
        e = plan(b, s, t, neighbours=n, heuristic="euclidean")
        assert a.cost == pytest.approx(e.cost, abs=1e-9)
        if a.found:
            assert a.expanded <= e.expanded
    with pytest.raises(PlanningError):
        plan(b, s, t, heuristic="manhattan")


# ----------------------------------------------------------------- Moving AI benchmarks
def _load_movingai(name):
    lines = data_file("movingai", name).read_text().splitlines()
    assert lines[0].strip() == "type octile"
    h = int(lines[1].split()[1])
    w = int(lines[2].split()[1])
    assert lines[3].strip() == "map"
    rows = lines[4:4 + h]
    assert len(rows) == h and all(len(r) >= w for r in rows)
    chars = np.array([list(r[:w]) for r in rows])  # chars[y, x]
    blocked = ~np.isin(chars, list(".GS"))
    scen = []
    for line in data_file("movingai", name + ".scen").read_text().splitlines()[1:]:
        f = line.split("\t")
        if len(f) >= 9:
            scen.append((int(f[4]), int(f[5]), int(f[6]), int(f[7]), float(f[8])))
    # Mapping: blocked[ix, iy] with ix = map column x, iy = map row y.
    return blocked.T.copy(), scen


@pytest.mark.parametrize("name,count", [("arena.map", 50), ("maze512-4-0.map", 50)])
def test_8_neighbour_matches_movingai_optimal_lengths(name, count):
    blocked, scen = _load_movingai(name)
    picks = np.linspace(0, len(scen) - 1, count).round().astype(int)
    for i in picks:
        sx, sy, gx, gy, opt = scen[i]
        res = plan(blocked, (sx, sy), (gx, gy), neighbours=8)
        assert res.found, f"{name} scenario {i}: {res.reason}"
        # .scen lengths are printed to ~6 significant digits (e.g. 3.41421 for 2 + sqrt 2).
        assert abs(res.cost - opt) <= 1e-5 * opt + 1e-4, (name, i, res.cost, opt)


def test_movingai_axis_mapping():
    blocked, scen = _load_movingai("arena.map")
    # every scenario endpoint is passable under the chosen mapping
    for sx, sy, gx, gy, _ in scen:
        assert not blocked[sx, sy] and not blocked[gx, gy]


# ----------------------------------------------------------------- API behaviour
def test_start_equals_goal_is_one_cell():
    b = np.zeros((5, 5), dtype=bool)
    res = plan(b, (2, 3), (2, 3))
    assert res.found and res.cost == 0.0 and res.cells.tolist() == [[2, 3]]
    assert res.start == (2, 3) and res.goal == (2, 3)


def test_result_types():
    b = np.zeros((10, 10), dtype=bool)
    res = plan(b, (0, 0), (9, 4))
    assert isinstance(res.start, tuple) and all(type(v) is int for v in res.start)
    assert isinstance(res.cost, float) and isinstance(res.expanded, int) and res.expanded > 0
    assert res.cells.dtype == np.int64
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.found = False  # frozen


def test_unreachable_goal():
    b = np.zeros((20, 10), dtype=bool)
    b[10, :] = True
    res = plan(b, (3, 4), (15, 2))
    assert not res.found and res.cost == math.inf
    assert res.cells.shape == (0, 2) and res.cells.dtype == np.int64
    assert "(3, 4)" in res.reason and "(15, 2)" in res.reason
    assert "\n" not in res.reason
    assert res.expanded == 10 * 10  # the whole start side was searched


@pytest.mark.parametrize("which", ["start", "goal"])
def test_blocked_endpoint_raises(which):
    b = np.zeros((10, 10), dtype=bool)
    b[4, 5] = True
    s, t = ((4, 5), (9, 9)) if which == "start" else ((0, 0), (4, 5))
    with pytest.raises(PlanningError) as e:
        plan(b, s, t)
    msg = str(e.value)
    assert which in msg and "(4, 5)" in msg and "\n" not in msg


@pytest.mark.parametrize("cell", [(-1, 0), (0, 10), (10, 3), (3, -2)])
def test_out_of_bounds_raises(cell):
    b = np.zeros((10, 10), dtype=bool)
    with pytest.raises(PlanningError, match=r"outside"):
        plan(b, cell, (5, 5))
    with pytest.raises(PlanningError, match=r"outside"):
        plan(b, (5, 5), cell, snap=True)


def test_bad_weight_raises():
    b = np.zeros((6, 6), dtype=bool)
    with pytest.raises(PlanningError):
        plan(b, (0, 0), (5, 5), weight=np.zeros((5, 6)))
    with pytest.raises(PlanningError):
        plan(b, (0, 0), (5, 5), weight=-np.ones((6, 6)))
    with pytest.raises(PlanningError):
        plan(b, (0, 0), (5, 5), weight=np.full((6, 6), np.nan))


def test_snap_moves_endpoints_to_nearest_free_cell():
    b = np.zeros((20, 20), dtype=bool)
    b[2:9, 2:7] = True     # start inside this block
    b[14:20, 15:20] = True  # goal in the corner block
    res = plan(b, (4, 3), (19, 19), snap=True)
    assert res.found
    assert res.start == (4, 1)   # 2 cells to the free column iy = 1; nothing nearer
    assert res.goal == (19, 14)  # 5 cells down; (13, 19) is 6 cells away
    assert tuple(res.cells[0]) == res.start and tuple(res.cells[-1]) == res.goal


def test_snap_to_free_is_nearest_by_brute_force():
    rng = np.random.default_rng(11)
    b = random_grid(rng, (25, 31), 0.7)
    free = np.argwhere(~b)
    for _ in range(30):
        c = tuple(int(v) for v in rng.integers(0, (25, 31)))
        got = snap_to_free(b, c)
        assert not b[got]
        best = np.min(np.sum((free - np.array(c)) ** 2, axis=1))
        assert (got[0] - c[0]) ** 2 + (got[1] - c[1]) ** 2 == best
    assert snap_to_free(b, tuple(free[0])) == tuple(int(v) for v in free[0])


def test_snap_with_no_free_cell_raises():
    with pytest.raises(PlanningError):
        snap_to_free(np.ones((4, 4), dtype=bool), (1, 1))
    with pytest.raises(PlanningError):
        plan(np.ones((4, 4), dtype=bool), (0, 0), (3, 3), snap=True)


# ----------------------------------------------------------------- weights
def test_zero_weight_equals_unweighted():
    rng = np.random.default_rng(21)
    b = random_grid(rng, (40, 40), 0.2)
    s, t = random_free_cell(rng, b), random_free_cell(rng, b)
    for n in (8, 32):
        assert plan(b, s, t, neighbours=n, weight=np.zeros(b.shape)).cost == pytest.approx(
            plan(b, s, t, neighbours=n).cost, abs=1e-9)


def test_uniform_weight_scales_cost():
    b = np.zeros((30, 30), dtype=bool)
    base = plan(b, (0, 0), (29, 11))
    res = plan(b, (0, 0), (29, 11), weight=np.full(b.shape, 0.5))
    assert res.cost == pytest.approx(1.5 * base.cost, abs=1e-9)


def test_weight_moves_path_away_from_weighted_cells():
    b = np.zeros((40, 21), dtype=bool)
    w = np.zeros(b.shape)
    w[5:35, 6:15] = 5.0  # a costly band across the straight line
    plain = plan(b, (0, 10), (39, 10), neighbours=32)
    weighted = plan(b, (0, 10), (39, 10), neighbours=32, weight=w)
    assert plain.cost == pytest.approx(39.0)
    assert weighted.found and weighted.cost > plain.cost
    assert not np.any(w[weighted.cells[:, 0], weighted.cells[:, 1]] > 0)
    assert path_length_cells(weighted.cells) > 39.0


@pytest.mark.parametrize("n", [8, 32])
@pytest.mark.parametrize("seed", range(3))
def test_weighted_matches_reference_dijkstra(n, seed):
    rng = np.random.default_rng(400 + seed)
    b = random_grid(rng, (18, 18), 0.15)
    w = rng.random(b.shape) * (rng.random(b.shape) < 0.3) * 3.0
    s, t = random_free_cell(rng, b), random_free_cell(rng, b)
    ref = ref_dijkstra_8(b, s, t, weight=w) if n == 8 else ref_dijkstra(b, s, t, n, weight=w)
    res = plan(b, s, t, neighbours=n, weight=w)
    assert res.found == math.isfinite(ref)
    if res.found:
        assert res.cost == pytest.approx(ref, abs=1e-9)


def test_plan_does_not_modify_inputs():
    rng = np.random.default_rng(3)
    b = random_grid(rng, (20, 20), 0.2)
    w = rng.random((20, 20))
    b0, w0 = b.copy(), w.copy()
    s, t = random_free_cell(rng, b), random_free_cell(rng, b)
    plan(b, s, t, weight=w)
    assert np.array_equal(b, b0) and np.array_equal(w, w0)


def test_accepts_int_and_numpy_cells():
    b = np.zeros((8, 8), dtype=np.uint8)
    b[3, :6] = 1
    res = plan(b, np.array([0, 0]), (np.int64(7), np.int32(0)), neighbours=16)
    assert res.found and res.start == (0, 0) and res.goal == (7, 0)
    assert_path_ok(b.astype(bool), res, 16)


# ----------------------------------------------------------------- population vs. scipy (issue 24)
# A seeded population of small grids, each solved by the planner and by scipy's Dijkstra on an
# explicitly built neighbour graph.  The graph's edge rule is written here from touched_cells()
# (the sampling reference above), not from the planner's supercover tables or window masks, so
# an optimisation that drops, adds or misweights an edge shows up as a cost difference or an
# invalid path step.
def _edge_tables(blocked, n, weight=None):
    """Per offset of REF_OFFSETS[n]: (valid[nx, ny] bool, cost[nx, ny] float) for the edge
    from each cell; valid iff every touched cell is in bounds and free; cost = length times
    (1 + max weight over the touched cells)."""
    nx, ny = blocked.shape
    p = 3
    free = np.zeros((nx + 2 * p, ny + 2 * p), dtype=bool)
    free[p:p + nx, p:p + ny] = ~blocked
    wp = np.zeros(free.shape)
    if weight is not None:
        wp[p:p + nx, p:p + ny] = weight
    out = {}
    for o in REF_OFFSETS[n]:
        if o not in _REL:
            _REL[o] = sorted(touched_cells((0, 0), o))
        valid = np.ones((nx, ny), dtype=bool)
        wmax = np.zeros((nx, ny))
        for i, j in _REL[o]:
            valid &= free[p + i:p + i + nx, p + j:p + j + ny]
            wmax = np.maximum(wmax, wp[p + i:p + i + nx, p + j:p + j + ny])
        out[o] = (valid, math.hypot(*o) * (1.0 + wmax))
    return out


def _scipy_dijkstra(blocked, tables, start):
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    nx, ny = blocked.shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, vals = [], [], []
    for (dx, dy), (valid, cost) in tables.items():
        xs, ys = np.nonzero(valid)
        rows.append(idx[xs, ys])
        cols.append(idx[xs + dx, ys + dy])
        vals.append(cost[xs, ys])
    graph = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(nx * ny, nx * ny))
    return dijkstra(graph, directed=True, indices=start[0] * ny + start[1]).reshape(nx, ny)


def _population_grid(rng, k):
    if k % 10 == 0:  # a few degenerate shapes: strips and tiny grids
        shape = (int(rng.integers(1, 7)), int(rng.integers(1, 60)))
    else:
        shape = tuple(int(v) for v in rng.integers(40, 81, 2))
    b = rng.random(shape) < rng.uniform(0.0, 0.45)
    if k % 4 == 1:  # snake walls, the benchmark shape in small
        nx, ny = shape
        walls = int(rng.integers(1, 5))
        gap = max(2, ny // 8)
        for q in range(1, walls + 1):
            x = q * nx // (walls + 1)
            if q % 2:
                b[x, :ny - gap] = True
            else:
                b[x, gap:] = True
    return b


@pytest.mark.parametrize("chunk", range(4))
def test_population_matches_scipy_dijkstra(chunk):
    """300 seeded grids (75 per chunk), 8/16/32 neighbours, two goals per start, a third of
    them weighted: the planner's cost equals scipy's Dijkstra to 1e-9, unreachable goals agree,
    and every step of every returned path is an edge of the reference graph whose cost sums to
    the planner's."""
    rng = np.random.default_rng(2400 + chunk)
    checked = 0
    for k in range(75):
        b = _population_grid(rng, k)
        if (~b).sum() < 2:
            continue
        w = None
        if k % 3 == 2:
            w = rng.random(b.shape) * (rng.random(b.shape) < 0.4) * 3.0
        s = random_free_cell(rng, b)
        goals = [random_free_cell(rng, b), random_free_cell(rng, b)]
        for n in (8, 16, 32):
            tables = _edge_tables(b, n, w)
            dist = _scipy_dijkstra(b, tables, s)
            for t in goals:
                heuristic = "euclidean" if (k + n) % 5 == 0 else "neighbourhood"
                res = plan(b, s, t, neighbours=n, weight=w, heuristic=heuristic)
                ref = float(dist[t])
                assert res.found == math.isfinite(ref), (chunk, k, n, s, t)
                if not res.found:
                    assert res.cost == math.inf and res.cells.shape == (0, 2)
                    continue
                assert abs(res.cost - ref) <= 1e-9, (chunk, k, n, s, t, res.cost, ref)
                assert tuple(res.cells[0]) == s and tuple(res.cells[-1]) == t
                total = 0.0
                for a, c in zip(res.cells[:-1], res.cells[1:]):
                    o = (int(c[0] - a[0]), int(c[1] - a[1]))
                    assert o in tables, (chunk, k, n, o)
                    valid, cost = tables[o]
                    assert valid[a[0], a[1]], (chunk, k, n, tuple(a), o)
                    total += cost[a[0], a[1]]
                assert abs(total - res.cost) <= 1e-9
                checked += 1
    assert checked > 300


def test_repeated_plans_on_one_grid_agree():
    """No state leaks from one call to the next: the planner reuses its search arrays for
    grids of the same size, so plans on other grids of that size (denser, emptier, weighted,
    other neighbourhoods, unreachable goals) in between must not change a result."""
    rng = np.random.default_rng(24)
    b = random_grid(rng, (70, 60), 0.3)
    pairs = [(random_free_cell(rng, b), random_free_cell(rng, b)) for _ in range(6)]
    plan(np.zeros((5, 5), dtype=bool), (0, 0), (4, 4))  # fresh arrays for the first round
    first = [plan(b, s, t, neighbours=n) for s, t in pairs for n in (8, 16, 32)]
    others = [random_grid(rng, (70, 60), d) for d in (0.0, 0.45, 0.1)]
    wall = np.zeros((70, 60), dtype=bool)
    wall[35, :] = True
    for (s, t), n in zip(pairs, (8, 16, 32, 32, 16, 8)):
        for o in others:
            o = o.copy()
            o[s] = o[t] = False
            plan(o, s, t, neighbours=n, weight=rng.random(o.shape) if n == 16 else None)
        assert not plan(wall, (0, 0), (69, 59), neighbours=n).found
        rs = [plan(b, s2, t2, neighbours=n2) for s2, t2 in pairs for n2 in (8, 16, 32)]
        for r, again in zip(first, rs):
            assert again.cost == r.cost and np.array_equal(again.cells, r.cells)
            assert again.expanded == r.expanded


def test_non_contiguous_and_int_grids():
    rng = np.random.default_rng(25)
    b = random_grid(rng, (50, 40), 0.25)
    s, t = random_free_cell(rng, b), random_free_cell(rng, b)
    ref = plan(b, s, t, neighbours=16)
    bt = np.ascontiguousarray(b.T).T  # Fortran order, same cells
    assert not bt.flags.c_contiguous
    assert plan(bt, s, t, neighbours=16).cost == ref.cost
    big = np.zeros((100, 80), dtype=np.int32)
    big[::2, ::2] = b  # a strided view
    assert plan(big[::2, ::2], s, t, neighbours=16).cost == ref.cost


# ----------------------------------------------------------------- the kernel is the plain loop
# Session 10 (issue 24 item 3) made the kernel test every edge's cells and end-cell g at once
# from bit masks; these tests check that it still is, step for step, the straightforward A*
# loop written out below in plain Python (same heap, same tie rule, same order of offsets), so
# that paths (and with them every scenario's report) stay the same, and that the result is
# exact by a corner rule in rational arithmetic.
@functools.lru_cache(maxsize=None)
def exact_touched(o) -> list[tuple[int, int]]:
    """Cells whose closed unit square the segment from (0, 0) to o meets, by Liang-Barsky
    clipping in exact fractions (a segment through a corner meets all four squares there)."""
    out = []
    for i in range(min(0, o[0]) - 1, max(0, o[0]) + 2):
        for j in range(min(0, o[1]) - 1, max(0, o[1]) + 2):
            t0, t1 = Fraction(0), Fraction(1)
            for c, d in ((i, o[0]), (j, o[1])):
                lo, hi = Fraction(2 * c - 1, 2), Fraction(2 * c + 1, 2)
                if d == 0:
                    if not lo <= 0 <= hi:
                        t0 = Fraction(2)
                    continue
                ta, tb = sorted((lo / d, hi / d))
                t0, t1 = max(t0, ta), min(t1, tb)
            if t0 <= t1:
                out.append((i, j))
    return out


def _straight_astar(blocked, s, t, n, heuristic, weight):
    """A* as the plainest loop: an indexed binary heap of [f, g, node, h] ordered by f, then
    larger g; for each offset in neighbour_offsets(n) order skip closed or blocked end cells
    and edges with a blocked cell (exact_touched), relax when g drops.  Returns (found, cost,
    expanded, cells)."""
    offs = [tuple(int(v) for v in o) for o in neighbour_offsets(n)]
    cover = {o: exact_touched(o) for o in offs}
    length = {o: float(np.hypot(*o)) for o in offs}
    fa, fb = _facets(n) if heuristic == "neighbourhood" else ((), ())

    def h_of(c):
        ax, ay = sorted((abs(t[0] - c[0]), abs(t[1] - c[1])), reverse=True)
        if not len(fa):
            return math.sqrt(float(ax * ax + ay * ay))
        return max([0.0] + [float(a * ax + b * ay) for a, b in zip(fa, fb)])

    free = {(int(x), int(y)) for x, y in np.argwhere(~blocked)}
    wl = None if weight is None else weight.tolist()
    heap, pos, g, parent, closed = [], {}, {s: 0.0}, {}, set()

    def put(i, e):
        heap[i] = e
        pos[e[2]] = i

    def up(i, e):
        while i > 0:
            p = (i - 1) >> 1
            if heap[p][0] < e[0] or (heap[p][0] == e[0] and heap[p][1] >= e[1]):
                break
            put(i, heap[p])
            i = p
        put(i, e)

    heap.append(None)
    up(0, [h_of(s), 0.0, s, h_of(s)])
    expanded = 0
    while heap:
        cur, gcur = heap[0][2], heap[0][1]
        del pos[cur]
        last = heap.pop()
        if heap:
            i = 0
            while 2 * i + 1 < len(heap):
                c = 2 * i + 1
                if c + 1 < len(heap) and (heap[c + 1][0] < heap[c][0] or (
                        heap[c + 1][0] == heap[c][0] and heap[c + 1][1] > heap[c][1])):
                    c += 1
                if last[0] < heap[c][0] or (last[0] == heap[c][0] and last[1] >= heap[c][1]):
                    break
                put(i, heap[c])
                i = c
            put(i, last)
        closed.add(cur)
        expanded += 1
        if cur == t:
            cells = [t]
            while cells[-1] != s:
                cells.append(parent[cells[-1]])
            return True, gcur, expanded, np.array(cells[::-1], dtype=np.int64)
        for o in offs:
            nb = (cur[0] + o[0], cur[1] + o[1])
            if nb in closed or nb not in free:
                continue
            sq = [(cur[0] + i, cur[1] + j) for i, j in cover[o]]
            if not free.issuperset(sq):
                continue
            if wl is None:
                ng = gcur + length[o]
            else:
                ng = gcur + length[o] * (1.0 + max(wl[x][y] for x, y in sq))
            if ng >= g.get(nb, math.inf):
                continue
            g[nb], parent[nb] = ng, cur
            if nb in pos:
                e = heap[pos[nb]]
                up(pos[nb], [ng + e[3], ng, nb, e[3]])
            else:
                hv = h_of(nb)
                heap.append(None)
                up(len(heap) - 1, [ng + hv, ng, nb, hv])
    return False, math.inf, expanded, np.empty((0, 2), dtype=np.int64)


def test_exact_corner_rule_is_the_supercover():
    for n in (8, 16, 32):
        for o in neighbour_offsets(n):
            o = (int(o[0]), int(o[1]))
            cells = set(exact_touched(o))
            assert cells == {tuple(int(v) for v in c) for c in supercover(*o)} == touched_cells(
                (0, 0), o), o
    # a corner touch counts: (0,0)->(1,1) meets (1,0) and (0,1), (0,0)->(3,1) passes the corner
    # (1.5, 0.5) and so meets (2,0) and (1,1); (0,0)->(2,1) crosses no corner
    assert {(1, 0), (0, 1)} <= set(exact_touched((1, 1)))
    assert {(2, 0), (1, 1)} <= set(exact_touched((3, 1)))
    assert set(exact_touched((2, 1))) == {(0, 0), (1, 0), (1, 1), (2, 1)}


def test_kernel_is_the_straightforward_loop():
    """200 seeded small grids (a quarter with snake walls, a third weighted, both
    heuristics), 8/16/32 neighbours: the compiled planner returns exactly what the plain loop
    returns (found, cost bit for bit, the same cells, the same number of expansions), every
    path step is valid by the exact corner rule, and the cost equals scipy's Dijkstra."""
    rng = np.random.default_rng(1024)
    checked = 0
    for k in range(200):
        shape = tuple(int(v) for v in rng.integers(3, 22, 2))
        b = rng.random(shape) < (rng.uniform(0.0, 0.4) if k % 5 else 0.0)  # open water: ties
        if k % 4 == 1:  # a snake wall across x, its gap at alternate ends
            x, gap = shape[0] // 2, max(1, shape[1] // 6)
            b[x, gap:] = True
        w = rng.random(shape) * (rng.random(shape) < 0.4) * 3.0 if k % 3 == 2 else None
        if (~b).sum() < 2:
            continue
        s, t = random_free_cell(rng, b), random_free_cell(rng, b)
        for n in (8, 16, 32):
            heuristic = "euclidean" if (k + n) % 3 == 0 else "neighbourhood"
            res = plan(b, s, t, neighbours=n, weight=w, heuristic=heuristic)
            found, cost, expanded, cells = _straight_astar(b, s, t, n, heuristic, w)
            where = (k, n, heuristic, s, t)
            assert (res.found, res.expanded) == (found, expanded), where
            assert res.cost == cost and np.array_equal(res.cells, cells), where
            ref = float(_scipy_dijkstra(b, _edge_tables(b, n, w), s)[t])
            assert math.isfinite(ref) == found and (not found or abs(cost - ref) <= 1e-9), where
            if not found:
                continue
            total = 0.0
            for a, c in zip(res.cells[:-1], res.cells[1:]):
                o = (int(c[0] - a[0]), int(c[1] - a[1]))
                sq = [(a[0] + i, a[1] + j) for i, j in exact_touched(o)]
                assert all(0 <= x < shape[0] and 0 <= y < shape[1] and not b[x, y]
                           for x, y in sq), (where, tuple(a), o)
                total += math.hypot(*o) * (1.0 + (0.0 if w is None else max(w[q] for q in sq)))
            assert abs(total - res.cost) <= 1e-9, where
            checked += found
    assert checked > 350


def test_bench_peer_grid_same_problem_for_every_planner():
    """`usv-console bench`'s peer grid (issue 24 item 3): every planner gets the same snake
    grid, start and goal; tcod (on our graph, when installed) and scipy's Dijkstra find our
    cost, pyastar2d (corners cut) at most ours; the JSON keys the issue asks for are there."""
    from console.apps.bench import astar_peer_grid, edge_masks, snake_grid

    astar, ref = {}, {}
    out = astar_peer_grid(((96, 1), (64, 1)), astar, ref)
    for n in (96, 64):
        assert {f"snake{n}_{k}" for k in (8, 16, 32)} <= set(astar)
        assert out[f"snake{n}_grid"]["start"] == [0, 0]
        assert out[f"snake{n}_grid"]["goal"] == [n - 1, n - 1]
    assert "scipy_dijkstra_snake96_32_build" in ref and "scipy_dijkstra_snake96_32_query" in ref
    ours = plan(snake_grid(96), (0, 0), (95, 95), neighbours=32)
    assert out["snake96_32"] == {"cost": round(ours.cost, 6), "expanded": ours.expanded}
    peers = out["snake96_peers"]
    assert peers["scipy_dijkstra_32"] == round(ours.cost, 6)
    assert out["snake64_32"]["cost"] is None and out["snake64_peers"]["scipy_dijkstra_32"] is None
    for name, key in (("tcod", "tcod_32"), ("pyastar2d", "pyastar2d_8")):
        if name in ref:  # not installed: the reason is in the JSON
            assert "not installed" in ref[name]
            continue
        assert f"snake96_32_over_{key}" in astar and isinstance(peers[key], float)
    if "tcod" not in ref:
        assert peers["tcod_32"] == pytest.approx(ours.cost, rel=1e-3)
        assert out["snake64_peers"]["tcod_32"] is None  # unreachable for it too: same graph
    if "pyastar2d" not in ref:
        assert peers["pyastar2d_8"] is not None  # it cuts corners: a different problem
    # the graph handed to the peers is the planner's own edge rule
    b = snake_grid(96)
    for (dx, dy), valid in edge_masks(b, 32)[::5]:
        for x, y in np.argwhere(valid)[::97]:
            assert edge_valid(b, (x, y), (x + dx, y + dy))
        for x, y in np.argwhere(~valid)[::97]:
            assert not edge_valid(b, (x, y), (x + dx, y + dy))


def test_init_grid_column_windows():
    """The set-up's per-cell column words (a shift register along each column) against a
    plain numpy construction, for every reach, on grids down to 1 x 1: bit j of cell (x, y)
    is set iff cell (x, y + j - reach) is in the grid and free; g is +inf on free cells and
    -inf on blocked and border cells."""
    from console.gnc.planner import _PAD, _init_grid

    rng = np.random.default_rng(5)
    for k in range(40):
        nx, ny = (int(v) for v in rng.integers(1, 24, 2))
        b = rng.random((nx, ny)) < rng.uniform(0.0, 0.6)
        px, py = nx + 2 * _PAD, ny + 2 * _PAD
        free = np.zeros((px, py), dtype=bool)
        free[_PAD:_PAD + nx, _PAD:_PAD + ny] = ~b
        for reach in (1, 2, 3):
            g = np.full(px * py, np.nan)
            colmask = np.full(px * py, 0xAB, dtype=np.uint8)
            _init_grid(b, reach, px, py, g, colmask)
            want_g = np.where(free, np.inf, -np.inf).ravel()
            assert np.array_equal(g, want_g), (k, reach)
            want = np.zeros((px, py), dtype=np.int64)
            for j in range(2 * reach + 1):
                want[:, _PAD:_PAD + ny] |= free[:, _PAD + j - reach:_PAD + ny + j - reach] << j
            got = colmask.reshape(px, py)[_PAD:_PAD + nx, _PAD:_PAD + ny]
            assert np.array_equal(got, want[_PAD:_PAD + nx, _PAD:_PAD + ny]), (k, reach)
            # the border columns are zero (read only at real rows, but documented as such)
            assert not colmask.reshape(px, py)[:_PAD].any() and not colmask.reshape(px, py)[-_PAD:].any()


def test_heap_keys_compare_as_int64_bit_patterns():
    """The sift-down compares f and g through the heap's int64 view: for the non-negative
    floats they are (+0.0, subnormals, +inf included), the bit patterns order as the floats."""
    rng = np.random.default_rng(3)
    v = np.concatenate([[0.0, 5e-324, 1e-300, 1.0, np.nextafter(1.0, 2.0), 1e300, np.inf],
                        rng.random(200) * 3000.0, np.round(rng.random(50) * 10.0, 1)])
    bits = v.view(np.int64)
    i, j = np.meshgrid(np.arange(len(v)), np.arange(len(v)))
    assert np.array_equal(v[i] < v[j], bits[i] < bits[j])
    assert np.array_equal(v[i] == v[j], bits[i] == bits[j])
