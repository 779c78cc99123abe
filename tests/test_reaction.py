"""Issue 24: an operator's map change (a virtual obstacle) is acted on at the next control
tick, not up to a guidance period later; the same in a re-simulation (one rule in
``commands.apply``); the thesis profile keeps its own rate."""

from __future__ import annotations

import numpy as np
from _helpers import sim_loop

from console.config import apply_profile
from console.missions.scenario import load_scenario
from console.recording.replay import ResimTarget, VirtualObstacles
from console.runtime.commands import AddObstacle, RemoveObstacle, apply


def _loop(cfg=None):
    sc = load_scenario("open-water")
    virtual = VirtualObstacles(sc)
    loop, stack, _, _ = sim_loop(sc, cfg, virtual_source=virtual)
    return loop, stack, ResimTarget(stack, loop, virtual, dw=True)


def _run_to_off_grid(loop, t_s: float = 3.0) -> None:
    while loop._k * loop.dt_control < t_s or loop._k % loop.guidance_every != 3:
        loop.step()


def _box_ahead(stack, oid: int = 1) -> AddObstacle:
    nav = stack.nav
    v = np.asarray(nav.v_xy, dtype=float)
    ahead = np.asarray(nav.eta[:2], dtype=float) + 0.9 * v / max(np.hypot(*v), 1e-9)
    return AddObstacle(oid, "box", (float(ahead[0]), float(ahead[1])), size=(0.6, 1.2))


def test_a_virtual_obstacle_is_acted_on_at_the_next_control_tick():
    loop, stack, target = _loop()
    _run_to_off_grid(loop)
    assert np.hypot(*stack.nav.v_xy) > 0.1  # under way
    before = stack.guidance.velocity_xy.copy()
    apply(_box_ahead(stack), target)
    t, g_ms = loop.step()
    assert g_ms is not None, "no guidance tick right after the map change"
    after = stack.guidance.velocity_xy
    assert np.hypot(*(after - before)) > 0.05, (before, after)  # the DW reacted
    # the regular ticks stay on their grid
    ticks = []
    for _ in range(2 * loop.guidance_every):
        k = loop._k
        if loop.step()[1] is not None:
            ticks.append(k)
    assert ticks and all(k % loop.guidance_every == 0 for k in ticks)
    # removing it is a map change too; an off-grid tick again
    while loop._k % loop.guidance_every != 5:
        loop.step()
    apply(RemoveObstacle(1), target)
    assert loop.step()[1] is not None


def test_the_thesis_profile_waits_for_its_own_tick():
    loop, stack, target = _loop(apply_profile("thesis"))
    while loop._k * loop.dt_control < 3.0 or loop._k % loop.guidance_every == 0:
        loop.step()
    apply(_box_ahead(stack), target)
    assert loop.step()[1] is None
