"""One run's assembly: scenario + config + clock + backend → GNC stack + loop (issue 16 item 2).

Every way of running the stack builds it here, so they cannot drift apart: the headless
runner (``usv-console run``, :mod:`console.apps.runner`), the hardware run
(:mod:`console.apps.hardware_run`), the console (:class:`console.live.runtime.ConsoleRuntime`),
re-simulation of a recording (:func:`console.recording.replay.resimulate`) and the tests.

What a session does *not* decide: which backend (simulator, devices, a log) and which clock
(simulated or wall time) — the caller hands those in; :meth:`Session.simulated` is the
simulator's case. After the build, the loop publishes one immutable
:class:`console.gnc.stack.Snapshot` per tick (``session.loop.snapshot``): that is what the
runtime, the recorder and the runners read.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from console.clocks import Clock, SimClock, WallClock
from console.config import Config
from console.gnc.stack import GNCStack
from console.runtime.loop import Backend, GNCLoop

BackendFactory = Callable[[Any, Config, Clock], Backend]
"""``(scenario, config, clock) -> backend``: how a session makes its backend when it is not
handed one."""


@dataclass(frozen=True)
class Session:
    """The parts of one run, built together by :meth:`build`."""

    scenario: Any
    """The :class:`console.missions.scenario.Scenario` (map, mission, obstacles, time limit)."""
    config: Config
    clock: Clock
    backend: Backend
    stack: GNCStack
    loop: GNCLoop

    @classmethod
    def build(cls, scenario: Any, *, backend: Backend | BackendFactory, clock: Clock,
              config: Config | None = None,
              virtual_source: Callable[[Any, float], np.ndarray | None] | None = None,
              mission: bool = True, route: Any = None,
              slam_submit: Callable[..., Any] | None = None) -> "Session":
        """Stack on the scenario's a-priori map, loop over ``backend`` on ``clock``.

        ``backend`` is a backend or a :data:`BackendFactory`; ``config`` defaults to the
        scenario's; ``virtual_source`` gives the stack the operator's virtual obstacles;
        ``mission`` sets the scenario's waypoints at t = 0 (``route``: the path to start
        with instead of planning one, as a recording's first path); ``mission=False`` leaves
        the stack idle for the caller to set one later. ``slam_submit``: an executor's
        ``submit`` for the pose graph's optimisation (``navigation.slam = "graph"``; None =
        in the loop's own SLAM step, deterministic).
        """
        cfg = config if config is not None else scenario.config
        be = backend if hasattr(backend, "read") else backend(scenario, cfg, clock)
        stack = GNCStack(cfg, scenario.prior_map, virtual_source=virtual_source)
        stack.slam_submit = slam_submit
        if mission:
            stack.set_mission(scenario.waypoints, 0.0, route=route,
                              items=getattr(scenario, "items", None))
        loop = GNCLoop(stack, be, clock, cfg)
        zones = getattr(scenario, "zones", ())
        if zones:  # the scenario's [[zones]] (docs/zones.md)
            stack.set_zones(zones)
        loop.safety.zone_source = lambda: stack.zones  # the safety layer checks the same zones
        return cls(scenario=scenario, config=cfg, clock=clock, backend=be, stack=stack, loop=loop)

    @classmethod
    def simulated(cls, scenario: Any, *, seed: int = 0, config: Config | None = None,
                  realtime: bool = False,
                  virtual_source: Callable[[Any, float], np.ndarray | None] | None = None,
                  mission: bool = True) -> "Session":
        """The simulator's session: :class:`sim.backend.SimBackend` with ``seed`` on a
        simulated clock (``realtime``: on the wall clock)."""
        from sim.backend import SimBackend

        def make(sc: Any, cfg: Config, clock: Clock) -> Backend:
            return SimBackend(sc, cfg, clock, seed=seed)

        clock: Clock = WallClock() if realtime else SimClock()
        return cls.build(scenario, backend=make, clock=clock, config=config,
                         virtual_source=virtual_source, mission=mission)


_WARM: set = set()


def warm_up(scenario: Any, config: Config | None = None, *, seconds: float = 1.0) -> float:
    """Run a throwaway simulated session of ``scenario`` for ``seconds`` of simulated time,
    once per process and configuration, so that numba compiles (or loads from its cache) the
    planner, the DW, the map processing and the tracker with the argument types of this run
    *before* a real-time loop starts: on a fresh install the first tick otherwise took 0.58 s
    and tripped the loop watchdog (issue 17 item 14). Returns the seconds it took (0 when
    this process was warm already)."""
    import time

    cfg = config if config is not None else scenario.config
    key = (cfg.dw, cfg.planner, cfg.navigation, cfg.vessel.hull_radius_m,
           len(getattr(scenario, "moving_obstacles", ())) > 0)
    if key in _WARM:
        return 0.0
    t0 = time.perf_counter()
    from console.gnc import planner

    # the re-planner's weighted A* is its own kernel: a run's first re-plan (a STOP resumed,
    # an obstacle sensed) must not compile it inside the loop, holding the GIL for a second
    planner.warmup(cfg.planner.neighbours)
    s = Session.simulated(scenario, config=cfg)
    n = max(2 * s.loop.guidance_every + 1, int(seconds * cfg.loop.control_hz))
    for _ in range(n):
        s.loop.step()
    _WARM.add(key)
    return time.perf_counter() - t0


__all__ = ["BackendFactory", "Session", "warm_up"]
