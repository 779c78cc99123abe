"""Missions and the world they run in, shared by the simulator, the hardware run and the
console: scenario files (map, start, waypoints, obstacles, time limit, sensor faults), the
obstacle model (static, moving, virtual) and the built-in maps.

* :mod:`.scenario` — :class:`~console.missions.scenario.Scenario` and its TOML format
* :mod:`.obstacles` — :class:`~console.missions.obstacles.Obstacle`, ``ObstacleWorld``
* :mod:`.maps` — the built-in occupancy grids (the MC-lab basin, …)

The built-in scenario *files* stay in ``sim/scenarios/`` (data for the simulator's runs).
"""
