"""Global inflation of the occupancy grid (thesis ch. 6.6.2, DESIGN.md §4 "Map processing").

The planner treats the vessel as a point, so obstacles are grown by the hull radius plus a
margin first.  Distances are between cell centres, in cells for :func:`inflate` and in metres
for :func:`distance_field`; both use scipy's exact Euclidean distance transform, so the cost
does not depend on the radius.  A sparse mask (the sensed obstacles in the DW's window, a
few hundred cells) is inflated by stamping the disc of radius ``radius_cells`` around each
occupied cell instead: the same cells exactly (the disc is the set of offsets whose
``sqrt(di² + dj²)`` passes the same comparison as the transform's distances), without the
transform's passes over the whole array.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numba
import numpy as np
from scipy import ndimage

__all__ = ["inflate", "inflate_into", "distance_field"]

_EPS = 1e-9
"""Slack for the radius comparison: the transform returns sqrt(integer), so a cell at exactly
the radius (e.g. sqrt(2) for radius sqrt(2)) must not fall out through rounding."""


def _as_mask(occupied) -> np.ndarray:
    m = np.asarray(occupied)
    if m.ndim != 2:
        raise ValueError(f"occupied must be a 2-D array, got shape {m.shape}")
    return m.astype(bool, copy=False)


def _edt(mask: np.ndarray, sampling: float = 1.0) -> np.ndarray:
    """Distance from every cell centre to the nearest True cell centre (0 on True cells)."""
    # distance_transform_edt measures to the nearest zero element, so feed it ~mask.
    return ndimage.distance_transform_edt(~mask, sampling=sampling)


@lru_cache(maxsize=64)
def _disc_rows(r: float) -> tuple[np.ndarray, int]:
    """Half-widths (2R + 1,) of the disc's rows di = -R..R, R = floor(r + eps): the largest
    dj >= 0 with sqrt(di² + dj²) <= r + eps, computed as the transform computes its distances
    (float64 sqrt of the integer sum, the same comparison), and the disc's cell count.
    Every row has dj = 0 (|di| <= R <= r + eps)."""
    R = int(math.floor(r + _EPS))
    d = np.arange(-R, R + 1)
    ok = np.sqrt((d[:, None] * d[:, None] + d[None, :] * d[None, :]).astype(np.float64)) <= r + _EPS
    half = ((ok.sum(axis=1) - 1) // 2).astype(np.int64)  # each row's run: symmetric, contiguous
    half.flags.writeable = False
    return half, int(ok.sum())


@numba.njit(cache=True)
def _stamp_runs(mask, half, out):
    """Stamp the disc rows ``half`` around every True cell of ``mask`` into ``out``, by runs:
    for a run of True cells ``j_a..j_b`` of a mask row, the union
    of the discs' row intervals ``[j − h, j + h]`` over the run is the one interval
    ``[j_a − h, j_b + h]`` (they overlap: consecutive centres, h >= 0), so each disc row is
    written once per run instead of once per cell — the same cells. ``out`` may be a view
    (a window of a larger array): cells are only ever set to True."""
    nx, ny = mask.shape
    R = half.shape[0] // 2
    for i in range(nx):
        j = 0
        while j < ny:
            if not mask[i, j]:
                j += 1
                continue
            ja = j
            while j + 1 < ny and mask[i, j + 1]:
                j += 1
            jb = j
            for k in range(half.shape[0]):
                ii = i + k - R
                if ii < 0 or ii >= nx:
                    continue
                h = half[k]
                j0 = ja - h if ja - h > 0 else 0
                j1 = jb + h + 1 if jb + h + 1 < ny else ny
                for jj in range(j0, j1):
                    out[ii, jj] = True
            j += 1


_STAMP_FACTOR = 16
"""Stamp when occupied cells × (2R + 1)² <= this × all cells, else the transform (a stamped
cell costs ~1 ns, the transform ~50 ns per cell of the array)."""
_STAMP_MAX_R = 256
"""Larger radii [cells] always take the transform (the disc's table would be large)."""


def inflate(occupied: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells whose centre lies within ``radius_cells`` (Euclidean, in cells) of the centre of an
    occupied cell, occupied cells included.  Returns a new bool array; radius 0 gives a copy."""
    mask = _as_mask(occupied)
    r = float(radius_cells)
    if not math.isfinite(r) or r < 0:
        raise ValueError(f"inflation radius must be finite and >= 0 cells, got {radius_cells!r}")
    if r == 0 or mask.size == 0:
        return mask.copy()
    n = int(np.count_nonzero(mask))
    if not n:
        return mask.copy()
    R = math.floor(r + _EPS)
    if R <= _STAMP_MAX_R and (2 * R + 1) ** 2 * n <= _STAMP_FACTOR * mask.size:
        half, _ = _disc_rows(r)
        out = np.zeros(mask.shape, dtype=bool)
        _stamp_runs(np.ascontiguousarray(mask), half, out)
        return out
    return _edt(mask) <= r + _EPS


def inflate_into(occupied: np.ndarray, radius_cells: float, out: np.ndarray) -> None:
    """``out |= inflate(occupied, radius_cells)`` (``out`` a bool array of the mask's shape,
    e.g. a window of a map-sized buffer): a sparse mask is stamped straight into ``out``,
    without inflate's new array and the or over the window."""
    mask = _as_mask(occupied)
    r = float(radius_cells)
    if not math.isfinite(r) or r < 0:
        raise ValueError(f"inflation radius must be finite and >= 0 cells, got {radius_cells!r}")
    if out.shape != mask.shape or out.dtype != np.bool_:
        raise ValueError(f"out must be a bool array of shape {mask.shape}")
    if r == 0 or mask.size == 0:
        out |= mask
        return
    n = int(np.count_nonzero(mask))
    if not n:
        return
    R = math.floor(r + _EPS)
    if R <= _STAMP_MAX_R and (2 * R + 1) ** 2 * n <= _STAMP_FACTOR * mask.size:
        half, _ = _disc_rows(r)
        _stamp_runs(np.ascontiguousarray(mask), half, out)
        return
    out |= _edt(mask) <= r + _EPS


def distance_field(occupied: np.ndarray, resolution: float) -> np.ndarray:
    """Distance [m] from every cell centre to the nearest occupied cell centre: 0 on occupied
    cells, ``inf`` everywhere when no cell is occupied.  ``resolution`` is the cell edge [m]."""
    mask = _as_mask(occupied)
    res = float(resolution)
    if not math.isfinite(res) or res <= 0:
        raise ValueError(f"resolution must be finite and > 0 m, got {resolution!r}")
    if mask.size == 0 or not mask.any():
        return np.full(mask.shape, np.inf)
    return _edt(mask, sampling=res)
