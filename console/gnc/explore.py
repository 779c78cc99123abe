"""Frontier exploration for the map-generation phase (thesis App. C; issue 20 item 3).

The thesis starts from a map made beforehand: a first run through the basin with SLAM while
the boat is driven around. :func:`frontiers` and :func:`choose_frontier` let the vessel make
that run by itself (Yamauchi 1997): a *frontier* is known water next to unknown cells;
the vessel goes to the nearest reachable one (by the distance through known, navigable
water), looks, and repeats until no reachable frontier is left.

Pure functions on boolean grids (``[ix, iy]`` like :class:`console.gnc.grid.OccupancyGrid`):

* ``free``      — cells known to be water (a-priori free, or seen free by the LIDAR);
* ``unknown``   — cells neither known free nor occupied;
* ``navigable`` — cells the planner may use (not inside the inflated obstacles).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

FOUR = ndimage.generate_binary_structure(2, 1)
EIGHT = ndimage.generate_binary_structure(2, 2)


@dataclass(frozen=True)
class Frontier:
    """One connected stretch of frontier cells."""

    cells: np.ndarray
    """(n, 2) int cell indices [ix, iy]."""
    target: tuple[int, int]
    """The navigable cell the vessel is sent to: the cluster's cell nearest its centroid."""
    size: int

    @property
    def n(self) -> int:
        return int(self.size)


def frontier_mask(free: np.ndarray, unknown: np.ndarray, navigable: np.ndarray,
                  speckle_cells: int = 1, occupied: np.ndarray | None = None,
                  enclosed_ratio: float = 2.0, enclosed_max_cells: int = 2500) -> np.ndarray:
    """Navigable known-free cells with an unknown 4-neighbour.

    Between the beams of a scan, far from the sensor, single cells stay unknown inside water
    that is plainly seen; they are not frontiers. ``speckle_cells``: unknown patches that an
    opening with a square of this half-width removes are ignored (0 = keep every cell).

    ``occupied`` given: an unknown patch of at most ``enclosed_max_cells`` cells whose rim
    touches occupied cells more than ``enclosed_ratio`` times as often as known water is
    the inside of an obstacle seen through a gap between two hits, not unexplored water — no frontier (without this the
    vessel of a Moving AI arena survey kept driving to the corners of the blocks)."""
    free = np.asarray(free, bool)
    unknown = np.asarray(unknown, bool)
    navigable = np.asarray(navigable, bool)
    if not (free.shape == unknown.shape == navigable.shape) or free.ndim != 2:
        raise ValueError(f"frontier_mask: shapes differ or are not 2-D: {free.shape}, "
                         f"{unknown.shape}, {navigable.shape}")
    unk = unknown
    if speckle_cells > 0:
        st = np.ones((2 * speckle_cells + 1,) * 2, bool)
        unk = ndimage.binary_opening(unknown, structure=st)
    if occupied is not None and unk.any():
        occ = np.asarray(occupied, bool)
        lab, n = ndimage.label(unk, structure=FOUR)
        rim_free = ndimage.binary_dilation(free, structure=FOUR) & unk
        rim_occ = ndimage.binary_dilation(occ, structure=FOUR) & unk
        nf = np.bincount(lab[rim_free], minlength=n + 1)
        no = np.bincount(lab[rim_occ], minlength=n + 1)
        area = np.bincount(lab.ravel(), minlength=n + 1)
        enclosed = (no > enclosed_ratio * nf) & (area <= enclosed_max_cells)
        enclosed[0] = False
        unk = unk & ~enclosed[lab]
    near_unknown = ndimage.binary_dilation(unk, structure=FOUR)
    return free & navigable & near_unknown & ~unk


def frontiers(free: np.ndarray, unknown: np.ndarray, navigable: np.ndarray | None = None,
              min_cells: int = 5, speckle_cells: int = 1,
              occupied: np.ndarray | None = None) -> list[Frontier]:
    """The frontier clusters (8-connected) of at least ``min_cells`` cells, largest first
    (:func:`frontier_mask` for the other arguments; ``navigable`` None = every cell: the
    choice then looks for a view point, see :func:`choose_frontier`)."""
    if navigable is None:
        navigable = np.ones(np.shape(free), bool)
    mask = frontier_mask(free, unknown, navigable, speckle_cells, occupied)
    lab, n = ndimage.label(mask, structure=EIGHT)
    if n == 0:
        return []
    out: list[Frontier] = []
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    objs = ndimage.find_objects(lab)
    for k in range(1, n + 1):
        if sizes[k] < min_cells:
            continue
        sl = objs[k - 1]
        ii, jj = np.nonzero(lab[sl] == k)
        ii = ii + sl[0].start
        jj = jj + sl[1].start
        c = np.array([ii.mean(), jj.mean()])
        m = int(np.argmin((ii - c[0]) ** 2 + (jj - c[1]) ** 2))
        out.append(Frontier(cells=np.stack([ii, jj], axis=1), target=(int(ii[m]), int(jj[m])),
                            size=int(sizes[k])))
    out.sort(key=lambda f: -f.size)
    return out


@numba.njit(cache=True)
def _geodesic(nav, si, sj, out):
    """Dijkstra over 8-connected navigable cells (cost 1 or √2 per step) from (si, sj)."""
    nx, ny = nav.shape
    out[:, :] = np.inf
    out[si, sj] = 0.0
    # a binary heap of (cost, flat index)
    cap = 16
    hc = np.empty(cap, np.float64)
    hi = np.empty(cap, np.int64)
    size = 0
    hc[0] = 0.0
    hi[0] = si * ny + sj
    size = 1
    di = (-1, -1, -1, 0, 0, 1, 1, 1)
    dj = (-1, 0, 1, -1, 1, -1, 0, 1)
    while size > 0:
        c = hc[0]
        idx = hi[0]
        size -= 1
        # sift down the last element from the root
        lc = hc[size]
        li = hi[size]
        pos = 0
        while True:
            ch = 2 * pos + 1
            if ch >= size:
                break
            if ch + 1 < size and hc[ch + 1] < hc[ch]:
                ch += 1
            if hc[ch] < lc:
                hc[pos] = hc[ch]
                hi[pos] = hi[ch]
                pos = ch
            else:
                break
        if size > 0:
            hc[pos] = lc
            hi[pos] = li
        i = idx // ny
        j = idx - i * ny
        if c > out[i, j]:
            continue
        for k in range(8):
            a = i + di[k]
            b = j + dj[k]
            if a < 0 or a >= nx or b < 0 or b >= ny or not nav[a, b]:
                continue
            if di[k] != 0 and dj[k] != 0 and not (nav[i + di[k], j] and nav[i, j + dj[k]]):
                continue  # no corner cutting
            nc = c + (1.4142135623730951 if di[k] != 0 and dj[k] != 0 else 1.0)
            if nc < out[a, b]:
                out[a, b] = nc
                if size == cap:
                    cap *= 2
                    hc2 = np.empty(cap, np.float64)
                    hi2 = np.empty(cap, np.int64)
                    hc2[:size] = hc[:size]
                    hi2[:size] = hi[:size]
                    hc = hc2
                    hi = hi2
                # sift up
                pos = size
                size += 1
                while pos > 0:
                    par = (pos - 1) // 2
                    if hc[par] <= nc:
                        break
                    hc[pos] = hc[par]
                    hi[pos] = hi[par]
                    pos = par
                hc[pos] = nc
                hi[pos] = a * ny + b


def geodesic_distance(navigable: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Distance in cells from ``start`` through navigable cells (inf where unreachable).

    The start cell itself counts as navigable (the vessel may sit inside an inflation)."""
    nav = np.ascontiguousarray(navigable, dtype=np.bool_).copy()
    i, j = int(start[0]), int(start[1])
    if not (0 <= i < nav.shape[0] and 0 <= j < nav.shape[1]):
        raise ValueError(f"geodesic_distance: start {start} outside the grid {nav.shape}")
    nav[i, j] = True
    out = np.empty(nav.shape, np.float64)
    _geodesic(nav, i, j, out)
    return out


def _view_point(f: Frontier, dist: np.ndarray, min_dist_cells: float,
                view_cells: float) -> tuple[int, int] | None:
    """A reachable cell within ``view_cells`` of the cluster — the one nearest its centroid —
    for a frontier the vessel cannot reach itself (a corner inside the walls' inflation)."""
    r = int(np.ceil(view_cells))
    lo = np.maximum(f.cells.min(axis=0) - r, 0)
    hi = np.minimum(f.cells.max(axis=0) + r + 1, dist.shape)
    sub = dist[lo[0]:hi[0], lo[1]:hi[1]]
    near = np.zeros(sub.shape, bool)
    near[f.cells[:, 0] - lo[0], f.cells[:, 1] - lo[1]] = True
    d_to = ndimage.distance_transform_edt(~near)
    ok = np.isfinite(sub) & (sub >= min_dist_cells) & (d_to <= view_cells)
    if not ok.any():
        return None
    c = f.cells.mean(axis=0) - lo
    ii, jj = np.nonzero(ok)
    k = int(np.argmin((ii - c[0]) ** 2 + (jj - c[1]) ** 2))
    return int(ii[k] + lo[0]), int(jj[k] + lo[1])


def choose_frontier(fronts: list[Frontier], dist: np.ndarray, *, min_dist_cells: float = 0.0,
                    size_weight: float = 0.0,
                    exclude: set[tuple[int, int]] | None = None,
                    exclude_radius_cells: float = 5.0,
                    view_cells: float = 0.0,
                    gain_offset_cells: float = 0.0) -> Frontier | None:
    """The frontier to go to: the least ``distance − size_weight·size`` among those whose
    target is reachable (finite ``dist``), at least ``min_dist_cells`` away, and not within
    ``exclude_radius_cells`` of an excluded (given-up) target. A cluster with no reachable
    cell is looked at from a reachable cell within ``view_cells`` of it (0: skipped).
    ``gain_offset_cells`` > 0: instead the greatest ``size / (distance + gain_offset_cells)``
    — more frontier per cell travelled, so a large unexplored stretch further away wins over a
    small gap next to the vessel (an information-gain rule, Gonzalez-Banos & Latombe 2002).
    None when none is left."""
    best, best_cost = None, np.inf
    ex = np.array(sorted(exclude), float).reshape(-1, 2) if exclude else np.zeros((0, 2))
    for f in fronts:
        # the cluster's nearest reachable cell stands for it when the centroid cell is not
        d_cells = dist[f.cells[:, 0], f.cells[:, 1]]
        ok = np.isfinite(d_cells) & (d_cells >= min_dist_cells)
        t = f.target
        if not ok.any():
            v = _view_point(f, dist, min_dist_cells, view_cells) if view_cells > 0 else None
            if v is None:
                continue
            t = v
        elif not (np.isfinite(dist[t]) and dist[t] >= min_dist_cells):
            k = int(np.argmin(np.where(ok, d_cells, np.inf)))
            t = (int(f.cells[k, 0]), int(f.cells[k, 1]))
        if len(ex) and np.min(np.hypot(ex[:, 0] - t[0], ex[:, 1] - t[1])) <= exclude_radius_cells:
            continue
        if gain_offset_cells > 0.0:
            cost = -f.size / (float(dist[t]) + gain_offset_cells)
        else:
            cost = float(dist[t]) - size_weight * f.size
        if cost < best_cost:
            best, best_cost = Frontier(f.cells, t, f.size), cost
    return best


def warmup() -> None:
    """Compile the geodesic kernel (cached on disk by numba)."""
    geodesic_distance(np.ones((3, 3), bool), (0, 0))


__all__ = ["Frontier", "choose_frontier", "frontier_mask", "frontiers", "geodesic_distance",
           "warmup"]
