"""Ray-cast simulation of the RPLIDAR (thesis ch. 4.1.2, 6.6.2; DESIGN.md §3).

Each beam is a ray from the vessel centre. It ends at the first of

* a solid cell (value > 50) of the true static environment grid, found by an exact
  Amanatides-Woo grid traversal (the range is the distance to where the ray enters the
  cell, i.e. to the cell boundary);
* an edge of a non-virtual box/polygon obstacle at time t (exact ray-segment intersection);
* a non-virtual circle obstacle at time t (exact ray-circle intersection).

Beam i points at ``ψ + mount_angle_rad + i·2π/beams`` in the world frame, where angles are
atan2(y, x) of the world frame (positive from x towards y, like ψ). Returns beyond
``range_max_m``, below ``range_min_m``, or dropped, are ``np.inf``.

All beams are cast in one numba kernel (:func:`_cast`); call :func:`warmup` once at start-up
to compile it (cached on disk after the first run).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from console.config import LidarConfig
from console.gnc.grid import OCCUPIED_THRESHOLD, OccupancyGrid
from console.gnc.types import Scan
from console.missions.obstacles import ObstacleWorld

_EMPTY_SOLID = np.zeros((0, 0), dtype=np.uint8)
_EMPTY_SEGS = np.zeros((0, 4))
_EMPTY_CIRC = np.zeros((0, 3))


@numba.njit(cache=True, fastmath=False)
def _cast(
    ox: float, oy: float, theta0: float,
    cos_b: np.ndarray, sin_b: np.ndarray,
    solid: np.ndarray, gx0: float, gy0: float, res: float,
    segs: np.ndarray, circ: np.ndarray,
    rmax: float, out: np.ndarray,
) -> None:
    """Cast all beams from (ox, oy); beam i direction = R(theta0) [cos_b[i], sin_b[i]].

    ``out[i]`` = distance to the first hit, or +inf if nothing within ``rmax``.
    """
    c0 = math.cos(theta0)
    s0 = math.sin(theta0)
    nx = solid.shape[0]
    ny = solid.shape[1]
    have_grid = nx > 0 and ny > 0
    inf = np.inf
    for k in range(cos_b.shape[0]):
        dx = c0 * cos_b[k] - s0 * sin_b[k]
        dy = s0 * cos_b[k] + c0 * sin_b[k]
        best = inf

        # ---- exact grid traversal (Amanatides & Woo 1987)
        if have_grid:
            ix = int(math.floor((ox - gx0) / res))
            iy = int(math.floor((oy - gy0) / res))
            # Amanatides-Woo: t of the next vertical (tx) / horizontal (ty) grid line,
            # and the t-increment between lines (dtx, dty).
            if dx > 0.0:
                sx = 1
                dtx = res / dx
                tx = (gx0 + (ix + 1) * res - ox) / dx
            elif dx < 0.0:
                sx = -1
                dtx = -res / dx
                tx = (gx0 + ix * res - ox) / dx
            else:
                sx = 0
                dtx = inf
                tx = inf
            if dy > 0.0:
                sy = 1
                dty = res / dy
                ty = (gy0 + (iy + 1) * res - oy) / dy
            elif dy < 0.0:
                sy = -1
                dty = -res / dy
                ty = (gy0 + iy * res - oy) / dy
            else:
                sy = 0
                dty = inf
                ty = inf
            t = 0.0
            nlx = 0  # lines crossed since the start, to recompute t without drift
            nly = 0
            tx0 = tx
            ty0 = ty
            while t <= rmax:
                if 0 <= ix < nx and 0 <= iy < ny:
                    if solid[ix, iy] != 0:
                        best = t
                        break
                elif (ix < 0 and sx <= 0) or (ix >= nx and sx >= 0) or \
                        (iy < 0 and sy <= 0) or (iy >= ny and sy >= 0):
                    break  # outside the grid and moving away from it
                if tx < ty:
                    t = tx
                    ix += sx
                    nlx += 1
                    tx = tx0 + nlx * dtx
                else:
                    t = ty
                    iy += sy
                    nly += 1
                    ty = ty0 + nly * dty

        # ---- ray-segment: o + t d = a + s e, t >= 0, 0 <= s <= 1
        for j in range(segs.shape[0]):
            ax = segs[j, 0]
            ay = segs[j, 1]
            ex = segs[j, 2] - ax
            ey = segs[j, 3] - ay
            den = dx * ey - dy * ex  # d × e
            if abs(den) < 1e-15:
                continue
            wx = ax - ox
            wy = ay - oy
            tt = (wx * ey - wy * ex) / den  # (w × e) / (d × e)
            ss = (wx * dy - wy * dx) / den  # (w × d) / (d × e)
            if tt >= 0.0 and 0.0 <= ss <= 1.0 and tt < best:
                best = tt

        # ---- ray-circle: |o + t d - c|^2 = r^2
        for j in range(circ.shape[0]):
            wx = ox - circ[j, 0]
            wy = oy - circ[j, 1]
            b = wx * dx + wy * dy
            cc = wx * wx + wy * wy - circ[j, 2] * circ[j, 2]
            disc = b * b - cc
            if disc < 0.0:
                continue
            sq = math.sqrt(disc)
            tt = -b - sq
            if tt < 0.0:
                tt = -b + sq  # origin inside the circle: the exit point
            if tt >= 0.0 and tt < best:
                best = tt

        out[k] = best if best <= rmax else inf


def warmup() -> None:
    """Compile (or load from the cache) the ray-casting kernel."""
    out = np.empty(2)
    _cast(0.05, 0.05, 0.0, np.array([1.0, 0.0]), np.array([0.0, 1.0]),
          np.zeros((2, 2), dtype=np.uint8), 0.0, 0.0, 0.1,
          np.array([[1.0, -1.0, 1.0, 1.0]]), np.array([[0.0, 1.0, 0.2]]), 6.0, out)


PILLAR_RANGE_M = 0.08
"""What a beam in a blind sector measures: the pillar of the mount, closer than any
``range_min_m`` a processing chain uses (the thesis sets the minimum range to the hull radius,
6.6.3), so it is never a return."""


class Lidar:
    """A simulated 2-D scanning LIDAR mounted at the vessel centre."""

    def __init__(
        self,
        cfg: LidarConfig | None = None,
        static: OccupancyGrid | None = None,
        world: ObstacleWorld | None = None,
    ) -> None:
        self.cfg = cfg = cfg if cfg is not None else LidarConfig()
        self.world = world
        self.set_static(static)
        a = self.beam_angles()
        self._cos_b = np.ascontiguousarray(np.cos(a))
        self._sin_b = np.ascontiguousarray(np.sin(a))
        proto = Scan.of(np.empty(a.shape[0]), cfg)
        self._pillar = np.nonzero(~proto.seen)[0]
        # the fields Scan.of(ranges, cfg, t) gives a revolution of these beams (read())
        self._start, self._blind = proto.start_rad, proto.blind
        self._increment = proto.increment_rad if a.shape[0] else None

    def set_static(self, static: OccupancyGrid | None) -> None:
        """Replace the true static environment (cells with value > 50 are solid)."""
        self.static = static
        if static is None:
            self._solid = _EMPTY_SOLID
            self._g = (0.0, 0.0, 1.0)
        else:
            self._solid = np.ascontiguousarray(static.data > OCCUPIED_THRESHOLD).astype(np.uint8)
            self._g = (float(static.origin[0]), float(static.origin[1]), float(static.resolution))

    def beam_angles(self) -> np.ndarray:
        """Sensor-frame beam angles [rad]: beam i at i·2π/beams."""
        n = int(self.cfg.beams)
        return np.arange(n) * (2.0 * math.pi / n)

    def world_angles(self, pose: np.ndarray) -> np.ndarray:
        """World-frame angle of every beam for vessel pose η = [x, y, ψ]."""
        return Scan.of(np.empty(int(self.cfg.beams)), self.cfg).angles(float(pose[2]))

    def warmup(self) -> None:
        warmup()

    def true_ranges(self, pose: np.ndarray, t: float) -> np.ndarray:
        """Noise-free ranges [m] (beams,): inf beyond range_max or below range_min."""
        if self.world is not None and len(self.world):
            segs, circ = self.world.segments(t, "physical")
        else:
            segs, circ = _EMPTY_SEGS, _EMPTY_CIRC
        out = np.empty(self._cos_b.shape[0])
        gx0, gy0, res = self._g
        _cast(float(pose[0]), float(pose[1]), float(pose[2]) + self.cfg.mount_angle_rad,
              self._cos_b, self._sin_b, self._solid, gx0, gy0, res,
              segs, circ, float(self.cfg.range_max_m), out)
        out[out < self.cfg.range_min_m] = np.inf
        if self._pillar.size:  # the mount's pillars (ch. 6.6.3): a return inside the hull
            out[self._pillar] = PILLAR_RANGE_M
        return out

    def scan(
        self, pose: np.ndarray, t: float, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """One revolution at vessel pose η = [x, y, ψ] and time ``t`` [s].

        Returns ranges [m] (beams,), np.inf where there is no return. With ``rng``, valid
        returns get N(0, noise_std_m²) noise and each is dropped with ``dropout_prob``;
        the draws do not depend on which beams hit, so a seed reproduces a scan exactly.
        """
        r = self.true_ranges(pose, t)
        if rng is not None:
            n = r.shape[0]
            if self.cfg.noise_std_m > 0.0:
                r += rng.normal(0.0, self.cfg.noise_std_m, n)  # inf + noise stays inf
            if self.cfg.dropout_prob > 0.0:
                r[rng.random(n) < self.cfg.dropout_prob] = np.inf
            if self._pillar.size:  # the pillar is where it is: no noise, no drop-out
                r[self._pillar] = PILLAR_RANGE_M
        return r

    def read(
        self, pose: np.ndarray, t: float, rng: np.random.Generator | None = None
    ) -> Scan:
        """:meth:`scan` as a :class:`Scan` (its beams' angles included): what the sensor
        delivers to the GNC stack."""
        r = self.scan(pose, t, rng)
        inc = self._increment
        if r.dtype != np.float64 or r.ndim != 1 or inc is None:
            return Scan.of(r, self.cfg, t)
        # = Scan.of(r, self.cfg, t): the fields as Scan.__post_init__ leaves them
        return Scan.of_parts(r, float(t), self._start, inc, self._blind)

    def points(self, pose: np.ndarray, ranges: np.ndarray | Scan) -> np.ndarray:
        """World coordinates (M, 2) of the valid (finite) returns of a scan taken at pose."""
        return Scan.of(ranges, self.cfg).points(pose)
