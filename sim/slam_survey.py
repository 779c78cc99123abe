"""The a-priori map of the thesis' set-up: the map of an earlier SLAM run (ch. 5.1.4, 6.6.2).

In the MC-lab the known map came from a first hector_mapping run through the basin; the
mission runs then redeployed SLAM on it. :func:`survey_map` does that first run in the
simulator: the vessel's LIDAR (with its noise) is carried along a survey path through the
scenario's *true* world (static walls only — the survey is done before the obstacles are
put in), the in-loop SLAM builds a map from the scans, helped by the motion-capture pose
as its motion guess (as in the lab, where the mapping run was flown with Qualisys), and the
map is resampled onto the scenario's grid: occupied where SLAM is sure of a hit, free
where it is sure of free water, unknown elsewhere.

Scenario files ask for it with ``[map] slam_survey = true`` (docs/scenarios.md).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from console.config import Config, LidarConfig, SlamConfig
from console.gnc.grid import OccupancyGrid
from console.gnc.slam import HectorSLAM
from console.gnc.slam_grid import on_grid
from sim.lidar import Lidar

SURVEY_STEP_M = 0.05
"""Distance between survey scans [m] (the vessel at 0.2 m/s with a 4 Hz effective rate)."""


def survey_path(grid: OccupancyGrid, margin_m: float = 1.0, lanes: int = 2) -> np.ndarray:
    """Waypoints of a lawn-mower survey through the free part of ``grid``: ``lanes`` lanes
    along its long axis, ``margin_m`` inside the water's bounding box."""
    free = grid.data == 0
    if not free.any():
        raise ValueError("survey: the map has no free cell")
    ii, jj = np.nonzero(free)
    lo = grid.cell_to_world(np.array([ii.min(), jj.min()])) + margin_m
    hi = grid.cell_to_world(np.array([ii.max(), jj.max()])) - margin_m
    along_x = (hi[0] - lo[0]) >= (hi[1] - lo[1])
    pts = []
    for k in range(lanes):
        f = (k + 0.5) / lanes
        if along_x:
            y = lo[1] + f * (hi[1] - lo[1])
            a, b = (lo[0], hi[0]) if k % 2 == 0 else (hi[0], lo[0])
            pts += [(a, y), (b, y)]
        else:
            x = lo[0] + f * (hi[0] - lo[0])
            a, b = (lo[1], hi[1]) if k % 2 == 0 else (hi[1], lo[1])
            pts += [(x, a), (x, b)]
    return np.array(pts)


def _densify(wps: np.ndarray, step: float) -> np.ndarray:
    out = [wps[0]]
    for a, b in zip(wps[:-1], wps[1:]):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / step)))
        out += [a + (b - a) * (k / n) for k in range(1, n + 1)]
    return np.array(out)


def survey_map(truth: OccupancyGrid, config: Config | None = None, seed: int = 0,
               lanes: int = 2) -> OccupancyGrid:
    """The map of a simulated SLAM survey of ``truth``, on ``truth``'s grid (cached)."""
    cfg = config or Config()
    return _survey(truth.data.tobytes(), truth.shape, float(truth.resolution),
                   tuple(truth.origin), cfg.lidar, cfg.slam, int(seed), int(lanes))


@lru_cache(maxsize=8)
def _survey(data: bytes, shape: tuple[int, int], res: float, origin: tuple[float, float],
            lidar_cfg: LidarConfig, slam_cfg: SlamConfig, seed: int, lanes: int) -> OccupancyGrid:
    truth = OccupancyGrid(np.frombuffer(data, dtype=np.int8).reshape(shape).copy(), res, origin)
    rng = np.random.default_rng(seed)
    lidar = Lidar(lidar_cfg, truth)
    path = _densify(survey_path(truth, lanes=lanes), SURVEY_STEP_M)
    heading = 0.0
    pose0 = np.array([path[0, 0], path[0, 1], heading])
    slam = HectorSLAM(slam_cfg, initial_pose=pose0)
    for k, p in enumerate(path):
        pose = np.array([p[0], p[1], heading])
        scan = lidar.read(pose, 0.0, rng)
        # the motion-capture pose (mm noise) as the match's motion guess
        guess = pose + np.array([rng.normal(0, 0.001), rng.normal(0, 0.001), rng.normal(0, 0.002)])
        slam.update(scan.angles(), scan.ranges, k * 0.25, guess=guess)
    return on_grid(slam, OccupancyGrid(np.full(shape, -1, np.int8), res, origin))
