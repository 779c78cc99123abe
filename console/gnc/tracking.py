"""Multi-target tracking of obstacles from the laser scan alone (issue 8; docs/tracking.md).

One :meth:`ObstacleTracker.update` per scan:

1. **Static filter** — points on or next to an occupied cell of the a-priori map (within
   ``static_tolerance_m``, measured between cell centres), points outside the map, and
   points nearer than ``min_range_m`` to the sensor are dropped.
2. **Clustering** (:func:`cluster_points`) — the remaining points are linked when closer
   than ``max(cluster_distance_m, cluster_beam_factor · range · beam_spacing_rad)`` of
   either point (an adaptive breakpoint: far objects, whose neighbouring returns lie
   further apart, stay one cluster even across a dropped beam); the clusters are the
   connected components of that graph (a numba union-find over all pairs, so the order of
   the points does not matter).  The confirmed tracks then split a cluster that touches two
   of them and join the fragments of one.  Per cluster: the best-hugging rectangle (or a
   circle, for an arc), its hidden far side filled in as a square (the LIDAR sees only the
   near side), the centre of that and the radius around it.
3. **Tracks** — a constant-velocity Kalman filter on [x, y, vx, vy] with white-noise
   acceleration (PSD ``accel_psd``) and isotropic measurement noise; gating by the squared
   Mahalanobis distance against the χ²(2) quantile of ``gate_probability``; association by
   global nearest neighbour (``scipy.optimize.linear_sum_assignment`` on the squared
   Mahalanobis distances from the *predicted* positions), confirmed tracks first, tentative
   ones on the clusters left; a tentative track is confirmed after ``confirm_hits`` hits in
   the last ``confirm_window`` scans; deletion after ``max_misses`` consecutive misses
   (``tentative_max_misses`` for a tentative track).

Pure: arrays and configuration in, immutable :class:`Track` snapshots out; no threads, no
I/O.  The optional AIS path (:func:`tracks_from_ais`) needs the ``pyais`` package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numba
import numpy as np
from numpy.linalg import _umath_linalg
from scipy.ndimage import distance_transform_edt
from scipy.optimize import linear_sum_assignment

from console.config import TrackingConfig
from console.gnc.grid import OccupancyGrid
from console.gnc.types import in_sectors

BLIND_MARGIN_RAD = 0.1
"""At most this much (≈ 6°) either side of a LIDAR blind sector still hides a track."""

__all__ = [
    "Cluster",
    "ObstacleTracker",
    "Track",
    "chi2_gate",
    "cluster_points",
    "predict_positions",
    "static_near_mask",
    "tracks_from_ais",
]

_BIG = 1.0e9  # cost of a gated-out pair in the assignment problem
_N_ORIENT = 18
"""Rectangle orientations tried per cluster: 0°, 5°, ..., 85°."""
_DIRS = np.column_stack([np.cos(np.arange(2 * _N_ORIENT) * (0.5 * np.pi / _N_ORIENT)),
                         np.sin(np.arange(2 * _N_ORIENT) * (0.5 * np.pi / _N_ORIENT))])


# ------------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class Track:
    """One tracked obstacle at time ``t`` (an immutable snapshot)."""

    id: int
    """Unique within one tracker, also across :meth:`ObstacleTracker.reset`; the MMSI for
    AIS tracks."""
    t: float
    """Time the state refers to [s]: the last scan the tracker processed (a track that
    missed that scan is the prediction to it)."""
    position: np.ndarray
    """Estimated centre (2,) [m], world frame."""
    velocity: np.ndarray
    """Estimated velocity (2,) [m/s], world frame."""
    covariance: np.ndarray
    """Covariance (4, 4) of [x, y, vx, vy]."""
    radius: float
    """Radius of a circle around the obstacle (largest estimate seen) [m]."""
    hits: int
    """Scans (AIS: reports) that updated the track."""
    misses: int
    """Consecutive scans without a cluster for the track (0 when it was seen at ``t``)."""
    age_s: float
    """Time since the track was started [s]."""
    confirmed: bool
    """Passed the N-of-K confirmation rule (tentative otherwise)."""
    last_update_t: float = math.nan
    """Time of the last measurement that updated the track [s]."""

    def predict(self, dt: float) -> np.ndarray:
        """Centre (2,) after ``dt`` seconds of constant-velocity motion [m]."""
        return self.position + self.velocity * float(dt)

    @property
    def speed(self) -> float:
        return float(math.hypot(self.velocity[0], self.velocity[1]))

    def position_std(self) -> float:
        """Square root of the largest eigenvalue of the position covariance [m]."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.covariance[:2, :2])[-1], 0.0)))


@dataclass(frozen=True, eq=False)
class Cluster:
    """A group of scan points taken to be one object."""

    center: np.ndarray
    """Estimated centre (2,) [m]: centroid pushed away from the sensor (see module doc)."""
    centroid: np.ndarray
    """Mean of the points (2,) [m]."""
    radius: float
    """Largest distance from ``center`` to a point, plus half a beam spacing [m]."""
    n_points: int
    indices: np.ndarray
    """Indices of the cluster's points in the array given to :func:`cluster_points`."""
    direction: np.ndarray
    """Unit line of sight (2,) from the sensor to the centre (zeros without a sensor)."""
    extent: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """Visible length and width (2,) of the smallest rectangle around the points [m]."""
    heading_rad: float = 0.0
    """Direction of that rectangle's first side (``extent[0]``) [rad], in [0, π/2)."""
    split: bool = False
    """Cut out of a larger cluster that touched two or more tracks (see the tracker)."""


def chi2_gate(probability: float) -> float:
    """χ² quantile with 2 degrees of freedom: P(d² <= g) = probability → g = -2 ln(1 - p)."""
    return -2.0 * math.log1p(-probability)


# ------------------------------------------------------------------------------ static map
def static_near_mask(grid: OccupancyGrid, tolerance_m: float) -> np.ndarray:
    """Cells (bool [nx, ny]) whose centre is within ``tolerance_m`` of an occupied cell's
    centre (occupied cells included): scan points there belong to the a-priori map."""
    occ = grid.occupied()
    if not occ.any():
        return occ
    d = distance_transform_edt(~occ) * grid.resolution
    return d <= tolerance_m + 1e-9


class _StaticCache:
    """The last static mask, rebuilt when the grid's geometry or occupied cells change.

    With a ``version`` (the map owner's count of its changes, :attr:`WorldModel.prior_version`)
    the same grid object at the same version is taken as unchanged without looking at its
    cells (two passes over the whole map per scan otherwise); without one, every call
    compares the occupied cells."""

    def __init__(self) -> None:
        self.occ: np.ndarray | None = None
        self.geom: tuple | None = None
        self.tol = -1.0
        self.near: np.ndarray | None = None
        self.src: OccupancyGrid | None = None
        self.version: int | None = None

    def get(self, grid: OccupancyGrid, tol: float, version: int | None = None) -> np.ndarray:
        if (version is not None and self.near is not None and grid is self.src
                and version == self.version and tol == self.tol):
            return self.near
        occ = grid.data > 50
        geom = (grid.shape, grid.resolution, grid.origin)
        if (self.near is None or geom != self.geom or tol != self.tol
                or not np.array_equal(occ, self.occ)):
            self.occ = occ
            self.geom = geom
            self.tol = tol
            self.near = static_near_mask(grid, tol)
        self.src = grid
        self.version = version
        return self.near


_NO_NEAR = np.zeros((1, 1), dtype=np.bool_)


def _keep_mask(points: np.ndarray, sensor_xy: np.ndarray, static: OccupancyGrid | None,
               near: np.ndarray | None, min_range_m: float) -> np.ndarray:
    """The points the tracker keeps: at least ``min_range_m`` from the sensor, finite, and
    (with ``static`` and its ``near`` mask) on the map and off the static obstacles. One
    kernel (:func:`_keep_kernel`) with the arithmetic of the numpy expressions
    ``einsum("ij,ij->i", d, d) >= min²``, ``isfinite(points).all(1)`` and
    ``floor((points - origin) / res)`` and the map test, element by element."""
    keep = np.empty(points.shape[0], dtype=np.bool_)
    if static is not None and near is not None:
        _keep_kernel(np.ascontiguousarray(points), float(sensor_xy[0]), float(sensor_xy[1]),
                     min_range_m * min_range_m, True, float(static.origin[0]),
                     float(static.origin[1]), float(static.resolution),
                     np.ascontiguousarray(near), keep)
    else:
        _keep_kernel(np.ascontiguousarray(points), float(sensor_xy[0]), float(sensor_xy[1]),
                     min_range_m * min_range_m, False, 0.0, 0.0, 1.0, _NO_NEAR, keep)
    return keep


@numba.njit(cache=True)
def _keep_kernel(pts, sx, sy, min2, has_static, ox, oy, res, near, keep):
    nx, ny = near.shape
    for i in range(pts.shape[0]):
        px = pts[i, 0]
        py = pts[i, 1]
        dx = px - sx
        dy = py - sy
        k = dx * dx + dy * dy >= min2 and np.isfinite(px) and np.isfinite(py)
        if k and has_static:
            x = np.floor((px - ox) / res)
            y = np.floor((py - oy) / res)
            if not (x >= 0 and x < nx and y >= 0 and y < ny):
                k = False
            elif near[int(x), int(y)]:
                k = False
        keep[i] = k


# ------------------------------------------------------------------------------ clusters
@numba.njit(cache=True)
def _link(x: np.ndarray, y: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """Connected components of "|p_i - p_j| <= max(thr_i, thr_j)": union-find over all
    pairs (the points left after the static filter are few: 40 take 3 µs, 360 take 0.16 ms).
    Labels are 0, 1, ... in the order of each component's first point."""
    n = x.shape[0]
    parent = np.arange(n)
    for i in range(n):
        for j in range(i + 1, n):
            t = thr[i] if thr[i] > thr[j] else thr[j]
            dx = x[i] - x[j]
            dy = y[i] - y[j]
            if dx * dx + dy * dy <= t * t:
                a = i
                while parent[a] != a:
                    parent[a] = parent[parent[a]]
                    a = parent[a]
                b = j
                while parent[b] != b:
                    parent[b] = parent[parent[b]]
                    b = parent[b]
                if a != b:
                    if a < b:
                        parent[b] = a
                    else:
                        parent[a] = b
    lab = np.empty(n, dtype=np.int64)
    root_label = np.full(n, -1, dtype=np.int64)
    nxt = 0
    for i in range(n):
        a = i
        while parent[a] != a:
            a = parent[a]
        if root_label[a] < 0:
            root_label[a] = nxt
            nxt += 1
        lab[i] = root_label[a]
    return lab


def _labels(points: np.ndarray, ranges: np.ndarray | None, cfg: TrackingConfig) -> np.ndarray:
    """Cluster label of every point (see the module doc for the linking distance)."""
    base = cfg.cluster_distance_m
    if ranges is None:
        thr = np.full(points.shape[0], base)
    else:
        thr = np.maximum(base, cfg.cluster_beam_factor * cfg.beam_spacing_rad * ranges)
    return _link(np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1]), thr)


_KASA_A = np.array([0, 1, 3, 1, 2, 4, 3, 4])
"""Sums making up the first 8 entries of the Kåsa fit's normal matrix (the 9th is the count)."""
_KASA_RIDGE = 1e-12 * np.eye(3)
_EYE2 = np.eye(2)
_EYE4 = np.eye(4)
_HEADINGS = np.arctan2(_DIRS[:, 1], _DIRS[:, 0])
"""Direction of each of :data:`_DIRS` [rad] (a cluster's ``heading_rad`` is its first side's)."""


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` for float64 stacks a (k, n, n), b (k, n, 1): the LAPACK gufunc
    that function calls, without its Python wrapper (type checks, the ``errstate``; ~15 µs a
    call of the tracker's ~30), so the same bits. A result that is not finite (a singular
    matrix, a NaN) is computed again by ``np.linalg.solve`` itself, which raises or returns what
    it always did."""
    r = _umath_linalg.solve(a, b, signature="dd->d")
    if not np.isfinite(r).all():
        return np.linalg.solve(a, b)
    return r


def _inv(a: np.ndarray) -> np.ndarray:
    """``np.linalg.inv(a)`` for a float64 stack (k, n, n), the same way as :func:`_solve`."""
    r = _umath_linalg.inv(a, signature="d->d")
    if not np.isfinite(r).all():
        return np.linalg.inv(a)
    return r


_KASA_SQ = (np.array([0, 0, 1]), np.array([0, 1, 1]))
"""Columns of q whose products are the Kåsa sums' first three columns: x·x, x·y, y·y."""


def _fit_circles(q: np.ndarray, lab: np.ndarray, starts: np.ndarray,
                 cnt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Algebraic (Kåsa) circle fit per cluster of points ``q`` (centred per cluster):
    centres (k, 2), radii (k,) and mean absolute radial residuals (k,).

    The columns [x·x, x·y, y·y, x, y, x·z, y·z, z] (z = x·x + y·y) are written into one
    C-ordered (n, 8) array with four ufunc calls: the products and sums of the column-by-column
    expressions, element by element, so ``reduceat`` sees the array it always did."""
    n = q.shape[0]
    cols = np.empty((n, 8))
    np.multiply(q[:, _KASA_SQ[0]], q[:, _KASA_SQ[1]], out=cols[:, :3])
    cols[:, 3:5] = q
    np.add(cols[:, 0], cols[:, 2], out=cols[:, 7])
    np.multiply(q, cols[:, 7:8], out=cols[:, 5:7])
    S = np.add.reduceat(cols, starts, axis=0)
    k = cnt.shape[0]
    A = np.empty((k, 9))
    A[:, :8] = S[:, _KASA_A]  # [[xx, xy, x], [xy, yy, y], [x, y, n]] row by row
    A[:, 8] = cnt
    A = A.reshape(k, 3, 3)
    b = -S[:, 5:8]
    A += _KASA_RIDGE
    sol = np.ascontiguousarray(_solve(A, b[:, :, None])[:, :, 0])
    c = np.empty((k, 2))
    r = np.empty(k)
    res = np.empty(n)
    _circle_kernel(sol, q, lab, c, r, res)
    return c, r, np.add.reduceat(res, starts) / cnt


@numba.njit(cache=True)
def _circle_kernel(sol, q, lab, c, r, res):
    """The circle from the Kåsa solution ``sol`` (k, 3) and each point's absolute radial
    residual: ``c = -0.5·sol[:, :2]``, ``r = sqrt(max(einsum(c, c) - sol[:, 2], 0))``,
    ``res = |sqrt(einsum(dv, dv)) - r[lab]|`` with ``dv = q - c[lab]``, element by element as
    numpy does them (a two-term ``einsum`` is ``(0.0 + a0·b0) + a1·b1``; ``np.maximum``
    propagates NaN)."""
    for j in range(sol.shape[0]):
        cx = -0.5 * sol[j, 0]
        cy = -0.5 * sol[j, 1]
        c[j, 0] = cx
        c[j, 1] = cy
        r2 = ((0.0 + cx * cx) + cy * cy) - sol[j, 2]
        if not (r2 >= 0.0 or r2 != r2):
            r2 = 0.0
        r[j] = np.sqrt(r2)
    for i in range(q.shape[0]):
        j = lab[i]
        dx = q[i, 0] - c[j, 0]
        dy = q[i, 1] - c[j, 1]
        res[i] = abs(np.sqrt((0.0 + dx * dx) + dy * dy) - r[j])


def cluster_points(points: np.ndarray, sensor_xy: np.ndarray | None = None,
                   cfg: TrackingConfig | None = None) -> list[Cluster]:
    """Group world points (M, 2) into clusters and estimate each one's centre and size.

    Linking: see the module doc (``sensor_xy`` enables the range-adaptive distance).
    Shape: the smallest-area rectangle around the points over orientations 5° apart
    (:data:`_N_ORIENT`) — a box's faces, or a circle's chord.  The LIDAR sees only the near
    side, so where the rectangle is thinner than it is long the missing depth is filled in
    behind it, away from the sensor, as if the obstacle were square (``center_push_fraction``
    of the missing depth; exact for squares, face- or corner-on, and for circles seen from
    afar).  Radius: the largest distance from that centre to a point, plus half a beam
    spacing (the outermost returns lie on average that far inside the silhouette).
    Clusters with fewer than ``min_points`` points or a radius above
    ``max_cluster_radius_m`` are left out.  No static filtering here (the tracker does it).
    """
    cfg = cfg if cfg is not None else TrackingConfig()
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    n = pts.shape[0]
    if n == 0:
        return []
    s = None if sensor_xy is None else np.asarray(sensor_xy, dtype=float).reshape(2)
    return _build_clusters(pts, _point_labels(pts, s, cfg), s, cfg)


def _point_labels(pts: np.ndarray, s: np.ndarray | None, cfg: TrackingConfig) -> np.ndarray:
    if pts.shape[0] <= 1:
        return np.zeros(pts.shape[0], dtype=np.int64)
    ranges = None if s is None else np.hypot(pts[:, 0] - s[0], pts[:, 1] - s[1])
    return _labels(pts, ranges, cfg)


@numba.njit(cache=True)
def _sort_clusters(pts, lab, n_labels, min_points):
    """The labels with at least ``min_points`` points (``good``, bool per label), renumbered
    0..k-1 in label order, and the points in them sorted by new label, stably (a counting
    sort): their indices ``idx``, new labels, the count per cluster and where each starts;
    then the sorted points ``p`` (= ``pts[idx]``), the centroids ``cen`` and the points about
    them ``q``: ``np.bincount(lab, p[:, c], k) / cnt`` is a sum from +0.0 in point order, and
    the loop does that sum, then the division and ``p - cen[lab]``, element by element."""
    L = n_labels
    for i in range(lab.shape[0]):
        if lab[i] + 1 > L:
            L = lab[i] + 1
    counts = np.zeros(L, dtype=np.int64)
    for i in range(lab.shape[0]):
        counts[lab[i]] += 1
    good = counts >= min_points
    new = np.full(L, -1, dtype=np.int64)
    k = 0
    for j in range(L):
        if good[j]:
            new[j] = k
            k += 1
    cnt = np.zeros(k, dtype=np.int64)
    for j in range(L):
        if good[j]:
            cnt[new[j]] = counts[j]
    starts = np.zeros(k, dtype=np.int64)
    for j in range(1, k):
        starts[j] = starts[j - 1] + cnt[j - 1]
    n = 0
    for j in range(k):
        n += cnt[j]
    idx = np.empty(n, dtype=np.int64)
    out = np.empty(n, dtype=np.int64)
    pos = starts.copy()
    for i in range(lab.shape[0]):
        m = new[lab[i]]
        if m >= 0:
            idx[pos[m]] = i
            out[pos[m]] = m
            pos[m] += 1
    p = np.empty((n, 2))
    cen = np.zeros((k, 2))
    for a in range(n):
        i = idx[a]
        p[a, 0] = pts[i, 0]
        p[a, 1] = pts[i, 1]
        cen[out[a], 0] += p[a, 0]
        cen[out[a], 1] += p[a, 1]
    for j in range(k):
        cen[j, 0] /= cnt[j]
        cen[j, 1] /= cnt[j]
    q = np.empty((n, 2))
    for a in range(n):
        q[a, 0] = p[a, 0] - cen[out[a], 0]
        q[a, 1] = p[a, 1] - cen[out[a], 1]
    return good, idx, out, cnt, starts, p, cen, q


# ------------------------------------------------------------- per-cluster sums (trk16)
@numba.njit(cache=True)
def _pairwise(x, a, n):
    """``x[a] + ... + x[a + n - 1]`` the way numpy's ``add.reduce``/``reduceat`` sums a run of
    float64 after its first element (``DOUBLE_pairwise_sum``): fewer than 8 terms one by one
    from -0.0; up to 128 in 8 interleaved partial sums joined as ((0+1)+(2+3))+((4+5)+(6+7)),
    then the rest one by one; more: the two halves (the first a multiple of 8) summed so and
    added. No FMA, no reassociation (numba's default), so the same float."""
    if n < 8:
        r = -0.0
        for i in range(a, a + n):
            r += x[i]
        return r
    if n <= 128:
        r0, r1, r2, r3 = x[a], x[a + 1], x[a + 2], x[a + 3]
        r4, r5, r6, r7 = x[a + 4], x[a + 5], x[a + 6], x[a + 7]
        m = n - n % 8
        i = 8
        while i < m:
            b = a + i
            r0 += x[b]
            r1 += x[b + 1]
            r2 += x[b + 2]
            r3 += x[b + 3]
            r4 += x[b + 4]
            r5 += x[b + 5]
            r6 += x[b + 6]
            r7 += x[b + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += x[a + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise(x, a, n2) + _pairwise(x, a + n2, n - n2)


@numba.njit(cache=True, inline="always")
def _segment_sum(x, a, n):
    """``np.add.reduceat``'s value for the segment ``x[a:a + n]`` (n >= 1): its first
    element plus the pairwise sum of the rest (both for a 1-D array and, column by column,
    for ``axis=0`` of a 2-D one: checked on random segments of 1–300 rows)."""
    return x[a] + _pairwise(x, a + 1, n - 1)


@numba.njit(cache=True)
def _orient_kernel(proj, hi, lo, lab, starts, cnt, ext, ddt, best, res_rect):
    """The orientation step of :func:`_build_clusters` (was ~10 numpy calls):
    ``ext = hi − lo``; per point and orientation o the distance to the nearer edge
    ``dd = minimum(minimum(hi[lab] − proj, proj − lo[lab])[:, o], ...[:, o + N])`` (stored
    transposed, ``ddt`` (N, n), so each column is contiguous for the sum);
    ``best = argmin(add.reduceat(dd, starts, axis=0), axis=1)`` (the first minimum, the
    first NaN if any); ``res_rect = add.reduceat(dd[i, best[lab[i]]], starts) / cnt``, which
    is the same segment of the same column, so the same sum. ``np.minimum`` propagates NaN;
    the sign of a zero in ``dd`` reaches nothing but comparisons."""
    k = hi.shape[0]
    no2 = hi.shape[1]
    no = no2 // 2
    for j in range(k):
        for o in range(no2):
            ext[j, o] = hi[j, o] - lo[j, o]
    for i in range(proj.shape[0]):
        j = lab[i]
        for o in range(no):
            a1 = hi[j, o] - proj[i, o]
            b1 = proj[i, o] - lo[j, o]
            d1 = a1 if (a1 <= b1 or a1 != a1) else b1
            a2 = hi[j, o + no] - proj[i, o + no]
            b2 = proj[i, o + no] - lo[j, o + no]
            d2 = a2 if (a2 <= b2 or a2 != a2) else b2
            ddt[o, i] = d1 if (d1 <= d2 or d1 != d1) else d2
    for j in range(k):
        a = starts[j]
        n = cnt[j]
        bo = 0
        bv = _segment_sum(ddt[0], a, n)
        if bv == bv:
            for o in range(1, no):
                v = _segment_sum(ddt[o], a, n)
                if v < bv or v != v:
                    bo = o
                    bv = v
                    if v != v:
                        break
        best[j] = bo
        res_rect[j] = bv / n


def _orientation(proj: np.ndarray, hi: np.ndarray, lo: np.ndarray, lab: np.ndarray,
                 starts: np.ndarray, cnt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ext, best, res_rect) of :func:`_build_clusters`: :func:`_orient_kernel` for float64
    C arrays, else the numpy expressions (:func:`_orientation_numpy`)."""
    if (proj.dtype == _F8 and hi.dtype == _F8 and lo.dtype == _F8 and lab.dtype == _I8
            and starts.dtype == _I8 and cnt.dtype == _I8 and proj.ndim == 2
            and proj.shape[1] == 2 * _N_ORIENT and hi.shape == lo.shape == (cnt.shape[0], proj.shape[1])
            and cnt.shape[0] and _positive(cnt)):
        k, n = hi.shape[0], proj.shape[0]
        ext = np.empty((k, 2 * _N_ORIENT))
        ddt = np.empty((_N_ORIENT, n))
        best = np.empty(k, dtype=np.intp)
        res_rect = np.empty(k)
        _orient_kernel(np.ascontiguousarray(proj), np.ascontiguousarray(hi),
                       np.ascontiguousarray(lo), lab, starts, cnt, ext, ddt, best, res_rect)
        return ext, best, res_rect
    return _orientation_numpy(proj, hi, lo, lab, starts, cnt)


_F8 = np.dtype(np.float64)
_I8 = np.dtype(np.int64)
"""The dtypes the kernels take (native float64 and int64; a byte-swapped one is not equal
and takes the numpy path). Compared with ``==``, not ``is``: an array numba returns has an
equal dtype that is another object."""


@numba.njit(cache=True)
def _positive(cnt):
    """Every count > 0 (``(cnt > 0).all()`` without its two numpy calls)."""
    for v in cnt:
        if v <= 0:
            return False
    return True


def _orientation_numpy(proj, hi, lo, lab, starts, cnt):
    """The numpy expressions :func:`_orient_kernel` stands for (the reference and the path
    for other dtypes)."""
    ext = hi - lo
    da = np.minimum(hi[lab] - proj, proj - lo[lab])
    dd = np.minimum(da[:, :_N_ORIENT], da[:, _N_ORIENT:])
    best = np.argmin(np.add.reduceat(dd, starts, axis=0), axis=1)
    res_rect = np.add.reduceat(dd[np.arange(dd.shape[0]), best[lab]], starts) / cnt
    return ext, best, res_rect


@numba.njit(cache=True)
def _kasa_kernel(q, starts, cnt, ridge, A, b):
    """The Kåsa normal equations of :func:`_fit_circles` before the solve: the columns
    [x·x, x·y, y·y, x, y, x·z, y·z, z] (z = x·x + y·y, element by element), their
    ``add.reduceat`` sums S per cluster (:func:`_segment_sum`), ``A = S[:, _KASA_A] | cnt``
    as (k, 3, 3) plus ``ridge`` (added to every entry, as ``A += _KASA_RIDGE`` does: +0.0
    off the diagonal), ``b = −S[:, 5:8]`` (k, 3, 1)."""
    n = q.shape[0]
    cols = np.empty((8, n))
    for i in range(n):
        x = q[i, 0]
        y = q[i, 1]
        xx = x * x
        yy = y * y
        z = xx + yy
        cols[0, i] = xx
        cols[1, i] = x * y
        cols[2, i] = yy
        cols[3, i] = x
        cols[4, i] = y
        cols[5, i] = x * z
        cols[6, i] = y * z
        cols[7, i] = z
    for j in range(starts.shape[0]):
        a = starts[j]
        m = cnt[j]
        s0 = _segment_sum(cols[0], a, m)
        s1 = _segment_sum(cols[1], a, m)
        s2 = _segment_sum(cols[2], a, m)
        s3 = _segment_sum(cols[3], a, m)
        s4 = _segment_sum(cols[4], a, m)
        A[j, 0, 0] = s0 + ridge[0, 0]
        A[j, 0, 1] = s1 + ridge[0, 1]
        A[j, 0, 2] = s3 + ridge[0, 2]
        A[j, 1, 0] = s1 + ridge[1, 0]
        A[j, 1, 1] = s2 + ridge[1, 1]
        A[j, 1, 2] = s4 + ridge[1, 2]
        A[j, 2, 0] = s3 + ridge[2, 0]
        A[j, 2, 1] = s4 + ridge[2, 1]
        A[j, 2, 2] = float(m) + ridge[2, 2]
        b[j, 0, 0] = -_segment_sum(cols[5], a, m)
        b[j, 1, 0] = -_segment_sum(cols[6], a, m)
        b[j, 2, 0] = -_segment_sum(cols[7], a, m)


@numba.njit(cache=True)
def _round_kernel(sol, q, lab, starts, cnt, cen, sx, sy, ext, res_rect, max_radius, min_radius,
                  center, rad):
    """After the Kåsa solve ``sol`` (k, 3): the circle and residuals of
    :func:`_circle_kernel`, their mean per cluster (``add.reduceat(res, starts) / cnt``), and
    :func:`_build_clusters`' round test, element by element: ``cc = c + cen``; behind:
    ``einsum("ij,ij->i", cc − cen, cen − s) > 0`` (``(0.0 + a0·b0) + a1·b1``); ``chord =
    ext.max(axis=1)`` (NaN if any is; only compared, so the sign of a zero does not matter);
    ``cnt >= 4 & behind & rc <= max_radius & chord >= 1.2·rc & res_c < 0.5·res_rect``; a
    round cluster gets ``cc`` as centre and ``maximum(rc, min_radius)`` as radius."""
    k = sol.shape[0]
    c = np.empty((k, 2))
    r = np.empty(k)
    res = np.empty(q.shape[0])
    _circle_kernel(sol, q, lab, c, r, res)
    for j in range(k):
        m = cnt[j]
        res_c = _segment_sum(res, starts[j], m) / m
        ccx = c[j, 0] + cen[j, 0]
        ccy = c[j, 1] + cen[j, 1]
        behind = ((0.0 + (ccx - cen[j, 0]) * (cen[j, 0] - sx))
                  + (ccy - cen[j, 1]) * (cen[j, 1] - sy)) > 0.0
        chord = ext[j, 0]
        for o in range(1, ext.shape[1]):
            v = ext[j, o]
            if chord != chord:
                break
            if v > chord or v != v:
                chord = v
        rc = r[j]
        if (m >= 4 and behind and rc <= max_radius and chord >= 1.2 * rc
                and res_c < 0.5 * res_rect[j]):
            center[j, 0] = ccx
            center[j, 1] = ccy
            rad[j] = rc if (rc >= min_radius or rc != rc) else min_radius


def _round_clusters(q: np.ndarray, lab: np.ndarray, starts: np.ndarray, cnt: np.ndarray,
                    cen: np.ndarray, s: np.ndarray, ext: np.ndarray, res_rect: np.ndarray,
                    cfg: TrackingConfig, center: np.ndarray, rad: np.ndarray) -> None:
    """The round-obstacle step of :func:`_build_clusters` (an arc fits a circle far better
    than any rectangle's edges, and spans a good part of it): :func:`_kasa_kernel`, the
    LAPACK solve (:func:`_solve`, kept: its bits), :func:`_round_kernel`; ``center`` and
    ``rad`` are changed in place. Other dtypes take :func:`_round_clusters_numpy`."""
    if (q.dtype == _F8 and cen.dtype == _F8 and s.dtype == _F8 and ext.dtype == _F8
            and res_rect.dtype == _F8 and lab.dtype == _I8 and starts.dtype == _I8
            and cnt.dtype == _I8 and q.ndim == 2 and q.shape[1] == 2 and cnt.shape[0]
            and _positive(cnt)):
        k = cnt.shape[0]
        A = np.empty((k, 3, 3))
        b = np.empty((k, 3, 1))
        q = np.ascontiguousarray(q)
        _kasa_kernel(q, starts, cnt, _KASA_RIDGE, A, b)
        sol = np.ascontiguousarray(_solve(A, b)[:, :, 0])
        _round_kernel(sol, q, lab, starts, cnt, np.ascontiguousarray(cen), float(s[0]),
                      float(s[1]), np.ascontiguousarray(ext), np.ascontiguousarray(res_rect),
                      float(cfg.max_cluster_radius_m), float(cfg.min_radius_m), center, rad)
        return
    _round_clusters_numpy(q, lab, starts, cnt, cen, s, ext, res_rect, cfg, center, rad)


def _round_clusters_numpy(q, lab, starts, cnt, cen, s, ext, res_rect, cfg, center, rad):
    """The numpy code :func:`_round_clusters`' kernels stand for (the reference)."""
    cc, rc, res_c = _fit_circles(q, lab, starts, cnt)
    cc = cc + cen
    behind = np.einsum("ij,ij->i", cc - cen, cen - s) > 0.0
    chord = ext.max(axis=1)
    is_round = ((cnt >= 4) & behind & (rc <= cfg.max_cluster_radius_m)
                & (chord >= 1.2 * rc) & (res_c < 0.5 * res_rect))
    if is_round.any():
        center[is_round] = cc[is_round]
        rad[is_round] = np.maximum(rc[is_round], cfg.min_radius_m)


def _build_clusters(pts: np.ndarray, lab: np.ndarray, s: np.ndarray | None,
                    cfg: TrackingConfig, flags: np.ndarray | None = None) -> list[Cluster]:
    """Clusters (centre, size; see :func:`cluster_points`) of points ``pts`` with labels
    ``lab`` (0..L-1); ``flags`` (L,) marks labels whose clusters come out ``split``."""
    if pts.shape[0] == 0:
        return []
    # keep the clusters with enough points, renumbered; sort the points by cluster
    good, idx, lab, cnt, starts, p, cen, q = _sort_clusters(
        np.ascontiguousarray(pts), np.ascontiguousarray(lab, dtype=np.int64),
        0 if flags is None else flags.shape[0], cfg.min_points)
    k = cnt.shape[0]
    if not k:
        return []
    split = flags[good] if flags is not None else np.zeros(k, dtype=bool)

    # extents along 2·_N_ORIENT directions; direction j + _N_ORIENT is j turned by 90°
    proj = q @ _DIRS.T
    hi = np.maximum.reduceat(proj, starts, axis=0)
    lo = np.minimum.reduceat(proj, starts, axis=0)
    # orientation: the rectangle whose edges the points hug best (the "closeness" criterion
    # of search-based L-shape fitting): the smallest sum of each point's distance to the
    # nearer edge; the smallest area would tie an L-shape with the rectangle on its diagonal
    ext, best, res_rect = _orientation(proj, hi, lo, lab, starts, cnt)
    center = np.empty((k, 2))
    u = np.zeros((k, 2))
    rad = np.empty(k)
    l12 = np.empty((k, 2))
    _geometry_kernel(p, lab, starts, cnt, cen, hi, lo, ext, best, _DIRS, s is not None,
                     0.0 if s is None else float(s[0]), 0.0 if s is None else float(s[1]),
                     float(cfg.beam_spacing_rad), float(cfg.center_push_fraction),
                     float(cfg.min_radius_m), center, u, rad, l12)
    if s is not None:
        # a round obstacle: an arc fits a circle far better than any rectangle's edges
        # ... and spans a good part of it (a straight face fits a huge circle as well)
        _round_clusters(q, lab, starts, cnt, cen, s, ext, res_rect, cfg, center, rad)
    heading = _HEADINGS[best].tolist()
    rad_f, cnt_i, start_i = rad.tolist(), cnt.tolist(), starts.tolist()
    split_b = split.tolist()
    rmax = cfg.max_cluster_radius_m
    out = []
    for j in range(k):
        if rad_f[j] > rmax:
            continue
        a = start_i[j]
        out.append(_cluster_of(center[j], cen[j], rad_f[j], cnt_i[j], idx[a:a + cnt_i[j]], u[j],
                               l12[j], heading[j], bool(split_b[j])))
    return out


@numba.njit(cache=True)
def _geometry_kernel(p, lab, starts, cnt, cen, hi, lo, ext, best, dirs, has_s, sx, sy, beam,
                     push, min_radius, center, u, rad, l12):
    """Per cluster j: the rectangle's sides (``l12``), its centre moved behind the visible
    face (``center``), the unit line of sight (``u``, left zero without a sensor) and the
    radius (``rad``) — :func:`_build_clusters`' numpy expressions, element by element, in the
    same order and with numpy's semantics: ``einsum("ij,ij->i")`` of two columns is
    ``(0.0 + a0·b0) + a1·b1`` (no FMA), ``np.maximum(a, b)`` is ``a if a >= b or a != a else b``
    (NaN propagates), ``np.hypot`` is libm's hypot in both, the segment maximum of the squared
    distances (all >= +0) is a loop. The same floats, so the same clusters."""
    k = cnt.shape[0]
    no = dirs.shape[0] // 2
    half_beam = 0.5 * beam
    push_half = push * 0.5
    for j in range(k):
        b1 = best[j]
        b2 = b1 + no
        e1x, e1y = dirs[b1, 0], dirs[b1, 1]
        e2x, e2y = dirs[b2, 0], dirs[b2, 1]
        l1 = ext[j, b1]
        l2 = ext[j, b2]
        l12[j, 0] = l1
        l12[j, 1] = l2
        h1 = 0.5 * (hi[j, b1] + lo[j, b1])
        h2 = 0.5 * (hi[j, b2] + lo[j, b2])
        cx = cen[j, 0] + (h1 * e1x + h2 * e2x)
        cy = cen[j, 1] + (h1 * e1y + h2 * e2y)
        spacing = 0.0
        if has_s:
            lx = cx - sx
            ly = cy - sy
            rng = np.hypot(lx, ly)
            if not (rng >= 1e-9 or rng != rng):
                rng = 1e-9
            u[j, 0] = lx / rng
            u[j, 1] = ly / rng
            lmax = l1 if (l1 >= l2 or l1 != l1) else l2
            length = lmax + beam * rng
            if l2 <= l1:
                nx, ny, lt = e2x, e2y, l2
            else:
                nx, ny, lt = e1x, e1y, l1
            dot = (0.0 + nx * lx) + ny * ly
            sign = 1.0 if dot >= 0.0 else -1.0
            gap = length - lt
            if not (gap >= 0.0 or gap != gap):
                gap = 0.0
            fill = push_half * gap
            sf = sign * fill
            cx = cx + sf * nx
            cy = cy + sf * ny
            spacing = half_beam * rng
        center[j, 0] = cx
        center[j, 1] = cy
        a = starts[j]
        far2 = 0.0
        for i in range(a, a + cnt[j]):
            dx = p[i, 0] - cx
            dy = p[i, 1] - cy
            d2 = (0.0 + dx * dx) + dy * dy
            if i == a or not (far2 >= d2 or far2 != far2):
                far2 = d2
        r = np.sqrt(far2) + spacing
        if not (r >= min_radius or r != r):
            r = min_radius
        rad[j] = r


def _cluster_of(center, centroid, radius, n_points, indices, direction, extent, heading_rad,
                split) -> Cluster:
    """``Cluster(...)`` with these fields, without the frozen dataclass's per-field
    ``object.__setattr__`` (~40 % of the tracker's time in making its snapshots): the same
    object (fields, repr, no ``__eq__``)."""
    c = object.__new__(Cluster)
    c.__dict__.update(center=center, centroid=centroid, radius=radius, n_points=n_points,
                      indices=indices, direction=direction, extent=extent,
                      heading_rad=heading_rad, split=split)
    return c


def _occluded(pos: np.ndarray, rad: np.ndarray, points: np.ndarray, sensor: np.ndarray,
              min_range_m: float = 0.0, fraction: float = 0.5) -> np.ndarray:
    """Per track (centre ``pos`` (n, 2), radius ``rad``): do at least ``fraction`` of the
    returns within its angular width lie nearer to the sensor than its near side?  The
    returns are all of the scan's ``points`` (M, 2) beyond ``min_range_m``, the map's
    included (a mapped obstacle hides a moving one as well)."""
    n = pos.shape[0]
    out = np.zeros(n, dtype=bool)
    if points.shape[0] == 0 or n == 0:
        return out
    rel = points - sensor
    b = np.arctan2(rel[:, 1], rel[:, 0])
    r = np.hypot(rel[:, 0], rel[:, 1])
    ok = r >= min_range_m
    b, r = b[ok], r[ok]
    tp = pos - sensor
    tr = np.hypot(tp[:, 0], tp[:, 1])
    tb = np.arctan2(tp[:, 1], tp[:, 0])
    half = np.arcsin(np.clip(rad / np.maximum(tr, 1e-9), 0.0, 1.0))
    db = np.abs((b[None, :] - tb[:, None] + np.pi) % (2.0 * np.pi) - np.pi)
    inside = db <= half[:, None]
    nearer = inside & (r[None, :] < (tr - rad)[:, None])
    n_in = inside.sum(axis=1)
    return (n_in > 0) & (nearer.sum(axis=1) >= fraction * np.maximum(n_in, 1))


def _edge_occluded(clusters: Sequence[Cluster], all_points: np.ndarray, sensor: np.ndarray,
                   cfg: TrackingConfig, beams: float = 2.0, margin_m: float = 0.05) -> np.ndarray:
    """Per cluster: is there a return within ``beams`` beam spacings outside either end of
    its angular span that is nearer than the cluster (by ``margin_m``)?  Then something in
    front hides part of the obstacle and the centre estimate is biased."""
    out = np.zeros(len(clusters), dtype=bool)
    if not clusters or all_points.shape[0] == 0:
        return out
    rel = all_points - sensor
    r = np.hypot(rel[:, 0], rel[:, 1])
    ok = r >= cfg.min_range_m
    # the bearing of every return (element-wise: the same values for the ones kept); the
    # kernel skips those nearer than min_range_m instead of copying the rest out
    b = np.arctan2(rel[:, 1], rel[:, 0])
    win = beams * cfg.beam_spacing_rad
    k = len(clusters)
    bc, rc, half, reach = np.empty(k), np.empty(k), np.empty(k), np.empty(k)
    for j, c in enumerate(clusters):
        bc[j] = math.atan2(c.direction[1], c.direction[0])
        cp = c.center - sensor
        rc[j] = math.hypot(cp[0], cp[1])
        half[j] = math.asin(min(1.0, c.radius / max(rc[j], 1e-9))) + win
        reach[j] = c.radius + margin_m
    _edge_kernel(b, r, ok, bc, rc, half, reach, win, margin_m, out)
    return out


@numba.njit(cache=True)
def _edge_kernel(b, r, ok, bc, rc, half, reach, win, margin_m, out):
    """The loop of :func:`_edge_occluded` per cluster j (bearing ``bc``, range ``rc``, angular
    half-width + window ``half``, radius + margin ``reach``) over the returns with ``ok``
    set: the cluster's own returns are those within ``half`` of its bearing and ``reach`` of
    its range; ``out[j]``: a return within ``win`` outside their bearing span is nearer than
    the nearest of them by ``margin_m``."""
    n = b.shape[0]
    db = np.empty(n)
    for j in range(bc.shape[0]):
        mine = False
        lo = hi = r_min = 0.0
        for i in range(n):
            if not ok[i]:
                continue
            d = (b[i] - bc[j] + np.pi) % (2.0 * np.pi) - np.pi
            db[i] = d
            if abs(d) <= half[j] and abs(r[i] - rc[j]) <= reach[j]:
                if not mine:
                    mine = True
                    lo = hi = d
                    r_min = r[i]
                else:
                    lo = min(lo, d)
                    hi = max(hi, d)
                    r_min = min(r_min, r[i])
        if not mine:
            continue
        for i in range(n):
            if not ok[i]:
                continue
            d = db[i]
            if ((d < lo and d >= lo - win) or (d > hi and d <= hi + win)) \
                    and r[i] < r_min - margin_m:
                out[j] = True
                break


@numba.njit(cache=True)
def _regroup_kernel(px, py, lab0, cx, cy, rad, margin, min_points):
    """:meth:`ObstacleTracker._regroup` on points (px, py) with labels ``lab0`` and the
    confirmed tracks' predicted centres (cx, cy) and radii: integer work and comparisons on
    the distances numpy computed as ``hypot(p - c) - rad``, element by element (the same
    floats), so the same labels and flags."""
    n = px.shape[0]
    R = cx.shape[0]
    L = 0
    for i in range(n):
        if lab0[i] + 1 > L:
            L = lab0[i] + 1
    d = np.empty((n, R))
    counts = np.zeros((L, R), dtype=np.int64)
    size = np.zeros(L, dtype=np.int64)
    for i in range(n):
        size[lab0[i]] += 1
        for k in range(R):
            v = np.hypot(px[i] - cx[k], py[i] - cy[k])
            v -= rad[k]
            d[i, k] = v
            if v <= margin:
                counts[lab0[i], k] += 1
    lab = lab0.copy()
    # fragments: more than half of the cluster inside one outline, none in another
    owner = np.zeros(L, dtype=np.int64)
    frag = np.zeros(L, dtype=np.bool_)
    n_frag = 0
    for l in range(L):
        n_in = 0
        best = 0
        for k in range(R):
            if counts[l, k] > 0:
                n_in += 1
            if counts[l, k] > counts[l, best]:
                best = k
        owner[l] = best
        if n_in == 1 and 2 * counts[l, best] > size[l] and size[l] >= min_points:
            frag[l] = True
            n_frag += 1
    if n_frag >= 2:
        relabel = np.arange(L)
        first = np.full(R, -1, dtype=np.int64)
        for l in range(L):  # each fragment joins the first fragment of the same owner
            if frag[l]:
                w = owner[l]
                if first[w] < 0:
                    first[w] = l
                relabel[l] = first[w]
        for i in range(n):
            lab[i] = relabel[lab[i]]
    flags = np.zeros(L, dtype=np.bool_)
    nxt = L
    for lj in range(L):
        n_claim = 0
        for k in range(R):
            if counts[lj, k] >= min_points:
                n_claim += 1
        if n_claim < 2:
            continue
        who = np.empty(n_claim, dtype=np.int64)
        q = 0
        for k in range(R):
            if counts[lj, k] >= min_points:
                who[q] = k
                q += 1
        sel = np.nonzero(lab == lj)[0]
        nearest = np.empty(sel.shape[0], dtype=np.int64)
        for a in range(sel.shape[0]):
            bq = 0
            for q in range(1, n_claim):
                if d[sel[a], who[q]] < d[sel[a], who[bq]]:
                    bq = q
            nearest[a] = who[bq]
        for q in range(n_claim):
            w = who[q]
            if q == 0:
                for a in range(sel.shape[0]):
                    if nearest[a] == w:
                        lab[sel[a]] = lj  # keeps its label
            else:
                for a in range(sel.shape[0]):
                    if nearest[a] == w:
                        lab[sel[a]] = nxt
                nxt += 1
        flags[lj] = True
    out = np.ones(nxt, dtype=np.bool_)
    for lj in range(L):  # not out[:L] = flags: numba compiles that slice assignment's
        out[lj] = flags[lj]  # shape-error message (str/repr of tuples), ~8 s on a fresh cache
    return lab, out


_WARM = [False]


@numba.njit(cache=True, error_model="numpy")  # x / 0 is inf or NaN, as in numpy
def _gate_kernel(zc, x, P, r2, gate, big, cost):
    """``cost[i, j]``: the squared Mahalanobis distance of cluster j from track i's predicted
    position where it passes the gate, ``big`` elsewhere (NaN too) — the update's numpy
    expressions element by element, in their order (``nu = zc − x``, ``S = P[:2, :2] + r2·I``,
    ``det = s00·s11 − s01·s01``, ``(s11·nu0² − 2·s01·nu0·nu1 + s00·nu1²) / det``; a square is
    ``v·v``; no FMA), so the same floats."""
    for i in range(x.shape[0]):
        x0 = x[i, 0]
        x1 = x[i, 1]
        p00 = P[i, 0, 0]
        p11 = P[i, 1, 1]
        s01 = P[i, 0, 1]
        for j in range(zc.shape[0]):
            nu0 = zc[j, 0] - x0
            nu1 = zc[j, 1] - x1
            s00 = p00 + r2[j]
            s11 = p11 + r2[j]
            det = s00 * s11 - s01 * s01
            d2 = (s11 * (nu0 * nu0) - 2.0 * s01 * nu0 * nu1 + s00 * (nu1 * nu1)) / det
            cost[i, j] = d2 if d2 <= gate else big


def _gate_costs(zc: np.ndarray, x: np.ndarray, P: np.ndarray, r2: np.ndarray,
                gate: float) -> np.ndarray:
    """(n, m) gated assignment costs (:func:`_gate_kernel`): one call instead of ~14 small
    numpy ones per scan. Arrays of another dtype take the numpy expressions."""
    if zc.dtype == np.float64 and x.dtype == np.float64 and P.dtype == np.float64 \
            and r2.dtype == np.float64:
        cost = np.empty((x.shape[0], zc.shape[0]))
        _gate_kernel(np.ascontiguousarray(zc), np.ascontiguousarray(x), np.ascontiguousarray(P),
                     np.ascontiguousarray(r2), float(gate), _BIG, cost)
        return cost
    return _gate_costs_numpy(zc, x, P, r2, gate)


def _gate_costs_numpy(zc, x, P, r2, gate):
    """The numpy expressions :func:`_gate_kernel` stands for (the reference)."""
    nu = zc[None, :, :] - x[:, None, :2]
    s00 = P[:, 0, 0][:, None] + r2[None, :]
    s11 = P[:, 1, 1][:, None] + r2[None, :]
    s01 = P[:, 0, 1][:, None]
    det = s00 * s11 - s01 * s01
    d2 = (s11 * nu[..., 0] ** 2 - 2.0 * s01 * nu[..., 0] * nu[..., 1]
          + s00 * nu[..., 1] ** 2) / det
    return np.where(d2 <= gate, d2, _BIG)


def _warm_kernels() -> None:
    """Compile (or load from numba's cache) the kernels that run only once tracks are
    confirmed, with the argument types of the tracker's calls, when the first tracker is
    made: not in the guidance tick that first sees a confirmed track."""
    if _WARM[0]:
        return
    z = np.zeros(1)
    _regroup_kernel(z, z, np.zeros(1, dtype=np.int64), z, z, z, 0.1, 1)
    _keep_kernel(np.zeros((1, 2)), 0.0, 0.0, 0.0, True, 0.0, 0.0, 1.0, _NO_NEAR,
                 np.zeros(1, dtype=np.bool_))
    i1 = np.zeros(1, dtype=np.int64)
    _sort_clusters(np.zeros((1, 2)), i1, 0, 1)
    m1 = np.zeros((1, 2 * _N_ORIENT))
    _geometry_kernel(np.zeros((1, 2)), i1, i1, np.ones(1, dtype=np.int64), np.zeros((1, 2)), m1,
                     m1, m1, np.zeros(1, dtype=np.intp), _DIRS, True, 0.0, 0.0, 0.01, 1.0, 0.05,
                     np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)))
    _edge_kernel(z, z, np.ones(1, dtype=np.bool_), z, z, z, z, 0.0, 0.0,
                 np.zeros(1, dtype=np.bool_))
    _circle_kernel(np.zeros((1, 3)), np.zeros((1, 2)), i1, np.zeros((1, 2)), z, z)
    _gate_kernel(np.zeros((1, 2)), np.zeros((1, 4)), np.zeros((1, 4, 4)), z, 1.0, _BIG,
                 np.zeros((1, 1)))
    _orient_kernel(m1, m1, m1, i1, i1, np.ones(1, dtype=np.int64), np.zeros((1, 2 * _N_ORIENT)),
                   np.zeros((_N_ORIENT, 1)), np.zeros(1, dtype=np.intp), z)
    _positive(i1)
    p1 = np.zeros((1, 4, 4))
    _gain_prep(p1, z, np.zeros((1, 2, 2)))
    _innovate(np.zeros((1, 4)), i1, np.zeros((1, 2)), np.zeros((1, 4, 2)))
    _ikh_of(np.zeros((1, 4, 2)), p1.copy())
    _joseph_finish(p1.copy(), i1, p1, z, p1)
    _kasa_kernel(np.zeros((1, 2)), i1, np.ones(1, dtype=np.int64), _KASA_RIDGE,
                 np.zeros((1, 3, 3)), np.zeros((1, 3, 1)))
    _round_kernel(np.zeros((1, 3)), np.zeros((1, 2)), i1, i1, np.ones(1, dtype=np.int64),
                  np.zeros((1, 2)), 0.0, 0.0, m1, z, 1.0, 0.05, np.zeros((1, 2)), z.copy())
    _WARM[0] = True

# ------------------------------------------------------------------------------ tracker
class ObstacleTracker:
    """Constant-velocity Kalman tracks of the obstacles the laser scan shows.

    State is kept in arrays (one row per track) so every step is vectorised over tracks.
    """

    def __init__(self, cfg: TrackingConfig | None = None) -> None:
        _warm_kernels()
        self.cfg = cfg if cfg is not None else TrackingConfig()
        self.gate = chi2_gate(self.cfg.gate_probability)
        self._static = _StaticCache()
        self._window_mask = (1 << self.cfg.confirm_window) - 1
        # hits in the confirmation window per history value (the window is a few bits)
        self._popcount = np.array([bin(h).count("1") for h in range(self._window_mask + 1)],
                                  dtype=np.int64)
        self._fq_dt = math.nan
        self._fq: tuple[np.ndarray, np.ndarray] | None = None
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget every track (ids keep counting up)."""
        self._x = np.zeros((0, 4))
        self._P = np.zeros((0, 4, 4))
        self._id = np.zeros(0, dtype=np.int64)
        self._hits = np.zeros(0, dtype=np.int64)
        self._miss = np.zeros(0, dtype=np.int64)
        self._score = np.zeros(0)
        self._hist = np.zeros(0, dtype=np.int64)
        self._born = np.zeros(0)
        self._seen = np.zeros(0)
        self._rad = np.zeros(0)
        self._conf = np.zeros(0, dtype=bool)
        self._t: float | None = None
        if not hasattr(self, "_next_id"):
            self._next_id = 1
        self.clusters: list[Cluster] = []
        """The clusters of the last update (for the view and for tests)."""
        self.cut = np.zeros(0, dtype=bool)
        """Per cluster of the last update: partly hidden or split (larger measurement noise)."""

    def __len__(self) -> int:
        return int(self._id.shape[0])

    def tracks(self, include_tentative: bool = False) -> list[Track]:
        """Snapshots of the confirmed tracks (and the tentative ones if asked), by id."""
        t = self._t if self._t is not None else 0.0
        conf = self._conf.tolist()
        rows = [i for i in range(len(conf)) if include_tentative or conf[i]]
        if not rows:
            return []
        ids, rad, hits = self._id.tolist(), self._rad.tolist(), self._hits.tolist()
        miss, seen = self._miss.tolist(), self._seen.tolist()
        age = (t - self._born).tolist()
        x = self._x.copy()  # one copy; each track's position and velocity are views of it
        P = self._P.copy()
        return [_track_of(ids[i], t, x[i, :2], x[i, 2:], P[i], rad[i], hits[i], miss[i],
                          age[i], conf[i], seen[i]) for i in rows]

    # ---------------------------------------------------------------- one scan
    def update(self, t: float, points: np.ndarray, sensor_xy: np.ndarray,
               static: OccupancyGrid | None = None,
               blind: tuple[tuple[float, float], ...] = (),
               static_version: int | None = None,
               static_near: np.ndarray | None = None) -> list[Track]:
        """Process one scan taken at time ``t`` [s].

        ``points``: the scan's world-frame returns (M, 2); ``sensor_xy``: the sensor's world
        position (2,); ``static``: the a-priori map (its occupied cells, grown by
        ``static_tolerance_m``, and everything outside it are not obstacles; pass
        ``OccupancyGrid(mask.astype(np.int8) * 100, res, origin)`` for a bool mask).
        ``blind``: the LIDAR's blind sectors in the *world* frame ``(from, to)`` [rad]; a track
        hidden in one is not counted as missed (ch. 6.6.3).  ``static_version``: the map
        owner's change count for ``static`` (:attr:`WorldModel.prior_version`); with it, the
        same grid at the same version reuses the static mask without comparing the map.
        ``static_near``: that mask itself (``static_near_mask(static, static_tolerance_m)``,
        kept by the map owner, :meth:`WorldModel.static_near`); then no cache is consulted.
        Returns the confirmed tracks.
        """
        cfg = self.cfg
        t = float(t)
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        s = np.asarray(sensor_xy, dtype=float).reshape(2)
        dt = 0.0 if self._t is None else max(t - self._t, 0.0)
        self._t = t if self._t is None else max(t, self._t)
        if dt > 0.0 and self._x.shape[0]:
            self._predict(dt)

        if static is None:
            near = None
        elif static_near is not None:
            near = static_near
        else:
            near = self._static.get(static, cfg.static_tolerance_m, static_version)
        keep = _keep_mask(pts, s, static, near, cfg.min_range_m)
        fpts = pts[keep]
        lab = _point_labels(fpts, s, cfg)
        flags = None
        if fpts.shape[0] and self._conf.any():
            lab, flags = self._regroup(fpts, lab)
        clusters = _build_clusters(fpts, lab, s, cfg, flags)
        self.clusters = clusters
        self.cut = np.zeros(len(clusters), dtype=bool)
        m = len(clusters)
        n = self._x.shape[0]
        assigned_rows = np.zeros(0, dtype=np.int64)
        assigned_cols = np.zeros(0, dtype=np.int64)
        if m:
            zc = np.array([c.center for c in clusters])
            crad = np.array([c.radius for c in clusters])
            # a cluster cut off at one side by something nearer has a biased centre: it
            # counts, but with a larger measurement noise
            cut = _edge_occluded(clusters, pts, s, cfg) | np.array([c.split for c in clusters])
            r2 = (cfg.measurement_std_m * np.where(cut, cfg.occluded_noise_factor, 1.0)) ** 2
            self.cut = cut
        if n and m:
            cost = _gate_costs(zc, self._x, self._P, r2, self.gate)
            rows_all, cols_all = [], []
            free_cols = np.ones(m, dtype=bool)
            for stage in (self._conf, ~self._conf):  # confirmed tracks choose first
                rows = np.nonzero(stage)[0]
                cols = np.nonzero(free_cols)[0]
                if rows.size == 0 or cols.size == 0:
                    continue
                sub = cost[rows[:, None], cols]  # = cost[np.ix_(rows, cols)]
                if not (sub < _BIG).any():
                    continue
                ri, ci = linear_sum_assignment(sub)
                ok = sub[ri, ci] < _BIG
                rows_all.append(rows[ri[ok]])
                cols_all.append(cols[ci[ok]])
                free_cols[cols[ci[ok]]] = False
            if rows_all:
                assigned_rows = np.concatenate(rows_all)
                assigned_cols = np.concatenate(cols_all)
            if assigned_rows.size:
                self._correct(assigned_rows, zc[assigned_cols], r2[assigned_cols])
                self._rad[assigned_rows] = np.minimum(
                    np.maximum(self._rad[assigned_rows], crad[assigned_cols]),
                    cfg.max_cluster_radius_m)

        # bookkeeping of hits, misses and the confirmation window
        hit = np.zeros(n, dtype=bool)
        hit[assigned_rows] = True
        self._hist = ((self._hist << 1) | hit.astype(np.int64)) & self._window_mask
        self._hits = self._hits + hit
        self._miss = np.where(hit, 0, self._miss + 1)
        self._seen = np.where(hit, t, self._seen)
        if n:
            # a confirmed track hidden behind something nearer loses only part of a miss
            w = np.ones(n)
            if cfg.occluded_miss_weight < 1.0 and (~hit & self._conf).any():
                occ = _occluded(self._x[:, :2], self._rad, pts, s, cfg.min_range_m)
                occ &= ~hit & self._conf
                w[occ] = cfg.occluded_miss_weight
            if blind:  # hidden by the mount: not seen, not missed either
                # mostly behind a pillar: its centre within the sector widened by the
                # track's angular half-size, at most BLIND_MARGIN_RAD (a large disc close by
                # that is mostly in view and not hit is evidence it has gone: a miss)
                d = self._x[:, :2] - np.asarray(s, dtype=float)[:2]
                rng = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
                half = np.minimum(np.arcsin(np.minimum(1.0, self._rad / rng)), BLIND_MARGIN_RAD)
                bearing = np.arctan2(d[:, 1], d[:, 0])
                hidden = in_sectors(bearing, blind, half) & ~hit
                w[hidden] = 0.0
                self._miss = np.where(hidden, self._miss - 1, self._miss)
            self._score = np.where(hit, 0.0, self._score + w)
            pop = self._popcount[self._hist]
            self._conf = self._conf | (pop >= cfg.confirm_hits)
            speed = np.hypot(self._x[:, 2], self._x[:, 3])
            dead = np.where(self._conf, self._score >= cfg.max_misses - 1e-9,
                            self._miss >= cfg.tentative_max_misses)
            dead |= speed > cfg.max_speed_mps
            if dead.any():
                self._drop(~dead)

        # births from the clusters nobody took
        if m:
            free = np.ones(m, dtype=bool)
            free[assigned_cols] = False
            if free.any() and self._x.shape[0]:
                cc = np.array([clusters[j].center for j in range(m)])
                dd = np.hypot(cc[:, None, 0] - self._x[None, :, 0], cc[:, None, 1] - self._x[None, :, 1])
                free &= ~(dd < self._rad[None, :] + cfg.birth_exclusion_m).any(axis=1)
            for j in np.nonzero(free)[0]:
                if self._x.shape[0] >= cfg.max_tracks:
                    break
                self._birth(t, clusters[j])
        return self.tracks()

    def _regroup(self, pts: np.ndarray, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fix the clustering with what the confirmed tracks predict.

        * Two obstacles close together give one cluster: a cluster with at least
          ``min_points`` points within (radius + ``split_margin_m``) of the predicted
          centres of two or more confirmed tracks is cut up, each point going to the track
          whose predicted outline is nearest.
        * One obstacle with a gap in its returns (dropped beams) gives several: clusters
          of at least ``min_points`` lying mostly inside the predicted outline of one
          confirmed track, and of no other, are joined.

        Returns new labels and a flag per label (True: a piece of a split cluster)."""
        cfg = self.cfg
        rows = np.nonzero(self._conf)[0]
        return _regroup_kernel(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]),
                               np.ascontiguousarray(lab, dtype=np.int64),
                               np.ascontiguousarray(self._x[rows, 0]),
                               np.ascontiguousarray(self._x[rows, 1]),
                               np.ascontiguousarray(self._rad[rows]), float(cfg.split_margin_m),
                               int(cfg.min_points))

    # ---------------------------------------------------------------- Kalman steps
    def _predict(self, dt: float) -> None:
        F, Q = self._transition(dt)
        self._x = self._x @ F.T
        self._P = F @ self._P @ F.T + Q

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """F and Q for a step of ``dt`` (kept while the scans come ``dt`` apart, bit for bit:
        a new dt builds them again)."""
        if dt == self._fq_dt and self._fq is not None:
            return self._fq
        q = self.cfg.accel_psd
        F = np.array([[1.0, 0.0, dt, 0.0], [0.0, 1.0, 0.0, dt],
                      [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
        q3, q2, q1 = q * dt ** 3 / 3.0, q * dt ** 2 / 2.0, q * dt
        Q = np.array([[q3, 0.0, q2, 0.0], [0.0, q3, 0.0, q2],
                      [q2, 0.0, q1, 0.0], [0.0, q2, 0.0, q1]])
        F.flags.writeable = False
        Q.flags.writeable = False
        self._fq_dt, self._fq = dt, (F, Q)
        return F, Q

    def _correct(self, rows: np.ndarray, z: np.ndarray, r2: np.ndarray) -> None:
        """Kalman update of the tracks ``rows`` with position measurements ``z`` (k, 2) of
        variances ``r2`` (k,) per axis. The matrix products and the inverse stay numpy's
        (BLAS and LAPACK: their bits); the element-wise steps around them are the kernels
        :func:`_gain_prep`, :func:`_innovate`, :func:`_ikh_of` and :func:`_joseph_finish`
        (~15 small numpy calls fewer). Other dtypes or layouts take :meth:`_correct_numpy`."""
        x, Pall = self._x, self._P
        if not (x.dtype == _F8 and Pall.dtype == _F8 and z.dtype == _F8 and r2.dtype == _F8
                and rows.dtype == _I8 and x.flags.c_contiguous and Pall.flags.c_contiguous
                and x.ndim == 2 and x.shape[1] == 4 and Pall.shape[1:] == (4, 4)
                and z.ndim == 2 and z.shape[1] == 2 and rows.ndim == 1
                and z.shape[0] == r2.shape[0] == rows.shape[0]):
            self._correct_numpy(rows, z, r2)
            return
        P = Pall[rows]
        k = rows.shape[0]
        S = np.empty((k, 2, 2))
        _gain_prep(P, r2, S)
        K = P[:, :, :2] @ _inv(S)  # (k, 4, 2)
        _innovate(x, rows, np.ascontiguousarray(z), K)
        IKH = np.empty((k, 4, 4))
        _ikh_of(K, IKH)
        # Joseph form: stays symmetric and positive definite
        _joseph_finish(Pall, rows, IKH @ P @ np.transpose(IKH, (0, 2, 1)), r2,
                       K @ np.transpose(K, (0, 2, 1)))

    def _correct_numpy(self, rows: np.ndarray, z: np.ndarray, r2: np.ndarray) -> None:
        """The numpy code of :meth:`_correct` (the reference, and the path for other
        dtypes)."""
        P = self._P[rows]
        r2 = r2[:, None, None]
        S = P[:, :2, :2] + r2 * _EYE2
        Sinv = _inv(S)
        K = P[:, :, :2] @ Sinv  # (k, 4, 2)
        xr = self._x[rows]
        nu = z - xr[:, :2]
        self._x[rows] = xr + np.einsum("kij,kj->ki", K, nu)
        IKH = np.empty((P.shape[0], 4, 4))  # C-ordered identities, as np.repeat made them
        IKH[:] = _EYE4
        IKH[:, :, :2] -= K
        # Joseph form: stays symmetric and positive definite
        Pn = IKH @ P @ np.transpose(IKH, (0, 2, 1)) + r2 * (K @ np.transpose(K, (0, 2, 1)))
        self._P[rows] = 0.5 * (Pn + np.transpose(Pn, (0, 2, 1)))

    def _birth(self, t: float, c: Cluster) -> None:
        cfg = self.cfg
        x = np.array([[c.center[0], c.center[1], 0.0, 0.0]])
        sp, sv = cfg.measurement_std_m ** 2, cfg.init_speed_std_mps ** 2
        P = np.diag([sp, sp, sv, sv])[None]
        self._x = np.vstack([self._x, x])
        self._P = np.concatenate([self._P, P])
        self._id = np.append(self._id, self._next_id)
        self._next_id += 1
        self._hits = np.append(self._hits, 1)
        self._miss = np.append(self._miss, 0)
        self._score = np.append(self._score, 0.0)
        self._hist = np.append(self._hist, 1)
        self._born = np.append(self._born, t)
        self._seen = np.append(self._seen, t)
        self._rad = np.append(self._rad, min(c.radius, cfg.max_cluster_radius_m))
        self._conf = np.append(self._conf, cfg.confirm_hits <= 1)

    def _drop(self, keep: np.ndarray) -> None:
        for name in ("_x", "_P", "_id", "_hits", "_miss", "_score", "_hist", "_born", "_seen", "_rad",
                     "_conf"):
            setattr(self, name, getattr(self, name)[keep])


@numba.njit(cache=True)
def _gain_prep(P, r2, S):
    """``S = P[:, :2, :2] + r2[:, None, None] * _EYE2``, element by element (``r2·0.0`` is
    added off the diagonal too, as numpy does)."""
    for a in range(P.shape[0]):
        v = r2[a]
        S[a, 0, 0] = P[a, 0, 0] + v * 1.0
        S[a, 0, 1] = P[a, 0, 1] + v * 0.0
        S[a, 1, 0] = P[a, 1, 0] + v * 0.0
        S[a, 1, 1] = P[a, 1, 1] + v * 1.0


@numba.njit(cache=True)
def _innovate(x, rows, z, K):
    """``x[rows] = x[rows] + einsum("kij,kj->ki", K, z − x[rows, :2])``: the einsum of two
    terms is ``(0.0 + K0·nu0) + K1·nu1`` (checked against numpy bit for bit); all rows are
    read before any is written, so a repeated row ends as numpy's fancy assignment leaves
    it (the last one)."""
    k = rows.shape[0]
    out = np.empty((k, 4))
    for a in range(k):
        r = rows[a]
        nu0 = z[a, 0] - x[r, 0]
        nu1 = z[a, 1] - x[r, 1]
        for i in range(4):
            out[a, i] = x[r, i] + ((0.0 + K[a, i, 0] * nu0) + K[a, i, 1] * nu1)
    for a in range(k):
        for i in range(4):
            x[rows[a], i] = out[a, i]


@numba.njit(cache=True)
def _ikh_of(K, IKH):
    """``IKH[:] = _EYE4; IKH[:, :, :2] -= K`` (a C-ordered (k, 4, 4), as before)."""
    for a in range(K.shape[0]):
        for i in range(4):
            for j in range(4):
                e = 1.0 if i == j else 0.0
                IKH[a, i, j] = e - K[a, i, j] if j < 2 else e


@numba.njit(cache=True)
def _joseph_finish(Pall, rows, A, r2, KKt):
    """``Pn = A + r2[:, None, None] · KKt``; ``Pall[rows] = 0.5 · (Pn + Pnᵀ)``, element by
    element; rows read-then-written as in :func:`_innovate`."""
    k = rows.shape[0]
    Pn = np.empty((k, 4, 4))
    for a in range(k):
        v = r2[a]
        for i in range(4):
            for j in range(4):
                Pn[a, i, j] = A[a, i, j] + v * KKt[a, i, j]
    for a in range(k):
        r = rows[a]
        for i in range(4):
            for j in range(4):
                Pall[r, i, j] = 0.5 * (Pn[a, i, j] + Pn[a, j, i])


def _track_of(id, t, position, velocity, covariance, radius, hits, misses, age_s, confirmed,
              last_update_t) -> Track:
    """``Track(...)`` with these fields, without the frozen dataclass's per-field
    ``object.__setattr__``: the same object (fields, repr, no ``__eq__``)."""
    tr = object.__new__(Track)
    tr.__dict__.update(id=id, t=t, position=position, velocity=velocity, covariance=covariance,
                       radius=radius, hits=hits, misses=misses, age_s=age_s,
                       confirmed=confirmed, last_update_t=last_update_t)
    return tr


# ------------------------------------------------------------------------------ prediction
def predict_positions(tracks: Sequence[Track], times: np.ndarray,
                      relative: bool = False) -> np.ndarray:
    """Constant-velocity centres (n_tracks, n_times, 2) of ``tracks`` at ``times``.

    ``times`` are absolute times on the tracker's clock (each track is extrapolated from its
    own ``t``); with ``relative=True`` they are offsets from each track's ``t``.
    """
    tt = np.asarray(times, dtype=float).reshape(-1)
    if not tracks:
        return np.zeros((0, tt.shape[0], 2))
    p = np.array([tr.position for tr in tracks], dtype=float)
    v = np.array([tr.velocity for tr in tracks], dtype=float)
    t0 = np.zeros(len(tracks)) if relative else np.array([tr.t for tr in tracks], dtype=float)
    dt = tt[None, :] - t0[:, None]
    return p[:, None, :] + v[:, None, :] * dt[:, :, None]


# ------------------------------------------------------------------------------ AIS
_KNOT = 1852.0 / 3600.0
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def _tangent_plane(lat0: float, lat: np.ndarray, lon: np.ndarray, lon0: float) -> np.ndarray:
    """(x north, y east) [m] of (lat, lon) [deg] in the tangent plane at (lat0, lon0),
    with the WGS-84 meridian and prime-vertical radii at lat0 (good to a few km)."""
    phi = math.radians(lat0)
    w = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
    r_n = _WGS84_A / math.sqrt(w)  # prime vertical
    r_m = _WGS84_A * (1.0 - _WGS84_E2) / w ** 1.5  # meridian
    dlon = (np.asarray(lon) - lon0 + 180.0) % 360.0 - 180.0
    return np.column_stack([np.radians(np.asarray(lat) - lat0) * r_m,
                            np.radians(dlon) * r_n * math.cos(phi)])


def tracks_from_ais(messages: Iterable[str | bytes | tuple[float, str | bytes]],
                    origin_lat_lon: tuple[float, float], t: float = 0.0, *,
                    default_radius_m: float = 10.0, accurate_std_m: float = 5.0,
                    coarse_std_m: float = 30.0, speed_std_mps: float = 0.3,
                    max_range_m: float | None = None) -> list[Track]:
    """Tracks (x north, y east, metres, from ``origin_lat_lon``) from AIS ``!AIVDM`` /
    ``!AIVDO`` sentences, one per MMSI: its latest position report (types 1-3, 18, 19, 27).

    ``messages``: NMEA lines, or (time, line) pairs giving each line's receive time [s]; a
    plain line takes time ``t``.  Multi-sentence messages are joined; lines that do not
    decode are skipped; anything after the checksum (receiver metadata) is ignored.  The
    radius is half the ship's diagonal from a static report (types 5, 19, 24 B) when one was
    seen, else ``default_radius_m``.  Position std: ``accurate_std_m`` with the position
    accuracy flag set (DGPS, < 10 m), ``coarse_std_m`` without.  Reports without a valid
    position are skipped; a missing SOG/COG gives zero velocity with a large variance.
    ``max_range_m`` drops ships farther than that from the origin.  Every AIS track is
    ``confirmed``; ``id`` is the MMSI.

    Needs the optional ``pyais`` package (``pip install pyais``), imported here only.
    """
    try:
        from pyais import NMEAMessage  # noqa: PLC0415 - optional extra, imported lazily
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("tracks_from_ais needs the optional package 'pyais' "
                          "(pip install pyais)") from e
    lat0, lon0 = float(origin_lat_lon[0]), float(origin_lat_lon[1])
    parts: dict[tuple, list] = {}
    reports: dict[int, dict] = {}
    sizes: dict[int, float] = {}
    for item in messages:
        if isinstance(item, tuple):
            ti, line = float(item[0]), item[1]
        else:
            ti, line = float(t), item
        raw = line.encode() if isinstance(line, str) else bytes(line)
        raw = raw.strip()
        star = raw.find(b"*")
        if star < 0 or not raw.startswith((b"!AIVDM", b"!AIVDO")):
            continue
        raw = raw[: star + 3]
        try:
            nm = NMEAMessage(raw)
        except Exception:  # noqa: BLE001 - a malformed line is skipped, not fatal
            continue
        if nm.frag_cnt > 1:
            key = (nm.channel, nm.seq_id)
            buf = parts.setdefault(key, [])
            if nm.frag_num == 1:
                buf.clear()
            buf.append(nm)
            if nm.frag_num != nm.frag_cnt or len(buf) != nm.frag_cnt:
                continue
            try:
                nm = NMEAMessage.assemble_from_iterable(parts.pop(key))
            except Exception:  # noqa: BLE001
                continue
        try:
            msg = nm.decode()
        except Exception:  # noqa: BLE001
            continue
        d = msg.asdict()
        mtype = d.get("msg_type")
        mmsi = d.get("mmsi")
        if mmsi is None:
            continue
        mmsi = int(mmsi)
        if mtype in (5, 19, 24):
            dims = [d.get(k) for k in ("to_bow", "to_stern", "to_port", "to_starboard")]
            if all(isinstance(v, (int, float)) for v in dims):
                length, beam = dims[0] + dims[1], dims[2] + dims[3]
                if length > 0 and beam > 0:
                    sizes[mmsi] = 0.5 * math.hypot(length, beam)
        if mtype not in (1, 2, 3, 18, 19, 27):
            continue
        lat, lon = d.get("lat"), d.get("lon")
        if lat is None or lon is None or not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
            continue
        rep = reports.get(mmsi)
        if rep is None:
            reports[mmsi] = rep = {"first": ti, "n": 0}
        rep.update(t=ti, lat=float(lat), lon=float(lon), sog=d.get("speed"),
                   cog=d.get("course"), acc=bool(d.get("accuracy")))
        rep["n"] += 1
    out = []
    for mmsi, rep in sorted(reports.items()):
        xy = _tangent_plane(lat0, np.array([rep["lat"]]), np.array([rep["lon"]]), lon0)[0]
        if max_range_m is not None and math.hypot(xy[0], xy[1]) > max_range_m:
            continue
        sog, cog = rep["sog"], rep["cog"]
        if (isinstance(sog, (int, float)) and isinstance(cog, (int, float))
                and 0.0 <= sog < 102.2 and 0.0 <= cog < 360.0):
            v = sog * _KNOT
            vel = np.array([v * math.cos(math.radians(cog)), v * math.sin(math.radians(cog))])
            sv = speed_std_mps
        else:
            vel = np.zeros(2)
            sv = 10.0
        sp = accurate_std_m if rep["acc"] else coarse_std_m
        out.append(Track(
            id=mmsi, t=rep["t"], position=xy, velocity=vel,
            covariance=np.diag([sp * sp, sp * sp, sv * sv, sv * sv]),
            radius=float(sizes.get(mmsi, default_radius_m)), hits=int(rep["n"]), misses=0,
            age_s=float(rep["t"] - rep["first"]), confirmed=True, last_update_t=rep["t"]))
    return out
