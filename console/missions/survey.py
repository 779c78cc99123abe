"""The survey's core (issue 20 item 3; thesis App. C, 5.1.3): exploring an unknown basin by
its frontiers around a running stack, the coverage of the true water, the map judged against
the true map, the motion-capture → map alignment from the logged pose pairs, and the
products (``PREFIX.yaml/.pgm``, ``PREFIX.mocap.toml``, ``PREFIX.png``). Driven headless by
``usv-console survey`` (console/apps/survey.py) and in the loop by the console's survey mode
(console/live/survey.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy import ndimage

from console.gnc import explore
from console.gnc.grid import OccupancyGrid
from console.gnc.stack import Mode

COVERAGE_TARGET = 0.95
RESELECT_S = 2.0
"""How often the frontier target is checked (and re-chosen when it has been seen) [s]."""
GIVE_UP_S = 40.0
"""A target not reached in this long is given up (and excluded) [s]."""
MIN_FRONTIER_CELLS = 6
"""Smaller frontier clusters (0.6 m of edge at 0.1 m cells) are gaps between wall hits, not
unexplored water."""
MAX_VISITS = 2
"""A place (within 5 cells) chosen this often and still a frontier is given up."""
VIEW_M = 1.5
GAIN_OFFSET_M = 2.0
"""The frontier chosen has the most cells per (path length + this) [m]: > 0 prefers large
frontiers a little further away over small gaps next to the vessel."""
"""A frontier the vessel cannot reach is looked at from a reachable cell this close [m]."""


class SurveyError(ValueError):
    """Bad survey input (one line, for the CLI)."""


@dataclasses.dataclass
class SurveyResult:
    report: dict[str, Any]
    map: OccupancyGrid
    """The SLAM map on the scenario's grid (what ``--out`` saves)."""
    explored: OccupancyGrid
    """The working map the exploration used (LIDAR layer on the fused pose)."""
    track: np.ndarray
    """(n, 3) true poses [x, y, ψ] at the guidance ticks."""
    coverage: list[tuple[float, float]]
    mocap_to_world: tuple[float, float, float] | None


def survey_scenario(scenario: Any) -> Any:
    """``scenario`` with an all-unknown a-priori map and the survey's configuration:
    unknown cells are not water for the planner, the in-loop SLAM runs (started on an empty
    map, clearing along beams without a return out to the LIDAR's range as the working map
    does — a basin survey wants the open water — and its map is the product: it does not write into the working map — the
    exploration's map is the LIDAR layer on the fused pose), and the goal is the survey's."""
    cfg = survey_config(scenario.config)
    truth = scenario.truth_map
    prior = truth.with_data(np.full(truth.shape, -1, dtype=np.int8))
    return dataclasses.replace(scenario, prior_map=prior, map_known=False, config=cfg,
                               items=None)


def survey_config(cfg: Any) -> Any:
    """``cfg`` as a survey runs it (see :func:`survey_scenario`)."""
    return cfg.replace(planner=dataclasses.replace(cfg.planner, unknown_is_free=False),
                       # the in-loop SLAM: the pose graph when asked for ("graph"), else Hector
                       navigation=dataclasses.replace(
                           cfg.navigation, slam="graph" if cfg.navigation.slam == "graph" else "hector"),
                       slam=dataclasses.replace(cfg.slam, redeploy=False, known_map_update_s=0.0,
                                                no_return_clear_m=cfg.lidar.range_max_m))


def water_mask(truth: OccupancyGrid, start_xy: np.ndarray) -> np.ndarray:
    """The true map's water connected to the start (what a survey can reach and see)."""
    free = truth.data == 0
    lab, _ = ndimage.label(free, structure=explore.EIGHT)
    ij = truth.world_to_cell(np.asarray(start_xy, float)[:2])
    k = lab[int(ij[0]), int(ij[1])]
    if k == 0:
        raise SurveyError(f"the start ({start_xy[0]:.2f}, {start_xy[1]:.2f}) is not in open water")
    return lab == k


def coverage_of(known: np.ndarray, water: np.ndarray) -> float:
    return float((known & water).sum()) / max(1, int(water.sum()))


def truth_in_frame(truth: OccupancyGrid, mocap_to_map: tuple[float, float, float] | None
                   ) -> OccupancyGrid:
    """The true map seen in the surveyed map's frame: each cell takes the true value at the
    world point it stands for (``mocap_to_map`` maps the simulator's motion-capture =
    world frame into the SLAM map's frame; None = the same frame)."""
    if mocap_to_map is None:
        return truth
    from console.gnc.frames import Alignment, apply, invert

    a = invert(Alignment(float(mocap_to_map[2]), np.asarray(mocap_to_map[:2], float)))
    nx, ny = truth.shape
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    c = np.stack([truth.origin[0] + (ii.ravel() + 0.5) * truth.resolution,
                  truth.origin[1] + (jj.ravel() + 0.5) * truth.resolution], axis=1)
    w = apply(a, c)
    ij = np.floor((w - np.asarray(truth.origin)) / truth.resolution).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    out = np.full(nx * ny, 100, dtype=np.int8)
    out[ok] = truth.data[ij[ok, 0], ij[ok, 1]]
    return truth.with_data(out.reshape(nx, ny))


def map_quality(survey: OccupancyGrid, truth: OccupancyGrid, water: np.ndarray) -> dict[str, Any]:
    """The surveyed map against the true map, on the same grid.

    * ``wall_matched``: the fraction of true wall cells (occupied, 8-adjacent to the
      reachable water) with a surveyed occupied cell within one cell (3 × 3);
    * ``wall_offset_m``: mean / max distance of surveyed wall cells (occupied, next to
      surveyed water) from the nearest true occupied cell;
    * ``cells_wrong``: known cells whose class (free / occupied) differs from the truth,
      counted inside the water and its walls only."""
    if survey.shape != truth.shape:
        raise SurveyError(f"map shapes differ: {survey.shape} vs {truth.shape}")
    t_occ = truth.data >= 50
    s_occ = survey.data >= 50
    s_free = survey.data == 0
    region = ndimage.binary_dilation(water, structure=explore.EIGHT)
    walls = t_occ & region
    near = ndimage.binary_dilation(s_occ, structure=explore.EIGHT)
    matched = float((walls & near).sum()) / max(1, int(walls.sum()))
    s_walls = s_occ & ndimage.binary_dilation(s_free, structure=explore.EIGHT)
    d = ndimage.distance_transform_edt(~t_occ) * truth.resolution
    off = d[s_walls]
    wrong = region & (((survey.data == 0) & t_occ) | (s_occ & (truth.data == 0)))
    return {
        "wall_cells": int(walls.sum()),
        "wall_matched": round(matched, 4),
        "wall_offset_m": {"mean": round(float(off.mean()), 4) if off.size else None,
                          "max": round(float(off.max()), 4) if off.size else None},
        "cells_wrong": int(wrong.sum()),
        "cells_known": int(((survey.data >= 0) & region).sum()),
    }


class Surveyor:
    """The survey around a running stack: frontier targets (``explore``), coverage over
    time, the vessel's track and the motion-capture/SLAM pose pairs, and at the end the
    products (:meth:`result`). ``run_survey`` drives it headless; the console drives it in
    its loop (``POST /api/survey``), exploring by itself or while the operator drives.

    ``scenario``: the surveyed scenario as given (its true map and start judge the
    coverage; None of them on hardware: no coverage figure). ``on_goal(goal_xy, t)`` sends
    a frontier target (default: ``stack.set_mission``)."""

    def __init__(self, stack: Any, scenario: Any, *, explore: bool = True,
                 stop_at_coverage: float | None = None,
                 on_goal: Callable[[np.ndarray, float], None] | None = None) -> None:
        self.stack = stack
        self.scenario = scenario
        self.explore = bool(explore)
        self.stop_at_coverage = stop_at_coverage
        self.world = stack.world
        self.grid = self.world.grid
        self.res = float(self.grid.resolution)
        # a target closer than this is seen already
        self.min_dist = 2.0 * stack.config.vessel.hull_radius_m / self.res
        truth = getattr(scenario, "truth_map", None)
        self.water = water_mask(truth, scenario.start) if truth is not None else None
        self.on_goal = on_goal if on_goal is not None else (
            lambda goal, t: stack.set_mission(np.asarray(goal, float).reshape(1, 2), t))
        self.st: dict[str, Any] = {"target": None, "since": 0.0, "next": 0.0, "done": False,
                                   "cells": None, "targets": 0, "given_up": 0, "why": ""}
        self.excluded: set[tuple[int, int]] = set()
        self.targets: list[dict[str, Any]] = []
        self.chosen: list[tuple[int, int]] = []
        self.coverage: list[tuple[float, float]] = []
        self.track: list[list[float]] = []
        self.pairs_m: list[np.ndarray] = []
        self.pairs_s: list[np.ndarray] = []
        self.t95: float | None = None

    @property
    def done(self) -> bool:
        return bool(self.st["done"])

    def layers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        world = self.world
        occ = world.occupied()
        free = ((world.prior.data == 0) | (world.sensor == 0)) & ~occ
        unknown = ~(free | occ)
        return free, unknown, occ

    def _choose(self, t: float) -> None:
        stack, grid, st, res = self.stack, self.grid, self.st, self.res
        nav = stack.nav
        if nav is None or not nav.valid:
            return
        free, unknown, occ = self.layers()
        navigable = ~self.world.global_blocked()
        # frontiers inside the walls' inflation (the basin's corners) are looked at from the
        # nearest reachable cell within VIEW_M
        fronts = explore.frontiers(free, unknown, None, min_cells=MIN_FRONTIER_CELLS,
                                   occupied=occ)
        here = grid.world_to_cell(np.asarray(nav.eta[:2], float))
        here = (int(np.clip(here[0], 0, grid.shape[0] - 1)), int(np.clip(here[1], 0, grid.shape[1] - 1)))
        dist = explore.geodesic_distance(navigable, here)
        while True:
            f = explore.choose_frontier(fronts, dist, min_dist_cells=self.min_dist,
                                        exclude=self.excluded, view_cells=VIEW_M / res,
                                        gain_offset_cells=GAIN_OFFSET_M / res)
            if f is None or f.target == st["target"]:
                break
            # a place chosen twice already and still a frontier: seeing it from there does
            # not settle it (a gap in a jagged wall) — give it up instead of shuttling
            been = sum(1 for g in self.chosen
                       if abs(g[0] - f.target[0]) <= 5 and abs(g[1] - f.target[1]) <= 5)
            if been < MAX_VISITS:
                break
            self.excluded.add(f.target)
            st["given_up"] += 1
        if f is None:
            st["done"] = True
            st["why"] = "no reachable frontier left" + (
                f" ({len(self.excluded)} given up)" if self.excluded else "")
            return
        if f.target == st["target"] and stack.mode == Mode.FOLLOWING:
            st["cells"] = f.cells  # the same goal: keep the mission going
            return
        goal = grid.cell_to_world(np.array(f.target))
        self.targets.append({"t": round(t, 2), "goal": [round(float(goal[0]), 2), round(float(goal[1]), 2)],
                             "frontier_cells": f.size, "path_m": round(float(dist[f.target]) * res, 2)})
        st["target"], st["since"], st["cells"] = f.target, t, f.cells
        self.chosen.append(f.target)
        st["targets"] += 1
        self.on_goal(np.asarray(goal, float), t)

    def tick(self, t: float) -> None:
        """Every control tick (cheap between the checks ``RESELECT_S`` apart): coverage,
        and when exploring, whether the target was seen, reached or given up."""
        st = self.st
        if st["done"] or t < st["next"]:
            return
        st["next"] = t + RESELECT_S
        free, unknown, occ = self.layers()
        if self.water is not None:
            cov = coverage_of(free | ~unknown, self.water)
            self.coverage.append((round(t, 2), round(cov, 4)))
            if self.t95 is None and cov >= COVERAGE_TARGET:
                self.t95 = round(t, 2)
            if self.stop_at_coverage is not None and cov >= self.stop_at_coverage:
                st["done"], st["why"] = True, f"coverage {cov:.3f} reached"
                return
        if not self.explore:
            return
        stack = self.stack
        tgt = st["target"]
        if tgt is not None:
            mode = stack.mode
            # seen: none of the chosen cluster's cells (give or take two) is a frontier now
            fm = explore.frontier_mask(free, unknown, np.ones_like(free), occupied=occ)
            fm = ndimage.binary_dilation(fm, iterations=2)
            cells = st["cells"]
            gone = not fm[cells[:, 0], cells[:, 1]].any()
            why = None
            if mode in (Mode.NO_PATH, Mode.BLOCKED):
                why = mode.value
            elif not gone and t - st["since"] > GIVE_UP_S:
                why = "not reached"
            elif not gone and mode == Mode.REACHED:
                why = "reached, still unseen"  # looking from there does not resolve it
            if why is not None:
                self.excluded.add(tgt)
                st["given_up"] += 1
                if self.targets:
                    self.targets[-1]["given_up"] = f"{why} after {t - st['since']:.0f} s"
            elif not (gone or mode == Mode.REACHED):
                return
        self._choose(t)

    def observe(self, frame: Any, snap: Any, eta: Any) -> None:
        """After a guidance tick: the track (``eta``: the pose to draw, the simulator's true
        one headless) and a motion-capture/SLAM pose pair when both are new."""
        if eta is not None:
            self.track.append([float(eta[0]), float(eta[1]), float(eta[2])])
        if frame is not None and frame.pose_new and frame.pose is not None \
                and snap.slam_pose is not None and np.all(np.isfinite(frame.pose)):
            self.pairs_m.append(np.asarray(frame.pose, float).copy())
            self.pairs_s.append(np.asarray(snap.slam_pose, float).copy())

    def maps(self) -> tuple[OccupancyGrid, OccupancyGrid]:
        """(the SLAM map on the working grid, the explored working map), copies."""
        from console.gnc.slam_grid import on_grid

        free, unknown, occ = self.layers()
        explored = self.grid.with_data(np.where(occ, 100, np.where(free, 0, -1)).astype(np.int8))
        stack = self.stack
        slam_map = on_grid(stack.slam, self.grid) if stack.slam is not None else explored
        return slam_map, explored

    def alignment(self) -> tuple[tuple[float, float, float] | None, dict[str, Any] | None]:
        """The motion-capture → map transform of thesis 5.1.3 from the pose pairs (None with
        fewer than 20)."""
        if len(self.pairs_m) < 20:
            return None, None
        from console.gnc.frames import fit_poses

        a, fit = fit_poses(np.array(self.pairs_m), np.array(self.pairs_s))
        return (float(a.offset[0]), float(a.offset[1]), float(a.rotation_rad)), fit

    def result(self, *, t_end: float, outcome: str, why: str, extra: dict[str, Any]) -> SurveyResult:
        """The products and the report (``extra``: the run's own keys, merged in first)."""
        slam_map, explored = self.maps()
        mtw, align = self.alignment()
        sc, st = self.scenario, self.st
        report = {"scenario": sc.name, **extra, "outcome": outcome, "why": why,
                  "time_s": round(t_end, 2), "targets": st["targets"],
                  "targets_given_up": st["given_up"], "time_to_95_s": self.t95,
                  "coverage_over_time": list(self.coverage), "target_log": list(self.targets),
                  "alignment": align, "replans": self.stack.replans}
        truth = getattr(sc, "truth_map", None)
        if truth is not None and self.water is not None:
            # the SLAM map is judged in its own frame (the saved transform brings motion
            # capture there): against the true map carried through that transform
            t_map = truth_in_frame(truth, mtw)
            report.update(
                coverage=round(coverage_of(explored.data >= 0, self.water), 4),
                coverage_map=round(coverage_of(slam_map.data >= 0, self.water), 4),
                map_quality=map_quality(slam_map, t_map, water_mask(t_map, _apply(mtw, sc.start))),
                explored_quality=map_quality(explored, truth, self.water))
        return SurveyResult(report, slam_map, explored, np.array(self.track).reshape(-1, 3),
                            list(self.coverage), mtw)


def _apply(a: tuple[float, float, float] | None, p: np.ndarray) -> np.ndarray:
    if a is None:
        return np.asarray(p, float)[:2]
    from console.gnc.frames import Alignment, apply

    return apply(Alignment(float(a[2]), np.asarray(a[:2], float)), np.asarray(p, float)[:2])


def write_products(res: SurveyResult, prefix: str | Path) -> list[Path]:
    """PREFIX.yaml/.pgm, PREFIX.mocap.toml (when an alignment exists), PREFIX.png (when
    matplotlib is installed). Returns the paths written."""
    prefix = Path(prefix)
    if not prefix.parent.is_dir():
        raise SurveyError(f"{prefix.parent}: no such directory")
    out = list(res.map.save(prefix))
    if res.mocap_to_world is not None:
        dx, dy, dpsi = res.mocap_to_world
        al = res.report["alignment"]
        p = prefix.with_name(prefix.name + ".mocap.toml")
        p.write_text(f"# usv-console survey: the motion-capture frame -> the map frame (thesis "
                     f"5.1.3, eq. 5.5) from {al['pairs']} pose pairs over {al['span_m']:.1f} m,\n"
                     f"# mean |error| {al['mean_abs_error_m']:.4f} m per axis. Use with --config "
                     f"beside {prefix.name}.yaml.\n[hardware]\n"
                     f"mocap_to_world = [{dx:.6f}, {dy:.6f}, {dpsi:.8f}]  # dx, dy [m], dpsi [rad]\n")
        out.append(p)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return out
    g = res.map
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    img = np.where(g.data < 0, 0.75, np.where(g.data >= 50, 0.0, 1.0)).T
    ext = (g.origin[0], g.origin[0] + g.shape[0] * g.resolution,
           g.origin[1], g.origin[1] + g.shape[1] * g.resolution)
    a0.imshow(img, origin="lower", extent=ext, cmap="gray", vmin=0, vmax=1)
    if len(res.track):
        a0.plot(res.track[:, 0], res.track[:, 1], "-", color="tab:blue", lw=1, label="track")
    known = np.argwhere(g.data >= 0)
    if len(known):
        lo = g.cell_to_world(known.min(axis=0)) - 1.0
        hi = g.cell_to_world(known.max(axis=0)) + 1.0
        a0.set_xlim(lo[0], hi[0])
        a0.set_ylim(lo[1], hi[1])
    a0.set_xlabel("x [m]")
    a0.set_ylabel("y [m]")
    a0.set_aspect("equal")
    a0.set_title(f"surveyed map ({res.report['scenario']})")
    a0.legend(loc="upper right", fontsize=8)
    if res.coverage:
        c = np.array(res.coverage)
        a1.plot(c[:, 0], 100 * c[:, 1], color="tab:green")
    a1.axhline(100 * COVERAGE_TARGET, color="0.5", ls="--", lw=0.8)
    a1.set_xlabel("time [s]")
    a1.set_ylabel("coverage of the water [%]")
    a1.set_ylim(0, 100)
    a1.grid(alpha=0.3)
    fig.tight_layout()
    p = prefix.with_name(prefix.name + ".png")
    fig.savefig(p, dpi=100)
    plt.close(fig)
    out.append(p)
    return out


