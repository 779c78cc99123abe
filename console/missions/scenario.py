"""Scenario files (DESIGN.md §5): TOML describing map, start, goal, time limit, obstacles.

Every key is checked: an unknown key, a wrong type, a goal outside the map or a start
inside an obstacle raises :class:`ScenarioError` with a one-line message that names the
file and the key.  Relative paths inside a scenario are relative to the scenario file.

Project keys on top of DESIGN.md §5:

* ``description`` (str) — shown by ``usv-console suite`` and the console's scenario picker.
* ``seed`` (int) — default seed when ``--seed`` is not given.
* ``[config]`` — overrides of :class:`console.config.Config`, e.g. ``[config.los]
  speed_mps = 0.25``; checked like a config file.
* obstacle ``name`` (str) and ``heading`` (box rotation, rad).
* ``[sensors]`` — scripted sensor faults (:class:`SensorFaults`)::

      [sensors]
      mocap_freezes = [[30.0, 40.0]]     # zero-order hold (Qualisys lost the markers)
      mocap_nan = [[50.0, 52.0]]         # NaN packets
      [sensors.slam]                     # the simulated SLAM pose (sim/slam_sim.py)
      enabled = true                     # default true
      noise_m = 0.02                     # default 2 cm
      noise_rad = 0.01                   # default 0.01 rad
      drift_mps = [0.0, 0.0]             # constant drift of the SLAM error
      dropouts = [[60.0, 65.0]]          # no SLAM pose
      [[sensors.slam.jumps]]             # persistent offset from at_s on
      at_s = 20.0
      offset = [0.5, 0.0, 0.0]           # dx, dy [m], dpsi [rad]

  Intervals are half-open [t0, t1) in simulated seconds, 0 <= t0 < t1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from console.config import (Bound, Config, ConfigError, apply_profile, check_number, config_from_dict,
                            parse_toml)
from console.gnc.grid import MapError, OccupancyGrid
from console.missions.maps import builtin_map
from console.missions.obstacles import Obstacle, ObstacleWorld, VelocityChange



class ScenarioError(ValueError):
    """A scenario is malformed; the message is one line naming the file and the key."""


# Bounds of the scenario's own numbers (docs/decisions.md, "Config bounds"): the basin is
# tens of metres, its obstacles are pushed by hand, and the run and everything it draws
# per tick must stay finite.  [config] is bounded by console.config.
COORD_M = Bound(-1e4, 1e4)
"""Any x, y in the world frame [m] (start and goals must also lie inside the map)."""
ANGLE_RAD = Bound(-2 * math.pi, 2 * math.pi)
SIZE_M = Bound(0.0, 100.0, "lo")
"""Circle radius, box width and height [m]."""
SPEED_MPS = Bound(-10.0, 10.0)
"""Each component of an obstacle's velocity [m/s] (the vessel does 0.2)."""
TIME_S = Bound(0.0, 86400.0)
"""Any time within a run: velocity changes, sensor-fault intervals, SLAM jumps [s]."""
TIME_LIMIT_S = Bound(0.0, 86400.0, "lo")
"""Simulated length of a run: one day at most (a run goes 7x real time headless) [s]."""
NOISE_M = Bound(0.0, 10.0)
NOISE_RAD = Bound(0.0, math.pi)
DRIFT_MPS = Bound(-1.0, 1.0)
OFFSET_M = Bound(-100.0, 100.0)
MAX_OBSTACLES = 256
"""Each one is rasterised into the map every tick."""
MAX_POLYGON_POINTS = 256
MAX_WAYPOINTS = 1000
MAX_EVENTS = 1000
"""Velocity changes of one obstacle; intervals of one sensor-fault list; SLAM jumps."""


@dataclass(frozen=True)
class SlamJump:
    """A persistent offset [dx, dy, dψ] added to the SLAM pose from ``at_s`` on."""

    at_s: float
    offset: tuple[float, float, float]


@dataclass(frozen=True)
class SlamFaults:
    """Parameters of the simulated SLAM (scenario ``[sensors.slam]``)."""

    enabled: bool = True
    """False: the vessel has no SLAM pose at all (``slam_pose`` stays None)."""
    noise_m: float = 0.02
    """Standard deviation of the x and y noise [m]."""
    noise_rad: float = 0.01
    """Standard deviation of the heading noise [rad]."""
    drift_mps: tuple[float, float] = (0.0, 0.0)
    """Constant drift velocity of the position error [m/s]."""
    dropouts: tuple[tuple[float, float], ...] = ()
    """Half-open intervals [t0, t1) with no pose [s]."""
    jumps: tuple[SlamJump, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class SensorFaults:
    """Scripted sensor faults of a scenario (``[sensors]``); the default is none, SLAM on."""

    mocap_freezes: tuple[tuple[float, float], ...] = ()
    """Motion-capture zero-order-hold intervals [t0, t1) [s] (sim.mocap freezes)."""
    mocap_nan: tuple[tuple[float, float], ...] = ()
    """Motion-capture NaN intervals [t0, t1) [s]."""
    slam: SlamFaults = field(default_factory=SlamFaults)
    """The simulated SLAM pose source and its faults (sim.slam_sim)."""


@dataclass(frozen=True)
class Disturbance:
    """Environmental forces on the simulated vessel (``[disturbance]``; Fossen 2011 ch. 8
    and 10): a constant, irrotational current, a constant wind-like drift force, and gusts
    on top of it (per world axis a first-order Gauss-Markov process, seeded by the run)."""

    current_mps: tuple[float, float] = (0.0, 0.0)
    """Water velocity in the world frame [m/s]."""
    drift_force_n: tuple[float, float] = (0.0, 0.0)
    """Mean wind-like force on the hull, world frame [N]."""
    gust_std_n: float = 0.0
    """Standard deviation of the gust force on each world axis [N]."""
    gust_tau_s: float = 5.0
    """Correlation time of the gusts [s]."""

    @property
    def active(self) -> bool:
        return any(self.current_mps) or any(self.drift_force_n) or self.gust_std_n > 0.0


CURRENT_MPS = Bound(-2.0, 2.0)
FORCE_N = Bound(-50.0, 50.0)
GUST_TAU_S = Bound(0.0, 3600.0, "lo")


@dataclass(frozen=True, eq=False)
class Scenario:
    name: str
    truth_map: OccupancyGrid
    """The static world as it really is (walls), before obstacles are added."""
    prior_map: OccupancyGrid
    """What the vessel knows a priori: the map (if ``known``) plus ``in_map`` obstacles."""
    start: np.ndarray
    """(3,) start pose [x, y, psi]."""
    waypoints: np.ndarray
    """(k, 2) goal positions in order; the last is the goal."""
    time_limit_s: float
    obstacles: tuple[Obstacle, ...]
    config: Config
    map_known: bool = True
    seed: int = 0
    description: str = ""
    source: str = "<dict>"
    raw: Mapping[str, Any] = field(default_factory=dict)
    sensors: SensorFaults = field(default_factory=SensorFaults)
    items: tuple | None = None
    """Mission items (console/gnc/mission.py ``MissionItem``) of ``goal.items``; None when the
    goal is a position or a waypoint list (``waypoints`` holds the items' positions)."""
    disturbance: Disturbance = field(default_factory=Disturbance)
    """Current, drift force and gusts of ``[disturbance]`` (the simulator's, every profile)."""
    zones: tuple = ()
    """Keep-out and speed-limit zones of ``[[zones]]`` (console/gnc/zones.py ``Zone``)."""

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]

    @property
    def moving_obstacles(self) -> tuple[Obstacle, ...]:
        return tuple(o for o in self.obstacles if o.moving)

    def world(self) -> ObstacleWorld:
        return ObstacleWorld(self.obstacles)


# ------------------------------------------------------------------------------ helpers
def _err(src: str, key: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{src}: {key}: {msg}" if key else f"{src}: {msg}")


def _check_keys(d: Mapping[str, Any], allowed: set[str], src: str, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            key = f"{prefix}.{k}" if prefix else k
            raise _err(src, key, f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _table(d: Mapping[str, Any], key: str, src: str, prefix: str = "", required: bool = True) -> dict:
    full = f"{prefix}.{key}" if prefix else key
    if key not in d:
        if required:
            raise _err(src, full, "missing table")
        return {}
    v = d[key]
    if not isinstance(v, dict):
        raise _err(src, full, f"expected a table, got {type(v).__name__}")
    return v


def _number(v: Any, src: str, key: str, bound: Bound) -> float:
    try:
        return check_number(v, bound, key)
    except ConfigError as e:
        raise ScenarioError(f"{src}: {e}") from None


def _vec(v: Any, n: int, src: str, key: str, *bounds: Bound) -> tuple[float, ...]:
    """``n`` numbers, the i-th within ``bounds[i]`` (the last bound repeats)."""
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise _err(src, key, f"expected a list of {n} numbers, got {_short(v)}")
    return tuple(_number(x, src, f"{key}[{i}]", bounds[min(i, len(bounds) - 1)])
                 for i, x in enumerate(v))


def _list(v: Any, src: str, key: str, max_len: int, what: str) -> list:
    if not isinstance(v, list):
        raise _err(src, key, f"expected {what}, got {_short(v)}")
    if len(v) > max_len:
        raise _err(src, key, f"at most {max_len} entries, got {len(v)}")
    return v


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _bool(v: Any, src: str, key: str) -> bool:
    if not isinstance(v, bool):
        raise _err(src, key, f"expected true or false, got {v!r}")
    return v


def _str(v: Any, src: str, key: str) -> str:
    if not isinstance(v, str):
        raise _err(src, key, f"expected a string, got {type(v).__name__}")
    return v


_OBSTACLE_KEYS = {
    "kind", "center", "radius", "size", "heading", "points", "velocity", "in_map", "virtual",
    "changes", "name",
}


def _parse_obstacle(d: Any, src: str, key: str) -> Obstacle:
    if not isinstance(d, dict):
        raise _err(src, key, "expected a table")
    _check_keys(d, _OBSTACLE_KEYS, src, key)
    kind = _str(d.get("kind", ""), src, f"{key}.kind")
    if kind not in ("box", "circle", "polygon"):
        raise _err(src, f"{key}.kind", f"must be box, circle or polygon, got {kind!r}")
    radius = 0.0
    size = (0.0, 0.0)
    heading = 0.0
    points: tuple[tuple[float, float], ...] = ()
    if kind == "polygon":
        if "points" not in d:
            raise _err(src, f"{key}.points", "a polygon needs points = [[x, y], ...]")
        raw = d["points"]
        if not isinstance(raw, list) or not 3 <= len(raw) <= MAX_POLYGON_POINTS:
            n = len(raw) if isinstance(raw, list) else _short(raw)
            raise _err(src, f"{key}.points",
                       f"needs 3 to {MAX_POLYGON_POINTS} [x, y] points, got {n}")
        pts = np.array([_vec(p, 2, src, f"{key}.points[{i}]", COORD_M) for i, p in enumerate(raw)])
        if "center" in d:
            raise _err(src, f"{key}.center", "a polygon is placed by its points; drop center")
        c = pts.mean(axis=0)
        area = 0.5 * abs(np.dot(pts[:, 0], np.roll(pts[:, 1], 1)) - np.dot(pts[:, 1], np.roll(pts[:, 0], 1)))
        if area <= 1e-9:
            raise _err(src, f"{key}.points", "polygon has zero area")
        center = (float(c[0]), float(c[1]))
        points = tuple((float(p[0] - c[0]), float(p[1] - c[1])) for p in pts)
        for k in ("radius", "size", "heading"):
            if k in d:
                raise _err(src, f"{key}.{k}", "not used by a polygon")
    else:
        if "center" not in d:
            raise _err(src, f"{key}.center", f"a {kind} needs center = [x, y]")
        center = _vec(d["center"], 2, src, f"{key}.center", COORD_M)  # type: ignore[assignment]
        if "points" in d:
            raise _err(src, f"{key}.points", f"not used by a {kind}")
        if kind == "circle":
            if "radius" not in d:
                raise _err(src, f"{key}.radius", "a circle needs radius")
            radius = _number(d["radius"], src, f"{key}.radius", SIZE_M)
            for k in ("size", "heading"):
                if k in d:
                    raise _err(src, f"{key}.{k}", "not used by a circle")
        else:
            if "size" not in d:
                raise _err(src, f"{key}.size", "a box needs size = [w, h]")
            size = _vec(d["size"], 2, src, f"{key}.size", SIZE_M)  # type: ignore[assignment]
            heading = _number(d.get("heading", 0.0), src, f"{key}.heading", ANGLE_RAD)
            if "radius" in d:
                raise _err(src, f"{key}.radius", "not used by a box")
    velocity = _vec(d.get("velocity", [0.0, 0.0]), 2, src, f"{key}.velocity", SPEED_MPS)
    changes = []
    raw_changes = _list(d.get("changes", []), src, f"{key}.changes", MAX_EVENTS,
                        "[[obstacles.changes]] tables")
    for j, ch in enumerate(raw_changes):
        ck = f"{key}.changes[{j}]"
        if not isinstance(ch, dict):
            raise _err(src, ck, "expected a table")
        _check_keys(ch, {"at_s", "velocity"}, src, ck)
        if "at_s" not in ch or "velocity" not in ch:
            raise _err(src, ck, "needs at_s and velocity")
        at = _number(ch["at_s"], src, f"{ck}.at_s", TIME_S)
        v = _vec(ch["velocity"], 2, src, f"{ck}.velocity", SPEED_MPS)
        changes.append(VelocityChange(at, v))  # type: ignore[arg-type]
    changes.sort(key=lambda c: c.at_s)
    in_map = _bool(d.get("in_map", False), src, f"{key}.in_map")
    virtual = _bool(d.get("virtual", False), src, f"{key}.virtual")
    name = _str(d.get("name", ""), src, f"{key}.name")
    return Obstacle(
        kind=kind, center=center, radius=radius, size=size, heading_rad=heading,  # type: ignore[arg-type]
        points=points, velocity=velocity, changes=tuple(changes), in_map=in_map,  # type: ignore[arg-type]
        virtual=virtual, name=name,
    )


def _intervals(v: Any, src: str, key: str) -> tuple[tuple[float, float], ...]:
    _list(v, src, key, MAX_EVENTS, "a list of [t0, t1] intervals")
    out = []
    for i, iv in enumerate(v):
        t0, t1 = _vec(iv, 2, src, f"{key}[{i}]", TIME_S)
        if t0 < 0 or t1 <= t0:
            raise _err(src, f"{key}[{i}]", f"need 0 <= t0 < t1, got [{t0:g}, {t1:g}]")
        out.append((t0, t1))
    return tuple(sorted(out))


_SENSOR_KEYS = {"mocap_freezes", "mocap_nan", "slam"}
_SLAM_KEYS = {"enabled", "noise_m", "noise_rad", "drift_mps", "dropouts", "jumps"}


def _parse_sensors(d: Mapping[str, Any], src: str) -> SensorFaults:
    s = _table(d, "sensors", src, required=False)
    _check_keys(s, _SENSOR_KEYS, src, "sensors")
    freezes = _intervals(s.get("mocap_freezes", []), src, "sensors.mocap_freezes")
    nans = _intervals(s.get("mocap_nan", []), src, "sensors.mocap_nan")
    sl = _table(s, "slam", src, "sensors", required=False)
    _check_keys(sl, _SLAM_KEYS, src, "sensors.slam")
    base = SlamFaults()
    enabled = _bool(sl.get("enabled", base.enabled), src, "sensors.slam.enabled")
    noise_m = _number(sl.get("noise_m", base.noise_m), src, "sensors.slam.noise_m", NOISE_M)
    noise_rad = _number(sl.get("noise_rad", base.noise_rad), src, "sensors.slam.noise_rad",
                        NOISE_RAD)
    drift = _vec(sl.get("drift_mps", list(base.drift_mps)), 2, src, "sensors.slam.drift_mps",
                 DRIFT_MPS)
    dropouts = _intervals(sl.get("dropouts", []), src, "sensors.slam.dropouts")
    raw_jumps = _list(sl.get("jumps", []), src, "sensors.slam.jumps", MAX_EVENTS,
                      "[[sensors.slam.jumps]] tables")
    jumps = []
    for j, jd in enumerate(raw_jumps):
        jk = f"sensors.slam.jumps[{j}]"
        if not isinstance(jd, dict):
            raise _err(src, jk, "expected a table")
        _check_keys(jd, {"at_s", "offset"}, src, jk)
        if "at_s" not in jd or "offset" not in jd:
            raise _err(src, jk, "needs at_s and offset = [dx, dy, dpsi]")
        at = _number(jd["at_s"], src, f"{jk}.at_s", TIME_S)
        jumps.append(SlamJump(at, _vec(jd["offset"], 3, src, f"{jk}.offset", OFFSET_M, OFFSET_M,
                                       ANGLE_RAD)))  # type: ignore[arg-type]
    jumps.sort(key=lambda x: x.at_s)
    slam = SlamFaults(enabled=enabled, noise_m=noise_m, noise_rad=noise_rad,
                      drift_mps=drift, dropouts=dropouts, jumps=tuple(jumps))  # type: ignore[arg-type]
    return SensorFaults(mocap_freezes=freezes, mocap_nan=nans, slam=slam)


_TOP_KEYS = {"name", "description", "time_limit_s", "seed", "map", "start", "goal", "obstacles", "config",
             "sensors", "profile", "disturbance", "zones"}


def scenario_from_dict(d: Mapping[str, Any], *, source: str = "<dict>", base_dir: Path | None = None,
                       base_config: Config | None = None, profile: str | None = None) -> Scenario:
    """``profile`` (``--profile``) wins over the file's ``[profile] name``; the profile is
    applied first, the file's ``[config]`` on top of it."""
    src = source
    _check_keys(d, _TOP_KEYS, src, "")
    ptab = _table(d, "profile", src, required=False)
    _check_keys(ptab, {"name"}, src, "profile")
    prof = profile if profile is not None else ptab.get("name")
    if prof is not None:
        try:
            base_config = apply_profile(prof, base_config)
        except ConfigError as e:
            raise _err(src, "profile.name", str(e).removeprefix("profile.name: ")) from None
    name = _str(d.get("name", Path(source).stem), src, "name")
    description = _str(d.get("description", ""), src, "description")
    time_limit = _number(d.get("time_limit_s", 300.0), src, "time_limit_s", TIME_LIMIT_S)
    seed_v = d.get("seed", 0)
    if isinstance(seed_v, bool) or not isinstance(seed_v, int) or seed_v < 0:
        raise _err(src, "seed", f"expected a non-negative integer, got {seed_v!r}")

    # ---------------------------------------------------------------- config overrides
    try:
        cfg = config_from_dict(_table(d, "config", src, required=False), base_config)
    except ConfigError as e:
        raise _err(src, "config", str(e)) from None

    # ---------------------------------------------------------------- map
    m = _table(d, "map", src)
    _check_keys(m, {"builtin", "file", "known", "slam_survey", "unknown"}, src, "map")
    if ("builtin" in m) == ("file" in m):
        raise _err(src, "map", "give exactly one of builtin = NAME or file = PATH")
    try:
        if "builtin" in m:
            grid = builtin_map(_str(m["builtin"], src, "map.builtin"))
        else:
            p = Path(_str(m["file"], src, "map.file"))
            if not p.is_absolute():
                p = (base_dir or Path.cwd()) / p
            grid = OccupancyGrid.load(p)
    except MapError as e:
        raise _err(src, "map", str(e)) from None
    known = _bool(m.get("known", True), src, "map.known")
    survey = _bool(m.get("slam_survey", False), src, "map.slam_survey")
    if survey and not known:
        raise _err(src, "map.slam_survey", "needs known = true (the survey *is* the known map)")
    unknown_regions = _unknown_regions(m.get("unknown", []), grid, known, src)

    # ---------------------------------------------------------------- start / goal
    st = _table(d, "start", src)
    _check_keys(st, {"pose"}, src, "start")
    if "pose" not in st:
        raise _err(src, "start.pose", "missing (pose = [x, y, psi])")
    start = np.array(_vec(st["pose"], 3, src, "start.pose", COORD_M, COORD_M, ANGLE_RAD))
    g = _table(d, "goal", src)
    _check_keys(g, {"position", "waypoints", "items"}, src, "goal")
    if sum(k in g for k in ("position", "waypoints", "items")) != 1:
        raise _err(src, "goal", "give exactly one of position = [x, y], waypoints = [[x, y], ...] "
                   "or items = [{kind = ...}, ...]")
    items = None
    if "items" in g:
        from console.gnc.mission import MissionError, item_points, items_of

        try:
            items = items_of(g["items"])
        except MissionError as e:
            raise _err(src, "goal.items", str(e)) from None
        wps = item_points(items)
        if len(wps) == 0:
            raise _err(src, "goal.items", "needs at least one waypoint or station_keep item "
                       "(the goal)")
        wkey = [f"goal.items[{i}].xy" for i, it in enumerate(items) if it.xy is not None]
    elif "position" in g:
        wps = np.array([_vec(g["position"], 2, src, "goal.position", COORD_M)])
        wkey = ["goal.position"]
    else:
        raw = g["waypoints"]
        if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_WAYPOINTS:
            raise _err(src, "goal.waypoints", f"needs 1 to {MAX_WAYPOINTS} [x, y], got "
                       f"{len(raw) if isinstance(raw, list) else _short(raw)}")
        wps = np.array([_vec(p, 2, src, f"goal.waypoints[{i}]", COORD_M)
                        for i, p in enumerate(raw)])
        wkey = [f"goal.waypoints[{i}]" for i in range(len(wps))]

    # ---------------------------------------------------------------- obstacles
    raw_obs = _list(d.get("obstacles", []), src, "obstacles", MAX_OBSTACLES, "[[obstacles]] tables")
    obstacles = tuple(_parse_obstacle(o, src, f"obstacles[{i}]") for i, o in enumerate(raw_obs))
    sensors = _parse_sensors(d, src)
    zones = _parse_zones(d.get("zones", []), src, grid, start, wkey, wps)

    # ---------------------------------------------------------------- semantic checks
    x0, x1, y0, y1 = grid.extent
    def inside_map(p: np.ndarray) -> bool:
        return bool(x0 <= p[0] < x1 and y0 <= p[1] < y1)

    if not inside_map(start):
        raise _err(src, "start.pose", f"({start[0]:g}, {start[1]:g}) is outside the map "
                   f"x [{x0:g}, {x1:g}), y [{y0:g}, {y1:g})")
    for k, p in zip(wkey, wps):
        if not inside_map(p):
            raise _err(src, k, f"({p[0]:g}, {p[1]:g}) is outside the map "
                       f"x [{x0:g}, {x1:g}), y [{y0:g}, {y1:g})")
    occ = grid.occupied()
    def in_wall(p: np.ndarray) -> bool:
        c = grid.world_to_cell(p[:2])
        return bool(occ[c[0], c[1]])

    if in_wall(start):
        raise _err(src, "start.pose", f"({start[0]:g}, {start[1]:g}) is inside an occupied map cell")
    for k, p in zip(wkey, wps):
        if in_wall(p):
            raise _err(src, k, f"({p[0]:g}, {p[1]:g}) is inside an occupied map cell")
    world = ObstacleWorld(obstacles)
    if obstacles:
        hull = cfg.vessel.hull_radius_m
        ds = world.signed_distance(start[None, :2], 0.0, include_virtual=True)[0]
        if ds < hull:
            what = "inside" if ds < 0 else f"within the hull radius ({hull:g} m) of"
            raise _err(src, "start.pose", f"({start[0]:g}, {start[1]:g}) is {what} an obstacle")
        static = [o for o in obstacles if not o.moving]
        if static:
            sw = ObstacleWorld(static)
            dg = sw.signed_distance(wps, 0.0, include_virtual=True)
            for k, p, dd in zip(wkey, wps, dg):
                if dd < 0:
                    raise _err(src, k, f"({p[0]:g}, {p[1]:g}) is inside a static obstacle")

    # ---------------------------------------------------------------- maps
    truth = grid
    if survey:
        from sim.slam_survey import survey_map

        prior = survey_map(grid, cfg, seed=int(seed_v))
    elif known:
        prior = grid.copy()
    else:
        prior = grid.with_data(np.full(grid.shape, -1, dtype=np.int8))
    if unknown_regions:
        from console.gnc.mapping import region_mask

        data = prior.data.copy()
        data[region_mask(prior, unknown_regions)] = -1
        prior = prior.with_data(data)
    in_map = [o for o in obstacles if o.in_map]
    if in_map:
        mask = ObstacleWorld(in_map).rasterize(prior, 0.0, which="all")
        data = prior.data.copy()
        data[mask] = 100
        prior = prior.with_data(data)
    dt = _table(d, "disturbance", src, required=False)
    _check_keys(dt, {"current_mps", "drift_force_n", "gust_std_n", "gust_tau_s"}, src, "disturbance")
    dist = Disturbance(
        current_mps=_vec(dt.get("current_mps", [0.0, 0.0]), 2, src, "disturbance.current_mps",
                         CURRENT_MPS),  # type: ignore[arg-type]
        drift_force_n=_vec(dt.get("drift_force_n", [0.0, 0.0]), 2, src,
                           "disturbance.drift_force_n", FORCE_N),  # type: ignore[arg-type]
        gust_std_n=_number(dt.get("gust_std_n", 0.0), src, "disturbance.gust_std_n",
                           Bound(0.0, 50.0)),
        gust_tau_s=_number(dt.get("gust_tau_s", 5.0), src, "disturbance.gust_tau_s", GUST_TAU_S),
    )
    return Scenario(
        name=name, truth_map=truth, prior_map=prior, start=start, waypoints=wps,
        time_limit_s=time_limit, obstacles=obstacles, config=cfg, map_known=known,
        seed=int(seed_v), description=description, source=source, raw=dict(d), sensors=sensors,
        items=items, disturbance=dist, zones=zones,
    )


def _unknown_regions(v: Any, grid: OccupancyGrid, known: bool, src: str) -> list[np.ndarray]:
    """``[map] unknown``: regions the a-priori map leaves unexplored (-1) while the simulated
    world keeps them — each a rectangle [x0, y0, x1, y1] or a polygon [[x, y], ...] (>= 3
    points) in world metres; a cell is unknown when its centre lies inside."""
    raw = _list(v, src, "map.unknown", MAX_OBSTACLES,
                "a list of [x0, y0, x1, y1] rectangles or [[x, y], ...] polygons")
    if raw and not known:
        raise _err(src, "map.unknown", "needs known = true (with known = false the whole map "
                   "is unknown)")
    from console.gnc.mapping import region_mask

    out = []
    for i, r in enumerate(raw):
        key = f"map.unknown[{i}]"
        if isinstance(r, list) and r and all(isinstance(q, list) for q in r):
            if not 3 <= len(r) <= MAX_POLYGON_POINTS:
                raise _err(src, key, f"a polygon needs 3 to {MAX_POLYGON_POINTS} [x, y] points, "
                           f"got {len(r)}")
            poly = np.array([_vec(q, 2, src, f"{key}[{j}]", COORD_M) for j, q in enumerate(r)])
        else:
            x0, y0, x1, y1 = _vec(r, 4, src, key, COORD_M)
            if not (x0 < x1 and y0 < y1):
                raise _err(src, key, f"a rectangle is [x0, y0, x1, y1] with x0 < x1 and y0 < y1, "
                           f"got {_short(r)}")
            poly = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        if not region_mask(grid, [poly]).any():
            x_0, x_1, y_0, y_1 = grid.extent
            raise _err(src, key, f"covers no cell centre of the map x [{x_0:g}, {x_1:g}), "
                       f"y [{y_0:g}, {y_1:g})")
        out.append(poly)
    return out


def _parse_zones(v: Any, src: str, grid: OccupancyGrid, start: np.ndarray, wkey: list[str],
                 wps: np.ndarray) -> tuple:
    """``[[zones]]`` (docs/scenarios.md, docs/zones.md): each {kind, polygon, speed_mps, name};
    a zone must cover part of the map, and the start and the goal points must lie outside
    every keep-out zone."""
    from console.gnc.zones import MAX_ZONES, Zone, ZoneError, contains, raster_mask

    raw = _list(v, src, "zones", MAX_ZONES, "[[zones]] tables")
    out = []
    for i, z in enumerate(raw):
        key = f"zones[{i}]"
        try:
            zone = Zone.from_dict(z)
        except ZoneError as e:
            raise _err(src, key, str(e)) from None
        if not raster_mask(zone, grid.shape, grid.resolution, grid.origin).any():
            x0, x1, y0, y1 = grid.extent
            raise _err(src, key, f"lies outside the map x [{x0:g}, {x1:g}), y [{y0:g}, {y1:g})")
        out.append(zone)
    for k, p in [("start.pose", start[:2]), *zip(wkey, wps)]:
        for i, zone in enumerate(out):
            if bool(contains([zone], np.asarray(p, float)[:2])):
                raise _err(src, k, f"({p[0]:g}, {p[1]:g}) is inside zones[{i}], a keep-out zone")
    return tuple(out)


def builtin_scenario_dir() -> Path:
    return Path(str(resources.files("sim") / "scenarios"))


def builtin_scenarios() -> dict[str, Path]:
    """Name -> path of every built-in scenario file."""
    d = builtin_scenario_dir()
    return {p.stem: p for p in sorted(d.glob("*.toml"))}


def resolve_scenario_path(name_or_file: str) -> Path:
    p = Path(name_or_file)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise ScenarioError(f"scenario file not found: {p}")
        return p
    known = builtin_scenarios()
    if name_or_file in known:
        return known[name_or_file]
    nested = builtin_nested_scenarios()
    if name_or_file in nested:
        return nested[name_or_file]
    raise ScenarioError(
        f"unknown scenario {name_or_file!r}: not a file, and not a built-in "
        f"(built-ins: {', '.join(list(known) + list(nested))})"
    )


def builtin_nested_scenarios() -> dict[str, Path]:
    """``folder/name`` -> path of the built-in scenarios in sub-folders (``encounters/head-on``;
    a folder's ``suite.toml`` is a suite, not a scenario)."""
    d = builtin_scenario_dir()
    return {f"{p.parent.name}/{p.stem}": p for p in sorted(d.glob("*/*.toml"))
            if p.name != "suite.toml"}


def load_scenario(name_or_file: str | Path, *, base_config: Config | None = None,
                  profile: str | None = None) -> Scenario:
    """Load a built-in scenario by name, or a scenario TOML file."""
    path = resolve_scenario_path(str(name_or_file))
    src = str(path) if path.parent != builtin_scenario_dir() else path.stem
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"cannot read scenario {path}: {e}") from None
    try:
        data = parse_toml(text, src)
    except ConfigError as e:
        raise ScenarioError(str(e)) from None
    return scenario_from_dict(data, source=src, base_dir=path.parent, base_config=base_config,
                              profile=profile)
