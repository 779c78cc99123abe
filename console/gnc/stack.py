"""The GNC stack: estimation -> world model -> guidance -> control, one object, no I/O.

The loop (``console/runtime/loop.py``) calls :meth:`GNCStack.estimate` and :meth:`GNCStack.control`
at the control rate (50 Hz) and :meth:`GNCStack.guidance_tick` every guidance period
(Δt = 0.2 s, table D.1).  A guidance tick is the thesis' "exploration_pathplanner"
iteration without its drawing: map processing (ch. 6.6.2), planning and re-planning
(6.1, 6.7), LOS (6.2) and the modified Dynamic Window (6.3).  Everything here takes arrays
and config and returns results; the loop, the console and the tests drive the same object.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable

import numba
import numpy as np

from console.config import Config
from console.gnc.colregs import EncounterTracker
from console.gnc.control import ReferenceFilter, ThrustAllocator, VelocityHeadingController
from console.gnc.dwa import (
    RULE_GIVE_WAY,
    RULE_HEAD_ON,
    RULE_NONE,
    RULE_STAND_ON,
    RULE_STAND_ON_ACT,
    DWResult,
    DynamicWindow,
)
from console.gnc.estimator import FiniteDifferenceEstimator, NavEstimate
from console.gnc.grid import OCCUPIED_THRESHOLD, OccupancyGrid
from console.gnc.inflate import inflate
from console.gnc.los import LOSGuidance, LOSOutput
from console.gnc.mapping import WorldModel, slam_cells
from console.gnc.mission import (
    HoldGains,
    MissionError,
    MissionItem,
    MissionProgress,
    MissionState,
    MissionStatus,
    item_points,
    waypoint_items,
)
from console.gnc.navigation import Navigator
from console.gnc.planner import PlanningError, plan
from console.gnc.slam import HectorSLAM, SlamResult
from console.gnc.slam_graph import GraphConfig, GraphSLAM
from console.gnc.tracking import ObstacleTracker, Track
from console.gnc.types import Event, Scan, SensorFrame, blind_radians, in_sectors
from console.gnc.zones import Zone, ZoneLayers, zone_layers, zones_of

VirtualSource = Callable[[float], "np.ndarray | None"]
"""``f(t) -> bool mask [nx, ny]`` of the virtual obstacles' cells at time t (or None)."""


REPLAN_TRIGGERS: dict[str, str] = {
    # the thesis' criteria (ch. 6.7)
    "cross-track error": "cross_track",
    "along-track distance": "along_track",
    "lookahead point unchanged": "lookahead_timeout",
    # ours
    "path ahead blocked": "blocked_path",
    "retry after no path": "no_path_retry",
    "no progress": "no_progress",
    "resuming after a failsafe stop": "failsafe_resume",
}
"""Start of a re-plan's reason -> its trigger name (reports: ``replans_by_trigger``)."""
REPLAN_LOG_KEPT = 1000


def replan_trigger(why: str) -> str:
    """The trigger of a re-plan from its reason (:data:`REPLAN_TRIGGERS`; else ``other``)."""
    for prefix, name in REPLAN_TRIGGERS.items():
        if why.startswith(prefix):
            return name
    return "other"


class Mode(str, Enum):
    IDLE = "idle"            # no mission
    WAITING = "waiting"      # mission set, no position yet
    FOLLOWING = "following"  # following the planned path
    REACHED = "reached"      # goal reached: velocity zero, heading held
    NO_PATH = "no_path"      # A* found no path: hold position, say why, retry
    FAILSAFE = "failsafe"    # every position source gone past the dead-reckoning bound:
                             # motors stopped until a source is healthy again
    HOLDING = "holding"      # at a mission's station-keep, wait or heading item
    PAUSED = "paused"        # mission paused by the operator: holding where it was
    ABORTED = "aborted"      # mission aborted by the operator: velocity zero
    BLOCKED = "blocked"      # no progress along the mission: holding until the operator acts
    TELEOP = "teleop"        # the operator drives: velocity and turn rate from the console


EVENTS_KEPT = 2000
"""Events a stack keeps in memory (it keeps between this and twice this).  A mission makes a
handful; a console that runs for days would otherwise grow by ~2 kB a mission."""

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
    dw: DWResult | None = None
    reason: str = ""


@dataclass(frozen=True)
class TickTimes:
    """Wall time of the parts of the last guidance tick [ms]."""

    map_ms: float = 0.0
    plan_ms: float = 0.0
    los_ms: float = 0.0
    dw_ms: float = 0.0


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
    map_version: int
    times: TickTimes
    events: tuple[Event, ...] = field(default_factory=tuple)
    weights: dict[str, float] = field(default_factory=dict)
    """Fusion position weight of each source (eq. 6.32); empty with the finite-difference
    estimator."""
    health: dict[str, dict] = field(default_factory=dict)
    """{source: {"ok", "reason", "weight", "age_s"}} from the fusion."""
    failsafe_stops: int = 0
    """How often the motors were stopped (no position left, or a device fault)."""
    faults: tuple[str, ...] = ()
    """Device faults now: the backend's and the stack's own scan watchdog."""
    tracks: tuple = ()
    """Confirmed obstacle tracks (console.gnc.tracking.Track)."""
    slam_pose: np.ndarray | None = None
    """The stack's own (Hector) SLAM pose of the last scan, a copy; None without one."""
    events_total: int = 0
    """Events ever added (``events`` holds the newest): a reader's cursor into the stream."""
    fusion_ticks: int = 0
    """Fusion updates so far (eq. 6.32 runs at its own rate); 0 without the navigator."""
    fusion: Any = None
    """The navigator's last :class:`FusionResult` (frozen), None without one."""
    mission: MissionProgress | None = None
    """The mission's items, current item and progress (console/gnc/mission.py)."""
    zones: tuple[Zone, ...] = ()
    """The active keep-out and speed-limit zones (console/gnc/zones.py, docs/zones.md)."""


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
    pc = config.planner
    if blocked is None:
        blocked = blocked_mask(grid, config)
    cells_all: list[np.ndarray] = []
    t0 = time.perf_counter()
    expanded = 0
    current = grid.world_to_cell(np.asarray(start_xy, dtype=float)[:2])
    if not bool(grid.in_bounds(current)):
        return None, f"start ({start_xy[0]:.2f}, {start_xy[1]:.2f}) is outside the map"
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    for wp in wps:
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
        current = res.cells[-1]
    cells = np.concatenate(cells_all) if cells_all else np.zeros((0, 2), dtype=np.int64)
    pts = grid.cell_to_world(cells)
    # The last point is the goal itself, not the centre of its cell (unless it was snapped).
    if len(pts) and np.array_equal(grid.world_to_cell(wps[-1]), cells[-1]):
        pts[-1] = wps[-1]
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


@numba.njit(cache=True)
def _first_blocked_sample(pts, i0, lookahead, ox, oy, res, blocked, prior_local, projected):
    """(found, x, y) of :meth:`GNCStack._path_blocked`'s first blocked sample, bit for bit
    the numpy code it replaced: ``cum = [0, cumsum(hypot(diff(pts[i0:])))]`` (a sequential
    sum), the points with ``cum <= lookahead`` (a prefix: cum does not decrease, and a NaN
    stays NaN), then per kept segment the samples ``p + (k / n)·seg`` (k/n as float64
    division) and their cells ``floor((s - origin) / res)`` tested in order."""
    m = pts.shape[0] - i0
    if m < 2:
        return False, 0.0, 0.0
    kept = 0
    cum = 0.0
    for j in range(m):
        if j > 0:
            h = math.hypot(pts[i0 + j, 0] - pts[i0 + j - 1, 0], pts[i0 + j, 1] - pts[i0 + j - 1, 1])
            cum = h if j == 1 else cum + h
        if not cum <= lookahead:
            break
        kept += 1
    if kept < 2:
        return False, 0.0, 0.0
    nx, ny = blocked.shape[0], blocked.shape[1]
    q = 0.25 * res
    for i in range(i0, i0 + kept - 1):
        ax, ay = pts[i, 0], pts[i, 1]
        sx, sy = pts[i + 1, 0] - ax, pts[i + 1, 1] - ay
        n = int(math.ceil(math.hypot(sx, sy) / q))
        if n < 1:
            n = 1
        for k in range(n):
            f = k / n
            x = ax + f * sx
            y = ay + f * sy
            ci = int(math.floor((x - ox) / res))
            cj = int(math.floor((y - oy) / res))
            if 0 <= ci < nx and 0 <= cj < ny and blocked[ci, cj] and not prior_local[ci, cj] \
                    and not projected[ci, cj]:
                return True, x, y
    return False, 0.0, 0.0


@numba.njit(cache=True)
def _scan_returns(ranges, seen, r_min, r_max, c, s, x0, y0):
    """(idx, pts) of :meth:`GNCStack._track_scan`: the beams ``idx`` with ``scan.within(r_min,
    r_max) & scan.seen`` (ascending) and their world points, ``Scan.points(pose, ok)``'s
    ``x0 + r·cos``, ``y0 + r·sin`` (one product and one sum each, no FMA), in one pass
    instead of eight numpy calls."""
    n = ranges.shape[0]
    idx = np.empty(n, dtype=np.int64)
    m = 0
    for b in range(n):
        r = ranges[b]
        if seen[b] and np.isfinite(r) and r >= r_min and r <= r_max:
            idx[m] = b
            m += 1
    pts = np.empty((m, 2))
    for a in range(m):
        b = idx[a]
        r = ranges[b]
        pts[a, 0] = x0 + r * c[b]
        pts[a, 1] = y0 + r * s[b]
    return idx[:m], pts


@numba.njit(cache=True)
def _mark_near(pts, idx, px, py, limit, dyn):
    """``dyn[idx[hypot(pts − (px, py)) <= limit]] = True`` (np.hypot and libm's hypot are
    the same function): the returns on a tracked mover."""
    for a in range(pts.shape[0]):
        if np.hypot(pts[a, 0] - px, pts[a, 1] - py) <= limit:
            dyn[idx[a]] = True


_WARM = [False]


def warmup() -> None:
    """Compile (or load from numba's disk cache) this module's kernels with the argument
    types of the stack's calls; the first :class:`GNCStack` of a process does it."""
    if not _WARM[0]:
        _WARM[0] = True
        b = np.zeros((4, 4), dtype=bool)
        _first_blocked_sample(np.array([[0.0, 0.0], [0.3, 0.1]]), 0, 3.0, 0.0, 0.0, 0.1, b, b, b)
        one = np.ones(1)
        seen = np.ones(1, dtype=np.bool_)
        seen.setflags(write=False)  # as Scan.seen is
        idx, pts = _scan_returns(one, seen, 0.0, 2.0, one, one, 0.0, 0.0)
        _mark_near(pts, idx, 0.0, 0.0, 1.0, np.zeros(1, dtype=np.bool_))


def _returns_of(scan: Scan, pose: np.ndarray, r_min: float, r_max: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """(idx, pts): the beams with ``scan.within(r_min, r_max) & scan.seen`` and their world
    points ``scan.points(pose, ok)`` — the kernel :func:`_scan_returns` for float64 ranges
    and pose, numpy otherwise (another dtype has its own arithmetic there)."""
    r = scan.ranges
    if r.dtype == np.float64 and r.ndim == 1 and isinstance(pose, np.ndarray) \
            and pose.dtype == np.float64 and pose.shape == (3,):
        c, s = scan.trig(pose[2])
        seen = scan.seen
        if c.dtype == np.float64 and s.dtype == np.float64 and seen.shape == r.shape:
            return _scan_returns(r, seen, float(r_min), float(r_max), c, s,
                                 float(pose[0]), float(pose[1]))
    ok = scan.within(r_min, r_max) & scan.seen
    return np.nonzero(ok)[0], scan.points(pose, ok)


class GNCStack:
    """Estimation, map processing, planning, LOS, Dynamic Window and control for one vessel."""

    def __init__(self, config: Config, prior_map: OccupancyGrid,
                 virtual_source: VirtualSource | None = None) -> None:
        self.config = config
        self.world = WorldModel(prior_map, config)
        self.virtual_source = virtual_source
        self.navigator: Navigator | None = None
        if config.navigation.estimator == "observer":
            self.navigator = Navigator(config)
            self.estimator = self.navigator
        else:
            self.estimator = FiniteDifferenceEstimator(config.control.velocity_filter_s)
        self.los = LOSGuidance(config.los, min_speed_fraction=config.los.min_speed_fraction,
                               switch_on_pass=config.los.switch_on_pass)
        self.dw = DynamicWindow(config.dw, config.vessel.hull_radius_m)
        self.tracker = ObstacleTracker(config.tracking)
        self.encounters = EncounterTracker(config.colregs)
        self.slam: HectorSLAM | GraphSLAM | None = None
        """The in-loop SLAM (``navigation.slam = "hector"`` or ``"graph"``), started at the
        first fix."""
        self.slam_submit: Callable[..., Any] | None = None
        """Where the pose graph's optimisation runs (``navigation.slam = "graph"``): an
        executor's ``submit`` handed in by whoever owns the threads (the console); None =
        inside the SLAM step (headless runs: deterministic)."""
        self.slam_result: SlamResult | None = None
        self.slam_pose: np.ndarray | None = None
        """Newest in-loop SLAM pose (world frame), None before the first / while lost."""
        self.slam_map_updates = 0
        self._slam_offset0: np.ndarray | None = None
        self._slam_offset: np.ndarray | None = None
        self._last_known_update_t = 0.0
        self._known_map_held = ""
        self.known_map_writes: list[dict] = []
        """One entry per known-map update that changed cells: t, cells, occupied (newly
        marked), cleared, occupied_xy and cleared_xy (cell centres, at most 100 each) — for
        the report; the newest 2000."""
        self._slam_t: float | None = None
        self._slam_pose_t: float | None = None
        self.encounter_types: dict[int, str] = {}
        """Track id -> COLREGS encounter type at the last DW tick (docs/colregs.md)."""
        self.tracks: list[Track] = []
        """Confirmed obstacle tracks after the last scan (console.gnc.tracking)."""
        self.ref = ReferenceFilter(config.control.ref_cutoff_rad_s, dim=2)
        self.controller = VelocityHeadingController(config.control)
        self.allocator = ThrustAllocator(config.vessel)
        self.hold_gains = self._hold_gains_of(config)
        """Station keeping's position loop (console/gnc/mission.py), from ``[mission]``."""
        self.zones: tuple[Zone, ...] = ()
        """Keep-out and speed-limit zones (:meth:`set_zones`); kept over missions and resets."""
        self._zone_layers: ZoneLayers | None = None
        warmup()
        self.reset()

    @property
    def map(self) -> OccupancyGrid:
        return self.world.prior

    @staticmethod
    def _hold_gains_of(cfg: Config) -> HoldGains:
        mc = cfg.mission
        return HoldGains(kp=mc.hold_kp, ki=mc.hold_ki, max_speed_mps=mc.hold_max_speed_mps,
                         pass_radius_m=mc.pass_radius_m)

    # ----------------------------------------------------------------- mission
    def reset(self) -> None:
        self.estimator.reset()
        self.los.reset()
        self.ref.reset()
        self.world.reset_sensor()
        self.world.reset_virtual()
        self.mode = Mode.IDLE
        self.waypoints = np.zeros((0, 2))
        self.mission: MissionState | None = None
        self._prog: tuple[int, float, float] | None = None
        """(item index, best distance to it, time of the last progress) while following."""
        self._blocked_streak = 0
        self._mission_start: np.ndarray | None = None
        self.route: Route | None = None
        self._given_route: np.ndarray | None = None
        self.nav: NavEstimate | None = None
        self.guidance: GuidanceOutput | None = None
        self._applied: GuidanceOutput | None = None
        self._teleop_cmd: tuple[float, np.ndarray, float, str] | None = None
        self._teleop_psi: float | None = 0.0
        self._teleop_t = 0.0
        self._teleop_dead = False
        """The guidance output the controller follows (``guidance`` once
        ``loop.guidance_latency_s`` has passed since its tick)."""
        self._latent: list[tuple[float, GuidanceOutput]] = []
        self.replans = 0
        self.replan_log: list[tuple[float, str, str]] = []
        """(t, trigger, why) of the newest re-plans (at most REPLAN_LOG_KEPT; ``trigger`` is
        one of :data:`REPLAN_TRIGGERS`)."""
        self.replans_by_trigger: dict[str, int] = {}
        self.events: list[Event] = []
        """The newest events (at most 2·EVENTS_KEPT; trimmed to EVENTS_KEPT when full)."""
        self.events_total = 0
        """Events since the reset, trimmed ones included (a reader's cursor: see recording)."""
        self.times = TickTimes()
        self.dw_none_ticks = 0
        self.dw_evade_ticks = 0
        self._tau = np.zeros(3)
        self._tau_applied = np.zeros(3)
        self._f = np.zeros(3)
        self.failsafe_stops = 0
        self._mode_before_failsafe = Mode.IDLE
        self._failsafe_latched = False
        self.faults: tuple[str, ...] = ()
        self._last_scan_seen_t: float | None = None
        self._source_ok: dict[str, bool] = {}
        self._dead_reckoning = False
        self._v_ref = np.zeros(2)
        self._t_last_control: float | None = None
        self._pending_scans: list[tuple[float, np.ndarray, Scan]] = []
        self._last_scan: tuple[float, np.ndarray, Scan, np.ndarray | None] | None = None
        """The last scan put into the map (time, pose, scan, its moving beams), for
        :meth:`map_changed`."""
        self._map_changed = False
        self._last_plan_t = -np.inf
        self._no_path_since = -np.inf
        self._last_dw_event_t = -np.inf

    def set_mission(self, waypoints: np.ndarray | None, t: float = 0.0, *,
                    route: np.ndarray | None = None,
                    items: tuple[MissionItem, ...] | None = None) -> None:
        """Set a goal (one point), a waypoint list or mission ``items``
        (console/gnc/mission.py); the path is planned on the next tick with a position, or,
        with ``route`` (n, 2) given, that route is taken as it is (the re-simulation of a
        recording that starts mid-mission follows the recorded route)."""
        if items:
            wps = item_points(items)
            if not np.all(np.isfinite(wps)):
                raise MissionError("mission item positions must be finite")
        else:
            wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
            if len(wps) == 0 or not np.all(np.isfinite(wps)):
                raise ValueError("a mission needs at least one finite [x, y] waypoint")
            items = waypoint_items(wps)
        self.mission = MissionState(tuple(items), item_started_s=float(t))
        self._prog = None
        self._blocked_streak = 0
        self._mission_start = None
        given = None
        if route is not None:
            given = np.asarray(route, dtype=float).reshape(-1, 2)
            if len(given) < 2 or not np.all(np.isfinite(given)):
                raise ValueError("a given route needs at least two finite points")
        self._given_route = given
        self.waypoints = wps
        self.route = None
        self.los.reset()
        self.mode = Mode.WAITING
        goal = f", goal ({wps[-1][0]:.2f}, {wps[-1][1]:.2f})" if len(wps) else ""
        n_hold = sum(it.holds for it in items)
        holds = f", {n_hold} hold item(s)" if n_hold else ""
        self._event(t, "mission", f"mission set: {len(wps)} waypoint(s){holds}{goal}")

    # ----------------------------------------------------------------- operator
    def _pos_psi(self) -> tuple[np.ndarray, float]:
        nav = self.nav
        if nav is None or not nav.valid:
            raise MissionError("no position yet")
        return nav.eta[:2].copy(), float(nav.eta[2])

    def _live_mission(self, what: str) -> MissionState:
        m = self.mission
        if m is None or m.finished:
            raise MissionError(f"cannot {what}: no mission in progress")
        return m

    # ----------------------------------------------------------------- teleoperation
    def teleop(self, t: float, velocity: np.ndarray, rate_rps: float = 0.0,
               frame: str = "world") -> None:
        """The operator drives (issue 20 item 3b): ``velocity`` [m/s] (x, y) in the world
        frame or, ``frame = "body"``, forward/starboard; ``rate_rps`` turns the heading
        reference [rad/s]. Held until the next call; after ``teleop.deadman_s`` without one
        the velocity goes to zero and the heading is held. The first call ends the mission.
        A new mission (:meth:`set_mission`) ends teleoperation."""
        if self.mode == Mode.FAILSAFE:
            raise MissionError("cannot teleoperate during a failsafe stop (no position)")
        if frame not in ("world", "body"):
            raise MissionError(f"frame must be 'world' or 'body', got {frame!r}")
        v = np.asarray(velocity, dtype=float).reshape(2)
        if not (np.all(np.isfinite(v)) and math.isfinite(rate_rps)):
            raise MissionError("teleop velocity and rate must be finite")
        tc = self.config.teleop
        sp = float(np.hypot(v[0], v[1]))
        if sp > tc.max_speed_mps:
            v = v * (tc.max_speed_mps / sp)
        lim = math.radians(tc.max_rate_dps)
        r = float(min(lim, max(-lim, rate_rps)))
        if self.mode != Mode.TELEOP:
            nav = self.nav  # no fix yet: the heading to hold is taken at the first one
            self._teleop_psi = float(nav.eta[2]) if nav is not None and nav.valid else None
            self._teleop_t = float(t)
            had = self.mission is not None and not self.mission.finished
            self.mission = None
            self.route = None
            self.waypoints = np.zeros((0, 2))
            self.los.reset()
            self.mode = Mode.TELEOP
            self._event(t, "teleop", "teleoperation: the operator drives"
                        + (" (the mission ended)" if had else ""))
        self._teleop_cmd = (float(t), v, r, frame)
        self._teleop_dead = False

    def _teleop_stale(self, t: float) -> bool:
        cmd = self._teleop_cmd
        if cmd is None:
            return True
        if t - cmd[0] <= self.config.teleop.deadman_s:
            return False
        if not self._teleop_dead:
            self._teleop_dead = True
            self._event(t, "teleop_deadman", f"teleop: no command for "
                        f"{t - cmd[0]:.2f} s: velocity zero, holding heading")
        return True

    def _teleop_tick(self, t: float, nav: NavEstimate) -> GuidanceOutput:
        dt = max(0.0, t - self._teleop_t)
        self._teleop_t = t
        if self._teleop_psi is None:
            self._teleop_psi = float(nav.eta[2])
        if self._teleop_stale(t):
            return GuidanceOutput(t, Mode.TELEOP, np.zeros(2), self._teleop_psi, None,
                                  reason="teleop: dead-man (no command)")
        _, v, r, frame = self._teleop_cmd
        self._teleop_psi = float(math.atan2(math.sin(self._teleop_psi + r * dt),
                                            math.cos(self._teleop_psi + r * dt)))
        if frame == "body":
            c, s_ = math.cos(float(nav.eta[2])), math.sin(float(nav.eta[2]))
            v = np.array([c * v[0] - s_ * v[1], s_ * v[0] + c * v[1]])
        return GuidanceOutput(t, Mode.TELEOP, np.asarray(v, float), self._teleop_psi, None,
                              reason="teleop")

    def pause_mission(self, t: float) -> None:
        """Hold position (and heading) where the vessel is until :meth:`resume_mission`."""
        m = self._live_mission("pause")
        if self.mode == Mode.FAILSAFE:
            raise MissionError("cannot pause during a failsafe stop (the motors are off)")
        if m.status == MissionStatus.PAUSED:
            return
        pos, psi = self._pos_psi()
        m.pause(t, pos, psi)
        self.mode = Mode.PAUSED
        self._event(t, "mission_pause", f"mission paused at item {m.index}: holding at "
                    f"({pos[0]:.2f}, {pos[1]:.2f})")

    def resume_mission(self, t: float) -> None:
        m = self._live_mission("resume")
        if m.status not in (MissionStatus.PAUSED, MissionStatus.BLOCKED):
            raise MissionError("the mission is not paused")
        self._prog, self._blocked_streak = None, 0
        back = m.resume(t)
        self._event(t, "mission_resume", f"mission resumed at item {m.index}")
        self._after_item(t, back)

    def skip_mission(self, t: float, k: int) -> None:
        """Go on from item ``k`` (forwards or back), planning from where the vessel is."""
        m = self._live_mission("skip")
        pos, psi = self._pos_psi()
        m.skip_to(t, k, pos, psi)
        self._event(t, "mission_skip", f"mission: skipped to item {k} ({m.items[k].kind.value})")
        self._after_item(t, m.status)

    def proceed_mission(self, t: float) -> None:
        """End a hold that lasts until told."""
        m = self._live_mission("proceed")
        pos, psi = self._pos_psi()
        if not m.proceed(t, pos, psi):
            raise MissionError("the mission is not holding")
        self._event(t, "mission_proceed", f"hold ended by the operator; item {m.index} next")
        self._after_item(t, m.status)

    def replan_mission(self, t: float) -> None:
        """Plan again from where the vessel is through the remaining items (a new map): the
        items and the progress are kept."""
        m = self.mission
        if m is None or m.finished:
            return
        if m.status == MissionStatus.TRANSIT:
            self.route = None
            self.los.reset()
            if self.mode == Mode.FAILSAFE:
                return  # stays stopped: the resume plans again, from where the vessel is then
            self.mode = Mode.WAITING

    def abort_mission(self, t: float) -> None:
        m = self._live_mission("abort")
        m.abort(t)
        self.mode = Mode.ABORTED
        self.route = None
        self.los.reset()
        self._event(t, "mission_abort", f"mission aborted at item {m.index}: velocity zero")

    def _after_item(self, t: float, status: MissionStatus) -> None:
        """Mode after the mission moved on (an item done, a skip, a resume)."""
        m = self.mission
        assert m is not None
        if status == MissionStatus.DONE:
            self.mode = Mode.REACHED
            pos = self.nav.eta[:2] if self.nav is not None else np.zeros(2)
            self._event(t, "goal_reached", f"goal reached at ({pos[0]:.2f}, {pos[1]:.2f}): mission complete")
        elif status == MissionStatus.HOLDING:
            self.mode = Mode.HOLDING
            it = m.current
            assert it is not None and m.hold_point is not None
            until = f"for {it.duration_s:g} s" if it.duration_s is not None and \
                it.kind.value != "heading" else ("until the heading is reached"
                                                 if it.kind.value == "heading" else "until told")
            self._event(t, "holding", f"item {m.index} ({it.kind.value}): holding at "
                        f"({m.hold_point[0]:.2f}, {m.hold_point[1]:.2f}), heading "
                        f"{np.degrees(m.hold_heading):.0f}° {until}")
        else:
            self.mode = Mode.FOLLOWING
            self._plan(t, "plan")

    def set_config(self, cfg: Config, t: float) -> None:
        """New DW/LOS parameters mid-run (the console's live tuning, a re-simulated operator
        command): a new Dynamic Window, and a new LOS on the current route when its section
        changed; everything else keeps its state."""
        self.config = cfg
        self.hold_gains = self._hold_gains_of(cfg)
        self.dw = DynamicWindow(cfg.dw, cfg.vessel.hull_radius_m)
        if self.los.cfg != cfg.los:
            los = LOSGuidance(cfg.los, min_speed_fraction=cfg.los.min_speed_fraction,
                              switch_on_pass=cfg.los.switch_on_pass)
            if self.route is not None:
                los.set_path(self.route.points, t)
            self.los = los

    def set_zones(self, zones, t: float = 0.0) -> None:
        """Replace the zones (console/gnc/zones.py; plain dicts or :class:`Zone`, validated:
        :class:`~console.gnc.zones.ZoneError` on bad input, nothing changed). A mission in
        transit is planned again from where the vessel is (docs/zones.md)."""
        new = zones_of(list(zones))
        if new == self.zones:
            return
        self.zones = new
        self._zone_layers = None
        zl = self.zone_layers()
        given = self._given_route
        if given is not None and zl is not None and zl.keep_out is not None:
            # a route handed in (a recording's first) that crosses a keep-out zone was planned
            # without it: plan afresh (one that keeps clear was planned with it: follow it)
            seg = np.diff(given, axis=0)
            n = max(2, int(np.hypot(seg[:, 0], seg[:, 1]).sum() / (0.25 * zl.resolution)))
            s = np.linspace(0.0, len(given) - 1.0, n)
            k = np.minimum(s.astype(int), len(given) - 2)
            pts = given[k] + (s - k)[:, None] * seg[k]
            if any(zl.cell_in(zl.keep_out, p) for p in pts):
                self._given_route = None
        n_k = sum(z.kind == "keep_out" for z in new)
        self._event(t, "zones", f"zones set: {n_k} keep-out, {len(new) - n_k} speed-limit")
        if self.mode in (Mode.FOLLOWING, Mode.NO_PATH):
            # (a hold plans its next leg when it ends, a failsafe stop when it resumes)
            self.replan_mission(t)

    def zone_layers(self) -> ZoneLayers | None:
        """The zones on the map grid (cached; None without zones): keep-out cells raw and
        grown for A*, the DW and the hull, their outline cells, the speed caps."""
        if not self.zones:
            return None
        g, cfg = self.world.grid, self.config
        key = (g.shape, g.resolution, g.origin, cfg.planner.inflation_radius_m,
               cfg.vessel.hull_radius_m, cfg.map.local_inflation_m)
        zl = self._zone_layers
        if zl is None or zl.key != key:
            zl = self._zone_layers = zone_layers(
                self.zones, g.shape, g.resolution, g.origin, key=key,
                global_m=cfg.planner.inflation_radius_m, hull_m=cfg.vessel.hull_radius_m,
                local_m=cfg.vessel.hull_radius_m + cfg.map.local_inflation_m)
        return zl

    def set_map(self, grid: OccupancyGrid) -> None:
        """Replace the a-priori map (sensor and virtual layers start over)."""
        self.world.set_prior(grid)

    def _event(self, t: float, kind: str, message: str) -> None:
        self.events.append(Event(float(t), kind, message))
        self.events_total += 1
        if len(self.events) > 2 * EVENTS_KEPT:  # a console runs mission after mission
            del self.events[:-EVENTS_KEPT]

    @property
    def velocity_ref(self) -> np.ndarray:
        """The reference filter's output (eq. 6.25) of the last control tick, a copy."""
        return self._v_ref.copy()

    def thrust_overridden(self, f: np.ndarray) -> None:
        """The safety layer (or a STOP) replaced this tick's thrust with ``f``: the observers
        model the force the thrusters are asked for, not the controller's."""
        self._tau_applied = self.allocator.T @ f

    def add_event(self, t: float, kind: str, message: str) -> None:
        """Record an event from outside the stack (the safety layer, the runtime)."""
        self._event(t, kind, message)

    # ----------------------------------------------------------------- planning
    def _route_from(self, pos: np.ndarray, weight: np.ndarray | None = None):
        """``plan_route`` from ``pos`` to the mission's targets on the map as the planner sees
        it now (walls, sensed obstacles, keep-out zones); changes nothing."""
        blocked = self.world.global_blocked()
        zl = self.zone_layers()
        if zl is not None and zl.keep_out is not None:  # grown like walls (docs/zones.md)
            blocked = blocked | zl.global_blocked
        targets = self.mission.targets() if self.mission is not None else self.waypoints
        return plan_route(self.map, pos, targets, self.config, weight=weight, blocked=blocked)

    def preview_route(self) -> np.ndarray | None:
        """The route the first tick of a mission set just now would plan, for showing while
        the timeline is paused (no tick runs then); ``None`` without a position, a mission
        with a route already, or no path. Changes nothing: the tick plans as always."""
        if self.nav is None or self.route is not None or self.mode != Mode.WAITING \
                or self.mission is None or self._given_route is not None \
                or self.mission.current is None or self.mission.current.xy is None:
            return None
        route, _reason = self._route_from(self.nav.eta[:2])
        return None if route is None else route.points.copy()

    def _plan(self, t: float, kind: str, why: str = "") -> bool:
        assert self.nav is not None
        pos = self.nav.eta[:2]
        weight = self.world.local_weight(pos) if kind == "replan" else None
        route, reason = self._route_from(pos, weight)
        self._last_plan_t = t
        if kind == "replan":
            self.replans += 1
            trig = replan_trigger(why)
            self.replans_by_trigger[trig] = self.replans_by_trigger.get(trig, 0) + 1
            self.replan_log.append((float(t), trig, why))
            if len(self.replan_log) > REPLAN_LOG_KEPT:
                del self.replan_log[0]
        if route is None:
            if self.mode != Mode.NO_PATH:
                self._event(t, "no_path", f"holding position: {reason}")
            self.mode = Mode.NO_PATH
            self._no_path_since = t
            self.route = None
            return False
        if self.mode == Mode.NO_PATH:
            self._event(t, "path_found", "a path is open again; resuming the mission")
        self.route = route
        self.los.set_path(route.points, t)
        if self.mission is not None and self.los.path is not None:
            self.mission.planned(route.points, self.los.path)
        self.mode = Mode.FOLLOWING
        because = f" ({why})" if why else ""
        self._event(t, kind, f"{kind}{because}: {len(route.points)} nodes, {route.length_m:.2f} m, "
                    f"{route.expanded} expanded, {route.plan_ms:.1f} ms")
        return True

    def _take_route(self, t: float, pts: np.ndarray) -> None:
        """Follow ``pts`` as the route of the mission (set_mission's ``route``)."""
        self._given_route = None
        seg = np.diff(pts, axis=0)
        length = float(np.hypot(seg[:, 0], seg[:, 1]).sum())
        self.route = Route(pts, np.zeros((0, 2), dtype=np.int64), length, 0, 0.0)
        self.los.set_path(pts, t)
        if self.mission is not None and self.los.path is not None:
            self.mission.planned(pts, self.los.path)
        self.mode = Mode.FOLLOWING
        self._last_plan_t = t
        self._event(t, "plan", f"plan (given route): {len(pts)} nodes, {length:.2f} m")

    def _path_blocked(self, los: LOSOutput, blocked_local: np.ndarray) -> str:
        """First point of the path ahead (within ``blocked_lookahead_m``) in a sensed obstacle:
        a cell of ``blocked_local`` outside the inflated prior and the projected areas.

        The path from the current segment is cut after the last point whose distance along
        it is within the lookahead, densified at a quarter cell (segment i sampled at
        ``p_i + (k / n_i)·seg_i``, k < n_i = max(1, ceil(|seg_i| / (res/4)))) and the samples'
        cells tested: :func:`_first_blocked_sample`, which does this array for array
        arithmetic (the same floats) without the whole route's arrays."""
        route = self.route
        if route is None:
            return ""
        g = self.world.grid
        pts = route.points
        if pts.dtype != np.float64 or not pts.flags.c_contiguous or not pts.flags.writeable:
            # the one signature warmup() compiled (a read-only array would compile another,
            # ~0.9 s, inside a guidance tick)
            pts = np.require(pts, np.float64, ("C", "W"))
        ox, oy = g.origin
        found, px, py = _first_blocked_sample(
            pts, max(0, los.index), float(self.config.replan.blocked_lookahead_m), float(ox),
            float(oy), float(g.resolution), blocked_local, self.world.prior_local,
            self.world.projected)
        if found:
            return f"path ahead blocked at ({px:.2f}, {py:.2f})"
        return ""

    def _replan_reason(self, t: float, los: LOSOutput, sensed_blocked: np.ndarray | None) -> str:
        rc = self.config.replan
        if t - self._last_plan_t < rc.min_interval_s:
            return ""
        if rc.cross_track_m > 0 and abs(los.cross_track_m) > rc.cross_track_m:
            return f"cross-track error {abs(los.cross_track_m):.2f} m > {rc.cross_track_m:g} m"
        if rc.along_track_m > 0 and abs(los.along_track_m) > rc.along_track_m:
            return f"along-track distance {abs(los.along_track_m):.2f} m > {rc.along_track_m:g} m"
        if rc.lookahead_timeout_s > 0 and t - self.los.lookahead_since_s > rc.lookahead_timeout_s:
            return f"lookahead point unchanged for {t - self.los.lookahead_since_s:.1f} s"
        if rc.blocked_path and sensed_blocked is not None:
            return self._path_blocked(los, sensed_blocked)
        return ""

    # ----------------------------------------------------------------- ticks
    def map_changed(self) -> None:
        """The operator changed the virtual obstacles: the next guidance tick draws them from
        the last scan again when no new scan has come (the virtual layer shows what the LIDAR
        would see, and the next scan may be 0.1 s away)."""
        self._map_changed = True

    def _process_scans(self, t: float) -> None:
        again, self._map_changed = self._map_changed, False
        if not self._pending_scans:
            if again and self._last_scan is not None and self.virtual_source is not None:
                ts, pose, scan, dynamic = self._last_scan  # the tracker has had it already
                self.world.insert_scan(pose, scan, ts, self.virtual_source(t), dynamic)
            return
        vmask = self.virtual_source(t) if self.virtual_source is not None else None
        for ts, pose, scan in self._pending_scans:
            seen = scan
            if vmask is not None and vmask.any():
                # the tracker sees the virtual obstacles as the LIDAR would: a moving virtual
                # box is tracked (and predicted, kept out of the static map) like a real one
                seen = dataclasses.replace(scan, ranges=self.world.virtual_returns(pose, scan, vmask))
            dynamic = self._track_scan(ts, pose, seen)
            self.world.insert_scan(pose, scan, ts, vmask, dynamic)
            self._last_scan = (ts, pose, scan, dynamic)
        self._pending_scans.clear()

    def _track_scan(self, ts: float, pose: np.ndarray, scan: Scan) -> np.ndarray | None:
        """Feed the scan's returns to the obstacle tracker; with ``dw.predict_moving`` return
        the beams that hit a tracked *moving* obstacle (kept out of the static map)."""
        cfg = self.config
        n = scan.n
        idx, pts = _returns_of(scan, pose, cfg.lidar.range_min_m, cfg.lidar.range_max_m)
        psi = float(pose[2])
        blind = tuple((psi + a, psi + b) for a, b in scan.blind)
        self.tracks = self.tracker.update(
            ts, pts, pose[:2], static=self.world.prior, blind=blind,
            static_near=self.world.static_near(self.tracker.cfg.static_tolerance_m))
        if not cfg.dw.predict_moving:
            return None
        movers = [tr for tr in self.tracks if tr.speed >= cfg.dw.moving_min_speed_mps]
        if not movers or not idx.size:
            return None
        dyn = np.zeros(n, dtype=bool)
        tol = cfg.tracking.static_tolerance_m + cfg.map.local_inflation_m
        for tr in movers:
            (px, py) = tr.position.tolist()
            _mark_near(pts, idx, px, py, float(tr.radius + tol), dyn)
        return dyn

    def movers(self, t: float) -> np.ndarray:
        """(K, 5) [x, y, vx, vy, radius] of the confirmed moving tracks, predicted to ``t``."""
        return self._movers(t)[0]

    def _movers(self, t: float) -> tuple[np.ndarray, list[int]]:
        dc = self.config.dw
        rows, ids = [], []
        for tr in self.tracks:
            if tr.speed >= dc.moving_min_speed_mps:
                # tr.predict(dt) (position + velocity·dt) on floats, without np.r_: the same
                # IEEE products and sums, one row of floats per mover
                dt = float(max(0.0, t - tr.t))
                (px, py), (vx, vy) = tr.position.tolist(), tr.velocity.tolist()
                rows.append([px + vx * dt, py + vy * dt, vx, vy, tr.radius])
                ids.append(tr.id)
        return np.array(rows, dtype=float).reshape(-1, 5), ids

    def _colregs_rules(self, t: float, nav: NavEstimate, movers: np.ndarray,
                       ids: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """(rule, weight) per mover: the COLREGS action from the encounter tracker
        (rules 13-17) and the urgency weight of the priority below. Actions: head-on → starboard, port to port; give-way → starboard, astern; stand-on and being
        overtaken → keep course and speed until the target is close (rule 17(b): then free
        to act); overtaking → keep clear (the predicted-clearance check alone)."""
        enc = self.encounters.update(t, nav.eta[:2], nav.v_xy, float(nav.eta[2]),
                                     [(i, m[:2], m[2:4]) for i, m in zip(ids, movers)])
        self.encounter_types = {i: e.type for i, e in enc.items() if e.type != "none"}
        act_s = self.config.colregs.stand_on_act_tcpa_s
        rules = np.full(len(ids), RULE_NONE, dtype=np.int8)
        for k, i in enumerate(ids):
            e = enc.get(i)
            if e is None:
                continue
            if e.type == "head_on":
                rules[k] = RULE_HEAD_ON
            elif e.type == "crossing_give_way":
                rules[k] = RULE_GIVE_WAY
            elif e.type in ("crossing_stand_on", "overtaken"):
                # rule 17(b): act only when the give-way vessel's failure to act leaves a
                # close-quarters situation: CPA soon *and* closer than is safe
                unsafe = self.config.vessel.hull_radius_m + float(movers[k, 4]) \
                    + self.config.dw.moving_margin_m + self.config.colregs.stand_on_unsafe_m
                if not (0.0 <= e.tcpa_s <= act_s and e.dcpa_m < unsafe):
                    rules[k] = RULE_STAND_ON
                elif e.type == "crossing_stand_on":
                    rules[k] = RULE_STAND_ON_ACT
        # issue 23 item 2, conflicting obligations (docs/colregs.md, "Several targets"): a
        # vessel that must keep out of the way of one target (head-on, give-way) cannot also
        # keep course and speed for another — the give-way duty comes first, the stand-on
        # duty is suspended (clearance still counts) and only rule 17(c) stays: no alteration
        # to port for a crossing vessel on the own port side
        if np.any((rules == RULE_HEAD_ON) | (rules == RULE_GIVE_WAY)):
            for k, i in enumerate(ids):
                if rules[k] == RULE_STAND_ON:
                    e = enc.get(i)
                    rules[k] = RULE_STAND_ON_ACT if e is not None and e.type == "crossing_stand_on" \
                        else RULE_NONE
        w = np.ones(len(ids))
        tc = np.array([enc[i].tcpa_s if i in enc and rules[k] != RULE_NONE else np.inf
                       for k, i in enumerate(ids)], dtype=float)
        ok = np.isfinite(tc) & (tc > 0.0)
        if ok.sum() > 1:
            # the most imminent obligation first: others weigh 0.5 .. 1 by how much later
            # their closest approach is, so that when every candidate breaks some rule the
            # DW still prefers the one that keeps the most urgent
            t0 = float(tc[ok].min())
            w[ok] = 0.5 + 0.5 * t0 / tc[ok]
        return rules, w

    def guidance_tick(self, t: float) -> GuidanceOutput:
        """Map processing, (re-)planning, LOS and the Dynamic Window; sets the velocity command."""
        nav = self.nav
        cfg = self.config
        hd = cfg.los.heading_rad
        t0 = time.perf_counter()
        self._process_scans(t)
        self._update_known_map(t)
        if cfg.dw.predict_moving and cfg.dw.projection_s > 0:
            mv = self.movers(t)
            if len(mv) or self.world.projected_any:
                self.world.set_projected(mv, cfg.dw.projection_s)
        t1 = time.perf_counter()
        plan_ms = 0.0
        if self.mode == Mode.FAILSAFE and nav is not None and nav.valid \
                and not getattr(nav, "dead_reckoning", False) and not self.faults:
            self._resume(t)
        if nav is not None and nav.valid:
            if self.mode == Mode.WAITING and self._given_route is not None:
                self._take_route(t, self._given_route)
            elif self.mode == Mode.WAITING:
                self._start_mission(t)
            elif self.mode == Mode.NO_PATH and t - self._last_plan_t >= cfg.replan.retry_s:
                self._plan(t, "replan", "retry after no path")
        t2 = time.perf_counter()
        plan_ms += (t2 - t1) * 1e3
        los_ms = dw_ms = 0.0
        out: GuidanceOutput
        if self.mode == Mode.FOLLOWING and nav is not None and nav.valid:
            pos = nav.eta[:2]
            tl = time.perf_counter()
            leg_speed = self.mission.leg_speed() if self.mission is not None else None
            los = self.los.update(pos, t, leg_speed)
            if self.mission is not None and not los.reached:
                skip = self.mission.passed(t, pos, los.index, self.hold_gains.pass_radius_m)
                if skip is not None:  # within a waypoint's own acceptance radius
                    self.los.skip_to(skip, t)
                    los = self.los.update(pos, t, leg_speed)
                stuck = self._no_progress(t, pos)
                if stuck and self._on_blocked(t, nav, stuck) and self.mode == Mode.FOLLOWING:
                    los = self.los.update(pos, t, leg_speed)
            los_ms = (time.perf_counter() - tl) * 1e3
            blocked_local = None
            if not los.reached:
                blocked_local = self.world.local_blocked(pos)
                sensed_blocked = None
                if cfg.replan.blocked_path and self.world.any_sensed():
                    # static sensed obstacles only: a mover's projected area crossing the
                    # path is the DW's business, not a reason to re-plan (_path_blocked
                    # takes the prior's and the projected cells out at the cells it tests)
                    sensed_blocked = blocked_local
                why = self._replan_reason(t, los, sensed_blocked)
                if why:
                    tp = time.perf_counter()
                    if self._plan(t, "replan", why):
                        los = self.los.update(pos, t, leg_speed)
                    plan_ms += (time.perf_counter() - tp) * 1e3
            t3 = time.perf_counter()
            if self.mode != Mode.FOLLOWING:
                out = GuidanceOutput(t, self.mode, np.zeros(2), hd, los,
                                     reason=self.events[-1].message if self.events else "")
            elif los.reached:
                if self.mission is not None:
                    self.mission.arrived(t, pos, float(nav.eta[2]))
                    self._after_item(t, self.mission.status)
                else:
                    self.mode = Mode.REACHED
                    self._event(t, "goal_reached", f"goal reached at ({pos[0]:.2f}, {pos[1]:.2f})")
                out = GuidanceOutput(t, self.mode, np.zeros(2), self._heading(los.heading_d), los)
            elif not cfg.dw.enabled:
                out = GuidanceOutput(t, self.mode, np.asarray(los.velocity_xy, float), los.heading_d, los)
            else:
                out = self._dw_command(t, nav, los, blocked_local)
                dw_ms = (time.perf_counter() - t3) * 1e3
            if self.mission is not None and self.mission.heading is not None:
                out = dataclasses.replace(out, heading_d=self.mission.heading)
        elif self.mode == Mode.TELEOP and nav is not None and nav.valid:
            out = self._teleop_tick(t, nav)
        elif self.mode in (Mode.HOLDING, Mode.PAUSED, Mode.BLOCKED) and nav is not None \
                and nav.valid:
            out = self._hold_tick(t, nav)
        else:
            reason = ""
            if self.mode == Mode.NO_PATH:
                reason = next((e.message for e in reversed(self.events) if e.kind == "no_path"), "")
            elif self.mode == Mode.FAILSAFE:
                reason = next((e.message for e in reversed(self.events) if e.kind == "failsafe_stop"), "")
            out = GuidanceOutput(t, self.mode, np.zeros(2), hd, None, reason=reason)
        scale = float(getattr(nav, "speed_scale", 1.0)) if nav is not None else 1.0
        if scale < 1.0 and self.mode == Mode.FOLLOWING:
            # dead reckoning: slow down while the estimate ages (docs/navigation.md §5)
            why = getattr(nav, "reason", "") or "dead reckoning"
            out = dataclasses.replace(out, velocity_xy=np.asarray(out.velocity_xy) * scale,
                                      reason=f"{why}: speed {100 * scale:.0f} %")
        out = self._blind_slowdown(out, nav)
        out = self._zone_speed_cap(out, nav)
        self.guidance = out
        lat = cfg.loop.guidance_latency_s
        if lat > 0.0:  # the thesis' pipeline: the command arrives an iteration later
            self._latent.append((t + lat, out))
        else:
            self._applied = out
        self.times = TickTimes((t1 - t0) * 1e3, plan_ms, los_ms, dw_ms)
        return out

    def _blind_slowdown(self, out: GuidanceOutput, nav: NavEstimate | None) -> GuidanceOutput:
        """Past the thesis (6.6.3): slower while the command points into a LIDAR blind sector
        (``dw.blind_speed_factor`` within ``dw.blind_margin_deg`` of it)."""
        cfg = self.config
        f = cfg.dw.blind_speed_factor
        sectors = cfg.lidar.blind_sectors_deg
        if f >= 1.0 or not sectors or nav is None or self.mode != Mode.FOLLOWING:
            return out
        if out.dw is not None and getattr(out.dw, "fallback", ""):
            return out  # an evasive move's clearance was predicted at its own speed
        v = np.asarray(out.velocity_xy, dtype=float)
        if not np.hypot(v[0], v[1]) > 1e-6:
            return out
        body = math.atan2(v[1], v[0]) - float(nav.eta[2])
        if not in_sectors(np.array([body]), blind_radians(sectors),
                          math.radians(cfg.dw.blind_margin_deg))[0]:
            return out
        why = f"toward a LIDAR blind sector: speed {100 * f:.0f} %"
        return dataclasses.replace(out, velocity_xy=v * f,
                                   reason=f"{out.reason}; {why}" if out.reason else why)

    def _zone_speed_cap(self, out: GuidanceOutput, nav: NavEstimate | None) -> GuidanceOutput:
        """Inside a speed-limit zone no command is faster than its cap (teleoperation, the
        DW switched off; the DW itself keeps its candidates within it ahead of the zone)."""
        zl = self.zone_layers()
        if zl is None or zl.speed_cap is None or nav is None or not nav.valid:
            return out
        cap = zl.cap_at(nav.eta[:2])
        v = np.asarray(out.velocity_xy, dtype=float)
        sp = float(np.hypot(v[0], v[1]))
        if not sp > cap:
            return out
        why = f"speed-limit zone: {cap:g} m/s"
        return dataclasses.replace(out, velocity_xy=v * (cap / sp),
                                   reason=f"{out.reason}; {why}" if out.reason else why)

    def _heading(self, default: float) -> float:
        m = self.mission
        return default if m is None or m.heading is None else m.heading

    def _start_mission(self, t: float) -> None:
        """First tick with a position after a mission was set: plan, or start holding when
        the first item holds where the vessel is (heading, wait)."""
        m = self.mission
        if self._mission_start is None and self.nav is not None:
            self._mission_start = self.nav.eta[:2].copy()
        if m is None or (m.current is not None and m.current.xy is not None):
            self._plan(t, "plan")
            return
        pos, psi = self._pos_psi()
        m._enter_current(t, pos, psi)
        self._after_item(t, m.status)

    def _no_progress(self, t: float, pos: np.ndarray) -> str:
        """Why the vessel counts as blocked ("" if it does not): the distance to the current
        item has not shrunk by ``mission.progress_m`` for ``mission.no_progress_s``."""
        mc, m = self.config.mission, self.mission
        if m is None or mc.no_progress_s <= 0 or m.current is None or m.current.xy is None:
            return ""
        target = np.asarray(m.current.xy, float)
        d = float(np.hypot(*(target - pos)))
        p = self._prog
        if p is None or p[0] != m.index:
            self._prog = (m.index, d, t)
            if p is not None:
                self._blocked_streak = 0
            return ""
        if d < p[1] - mc.progress_m:
            self._prog = (m.index, d, t)
            self._blocked_streak = 0
            return ""
        if t - p[2] < mc.no_progress_s:
            return ""
        return (f"no progress for {t - p[2]:.0f} s: {d:.2f} m from item {m.index} at "
                f"({target[0]:.2f}, {target[1]:.2f}), less than {mc.progress_m:g} m closer "
                f"than its best {p[1]:.2f} m")

    def _on_blocked(self, t: float, nav: NavEstimate, why: str) -> bool:
        """Do what ``mission.on_blocked`` says; True when a new route was taken."""
        mc, m = self.config.mission, self.mission
        assert m is not None and self._prog is not None
        self._prog = (self._prog[0], self._prog[1], t)  # the next finding is one period on
        self._blocked_streak += 1
        pos, psi = nav.eta[:2], float(nav.eta[2])
        if mc.on_blocked == "replan" and self._blocked_streak <= mc.max_blocked_replans:
            what = f"re-planning ({self._blocked_streak} of {mc.max_blocked_replans})"
            m.blocked = f"{why}; {what}"
            self._event(t, "blocked", f"blocked: {why}; {what}")
            return self._plan(t, "replan", "no progress")
        if mc.on_blocked == "return" and self._mission_start is not None \
                and self._blocked_streak <= mc.max_blocked_replans:
            s = self._mission_start
            what = f"returning to where the mission started ({s[0]:.2f}, {s[1]:.2f})"
            self._event(t, "blocked", f"blocked: {why}; {what}")
            self.mission = MissionState(waypoint_items(s[None, :]), item_started_s=float(t),
                                        blocked=f"{why}; {what}")
            self.waypoints = s[None, :].copy()
            self._prog = None
            return self._plan(t, "plan")
        what = "holding position until the operator resumes, skips or aborts"
        m.block(t, pos, psi, f"{why}; {what}")
        self.mode = Mode.BLOCKED
        self.route = None
        self._event(t, "blocked", f"blocked: {why}; {what}")
        return False

    def _hold_tick(self, t: float, nav: NavEstimate) -> GuidanceOutput:
        """Station keeping (a hold item or a pause): a position loop to the hold point, no
        Dynamic Window (the speeds are a few cm/s; the safety layer still watches)."""
        m = self.mission
        assert m is not None
        pos, psi = nav.eta[:2], float(nav.eta[2])
        v, hd, done = m.hold_command(t, pos, psi, self.config.loop.guidance_period_s,
                                     self.hold_gains)
        err = float(np.hypot(*(m.hold_point - pos)))
        out = GuidanceOutput(t, self.mode, v, hd, None,
                             reason=f"{m.status.value} at item {m.index}: {err:.2f} m off")
        if done and self.mode == Mode.HOLDING:
            m.hold_done(t, pos, psi)
            self._after_item(t, m.status)
        return out

    def _dw_command(self, t: float, nav: NavEstimate, los: LOSOutput,
                    blocked_local: np.ndarray | None) -> GuidanceOutput:
        """The modified DW picks the velocity; LOS gives it the target and the speed."""
        pos = nav.eta[:2]
        g = self.world.grid
        speed = float(np.hypot(*los.velocity_xy))
        # The LOS target seen from the predicted tips: the point on the path the lookahead
        # distance beyond where the tips get to (eq. 6.18's heading term aims each tip at it).
        dc = self.config.dw
        reach = self.config.los.lookahead_m + speed * dc.offset_factor * (dc.accel_phase_s + dc.const_phase_s)
        target = self.los.carrot(pos, reach)
        if blocked_local is None:
            blocked_local = self.world.local_blocked(pos)
        zl = self.zone_layers()
        keep_out = zl is not None and zl.keep_out is not None and not zl.inside_keep_out(pos)
        if keep_out:  # the zone's cells as obstacles (not when the vessel is in it: out first)
            blocked_local = blocked_local | zl.local_blocked
        c = g.world_to_cell(pos)
        # inside a mover's projected area is not "an obstacle came to us": the DW predicts the
        # mover itself, and the escape rule (no move that nears a static obstacle) would forbid
        # every sideways move of a vessel overtaken from astern (issue 23)
        proj = self.world.projected
        escape = bool(g.in_bounds(c) and blocked_local[c[0], c[1]]
                      and not (dc.predict_moving and proj[c[0], c[1]]
                               and not (blocked_local[c[0], c[1]] and not proj[c[0], c[1]])))
        if escape:
            # Already inside the local inflation (an obstacle came to us): every trajectory
            # would "intersect" and the DW would brake for ever.  Check against the hull
            # alone so the candidates that move away stay admissible.
            blocked_local = self.world.local_blocked(pos, margin_m=0.0)
            if keep_out:  # the hull alone, or the zone's own cells when the hull is in that
                blocked_local = blocked_local | (zl.keep_out if zl.cell_in(zl.hull_blocked, pos)
                                                 else zl.hull_blocked)
        movers = rules = weights = None
        if dc.predict_moving:
            movers, ids = self._movers(t)
            if dc.colregs and len(ids):
                rules, weights = self._colregs_rules(t, nav, movers, ids)
            else:
                self.encounter_types = {}
        res = self.dw.evaluate(position=pos, velocity=nav.v_xy, target=target, desired_speed=speed,
                               obstacles=(self.world.occupied_view() | zl.outline if keep_out
                                          else self.world.occupied_view()), blocked=blocked_local,
                               resolution=g.resolution, origin=g.origin, escape=escape,
                               movers=movers, mover_rules=rules,
                               mover_weights=weights,
                               projected=self.world.projected if dc.predict_moving else None,
                               speed_cap=None if zl is None else zl.speed_cap)
        reason = ""
        if res.best < 0:
            self.dw_none_ticks += 1
            reason = "no admissible velocity: braking"
            if t - self._last_dw_event_t > 2.0:
                self._event(t, "dw_none", "Dynamic Window: no admissible velocity, braking")
                self._last_dw_event_t = t
        elif res.fallback == "evade":
            self.dw_none_ticks += 1
            self.dw_evade_ticks += 1
            reason = (f"no admissible velocity: evading at ({res.command[0]:.2f}, "
                      f"{res.command[1]:.2f}) m/s, predicted clearance "
                      f"{res.fallback_clearance_m:.2f} m (braking: {res.brake_clearance_m:.2f} m)")
            if t - self._last_dw_event_t > 2.0:
                self._event(t, "dw_evade", "Dynamic Window: " + reason)
                self._last_dw_event_t = t
        return GuidanceOutput(t, self.mode, np.asarray(res.command, float), los.heading_d, los, res,
                              reason)

    # ----------------------------------------------------------------- failsafe
    def _enter_failsafe(self, t: float, reason: str) -> None:
        self._mode_before_failsafe = self.mode
        self.mode = Mode.FAILSAFE
        self.ref.reset()
        self._v_ref = np.zeros(2)
        if self._failsafe_latched:  # same outage (e.g. a new mission set meanwhile): no new count
            return
        self._failsafe_latched = True
        self.failsafe_stops += 1
        self._event(t, "failsafe_stop", f"failsafe stop: motors off ({reason})")

    def _resume(self, t: float) -> None:
        prev = self._mode_before_failsafe
        self._event(t, "failsafe_resume", "position and devices healthy again: resuming "
                    + ("the mission from the current position" if prev in (Mode.FOLLOWING, Mode.NO_PATH)
                       else f"({prev.value})"))
        self.ref.reset()
        if prev in (Mode.FOLLOWING, Mode.NO_PATH):
            self.mode = Mode.FOLLOWING
            self._plan(t, "replan", "resuming after a failsafe stop")
        else:
            self.mode = prev

    def _watch_navigation(self, t: float, nav: NavEstimate) -> None:
        """Events for source switching and dead reckoning; the failsafe stop."""
        health = getattr(nav, "health", None) or {}
        if nav.valid or self._source_ok:
            for n, h in health.items():
                ok = bool(h.get("ok"))
                was = self._source_ok.get(n)
                if was is not None and was != ok:
                    if ok:
                        self._event(t, "source_in", f"{n} back in the fusion")
                    else:
                        self._event(t, "source_out", f"{n} switched out ({h.get('reason', '')})")
                self._source_ok[n] = ok
        dr = bool(getattr(nav, "dead_reckoning", False))
        if dr and not self._dead_reckoning and nav.valid:
            self._event(t, "dead_reckoning", "no position source: dead reckoning, slowing down")
        elif self._dead_reckoning and not dr and nav.valid:
            self._event(t, "position_back", "position fix again: dead reckoning over")
        self._dead_reckoning = dr
        if nav.valid and not self.faults:
            self._failsafe_latched = False
        if getattr(nav, "failsafe", False) and self.mode not in (Mode.FAILSAFE, Mode.IDLE):
            self._enter_failsafe(t, getattr(nav, "reason", "") or "no position")

    def _watch_devices(self, t: float, frame: SensorFrame) -> None:
        """Device faults: the backend's own list plus a scan watchdog — once a LIDAR has
        delivered scans, none for ``navigation.scan_timeout_s`` is a fault (the DW is blind)."""
        faults = list(frame.faults)
        if frame.scan_new and frame.scan is not None:
            self._last_scan_seen_t = t
        last = self._last_scan_seen_t
        if last is not None and t - last > self.config.navigation.scan_timeout_s:
            faults.append(f"lidar: no scan for {self.config.navigation.scan_timeout_s:g} s")
        new = tuple(faults)
        if new != self.faults:
            old_dev = {f.split(":")[0] for f in self.faults}
            new_dev = {f.split(":")[0] for f in new}
            for f in new:
                if f.split(":")[0] not in old_dev:
                    self._event(t, "device_fault", f)
            for d in sorted(old_dev - new_dev):
                self._event(t, "device_ok", f"{d}: healthy again")
        self.faults = new

    # ----------------------------------------------------------------- in-loop SLAM
    def _slam_step(self, t: float, frame: SensorFrame) -> np.ndarray | None:
        """Run the scan-matching SLAM on a new scan; the sample for the fusion (NaN when the
        scan was rejected), or None when there is no new scan / no SLAM yet.

        It starts at the first fused pose (or the first motion-capture pose), on the
        a-priori map when there is one and ``slam.redeploy`` (thesis 5.1.4): so its frame
        is the world frame from the start and no on-line frame conversion is needed."""
        if not (frame.scan_new and frame.scan is not None):
            return None
        cfg = self.config
        scan = Scan.of(frame.scan, cfg.lidar, frame.scan_t)
        if self.slam is None:
            start = None
            if self.nav is not None and self.nav.valid:
                start = self.nav.eta
            elif frame.pose is not None and np.all(np.isfinite(frame.pose)):
                start = frame.pose
            if start is None:
                return None
            prior = self.world.prior if cfg.slam.redeploy and (self.world.prior.data >= 0).any() \
                and self.world.prior.occupied().any() else None
            if cfg.navigation.slam == "graph":
                sc = cfg.slam
                gcfg = GraphConfig(submap_scans=sc.graph_submap_scans,
                                   loop_every=sc.graph_loop_every,
                                   loop_min_age_scans=sc.graph_loop_min_age_scans,
                                   loop_search_radius_m=sc.graph_loop_search_m,
                                   loop_search_max_m=sc.graph_loop_search_m,
                                   odom_sigma_m=sc.graph_odom_sigma_m,
                                   odom_sigma_rad=0.2 * sc.graph_odom_sigma_m,
                                   loop_min_constraint=sc.graph_loop_min_constraint,
                                   # a submap holds what the LIDAR saw from ~1 m of track
                                   submap_size_m=2.0 * cfg.lidar.range_max_m + 4.0)
                self.slam = GraphSLAM(sc, gcfg, initial_pose=np.asarray(start, float),
                                      prior=prior, submit=self.slam_submit)
            else:
                self.slam = HectorSLAM(cfg.slam, initial_pose=np.asarray(start, float), prior=prior)
            self._event(t, "slam_start", "SLAM started " + ("on the a-priori map" if prior is not None
                                                             else "on an empty map")
                        + f" at ({start[0]:.2f}, {start[1]:.2f}, {np.degrees(start[2]):.0f}°)")
        ts = frame.scan_t if np.isfinite(frame.scan_t) else t
        guess = None
        nav = self.nav
        # independent on a known map (redeployed); a SLAM mapping from nothing (the survey)
        # keeps the fused seed, so its map is built in the motion-capture frame
        own = self._slam_own_motion(ts) if cfg.slam.guess_motion == "own" \
            and self.slam.has_prior else None
        if cfg.slam.navigation_guess and own is not None:
            guess = own
        elif cfg.slam.navigation_guess and nav is not None and nav.valid:
            # the navigation's estimate at the scan (the role odometry plays): what the scan
            # cannot fix (the basin's middle, end walls beyond range) follows the vessel
            dt = ts - (self._t_last_control if self._t_last_control is not None else ts)
            guess = nav.eta + np.array([nav.v_xy[0] * dt, nav.v_xy[1] * dt,
                                        float(getattr(nav, "r", 0.0)) * dt])
        res = self.slam.update(scan.angles(), scan.ranges, ts, guess=guess)
        self._slam_t = ts
        self.slam_result = res
        if not res.matched:
            self.slam_pose = None
            return np.full(3, np.nan)
        self.slam_pose = res.pose.copy()
        self._slam_pose_t = ts
        if frame.pose is not None and np.all(np.isfinite(frame.pose)):
            off = res.pose[:2] - frame.pose[:2]
            self._slam_offset = off
            if self._slam_offset0 is None:
                self._slam_offset0 = off.copy()
        return res.pose.copy()

    def _slam_own_motion(self, ts: float) -> np.ndarray | None:
        """Issue 19 item 5: the SLAM's own previous pose moved by what the SLAM's own source
        observer (fed by SLAM poses and the thrust model only) predicts until ``ts`` — the
        seed of the next match; None before the SLAM has a pose and its observer has
        started. Not the fused estimate: along a direction the scan cannot fix, the SLAM
        then carries its own dead reckoning, and eq. 6.35-6.36 can see motion capture drift
        there."""
        nv = self.navigator
        obs = nv.source_observers.get("slam") if nv is not None else None
        if obs is None or self.slam is None or self._slam_pose_t is None \
                or not nv._tracks["slam"].started:
            return None
        st = obs.state
        dt = max(0.0, ts - self._slam_pose_t)  # since the SLAM's last accepted match
        v = st.v_xy
        return self.slam.pose + np.array([v[0] * dt, v[1] * dt, float(st.nu[2]) * dt])

    def _update_known_map(self, t: float) -> None:
        """Thesis 6.6.2: unknown cells of the known map, within the LIDAR's range, from the
        redeployed SLAM map, while both guards hold: the SLAM–mocap offset stays within
        ``slam.offset_guard_m`` of its first value, and no fusion source is switched out
        (``slam.source_guard``). docs/slam.md, "The known-map update"."""
        sc = self.config.slam
        if self.slam is None or sc.known_map_update_s <= 0 \
                or t - self._last_known_update_t < sc.known_map_update_s:
            return
        self._last_known_update_t = t
        if self._slam_offset is None or self._slam_offset0 is None or self.nav is None \
                or not self.nav.valid:
            return
        held = ""
        drift = float(np.hypot(*(self._slam_offset - self._slam_offset0)))
        if sc.offset_guard_m > 0 and drift > sc.offset_guard_m:
            held = f"SLAM–mocap offset drifted {drift:.2f} m (guard 1)"
        health = getattr(self.nav, "health", None) or {}
        out = sorted(k for k, h in health.items() if not h.get("ok"))
        if not held and sc.source_guard and out:
            held = f"{', '.join(out)} switched out of the fusion (guard 2)"
        if held.split("(")[-1] != self._known_map_held.split("(")[-1]:  # a guard trips / lifts
            self._known_map_held = held
            if held:
                self._event(t, "known_map_held", "known-map update held: " + held)
        if held:
            return
        keep = [(*tr.position, tr.radius + sc.known_map_track_margin_m) for tr in self.tracks
                if tr.confirmed] if sc.known_map_track_margin_m > 0 else []
        g = self.world.grid
        hs = self.slam.fe if isinstance(self.slam, GraphSLAM) else self.slam
        vals = slam_cells(hs.level_logodds(0), hs.origin, float(hs._ress[0]),
                          g, sc.known_map_explored_logodds, self.nav.eta[:2],
                          self.config.lidar.range_max_m, np.array(keep, float).reshape(-1, 3))
        before = self.world.prior.data.copy()
        filled = self.world.extend_prior(vals, revisable=not sc.known_map_write_once)
        if filled:
            self.slam_map_updates += 1
            after = self.world.prior.data
            occ = (after > OCCUPIED_THRESHOLD) & (before <= OCCUPIED_THRESHOLD)
            cleared = (after <= OCCUPIED_THRESHOLD) & (before > OCCUPIED_THRESHOLD)
            def centres(mask: np.ndarray) -> list:
                ii, jj = np.nonzero(mask)
                xy = np.c_[g.origin[0] + (ii + 0.5) * g.resolution,
                           g.origin[1] + (jj + 0.5) * g.resolution]
                return np.round(xy[:100], 2).tolist()

            n_occ, n_clr = int(occ.sum()), int(cleared.sum())
            self.known_map_writes.append({"t": round(t, 3), "cells": filled, "occupied": n_occ,
                                          "cleared": n_clr, "occupied_xy": centres(occ),
                                          "cleared_xy": centres(cleared)})
            if len(self.known_map_writes) > 2000:  # a long live run: keep the newest
                del self.known_map_writes[0]
            self._event(t, "known_map_update", f"known map extended from the SLAM map: "
                        f"{filled} cells, {n_occ} marked occupied, {n_clr} cleared")

    def estimate(self, t: float, frame: SensorFrame) -> NavEstimate:
        """Feed the newest measurements to the estimator (every control tick); queue scans
        for the next guidance tick's map processing."""
        pose = frame.pose if frame.pose_new else None
        self._watch_devices(t, frame)
        if self.navigator is not None:
            slam = None
            mode = self.config.navigation.slam
            if mode in ("hector", "graph"):
                slam = self._slam_step(t, frame)
            elif mode == "backend" and frame.slam_new:
                # a new SLAM sample; None from the SLAM = "no pose" (NaN)
                slam = frame.slam_pose if frame.slam_pose is not None else np.full(3, np.nan)
            self.nav = self.navigator.update_sources(t, pose, slam, self._tau_applied)
            self._watch_navigation(t, self.nav)
        else:
            self.nav = self.estimator.update(t, pose, self._tau_applied)
        if self.faults and self.mode not in (Mode.FAILSAFE, Mode.IDLE):
            self._enter_failsafe(t, "; ".join(self.faults))
        if frame.scan_new and frame.scan is not None and self.nav.valid:
            self._pending_scans.append((frame.scan_t, self.nav.eta.copy(),
                                        Scan.of(frame.scan, self.config.lidar, frame.scan_t)))
            if len(self._pending_scans) > 20:
                del self._pending_scans[0]
        return self.nav

    def control(self, t: float) -> np.ndarray:
        """Filter the velocity reference, control, allocate. Returns thrust f (3,) [N]."""
        nav = self.nav
        dt = 0.0 if self._t_last_control is None else max(0.0, t - self._t_last_control)
        self._t_last_control = t
        if self.config.loop.guidance_latency_s > 0.0:
            while self._latent and self._latent[0][0] <= t + 1e-9:
                self._applied = self._latent.pop(0)[1]
        if nav is None or not nav.valid or self.mode == Mode.FAILSAFE:
            self._tau = np.zeros(3)
            self._tau_applied = np.zeros(3)
            self._f = np.zeros(3)
            return self._f
        g = self._applied if self.config.loop.guidance_latency_s > 0.0 else self.guidance
        v_cmd = g.velocity_xy if g is not None else np.zeros(2)
        psi_d = g.heading_d if g is not None else self.config.los.heading_rad
        if self.mode == Mode.TELEOP and self._teleop_stale(t):
            # the dead-man at the control rate: not a guidance tick (0.2 s) later
            v_cmd = np.zeros(2)
            psi_d = self._teleop_psi if self._teleop_psi is not None else float(nav.eta[2])
            if g is not None and np.any(g.velocity_xy != 0.0):
                self.guidance = GuidanceOutput(t, Mode.TELEOP, np.zeros(2), psi_d, None,
                                               reason="teleop: dead-man (no command)")
        self._v_ref = self.ref.update(v_cmd, dt)
        tau = self.controller.update(self._v_ref, psi_d, nav.eta, nav.v_xy, nav.r)
        f = self.allocator.allocate(tau)
        f0, f1, f2 = f.tolist()
        if not (math.isfinite(f0) and math.isfinite(f1) and math.isfinite(f2)):
            f = np.zeros(3)
        self._tau = tau
        self._tau_applied = self.allocator.T @ f  # what the thrusters are asked for (saturated)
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
            waypoints=self.waypoints.copy(), replans=self.replans, map_version=self.world.version,
            times=self.times, events=tuple(self.events[-50:]),
            weights=dict(getattr(self.nav, "weights", None) or {}),
            health={k: dict(v) for k, v in (getattr(self.nav, "health", None) or {}).items()},
            failsafe_stops=self.failsafe_stops, faults=self.faults,
            tracks=tuple(self.tracks),
            slam_pose=None if self.slam_pose is None else self.slam_pose.copy(),
            events_total=self.events_total,
            fusion_ticks=self.navigator.fusion_ticks if self.navigator is not None else 0,
            fusion=self.navigator.last_fusion if self.navigator is not None else None,
            mission=None if self.mission is None else self.mission.progress(
                self._t_last_control or 0.0, None if self.nav is None else self.nav.eta[:2]),
            zones=self.zones,
        )
