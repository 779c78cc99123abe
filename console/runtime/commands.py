"""Typed operator commands: one shape from the API to the loop, the recording and replay.

Every operator action is a frozen :class:`Command` of one kind (``SetMission``,
``AddObstacle``, ``Stop`` …). The same object is

* checked once in the caller's thread (:func:`validate`, against the latest snapshot — a bad
  command raises :class:`CommandError` and changes nothing),
* given a sequence number and queued by the runtime (console/live/runtime.py),
* carried out by :func:`apply` on a :class:`CommandTarget` in the loop thread — the live
  console's runtime, or a re-simulation's bare stack (console/recording/replay.py),
* written into a recording as :meth:`Command.to_dict` and read back by :func:`from_dict`,
  so a replay and a re-simulation run the recorded commands through the same ``apply``.

The recorded shape is ``{"kind": str, "args": {...}}``; the kinds and argument names of the
recordings made before these types existed (``mission``, ``obstacle_add``,
``obstacle_remove``, ``dw``, ``stop``, ``resume``) are unchanged, so those files decode too.
"""

from __future__ import annotations

import base64
import math
import zlib
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar, Protocol

import numpy as np

from console.config import Config, config_from_dict, dw_preset
from console.gnc.grid import OccupancyGrid

MAX_WAYPOINTS = 100
MAX_OBSTACLES = 200
MAX_MAP_CELLS = 4096 * 4096
SPEED_RANGE = (0.1, 50.0)
"""Simulation speed factors an operator may set (0 = as fast as possible)."""


class CommandError(ValueError):
    """An operator command that cannot be carried out; the message says why."""


# ------------------------------------------------------------------------------ types
_KINDS: dict[str, type[Command]] = {}


def _kind(name: str):
    def register(cls):
        cls.KIND = name
        _KINDS[name] = cls
        return cls
    return register


@dataclass(frozen=True)
class Command:
    """One operator command. ``KIND`` is its name in recordings and events."""

    KIND: ClassVar[str] = ""
    REPLAYED: ClassVar[bool] = True
    """Whether a replay / re-simulation applies it again (timeline controls are not)."""

    def args(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.KIND, "args": self.args()}


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


@_kind("mission")
@dataclass(frozen=True)
class SetMission(Command):
    """Follow ``waypoints`` [(x, y) m] from where the vessel is; ``speed_mps`` sets the LOS
    speed (None: keep it). ``items``: a mission of items (console/gnc/mission.py), given as
    plain ``{"kind": …}`` objects; ``waypoints`` then holds their positions."""

    waypoints: tuple[tuple[float, float], ...]
    speed_mps: float | None = None
    items: tuple = ()

    def args(self) -> dict[str, Any]:
        a = super().args()
        if not self.items:  # the shape of recordings made before items existed
            a.pop("items")
        else:
            a["items"] = [it.to_dict() if hasattr(it, "to_dict") else dict(it)
                          for it in self.items]
        return a


MISSION_ACTIONS = ("pause", "resume", "skip", "proceed", "abort")


@_kind("mission_control")
@dataclass(frozen=True)
class MissionControl(Command):
    """Pause (hold where it is), resume, skip to item ``index``, proceed (end a hold that
    lasts until told) or abort the mission."""

    action: str
    index: int | None = None


@_kind("teleop")
@dataclass(frozen=True)
class Teleop(Command):
    """The operator drives (issue 20 item 3b): ``velocity`` (x, y) [m/s] in ``frame``
    ("world", or "body" = forward/starboard) and the heading turning at ``rate_dps``
    [deg/s]; held until the next one, zero after ``teleop.deadman_s`` without one. The
    first ends the mission; a new mission ends teleoperation."""

    velocity: tuple[float, float]
    rate_dps: float = 0.0
    frame: str = "world"


TELEOP_FRAMES = ("world", "body")


@_kind("zones")
@dataclass(frozen=True)
class SetZones(Command):
    """Replace the keep-out and speed-limit zones (console/gnc/zones.py; docs/zones.md):
    ``zones`` as plain ``{"kind", "polygon", "speed_mps"?, "name"?}`` objects, () = none."""

    zones: tuple = ()

    def args(self) -> dict[str, Any]:
        return {"zones": [z.to_dict() if hasattr(z, "to_dict") else dict(z) for z in self.zones]}


@_kind("obstacle_add")
@dataclass(frozen=True)
class AddObstacle(Command):
    """A box or circle at ``center`` moving with ``velocity``. ``at_s``: the time (on the
    recording's clock) at which it is at ``center``; None = when it is applied."""

    id: int
    kind: str
    center: tuple[float, float]
    size: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0
    heading_rad: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)
    virtual: bool = True
    name: str = ""
    at_s: float | None = None

    def obstacle(self, t_center: float = 0.0):
        """The obstacle, placed so that it is at ``center`` at time ``t_center``."""
        from console.missions.obstacles import Obstacle

        v = np.array(self.velocity, dtype=float)
        c = np.array(self.center, dtype=float) - v * float(t_center)
        return Obstacle(kind=self.kind, center=(float(c[0]), float(c[1])),
                        radius=float(self.radius) if self.kind == "circle" else 0.0,
                        size=tuple(self.size) if self.kind == "box" else (0.0, 0.0),
                        heading_rad=float(self.heading_rad), velocity=(float(v[0]), float(v[1])),
                        virtual=bool(self.virtual), name=str(self.name))


@_kind("obstacle_remove")
@dataclass(frozen=True)
class RemoveObstacle(Command):
    id: int


@_kind("stop")
@dataclass(frozen=True)
class Stop(Command):
    """Thrusters to zero and held there until an explicit :class:`Resume`."""


@_kind("resume")
@dataclass(frozen=True)
class Resume(Command):
    """Clear the operator's STOP and a latched safety stop."""


@_kind("pause")
@dataclass(frozen=True)
class Pause(Command):
    REPLAYED: ClassVar[bool] = False
    paused: bool


@_kind("speed")
@dataclass(frozen=True)
class SetSpeed(Command):
    REPLAYED: ClassVar[bool] = False
    factor: float


@_kind("dw")
@dataclass(frozen=True)
class PatchDW(Command):
    """DW parameters changed live (``preset`` first, then the others)."""

    changes: tuple[tuple[str, Any], ...]

    def args(self) -> dict[str, Any]:
        return {"changes": {k: _plain(v) for k, v in self.changes}}


@_kind("map")
@dataclass(frozen=True)
class UploadMap(Command):
    """A new a-priori map (the mission is planned again on it)."""

    grid: OccupancyGrid

    def args(self) -> dict[str, Any]:
        g = self.grid
        data = np.ascontiguousarray(g.data, dtype=np.int8)
        return {"shape": list(data.shape), "resolution": float(g.resolution),
                "origin": [float(g.origin[0]), float(g.origin[1])],
                "data_zlib_b64": base64.b64encode(zlib.compress(data.tobytes(), 1)).decode()}


@_kind("backend")
@dataclass(frozen=True)
class SwitchBackend(Command):
    REPLAYED: ClassVar[bool] = False
    name: str


@_kind("scenario")
@dataclass(frozen=True)
class LoadScenario(Command):
    REPLAYED: ClassVar[bool] = False
    name: str
    scenario: Any = None
    """The loaded :class:`console.missions.scenario.Scenario` (not recorded)."""

    def args(self) -> dict[str, Any]:
        return {"name": self.name}


@_kind("seek")
@dataclass(frozen=True)
class Seek(Command):
    REPLAYED: ClassVar[bool] = False
    t: float


@_kind("reset")
@dataclass(frozen=True)
class Reset(Command):
    REPLAYED: ClassVar[bool] = False


COMMAND_TYPES: tuple[type[Command], ...] = tuple(_KINDS.values())


# ------------------------------------------------------------------------------ decoding
def from_dict(d: Any) -> Command:
    """The command of a recorded ``{"kind", "args"}``; :class:`CommandError` on any other
    shape (an unknown kind, missing or extra arguments, wrong types)."""
    if not isinstance(d, dict) or not isinstance(d.get("kind"), str) \
            or not isinstance(d.get("args"), dict):
        raise CommandError(f"not a command: {d!r:.120}")
    kind, a = d["kind"], d["args"]
    cls = _KINDS.get(kind)
    if cls is None:
        raise CommandError(f"unknown command kind {kind!r}")
    try:
        if cls is SetMission:
            wps = tuple((float(x), float(y)) for x, y in a["waypoints"])
            sp = a.get("speed_mps")
            items: tuple = ()
            if a.get("items"):
                from console.gnc.mission import items_of

                items = items_of(a["items"])
            return SetMission(wps, None if sp is None else float(sp), items)
        if cls is MissionControl:
            k = a.get("index")
            return MissionControl(str(a["action"]), None if k is None else int(k))
        if cls is AddObstacle:
            return AddObstacle(
                id=int(a["id"]), kind=str(a.get("kind", "box")), center=_pair(a["center"]),
                size=_pair(a.get("size") or (0.0, 0.0)), radius=float(a.get("radius") or 0.0),
                heading_rad=float(a.get("heading_rad") or 0.0),
                velocity=_pair(a.get("velocity") or (0.0, 0.0)),
                virtual=bool(a.get("virtual", True)), name=str(a.get("name", "")),
                at_s=None if a.get("at_s") is None else float(a["at_s"]))
        if cls is RemoveObstacle:
            return RemoveObstacle(int(a["id"]))
        if cls is SetZones:
            from console.gnc.zones import ZoneError, zones_of

            try:
                return SetZones(tuple(z.to_dict() for z in zones_of(a["zones"])))
            except ZoneError as e:
                raise ValueError(str(e)) from None
        if cls is Teleop:
            return Teleop(_pair(a["velocity"]), float(a.get("rate_dps", 0.0)),
                          str(a.get("frame", "world")))
        if cls is PatchDW:
            ch = a["changes"]
            if not isinstance(ch, dict):
                raise TypeError("changes must be an object")
            return PatchDW(tuple(sorted(ch.items())))
        if cls is UploadMap:
            shape = tuple(int(n) for n in a["shape"])
            if len(shape) != 2 or shape[0] * shape[1] > MAX_MAP_CELLS or min(shape) < 1:
                raise ValueError(f"bad map shape {shape}")
            raw = zlib.decompressobj().decompress(base64.b64decode(a["data_zlib_b64"]),
                                                  shape[0] * shape[1] + 1)
            data = np.frombuffer(raw, dtype=np.int8).reshape(shape).copy()
            return UploadMap(OccupancyGrid(data, float(a["resolution"]),
                                           _pair(a["origin"])))
        if cls is LoadScenario:
            return LoadScenario(str(a["name"]))
        if cls is SwitchBackend:
            return SwitchBackend(str(a["name"]))
        if cls is Pause:
            return Pause(bool(a["paused"]))
        if cls is SetSpeed:
            return SetSpeed(float(a["factor"]))
        if cls is Seek:
            return Seek(float(a["t"]))
        if a:
            raise ValueError(f"unexpected arguments {sorted(a)}")
        return cls()
    except (KeyError, TypeError, ValueError) as e:
        raise CommandError(f"bad {kind} command: {type(e).__name__}: {e}") from None


def _pair(v: Any) -> tuple[float, float]:
    x, y = v
    return float(x), float(y)


class CommandCursor:
    """A recording's ``/commands`` (``McapLog.commands()``: ``{t, tick, kind, args}``),
    decoded once and handed out by tick."""

    def __init__(self, recorded: list[dict]) -> None:
        rows = sorted(recorded, key=lambda c: c["tick"])  # stable: file order per tick
        self.items: list[tuple[int, Command]] = [(int(c["tick"]), from_dict(c)) for c in rows]
        self.i = 0

    def due(self, k: int) -> list[Command]:
        """The commands that took effect before control tick ``k`` and are not out yet."""
        out = []
        while self.i < len(self.items) and self.items[self.i][0] <= k:
            out.append(self.items[self.i][1])
            self.i += 1
        return out

    def reset(self) -> None:
        self.i = 0


# ------------------------------------------------------------------------------ checks
@dataclass(frozen=True)
class CommandContext:
    """What :func:`validate` checks a command against (taken in the caller's thread)."""

    snapshot: Any
    """The latest published snapshot (map, obstacles, pose)."""
    backend: str = "sim"
    fixed_backend: bool = False
    """A replay console, or a console on one backend only: scenario and backend stay."""
    hardware_available: bool = False
    known_obstacles: frozenset[int] = frozenset()
    removable: frozenset[int] = frozenset()
    """Ids of obstacles the operator may remove (not part of the a-priori map)."""
    obstacles_live: int = 0
    read_only: bool = False
    """A replay console: the recording's own commands are applied by the replay; the
    operator may move along the timeline (pause, speed, seek, reset) and nothing else."""


def _number(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CommandError(f"{what} must be a finite number")
    return float(v)


def check_xy(snapshot: Any, x: Any, y: Any, what: str = "goal") -> np.ndarray:
    """A point in the map (finite, inside its bounds)."""
    if not (isinstance(x, (int, float)) and isinstance(y, (int, float))) or isinstance(x, bool) \
            or isinstance(y, bool):
        raise CommandError(f"{what}: x and y must be numbers")
    p = np.array([float(x), float(y)])
    if not np.all(np.isfinite(p)):
        raise CommandError(f"{what}: x and y must be finite numbers")
    m = snapshot.map
    nx, ny = m.shape
    x0, y0 = m.origin
    x1, y1 = x0 + nx * m.resolution, y0 + ny * m.resolution
    if not (x0 <= p[0] < x1 and y0 <= p[1] < y1):
        raise CommandError(f"{what} ({p[0]:g}, {p[1]:g}) is outside the map "
                           f"x [{x0:g}, {x1:g}), y [{y0:g}, {y1:g})")
    return p


def check_free(snapshot: Any, p: np.ndarray, what: str = "goal") -> None:
    """Not inside an occupied cell of the map, nor inside a known obstacle's outline."""
    m = snapshot.map
    c = np.floor((p - np.asarray(m.origin)) / m.resolution).astype(int)
    if m.occupied()[c[0], c[1]]:
        raise CommandError(f"{what} ({p[0]:g}, {p[1]:g}) is inside an obstacle")
    for o in snapshot.obstacles:
        if o.polygon and inside_polygon(p, np.asarray(o.polygon)):
            raise CommandError(f"{what} ({p[0]:g}, {p[1]:g}) is inside obstacle {o.id}")


def check_zones(snapshot: Any, p: np.ndarray, what: str = "goal", zones: Any = None) -> None:
    """Not inside a keep-out zone (``zones``, default the snapshot's; docs/zones.md)."""
    from console.gnc.zones import KEEP_OUT

    for i, z in enumerate(getattr(snapshot, "zones", ()) if zones is None else zones):
        if z.kind == KEEP_OUT and bool(z.contains(np.asarray(p, float)[:2])):
            name = f" {z.name!r}" if z.name else ""
            raise CommandError(f"{what} ({p[0]:g}, {p[1]:g}) is inside keep-out zone {i}{name}")


def _zone_water(snapshot: Any, blocked: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(``blocked`` with the snapshot's keep-out zones grown like walls, its water labels);
    None without keep-out zones. Cached with the map's own (per map version and zones)."""
    zones = tuple(z for z in getattr(snapshot, "zones", ()) if z.kind == "keep_out")
    m = snapshot.map
    if not zones or not hasattr(m, "inflation_radius_m"):
        return None
    cache = getattr(m, "_cache", None)
    hit = cache.get("zone_water") if cache is not None else None
    if hit is not None and hit[0] == zones:
        return hit[1]
    from scipy import ndimage

    from console.gnc.inflate import inflate
    from console.gnc.zones import keep_out_mask

    ko = keep_out_mask(zones, m.shape, m.resolution, m.origin)
    zb = blocked | inflate(ko, m.inflation_radius_m / m.resolution)
    out = (zb, ndimage.label(~zb)[0])
    if cache is not None:
        cache["zone_water"] = (zones, out)  # one set of zones at a time
    return out


def check_reachable(snapshot: Any, points: list[tuple[float, float]],
                    names: list[str] | None = None) -> None:
    """Every point can be reached by water from the vessel on the snapshot's map (the same
    blocked cells as A*: obstacles inflated, unknown unless taken as free). A point in the
    inflated margin counts as its nearest free cell, as the planner snaps it. The reason is in
    metres. Nothing is checked before the vessel has a position or on a map without
    :meth:`water_components`."""
    pose = getattr(snapshot, "pose", None)
    m = snapshot.map
    if pose is None or not points or not hasattr(m, "water_components"):
        return
    from console.gnc.planner import PlanningError, snap_to_free

    blocked = m.blocked()
    labels = m.water_components()
    zw = _zone_water(snapshot, blocked)
    if zw is not None:  # keep-out zones cut the water like walls
        blocked, labels = zw
    org, res = np.asarray(m.origin, float), float(m.resolution)

    def cell(p: np.ndarray) -> tuple[int, int]:
        c = np.floor((np.asarray(p, float)[:2] - org) / res).astype(int)
        return int(c[0]), int(c[1])

    try:
        s = snap_to_free(blocked, cell(pose))
    except PlanningError:
        return  # off the map or no water at all: the stack says so when it plans
    here = f"the vessel at ({pose[0]:.2f}, {pose[1]:.2f})"
    for i, p in enumerate(points):
        what = names[i] if names else f"waypoint {i}"
        try:
            g = snap_to_free(blocked, cell(p))
        except PlanningError:
            raise CommandError(f"{what} ({p[0]:.2f}, {p[1]:.2f}) cannot be reached: the map "
                               "has no free water") from None
        if labels[g] != labels[s]:
            gx, gy = org + (np.asarray(g) + 0.5) * res
            moved = float(np.hypot(gx - p[0], gy - p[1]))
            near = f" (its nearest free water is {moved:.2f} m away)" if moved > res else ""
            raise CommandError(
                f"{what} ({p[0]:.2f}, {p[1]:.2f}) cannot be reached from {here}: no water "
                f"connects them on the current map, obstacles and walls kept "
                f"{m.inflation_radius_m:g} m clear{near}; the current mission is kept")


def inside_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd rule."""
    x, y = p
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < (x2 - x1) * (y - y1) / (y2 - y1) + x1:
            inside = not inside
    return inside


READ_ONLY_REFUSED: tuple[type, ...] = (SetMission, AddObstacle, RemoveObstacle, Stop, Resume,
                                        PatchDW, UploadMap, MissionControl, SetZones)
"""Command types a replay console refuses: all but the timeline's (pause, speed, seek,
reset). The recorded ones are applied by the replay itself, past ``validate``."""


def validate(cmd: Command, ctx: CommandContext) -> Command:
    """``cmd`` checked against ``ctx``; returns it normalised (floats, tuples) or raises
    :class:`CommandError` with the reason."""
    snap = ctx.snapshot
    if ctx.read_only and isinstance(cmd, READ_ONLY_REFUSED):
        raise CommandError(
            f"a replay is read-only: {cmd.KIND} would change what the recording shows (the "
            "recorded commands are applied at their ticks); pause, speed, seek and reset move "
            "along the timeline")
    if isinstance(cmd, Teleop):
        try:
            vx, vy = (float(v) for v in cmd.velocity)
            rate = float(cmd.rate_dps)
        except (TypeError, ValueError):
            raise CommandError("teleop needs velocity = [vx, vy] numbers and rate_dps a number") from None
        if not all(math.isfinite(v) for v in (vx, vy, rate)):
            raise CommandError("teleop velocity and rate_dps must be finite")
        if cmd.frame not in TELEOP_FRAMES:
            raise CommandError(f"frame must be one of {', '.join(TELEOP_FRAMES)}, got {cmd.frame!r}")
        mode = getattr(getattr(snap, "mode", None), "value", getattr(snap, "mode", None))
        if mode == "failsafe":
            raise CommandError("cannot teleoperate during a failsafe stop (no position)")
        return Teleop((vx, vy), rate, cmd.frame)
    if isinstance(cmd, MissionControl):
        if cmd.action not in MISSION_ACTIONS:
            raise CommandError(f"action must be one of {', '.join(MISSION_ACTIONS)}")
        k = cmd.index
        if cmd.action == "skip":
            if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < MAX_WAYPOINTS:
                raise CommandError(f"skip needs index: an item number 0..{MAX_WAYPOINTS - 1}")
            m = getattr(snap, "mission", None)
            if m is not None and k >= len(m.get("items", ())):
                raise CommandError(f"no mission item {k}: the mission has "
                                   f"{len(m['items'])} item(s)")
        elif k is not None:
            raise CommandError(f"{cmd.action} takes no index")
        return MissionControl(cmd.action, k)
    if isinstance(cmd, SetMission) and cmd.items:
        from console.gnc.mission import MissionError, items_of

        try:
            items = items_of([it.to_dict() if hasattr(it, "to_dict") else it
                              for it in cmd.items])
        except MissionError as e:
            raise CommandError(str(e)) from None
        pts, names = [], []
        for i, it in enumerate(items):
            if it.xy is not None:
                p = check_xy(snap, it.xy[0], it.xy[1], f"mission item {i}")
                check_free(snap, p, f"mission item {i}")
                check_zones(snap, p, f"mission item {i}")
                pts.append((float(p[0]), float(p[1])))
                names.append(f"mission item {i}")
        check_reachable(snap, pts, names)
        if cmd.speed_mps is not None:
            raise CommandError("give speed_mps per item (waypoint speed_mps) with items")
        return SetMission(tuple(pts), None, items)
    if isinstance(cmd, SetMission):
        try:
            wps = [tuple(w) for w in cmd.waypoints]
        except TypeError:
            raise CommandError("waypoints must be a list of [x, y]") from None
        if not 1 <= len(wps) <= MAX_WAYPOINTS:
            raise CommandError(f"a mission needs 1 to {MAX_WAYPOINTS} waypoints")
        pts = []
        for i, w in enumerate(wps):
            if len(w) != 2:
                raise CommandError(f"waypoint {i}: expected [x, y]")
            p = check_xy(snap, w[0], w[1], f"waypoint {i}")
            check_free(snap, p, f"waypoint {i}")
            check_zones(snap, p, f"waypoint {i}")
            pts.append((float(p[0]), float(p[1])))
        check_reachable(snap, pts, ["goal"] if len(pts) == 1 else None)
        sp = cmd.speed_mps
        if sp is not None:
            if isinstance(sp, bool) or not isinstance(sp, (int, float)) \
                    or not math.isfinite(sp) or not 0.01 <= sp <= 1.0:
                raise CommandError("speed_mps must be a number in [0.01, 1.0] m/s")
            sp = float(sp)
        return SetMission(tuple(pts), sp)
    if isinstance(cmd, SetZones):
        return _validate_zones(cmd, snap)
    if isinstance(cmd, AddObstacle):
        if cmd.kind not in ("box", "circle"):
            raise CommandError("kind must be 'box' or 'circle'")
        c = check_xy(snap, *_pair_of(cmd.center, "center"), what="obstacle center")
        v = _pair_of(cmd.velocity, "velocity")
        if not all(math.isfinite(x) and abs(x) <= 2.0 for x in v):
            raise CommandError("velocity components must be finite and within ±2 m/s")
        sz = _pair_of(cmd.size, "size")
        if cmd.kind == "box" and not all(math.isfinite(s) and 0.05 <= s <= 10.0 for s in sz):
            raise CommandError("box size must be within [0.05, 10] m")
        r = cmd.radius
        if cmd.kind == "circle" and not (isinstance(r, (int, float)) and not isinstance(r, bool)
                                         and math.isfinite(r) and 0.05 <= r <= 5.0):
            raise CommandError("circle radius must be within [0.05, 5] m")
        h = _number(cmd.heading_rad, "heading_rad")
        if snap.pose is not None and np.hypot(*(snap.pose[:2] - c)) < \
                snap.hull_radius_m + 0.05 + (r if cmd.kind == "circle" else 0.5 * math.hypot(*sz)):
            # a virtual one too: the DW would brake for ever inside it while the mode still
            # says "following" (issue 17)
            raise CommandError(
                f"an obstacle cannot be placed on the vessel: its centre ({c[0]:.2f}, "
                f"{c[1]:.2f}) is within reach of the hull at ({snap.pose[0]:.2f}, "
                f"{snap.pose[1]:.2f}); place it clear of the boat")
        if ctx.obstacles_live >= MAX_OBSTACLES:
            raise CommandError(f"too many obstacles ({MAX_OBSTACLES})")
        return AddObstacle(
            id=int(cmd.id), kind=cmd.kind, center=(float(c[0]), float(c[1])),
            size=tuple(sz) if cmd.kind == "box" else (0.0, 0.0),
            radius=float(r) if cmd.kind == "circle" else 0.0, heading_rad=h,
            velocity=tuple(v), virtual=bool(cmd.virtual), name=str(cmd.name)[:64],
            at_s=cmd.at_s)
    if isinstance(cmd, RemoveObstacle):
        if cmd.id not in ctx.known_obstacles:
            raise CommandError(f"no obstacle with id {cmd.id}")
        if cmd.id not in ctx.removable:
            raise CommandError(f"obstacle {cmd.id} is part of the a-priori map; load another "
                               "map to remove it")
        return cmd
    if isinstance(cmd, SetSpeed):
        if ctx.backend == "hardware":
            raise CommandError("the hardware backend runs in real time: speed is fixed at 1")
        f = cmd.factor
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f) \
                or not (f == 0 or SPEED_RANGE[0] <= f <= SPEED_RANGE[1]):
            raise CommandError("speed must be 0 (as fast as possible) or a factor in "
                               f"[{SPEED_RANGE[0]:g}, {SPEED_RANGE[1]:g}]")
        return SetSpeed(float(f))
    if isinstance(cmd, Seek):
        t = cmd.t
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise CommandError("seek: t must be a finite number of seconds >= 0")
        if ctx.backend == "hardware":
            raise CommandError("seek: the hardware backend cannot go back in time")
        return Seek(float(t))
    if isinstance(cmd, UploadMap):
        if cmd.grid.shape[0] * cmd.grid.shape[1] > MAX_MAP_CELLS:
            raise CommandError("map too large (at most 4096 x 4096 cells)")
        return cmd
    if isinstance(cmd, SwitchBackend):
        if ctx.fixed_backend:
            raise CommandError(f"a {ctx.backend} console keeps its backend")
        if cmd.name not in ("sim", "hardware"):
            raise CommandError("backend must be 'sim' or 'hardware'")
        if cmd.name == "hardware" and not ctx.hardware_available:
            raise CommandError("no hardware devices configured: start with `usv-console serve "
                               "--lidar DEV --thrusters DEV --qtm HOST:PORT` (or [hardware] in "
                               "the config)")
        return cmd
    if isinstance(cmd, LoadScenario):
        if ctx.fixed_backend:
            raise CommandError(f"a {ctx.backend} console keeps its scenario")
        return cmd
    if isinstance(cmd, Pause):
        return Pause(bool(cmd.paused))
    if isinstance(cmd, (Stop, Resume, Reset, PatchDW)):
        return cmd
    raise CommandError(f"unknown command {type(cmd).__name__}")


def _validate_zones(cmd: SetZones, snap: Any) -> SetZones:
    """Zones that parse (console/gnc/zones.py), each covering part of the map, none over a
    point the mission still has to reach."""
    from console.gnc.zones import ZoneError, raster_mask, zones_of

    raw = cmd.zones
    try:
        zones = zones_of([z.to_dict() if hasattr(z, "to_dict") else z for z in raw]
                         if isinstance(raw, (list, tuple)) else raw)
    except ZoneError as e:
        raise CommandError(str(e)) from None
    m = snap.map
    for i, z in enumerate(zones):
        if not raster_mask(z, m.shape, m.resolution, m.origin).any():
            x0, y0 = m.origin
            raise CommandError(f"zone {i} lies outside the map x [{x0:g}, "
                               f"{x0 + m.shape[0] * m.resolution:g}), y [{y0:g}, "
                               f"{y0 + m.shape[1] * m.resolution:g})")
    mission = getattr(snap, "mission", None)
    if mission is not None and mission.get("status") not in ("done", "aborted"):
        for k, it in enumerate(mission.get("items", ())):
            if k >= int(mission.get("index", 0)) and it.get("xy") is not None:
                check_zones(snap, np.asarray(it["xy"], float),
                            f"mission item {k} (still to come)", zones)
    return SetZones(tuple(z.to_dict() for z in zones))


def _pair_of(v: Any, what: str) -> tuple[float, float]:
    try:
        a, b = v
    except (TypeError, ValueError):
        raise CommandError(f"{what} must be [x, y]") from None
    if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in (a, b)):
        raise CommandError(f"{what} must be two numbers")
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)):
        raise CommandError(f"{what} must be finite")
    return a, b


# ------------------------------------------------------------------------------ applying
class CommandTarget(Protocol):
    """What :func:`apply` acts on, in the loop thread: the live console's runtime, or a
    re-simulation's bare stack (console/recording/replay.py). ``replaying`` targets get only the
    commands with ``REPLAYED`` set."""

    replaying: bool

    def now(self) -> float: ...
    def do_mission(self, waypoints: np.ndarray, speed_mps: float | None, seq: int,
                   items: tuple = ()) -> None: ...
    def do_mission_control(self, cmd: MissionControl, seq: int) -> None: ...
    def do_add_obstacle(self, cmd: AddObstacle) -> None: ...
    def do_remove_obstacle(self, oid: int) -> None: ...
    def do_teleop(self, cmd: Teleop) -> None: ...
    def do_zones(self, cmd: SetZones) -> None: ...
    def do_patch_dw(self, changes: dict[str, Any]) -> None: ...
    def do_stop(self, seq: int) -> None: ...
    def do_resume(self) -> None: ...
    def do_map(self, grid: OccupancyGrid) -> None: ...
    def do_control(self, cmd: Command, seq: int) -> None: ...
    """Pause, speed, seek, reset, scenario and backend: the console's timeline and set-up."""


def apply(cmd: Command, target: CommandTarget, seq: int = 0) -> None:
    """Carry ``cmd`` out on ``target`` (loop thread). ``seq``: its sequence number (a STOP
    is only undone by a later command that explicitly resumes)."""
    if target.replaying and not cmd.REPLAYED:
        return
    if isinstance(cmd, SetMission):
        target.do_mission(np.array(cmd.waypoints, dtype=float).reshape(-1, 2), cmd.speed_mps, seq,
                          cmd.items)
    elif isinstance(cmd, MissionControl):
        target.do_mission_control(cmd, seq)
    elif isinstance(cmd, AddObstacle):
        target.do_add_obstacle(cmd)
        if cmd.virtual:  # a physical one reaches the map through the LIDAR, when it sees it
            _map_changed(target)
    elif isinstance(cmd, RemoveObstacle):
        target.do_remove_obstacle(cmd.id)
        _map_changed(target)
    elif isinstance(cmd, Teleop):
        do = getattr(target, "do_teleop", None)
        if do is not None:
            do(cmd)
    elif isinstance(cmd, SetZones):
        do = getattr(target, "do_zones", None)
        if do is not None:
            do(cmd)
    elif isinstance(cmd, PatchDW):
        target.do_patch_dw(dict(cmd.changes))
    elif isinstance(cmd, Stop):
        target.do_stop(seq)
    elif isinstance(cmd, Resume):
        target.do_resume()
    elif isinstance(cmd, UploadMap):
        target.do_map(cmd.grid)
        _map_changed(target)
    else:
        target.do_control(cmd, seq)


def _map_changed(target: Any) -> None:
    """Tell the target's loop that the map changed (``GNCLoop.map_changed``: a guidance tick
    at the next control tick). Targets without a loop (tests) are left alone."""
    fn = getattr(target, "map_changed", None)
    if fn is not None:
        fn()


def mission_control(stack: Any, cmd: MissionControl, t: float) -> None:
    """Carry a :class:`MissionControl` out on a GNC stack; the stack's refusal (no mission,
    not paused, …) becomes a :class:`CommandError` with its reason."""
    from console.gnc.mission import MissionError

    try:
        if cmd.action == "pause":
            stack.pause_mission(t)
        elif cmd.action == "resume":
            stack.resume_mission(t)
        elif cmd.action == "skip":
            stack.skip_mission(t, int(cmd.index))
        elif cmd.action == "proceed":
            stack.proceed_mission(t)
        elif cmd.action == "abort":
            stack.abort_mission(t)
        else:
            raise CommandError(f"unknown mission action {cmd.action!r}")
    except MissionError as e:
        raise CommandError(f"{cmd.action}: {e}") from None


def teleop_stack(stack: Any, cmd: Teleop, t: float) -> None:
    """Carry a :class:`Teleop` out on a GNC stack; its refusal becomes a CommandError."""
    from console.gnc.mission import MissionError

    try:
        stack.teleop(t, np.array(cmd.velocity, dtype=float), math.radians(cmd.rate_dps), cmd.frame)
    except MissionError as e:
        raise CommandError(f"teleop: {e}") from None


def zones_stack(stack: Any, loop: Any, cmd: SetZones, t: float) -> None:
    """Carry a :class:`SetZones` out on a GNC stack (the safety layer reads the stack's zones
    through ``loop.safety.zone_source``, console/runtime/session.py)."""
    from console.gnc.zones import ZoneError

    try:
        stack.set_zones(list(cmd.zones), t)
    except ZoneError as e:
        raise CommandError(f"zones: {e}") from None
    if loop is not None and getattr(loop.safety, "zone_source", None) is None:
        loop.safety.zone_source = lambda: stack.zones


def dw_patched(base: Config, changes: Any) -> Config:
    """``base`` with DW parameters changed (``preset`` first, then the others), validated
    like a config file (bounds and relational rules of console.config); :class:`CommandError`
    names the field (``dw.extension_s``), the value and the allowed range."""
    from console.config import ConfigError

    if not isinstance(changes, dict):
        raise CommandError("expected an object of DW parameters")
    if "preset" in changes:
        try:
            base = replace(base, dw=dw_preset(changes["preset"], base.dw))
        except ConfigError as e:
            raise CommandError(str(e)) from None
    try:
        new = config_from_dict({"dw": {k: v for k, v in changes.items() if k != "preset"}}, base)
    except ConfigError as e:
        raise CommandError(str(e)) from None
    if "preset" in changes:
        new = replace(new, dw=replace(new.dw, preset=changes["preset"]))
    return new
