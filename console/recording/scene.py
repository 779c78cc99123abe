"""The ``/scene`` channel: what the console's viewer draws, as one ``foxglove.SceneUpdate``
(issue 21 item 7), so Foxglove's 3D panel shows it with no set-up.

Entities, every guidance tick, each replacing the one of the same id before it:

* ``hull`` (frame ``vessel``, frame-locked): the hull's disc and a bow arrow;
* ``zones`` (frame ``vessel``): the safety layer's stop (red) and slow (yellow) distances
  as flat discs, when its collision monitor is on;
* ``dw``: each Dynamic Window candidate as a line from the vessel to its end point, green
  when admissible, red when not (two line lists); ``dw_chosen``: the chosen candidate's
  whole predicted trajectory (blue); empty on a tick without a DW;
* ``obstacles``: the scenario's obstacles at the tick's time (the simulator's: circles as
  cylinders, boxes as cubes, polygons as outlines; the physical ones orange, the virtual ones
  magenta, the a-priori map's grey);
* ``tracks``: each tracked obstacle as a cylinder of its radius, its velocity as an arrow of
  one second's travel, and its id as text.

The builders here only make plain dicts (JSON-ready, finite numbers); the recorder's writer
thread and the live Foxglove server (console/apps/foxglove_live.py) both use them.  Shapes are
primitives rather than point lists where Foxglove has one (a disc, a cube): the encoding of
every point is what a scene message costs.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

__all__ = ["ENTITY_IDS", "entity", "line", "scene_update", "yaw_quaternion"]

ENTITY_IDS = ("hull", "zones", "dw", "dw_chosen", "obstacles", "tracks")

_LISTS = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")
_IDENT_Q = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ZERO = {"x": 0.0, "y": 0.0, "z": 0.0}
_LINE_STRIP, _LINE_LOOP, _LINE_LIST = 0, 1, 2


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


HULL = _rgba(0.15, 0.45, 0.95)
STOP_ZONE = _rgba(0.9, 0.1, 0.1, 0.8)
SLOW_ZONE = _rgba(1.0, 0.75, 0.0, 0.8)
ADMISSIBLE = _rgba(0.2, 0.75, 0.3, 0.6)
REFUSED = _rgba(0.85, 0.2, 0.2, 0.35)
CHOSEN = _rgba(0.1, 0.35, 1.0, 1.0)
OBSTACLE = {"physical": _rgba(0.95, 0.5, 0.1), "virtual": _rgba(0.85, 0.2, 0.85),
            "in_map": _rgba(0.55, 0.55, 0.55)}
TRACK = _rgba(0.95, 0.3, 0.1, 0.5)
TRACK_ARROW = _rgba(1.0, 0.1, 0.1, 1.0)
TEXT = _rgba(1.0, 1.0, 1.0, 1.0)


def yaw_quaternion(psi: float) -> dict[str, float]:
    """Orientation of heading ψ in the world frame (z down): ``(0, 0, sin ψ/2, cos ψ/2)``."""
    h = 0.5 * float(psi)
    return {"x": 0.0, "y": 0.0, "z": math.sin(h), "w": math.cos(h)}


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _r(x: Any, nd: int = 4) -> float:
    x = float(x)
    return round(x, nd) if math.isfinite(x) else 0.0


def _pt(x: Any, y: Any) -> dict[str, float]:
    return {"x": _r(x), "y": _r(y), "z": 0.0}


_ORIGIN = {"position": _ZERO, "orientation": _IDENT_Q}
"""The identity pose (shared: the messages are encoded, never changed)."""


def _pose(x: float = 0.0, y: float = 0.0, psi: float = 0.0) -> dict:
    if not (x or y or psi):
        return _ORIGIN
    return {"position": _pt(x, y), "orientation": yaw_quaternion(psi) if psi else _IDENT_Q}


def line(kind: int, points: list, color: dict, thickness: float = 0.02, *,
          colors: list | None = None) -> dict:
    return {"type": kind, "pose": _pose(), "thickness": thickness, "scale_invariant": False,
            "points": points, "color": color, "colors": colors or [], "indices": []}


try:  # points go out already encoded when the encoder is orjson (the recorder's, the live feed's)
    from orjson import Fragment as _Fragment
    from orjson import dumps as _odumps
except ImportError:  # pragma: no cover - orjson is a dependency
    _Fragment = None


def _pts(xy: Any) -> Any:
    """(n, 2) positions as Point3 dicts (z = 0), rounded to 0.1 mm, non-finite -> 0: a list
    of dicts, or with orjson the same JSON already written (an ``orjson.Fragment``: orjson
    writes the (n, 2) array, and three byte replacements make its pairs Point3 objects)."""
    a = np.asarray(xy, dtype=float).reshape(-1, 2)
    return _points(np.round(np.where(np.isfinite(a), a, 0.0), 4))


def _points(a: np.ndarray) -> Any:
    """:func:`_pts` of finite (n, 2) positions rounded already."""
    if _Fragment is not None:
        if not len(a):
            return _Fragment(b"[]")
        b = _odumps(a, option=_NUMPY).replace(b"],[", b"|").replace(b",", b',"y":')
        return _Fragment(b'[{"x":' + b[2:-2].replace(b"|", b',"z":0.0},{"x":') + b',"z":0.0}]')
    return [{"x": x, "y": y, "z": 0.0} for x, y in a.tolist()]


if _Fragment is not None:
    from orjson import OPT_SERIALIZE_NUMPY as _NUMPY


@lru_cache(maxsize=32)
def _fan_indices(k: int) -> Any:
    """A line list's indices from point 0 (the vessel) to each of points 1..k."""
    idx = [i for j in range(1, k + 1) for i in (0, j)]
    return idx if _Fragment is None else _Fragment(_odumps(idx))


def entity(ns: int, eid: str, frame: str = "world", *, frame_locked: bool = False,
            metadata: Mapping[str, Any] | None = None, **prims: list) -> dict:
    e: dict[str, Any] = {"timestamp": _stamp(ns), "frame_id": frame, "id": eid,
                         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": frame_locked,
                         "metadata": [{"key": str(k), "value": str(v)}
                                      for k, v in (metadata or {}).items()]}
    for k in _LISTS:
        e[k] = prims.get(k, [])
    return e


def _disc(radius: float, color: dict, height: float) -> dict:
    d = 2.0 * radius
    return {"pose": _pose(), "size": {"x": d, "y": d, "z": height}, "bottom_scale": 1.0,
            "top_scale": 1.0, "color": color}


@lru_cache(maxsize=8)
def _vessel_parts(radius: float, zones: tuple[float, float] | None) -> tuple[dict, dict]:
    """The hull's and the zones' primitives (the same every tick: built once per config)."""
    bow = {"pose": _pose(), "shaft_length": radius, "shaft_diameter": 0.03,
           "head_length": 0.4 * radius, "head_diameter": 0.09, "color": HULL}
    hull = {"metadata": {"radius_m": radius}, "cylinders": [_disc(radius, HULL, 0.08)],
            "arrows": [bow]}
    if zones is None:
        return hull, {"metadata": {}}
    stop, slow = zones
    return hull, {"metadata": {"stop_m": f"{stop:.3f}", "slow_m": f"{slow:.3f}"},
                  "cylinders": [_disc(stop, STOP_ZONE, 0.02), _disc(slow, SLOW_ZONE, 0.01)]}


def _vessel(ns: int, radius: float, safety: Any) -> tuple[dict, dict]:
    zones = None
    if safety is not None and getattr(safety, "enabled", False) \
            and getattr(safety, "collision_monitor", False):
        zones = (radius + float(safety.stop_clearance_m), radius + float(safety.slow_clearance_m))
    hull, zone = _vessel_parts(radius, zones)
    return (entity(ns, "hull", "vessel", frame_locked=True, **hull),
            entity(ns, "zones", "vessel", frame_locked=True, **zone))


def _dw(ns: int, r: Any) -> tuple[dict, dict]:
    if r is None:
        return entity(ns, "dw"), entity(ns, "dw_chosen")
    traj = np.asarray(r.trajectories, dtype=float)
    n = traj.shape[0]
    ok = np.asarray(r.admissible, dtype=bool)
    best = int(r.best)
    # every point of both entities rounded at once: the vessel, the n tips, the chosen path
    pts = np.concatenate([traj[:1, 0], traj[:, r.end_index]]
                         + ([traj[best]] if best >= 0 else []))
    pts = np.round(np.where(np.isfinite(pts), pts, 0.0), 4)
    p0, tips = pts[:1], pts[1:n + 1]
    n_ok = int(np.count_nonzero(ok))
    lines = []
    for sel, k, color in ((ok, n_ok, ADMISSIBLE), (~ok, n - n_ok, REFUSED)):
        if k:  # a line list through indices: point 0 is the vessel, 1..k the tips
            seg = line(_LINE_LIST, _points(np.concatenate([p0, tips[sel]])), color, 0.008)
            seg["indices"] = _fan_indices(k)
            lines.append(seg)
    dw = entity(ns, "dw", metadata={"candidates": n, "admissible": n_ok, "best": best},
                lines=lines)
    chosen = [] if best < 0 else [line(_LINE_STRIP, _points(pts[n + 1:]), CHOSEN, 0.03)]
    meta = {} if best < 0 else {"index": best, "score": f"{float(r.score[best]):.4f}"}
    return dw, entity(ns, "dw_chosen", metadata=meta, lines=chosen)


def _obstacles(ns: int, obstacles: Iterable[Any], t: float) -> dict:
    """Circles as cylinders, boxes as cubes, polygons as outlines (at time ``t``)."""
    cyl, cubes, lines, names = [], [], [], []
    for o in obstacles:
        color = OBSTACLE["virtual" if o.virtual else ("in_map" if o.in_map else "physical")]
        names.append(o.name or o.kind)
        if o.kind == "circle":
            c = o.position(t)
            cyl.append({**_disc(o.radius, color, 0.3), "pose": _pose(c[0], c[1])})
        elif o.kind == "box":
            c = o.position(t)
            cubes.append({"pose": _pose(c[0], c[1], o.heading_rad),
                          "size": {"x": o.size[0], "y": o.size[1], "z": 0.3}, "color": color})
        else:
            lines.append(line(_LINE_LOOP, _pts(o.polygon(t)), color, 0.02))
    return entity(ns, "obstacles", metadata={"names": ", ".join(names)}, cylinders=cyl,
                  cubes=cubes, lines=lines)


def _track_fields(o: Any) -> tuple[Any, np.ndarray, np.ndarray, float]:
    get = o.get if isinstance(o, Mapping) else (lambda k, d=None: getattr(o, k, d))
    pos = get("position", None)
    if pos is None:
        pos = get("center", (math.nan, math.nan))
    vel = get("velocity", None)
    v = np.zeros(2) if vel is None else np.asarray(vel, dtype=float)[:2]
    rad = get("radius", None)
    return get("id", 0), np.asarray(pos, dtype=float)[:2], np.nan_to_num(v), \
        float(rad) if rad is not None and math.isfinite(float(rad)) else 0.2


def _tracks(ns: int, tracks: Sequence[Any]) -> dict:
    cyl, arrows, texts = [], [], []
    for o in tracks:
        tid, p, v, rad = _track_fields(o)
        if not np.all(np.isfinite(p)):
            continue
        d = 2.0 * rad
        cyl.append({"pose": _pose(*p), "size": {"x": d, "y": d, "z": 0.05},
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": TRACK})
        speed = float(np.hypot(*v))
        if speed > 1e-3:
            head = min(0.15, 0.5 * speed)
            arrows.append({"pose": _pose(p[0], p[1], math.atan2(v[1], v[0])),
                           "shaft_length": _r(max(speed - head, 1e-3)), "shaft_diameter": 0.03,
                           "head_length": _r(head), "head_diameter": 0.09,
                           "color": TRACK_ARROW})
        texts.append({"pose": _pose(p[0], p[1] - rad - 0.1), "billboard": True, "font_size": 14.0,
                      "scale_invariant": True, "color": TEXT,
                      "text": f"#{tid} {speed:.2f} m/s"})
    return entity(ns, "tracks", metadata={"count": len(cyl)}, cylinders=cyl, arrows=arrows,
                   texts=texts)


def scene_update(ns: int, *, t: float, config: Any = None, dw: Any = None,
                 obstacles: Iterable[Any] = (), tracks: Sequence[Any] = ()) -> dict:
    """One ``foxglove.SceneUpdate`` with every entity of :data:`ENTITY_IDS` (empty when its
    layer has nothing now), stamped ``ns``; ``t`` is the loop time the obstacles move by."""
    vessel = getattr(config, "vessel", None)
    radius = float(getattr(vessel, "hull_radius_m", 0.274))
    dw_e, chosen = _dw(ns, dw)
    hull, zones = _vessel(ns, radius, getattr(config, "safety", None))
    return {"deletions": [], "entities": [
        hull, zones, dw_e, chosen, _obstacles(ns, obstacles, t), _tracks(ns, tracks)]}
