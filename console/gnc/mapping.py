"""Online map processing (thesis ch. 6.6.2): three layers, one working map, four products.

Layers, kept apart so the view can show each and a reset can drop one without the others:

* ``prior``   — the a-priori map (int8 ROS values), changed only by :meth:`set_prior`.
* ``sensor``  — what the LIDAR added: ``100`` where a beam ended (a hit), ``0`` where beams
  passed through (LidarUpdate: "free where the laser sees no obstacle"), ``-1`` not seen.
  LidarUpdate clears old sensor hits; it never clears a prior obstacle.
* ``virtual`` — the simulated/virtual obstacles of thesis 7.2/7.6, drawn only where the LIDAR
  can see them: along each beam, the first virtual cell before the beam's real return.

Products:

* :meth:`occupied` — the working obstacle mask (prior | sensor hits | visible virtual cells).
* :meth:`local_blocked` — local inflation for the DW's intersection check: the working mask
  inflated by hull radius + ``map.local_inflation_m``; the prior part precomputed once, the
  sensed part inflated in a window around the vessel each tick.
* :meth:`local_weight` — local node weighing for re-planning: cells near sensed obstacles
  within LIDAR range get a weight that falls with the distance from the vessel.
* :meth:`global_blocked` — the working mask globally inflated for A*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import distance_transform_edt

from console.config import Config
from console.gnc.grid import OCCUPIED_THRESHOLD, OccupancyGrid
from console.gnc.inflate import _disc_rows, _stamp_runs, inflate, inflate_into
from console.gnc.types import Scan


@numba.njit(cache=True)
def _virtual_ranges(x0, y0, c, s, reach, step, k_max, ox, oy, res, vmask, out):
    """Per beam, the range of the first virtual cell before its real return (``out[b]``;
    left as it is, ``inf``, where the beam meets none) — what the LIDAR would have seen had
    the virtual obstacles been real (the same half-cell walk as :func:`_trace_beams`)."""
    nx, ny = vmask.shape
    for b in range(c.shape[0]):
        limit = reach[b] - 0.5 * step
        for k in range(k_max):
            r = (k + 1) * step
            if r >= limit:
                break
            ix = int(np.floor((x0 + r * c[b] - ox) / res))
            iy = int(np.floor((y0 + r * s[b] - oy) / res))
            if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                continue
            if vmask[ix, iy]:
                out[b] = r
                break


@numba.njit(cache=True)
def _trace_beams(x0, y0, c, s, reach, valid, step, k_max, ox, oy, res, sensor, vmask,
                 use_virtual, lidar_update, new_virtual, moving):
    """Walk every beam at half-cell steps up to half a step before its return.

    Frees the sensor cells it passes (LidarUpdate) and, with ``use_virtual``, stops at the
    first virtual cell, draws it into ``new_virtual`` (unless the beam is ``moving``: it hit
    a tracked moving obstacle, kept out of the static map) and marks the beam's real return
    as not seen (``valid[b] = False``).  Returns (hit cells freed, virtual cells drawn).
    """
    nx, ny = sensor.shape
    freed = 0
    vhits = 0
    for b in range(c.shape[0]):
        limit = reach[b] - 0.5 * step
        for k in range(k_max):
            r = (k + 1) * step
            if r >= limit:
                break
            ix = int(np.floor((x0 + r * c[b] - ox) / res))
            iy = int(np.floor((y0 + r * s[b] - oy) / res))
            if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                continue
            if use_virtual and vmask[ix, iy]:
                if not moving[b] and not new_virtual[ix, iy]:
                    new_virtual[ix, iy] = True
                    vhits += 1
                valid[b] = False
                break
            if lidar_update:
                v = sensor[ix, iy]
                if v != 0:  # a free cell stays as it is: no store (most samples, ~2x faster)
                    if v > 50:
                        freed += 1
                    sensor[ix, iy] = 0
    return freed, vhits


@numba.njit(cache=True)
def _beam_reach(ranges, seen, r_min, r_max, valid, reach):
    """Per beam, :meth:`WorldModel.insert_scan`'s numpy prelude in one pass: ``valid =
    isfinite(r) & (r >= r_min) & (r <= r_max) & seen`` (``Scan.within`` and ``seen``) and
    ``reach = where(valid, r, r_max)`` with ``reach[~seen] = 0`` (a blind beam says nothing).
    Comparisons and copies only: the same bits."""
    for b in range(ranges.shape[0]):
        r = ranges[b]
        ok = seen[b] and np.isfinite(r) and r >= r_min and r <= r_max
        valid[b] = ok
        if ok:
            reach[b] = r
        elif seen[b]:
            reach[b] = r_max
        else:
            reach[b] = 0.0


@numba.njit(cache=True)
def _occupied_box(prior_occ, sensor, virtual, i0, i1, j0, j1, threshold, out):
    """``out[c] = prior_occ[c] | (sensor[c] > threshold) | virtual[c]`` for the cells c of
    [i0, i1) x [j0, j1): :meth:`WorldModel.occupied_view`'s copy of the prior and the or of
    the sensed cells in one pass (booleans: the same cells)."""
    for i in range(i0, i1):
        for j in range(j0, j1):
            out[i, j] = prior_occ[i, j] or sensor[i, j] > threshold or virtual[i, j]


@numba.njit(cache=True)
def _mark_hits(x0, y0, c, s, ranges, valid, moving, ox, oy, res, sensor, sensor_t, t):
    """Mark each ``valid`` beam's return cell (not a ``moving`` one) as a hit at time ``t``:
    the return nudged 1 mm along the beam, cells off the map skipped. The arithmetic of the
    numpy expressions it replaced, element by element. Returns (beams marked, i_min, i_max,
    j_min, j_max) of the marked cells (count 0: the box is meaningless)."""
    nx, ny = sensor.shape
    n = 0
    i_lo = nx
    i_hi = -1
    j_lo = ny
    j_hi = -1
    for b in range(c.shape[0]):
        if not valid[b] or moving[b]:
            continue
        rv = ranges[b] + 1e-3
        ix = np.floor((x0 + rv * c[b] - ox) / res)
        iy = np.floor((y0 + rv * s[b] - oy) / res)
        if not (ix >= 0 and ix < nx and iy >= 0 and iy < ny):
            continue
        i = int(ix)
        j = int(iy)
        sensor[i, j] = 100
        sensor_t[i, j] = t
        n += 1
        i_lo = min(i_lo, i)
        i_hi = max(i_hi, i)
        j_lo = min(j_lo, j)
        j_hi = max(j_hi, j)
    return n, i_lo, i_hi, j_lo, j_hi


@numba.njit(cache=True)
def _decay_hits(sensor, sensor_t, i0, i1, j0, j1, threshold, before):
    """``sensor[c] = 0`` for the cells c of [i0, i1) x [j0, j1) with ``sensor[c] >
    threshold`` and ``sensor_t[c] < before`` (old hits)."""
    for i in range(i0, i1):
        for j in range(j0, j1):
            if sensor[i, j] > threshold and sensor_t[i, j] < before:
                sensor[i, j] = 0


@numba.njit(cache=True)
def _project(ox, oy, res, i0, i1, j0, j1, p0x, p0y, dx, dy, L2, r, out):
    """``out[i, j] = True`` for the cells of [i0, i1) x [j0, j1) whose centre is within ``r``
    of the segment p0 + u d, u in [0, 1] (``L2`` = d·d; 0: the point p0). The arithmetic of
    the numpy expression it replaced, operation for operation (no fastmath), so the same
    cells. Returns whether it set any."""
    hit = False
    for i in range(i0, i1):
        x = ox + (i + 0.5) * res
        for j in range(j0, j1):
            y = oy + (j + 0.5) * res
            if L2 > 0:
                u = ((x - p0x) * dx + (y - p0y) * dy) / L2
                u = min(max(u, 0.0), 1.0)
            else:
                u = 0.0
            if np.hypot(x - (p0x + u * dx), y - (p0y + u * dy)) <= r:
                out[i, j] = True
                hit = True
    return hit


_WARM = [False]
_NO_CELLS = np.zeros((1, 1), dtype=bool)
"""The kernels' stand-in for a virtual layer when there is none (never read or written)."""


def _valid_reach(scan: Scan, r_min: float, r_max: float) -> tuple[np.ndarray, np.ndarray]:
    """``valid = scan.within(r_min, r_max) & scan.seen`` and each beam's ``reach`` (its return
    where valid, ``r_max`` for a seen beam without one, 0 for a blind beam): the kernel
    :func:`_beam_reach` for float64 ranges, the numpy expressions otherwise (another dtype
    compares in its own precision there)."""
    ranges, seen = scan.ranges, scan.seen
    if ranges.dtype == np.float64 and ranges.ndim == 1 and seen.dtype == np.bool_ \
            and seen.shape == ranges.shape:
        valid = np.empty(ranges.shape[0], dtype=np.bool_)
        reach = np.empty(ranges.shape[0])
        _beam_reach(ranges, seen, float(r_min), float(r_max), valid, reach)
        return valid, reach
    valid = scan.within(r_min, r_max) & seen
    reach = np.where(valid, ranges, r_max)  # no return: free out to max range
    reach[~seen] = 0.0  # a blind beam (6.6.3) says nothing: no clearing, no mark
    return valid, reach


def region_mask(grid: OccupancyGrid, polygons) -> np.ndarray:
    """Cells of ``grid`` whose centre lies inside any of ``polygons`` (each (k >= 3, 2) world
    vertices; even-odd rule, so a self-crossing outline keeps its inner parts out).  For a
    scenario's ``[map] unknown`` regions: the a-priori map forgets what lies in them."""
    nx, ny = grid.shape
    res = grid.resolution
    cx = grid.origin[0] + (np.arange(nx) + 0.5) * res
    cy = grid.origin[1] + (np.arange(ny) + 0.5) * res
    out = np.zeros((nx, ny), dtype=bool)
    for poly in polygons:
        p = np.asarray(poly, dtype=float).reshape(-1, 2)
        lo, hi = p.min(axis=0), p.max(axis=0)
        ii = np.nonzero((cx >= lo[0]) & (cx <= hi[0]))[0]
        jj = np.nonzero((cy >= lo[1]) & (cy <= hi[1]))[0]
        if not ii.size or not jj.size:
            continue
        X, Y = np.meshgrid(cx[ii], cy[jj], indexing="ij")
        inside = np.zeros(X.shape, dtype=bool)
        for (x0, y0), (x1, y1) in zip(p, np.roll(p, -1, axis=0)):
            if y0 == y1:
                continue  # a horizontal edge crosses no horizontal ray
            crosses = (y0 > Y) != (y1 > Y)
            x_at = x0 + (Y - y0) * (x1 - x0) / (y1 - y0)
            inside ^= crosses & (X < x_at)
        out[np.ix_(ii, jj)] |= inside
    return out


def slam_cells(logodds: np.ndarray, slam_origin: tuple[float, float], slam_res: float,
               grid: OccupancyGrid, explored_logodds: float,
               center_xy: np.ndarray | None = None, radius_m: float = np.inf,
               keep_out: np.ndarray | None = None) -> np.ndarray:
    """The SLAM map's opinion of every cell of ``grid`` for the known-map update of thesis
    6.6.2: int8 100 occupied, 0 free, −1 no opinion (unexplored, or kept out), −2 not looked
    at (beyond ``radius_m``).

    ``logodds`` is the SLAM's finest level ((nx, ny), cell (i, j) at ``slam_origin`` +
    (i, j)·``slam_res``, the world frame).  A SLAM cell is explored when its |log-odds|
    exceeds ``explored_logodds`` (0: any cell a beam touched, table 6.1's "> 50 occupied,
    0..50 free"); a grid cell is occupied when any explored SLAM cell whose centre lies in it
    is occupied, free when all its explored ones are free.  Only cells whose centre is within
    ``radius_m`` of ``center_xy`` (the LIDAR's range around the vessel) are looked at, and
    those within the discs ``keep_out`` (K, 3) [x, y, r] (tracked obstacles) get −1."""
    nx, ny = grid.shape
    res = grid.resolution
    sx, sy = logodds.shape
    ox, oy = float(slam_origin[0]), float(slam_origin[1])
    lo_x, hi_x, lo_y, hi_y = grid.origin[0], grid.origin[0] + nx * res, grid.origin[1], \
        grid.origin[1] + ny * res
    windowed = center_xy is not None and bool(np.isfinite(radius_m))
    if windowed:
        lo_x, hi_x = max(lo_x, center_xy[0] - radius_m), min(hi_x, center_xy[0] + radius_m)
        lo_y, hi_y = max(lo_y, center_xy[1] - radius_m), min(hi_y, center_xy[1] + radius_m)
    out = np.full((nx, ny), -2 if windowed else -1, dtype=np.int8)
    i0, i1 = max(0, int(np.floor((lo_x - ox) / slam_res))), min(sx, int(np.ceil((hi_x - ox) / slam_res)))
    j0, j1 = max(0, int(np.floor((lo_y - oy) / slam_res))), min(sy, int(np.ceil((hi_y - oy) / slam_res)))
    if i1 <= i0 or j1 <= j0:
        return out
    sub = np.asarray(logodds[i0:i1, j0:j1], dtype=np.float64)
    # the grid cell holding each SLAM cell's centre
    gi = np.floor((ox + (np.arange(i0, i1) + 0.5) * slam_res - grid.origin[0]) / res).astype(np.int64)
    gj = np.floor((oy + (np.arange(j0, j1) + 0.5) * slam_res - grid.origin[1]) / res).astype(np.int64)
    GI, GJ = np.meshgrid(gi, gj, indexing="ij")
    ok = (GI >= 0) & (GI < nx) & (GJ >= 0) & (GJ < ny) & (np.abs(sub) > explored_logodds)
    cx = grid.origin[0] + (np.arange(nx) + 0.5) * res
    cy = grid.origin[1] + (np.arange(ny) + 0.5) * res
    if windowed:
        ii, jj = np.meshgrid(np.arange(max(0, int((lo_x - grid.origin[0]) // res)),
                                       min(nx, int((hi_x - grid.origin[0]) // res) + 1)),
                             np.arange(max(0, int((lo_y - grid.origin[1]) // res)),
                                       min(ny, int((hi_y - grid.origin[1]) // res) + 1)),
                             indexing="ij")
        near = np.hypot(cx[ii] - center_xy[0], cy[jj] - center_xy[1]) <= radius_m
        out[ii[near], jj[near]] = -1
    if ok.any():
        flat = GI[ok] * ny + GJ[ok]
        v = sub[ok]
        occ = np.zeros(nx * ny, dtype=bool)
        occ[flat[v > 0]] = True
        seen = np.zeros(nx * ny, dtype=bool)
        seen[flat] = True
        seen &= out.reshape(-1) == -1
        occ &= seen
        out.reshape(-1)[seen] = 0
        out.reshape(-1)[occ] = 100
    if keep_out is not None and len(keep_out):
        ii, jj = np.nonzero(out >= 0)
        px, py = cx[ii], cy[jj]
        drop = np.zeros(ii.size, dtype=bool)
        for x, y, r in np.asarray(keep_out, float).reshape(-1, 3):
            drop |= np.hypot(px - x, py - y) <= r
        out[ii[drop], jj[drop]] = -1
    return out


@dataclass(frozen=True)
class ScanStats:
    hits: int
    freed: int
    virtual_hits: int


class WorldModel:
    """The vessel's map of the world, updated from laser scans."""

    def __init__(self, prior: OccupancyGrid, config: Config) -> None:
        if not _WARM[0]:  # the projection kernel runs only with movers: load it now, not then
            _project(0.0, 0.0, 1.0, 0, 1, 0, 1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                     np.zeros((1, 1), dtype=bool))
            # and the scan's hit kernels (the types insert_scan passes), before the first scan
            one, cell = np.zeros(1), np.zeros((1, 1))
            _mark_hits(0.0, 0.0, one, one, one, np.zeros(1, dtype=np.bool_),
                       np.zeros(1, dtype=np.bool_), 0.0, 0.0, 1.0,
                       np.zeros((1, 1), dtype=np.int8), cell, 0.0)
            _decay_hits(np.zeros((1, 1), dtype=np.int8), cell, 0, 1, 0, 1, OCCUPIED_THRESHOLD, 0.0)
            seen = np.ones(1, dtype=np.bool_)
            seen.setflags(write=False)  # as Scan.seen is
            _beam_reach(one, seen, 0.0, 1.0, np.zeros(1, dtype=np.bool_), np.zeros(1))
            half = _disc_rows(1.0)[0]  # read-only, as inflate passes it
            m2 = np.ones((2, 2), dtype=np.bool_)
            _stamp_runs(m2, half, np.zeros((2, 2), dtype=np.bool_))  # inflate's new array
            _stamp_runs(m2, half, np.zeros((3, 3), dtype=np.bool_)[:2, :2])  # a window of a buffer
            _occupied_box(np.zeros((1, 1), dtype=np.bool_), np.zeros((1, 1), dtype=np.int8),
                          np.zeros((1, 1), dtype=np.bool_), 0, 1, 0, 1, OCCUPIED_THRESHOLD,
                          np.zeros((1, 1), dtype=np.bool_))
            _WARM[0] = True
        self.config = config
        self.prior_version = -1
        """Counts the changes of :attr:`prior` (set_prior, extend_prior); the prior's cells
        do not change between them (the obstacle tracker keys its static mask on it)."""
        self.set_prior(prior)

    # ------------------------------------------------------------------ layers
    def set_prior(self, prior: OccupancyGrid) -> None:
        self.prior = prior
        self.grid = prior  # geometry (resolution, origin, shape)
        shape = prior.shape
        self.sensor = np.full(shape, -1, dtype=np.int8)
        self.sensor_t = np.full(shape, -np.inf, dtype=np.float64)
        self.virtual = np.zeros(shape, dtype=bool)
        self.projected = np.zeros(shape, dtype=bool)
        """Projected obstacle areas (thesis 2.2.2): where tracked moving obstacles will be
        within ``dw.projection_s``, already grown by their radius + hull + local inflation."""
        self._prior_occ = prior.occupied()
        self._unknown0 = prior.unknown()
        """The cells the a-priori map left unknown when it was set (extend_prior fills some
        of them later; they stay "once unknown" for global_blocked)."""
        cfg = self.config
        res = prior.resolution
        self._r_local_cells = (cfg.vessel.hull_radius_m + cfg.map.local_inflation_m) / res
        self._prior_local = inflate(self._prior_occ, self._r_local_cells)
        self._prior_global: np.ndarray | None = None
        self.version = 0
        self.prior_version += 1
        self._sbox: tuple[int, int, int, int] | None = None
        """[i0, i1) x [j0, j1): every sensed cell (sensor hit or virtual) lies in it (a
        superset; None: none). Kept by the methods that write the layers."""
        self._proj_boxes: list[tuple[slice, slice]] = []
        self._proj_any = False
        self._lb_buf: np.ndarray | None = None  # local_blocked's buffer (see there)
        self._lb_dirty: list[tuple[slice, slice]] = []
        self._occ_buf: np.ndarray | None = None  # occupied_view's buffer
        self._occ_box: tuple[int, int, int, int] | None = None
        self._occ_version = -1
        self._sensed_at = -1
        """The :attr:`version` at which :meth:`insert_scan` left a sensed cell (-1: none known)."""
        self._near: dict[float, np.ndarray] = {}
        # built with the map, not in the first guidance tick that needs them (the tracker's
        # first scan, the first plan): whole-map transforms
        self.static_near(cfg.tracking.static_tolerance_m)
        self._prior_global_mask()

    def static_near(self, tolerance_m: float) -> np.ndarray:
        """The obstacle tracker's static mask of :attr:`prior` (cells within ``tolerance_m``
        of an occupied cell; console/gnc/tracking.py ``static_near_mask``), kept per
        tolerance for the prior's version: built when the map is set, patched in the window
        of the cells :meth:`extend_prior` changes."""
        from console.gnc.tracking import static_near_mask

        tol = float(tolerance_m)
        m = self._near.get(tol)
        if m is None:
            m = static_near_mask(self.prior, tol)
            self._near[tol] = m
        return m

    def _patch_near(self, changed: np.ndarray) -> None:
        """Rebuild the static masks in the window of ``changed`` (bool, the cells whose
        occupancy changed) grown by the tolerance: a cell's mask depends only on the occupied
        cells within the tolerance of it, so the transform of the window grown once more
        gives the same cells as the transform of the whole map."""
        from console.gnc.tracking import static_near_mask

        if not self._near:
            return
        ii, jj = np.nonzero(changed)
        if not ii.size:
            return
        g = self.prior
        nx, ny = g.shape
        for tol in list(self._near):
            w = int(np.ceil(tol / g.resolution)) + 2
            a0, a1 = max(0, ii.min() - w), min(nx, ii.max() + w + 1)
            b0, b1 = max(0, jj.min() - w), min(ny, jj.max() + w + 1)
            c0, c1 = max(0, a0 - w), min(nx, a1 + w)
            d0, d1 = max(0, b0 - w), min(ny, b1 + w)
            sub = static_near_mask(g.with_data(g.data[c0:c1, d0:d1]), tol)
            m = self._near[tol].copy()  # a new array: a caller may hold the old one
            m[a0:a1, b0:b1] = sub[a0 - c0:a1 - c0, b0 - d0:b1 - d0]
            self._near[tol] = m

    def _grow_sbox(self, i0: int, i1: int, j0: int, j1: int) -> None:
        if i1 <= i0 or j1 <= j0:
            return
        b = self._sbox
        self._sbox = (i0, i1, j0, j1) if b is None else \
            (min(b[0], i0), max(b[1], i1), min(b[2], j0), max(b[3], j1))

    def _recompute_sbox(self) -> None:
        self._sbox = None
        m = (self.sensor > OCCUPIED_THRESHOLD) | self.virtual
        if m.any():
            ii = np.nonzero(m.any(axis=1))[0]
            jj = np.nonzero(m.any(axis=0))[0]
            self._sbox = (int(ii[0]), int(ii[-1]) + 1, int(jj[0]), int(jj[-1]) + 1)

    def extend_prior(self, values: np.ndarray, revisable: bool = False) -> int:
        """Fill the a-priori map's unknown cells from ``values`` (int8 ROS values on this
        grid, −1 = no opinion, −2 = not looked at); known cells are never changed. Returns
        the cells changed. ``revisable``: a cell that was unknown when the prior was set
        follows every look (cleared, marked again, or unknown again on −1); otherwise a cell,
        once filled, is explored and stays (thesis 6.6.2: "updated if it is not already
        marked as explored"). The sensor and virtual layers are kept (unlike
        :meth:`set_prior`)."""
        v = np.asarray(values)
        if v.shape != self.prior.shape:
            raise ValueError(f"values shape {v.shape} != map shape {self.prior.shape}")
        d0 = self.prior.data
        if revisable:
            def cls(x: np.ndarray) -> np.ndarray:  # -1 unknown, 0 free, 1 occupied
                return np.where(x < 0, -1, (x > OCCUPIED_THRESHOLD).astype(np.int8))

            fill = self._unknown0 & (v >= -1) & (cls(v) != cls(d0))
        else:
            fill = (d0 < 0) & (v >= 0)
        n = int(fill.sum())
        if not n:
            return 0
        d = self.prior.data.copy()
        d[fill] = v[fill]
        self.prior = self.prior.with_data(d)
        self.grid = self.prior
        occ0 = self._prior_occ
        self._prior_occ = self.prior.occupied()
        self._prior_local = inflate(self._prior_occ, self._r_local_cells)
        self._prior_global = None
        self._lb_buf = None
        self._occ_buf = None
        self._patch_near(occ0 != self._prior_occ)
        self.version += 1
        self.prior_version += 1
        return n

    @property
    def prior_local(self) -> np.ndarray:
        """The a-priori obstacles with the DW's local inflation (precomputed)."""
        return self._prior_local

    def reset_sensor(self) -> None:
        self.sensor[:] = -1
        self.sensor_t[:] = -np.inf
        self._recompute_sbox()
        self.version += 1

    def reset_virtual(self) -> None:
        self.virtual[:] = False
        self._recompute_sbox()
        self.version += 1

    # ------------------------------------------------------------------ scans
    def insert_scan(self, pose: np.ndarray, scan: Scan | np.ndarray, t: float,
                    virtual_mask: np.ndarray | None = None,
                    dynamic: np.ndarray | None = None) -> ScanStats:
        """Put one laser scan taken at ``pose`` into the sensor (and virtual) layer.

        The beams point where the :class:`Scan` says (a bare array of ranges: as mounted by
        ``config.lidar``).  ``dynamic`` (bool per beam): returns from tracked moving
        obstacles — their beams still free the cells up to the return, but the return is not
        drawn as a static obstacle (issue 8). Returns counts for the log.
        """
        cfg = self.config
        lc = cfg.lidar
        g = self.grid
        res = g.resolution
        nx, ny = g.shape
        scan = Scan.of(scan, lc, t)
        ranges = scan.ranges
        c, s = scan.trig(pose[2])  # cos/sin of scan.angles(pose[2]), shared per scan
        # the hull hides the LIDAR's own surroundings (ch. 6.6.3: min range = hull radius)
        r_min = max(lc.range_min_m, cfg.vessel.hull_radius_m)
        valid, reach = _valid_reach(scan, r_min, lc.range_max_m)

        # samples along every beam at half a cell, up to (not into) the hit cell; LidarUpdate
        # frees them, and a virtual cell met on the way is drawn and ends the beam there
        step = 0.5 * res
        k_max = int(np.ceil(lc.range_max_m / step))
        use_virtual = virtual_mask is not None
        vmask = virtual_mask if use_virtual else _NO_CELLS  # not read without use_virtual
        new_virtual = np.zeros_like(self.virtual) if use_virtual else _NO_CELLS  # nor written
        moving = (np.zeros(scan.n, dtype=np.bool_) if dynamic is None
                  else np.ascontiguousarray(dynamic, dtype=np.bool_))
        freed, vhits = _trace_beams(float(pose[0]), float(pose[1]), c, s, reach, valid, step, k_max,
                                    float(g.origin[0]), float(g.origin[1]), res, self.sensor,
                                    np.ascontiguousarray(vmask, dtype=np.bool_), use_virtual,
                                    bool(cfg.map.lidar_update), new_virtual, moving)
        if use_virtual:
            self.virtual = new_virtual
            if vhits:  # the new virtual cells lie on beams, within range of the pose
                self._grow_sbox(*self._box(pose[:2], lc.range_max_m + res))

        # a return lies on the obstacle's surface: nudge it 1 mm along the beam so a hit on a
        # cell boundary lands in the obstacle's cell, not the free one before it
        # (the moving beams are not marked: tracked movers stay out of the static map)
        hits, i_lo, i_hi, j_lo, j_hi = _mark_hits(
            float(pose[0]), float(pose[1]), c, s, np.ascontiguousarray(ranges), valid, moving,
            float(g.origin[0]), float(g.origin[1]), float(res), self.sensor, self.sensor_t,
            float(t))
        if hits:
            self._grow_sbox(i_lo, i_hi + 1, j_lo, j_hi + 1)
        if cfg.map.hit_decay_s > 0 and self._sbox is not None:
            b = self._sbox  # the hits are all in the box
            _decay_hits(self.sensor, self.sensor_t, b[0], b[1], b[2], b[3],
                        OCCUPIED_THRESHOLD, float(t - cfg.map.hit_decay_s))
        self.version += 1
        # a cell marked now is a hit until the next write (the decay above spares it: its
        # time is t), and every drawn virtual cell is in the new layer: any_sensed is True
        self._sensed_at = self.version if (hits or vhits) else -1
        return ScanStats(int(hits), freed, vhits)

    def virtual_returns(self, pose: np.ndarray, scan: Scan, virtual_mask: np.ndarray) -> np.ndarray:
        """(n,) ranges of ``scan`` as the LIDAR would have measured them had the virtual
        obstacles in ``virtual_mask`` been real: a beam that meets a virtual cell before its
        return (or, without one, within range) returns there. For the obstacle tracker, so a
        moving virtual obstacle is tracked like a real one (thesis 7.6)."""
        lc = self.config.lidar
        g = self.grid
        c, s = scan.trig(pose[2])
        r_min = max(lc.range_min_m, self.config.vessel.hull_radius_m)
        valid = scan.within(r_min, lc.range_max_m)
        reach = np.where(valid, scan.ranges, lc.range_max_m)
        reach[~scan.seen] = 0.0
        out = np.full(scan.n, np.inf)
        step = 0.5 * g.resolution
        _virtual_ranges(float(pose[0]), float(pose[1]), c, s, reach, step,
                        int(np.ceil(lc.range_max_m / step)), float(g.origin[0]),
                        float(g.origin[1]), g.resolution,
                        np.ascontiguousarray(virtual_mask, dtype=np.bool_), out)
        out[~scan.seen] = np.inf
        return np.where(np.isfinite(out), out, scan.ranges)

    # ------------------------------------------------------------------ products
    def sensed(self) -> np.ndarray:
        """Obstacles the sensors added: sensor hits and visible virtual cells."""
        out = np.zeros(self.grid.shape, dtype=bool)
        if self._sbox is not None:
            bx, by = self._sbox_slices()
            out[bx, by] = self._sensed_in(bx, by)
        return out

    def _sbox_slices(self) -> tuple[slice, slice]:
        b = self._sbox
        assert b is not None
        return slice(b[0], b[1]), slice(b[2], b[3])

    def any_sensed(self) -> bool:
        """``sensed().any()``, looking only at the cells the sensors can have marked."""
        if self._sbox is None:
            return False
        if self._sensed_at == self.version:  # the last scan marked a hit (insert_scan)
            return True
        return bool(self._sensed_in(*self._sbox_slices()).any())

    @property
    def projected_any(self) -> bool:
        """``projected.any()`` (kept by :meth:`set_projected`)."""
        return self._proj_any

    def _sensed_in(self, sx: slice, sy: slice) -> np.ndarray:
        """``sensed()[sx, sy]``, computed on the window only."""
        return (self.sensor[sx, sy] > OCCUPIED_THRESHOLD) | self.virtual[sx, sy]

    def occupied(self) -> np.ndarray:
        out = self._prior_occ.copy()
        if self._sbox is not None:
            bx, by = self._sbox_slices()
            out[bx, by] |= self._sensed_in(bx, by)
        return out

    def occupied_view(self) -> np.ndarray:
        """:meth:`occupied` in a buffer the model keeps and patches in the sensed cells' box
        at each new map version, instead of a new whole-map array (for the guidance tick's
        Dynamic Window, which reads a window of it). Read only; valid until the next call."""
        buf = self._occ_buf
        if buf is None:
            buf = self._occ_buf = self._prior_occ.copy()
            self._occ_box = None
            self._occ_version = -1
        if self._occ_version != self.version:
            b = self._occ_box
            nb = self._sbox
            if b is not None and b != nb:  # the same box is drawn again whole below
                buf[b[0]:b[1], b[2]:b[3]] = self._prior_occ[b[0]:b[1], b[2]:b[3]]
            b = self._occ_box = nb
            if b is not None:  # prior | sensed over the box, one pass
                _occupied_box(self._prior_occ, self.sensor, self.virtual, b[0], b[1], b[2], b[3],
                              OCCUPIED_THRESHOLD, buf)
            self._occ_version = self.version
        return buf

    def working_grid(self) -> OccupancyGrid:
        """The combined map in ROS values: prior, overridden where the sensors know better."""
        d = self.prior.data.copy()
        seen_free = (self.sensor == 0) & (d < 0)
        d[seen_free] = 0
        d[self.sensed()] = 100
        return self.prior.with_data(d)

    def _box(self, center_xy: np.ndarray, radius_m: float) -> tuple[int, int, int, int]:
        sx, sy = self._window(center_xy, radius_m)
        return sx.start, sx.stop, sy.start, sy.stop

    def _window(self, center_xy: np.ndarray, radius_m: float) -> tuple[slice, slice]:
        g = self.grid
        c = g.world_to_cell(center_xy)
        w = int(np.ceil(radius_m / g.resolution))
        nx, ny = g.shape
        return (slice(max(0, c[0] - w), min(nx, c[0] + w + 1)),
                slice(max(0, c[1] - w), min(ny, c[1] + w + 1)))

    def set_projected(self, movers: np.ndarray, horizon_s: float) -> None:
        """Projected areas of ``movers`` (K, 5) [x, y, vx, vy, radius]: for each, the cells
        within radius + hull + local inflation of its track from now to ``horizon_s`` on."""
        g = self.grid
        out = self.projected  # cleared where the last call drew (the layer is kept, not re-made)
        for wx, wy in self._proj_boxes:
            out[wx, wy] = False
        boxes: list[tuple[slice, slice]] = []
        anything = False
        grow = self.config.vessel.hull_radius_m + self.config.map.local_inflation_m
        res = g.resolution
        nx, ny = g.shape
        for m in np.asarray(movers, dtype=float).reshape(-1, 5):
            p0 = m[:2]
            p1 = m[:2] + m[2:4] * horizon_s
            r = m[4] + grow
            lo = np.minimum(p0, p1) - r
            hi = np.maximum(p0, p1) + r
            i0 = max(0, int((lo[0] - g.origin[0]) // res))
            j0 = max(0, int((lo[1] - g.origin[1]) // res))
            i1 = min(nx, int((hi[0] - g.origin[0]) // res) + 1)
            j1 = min(ny, int((hi[1] - g.origin[1]) // res) + 1)
            if i1 <= i0 or j1 <= j0:
                continue
            d = p1 - p0
            L2 = float(d @ d)
            hit = _project(float(g.origin[0]), float(g.origin[1]), float(res), i0, i1, j0, j1,
                           float(p0[0]), float(p0[1]), float(d[0]), float(d[1]), L2, float(r), out)
            boxes.append((slice(i0, i1), slice(j0, j1)))
            anything = anything or hit
        self._proj_boxes = boxes
        self._proj_any = anything

    def local_blocked(self, center_xy: np.ndarray, margin_m: float | None = None) -> np.ndarray:
        """Local inflation for the DW (ch. 6.6.2): inflated prior plus, within range of the
        vessel, the sensed obstacles inflated by hull radius + ``margin_m`` (default
        ``map.local_inflation_m``).

        With the default margin the result is a buffer the model keeps: the windows the last
        call changed are reset to the inflated prior and the new window is drawn, so a tick
        costs the window, not the map. Read only; valid until the next call."""
        res = self.grid.resolution
        if margin_m is None:
            return self._local_blocked_buf(center_xy)
        else:
            r = (self.config.vessel.hull_radius_m + margin_m) / res
            out = None
        sx, sy = self._window(center_xy, self.config.map.local_range_m + r * res)
        if out is None:
            out = np.zeros(self.grid.shape, dtype=bool)
            px, py = self._window(center_xy, self.config.map.local_range_m + 2 * r * res)
            sub_prior = self._prior_occ[px, py]
            if sub_prior.any():
                out[px, py] |= inflate(sub_prior, r)
        sub = self._sensed_in(sx, sy)
        if sub.any():
            out[sx, sy] |= inflate(sub, r)
        return out  # the projected areas are not in the hull-only escape check

    def _local_blocked_buf(self, center_xy: np.ndarray) -> np.ndarray:
        r = self._r_local_cells
        buf = self._lb_buf
        if buf is None:
            buf = self._lb_buf = self._prior_local.copy()
            self._lb_dirty = []
        for wx, wy in self._lb_dirty:
            buf[wx, wy] = self._prior_local[wx, wy]
        dirty = []
        sx, sy = self._window(center_xy, self.config.map.local_range_m + r * self.grid.resolution)
        sub = self._sensed_in(sx, sy)
        if sub.any():
            inflate_into(sub, r, buf[sx, sy])  # buf[sx, sy] |= inflate(sub, r)
            dirty.append((sx, sy))
        if self._proj_any:  # already grown
            for wx, wy in self._proj_boxes:
                buf[wx, wy] |= self.projected[wx, wy]
                dirty.append((wx, wy))
        self._lb_dirty = dirty
        return buf

    def local_weight(self, center_xy: np.ndarray) -> np.ndarray | None:
        """Local node weighing for re-planning (ch. 6.6.2, 6.7), or None if nothing sensed.

        Cells within ``weigh_radius_m`` of a sensed obstacle inside LIDAR range get weight
        ``weigh_max · (1 − d/range)``, d = distance from the vessel: near gaps are closed
        harder than far ones, so the re-planner tries the farther gap.
        """
        mc = self.config.map
        g = self.grid
        sx, sy = self._window(center_xy, mc.local_range_m)
        sub = self._sensed_in(sx, sy) | self.projected[sx, sy]
        if not sub.any():
            return None
        near = distance_transform_edt(~sub) * g.resolution <= mc.weigh_radius_m
        ii, jj = np.meshgrid(np.arange(sx.start, sx.stop), np.arange(sy.start, sy.stop), indexing="ij")
        cx = g.origin[0] + (ii + 0.5) * g.resolution
        cy = g.origin[1] + (jj + 0.5) * g.resolution
        d = np.hypot(cx - center_xy[0], cy - center_xy[1])
        w = np.where(near & (d <= mc.local_range_m), mc.weigh_max * (1.0 - d / mc.local_range_m), 0.0)
        out = np.zeros(g.shape, dtype=np.float64)
        out[sx, sy] = w
        return out

    def _prior_global_mask(self) -> np.ndarray:
        """The prior's part of :meth:`global_blocked` (kept until the prior changes)."""
        if self._prior_global is None:
            pc = self.config.planner
            r = pc.inflation_radius_m / self.grid.resolution
            occ = self._prior_occ if pc.unknown_is_free else (self._prior_occ | self.prior.unknown())
            self._prior_global = inflate(occ, r)
        return self._prior_global

    def global_blocked(self) -> np.ndarray:
        """The working mask globally inflated by ``planner.inflation_radius_m`` (for A*)."""
        pc = self.config.planner
        r = pc.inflation_radius_m / self.grid.resolution
        out = self._prior_global_mask().copy()
        if self.any_sensed():
            bx, by = self._sbox_slices()  # the sensed cells are all in the box
            ii, jj = np.nonzero(self._sensed_in(bx, by))
            ii, jj = ii + bx.start, jj + by.start
            pad = int(np.ceil(r)) + 1
            nx, ny = self.grid.shape
            sx = slice(max(0, ii.min() - pad), min(nx, ii.max() + pad + 1))
            sy = slice(max(0, jj.min() - pad), min(ny, jj.max() + pad + 1))
            out[sx, sy] |= inflate(self._sensed_in(sx, sy), r)
        if not pc.unknown_is_free:
            # once-unknown cells the LIDAR has seen free, or the SLAM map update filled in as
            # free (extend_prior), are water now: only the still-unknown ones block
            known_free = (self.sensor == 0) | (self.prior.data == 0)
            seen = known_free & self._unknown0 & ~inflate(self.occupied(), r)
            out &= ~seen
        return out
