"""A mission set while the console's timeline is paused shows its route at once.

No guidance tick runs while paused, so the stack plans nothing; the console shows the route
the first tick will plan (``GNCStack.preview_route``), and that tick still plans it itself.
"""

import numpy as np
import pytest

from console.live.runtime import ConsoleRuntime


@pytest.fixture
def rt():
    r = ConsoleRuntime("open-water", speed=0)
    r.start()
    yield r
    r.shutdown()


def test_a_mission_set_while_paused_shows_the_route_the_first_tick_plans(rt):
    rt.wait_for(lambda s: s.pose is not None and s.mode == "following", 20)
    rt.set_paused(True)
    t_paused = rt.wait_for(lambda s: s.paused, 5).t
    goal = np.array([6.0, 5.0])
    rt.set_mission([goal.tolist()])
    s = rt.wait_for(lambda s: s.goal is not None and np.allclose(s.goal, goal), 5)
    s = rt.wait_for(lambda s: len(s.path) >= 2, 5)
    assert s.paused and s.t == t_paused and s.mode == "waiting"
    preview = s.path.copy()
    assert np.linalg.norm(preview[0] - s.pose[:2]) < 0.5  # from where the vessel is
    assert np.linalg.norm(preview[-1] - goal) < 0.3  # to the new goal
    assert np.all(rt.backend.f_cmd == 0)  # a preview moves nothing
    rt.set_paused(False)
    s = rt.wait_for(lambda s: s.mode == "following" and s.t > t_paused, 10)
    planned = s.path
    # the tick's own plan is the previewed route (it starts where the vessel is at that tick,
    # which may be one control step on: within a cell or two of the preview's start)
    assert np.allclose(planned[-1], preview[-1])
    d = np.hypot(*(planned[:, None, :] - preview[None, :, :]).transpose(2, 0, 1))
    assert d.min(axis=1).max() < 0.3 and d.min(axis=0).max() < 0.3  # Hausdorff distance


def test_the_preview_is_gone_when_the_mission_is_cleared_while_paused(rt):
    rt.wait_for(lambda s: s.pose is not None, 20)
    rt.set_paused(True)
    rt.wait_for(lambda s: s.paused, 5)
    rt.set_mission([[6.0, 5.0]])
    rt.wait_for(lambda s: len(s.path) >= 2 and np.allclose(s.path[-1], [6.0, 5.0], atol=0.3), 5)
    rt.mission_control("abort")
    s = rt.wait_for(lambda s: s.mode != "waiting", 5)
    assert len(s.path) == 0 or not np.allclose(s.path[-1], [6.0, 5.0], atol=0.3)
