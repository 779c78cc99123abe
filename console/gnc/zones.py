"""Zones (issue 18 item 3): keep-out polygons and speed-limit polygons in the map frame.

A :class:`Zone` is a closed polygon (metres, map frame, x north / y east as every map
point; at least three corners, the last joined to the first) of one kind:

* ``keep_out`` — the vessel must not enter it. The planner gets its cells (grown by the
  same inflation as walls) as blocked, the Dynamic Window treats its cells as obstacles,
  and the safety layer halts a command whose sweep would take the hull into it
  (docs/zones.md).
* ``speed_limit`` — inside it the vessel goes no faster than ``speed_mps``: the Dynamic
  Window refuses every candidate whose predicted trajectory touches the zone faster than
  the cap.

The plain form (API, scenario files, mission files, recordings) is
``{"kind": "keep_out" | "speed_limit", "polygon": [[x, y], ...], "speed_mps"?, "name"?}``;
:meth:`Zone.from_dict` checks it and raises :class:`ZoneError` (a ``ValueError``) with the
reason. Corners are taken by the even-odd rule (a self-crossing outline is accepted and
means what the even-odd rule says).

Everything here is pure and vectorised: point-in-zone tests over arrays of points (one
compiled pass over the points and the polygon's edges, :func:`warmup` compiles it), the
rasterisation of zones onto a grid (a bool mask of the cells a zone touches, or a float
grid of speed caps), and the speed cap at points. No state, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np
from numba import njit

__all__ = ["KEEP_OUT", "SPEED_LIMIT", "ZONE_KINDS", "MAX_ZONES", "MAX_ZONE_POINTS",
           "SPEED_RANGE", "Zone", "ZoneError", "ZoneLayers", "zones_of", "zones_to_dicts",
           "contains", "keep_out_mask", "speed_cap_grid", "speed_cap_at", "boundary_distance",
           "raster_mask", "warmup", "zone_layers"]

KEEP_OUT = "keep_out"
SPEED_LIMIT = "speed_limit"
ZONE_KINDS = (KEEP_OUT, SPEED_LIMIT)
MAX_ZONES = 64
"""Zones at most in one set (API, scenario, mission file)."""
MAX_ZONE_POINTS = 256
"""Corners at most of one zone's polygon."""
SPEED_RANGE = (0.01, 1.0)
"""A speed-limit zone's ``speed_mps`` [m/s] (the range of a mission item's speed)."""
COORD_LIMIT_M = 1e5
"""|x|, |y| of a corner at most [m]."""
MIN_AREA_M2 = 1e-4
"""A polygon with less area than this (collinear or repeated corners) is refused [m²]."""
MAX_NAME = 64
_KEYS = {"kind", "polygon", "speed_mps", "name"}


class ZoneError(ValueError):
    """A zone that cannot be used; the message says which and why."""


def _finite_number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


@dataclass(frozen=True)
class Zone:
    """One keep-out or speed-limit polygon (see the module docstring)."""

    kind: str
    polygon: tuple[tuple[float, float], ...]
    """Corners (x, y) [m] in the map frame, >= 3; closed implicitly."""
    speed_mps: float | None = None
    """The speed cap of a ``speed_limit`` zone [m/s]; None for ``keep_out``."""
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ZONE_KINDS:
            raise ZoneError(f"zone kind must be one of {', '.join(ZONE_KINDS)}, got {self.kind!r}")
        poly = self.polygon
        if not isinstance(poly, (list, tuple)) or not 3 <= len(poly) <= MAX_ZONE_POINTS:
            n = len(poly) if isinstance(poly, (list, tuple)) else type(poly).__name__
            raise ZoneError(f"a zone's polygon needs 3 to {MAX_ZONE_POINTS} points [x, y], got {n}")
        pts = []
        for i, p in enumerate(poly):
            if not (isinstance(p, (list, tuple)) and len(p) == 2 and all(_finite_number(c) for c in p)):
                raise ZoneError(f"polygon point {i}: expected [x, y], two finite numbers")
            x, y = float(p[0]), float(p[1])
            if abs(x) > COORD_LIMIT_M or abs(y) > COORD_LIMIT_M:
                raise ZoneError(f"polygon point {i} ({x:g}, {y:g}) is beyond ±{COORD_LIMIT_M:g} m")
            pts.append((x, y))
        object.__setattr__(self, "polygon", tuple(pts))
        a = abs(_signed_area(np.asarray(pts)))
        if a < MIN_AREA_M2:
            raise ZoneError(f"a zone's polygon must enclose an area (got {a:.2g} m²: collinear "
                            "or repeated points)")
        if self.kind == SPEED_LIMIT:
            s = self.speed_mps
            if not _finite_number(s) or not SPEED_RANGE[0] <= s <= SPEED_RANGE[1]:
                raise ZoneError(f"a speed_limit zone needs speed_mps in [{SPEED_RANGE[0]:g}, "
                                f"{SPEED_RANGE[1]:g}] m/s, got {s!r}")
            object.__setattr__(self, "speed_mps", float(s))
        elif self.speed_mps is not None:
            raise ZoneError("a keep_out zone takes no speed_mps")
        if not isinstance(self.name, str) or len(self.name) > MAX_NAME:
            raise ZoneError(f"a zone's name must be a string of at most {MAX_NAME} characters")
        p = np.asarray(pts, dtype=float)
        q = np.roll(p, -1, axis=0)
        # the edges (x0, y0, x1, y1), for the kernel (not a field: equality is the corners')
        object.__setattr__(self, "_edges", tuple(np.ascontiguousarray(a) for a in
                                                 (p[:, 0], p[:, 1], q[:, 0], q[:, 1])))

    # ------------------------------------------------------------------ plain form
    @classmethod
    def from_dict(cls, d: Any) -> "Zone":
        """The zone of ``{"kind", "polygon", "speed_mps"?, "name"?}`` (a :class:`Zone` passes)."""
        if isinstance(d, Zone):
            return d
        if not isinstance(d, dict):
            raise ZoneError(f"a zone must be an object {{kind, polygon, speed_mps?, name?}}, "
                            f"got {type(d).__name__}")
        extra = set(d) - _KEYS
        if extra:
            raise ZoneError(f"unknown zone key(s) {', '.join(sorted(map(str, extra)))} "
                            f"(allowed: {', '.join(sorted(_KEYS))})")
        if "kind" not in d or "polygon" not in d:
            raise ZoneError("a zone needs kind and polygon")
        return cls(kind=d["kind"], polygon=d["polygon"], speed_mps=d.get("speed_mps"),
                   name=d.get("name", ""))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "polygon": [list(p) for p in self.polygon]}
        if self.speed_mps is not None:
            out["speed_mps"] = self.speed_mps
        if self.name:
            out["name"] = self.name
        return out

    # ------------------------------------------------------------------ geometry
    @property
    def points(self) -> np.ndarray:
        """(n, 2) corners."""
        return np.asarray(self.polygon, dtype=float)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m]."""
        p = self.points
        return float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Bool (...,) : each point (..., 2) inside the polygon (even-odd rule)."""
        return self.inside_and_distance(points)[0]

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(...,) distance of each point (..., 2) to the outline [m] (0 on it)."""
        return self.inside_and_distance(points)[1]

    def inside_and_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(inside (...,) bool, distance to the outline (...,) [m]) of points (..., 2), in one
        pass over the edges."""
        pts = np.asarray(points, dtype=float)
        shape = pts.shape[:-1]
        flat = pts.reshape(-1, 2)
        ins = np.empty(flat.shape[0], dtype=np.bool_)
        dist = np.empty(flat.shape[0])
        _polygon_kernel(np.ascontiguousarray(flat[:, 0]), np.ascontiguousarray(flat[:, 1]),
                        *self._edges, ins, dist)
        return ins.reshape(shape), dist.reshape(shape)

    def describe(self) -> str:
        """``keep-out zone 'pier' (4 corners)`` for messages."""
        what = "keep-out zone" if self.kind == KEEP_OUT else f"speed-limit zone ({self.speed_mps:g} m/s)"
        return f"{what}{f' {self.name!r}' if self.name else ''}"


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


@njit(cache=True)
def _polygon_kernel(px, py, x0, y0, x1, y1, inside, dist):
    """Even-odd containment and distance to the outline of each point (px, py) for the
    polygon of edges (x0, y0) -> (x1, y1)."""
    n_e = x0.shape[0]
    for m in range(px.shape[0]):
        x = px[m]
        y = py[m]
        ins = False
        best = math.inf
        for k in range(n_e):
            ax = x0[k]
            ay = y0[k]
            dx = x1[k] - ax
            dy = y1[k] - ay
            if (ay > y) != (y1[k] > y) and x < dx * (y - ay) / dy + ax:
                ins = not ins
            L2 = dx * dx + dy * dy
            u = 0.0
            if L2 > 0.0:
                u = ((x - ax) * dx + (y - ay) * dy) / L2
                u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
            qx = ax + u * dx - x
            qy = ay + u * dy - y
            d2 = qx * qx + qy * qy
            if d2 < best:
                best = d2
        inside[m] = ins
        dist[m] = math.sqrt(best)


def warmup() -> None:
    """Compile (or load from numba's cache) the polygon kernel (the safety layer does this
    before a loop starts)."""
    Zone(KEEP_OUT, ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))).contains(np.zeros((1, 2)))


def boundary_distance(zone: Zone, points: np.ndarray) -> np.ndarray:
    """Signed distance of points (..., 2) to ``zone``: negative inside, positive outside [m]."""
    d = zone.distance(points)
    return np.where(zone.contains(points), -d, d)


# ------------------------------------------------------------------------------ sets
def zones_of(raw: Any) -> tuple[Zone, ...]:
    """Validated zones of a list of plain zones (or :class:`Zone`s), at most MAX_ZONES; the
    error names the zone (``zone 2: …``)."""
    if raw is None:
        return ()
    if not isinstance(raw, (list, tuple)):
        raise ZoneError(f"zones must be a list of zones, got {type(raw).__name__}")
    if len(raw) > MAX_ZONES:
        raise ZoneError(f"at most {MAX_ZONES} zones, got {len(raw)}")
    out = []
    for i, z in enumerate(raw):
        try:
            out.append(Zone.from_dict(z))
        except ZoneError as e:
            raise ZoneError(f"zone {i}: {e}") from None
    return tuple(out)


def zones_to_dicts(zones: Iterable[Zone]) -> list[dict[str, Any]]:
    return [z.to_dict() for z in zones]


def contains(zones: Iterable[Zone], points: np.ndarray, kind: str | None = KEEP_OUT) -> np.ndarray:
    """Bool (...,): each point inside any zone of ``kind`` (None: of any kind)."""
    pts = np.asarray(points, dtype=float)
    out = np.zeros(pts.shape[:-1], dtype=bool)
    for z in zones:
        if kind is None or z.kind == kind:
            out |= z.contains(pts)
    return out


def speed_cap_at(zones: Iterable[Zone], points: np.ndarray) -> np.ndarray:
    """(...,) the lowest ``speed_mps`` of the speed-limit zones each point is in (inf: none)."""
    pts = np.asarray(points, dtype=float)
    cap = np.full(pts.shape[:-1], np.inf)
    for z in zones:
        if z.kind == SPEED_LIMIT:
            cap = np.where(z.contains(pts), np.minimum(cap, z.speed_mps), cap)
    return cap


# ------------------------------------------------------------------------------ rasters
def _cells_window(zone: Zone, shape: tuple[int, int], resolution: float,
                  origin: tuple[float, float]) -> tuple[slice, slice] | None:
    x0, x1, y0, y1 = zone.bounds
    nx, ny = shape
    i0 = max(0, int(math.floor((x0 - origin[0]) / resolution)) - 1)
    i1 = min(nx, int(math.floor((x1 - origin[0]) / resolution)) + 2)
    j0 = max(0, int(math.floor((y0 - origin[1]) / resolution)) - 1)
    j1 = min(ny, int(math.floor((y1 - origin[1]) / resolution)) + 2)
    if i1 <= i0 or j1 <= j0:
        return None
    return slice(i0, i1), slice(j0, j1)


def raster_mask(zone: Zone, shape: tuple[int, int], resolution: float,
                origin: tuple[float, float], *, touch: bool = True) -> np.ndarray:
    """Bool [nx, ny]: the cells of ``zone``. ``touch``: every cell the polygon touches (its
    centre inside, or the outline within half a cell diagonal of it — conservative, what a
    keep-out zone needs); else only the cells whose centre is inside."""
    res = float(resolution)
    out = np.zeros(shape, dtype=bool)
    win = _cells_window(zone, shape, res, origin)
    if win is None:
        return out
    sx, sy = win
    cx = origin[0] + (np.arange(sx.start, sx.stop) + 0.5) * res
    cy = origin[1] + (np.arange(sy.start, sy.stop) + 0.5) * res
    c = np.stack(np.meshgrid(cx, cy, indexing="ij"), axis=-1)
    m = zone.contains(c)
    if touch:
        m |= zone.distance(c) <= res * math.sqrt(0.5) + 1e-9
    out[sx, sy] = m
    return out


def keep_out_mask(zones: Iterable[Zone], shape: tuple[int, int], resolution: float,
                  origin: tuple[float, float]) -> np.ndarray:
    """Bool [nx, ny]: every cell a keep-out zone touches (:func:`raster_mask` with touch)."""
    out = np.zeros(shape, dtype=bool)
    for z in zones:
        if z.kind == KEEP_OUT:
            out |= raster_mask(z, shape, resolution, origin)
    return out


def speed_cap_grid(zones: Iterable[Zone], shape: tuple[int, int], resolution: float,
                   origin: tuple[float, float]) -> np.ndarray | None:
    """Float [nx, ny]: the speed cap of each cell [m/s] (inf where none; the lowest where
    zones overlap; a cell the zone touches counts as in it), or None without speed-limit
    zones."""
    out = None
    for z in zones:
        if z.kind != SPEED_LIMIT:
            continue
        if out is None:
            out = np.full(shape, np.inf)
        m = raster_mask(z, shape, resolution, origin)
        out[m] = np.minimum(out[m], z.speed_mps)
    return out


# ------------------------------------------------------------------------------ the stack's
@dataclass(frozen=True, eq=False)
class ZoneLayers:
    """The zones on one grid, for the planner and the Dynamic Window (built once per set of
    zones and grid: console/gnc/stack.py ``zone_layers``)."""

    key: Any
    shape: tuple[int, int]
    resolution: float
    origin: tuple[float, float]
    keep_out: np.ndarray | None
    """Bool [nx, ny]: cells a keep-out zone touches; None without keep-out zones."""
    global_blocked: np.ndarray | None
    """``keep_out`` grown by the planner's inflation radius (like walls, for A*)."""
    local_blocked: np.ndarray | None
    """``keep_out`` grown by hull radius + the local inflation (the DW's intersection check)."""
    hull_blocked: np.ndarray | None
    """``keep_out`` grown by the hull radius only (the DW's escape check)."""
    outline: np.ndarray | None
    """The outline cells of ``keep_out`` (the DW's distance function: the nearest zone cell
    to a point outside is on it)."""
    speed_cap: np.ndarray | None
    """Float [nx, ny] speed cap of each cell [m/s] (inf: none); None without speed-limit zones."""

    def _cell(self, xy: np.ndarray) -> tuple[int, int] | None:
        c = np.floor((np.asarray(xy, float)[:2] - np.asarray(self.origin)) / self.resolution)
        i, j = int(c[0]), int(c[1])
        if 0 <= i < self.shape[0] and 0 <= j < self.shape[1]:
            return i, j
        return None

    def cell_in(self, mask: np.ndarray | None, xy: np.ndarray) -> bool:
        """Whether the cell of point ``xy`` is set in ``mask`` (False off the grid)."""
        c = self._cell(xy)
        return mask is not None and c is not None and bool(mask[c])

    def inside_keep_out(self, xy: np.ndarray) -> bool:
        """The cell of ``xy`` is one a keep-out zone touches."""
        return self.cell_in(self.keep_out, xy)

    def cap_at(self, xy: np.ndarray) -> float:
        """The speed cap of the cell of ``xy`` [m/s] (inf: none)."""
        c = self._cell(xy)
        if self.speed_cap is None or c is None:
            return math.inf
        return float(self.speed_cap[c])


def zone_layers(zones: Iterable[Zone], shape: tuple[int, int], resolution: float,
                origin: tuple[float, float], *, global_m: float, hull_m: float, local_m: float,
                key: Any = None) -> ZoneLayers:
    """:class:`ZoneLayers` of ``zones`` on the grid: keep-out cells grown by ``global_m``
    (A*), ``local_m`` (the DW) and ``hull_m`` (the DW's escape check) [m]."""
    from scipy import ndimage

    from console.gnc.inflate import inflate

    zones = tuple(zones)
    res = float(resolution)
    ko = g = lo = hu = outline = None
    if any(z.kind == KEEP_OUT for z in zones):
        ko = keep_out_mask(zones, shape, res, origin)
        g, lo, hu = (np.zeros(shape, dtype=bool) for _ in range(3))
        ii, jj = np.nonzero(ko)
        if len(ii):  # grown within the zones' window only (the rest stays free)
            pad = int(math.ceil(max(global_m, local_m, hull_m) / res)) + 2
            w = (slice(max(0, ii.min() - pad), min(shape[0], ii.max() + pad + 1)),
                 slice(max(0, jj.min() - pad), min(shape[1], jj.max() + pad + 1)))
            for out, r in ((g, global_m), (lo, local_m), (hu, hull_m)):
                out[w] = inflate(ko[w], r / res)
        outline = ko & ~ndimage.binary_erosion(ko, border_value=0)
        for a in (ko, g, lo, hu, outline):
            a.setflags(write=False)
    cap = speed_cap_grid(zones, shape, res, origin)
    if cap is not None:
        cap.setflags(write=False)
    return ZoneLayers(key, tuple(shape), res, (float(origin[0]), float(origin[1])), ko, g, lo,
                      hu, outline, cap)
