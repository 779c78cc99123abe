"""``usv-console survey``: the map-generation phase in the simulator (thesis App. C, 5.1.3;
issue 20 item 3).

The vessel starts in a basin it knows nothing of (every cell unknown), runs the in-loop
Hector SLAM on its LIDAR with motion capture as the motion guess, and explores by itself:
it goes to the nearest reachable frontier (:mod:`console.gnc.explore`) with the ordinary
planner, LOS and Dynamic Window, and stops when no reachable frontier is left (or at the
time limit). Motion-capture poses are logged beside the SLAM poses; at the end the
alignment of thesis 5.1.3 (mocap → SLAM/map frame) is computed from them.

Products (``--out PREFIX``): ``PREFIX.yaml/.pgm`` — the SLAM map on the scenario's grid,
the map a later mission loads as its a-priori map (``[map] file = "PREFIX.yaml"``);
``PREFIX.mocap.toml`` — the ``[hardware] mocap_to_world`` transform for ``--config``;
``PREFIX.png`` — map, track and coverage over time (with matplotlib); and the JSON report
(``--report``): coverage over time, time to 95 % coverage, the map against the simulator's
true map (cells wrong, wall cells matched within one cell, wall offset), the alignment.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy import ndimage

from console.gnc.grid import OccupancyGrid
from console.missions.survey import (  # noqa: F401 - the survey's core, re-exported
    COVERAGE_TARGET, SurveyError, SurveyResult, Surveyor, coverage_of, map_quality,
    survey_config, survey_scenario, truth_in_frame, water_mask, write_products)

def run_survey(scenario: Any, *, seed: int = 0, time_limit_s: float | None = None,
               progress: Callable[[float, float], None] | None = None,
               stop_at_coverage: float | None = None) -> SurveyResult:
    """Explore ``scenario``'s basin from its start pose until no reachable frontier is left
    (or ``time_limit_s``; or, with ``stop_at_coverage``, that coverage of the true water)."""
    from console.apps.runner import virtual_source
    from console.runtime.session import Session

    sc = survey_scenario(scenario)
    limit = float(time_limit_s if time_limit_s is not None else scenario.time_limit_s)
    if not (limit > 0 and math.isfinite(limit)):
        raise SurveyError(f"time limit must be > 0 s, got {limit}")
    session = Session.simulated(sc, seed=seed, virtual_source=virtual_source(sc), mission=False)
    backend, stack, loop = session.backend, session.stack, session.loop
    sv = Surveyor(stack, scenario, stop_at_coverage=stop_at_coverage)

    def on_guidance(t: float, lp: Any) -> None:
        sv.observe(lp.last_frame, lp.snapshot, backend.state.eta)
        if progress is not None:
            progress(t, limit)

    def should_stop(t: float) -> bool:
        return bool(backend.collided or sv.done)

    w0 = time.perf_counter()
    stats = loop.run(limit, should_stop=should_stop, on_guidance=on_guidance, drain=sv.tick)
    wall = time.perf_counter() - w0
    t_end = float(backend.t)
    why = sv.st["why"] if sv.done else ("collided" if backend.collided else "time limit")
    outcome = "collided" if backend.collided else ("complete" if sv.done else "time_limit")
    return sv.result(t_end=t_end, outcome=outcome, why=why, extra={
        "seed": int(seed), "collided": bool(backend.collided),
        "min_clearance_m": None if not np.isfinite(backend.min_clearance_m)
        else round(float(backend.min_clearance_m), 4),
        "wall_s": round(wall, 2), "realtime_factor": round(t_end / wall, 1) if wall > 0 else None,
        "distance_m": round(float(backend.distance_m), 2),
        "ticks": {"control": stats.control_ticks, "guidance": stats.guidance_ticks}})


def load_world(path: str, cell_m: float = 0.5) -> OccupancyGrid:
    """A world map file: Moving AI ``.map`` (each character ``cell_m``) or a ROS map YAML."""
    from console.missions.maps import movingai_map

    if str(path).endswith(".map"):
        return movingai_map(path, cell_m)
    return OccupancyGrid.load(path)


def open_start(grid: OccupancyGrid) -> np.ndarray:
    """The most open water cell (largest distance to any non-water cell; ties: nearest
    the grid's centre), heading 0."""
    water = grid.data == 0
    if not water.any():
        raise SurveyError("the map has no water")
    d = ndimage.distance_transform_edt(water)
    best = np.argwhere(d >= d.max() - 1e-9)
    c = (np.array(grid.shape) - 1) / 2.0
    ij = best[int(np.argmin(np.hypot(*(best - c).T)))]
    xy = grid.cell_to_world(ij)
    return np.array([xy[0], xy[1], 0.0])


def with_world(scenario: Any, grid: OccupancyGrid) -> Any:
    """``scenario`` in another world: its true map replaced, the start moved to the most
    open water, its static and moving obstacles dropped (they were placed for its map)."""
    start = open_start(grid)
    return dataclasses.replace(scenario, name=f"{scenario.name}@map", truth_map=grid, prior_map=grid,
                               start=start, waypoints=start[None, :2].copy(), obstacles=(),
                               time_limit_s=max(scenario.time_limit_s, 1200.0))


def with_start(scenario: Any, pose: np.ndarray) -> Any:
    g = scenario.truth_map
    ij = g.world_to_cell(pose[:2])
    if not bool(g.in_bounds(ij)) or g.data[int(ij[0]), int(ij[1])] != 0:
        raise SurveyError(f"--start ({pose[0]:.2f}, {pose[1]:.2f}) is not in open water")
    return dataclasses.replace(scenario, start=pose)


def _pose(text: str) -> np.ndarray:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise SurveyError(f"--start: expected X,Y[,PSI] numbers, got {text!r}") from None
    if len(v) not in (2, 3) or not all(math.isfinite(x) for x in v):
        raise SurveyError(f"--start: expected X,Y[,PSI] finite numbers, got {text!r}")
    return np.array(v + [0.0] * (3 - len(v)))


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "survey", help="explore an unknown basin with SLAM and save the map (thesis App. C)",
        description="Map-generation phase in the simulator: start with every cell unknown, "
        "run the in-loop SLAM, go to the nearest reachable frontier until none is left, "
        "then save the SLAM map and the motion-capture -> map transform.")
    p.add_argument("scenario", nargs="?", default="open-water",
                   help="scenario name or file: its true map, static obstacles and start pose "
                   "are used (its goal is not); default open-water (the MC-lab basin)")
    p.add_argument("--map", default=None, metavar="FILE",
                   help="survey this world instead of the scenario's: a ROS map (.yaml) or a "
                   "Moving AI benchmark map (.map, with --cell-m)")
    p.add_argument("--cell-m", type=float, default=0.5, metavar="M",
                   help="size of one Moving AI map character [m] (default 0.5)")
    p.add_argument("--start", default=None, metavar="X,Y[,PSI]",
                   help="start pose (default: the scenario's; with --map the most open cell)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="simulated seconds (default: the scenario's time limit)")
    p.add_argument("--out", default=None, metavar="PREFIX",
                   help="write PREFIX.yaml/.pgm, PREFIX.mocap.toml and PREFIX.png")
    p.add_argument("--report", default=None, metavar="FILE.json", help="the JSON report ('-' = stdout)")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    from console.apps.runner import ProgressBar, emit_report
    from console.gnc.grid import MapError
    from console.missions.scenario import ScenarioError, load_scenario

    try:
        if args.seed < 0:
            raise SurveyError(f"--seed must be >= 0, got {args.seed}")
        if args.out is not None and not Path(args.out).parent.is_dir():
            raise SurveyError(f"--out: {Path(args.out).parent}: no such directory")
        sc = load_scenario(args.scenario)
        if args.map is not None:
            sc = with_world(sc, load_world(args.map, args.cell_m))
        if args.start is not None:
            sc = with_start(sc, _pose(args.start))
        bar = ProgressBar("survey")
        try:
            res = run_survey(sc, seed=args.seed, time_limit_s=args.time_limit, progress=bar)
        finally:
            bar.close()
        paths = write_products(res, args.out) if args.out is not None else []
    except (SurveyError, ScenarioError, MapError, OSError) as e:
        print(f"usv-console survey: {e}", file=sys.stderr)
        return 2
    r = res.report
    q = r["map_quality"]
    print(f"survey {r['scenario']}: {r['outcome']} ({r['why']}) after {r['time_s']:.0f} s, "
          f"{r['distance_m']:.1f} m, {r['targets']} frontier targets; coverage "
          f"{100 * r['coverage']:.1f} % (95 % at {r['time_to_95_s']} s); walls matched within "
          f"one cell {100 * q['wall_matched']:.1f} %, {q['cells_wrong']} cells wrong")
    for pth in paths:
        print(f"  wrote {pth}")
    if r["collided"]:
        print("WARNING: the vessel collided during the survey", file=sys.stderr)
    if args.report is not None:
        return emit_report(args.report, json.dumps(r, indent=1))
    return 0
