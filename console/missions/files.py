"""Mission files (issue 18 item 4): a mission as JSON with a published JSON Schema, and
QGroundControl ``.plan`` import/export through a fixed basin origin.

**usv-console mission file** (``*.mission.json``; :data:`MISSION_SCHEMA`, also written to
``docs/mission.schema.json``)::

    {"format": "usv-console.mission", "version": 1,
     "origin": {"lat_deg": 63.4385, "lon_deg": 10.3999},      # optional, informative
     "items": [{"kind": "waypoint", "xy": [5.0, 3.2], "speed_mps": 0.15}, ...],
     "zones": [{"kind": "keep_out", "polygon": [[x, y], ...]},
               {"kind": "speed_limit", "polygon": [[x, y], ...], "speed_mps": 0.1,
                "name": "harbour"}]}

``items`` are :class:`console.gnc.mission.MissionItem` dicts (``x`` north, ``y`` east,
metres in the map frame).  ``zones`` are :class:`console.gnc.zones.Zone` dicts, enforced by
the stack once set (docs/zones.md).

**QGroundControl ``.plan``** (MAVLink mission items in WGS84).  The map frame's origin sits
at ``(lat0, lon0)`` (``[mission] origin_lat_deg / origin_lon_deg``), x north and y east, so
the conversion is the local tangent plane of the WGS84 ellipsoid at the origin
(meridional and prime-vertical radii of curvature; linear, so a round trip is exact to
rounding, and within a millimetre of a geodesic over a 100 m basin).  Items:

=====================  =============================================================
our item               MAVLink command (params)
=====================  =============================================================
waypoint               NAV_WAYPOINT 16 (hold 0, accept radius or 0, -, yaw NaN)
station_keep T s       NAV_WAYPOINT 16 (hold T, -, -, yaw deg or NaN)
station_keep, no T     NAV_LOITER_UNLIM 17 (-, -, -, yaw deg or NaN)
heading                CONDITION_YAW 115 (angle deg 0-360, 0, 0, 0 = absolute)
wait T s               NAV_DELAY 93 (T)
wait, no T             NAV_DELAY 93 (-1, -1, -1, -1): "until told" (our convention)
speed_mps of an item   DO_CHANGE_SPEED 178 (1 = ground speed, v, -1) just before it
keep-out zone          geoFence polygon, inclusion false
speed-limit zone       ``usvConsole.speedLimitZones`` (our key at the plan's top level:
                       QGroundControl has no speed zones and keeps keys it does not know)
zone names             ``usvConsole.keepOutNames`` {fence index: name}, and in the above
=====================  =============================================================

Importing, a NAV_WAYPOINT with a hold time > 0 or a yaw is a station-keep; a
DO_CHANGE_SPEED applies to the next travel item only (ours are per leg; in MAVLink it lasts
until the next change).  Other commands are refused with their number and index; so are
plans of another file type.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from console.gnc.mission import MAX_ITEMS, ItemKind, MissionError, MissionItem, items_of
from console.gnc.zones import MAX_ZONE_POINTS, MAX_ZONES, SPEED_RANGE, ZoneError, zones_of

__all__ = ["FORMAT", "MISSION_SCHEMA", "MissionFile", "MissionFileError", "Origin",
           "load", "load_plan", "mission_from_plan", "plan_from_mission", "save",
           "save_plan", "dumps", "loads"]

FORMAT = "usv-console.mission"
VERSION = 1
MAX_FILE_BYTES = 4 * 1024 * 1024
EXTENSION_KEY = "usvConsole"
"""Our key at the top level of a ``.plan``: what QGroundControl has no field for."""

NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_DELAY = 16, 17, 93
CONDITION_YAW, DO_CHANGE_SPEED = 115, 178
MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_MISSION = 3, 2
VEHICLE_SURFACE_BOAT = 11
"""MAV_TYPE_SURFACE_BOAT."""

_A, _F = 6378137.0, 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


class MissionFileError(ValueError):
    """A mission or .plan file that cannot be read; the message says where and why."""


@dataclass(frozen=True)
class Origin:
    """The map frame's origin on the WGS84 ellipsoid; x north, y east [m]."""

    lat_deg: float
    lon_deg: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -89.0 <= self.lat_deg <= 89.0
                and math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise MissionFileError(f"origin ({self.lat_deg!r}, {self.lon_deg!r}): latitude must "
                                   "be in [-89, 89] deg, longitude in [-180, 180] deg")

    def _radii(self) -> tuple[float, float]:
        s = math.sin(math.radians(self.lat_deg))
        w = 1.0 - _E2 * s * s
        m = _A * (1.0 - _E2) / w ** 1.5           # meridional radius of curvature
        n = _A / math.sqrt(w)                      # prime vertical radius of curvature
        return m, n * math.cos(math.radians(self.lat_deg))

    def to_latlon(self, x: float, y: float) -> tuple[float, float]:
        m, ne = self._radii()
        return self.lat_deg + math.degrees(x / m), self.lon_deg + math.degrees(y / ne)

    def to_xy(self, lat: float, lon: float) -> tuple[float, float]:
        m, ne = self._radii()
        dlon = (lon - self.lon_deg + 180.0) % 360.0 - 180.0
        return math.radians(lat - self.lat_deg) * m, math.radians(dlon) * ne


@dataclass(frozen=True)
class MissionFile:
    items: tuple[MissionItem, ...]
    zones: tuple[dict[str, Any], ...] = ()
    origin: Origin | None = None


# ------------------------------------------------------------------------------ schema
_NUM = {"type": "number"}
_XY = {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2,
       "description": "[x north, y east] in the map frame [m]"}
_POLY = {"type": "array", "items": _XY, "minItems": 3, "maxItems": MAX_ZONE_POINTS,
         "description": "corners in the map frame, closed implicitly (even-odd rule)"}
_NAME = {"type": "string", "maxLength": 64}
MISSION_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://usv-console.example/mission.schema.json",
    "title": "usv-console mission",
    "type": "object",
    "required": ["format", "version", "items"],
    "additionalProperties": False,
    "properties": {
        "format": {"const": FORMAT},
        "version": {"const": VERSION},
        "origin": {"type": "object", "required": ["lat_deg", "lon_deg"],
                   "additionalProperties": False,
                   "properties": {"lat_deg": {"type": "number", "minimum": -89, "maximum": 89},
                                  "lon_deg": {"type": "number", "minimum": -180, "maximum": 180}}},
        "items": {"type": "array", "minItems": 1, "maxItems": MAX_ITEMS, "items": {"oneOf": [
            {"type": "object", "additionalProperties": False, "required": ["kind", "xy"],
             "properties": {"kind": {"const": "waypoint"}, "xy": _XY,
                            "speed_mps": {"type": "number", "minimum": 0.01, "maximum": 1.0},
                            "accept_m": {"type": "number", "minimum": 0.05, "maximum": 20.0}}},
            {"type": "object", "additionalProperties": False, "required": ["kind", "xy"],
             "properties": {"kind": {"const": "station_keep"}, "xy": _XY,
                            "duration_s": {"type": "number", "minimum": 0},
                            "heading_rad": _NUM,
                            "speed_mps": {"type": "number", "minimum": 0.01, "maximum": 1.0}}},
            {"type": "object", "additionalProperties": False, "required": ["kind", "heading_rad"],
             "properties": {"kind": {"const": "heading"}, "heading_rad": _NUM}},
            {"type": "object", "additionalProperties": False, "required": ["kind"],
             "properties": {"kind": {"const": "wait"},
                            "duration_s": {"type": "number", "minimum": 0}}},
        ]}},
        "zones": {"type": "array", "maxItems": MAX_ZONES, "items": {"oneOf": [
            {"type": "object", "additionalProperties": False, "required": ["kind", "polygon"],
             "properties": {"kind": {"const": "keep_out"}, "polygon": _POLY, "name": _NAME}},
            {"type": "object", "additionalProperties": False,
             "required": ["kind", "polygon", "speed_mps"],
             "properties": {"kind": {"const": "speed_limit"}, "polygon": _POLY,
                            "speed_mps": {"type": "number", "minimum": SPEED_RANGE[0],
                                          "maximum": SPEED_RANGE[1]},
                            "name": _NAME}},
        ]}},
    },
}


def _zones(raw: Any, where: str) -> tuple[dict[str, Any], ...]:
    """Zones checked as the stack checks them (console/gnc/zones.py), as plain dicts."""
    if raw is None:
        return ()
    try:
        return tuple(z.to_dict() for z in zones_of(raw))
    except ZoneError as e:
        raise MissionFileError(f"{where}: {e}") from None


# ------------------------------------------------------------------------------ JSON
def dumps(mission: MissionFile) -> str:
    d: dict[str, Any] = {"format": FORMAT, "version": VERSION}
    if mission.origin is not None:
        d["origin"] = {"lat_deg": mission.origin.lat_deg, "lon_deg": mission.origin.lon_deg}
    d["items"] = [it.to_dict() for it in mission.items]
    d["zones"] = [dict(z) for z in mission.zones]
    return json.dumps(d, indent=1) + "\n"


def _parse_json(text: str | bytes, where: str) -> Any:
    if len(text) > MAX_FILE_BYTES:
        raise MissionFileError(f"{where}: larger than {MAX_FILE_BYTES // (1024 * 1024)} MiB")
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as e:
        raise MissionFileError(f"{where}: not JSON ({str(e)[:120]})") from None


def loads(text: str | bytes, where: str = "mission") -> MissionFile:
    d = _parse_json(text, where)
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise MissionFileError(f"{where}: not a usv-console mission (format must be {FORMAT!r})")
    if d.get("version") != VERSION:
        raise MissionFileError(f"{where}: version {d.get('version')!r} (this reads {VERSION})")
    extra = set(d) - {"format", "version", "origin", "items", "zones"}
    if extra:
        raise MissionFileError(f"{where}: unknown key(s) {', '.join(sorted(extra))}")
    origin = None
    if "origin" in d:
        o = d["origin"]
        if not (isinstance(o, dict) and set(o) == {"lat_deg", "lon_deg"}
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in o.values())):
            raise MissionFileError(f"{where}: origin must be {{lat_deg, lon_deg}}")
        origin = Origin(float(o["lat_deg"]), float(o["lon_deg"]))
    try:
        items = items_of(d.get("items"))
    except MissionError as e:
        raise MissionFileError(f"{where}: {e}") from None
    return MissionFile(items, _zones(d.get("zones"), where), origin)


def _read(path: str | Path) -> bytes:
    p = Path(path)
    try:
        if not p.is_file():
            raise MissionFileError(f"{p}: not a file")
        if p.stat().st_size > MAX_FILE_BYTES:
            raise MissionFileError(f"{p}: larger than {MAX_FILE_BYTES // (1024 * 1024)} MiB")
        return p.read_bytes()
    except OSError as e:
        raise MissionFileError(f"cannot read {p}: {e.strerror or e}") from None


def load(path: str | Path) -> MissionFile:
    """A mission file; ``.plan`` files go through :func:`load_plan` with their home as origin."""
    return loads(_read(path), str(path))


def save(path: str | Path, mission: MissionFile) -> Path:
    p = Path(path)
    p.write_text(dumps(mission), encoding="utf-8")
    return p


# ------------------------------------------------------------------------------ .plan
def _nan(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _si(cmd: int, params: list[float | None], seq: int, frame: int = MAV_FRAME_MISSION) -> dict:
    return {"type": "SimpleItem", "command": cmd, "frame": frame, "params": params,
            "autoContinue": True, "doJumpId": seq, "AMSLAltAboveTerrain": None,
            "Altitude": 0, "AltitudeMode": 1}


def plan_from_mission(mission: MissionFile, origin: Origin, *, cruise_speed: float = 0.2) -> dict:
    """The QGroundControl plan (a dict; ``json.dumps`` it) of ``mission``."""
    items: list[dict[str, Any]] = []

    def pos(it: MissionItem) -> tuple[float, float]:
        assert it.xy is not None
        return origin.to_latlon(*it.xy)

    for it in mission.items:
        if it.speed_mps is not None:
            items.append(_si(DO_CHANGE_SPEED, [1, it.speed_mps, -1, 0, 0, 0, 0], len(items) + 1))
        yaw = None if it.heading_rad is None else math.degrees(it.heading_rad)
        if it.kind == ItemKind.WAYPOINT:
            lat, lon = pos(it)
            items.append(_si(NAV_WAYPOINT, [0, it.accept_m or 0, 0, None, lat, lon, 0],
                             len(items) + 1, MAV_FRAME_GLOBAL_RELATIVE_ALT))
        elif it.kind == ItemKind.STATION_KEEP:
            lat, lon = pos(it)
            if it.duration_s is None:
                items.append(_si(NAV_LOITER_UNLIM, [0, 0, 0, yaw, lat, lon, 0], len(items) + 1,
                                 MAV_FRAME_GLOBAL_RELATIVE_ALT))
            else:
                items.append(_si(NAV_WAYPOINT, [it.duration_s, 0, 0, yaw, lat, lon, 0],
                                 len(items) + 1, MAV_FRAME_GLOBAL_RELATIVE_ALT))
        elif it.kind == ItemKind.HEADING:
            assert yaw is not None
            items.append(_si(CONDITION_YAW, [yaw % 360.0, 0, 0, 0, 0, 0, 0], len(items) + 1))
        else:  # wait
            d = -1 if it.duration_s is None else it.duration_s
            items.append(_si(NAV_DELAY, [d, -1, -1, -1, 0, 0, 0], len(items) + 1))
    def latlon(z: dict[str, Any]) -> list[list[float]]:
        return [list(origin.to_latlon(x, y)) for x, y in z["polygon"]]

    polygons, speed, names = [], [], {}
    for i, z in enumerate(mission.zones):
        if z["kind"] == "keep_out":
            if z.get("name"):
                names[str(len(polygons))] = z["name"]
            polygons.append({"inclusion": False, "version": 1, "polygon": latlon(z)})
        else:
            speed.append({"at": i, "polygon": latlon(z), "speed_mps": z["speed_mps"],
                          **({"name": z["name"]} if z.get("name") else {})})
    ext = {}
    if speed or names:
        ext = {EXTENSION_KEY: {"version": 1, "speedLimitZones": speed, "keepOutNames": names}}
    return {
        "fileType": "Plan", "version": 1, "groundStation": "usv-console",
        "mission": {"version": 2, "firmwareType": 0, "vehicleType": VEHICLE_SURFACE_BOAT,
                    "cruiseSpeed": cruise_speed, "hoverSpeed": cruise_speed,
                    "globalPlanAltitudeMode": 1,
                    "plannedHomePosition": [origin.lat_deg, origin.lon_deg, 0], "items": items},
        "geoFence": {"version": 2, "circles": [], "polygons": polygons},
        "rallyPoints": {"version": 2, "points": []},
        **ext,
    }


def _p(params: list, k: int) -> float | None:
    v = params[k] if k < len(params) else None
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"param {k + 1} is not a number")
    return float(v) if math.isfinite(v) else None


def mission_from_plan(plan: Any, origin: Origin | None = None, where: str = "plan") -> MissionFile:
    """Our mission of a QGroundControl plan; ``origin`` None: the plan's home position."""
    if not isinstance(plan, dict) or plan.get("fileType") != "Plan":
        raise MissionFileError(f"{where}: not a QGroundControl plan (fileType must be 'Plan')")
    m = plan.get("mission")
    if not isinstance(m, dict) or not isinstance(m.get("items"), list):
        raise MissionFileError(f"{where}: mission.items missing")
    if origin is None:
        home = m.get("plannedHomePosition")
        if not (isinstance(home, list) and len(home) >= 2
                and all(isinstance(v, (int, float)) for v in home[:2])):
            raise MissionFileError(f"{where}: no origin given and no plannedHomePosition")
        origin = Origin(float(home[0]), float(home[1]))
    out: list[dict[str, Any]] = []
    speed: float | None = None
    raw = m["items"]
    if len(raw) > 4 * MAX_ITEMS:
        raise MissionFileError(f"{where}: more than {4 * MAX_ITEMS} plan items")
    for i, si in enumerate(raw):
        w = f"{where}: mission.items[{i}]"
        if not isinstance(si, dict) or si.get("type") != "SimpleItem":
            raise MissionFileError(f"{w}: only SimpleItem items are read (got "
                                   f"{si.get('type') if isinstance(si, dict) else type(si).__name__})")
        cmd, params = si.get("command"), si.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{w}: params must be a list of 7")
        try:
            p1, p2, p4 = _p(params, 0), _p(params, 1), _p(params, 3)
            lat, lon = _p(params, 4), _p(params, 5)
        except ValueError as e:
            raise MissionFileError(f"{w}: {e}") from None

        def xy() -> list[float]:
            if lat is None or lon is None:
                raise MissionFileError(f"{w}: command {cmd} needs a latitude and longitude")
            return [round(c, 9) for c in origin.to_xy(lat, lon)]

        d: dict[str, Any]
        if cmd == DO_CHANGE_SPEED:
            speed = p2
            continue
        if cmd == NAV_WAYPOINT:
            if (p1 or 0) > 0 or p4 is not None:
                d = {"kind": "station_keep", "xy": xy(), "duration_s": p1 or 0.0}
                if p4 is not None:
                    d["heading_rad"] = math.radians(p4)
            else:
                d = {"kind": "waypoint", "xy": xy()}
                if p2:
                    d["accept_m"] = p2
        elif cmd == NAV_LOITER_UNLIM:
            d = {"kind": "station_keep", "xy": xy()}
            if p4 is not None:
                d["heading_rad"] = math.radians(p4)
        elif cmd == CONDITION_YAW:
            d = {"kind": "heading", "heading_rad": math.radians(p1 or 0.0)}
        elif cmd == NAV_DELAY:
            d = {"kind": "wait"} if p1 is None or p1 < 0 else {"kind": "wait", "duration_s": p1}
        else:
            raise MissionFileError(f"{w}: MAVLink command {cmd!r} is not one this console flies "
                                   "(16, 17, 93, 115, 178)")
        if speed is not None and d["kind"] in ("waypoint", "station_keep"):
            d["speed_mps"] = speed
            speed = None
        out.append(d)
    zones: list[dict[str, Any]] = []
    ext = plan.get(EXTENSION_KEY) or {}
    if not isinstance(ext, dict):
        raise MissionFileError(f"{where}: {EXTENSION_KEY} must be an object")
    names = ext.get("keepOutNames") or {}
    if not isinstance(names, dict):
        raise MissionFileError(f"{where}: {EXTENSION_KEY}.keepOutNames must be an object")

    def local(pts: Any, w: str) -> list[list[float]]:
        if not isinstance(pts, list) or len(pts) > MAX_ZONE_POINTS:
            raise MissionFileError(f"{w}: polygon missing (or over {MAX_ZONE_POINTS} points)")
        try:
            return [[round(c, 9) for c in origin.to_xy(float(a), float(b))] for a, b in pts]
        except (TypeError, ValueError):
            raise MissionFileError(f"{w}: expected [[lat, lon], ...]") from None

    fence = plan.get("geoFence") or {}
    for j, poly in enumerate(fence.get("polygons", []) if isinstance(fence, dict) else []):
        if not isinstance(poly, dict) or poly.get("inclusion", True):
            continue  # an inclusion fence (operating region) is not a keep-out zone
        z: dict[str, Any] = {"kind": "keep_out",
                             "polygon": local(poly.get("polygon"), f"{where}: geoFence.polygons[{j}]")}
        if names.get(str(j)):
            z["name"] = names[str(j)]
        zones.append(z)
    speed = ext.get("speedLimitZones") or []
    if not isinstance(speed, list) or len(speed) > MAX_ZONES:
        raise MissionFileError(f"{where}: {EXTENSION_KEY}.speedLimitZones must be a list of at "
                               f"most {MAX_ZONES}")
    for j, sz in enumerate(speed):
        w = f"{where}: {EXTENSION_KEY}.speedLimitZones[{j}]"
        if not isinstance(sz, dict):
            raise MissionFileError(f"{w}: expected {{polygon, speed_mps, at?, name?}}")
        z = {"kind": "speed_limit", "polygon": local(sz.get("polygon"), w),
             "speed_mps": sz.get("speed_mps")}
        if sz.get("name"):
            z["name"] = sz["name"]
        at = sz.get("at")
        k = at if isinstance(at, int) and not isinstance(at, bool) and 0 <= at <= len(zones) \
            else len(zones)
        zones.insert(k, z)  # where it was among the zones when written
    try:
        items = items_of(out)
    except MissionError as e:
        raise MissionFileError(f"{where}: {e}") from None
    return MissionFile(items, _zones(zones, where), origin)


def load_plan(path: str | Path, origin: Origin | None = None) -> MissionFile:
    return mission_from_plan(_parse_json(_read(path), str(path)), origin, str(path))


def save_plan(path: str | Path, mission: MissionFile, origin: Origin) -> Path:
    p = Path(path)
    p.write_text(json.dumps(plan_from_mission(mission, origin), indent=1) + "\n",
                 encoding="utf-8")
    return p
