"""Scenario obstacles (DESIGN.md §5; thesis ch. 6.6.2, 7.2-7.6).

An :class:`Obstacle` is a box, circle or polygon that moves with piecewise-constant velocity:
``velocity`` from t = 0 and a new velocity from each ``VelocityChange.at_s`` on. The
:class:`ObstacleWorld` answers the two questions the simulator asks of a set of them:
signed distance (collision, clearance) and rasterisation into an :class:`OccupancyGrid`
(the a-priori map, virtual obstacles of ch. 7.6).

Categories used by ``which`` / ``only``:

* ``"physical"``: obstacles that exist in the water (``virtual`` is False) — the LIDAR sees
  them and the hull can hit them.
* ``"virtual"``: obstacles that exist only in the map (ch. 7.6).
* ``"in_map"``: obstacles of the a-priori map: ``in_map`` or ``virtual``.
* ``"all"``: every obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from console.gnc.grid import OccupancyGrid

KINDS = ("box", "circle", "polygon")
CATEGORIES = ("physical", "virtual", "in_map", "all")
CIRCLE_VERTICES = 64
"""Vertices of the polygon :meth:`Obstacle.polygon` returns for a circle (drawing only)."""


@dataclass(frozen=True)
class VelocityChange:
    """From ``at_s`` [s] on, the obstacle moves with ``velocity`` [m/s] (world frame)."""

    at_s: float
    velocity: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "at_s", float(self.at_s))
        object.__setattr__(self, "velocity", (float(self.velocity[0]), float(self.velocity[1])))


@dataclass(frozen=True)
class Obstacle:
    """A rigid, non-rotating obstacle with piecewise-constant velocity."""

    kind: str
    """"box" | "circle" | "polygon"."""
    center: tuple[float, float]
    """World position at t = 0 [m] (polygon: centroid of its points)."""
    radius: float = 0.0
    """Circle radius [m]."""
    size: tuple[float, float] = (0.0, 0.0)
    """Box (w, h) [m]: w along the box's own x-axis, h along its y-axis."""
    heading_rad: float = 0.0
    """Box rotation [rad], positive as ψ (from world x towards world y)."""
    points: tuple[tuple[float, float], ...] = ()
    """Polygon vertices relative to ``center`` [m]."""
    velocity: tuple[float, float] = (0.0, 0.0)
    """World-frame velocity from t = 0 [m/s]."""
    changes: tuple[VelocityChange, ...] = ()
    """Velocity changes, sorted by ``at_s``."""
    in_map: bool = False
    """Part of the a-priori map."""
    virtual: bool = False
    """Exists only in the map: not seen by the LIDAR, not collided with (ch. 7.6)."""
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"obstacle kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        object.__setattr__(self, "center", (float(self.center[0]), float(self.center[1])))
        object.__setattr__(self, "velocity", (float(self.velocity[0]), float(self.velocity[1])))
        object.__setattr__(self, "size", (float(self.size[0]), float(self.size[1])))
        pts = tuple((float(p[0]), float(p[1])) for p in self.points)
        object.__setattr__(self, "points", pts)
        ch = tuple(
            c if isinstance(c, VelocityChange)
            else VelocityChange(float(c[0]), (float(c[1][0]), float(c[1][1])))
            for c in self.changes
        )
        ch = tuple(sorted(ch, key=lambda c: c.at_s))
        object.__setattr__(self, "changes", ch)
        if self.kind == "circle" and not self.radius > 0.0:
            raise ValueError(f"circle obstacle {self.name!r}: radius must be > 0")
        if self.kind == "box" and not (self.size[0] > 0.0 and self.size[1] > 0.0):
            raise ValueError(f"box obstacle {self.name!r}: size must be > 0")
        if self.kind == "polygon" and len(pts) < 3:
            raise ValueError(f"polygon obstacle {self.name!r}: needs at least 3 points")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_points(cls, points: Sequence[Sequence[float]], **kw: object) -> "Obstacle":
        """A polygon from world-frame vertices; ``center`` = area centroid of the polygon
        (vertex mean for a degenerate, zero-area one) and ``points`` relative to it."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(p) < 3:
            raise ValueError("a polygon needs at least 3 points")
        x, y = p[:, 0], p[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        area = 0.5 * cross.sum()
        if abs(area) > 1e-12:
            c = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)
        else:
            c = p.mean(axis=0)
        rel = tuple((float(a), float(b)) for a, b in p - c)
        center = (float(c[0]), float(c[1]))
        return cls(kind="polygon", center=center, points=rel, **kw)  # type: ignore[arg-type]

    @classmethod
    def box(cls, center: Sequence[float], size: Sequence[float], heading_rad: float = 0.0,
            **kw: object) -> "Obstacle":
        return cls(kind="box", center=tuple(center), size=tuple(size),  # type: ignore[arg-type]
                   heading_rad=heading_rad, **kw)

    @classmethod
    def circle(cls, center: Sequence[float], radius: float, **kw: object) -> "Obstacle":
        return cls(kind="circle", center=tuple(center),  # type: ignore[arg-type]
                   radius=radius, **kw)

    # ------------------------------------------------------------------ motion
    @property
    def moving(self) -> bool:
        """True if the obstacle ever has a non-zero velocity."""
        if self.velocity != (0.0, 0.0):
            return True
        return any(tuple(c.velocity) != (0.0, 0.0) for c in self.changes)

    def velocity_at(self, t: float) -> np.ndarray:
        """World velocity [m/s] at time ``t`` (a change at ``at_s`` applies from ``at_s`` on)."""
        v = self.velocity
        for c in self.changes:
            if t >= c.at_s:
                v = c.velocity
            else:
                break
        return np.array(v, dtype=float)

    def position(self, t: float) -> np.ndarray:
        """World position [m] at time ``t``: integral of the piecewise-constant velocity.

        Before t = 0 the initial velocity is extrapolated backwards.
        """
        x, y = self.center
        vx, vy = self.velocity
        t0 = 0.0
        for c in self.changes:
            if c.at_s >= t:
                break
            ts = max(c.at_s, t0)
            x += vx * (ts - t0)
            y += vy * (ts - t0)
            t0 = ts
            vx, vy = float(c.velocity[0]), float(c.velocity[1])
        dt = t - t0
        return np.array([x + vx * dt, y + vy * dt])

    def shifted(self, dt: float) -> "Obstacle":
        """The same motion seen from a clock that starts at ``dt``: ``shifted(dt).position(t)
        == position(t + dt)`` for t >= 0 (a console recording's t = 0 is its console time
        ``t0_s``)."""
        if dt == 0.0 or not self.moving:
            return self
        from dataclasses import replace

        c = self.position(dt)
        v = self.velocity_at(dt)
        later = tuple(VelocityChange(ch.at_s - dt, ch.velocity) for ch in self.changes
                      if ch.at_s > dt)
        return replace(self, center=(float(c[0]), float(c[1])),
                       velocity=(float(v[0]), float(v[1])), changes=later)

    # ------------------------------------------------------------------ geometry
    def local_polygon(self) -> np.ndarray | None:
        """(k, 2) vertices relative to the current position (None for a circle)."""
        if self.kind == "box":
            w2, h2 = 0.5 * self.size[0], 0.5 * self.size[1]
            c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
            corners = np.array([[w2, h2], [-w2, h2], [-w2, -h2], [w2, -h2]])
            R = np.array([[c, -s], [s, c]])  # R(ψ) of eq. 5.3, 2-D part
            return corners @ R.T
        if self.kind == "polygon":
            return np.array(self.points, dtype=float)
        return None

    def polygon(self, t: float) -> np.ndarray:
        """(k, 2) world vertices at time ``t``; a circle gives a fine inscribed polygon of
        :data:`CIRCLE_VERTICES` vertices (for drawing; distances use the exact circle)."""
        p = self.position(t)
        loc = self.local_polygon()
        if loc is None:
            a = np.linspace(0.0, 2.0 * math.pi, CIRCLE_VERTICES, endpoint=False)
            loc = self.radius * np.column_stack([np.cos(a), np.sin(a)])
        return loc + p

    def in_category(self, which: str) -> bool:
        if which == "all":
            return True
        if which == "physical":
            return not self.virtual
        if which == "virtual":
            return self.virtual
        if which == "in_map":
            return self.in_map or self.virtual
        raise ValueError(f"unknown obstacle category {which!r} (one of {', '.join(CATEGORIES)})")


class ObstacleWorld:
    """A set of obstacles with vectorised geometric queries."""

    def __init__(self, obstacles: Sequence[Obstacle] = ()) -> None:
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        self._packs: dict[str, tuple] = {}
        self._static_pos: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.obstacles)

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.obstacles)

    def select(self, which: str = "all", *, include_virtual: bool = True,
               only: str | None = None) -> list[Obstacle]:
        """Obstacles of category ``which``; ``include_virtual=False`` drops virtual ones;
        ``only`` is a category word (see module doc) or an obstacle name."""
        obs = [o for o in self.obstacles if o.in_category(which)]
        if not include_virtual:
            obs = [o for o in obs if not o.virtual]
        if only is not None:
            if only in CATEGORIES:
                obs = [o for o in obs if o.in_category(only)]
            else:
                if not any(o.name == only for o in self.obstacles):
                    raise ValueError(f"no obstacle named {only!r}")
                obs = [o for o in obs if o.name == only]
        return obs

    def _packed(self, which: str) -> tuple:
        """Per category, cached: local edges (E, 4) + owner index, circles + owner index."""
        pk = self._packs.get(which)
        if pk is None:
            obs = [o for o in self.obstacles if o.in_category(which)]
            edges, eown, rad, cown = [], [], [], []
            for k, o in enumerate(obs):
                loc = o.local_polygon()
                if loc is None:
                    rad.append(o.radius)
                    cown.append(k)
                else:
                    edges.append(np.hstack([loc, np.roll(loc, -1, axis=0)]))
                    eown.extend([k] * len(loc))
            pk = (
                tuple(obs),
                np.vstack(edges) if edges else np.zeros((0, 4)),
                np.array(eown, dtype=np.int64),
                np.array(rad, dtype=float),
                np.array(cown, dtype=np.int64),
                any(o.moving for o in obs),
            )
            self._packs[which] = pk
        return pk

    def segments(self, t: float, which: str = "physical") -> tuple[np.ndarray, np.ndarray]:
        """Polygon edges (E, 4) as [ax, ay, bx, by] and circles (C, 3) as [cx, cy, r] at
        time ``t`` of the obstacles in category ``which`` (the LIDAR's view of the world)."""
        obs, edges, eown, rad, cown, moving = self._packed(which)
        if not obs:
            return edges, np.zeros((0, 3))
        pos = None if moving else self._static_pos.get(which)
        if pos is None:
            pos = np.array([o.position(t) for o in obs]).reshape(-1, 2)
            if not moving:
                self._static_pos[which] = pos
        if len(edges):  # edges + np.tile(pos[eown], 2): each edge's both ends moved
            q = pos[eown]
            segs = edges + np.concatenate((q, q), axis=1)
        else:
            segs = edges
        if len(rad):  # np.column_stack([pos[cown], rad])
            circ = np.empty((len(rad), 3))
            circ[:, :2] = pos[cown]
            circ[:, 2] = rad
        else:
            circ = np.zeros((0, 3))
        return segs, circ

    # ------------------------------------------------------------------ distance
    def signed_distance(
        self,
        points: np.ndarray,
        t: float,
        *,
        include_virtual: bool = True,
        only: str | None = None,
    ) -> np.ndarray:
        """Distance [m] from each point (N, 2) to the nearest obstacle boundary at time
        ``t``; negative inside an obstacle, +inf when no obstacle is selected.

        Polygons: minimum point-to-segment distance over all edges (vectorised over
        points × edges), the sign from the even-odd crossing rule. Circles: |p - c| - r.
        Overlapping obstacles: the minimum over obstacles (exact outside all of them).
        """
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(len(p), np.inf)
        obs = self.select("all", include_virtual=include_virtual, only=only)
        if not obs or len(p) == 0:
            return out
        polys = [o.polygon(t) for o in obs if o.kind != "circle"]
        circles = [(o.position(t), o.radius) for o in obs if o.kind == "circle"]
        if circles:
            cc = np.array([c for c, _ in circles])  # (C, 2)
            rr = np.array([r for _, r in circles])
            d = np.hypot(p[:, None, 0] - cc[None, :, 0], p[:, None, 1] - cc[None, :, 1]) - rr
            out = np.minimum(out, d.min(axis=1))
        if polys:
            out = np.minimum(out, _polygons_signed_distance(p, polys))
        return out

    # ------------------------------------------------------------------ raster
    def rasterize(self, grid: OccupancyGrid, t: float, *, which: str = "physical") -> np.ndarray:
        """Boolean mask [nx, ny] of the cells an obstacle of category ``which`` touches at
        time ``t``: cells whose centre lies inside it or whose (open) square its boundary
        passes through, so even a thin obstacle marks cells. An obstacle edge lying exactly
        on a grid line does not mark the cell on its far side."""
        nx, ny = grid.shape
        res = float(grid.resolution)
        ox, oy = grid.origin
        mask = np.zeros((nx, ny), dtype=bool)
        h = 0.5 * res * (1.0 - 1e-9)  # open cell: touching a grid line is not entering
        for o in self.obstacles:
            if not o.in_category(which):
                continue
            if o.kind == "circle":
                c = o.position(t)
                lo = c - o.radius
                hi = c + o.radius
            else:
                verts = o.polygon(t)
                lo = verts.min(axis=0)
                hi = verts.max(axis=0)
            i0 = max(int(math.floor((lo[0] - ox) / res)), 0)
            i1 = min(int(math.floor((hi[0] - ox) / res)), nx - 1)
            j0 = max(int(math.floor((lo[1] - oy) / res)), 0)
            j1 = min(int(math.floor((hi[1] - oy) / res)), ny - 1)
            if i0 > i1 or j0 > j1:
                continue
            cx = ox + (np.arange(i0, i1 + 1) + 0.5) * res
            cy = oy + (np.arange(j0, j1 + 1) + 0.5) * res
            X, Y = np.meshgrid(cx, cy, indexing="ij")
            if o.kind == "circle":
                # Nearest point of each (open) cell square to the circle's centre.
                qx = np.clip(c[0], X - h, X + h)
                qy = np.clip(c[1], Y - h, Y + h)
                hit = (qx - c[0]) ** 2 + (qy - c[1]) ** 2 < o.radius**2
            else:
                centres = np.column_stack([X.ravel(), Y.ravel()])
                inside = _points_in_polygon(centres, verts)
                crosses = _segments_cross_squares(centres, h, verts)
                hit = (inside | crosses).reshape(X.shape)
            mask[i0 : i1 + 1, j0 : j1 + 1] |= hit
        return mask


# ---------------------------------------------------------------------- helpers
def _points_in_polygon(p: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Even-odd rule: is each point (N, 2) inside the polygon (k, 2)? Vectorised N × k."""
    ax, ay = verts[:, 0], verts[:, 1]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    px, py = p[:, 0:1], p[:, 1:2]
    straddle = (ay[None, :] > py) != (by[None, :] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = ax + (py - ay) * (bx - ax) / (by - ay)
    crossing = straddle & (px < xint)
    return (np.count_nonzero(crossing, axis=1) % 2) == 1


def _polygons_signed_distance(p: np.ndarray, polys: list[np.ndarray]) -> np.ndarray:
    """min over polygons of the signed distance; all edges of all polygons in one batch."""
    a = np.vstack(polys)
    b = np.vstack([np.roll(v, -1, axis=0) for v in polys])
    starts = np.cumsum([0] + [len(v) for v in polys[:-1]])
    e = b - a  # (E, 2)
    ee = np.einsum("ij,ij->i", e, e)
    ee = np.where(ee > 0.0, ee, 1.0)
    wx = p[:, None, 0] - a[None, :, 0]  # (N, E)
    wy = p[:, None, 1] - a[None, :, 1]
    s = np.clip((wx * e[:, 0] + wy * e[:, 1]) / ee, 0.0, 1.0)
    dist = np.hypot(wx - s * e[:, 0], wy - s * e[:, 1])  # (N, E) point-segment distance
    # Even-odd crossing count per polygon.
    py = p[:, 1:2]
    straddle = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[:, 0] + (py - a[:, 1]) * e[:, 0] / e[:, 1]
    crossing = (straddle & (p[:, 0:1] < xint)).astype(np.int64)
    dmin = np.minimum.reduceat(dist, starts, axis=1)  # (N, P)
    inside = (np.add.reduceat(crossing, starts, axis=1) % 2) == 1
    return np.where(inside, -dmin, dmin).min(axis=1)


def _segments_cross_squares(c: np.ndarray, h: float, verts: np.ndarray) -> np.ndarray:
    """Does any polygon edge pass through the square |x - c_x| < h, |y - c_y| < h?

    Liang-Barsky clipping of every edge against every square, vectorised N × k.
    """
    a = verts
    d = np.roll(verts, -1, axis=0) - a  # (k, 2)
    t_lo = np.zeros((len(c), len(a)))
    t_hi = np.ones((len(c), len(a)))
    for axis in (0, 1):
        rel = c[:, axis : axis + 1] - a[None, :, axis]  # (N, k) centre relative to edge start
        dd = d[:, axis]
        par = np.abs(dd) < 1e-15
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (rel - h) / dd
            t2 = (rel + h) / dd
        lo = np.where(par, np.where(np.abs(rel) < h, -np.inf, np.inf), np.minimum(t1, t2))
        hi = np.where(par, np.where(np.abs(rel) < h, np.inf, -np.inf), np.maximum(t1, t2))
        t_lo = np.maximum(t_lo, lo)
        t_hi = np.minimum(t_hi, hi)
    return np.any(t_lo < t_hi, axis=1)
