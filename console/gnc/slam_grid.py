"""The in-loop SLAM's map on an occupancy grid: what a survey saves (issue 20), and the
simulated survey behind ``[map] survey = true`` scenarios (sim/slam_survey.py)."""

from __future__ import annotations

from typing import Any

import numpy as np

from console.gnc.grid import OccupancyGrid


def on_grid(slam: Any, grid: OccupancyGrid, sure_logodds: float = 2.0) -> OccupancyGrid:
    """The SLAM map's finest level resampled onto ``grid``'s cells: occupied where any SLAM
    cell inside is sure of a hit (log-odds above ``sure_logodds``), free where the sure
    ones are free, unknown elsewhere (also used by ``usv-console survey``). ``slam``: a
    :class:`~console.gnc.slam.HectorSLAM`, or a :class:`~console.gnc.slam_graph.GraphSLAM`,
    whose map is then rebuilt from every scan at its optimised pose (a closed loop corrects
    it)."""
    if hasattr(slam, "global_map"):
        slam = slam.global_map()
    lo = slam.level_logodds(0)
    r0 = float(slam._ress[0])
    res, origin, shape = float(grid.resolution), grid.origin, grid.shape
    nx, ny = shape
    xs = origin[0] + (np.arange(nx) + 0.5) * res
    ys = origin[1] + (np.arange(ny) + 0.5) * res
    out = np.full(shape, -1, dtype=np.int8)
    k = max(1, int(round(res / r0)))
    for dx in range(k):
        for dy in range(k):
            ix = np.floor((xs - res / 2 + (dx + 0.5) * r0 - slam.origin[0]) / r0).astype(np.int64)
            iy = np.floor((ys - res / 2 + (dy + 0.5) * r0 - slam.origin[1]) / r0).astype(np.int64)
            okx = (ix >= 0) & (ix < lo.shape[0])
            oky = (iy >= 0) & (iy < lo.shape[1])
            sub = np.zeros((nx, ny), dtype=np.float32)
            sub[np.ix_(okx, oky)] = lo[np.ix_(ix[okx], iy[oky])]
            out[sub > sure_logodds] = 100
            out[(sub < -sure_logodds) & (out < 0)] = 0
    return OccupancyGrid(out, res, origin)
