"""``usv-console bench``: medians of the hot paths on the machine at hand (DESIGN.md §5).

Benchmarks print figures; they never fail on a slow machine.  Where a reference
implementation is installed (``pyastar2d``, the C++ A* the issue compares against; ``tcod``,
libtcod's C A*, on our own graph), it is timed in the same run on the same grids so the
figures sit side by side (:func:`astar_peer_grid`).
"""

from __future__ import annotations

import platform
import sys
import time
from typing import Any, Callable

import numpy as np


def _median_ms(fn: Callable[[], Any], repeat: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 4)


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    import os

    import numba
    import scipy

    return {
        "cpu": _cpu_name(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }


def random_grid(n: int, frac: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    g = rng.random((n, n)) < frac
    g[:3, :3] = False
    g[-3:, -3:] = False
    return g


def snake_grid(n: int, frac: float = 0.15, seed: int = 0, walls: int = 7) -> np.ndarray:
    """Issue 24's A* grid: :func:`random_grid`'s ``frac`` random blocked cells plus ``walls``
    walls across x = k n / (walls + 1), k = 1..walls (``max(1, n // 128)`` cells thick), each
    leaving a gap of ``n // 8`` cells at alternately the high-y and the low-y end, so a path
    from corner (0, 0) to corner (n - 1, n - 1) snakes through every section and A* expands
    most of the free cells."""
    rng = np.random.default_rng(seed)
    g = rng.random((n, n)) < frac
    gap = max(2, n // 8)
    th = max(1, n // 128)
    for k in range(1, walls + 1):
        x = k * n // (walls + 1)
        if k % 2:
            g[x:x + th, :n - gap] = True
        else:
            g[x:x + th, gap:] = True
    g[:3, :3] = False
    g[-3:, -3:] = False
    return g


def _medians_ms(fns: dict[str, Callable[[], Any]], repeat: int) -> dict[str, float]:
    """Median wall time [ms] of each function, run round-robin (one warm-up round first) so
    that a change in the machine's load hits all of them alike."""
    for fn in fns.values():
        fn()
    ts: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            ts[k].append((time.perf_counter() - t0) * 1e3)
    return {k: round(float(np.median(v)), 4) for k, v in ts.items()}


def edge_masks(blocked: np.ndarray, n: int) -> list[tuple[tuple[int, int], np.ndarray]]:
    """Per offset of ``planner.neighbour_offsets(n)``: bool [nx, ny], True where the edge
    from that cell is valid by the planner's rule (every cell of its supercover in bounds and
    free).  The peers that take an explicit graph get it from here, so that they search the
    same graph as ours."""
    from console.gnc import planner

    nx, ny = blocked.shape
    p = 3
    free = np.zeros((nx + 2 * p, ny + 2 * p), dtype=bool)
    free[p:p + nx, p:p + ny] = ~np.asarray(blocked, dtype=bool)
    out = []
    for dx, dy in planner.neighbour_offsets(n):
        valid = np.ones((nx, ny), dtype=bool)
        for i, j in planner.supercover(dx, dy):
            valid &= free[p + i:p + i + nx, p + j:p + j + ny]
        out.append(((int(dx), int(dy)), valid))
    return out


def _tcod_search(blocked: np.ndarray, masks) -> Callable[[tuple, tuple], np.ndarray]:
    """tcod's C A* (libtcod, ``tcod.path``) on our graph: one edge rule per offset, allowed
    only from the cells where edge_masks() says it is valid, cost round(1000 x length); the
    heuristic is the lower bound 1000 (X - Y) + 1162 Y (the 32-neighbourhood's first facet,
    X >= Y the absolute offsets; 1162 <= 1000 (sqrt(10) - 2)).  The graph is built once here;
    the returned search is what is timed."""
    import tcod.path  # type: ignore[import-not-found]

    graph = tcod.path.CustomGraph(blocked.shape)
    cost = (~np.asarray(blocked, dtype=bool)).astype(np.int8)
    for (dx, dy), valid in masks:
        graph.add_edge((dx, dy), int(round(1000.0 * np.hypot(dx, dy))), cost=cost,
                       condition=valid.astype(np.int8))
    graph.set_heuristic(cardinal=1000, diagonal=1162)

    def search(start: tuple, goal: tuple) -> np.ndarray:
        pf = tcod.path.Pathfinder(graph)
        pf.add_root(start)
        return pf.path_to(goal)

    return search


def _scipy_graph(blocked: np.ndarray, masks):
    """Our 32-neighbour graph as a scipy CSR matrix (edge cost = Euclidean length)."""
    from scipy.sparse import csr_matrix

    nx, ny = blocked.shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, vals = [], [], []
    for (dx, dy), valid in masks:
        xs, ys = np.nonzero(valid)
        rows.append(idx[xs, ys])
        cols.append(idx[xs + dx, ys + dy])
        vals.append(np.full(len(xs), np.hypot(dx, dy)))
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(nx * ny, nx * ny))


def _path_cost(path, start: tuple, goal: tuple) -> float | None:
    """A peer's path length by our metric (Euclidean, cells); None when it found none."""
    from console.gnc import planner

    if path is None or len(path) == 0 or [tuple(int(v) for v in path[i]) for i in (0, -1)] != [
            tuple(start), tuple(goal)]:
        return None
    return round(planner.path_length_cells(path), 6)


def astar_peer_grid(sizes, astar: dict[str, Any], reference: dict[str, Any],
                    say: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """Issue 24's peer grid: on ``snake_grid(n)`` for each (n, repetitions) in ``sizes``,
    from corner (0, 0) to corner (n - 1, n - 1), ours with 8/16/32 neighbours and, when
    installed, pyastar2d (C++, 8 neighbours, corners cut, unit diagonal cost) and tcod (C,
    on our 32-neighbour graph, n <= 512 only: it takes ~20 s at 2048²), plus scipy's Dijkstra
    on the same graph at n <= 256 (graph build and query timed apart), all round-robin in one
    run.  Adds ``astar_ms.snake{n}_{8,16,32}`` and the ratios to ``astar``, the peers' times
    to ``reference`` and returns ``astar_snake``: per case the cost and expanded nodes, per
    peer its path cost by our metric (Euclidean length) and ``grid`` (the shared setting)."""
    from console.gnc import planner

    try:
        import pyastar2d  # type: ignore[import-not-found]
    except ImportError:
        pyastar2d = None
        reference["pyastar2d"] = "not installed (pip install -e '.[bench]' times it side by side)"
    try:
        import tcod.path  # type: ignore[import-not-found]  # noqa: F401
        has_tcod = True
    except ImportError:
        has_tcod = False
        reference["tcod"] = "not installed (pip install -e '.[bench]' times it side by side)"
    snake: dict[str, Any] = {}
    for n, reps in sizes:
        say(f"A* on the {n} x {n} snake grid, ours 8/16/32 and the peers side by side")
        sg = snake_grid(n)
        s, t = (0, 0), (n - 1, n - 1)
        peers: dict[str, Any] = {}
        fns: dict[str, Callable[[], Any]] = {
            f"snake{n}_{k}": (lambda k=k, sg=sg, s=s, t=t: planner.plan(sg, s, t, neighbours=k))
            for k in (8, 16, 32)}
        if pyastar2d is not None:
            ws = np.where(sg, np.inf, 1.0).astype(np.float32)
            fns[f"pyastar2d_snake{n}_8"] = lambda ws=ws, s=s, t=t: pyastar2d.astar_path(
                ws, s, t, allow_diagonal=True)
        masks = edge_masks(sg, 32) if (has_tcod and n <= 512) or n <= 256 else None
        if has_tcod and n <= 512:
            t0 = time.perf_counter()
            tsearch = _tcod_search(sg, masks)
            reference[f"tcod_snake{n}_32_build"] = round((time.perf_counter() - t0) * 1e3, 4)
            fns[f"tcod_snake{n}_32"] = lambda tsearch=tsearch, s=s, t=t: tsearch(s, t)
        if n <= 256:
            from scipy.sparse.csgraph import dijkstra

            t0 = time.perf_counter()
            graph = _scipy_graph(sg, masks)
            reference[f"scipy_dijkstra_snake{n}_32_build"] = round(
                (time.perf_counter() - t0) * 1e3, 4)
            fns[f"scipy_dijkstra_snake{n}_32_query"] = lambda graph=graph, i=s[0] * n + s[1]: dijkstra(
                graph, directed=True, indices=i)
        med = _medians_ms(fns, reps)
        for k in (8, 16, 32):
            astar[f"snake{n}_{k}"] = med[f"snake{n}_{k}"]
            r = planner.plan(sg, s, t, neighbours=k)
            snake[f"snake{n}_{k}"] = {"cost": round(r.cost, 6) if r.found else None,
                                      "expanded": r.expanded}
        for key in fns:
            if not key.startswith("snake"):
                reference[key] = med[key]
        if pyastar2d is not None:
            astar[f"snake{n}_32_over_pyastar2d_8"] = round(
                med[f"snake{n}_32"] / med[f"pyastar2d_snake{n}_8"], 3)
            peers["pyastar2d_8"] = _path_cost(fns[f"pyastar2d_snake{n}_8"](), s, t)
        if f"tcod_snake{n}_32" in fns:
            astar[f"snake{n}_32_over_tcod_32"] = round(
                med[f"snake{n}_32"] / med[f"tcod_snake{n}_32"], 3)
            peers["tcod_32"] = _path_cost(fns[f"tcod_snake{n}_32"](), s, t)
        if f"scipy_dijkstra_snake{n}_32_query" in fns:
            dist = fns[f"scipy_dijkstra_snake{n}_32_query"]()
            d = float(dist[t[0] * n + t[1]])
            peers["scipy_dijkstra_32"] = round(d, 6) if np.isfinite(d) else None
        snake[f"snake{n}_peers"] = peers
        snake[f"snake{n}_grid"] = {
            "occupancy": f"snake_grid({n}): 15 % random (seed 0) + 7 walls, "
                         f"{int((~sg).sum())} free cells",
            "start": list(s), "goal": list(t),
            "rule": "ours, tcod and scipy: every cell an edge touches is free; pyastar2d: "
                    "8 neighbours, corners cut, unit diagonal cost"}
    return snake


def tracking_update_ms(repeat: int = 200, seed: int = 0) -> float:
    """Median wall time [ms] of one :meth:`ObstacleTracker.update`: 360 beams of the
    simulated LIDAR in the mclab basin, three moving boxes in view, the a-priori map as the
    static mask.  The scans are made first; only the tracker is timed."""
    from console.config import LidarConfig
    from console.gnc.tracking import ObstacleTracker
    from sim.lidar import Lidar
    from console.missions.maps import mclab
    from console.missions.obstacles import Obstacle, ObstacleWorld

    grid = mclab()
    world = ObstacleWorld([
        Obstacle.box((8.0, 1.5), (0.5, 0.5), velocity=(0.3, 0.1)),
        Obstacle.box((12.0, 4.5), (0.6, 0.4), velocity=(-0.2, -0.1)),
        Obstacle.circle((10.0, 5.0), 0.3, velocity=(0.0, -0.25)),
    ])
    lidar = Lidar(LidarConfig(), static=grid, world=world)
    rng = np.random.default_rng(seed)
    scans = []
    for k in range(repeat + 20):
        tk = 0.1 * k
        pose = np.array([9.0 + 0.1 * tk, 3.2, 0.05 * tk])
        scans.append((tk, lidar.points(pose, lidar.scan(pose, tk, rng)), pose[:2].copy()))
    tr = ObstacleTracker()
    times = []
    for k, (tk, pts, s) in enumerate(scans):
        t0 = time.perf_counter()
        tr.update(tk, pts, s, grid)
        if k >= 20:  # after the tracks are confirmed and the static mask is cached
            times.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(times)), 4)


def run_bench(quick: bool = False, progress: bool = False) -> dict[str, Any]:
    from console.config import Config
    from console.gnc import planner
    from console.gnc.stack import blocked_mask
    from sim.lidar import Lidar
    from console.missions.maps import mclab
    from console.missions.scenario import load_scenario

    def say(msg: str) -> None:
        if progress:
            print(f"bench: {msg}", file=sys.stderr, flush=True)

    rep = 3 if quick else 15
    out: dict[str, Any] = {}
    cfg = Config()
    planner.warmup()

    # ------------------------------------------------------------------ A*
    say("A* on the mclab map and a 2048 x 2048 random grid")
    grid = mclab()
    blocked = blocked_mask(grid, cfg)
    s = tuple(int(v) for v in grid.world_to_cell(np.array([1.0, 0.6])))
    g = tuple(int(v) for v in grid.world_to_cell(np.array([23.5, 5.8])))
    rnd = random_grid(2048, 0.15, 0)
    astar = {
        "mclab_32": _median_ms(lambda: planner.plan(blocked, s, g, neighbours=32), rep),
        "mclab_16": _median_ms(lambda: planner.plan(blocked, s, g, neighbours=16), rep),
        "mclab_8": _median_ms(lambda: planner.plan(blocked, s, g, neighbours=8), rep),
        "random2048_32": _median_ms(lambda: planner.plan(rnd, (0, 0), (2047, 2047), neighbours=32),
                                    max(1, rep // 5)),
        "random2048_8": _median_ms(lambda: planner.plan(rnd, (0, 0), (2047, 2047), neighbours=8),
                                   max(1, rep // 5)),
    }
    out["astar_ms"] = astar
    reference: dict[str, Any] = {}
    try:  # the C++ reference the issue names, timed side by side when installed
        import pyastar2d  # type: ignore[import-not-found]

        wm = np.where(blocked, np.inf, 1.0).astype(np.float32)
        wr = np.where(rnd, np.inf, 1.0).astype(np.float32)
        reference["pyastar2d_mclab_8"] = _median_ms(
            lambda: pyastar2d.astar_path(wm, s, g, allow_diagonal=True), rep)
        reference["pyastar2d_random2048_8"] = _median_ms(
            lambda: pyastar2d.astar_path(wr, (0, 0), (2047, 2047), allow_diagonal=True), max(1, rep // 5))
    except ImportError:
        pyastar2d = None
        reference["pyastar2d"] = "not installed (pip install pyastar2d to time it side by side)"

    # Issue 24: the peer grid, snake_grid() at 256² and 2048², every planner on the same
    # occupancy, start and goal, round-robin (astar_peer_grid).
    snake = astar_peer_grid(((256, rep * 2), (2048, max(1, rep // 5))), astar, reference, say)
    out["astar_snake"] = snake
    out["reference_ms"] = reference

    # ------------------------------------------------------------------ LIDAR
    say("LIDAR scan")
    sc = load_scenario("known-static")
    from console.missions.obstacles import ObstacleWorld

    lidar = Lidar(cfg.lidar, sc.truth_map, ObstacleWorld([o for o in sc.obstacles if not o.virtual]))
    rng = np.random.default_rng(0)
    pose = np.array([4.0, 3.0, 0.3])
    out["lidar_scan_ms"] = _median_ms(lambda: lidar.scan(pose, 0.0, rng), rep * 20, warmup=3)

    # ------------------------------------------------------------------ DW and map processing
    say("Dynamic Window and map processing")
    from console.gnc.dwa import DynamicWindow
    from console.gnc.mapping import WorldModel

    wm = WorldModel(sc.prior_map, cfg)
    pose = np.array([4.4, 3.0, 0.0])  # in front of known-static's first box
    scan = lidar.scan(pose, 0.0, None)
    out["map_update_ms"] = _median_ms(
        lambda: (wm.insert_scan(pose, scan, 0.0), wm.local_blocked(pose[:2])), rep * 10, warmup=2)
    dw = DynamicWindow(cfg.dw, cfg.vessel.hull_radius_m)
    occ = wm.occupied()
    blocked = wm.local_blocked(pose[:2])
    v0 = np.array([0.15, 0.02])
    tgt = np.array([6.0, 0.8])

    def dw_step():
        return dw.evaluate(position=pose[:2], velocity=v0, target=tgt, desired_speed=cfg.los.speed_mps,
                           obstacles=occ, blocked=blocked, resolution=sc.prior_map.resolution,
                           origin=sc.prior_map.origin)

    out["dwa_step_ms"] = _median_ms(dw_step, rep * 20, warmup=3)
    out["dwa_candidates"] = dw_step().n_candidates

    # ------------------------------------------------------------------ tracking, SLAM
    say("obstacle tracker (360 beams, 3 moving boxes)")
    out["tracking_update_ms"] = tracking_update_ms()
    say("SLAM update (360 beams, mclab, scans from the simulated LIDAR)")
    from console.apps import slam_offline

    out["slam_update_ms"] = slam_offline.bench_update_ms()

    # ------------------------------------------------------------------ full stack
    from console.apps.runner import run_scenario

    say("full stack, headless thesis-7.6-virtual run (map processing + DW + LOS + re-plan)")
    r = run_scenario(load_scenario("thesis-7.6-virtual", profile="default"), seed=0).report
    out["guidance_tick_ms"] = {"p50": r["loop_ms"]["p50"], "p99": r["loop_ms"]["p99"],
                               "scenario": "thesis-7.6-virtual"}
    out["guidance_parts_p50_ms"] = {k: v["p50"] for k, v in r["tick_parts_ms"].items()}
    say("full stack, headless open-water run")
    w_unrec = time.perf_counter()
    r = run_scenario(load_scenario("open-water"), seed=0).report
    w_unrec = time.perf_counter() - w_unrec
    out["sim_realtime_factor"] = r["realtime_factor"]
    say("full stack, headless three-vessels run (3 tracked vessels, COLREGS)")
    r3 = run_scenario(load_scenario("three-vessels"), seed=0).report
    out["sim_realtime_factor_3_tracks"] = r3["realtime_factor"]
    out["guidance_tick_ms_3_tracks"] = {"p50": r3["loop_ms"]["p50"], "p99": r3["loop_ms"]["p99"],
                                        "scenario": "three-vessels"}
    say("the same run recorded to MCAP (--record), side by side")
    import tempfile
    from pathlib import Path

    import os
    import resource

    from console.recording.writer import Recorder

    def _recorded(writer: str | None, d: str) -> tuple[dict, float, float, float, int]:
        """One open-water run (recorded by ``writer``, None: not recorded): report, wall,
        this process's CPU, the writer process's CPU [s], file size."""
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        c0, w0 = time.process_time(), time.perf_counter()
        old = Recorder.writer
        Recorder.writer = writer or old
        try:
            rep = run_scenario(load_scenario("open-water"), seed=0,
                               record=None if writer is None else Path(d) / f"{writer}.mcap").report
        finally:
            Recorder.writer = old
        w, c = time.perf_counter() - w0, time.process_time() - c0
        k = resource.getrusage(resource.RUSAGE_CHILDREN)
        kc = (k.ru_utime + k.ru_stime) - (kids.ru_utime + kids.ru_stime)
        size = (Path(d) / f"{writer}.mcap").stat().st_size if writer else 0
        return rep, w, c, kc, size

    with tempfile.TemporaryDirectory() as d:
        # the default writer as before; then a pair that also counts CPU: unrecorded, and the
        # other writer (thread / process, console/recording/procwriter.py; issue 24 item 2)
        default = os.environ.get("USV_RECORDER_WRITER") or Recorder.writer
        choice, why = default, ""
        if default == "auto":  # what the recorder would pick now (writer.auto_writer)
            from console.recording.writer import auto_writer

            default, why = auto_writer()
        other = "process" if default == "thread" else "thread"
        rr, w_rec, c_rec, k_rec, size = _recorded(default, d)
        r0, w0, c0, _k0, _ = _recorded(None, d)
        rt, w_thr, c_thr, k_thr, _ = _recorded(other, d)
    # the whole call each way: the recorded one includes the writer draining its queue and
    # closing the file (the report's wall_s stops with the loop, before that)
    out["recording"] = {
        "scenario": "open-water", "wall_s": rr["wall_s"], "unrecorded_wall_s": r["wall_s"],
        "call_s": round(w_rec, 3), "unrecorded_call_s": round(w_unrec, 3),
        "overhead_pct": round(100.0 * (w_rec / w_unrec - 1.0), 1) if w_unrec > 0 else None,
        # the call's time outside the loop against the unrecorded call's (the session's
        # set-up cancels): the recorder's start and close (issue 24 item 2, session 14)
        "start_close_s": round((w_rec - rr["wall_s"]) - (w_unrec - r["wall_s"]), 3),
        "loop_overhead_pct": round(100.0 * (rr["wall_s"] / r["wall_s"] - 1.0), 1) if r["wall_s"] else None,
        "guidance_p50_ms": rr["loop_ms"]["p50"], "unrecorded_guidance_p50_ms": r["loop_ms"]["p50"],
        "guidance_p99_ms": rr["loop_ms"]["p99"], "unrecorded_guidance_p99_ms": r["loop_ms"]["p99"],
        "messages": int(sum(rr["record"]["messages"].values())), "dropped": rr["record"]["dropped"],
        "bytes": int(size), "writer": default, "writer_choice": choice, "writer_why": why,
        # this process's CPU against an unrecorded run right after it; a writer process's
        # own CPU apart; the other writer of the same run for comparison
        "cpu_overhead_pct": round(100.0 * (c_rec / c0 - 1.0), 1) if c0 > 0 else None,
        "writer_process_cpu_s": round(k_rec, 3),
        "pair_unrecorded": {"call_s": round(w0, 3), "cpu_s": round(c0, 3)},
        "other": {"writer": other, "call_s": round(w_thr, 3), "cpu_s": round(c_thr, 3),
                  "writer_process_cpu_s": round(k_thr, 3),
                  "overhead_pct": round(100.0 * (w_thr / w0 - 1.0), 1) if w0 > 0 else None,
                  "cpu_overhead_pct": round(100.0 * (c_thr / c0 - 1.0), 1) if c0 > 0 else None,
                  "dropped": rt["record"]["dropped"]}}
    if not quick:
        # the whole console in real time, over HTTP (issue 24: goal <= 100 ms)
        from console.apps import bench_reaction

        say("reaction: virtual obstacle through the API -> changed velocity_cmd in /api/state")
        out["reaction_ms"] = bench_reaction.run(tries=5, say=say)
    out["machine"] = machine()
    return out
