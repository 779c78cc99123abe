"""The Dynamic Window's fallback when no candidate is admissible (issue 23 item 1): never
"brake and wait" while a tracked obstacle closes in.

On unseen traffic the stack braked 2-4 s before each of 4 collisions: a faster vessel
overtaking from astern, or converging from two sides, ran into the stopped Saucer. The
fallback takes the reachable candidate that keeps the most predicted clearance over the
horizon (sideways and astern included), if that beats braking, and says so in the events.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from console.apps.runner import run_scenario
from console.config import Config, DWConfig
from console.gnc.dwa import DynamicWindow
from console.missions.scenario import scenario_from_dict


def _overtaken(speed: float = 0.5, lateral: float = 0.0, seed_name: str = "fast"):
    """Own vessel on y = 3.2 at 0.2 m/s; a vessel-sized target from dead astern at ``speed``
    on the same line (``lateral`` m off it), 2.5 x faster by default."""
    return scenario_from_dict({
        "name": f"overtaken-{seed_name}", "time_limit_s": 150.0,
        "map": {"builtin": "mclab", "known": True},
        "start": {"pose": [6.0, 3.2, 0.0]}, "goal": {"position": [21.0, 3.2]},
        "obstacles": [{"name": "overtaker", "kind": "circle", "center": [1.0, 3.2 + lateral],
                       "radius": 0.3, "velocity": [speed, 0.0]}],
    })


def test_no_admissible_candidate_and_a_fast_target_from_astern_evades_sideways():
    cfg = DWConfig()
    dw = DynamicWindow(cfg, 0.274)
    grid = np.zeros((200, 80), dtype=bool)
    grid[:, 0] = grid[:, -1] = True  # basin walls, far away
    # own at (8, 4) making 0.2 m/s along +x; target 2.2 m astern at 0.5 m/s on the same line
    movers = np.array([[5.8, 4.0, 0.5, 0.0, 0.3]])
    kw = dict(position=(8.0, 4.0), velocity=(0.2, 0.0), target=(11.0, 4.0), desired_speed=0.2,
              obstacles=grid, blocked=grid, resolution=0.1, origin=(0.0, 0.0), movers=movers)
    res = dw.evaluate(**kw)
    assert not res.admissible.any()  # the window is closed: the old DW braked here
    assert res.fallback == "evade" and res.best >= 0
    assert res.fallback_clearance_m > res.brake_clearance_m + cfg.evade_gain_m
    assert abs(res.command[1]) > 0.02  # it moves aside (lateral), not just on
    # the thesis' DW brakes
    off = DynamicWindow(replace(cfg, evade=False), 0.274).evaluate(**kw)
    assert off.best == -1 and off.fallback == "brake" and np.all(off.command == 0)
    # nothing near: a window closed for a static reason still brakes
    far = dw.evaluate(**{**kw, "movers": np.array([[1.0, 7.5, 0.0, 0.0, 0.3]]),
                          "blocked": np.ones_like(grid)})
    assert far.best == -1 and far.fallback == "brake"


@pytest.mark.slow
@pytest.mark.parametrize("speed, lateral", [(0.5, 0.0), (0.6, 0.15), (0.45, -0.2)])
def test_a_faster_vessel_overtaking_from_astern_is_evaded(speed, lateral):
    sc = _overtaken(speed, lateral)
    rep = run_scenario(sc, seed=1).report
    assert not rep["collided"], rep["events"][-6:]
    assert rep["min_clearance_m"] >= 0.1, rep["min_clearance_m"]
    assert rep["reached_goal"], rep["outcome"]
    # it was the fallback that did it, and the events say so
    assert rep["dw_evade_ticks"] > 0 and any(e["kind"] == "dw_evade" for e in rep["events"])


@pytest.mark.slow
def test_the_same_run_without_the_fallback_is_the_old_failure():
    """The first case above with ``dw.evade = false`` (the thesis' DW brakes): it collides,
    so the test above can fail."""
    sc = _overtaken(0.5, 0.0)
    cfg: Config = sc.config
    cfg = replace(cfg, dw=replace(cfg.dw, evade=False))
    rep = run_scenario(sc, seed=1, config=cfg).report
    assert rep["dw_evade_ticks"] == 0
    assert rep["collided"] or rep["min_clearance_m"] < 0.1, (rep["collided"],
                                                             rep["min_clearance_m"])
