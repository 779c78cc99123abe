"""``usv-console bench --scaling``: how the hot paths grow (issue 24 item 4).

Three axes of growth, each swept with everything else held at the built-in figures:

* **map size** (256² … 4096² cells): the ``three-vessels`` run (three tracked vessels,
  COLREGS, the safety layer) with its basin embedded in the corner of an n × n grid at
  0.1 m, the rest unexplored (-1) as a survey of a bigger area would leave it.  The run,
  the route and the traffic are the same at every size; only the arrays grow.  At each size:
  the guidance tick (p50 / p99 and its parts, :data:`TICK_PARTS`), the simulator's share of
  every control tick (``SimBackend.read`` + ``command``), the session's set-up, A* on
  :func:`console.apps.bench.snake_grid` (corner to corner, 32 neighbours, the planner's
  default) and the Hector scan matcher (:class:`console.gnc.slam.HectorSLAM`) per scan on an
  n × n finest level fed the same scans;
* **tracks** (0 … 20 moving vessels): the own vessel crosses the ``empty`` map as in
  ``sim/encounter_gen.py`` (10 m east from (7, 3.2)) between two lanes of circular vessels on
  constant velocities, 1.6 – 3 m to either side of its track, in LIDAR range all run long;
* **DW candidates** (87 … ~2000, Nav2 DWB's scale): ``dw.accel_steps`` from 11 (the thesis'
  grid) to 52; :meth:`DynamicWindow.evaluate` alone on the ``bench`` situation (with and
  without three movers) and the whole tick with three tracks.  The config bounds
  ``accel_steps`` at 41 (1257 grid candidates); above that the bench sets the field on the
  frozen table directly (a measurement, never a configuration anyone can load).

Every figure is a median (or p99) of the measuring thread's CPU time (:data:`CLOCK`) on
the machine at hand, printed with its ratio to the axis's smallest point; nothing here
asserts a time.  The plot (matplotlib, the
``report`` extra) has one log-log panel per axis (the tracks panel is linear below one
track so that 0 shows).

Kept out of ``console/gnc``: this is an app that times the pure parts from outside.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

FULL = {"maps": (256, 512, 1024, 2048, 4096), "tracks": (0, 1, 2, 3, 5, 10, 15, 20),
        "dw_steps": (11, 15, 21, 31, 41, 52), "run_s": 40.0, "slam_scans": 120,
        "dw_repeat": 60, "astar_repeat": 3}
QUICK = {"maps": (256, 512, 1024), "tracks": (0, 3, 8), "dw_steps": (11, 21, 31),
         "run_s": 4.0, "slam_scans": 25, "dw_repeat": 5, "astar_repeat": 1}

CLOCK = time.thread_time
"""Every figure is CPU time of the measuring thread (the loop runs in it): on a machine
shared with other work, wall time also counts the waits for a core, so a sweep of minutes
would mix the load of the moment into its ratios.  The code timed is single-threaded and
does no I/O, so on an idle machine wall time is close to it.  ``bench`` itself reports wall
time."""
STARTUP_S = 1.0
"""The first second of a run (5 guidance ticks) is start-up: the first scan builds caches
over the whole map.  ``steady`` figures are over the ticks after it."""
GUIDANCE_PERIOD_S = 0.2
"""``loop.guidance_period_s``: a tick longer than this cannot keep up in real time."""
TICK_P99_GOAL_MS = 5.0
"""Issue 24's goal for the tick's p99 with three tracks, COLREGS and the safety layer."""
SLAM_RES_M = 200.0 / 4096
"""Finest SLAM cell at every map size (the config caps ``slam.size_m`` at 200 m, so 4096
cells need 4.88 cm; the default is 5 cm)."""


def _say(progress: bool, msg: str) -> None:
    if progress:
        print(f"bench --scaling: {msg}", file=sys.stderr, flush=True)


def _median(xs: list[float]) -> float:
    return round(float(np.median(xs)), 4) if xs else 0.0


def _p99(xs: list[float]) -> float:
    return round(float(np.percentile(xs, 99)), 4) if xs else 0.0


# ---------------------------------------------------------------------- scenarios
def embedded_grid(base, n: int):
    """``base`` (an OccupancyGrid) in the low corner of an n × n grid with the same origin
    and resolution, the rest unknown (-1)."""
    from console.gnc.grid import UNKNOWN, OccupancyGrid

    bx, by = base.shape
    if n < max(bx, by):
        raise ValueError(f"map size {n} is smaller than the base map {bx} x {by}")
    data = np.full((n, n), UNKNOWN, dtype=np.int8)
    data[:bx, :by] = base.data
    return OccupancyGrid(data, base.resolution, base.origin)


def map_scenario(n: int, seconds: float):
    """``three-vessels`` with its map embedded in an n × n grid, cut at ``seconds``."""
    from console.missions.scenario import load_scenario

    sc = load_scenario("three-vessels")
    truth = embedded_grid(sc.truth_map, n)
    prior = embedded_grid(sc.prior_map, n)
    return dataclasses.replace(sc, name=f"three-vessels-{n}", truth_map=truth, prior_map=prior,
                               time_limit_s=float(seconds))


def traffic_obstacles(k: int) -> list[dict[str, Any]]:
    """``k`` circular vessels in two lanes either side of the own track y = 3.2 (1.6, 2.3 and
    3 m off it), spread along x = 7 … 15 (where the vessel is during a 40 s run), half of them
    eastbound, half westbound, at 0.06 – 0.12 m/s: in LIDAR range (6 m) for most of the run
    unless a nearer one hides them, none on the own track."""
    out = []
    for i in range(k):
        side = 1.0 if i % 2 == 0 else -1.0
        lane = (i // 2) % 3
        y = 3.2 + side * (1.6 + 0.7 * lane)
        x = 7.0 + (i * 2.3) % 8.0
        vx = (0.06 + 0.02 * (i % 4)) * (1.0 if (i // 2) % 2 == 0 else -1.0)
        out.append({"name": f"vessel{i}", "kind": "circle", "center": [round(x, 3), round(y, 3)],
                    "radius": 0.25, "velocity": [round(vx, 3), 0.0]})
    return out


def traffic_scenario(k: int, seconds: float):
    from console.missions.scenario import scenario_from_dict

    return scenario_from_dict({
        "name": f"traffic-{k}", "description": f"{k} vessels in two lanes (bench --scaling)",
        "time_limit_s": float(seconds), "map": {"builtin": "empty", "known": True},
        "start": {"pose": [7.0, 3.2, 0.0]}, "goal": {"position": [17.0, 3.2]},
        "obstacles": traffic_obstacles(k)}, source="<bench --scaling>")


def dw_config(steps: int):
    """The default DWConfig with ``accel_steps = steps``; past the config's bound (41) the
    field is set on the frozen table directly (a measurement only)."""
    from console.config import DWConfig

    c = DWConfig()
    if steps <= 41:
        return dataclasses.replace(c, accel_steps=int(steps))
    object.__setattr__(c, "accel_steps", int(steps))
    return c


# ---------------------------------------------------------------------- full stack
class _Parts:
    """Exclusive :data:`CLOCK` time of wrapped callables: a wrapped call nested in another
    is taken out of the outer one's figure, so the parts add up to the time inside them."""

    def __init__(self) -> None:
        self.acc: dict[str, float] = {}
        self._open: list[float] = []

    def wrap(self, name: str, fn: Callable) -> Callable:
        self.acc.setdefault(name, 0.0)

        def wrapped(*a, **k):
            c0 = CLOCK()
            self._open.append(0.0)
            try:
                return fn(*a, **k)
            finally:
                inner = self._open.pop()
                dt = CLOCK() - c0
                self.acc[name] += dt - inner
                if self._open:
                    self._open[-1] += dt
        return wrapped


TICK_PARTS = ("tracker", "scans", "projection", "inflation", "plan", "dw", "other")
"""The guidance tick's parts (exclusive): ``tracker`` the obstacle tracker's update,
``scans`` the rest of the scan processing (map insertion, virtual returns), ``projection``
the movers' projected areas, ``inflation`` the local inflation for the DW, ``plan`` A*
(re-)planning, ``dw`` the Dynamic Window command (COLREGS rules included), ``other`` the
rest (LOS, re-plan checks, the known-map update, bookkeeping)."""


def stack_run(sc, config=None) -> dict[str, Any]:
    """One headless run of ``sc`` to its time limit (or goal / collision), timed per part on
    :data:`CLOCK`.

    ``tick_ms``: the guidance tick, over all ticks, for the first :data:`STARTUP_S`
    (``startup_max``: the first scan builds the tracker's static mask over the whole map)
    and after it (``steady_p50``, ``steady_p99``); ``parts_p50_ms`` / ``parts_mean_ms``: its
    :data:`TICK_PARTS` over the steady ticks; ``sim_ms_per_control_tick``: time inside
    ``SimBackend.read`` and ``command`` (physics, LIDAR, mocap, clearance) per 50 Hz tick;
    ``realtime_factor``: simulated seconds per second of the loop; ``setup_s``: building the
    session (the simulator, the stack and the first A*); ``tracks``: confirmed moving tracks
    per guidance tick."""
    from console.apps.runner import virtual_source
    from console.clocks import SimClock
    from console.gnc.stack import Mode
    from console.runtime.session import Session, warm_up
    from sim.backend import SimBackend

    cfg = config if config is not None else sc.config
    warm_up(sc, cfg)  # numba kernels compiled / loaded before anything is timed
    built: dict[str, float] = {}

    def make(s, c, clock):
        t0 = CLOCK()
        be = SimBackend(s, c, clock, seed=0)
        built["sim_setup_s"] = CLOCK() - t0
        return be

    t0 = CLOCK()
    ses = Session.build(sc, backend=make, clock=SimClock(), config=cfg,
                        virtual_source=virtual_source(sc))
    setup = CLOCK() - t0
    be, stack, loop = ses.backend, ses.stack, ses.loop
    pr = _Parts()
    # instance attributes shadow the methods: the loop and the stack call these wrappers
    be.read = pr.wrap("sim", be.read)  # type: ignore[method-assign]
    be.command = pr.wrap("sim", be.command)  # type: ignore[method-assign]
    stack.tracker.update = pr.wrap("tracker", stack.tracker.update)  # type: ignore[method-assign]
    stack._process_scans = pr.wrap("scans", stack._process_scans)  # type: ignore[method-assign]
    stack.world.set_projected = pr.wrap("projection", stack.world.set_projected)  # type: ignore[method-assign]
    stack.world.local_blocked = pr.wrap("inflation", stack.world.local_blocked)  # type: ignore[method-assign]
    stack._plan = pr.wrap("plan", stack._plan)  # type: ignore[method-assign]
    stack._dw_command = pr.wrap("dw", stack._dw_command)  # type: ignore[method-assign]
    tick = stack.guidance_tick
    per_tick: list[dict[str, float]] = []
    ticks_t: list[float] = []

    def timed_tick(t: float):
        before = dict(pr.acc)
        c0 = CLOCK()
        out = tick(t)
        dt = CLOCK() - c0
        d = {k: 1e3 * (pr.acc[k] - before[k]) for k in TICK_PARTS if k in pr.acc}
        d["other"] = 1e3 * dt - sum(d.values())
        d["tick"] = 1e3 * dt
        per_tick.append(d)
        ticks_t.append(t)
        return out

    stack.guidance_tick = timed_tick  # type: ignore[method-assign]
    tracks: list[int] = []

    def on_guidance(t: float, lp) -> None:
        tracks.append(len(stack.movers(t)))

    c0 = CLOCK()
    stats = loop.run(sc.time_limit_s, on_guidance=on_guidance,
                     should_stop=lambda t: be.collided or stack.mode == Mode.REACHED)
    loop_s = CLOCK() - c0
    g = [d["tick"] for d in per_tick]
    start = [d["tick"] for d, t in zip(per_tick, ticks_t, strict=True) if t < STARTUP_S]
    steady = [d for d, t in zip(per_tick, ticks_t, strict=True) if t >= STARTUP_S]
    sg = [d["tick"] for d in steady]
    ctl = max(1, stats.control_ticks)
    return {
        "tick_ms": {"p50": _median(g), "p99": _p99(g), "max": round(max(g), 4) if g else 0.0,
                    "startup_max": round(max(start), 4) if start else 0.0,
                    "steady_p50": _median(sg), "steady_p99": _p99(sg)},
        "parts_p50_ms": {k: _median([d[k] for d in steady]) for k in TICK_PARTS},
        "parts_mean_ms": {k: round(float(np.mean([d[k] for d in steady])), 4) if steady else 0.0
                          for k in TICK_PARTS},
        "sim_ms_per_control_tick": round(1e3 * pr.acc["sim"] / ctl, 4),
        "gnc_ms_per_control_tick": round(1e3 * (loop_s - pr.acc["sim"]) / ctl, 4),
        "realtime_factor": round(be.t / loop_s, 2) if loop_s > 0 else None,
        "setup_s": round(setup, 4), "sim_setup_s": round(built.get("sim_setup_s", 0.0), 4),
        "sim_time_s": round(be.t, 3), "guidance_ticks": stats.guidance_ticks,
        "tracks_mean": round(float(np.mean(tracks)), 2) if tracks else 0.0,
        "tracks_max": int(max(tracks)) if tracks else 0,
        "outcome": "collided" if be.collided else stack.mode.value,
        "final_xy": [round(float(be.state.eta[0]), 3), round(float(be.state.eta[1]), 3)],
    }


# ---------------------------------------------------------------------- A*, SLAM, DW alone
def astar_at(n: int, repeat: int) -> dict[str, Any]:
    """A* (32 neighbours) corner to corner on :func:`snake_grid` (n): median ms, nodes
    expanded, cost."""
    from console.apps.bench import snake_grid
    from console.gnc import planner

    planner.warmup()
    g = snake_grid(n)
    ts, r = [], None
    for _ in range(max(1, repeat)):
        t0 = CLOCK()
        r = planner.plan(g, (0, 0), (n - 1, n - 1), neighbours=32)
        ts.append((CLOCK() - t0) * 1e3)
    assert r is not None
    return {"ms": _median(ts), "expanded": int(r.expanded), "cost": round(float(r.cost), 4),
            "found": bool(r.found)}


def slam_room():
    """An 8 m × 6 m walled room with three pillars at 5 cm: the scene of the SLAM scans
    (it fits the smallest SLAM map, 12.5 m, with the vessel anywhere in the middle)."""
    from console.gnc.grid import OccupancyGrid

    res = 0.05
    data = np.zeros((200, 160), dtype=np.int8)  # x -1 .. 9, y -1 .. 7
    ox, oy = -1.0, -1.0

    def cell(x: float, y: float) -> tuple[int, int]:
        return int((x - ox) / res), int((y - oy) / res)

    i0, j0 = cell(0.0, 0.0)
    i1, j1 = cell(8.0, 6.0)
    data[i0:i1 + 1, j0] = data[i0:i1 + 1, j1] = 100
    data[i0, j0:j1 + 1] = data[i1, j0:j1 + 1] = 100
    for x, y, w, h in ((2.0, 1.0, 0.4, 0.4), (5.5, 4.2, 0.6, 0.3), (6.5, 1.5, 0.3, 0.8)):
        a, b = cell(x, y)
        c, d = cell(x + w, y + h)
        data[a:c, b:d] = 100
    return OccupancyGrid(data, res, (ox, oy))


def slam_scans(count: int, seed: int = 0):
    """``count`` simulated 360-beam scans along a slow pass through :func:`slam_room` (2 cm per
    scan, heading swaying), with the true poses."""
    from console.config import LidarConfig
    from sim.lidar import Lidar

    lid = Lidar(LidarConfig(), static=slam_room())
    lid.warmup()
    rng = np.random.default_rng(seed)
    k = np.arange(count + 10)
    truth = np.column_stack([3.0 + 0.02 * k, 3.0 + 0.3 * np.sin(0.01 * k), 0.3 * np.sin(0.02 * k)])
    return truth, [lid.read(p, 0.1 * i, rng) for i, p in enumerate(truth)]


def slam_at(n: int, truth: np.ndarray, scans: list) -> dict[str, Any]:
    """Hector SLAM with an n × n finest level (:data:`SLAM_RES_M`) over ``scans``: per-scan
    median / p99 [ms] after 10 scans, the construction [ms], the map's bytes."""
    from console.config import SlamConfig
    from console.gnc.slam import HectorSLAM, warmup

    warmup()
    cfg = dataclasses.replace(SlamConfig(), resolution_m=SLAM_RES_M, size_m=n * SLAM_RES_M)
    t0 = CLOCK()
    slam = HectorSLAM(cfg, initial_pose=truth[0])
    init_ms = (CLOCK() - t0) * 1e3
    angles = scans[0].angles()
    ts = []
    for i, scan in enumerate(scans):
        t1 = CLOCK()
        slam.update(angles, scan.ranges, 0.1 * i)
        if i >= 10:
            ts.append((CLOCK() - t1) * 1e3)
    err = float(np.hypot(*(slam.pose[:2] - truth[len(scans) - 1][:2])))
    return {"p50_ms": _median(ts), "p99_ms": _p99(ts), "init_ms": round(init_ms, 3),
            "cells": int(slam.level_logodds(0).size), "final_error_m": round(err, 4)}


def dw_alone(steps: int, repeat: int) -> dict[str, Any]:
    """:meth:`DynamicWindow.evaluate` in the ``bench`` situation (known-static, in front of its
    first box), without and with three movers: median ms and the candidates evaluated."""
    from console.config import Config
    from console.gnc.dwa import DynamicWindow
    from console.gnc.mapping import WorldModel
    from console.missions.obstacles import ObstacleWorld
    from console.missions.scenario import load_scenario
    from sim.lidar import Lidar

    cfg = Config()
    sc = load_scenario("known-static")
    lidar = Lidar(cfg.lidar, sc.truth_map,
                  ObstacleWorld([o for o in sc.obstacles if not o.virtual]))
    wm = WorldModel(sc.prior_map, cfg)
    pose = np.array([4.4, 3.0, 0.0])
    wm.insert_scan(pose, lidar.scan(pose, 0.0, None), 0.0)
    dw = DynamicWindow(dw_config(steps), cfg.vessel.hull_radius_m)
    occ, blocked = wm.occupied(), wm.local_blocked(pose[:2])
    movers = np.array([[6.0, 1.5, -0.1, 0.05, 0.3], [7.5, 4.5, -0.15, 0.0, 0.25],
                       [3.0, 5.0, 0.1, -0.05, 0.3]])
    res, org = sc.prior_map.resolution, sc.prior_map.origin

    def step(mv):
        return dw.evaluate(position=pose[:2], velocity=np.array([0.15, 0.02]),
                           target=np.array([6.0, 0.8]), desired_speed=cfg.los.speed_mps,
                           obstacles=occ, blocked=blocked, resolution=res, origin=org, movers=mv)

    out: dict[str, Any] = {"candidates": int(step(None).n_candidates)}
    for key, mv in (("ms", None), ("ms_3_movers", movers)):
        step(mv)
        ts = []
        for _ in range(max(1, repeat)):
            t0 = CLOCK()
            step(mv)
            ts.append((CLOCK() - t0) * 1e3)
        out[key] = _median(ts)
    return out


# ---------------------------------------------------------------------- the sweep
def run_scaling(quick: bool = False, progress: bool = True) -> dict[str, Any]:
    """The three sweeps; see the module docstring.  Returns the JSON-able figures."""
    import os

    from console.apps.bench import machine
    from console.config import Config

    p = QUICK if quick else FULL
    w0 = time.perf_counter()
    c0 = CLOCK()
    load0 = os.getloadavg()
    out: dict[str, Any] = {"quick": bool(quick), "run_s": p["run_s"]}

    rows = []
    truth, scans = slam_scans(p["slam_scans"])
    for n in p["maps"]:
        _say(progress, f"map {n} x {n}: full stack (three-vessels, {p['run_s']:g} s simulated)")
        row: dict[str, Any] = {"n": n, "cells": n * n}
        row["stack"] = stack_run(map_scenario(n, p["run_s"]))
        _say(progress, f"map {n} x {n}: tick p50 {row['stack']['tick_ms']['p50']:.2f} ms, "
             f"p99 {row['stack']['tick_ms']['p99']:.2f} ms; A* on the snake grid")
        row["astar"] = astar_at(n, p["astar_repeat"] if n <= 1024 else 1)
        _say(progress, f"map {n} x {n}: A* {row['astar']['ms']:.1f} ms, "
             f"{row['astar']['expanded']} expanded; SLAM")
        row["slam"] = slam_at(n, truth, scans)
        rows.append(row)
    out["map_size"] = rows

    rows = []
    for k in p["tracks"]:
        _say(progress, f"{k} tracked vessels: full stack ({p['run_s']:g} s simulated)")
        r = stack_run(traffic_scenario(k, p["run_s"]))
        _say(progress, f"{k} tracked vessels: tick p50 {r['tick_ms']['p50']:.2f} ms, "
             f"p99 {r['tick_ms']['p99']:.2f} ms, {r['tracks_mean']:.1f} tracks on average")
        rows.append({"vessels": k, "stack": r})
    out["tracks"] = rows

    rows = []
    base = Config()
    for s in p["dw_steps"]:
        _say(progress, f"DW accel_steps {s}: evaluate alone, then the full stack with 3 vessels")
        row = {"accel_steps": s, "alone": dw_alone(s, p["dw_repeat"])}
        cfg = dataclasses.replace(base, dw=dw_config(s))
        row["stack"] = stack_run(traffic_scenario(3, p["run_s"]), config=cfg)
        row["candidates"] = row["alone"]["candidates"]
        _say(progress, f"DW {row['candidates']} candidates: evaluate {row['alone']['ms']:.2f} ms, "
             f"tick p50 {row['stack']['tick_ms']['p50']:.2f} ms")
        rows.append(row)
    out["dw_candidates"] = rows

    out["thresholds"] = thresholds(out)
    out["wall_s"] = round(time.perf_counter() - w0, 1)
    out["cpu_s"] = round(CLOCK() - c0, 1)
    out["clock"] = "time.thread_time (CPU time of the measuring thread)"
    out["machine"] = {**machine(), "loadavg_start": [round(x, 2) for x in load0],
                      "loadavg_end": [round(x, 2) for x in os.getloadavg()]}
    return out


def _crossing(xs: list[float], ys: list[float], limit: float) -> dict[str, Any]:
    """Where ``ys`` first exceeds ``limit``: the measured point (``first``: already at the
    sweep's smallest), or a log-log extrapolation of the last two points (None when flat or
    falling)."""
    for i, (x, y) in enumerate(zip(xs, ys, strict=True)):
        if y > limit:
            return {"at": x, "measured": True, "first": i == 0}
    if len(xs) < 2 or min(ys[-1], ys[-2], xs[-2]) <= 0 or ys[-1] <= ys[-2]:
        return {"at": None, "measured": False}
    slope = math.log(ys[-1] / ys[-2]) / math.log(xs[-1] / xs[-2])
    # in logs: a nearly flat curve (slope ~1e-3) puts the crossing past any float
    log_ratio = math.log(limit / ys[-1]) / slope
    if log_ratio > math.log(100.0):  # too far out for two points to say anything
        return {"at": None, "measured": False, "slope": round(slope, 3), "beyond": True}
    return {"at": round(xs[-1] * math.exp(log_ratio), 1), "measured": False,
            "slope": round(slope, 3)}


def _series(rows: list[dict[str, Any]], *keys: str) -> list[float]:
    out = []
    for r in rows:
        v: Any = r
        for k in keys:
            v = v[k]
        out.append(float(v))
    return out


def thresholds(res: dict[str, Any]) -> dict[str, Any]:
    """Where real time ends: the map edge (cells) at which the tick exceeds the guidance
    period (steady p50 and p99, the start-up's worst tick) and 5 ms (steady p99), and the
    vessel count and DW candidate count at which the steady p99 exceeds 5 ms."""
    m, tr, dw = res["map_size"], res["tracks"], res["dw_candidates"]
    ns = _series(m, "n")
    period = 1e3 * GUIDANCE_PERIOD_S
    return {
        "map_n_tick_p50_over_period": _crossing(
            ns, _series(m, "stack", "tick_ms", "steady_p50"), period),
        "map_n_tick_p99_over_period": _crossing(
            ns, _series(m, "stack", "tick_ms", "steady_p99"), period),
        "map_n_startup_tick_over_period": _crossing(
            ns, _series(m, "stack", "tick_ms", "startup_max"), period),
        "map_n_tick_p99_over_5ms": _crossing(
            ns, _series(m, "stack", "tick_ms", "steady_p99"), TICK_P99_GOAL_MS),
        "vessels_tick_p99_over_5ms": _crossing(
            _series(tr, "vessels"), _series(tr, "stack", "tick_ms", "steady_p99"),
            TICK_P99_GOAL_MS),
        "dw_candidates_tick_p99_over_5ms": _crossing(
            _series(dw, "candidates"), _series(dw, "stack", "tick_ms", "steady_p99"),
            TICK_P99_GOAL_MS),
    }


# ---------------------------------------------------------------------- output
def _cell(v: float, v0: float, nd: int = 2) -> str:
    """``v`` with its ratio to ``v0`` (the axis's first point)."""
    return f"{v:.{nd}f} ({v / v0:.1f}×)" if v0 > 0 else f"{v:.{nd}f}"


def _parts(s: dict[str, Any]) -> str:
    pp = s["parts_mean_ms"]
    return " / ".join(f"{pp[k]:.2f}" for k in TICK_PARTS)


def table(res: dict[str, Any]) -> str:
    """The figures as three Markdown tables (ratios to each axis's first row in brackets)."""
    lines = []
    m = res["map_size"]
    lines += ["map size (the three-vessels run embedded in n x n cells; A* 32-nbr on the snake "
              "grid; SLAM per scan)", "",
              "| cells | tick p50 [ms] | tick p99 [ms] | start-up worst [ms] "
              "| parts, mean [ms] ¹ "
              "| sim per 50 Hz tick [ms] | realtime × | set-up [s] | A* [ms] | A* expanded "
              "| SLAM per scan [ms] |",
              "| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    s0, a0, l0 = m[0]["stack"], m[0]["astar"], m[0]["slam"]
    for r in m:
        s, a, sl = r["stack"], r["astar"], r["slam"]
        t, t0 = s["tick_ms"], s0["tick_ms"]
        lines.append(
            f"| {r['n']}² | {_cell(t['steady_p50'], t0['steady_p50'])} "
            f"| {_cell(t['steady_p99'], t0['steady_p99'])} "
            f"| {_cell(t['startup_max'], t0['startup_max'], 1)} | {_parts(s)} "
            f"| {_cell(s['sim_ms_per_control_tick'], s0['sim_ms_per_control_tick'], 3)} "
            f"| {s['realtime_factor']} | {s['setup_s']:.2f} "
            f"| {_cell(a['ms'], a0['ms'], 1)} | {_cell(a['expanded'], a0['expanded'], 0)} "
            f"| {_cell(sl['p50_ms'], l0['p50_ms'], 3)} |")
    lines += ["", "tracks (two lanes of vessels beside the own track, the empty 256² map)", "",
              "| vessels | tracks (mean / max) | tick p50 [ms] | tick p99 [ms] "
              "| parts, mean [ms] ¹ | sim per 50 Hz tick [ms] | realtime × |",
              "| ---: | --- | ---: | ---: | --- | ---: | ---: |"]
    t0 = res["tracks"][0]["stack"]
    for r in res["tracks"]:
        s = r["stack"]
        lines.append(
            f"| {r['vessels']} | {s['tracks_mean']:.1f} / {s['tracks_max']} "
            f"| {_cell(s['tick_ms']['steady_p50'], t0['tick_ms']['steady_p50'])} "
            f"| {_cell(s['tick_ms']['steady_p99'], t0['tick_ms']['steady_p99'])} "
            f"| {_parts(s)} "
            f"| {_cell(s['sim_ms_per_control_tick'], t0['sim_ms_per_control_tick'], 3)} "
            f"| {s['realtime_factor']} |")
    lines += ["", "DW candidates (evaluate alone in the bench situation; the tick with 3 "
              "vessels)", "",
              "| accel_steps | candidates | evaluate [ms] | with 3 movers [ms] | tick p50 [ms] "
              "| tick p99 [ms] | DW part mean [ms] | realtime × |",
              "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    d0 = res["dw_candidates"][0]
    for r in res["dw_candidates"]:
        a, s = r["alone"], r["stack"]
        lines.append(
            f"| {r['accel_steps']} | {r['candidates']} | {_cell(a['ms'], d0['alone']['ms'], 3)} "
            f"| {_cell(a['ms_3_movers'], d0['alone']['ms_3_movers'], 3)} "
            f"| {_cell(s['tick_ms']['steady_p50'], d0['stack']['tick_ms']['steady_p50'])} "
            f"| {s['tick_ms']['steady_p99']:.2f} "
            f"| {_cell(s['parts_mean_ms']['dw'], d0['stack']['parts_mean_ms']['dw'])} "
            f"| {s['realtime_factor']} |")
    lines += ["", "¹ " + " / ".join(TICK_PARTS) + " (exclusive; they add up to the mean tick)",
              f"tick p50 / p99: after the first {STARTUP_S:g} s of each run (start-up apart); "
              f"times are {res.get('clock', 'CPU time')}; where real time ends:"]
    for k, v in res["thresholds"].items():
        if v["measured"]:
            how = "measured" + (", already at the sweep's smallest point" if v["first"] else "")
        elif v["at"] is not None:
            how = f"extrapolated from the last two points, log-log slope {v['slope']}"
        elif v.get("beyond"):
            how = f"beyond 100× the sweep (log-log slope {v['slope']} at its end)"
        else:
            how = "not reached and not growing"
        lines.append(f"  {k}: {v['at'] if v['at'] is not None else '–'} ({how})")
    return "\n".join(lines)


def _panel(ax, x: list[float], curves: list[tuple[list[float], str, str]], title: str,
           xlabel: str, ticks: list[str], limit: tuple[float, str]) -> None:
    for ys, lab, st in curves:  # zeros (nothing to do) have no place on a log axis
        ax.plot(x, [v if v > 0 else float("nan") for v in ys], st, label=lab, ms=4)
    ax.axhline(limit[0], color="grey", lw=0.8, ls=":")
    ax.annotate(limit[1], (0.99, limit[0]), xycoords=("axes fraction", "data"), ha="right",
                va="bottom", fontsize=7, color="grey")
    ax.set_yscale("log")
    shown, last = [], None
    for v, lab in zip(reversed(x), reversed(ticks), strict=True):  # no crowded labels
        keep = last is None or v <= 3 or 1.4 * v <= last
        shown.insert(0, lab if keep else "")
        last = v if keep else last
    ax.set_xticks(x, shown)
    ax.minorticks_off()
    ax.set_xlabel(xlabel)
    ax.set_ylabel("CPU time [ms]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="major", lw=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)


def plot(res: dict[str, Any], path: str | Path) -> Path:
    """One log-log panel per axis of growth, written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(13.5, 5.0))
    m, tr, dw = res["map_size"], res["tracks"], res["dw_candidates"]
    axs[0].set_xscale("log")
    _panel(axs[0], _series(m, "cells"), [
        (_series(m, "stack", "tick_ms", "steady_p50"), "guidance tick p50", "o-"),
        (_series(m, "stack", "tick_ms", "steady_p99"), "guidance tick p99", "o--"),
        (_series(m, "stack", "tick_ms", "startup_max"), "worst start-up tick", "o:"),
        (_series(m, "astar", "ms"), "A* snake grid, 32-nbr", "s-"),
        (_series(m, "slam", "p50_ms"), "SLAM per scan p50", "^-"),
        (_series(m, "stack", "sim_ms_per_control_tick"), "simulator per 50 Hz tick", "v-")],
        "map size (three-vessels run)", "map cells", [f"{int(r['n'])}²" for r in m],
        (1e3 * GUIDANCE_PERIOD_S, "0.2 s guidance period"))
    axs[1].set_xscale("symlog", linthresh=1.0)
    _panel(axs[1], _series(tr, "vessels"), [
        (_series(tr, "stack", "tick_ms", "steady_p50"), "guidance tick p50", "o-"),
        (_series(tr, "stack", "tick_ms", "steady_p99"), "guidance tick p99", "o--"),
        (_series(tr, "stack", "parts_mean_ms", "tracker"), "tracker (mean per tick)", "d-"),
        (_series(tr, "stack", "parts_mean_ms", "projection"), "projected areas (mean)", "x-"),
        (_series(tr, "stack", "parts_mean_ms", "dw"), "DW incl. COLREGS (mean)", "s-"),
        (_series(tr, "stack", "sim_ms_per_control_tick"), "simulator per 50 Hz tick", "v-")],
        "tracks (empty 256² map)", "moving vessels (axis linear below 1)",
        [str(int(v)) for v in _series(tr, "vessels")], (TICK_P99_GOAL_MS, "5 ms p99 goal"))
    axs[2].set_xscale("log")
    _panel(axs[2], _series(dw, "candidates"), [
        (_series(dw, "alone", "ms"), "DW evaluate, no movers", "s-"),
        (_series(dw, "alone", "ms_3_movers"), "DW evaluate, 3 movers", "s--"),
        (_series(dw, "stack", "tick_ms", "steady_p50"), "guidance tick p50 (3 vessels)", "o-"),
        (_series(dw, "stack", "tick_ms", "steady_p99"), "guidance tick p99 (3 vessels)", "o--")],
        "DW candidates", "candidates per evaluation",
        [str(int(v)) for v in _series(dw, "candidates")],
        (TICK_P99_GOAL_MS, "5 ms p99 goal"))
    mc = res["machine"]
    fig.suptitle(f"usv-console bench --scaling{' --quick' if res['quick'] else ''}: {mc['cpu']}, "
                 f"{mc['cores']} cores, load {mc['loadavg_start'][0]:.1f} at the start", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def check_out(path: str) -> str | None:
    """The one-line reason ``path`` cannot take the PNG, or None (checked before the sweep)."""
    p = Path(path)
    if p.is_dir():
        return f"--out {path}: is a directory"
    if p.suffix.lower() != ".png":
        return f"--out {path}: must end in .png"
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        return f"--out {path}: directory {parent} does not exist"
    return None


def main(args: Any) -> int:
    """``usv-console bench --scaling [--quick] [--json] [--out FILE.png]``: the table (or the
    JSON with ``--json``) to stdout, progress to stderr, the plot to ``--out``."""
    import json

    from console.errors import CLIError

    out = args.out if args.out is not None else "scaling.png"
    why = check_out(out)
    if why:
        raise CLIError(why)
    try:
        import matplotlib  # noqa: F401 - the plot; checked before minutes of measuring
    except ImportError:
        raise CLIError("bench --scaling draws its plot with matplotlib: pip install "
                       "'usv-console[report]'") from None
    res = run_scaling(quick=args.quick, progress=True)
    res["plot"] = str(plot(res, out))
    _say(True, f"done in {res['wall_s']:.0f} s; plot written to {res['plot']}")
    print(json.dumps(res) if args.json else table(res))
    return 0
