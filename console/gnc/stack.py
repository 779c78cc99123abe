"""The GNC stack: estimation -> world model -> guidance -> control, one object, no I/O.

The loop (``console/loop.py``) calls :meth:`GNCStack.control_tick` at the control rate
(50 Hz) and :meth:`GNCStack.guidance_tick` every guidance period (Δt = 0.2 s, table D.1).
Everything here takes arrays and config and returns results; the loop, the console and
the tests drive the same object.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from console.config import Config
from console.gnc.control import ReferenceFilter, ThrustAllocator, VelocityHeadingController
from console.gnc.estimator import FiniteDifferenceEstimator, NavEstimate
from console.gnc.grid import OccupancyGrid
from console.gnc.inflate import inflate
from console.gnc.los import LOSGuidance, LOSOutput
from console.gnc.planner import PlanningError, plan
from console.gnc.types import Event, SensorFrame


class Mode(str, Enum):
    IDLE = "idle"            # no mission
    WAITING = "waiting"      # mission set, no position yet
    FOLLOWING = "following"  # following the planned path
    REACHED = "reached"      # goal reached: velocity zero, heading held
    NO_PATH = "no_path"      # A* found no path: hold position, say why


@dataclass(frozen=True)
class Route:
    """A planned route: world points (n, 2), the grid cells behind them, cost in metres."""

    points: np.ndarray
    cells: np.ndarray
    length_m: float
    expanded: int
    plan_ms: float


@dataclass(frozen=True)
class GuidanceOutput:
    t: float
    mode: Mode
    velocity_xy: np.ndarray
    heading_d: float
    los: LOSOutput | None = None
    reason: str = ""


@dataclass(frozen=True)
class Snapshot:
    """Immutable view of the stack after a tick, for the console, the log and reports."""

    t: float
    mode: Mode
    nav: NavEstimate | None
    route: Route | None
    guidance: GuidanceOutput | None
    velocity_ref: np.ndarray
    tau_body: np.ndarray
    thrust: np.ndarray
    waypoints: np.ndarray
    replans: int
    events: tuple[Event, ...] = field(default_factory=tuple)


def plan_route(
    grid: OccupancyGrid,
    start_xy: np.ndarray,
    waypoints: np.ndarray,
    config: Config,
    *,
    weight: np.ndarray | None = None,
    blocked: np.ndarray | None = None,
) -> tuple[Route | None, str]:
    """A* from ``start_xy`` through each waypoint in turn on the globally inflated grid.

    Returns ``(route, "")`` or ``(None, reason)``.  Start and waypoints that fall in the
    inflated zone are snapped to the nearest free cell when ``planner.snap_to_free``.
    """
    import time

    pc = config.planner
    if blocked is None:
        blocked = blocked_mask(grid, config)
    cells_all: list[np.ndarray] = []
    t0 = time.perf_counter()
    expanded = 0
    current = grid.world_to_cell(np.asarray(start_xy, dtype=float)[:2])
    if not bool(grid.in_bounds(current)):
        return None, f"start ({start_xy[0]:.2f}, {start_xy[1]:.2f}) is outside the map"
    for wp in np.atleast_2d(waypoints):
        goal = grid.world_to_cell(wp)
        if not bool(grid.in_bounds(goal)):
            return None, f"goal ({wp[0]:.2f}, {wp[1]:.2f}) is outside the map"
        try:
            res = plan(blocked, (int(current[0]), int(current[1])), (int(goal[0]), int(goal[1])),
                       neighbours=pc.neighbours, weight=weight, snap=pc.snap_to_free)
        except PlanningError as e:
            return None, str(e)
        expanded += res.expanded
        if not res.found:
            return None, res.reason or f"no path to ({wp[0]:.2f}, {wp[1]:.2f})"
        seg = res.cells
        if cells_all:
            seg = seg[1:]
        cells_all.append(seg)
        current = seg[-1] if len(seg) else current
    cells = np.concatenate(cells_all) if cells_all else np.zeros((0, 2), dtype=np.int64)
    pts = grid.cell_to_world(cells)
    # The last point is the goal itself, not the centre of its cell.
    if len(pts):
        pts[-1] = np.asarray(waypoints, dtype=float).reshape(-1, 2)[-1]
        goal_cell = cells[-1]
        if not np.array_equal(grid.world_to_cell(pts[-1]), goal_cell):
            pts[-1] = grid.cell_to_world(goal_cell)  # goal was snapped out of the inflation
    length = float(np.sum(np.hypot(*np.diff(pts, axis=0).T))) if len(pts) > 1 else 0.0
    ms = (time.perf_counter() - t0) * 1e3
    return Route(pts, cells, length, expanded, ms), ""


def blocked_mask(grid: OccupancyGrid, config: Config) -> np.ndarray:
    """Cells A* may not enter: occupied (and unknown unless free) after global inflation."""
    occ = grid.occupied()
    if not config.planner.unknown_is_free:
        occ = occ | grid.unknown()
    r_cells = config.planner.inflation_radius_m / grid.resolution
    return inflate(occ, r_cells)


class GNCStack:
    """Estimation, planning, LOS guidance and control for one vessel on one map."""

    def __init__(self, config: Config, prior_map: OccupancyGrid) -> None:
        self.config = config
        self.map = prior_map
        self.estimator = FiniteDifferenceEstimator(config.control.velocity_filter_s)
        self.los = LOSGuidance(config.los, min_speed_fraction=config.los.min_speed_fraction,
                               switch_on_pass=config.los.switch_on_pass)
        self.ref = ReferenceFilter(config.control.ref_cutoff_rad_s, dim=2)
        self.controller = VelocityHeadingController(config.control)
        self.allocator = ThrustAllocator(config.vessel)
        self.reset()

    # ----------------------------------------------------------------- mission
    def reset(self) -> None:
        self.estimator.reset()
        self.los.reset()
        self.ref.reset()
        self.mode = Mode.IDLE
        self.waypoints = np.zeros((0, 2))
        self.route: Route | None = None
        self.nav: NavEstimate | None = None
        self.guidance: GuidanceOutput | None = None
        self.replans = 0
        self.events: list[Event] = []
        self._tau = np.zeros(3)
        self._f = np.zeros(3)
        self._v_ref = np.zeros(2)
        self._t_last_control: float | None = None
        self._blocked: np.ndarray | None = None

    def set_mission(self, waypoints: np.ndarray, t: float = 0.0) -> None:
        """Set a goal (one point) or waypoint list; the path is planned on the next tick."""
        wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if len(wps) == 0 or not np.all(np.isfinite(wps)):
            raise ValueError("a mission needs at least one finite [x, y] waypoint")
        self.waypoints = wps
        self.route = None
        self.los.reset()
        self.mode = Mode.WAITING
        self._event(t, "mission", f"mission set: {len(wps)} waypoint(s), goal "
                    f"({wps[-1][0]:.2f}, {wps[-1][1]:.2f})")

    def set_map(self, grid: OccupancyGrid) -> None:
        self.map = grid
        self._blocked = None

    def _event(self, t: float, kind: str, message: str) -> None:
        self.events.append(Event(float(t), kind, message))

    # ----------------------------------------------------------------- planning
    def _plan(self, t: float, why: str) -> None:
        assert self.nav is not None
        if self._blocked is None:
            self._blocked = blocked_mask(self.map, self.config)
        route, reason = plan_route(self.map, self.nav.eta[:2], self.waypoints, self.config,
                                   blocked=self._blocked)
        if route is None:
            self.mode = Mode.NO_PATH
            self.route = None
            self._event(t, "no_path", f"holding position: {reason}")
            return
        self.route = route
        self.los.set_path(route.points, t)
        self.mode = Mode.FOLLOWING
        self._event(t, why, f"{why}: {len(route.points)} nodes, {route.length_m:.2f} m, "
                    f"{route.expanded} expanded, {route.plan_ms:.1f} ms")

    # ----------------------------------------------------------------- ticks
    def guidance_tick(self, t: float) -> GuidanceOutput:
        nav = self.nav
        hd = self.config.los.heading_rad
        if self.mode == Mode.WAITING and nav is not None and nav.valid:
            self._plan(t, "plan")
        out: GuidanceOutput
        if self.mode == Mode.FOLLOWING and nav is not None and nav.valid:
            los = self.los.update(nav.eta[:2], t)
            if los.reached:
                self.mode = Mode.REACHED
                self._event(t, "goal_reached", f"goal reached at ({nav.eta[0]:.2f}, {nav.eta[1]:.2f})")
                out = GuidanceOutput(t, self.mode, np.zeros(2), los.heading_d, los)
            else:
                out = GuidanceOutput(t, self.mode, np.asarray(los.velocity_xy, float), los.heading_d, los)
        else:
            reason = "" if self.mode != Mode.NO_PATH else (self.events[-1].message if self.events else "")
            out = GuidanceOutput(t, self.mode, np.zeros(2), hd, None, reason)
        self.guidance = out
        return out

    def estimate(self, t: float, frame: SensorFrame) -> NavEstimate:
        """Feed the newest measurements to the estimator (every control tick)."""
        pose = frame.pose if frame.pose_new else None
        self.nav = self.estimator.update(t, pose, self._tau)
        return self.nav

    def control(self, t: float) -> np.ndarray:
        """Filter the velocity reference, control, allocate. Returns thrust f (3,) [N]."""
        nav = self.nav
        dt = 0.0 if self._t_last_control is None else max(0.0, t - self._t_last_control)
        self._t_last_control = t
        if nav is None or not nav.valid:
            self._tau = np.zeros(3)
            self._f = np.zeros(3)
            return self._f
        g = self.guidance
        v_cmd = g.velocity_xy if g is not None else np.zeros(2)
        psi_d = g.heading_d if g is not None else self.config.los.heading_rad
        self._v_ref = self.ref.update(v_cmd, dt)
        tau = self.controller.update(self._v_ref, psi_d, nav.eta, nav.v_xy, nav.r)
        f = self.allocator.allocate(tau)
        if not np.all(np.isfinite(f)):
            f = np.zeros(3)
        self._tau = tau
        self._f = f
        return f

    def control_tick(self, t: float, frame: SensorFrame) -> np.ndarray:
        """:meth:`estimate` then :meth:`control`."""
        self.estimate(t, frame)
        return self.control(t)

    def snapshot(self) -> Snapshot:
        return Snapshot(
            t=self._t_last_control if self._t_last_control is not None else 0.0,
            mode=self.mode, nav=self.nav, route=self.route, guidance=self.guidance,
            velocity_ref=self._v_ref.copy(), tau_body=self._tau.copy(), thrust=self._f.copy(),
            waypoints=self.waypoints.copy(), replans=self.replans, events=tuple(self.events[-50:]),
        )

