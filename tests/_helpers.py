"""Small pieces several test modules build the same way (imported as ``_helpers``: pytest
puts this folder on sys.path for the test modules in it)."""

from __future__ import annotations

import socket

from console.gnc.stack import GNCStack
from console.loop import GNCLoop, SimClock
from sim.backend import SimBackend


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def sim_loop(sc, cfg=None, *, seed: int = 0, virtual_source=None):
    """The headless closed loop of ``usv-console run`` on scenario ``sc``, mission set, not
    stepped yet: ``(loop, stack, backend, clock)``."""
    cfg = cfg or sc.config
    clock = SimClock()
    be = SimBackend(sc, cfg, clock, seed=seed)
    stack = GNCStack(cfg, sc.prior_map, virtual_source=virtual_source)
    stack.set_mission(sc.waypoints, 0.0)
    return GNCLoop(stack, be, clock, cfg), stack, be, clock
