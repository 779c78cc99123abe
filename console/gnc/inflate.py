"""Global inflation of the occupancy grid (thesis ch. 6.6.2, DESIGN.md §4 "Map processing").

The planner treats the vessel as a point, so obstacles are grown by the hull radius plus a
margin first.  Distances are between cell centres, in cells for :func:`inflate` and in metres
for :func:`distance_field`; both use scipy's exact Euclidean distance transform, so the cost
does not depend on the radius.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

__all__ = ["inflate", "distance_field"]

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


def inflate(occupied: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells whose centre lies within ``radius_cells`` (Euclidean, in cells) of the centre of an
    occupied cell, occupied cells included.  Returns a new bool array; radius 0 gives a copy."""
    mask = _as_mask(occupied)
    r = float(radius_cells)
    if not math.isfinite(r) or r < 0:
        raise ValueError(f"inflation radius must be finite and >= 0 cells, got {radius_cells!r}")
    if r == 0 or mask.size == 0 or not mask.any():
        return mask.copy()
    return _edt(mask) <= r + _EPS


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
