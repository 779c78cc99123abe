"""Built-in maps.

``mclab``: the NTNU Marine Cybernetics laboratory basin as the thesis' Hector-SLAM maps show
it — a 256 x 256 grid at 0.1 m (ch. 6.6.1) holding a 6.45 m wide stretch of the basin.  The
world frame puts the basin's inner corner at (0, 0): water for 0 <= x <= 24.5 m along the
basin and 0 <= y <= 6.45 m across it, one-cell walls around it (the far end closed off, as
the thesis did with bags taped to the carriage, ch. 7.3), and everything beyond the walls
unexplored (-1), as a SLAM map of the basin would be.  Rasterised at 0.1 m the free water
is 6.4 m wide (the wall cell holding y = 6.45 m counts as wall).

``empty``: the same grid, everything free, no walls — for tests and open-water demos.
"""

from __future__ import annotations

import numpy as np

from console.gnc.grid import FREE, OCCUPIED, UNKNOWN, MapError, OccupancyGrid

MCLAB_SIZE = 256
MCLAB_RES = 0.1
MCLAB_ORIGIN = (-0.5, -9.6)
MCLAB_LENGTH_M = 24.5
MCLAB_WIDTH_M = 6.45


def mclab() -> OccupancyGrid:
    n, res = MCLAB_SIZE, MCLAB_RES
    ox, oy = MCLAB_ORIGIN
    data = np.full((n, n), UNKNOWN, dtype=np.int8)
    # cell index ranges of the water: cells whose centre lies inside [0, L] x [0, W]
    ix0 = int(round((0.0 - ox) / res))
    ix1 = int(np.floor((MCLAB_LENGTH_M - ox) / res))  # first cell past the water
    iy0 = int(round((0.0 - oy) / res))
    iy1 = int(np.floor((MCLAB_WIDTH_M - oy) / res))
    data[ix0:ix1, iy0:iy1] = FREE
    data[ix0 - 1 : ix1 + 1, iy0 - 1] = OCCUPIED
    data[ix0 - 1 : ix1 + 1, iy1] = OCCUPIED
    data[ix0 - 1, iy0 - 1 : iy1 + 1] = OCCUPIED
    data[ix1, iy0 - 1 : iy1 + 1] = OCCUPIED
    return OccupancyGrid(data, res, MCLAB_ORIGIN)


def empty() -> OccupancyGrid:
    return OccupancyGrid(np.zeros((MCLAB_SIZE, MCLAB_SIZE), dtype=np.int8), MCLAB_RES, MCLAB_ORIGIN)


BUILTIN_MAPS = {"mclab": mclab, "empty": empty}


def builtin_map(name: str) -> OccupancyGrid:
    try:
        return BUILTIN_MAPS[name]()
    except KeyError:
        known = ", ".join(sorted(BUILTIN_MAPS))
        raise MapError(f"unknown built-in map {name!r} (known: {known})") from None


def movingai_map(path: str, cell_m: float = 0.5, resolution: float = MCLAB_RES) -> OccupancyGrid:
    """A Moving AI benchmark map (``type octile``; Sturtevant 2012) as a basin: each map
    character becomes a ``cell_m`` square of water ('.', 'G', 'S') or obstacle (anything
    else) on a grid of ``resolution``, drawn as in the file (its first row at the top, the
    world's +y), with one character of obstacle round the edge. Used as a larger cluttered
    world nobody here drew (``usv-console survey --map``)."""
    from pathlib import Path

    if not (cell_m > 0 and np.isfinite(cell_m)):
        raise MapError(f"cell size must be > 0 m, got {cell_m}")
    k = cell_m / resolution
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise MapError(f"cell size {cell_m} m is not a whole multiple of the grid's {resolution} m")
    k = int(round(k))
    p = Path(path)
    try:
        lines = p.read_text(errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"{p}: {e}") from None
    if len(lines) < 4 or lines[0].strip() != "type octile" or lines[3].strip() != "map":
        raise MapError(f"{p}: not a Moving AI map (expected 'type octile', height, width, 'map')")
    try:
        h = int(lines[1].split()[1])
        w = int(lines[2].split()[1])
    except (IndexError, ValueError):
        raise MapError(f"{p}: bad height/width lines") from None
    rows = lines[4:4 + h]
    if not (0 < h <= 4096 and 0 < w <= 4096) or len(rows) != h or any(len(r) < w for r in rows):
        raise MapError(f"{p}: expected {h} rows of {w} characters")
    chars = np.array([list(r[:w]) for r in rows])  # [row, col]
    water = np.isin(chars, list(".GS")).T[:, ::-1]  # [x = col, y = up]
    water = np.pad(water, 1, constant_values=False)
    data = np.where(np.repeat(np.repeat(water, k, axis=0), k, axis=1), FREE, OCCUPIED).astype(np.int8)
    return OccupancyGrid(data, resolution, (-cell_m, -cell_m))
