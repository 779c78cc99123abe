"""The console runtime: the GNC loop in a worker thread, commands in, snapshots out."""

import json
import time

import numpy as np
import pytest

from console.live.runtime import CommandError, ConsoleRuntime


@pytest.fixture
def rt():
    r = ConsoleRuntime("open-water", speed=0)
    r.start()
    yield r
    r.shutdown()
    assert not r.running


def test_snapshots_flow_and_the_vessel_moves(rt):
    s0 = rt.wait_for(lambda s: s.pose is not None and len(s.path) > 0, 10)
    s1 = rt.wait_for(lambda s: s.t > s0.t + 5.0, 10)
    assert s1.seq > s0.seq
    assert s1.pose[0] > s0.pose[0] + 0.2  # heading down the basin towards the goal
    assert s1.mode == "following"
    assert s1.dw_trajectories is not None and s1.dw_trajectories.ndim == 3
    with pytest.raises(ValueError):
        s1.map.prior[0, 0] = 1  # snapshot arrays are read-only copies


def test_goal_is_validated_in_the_callers_thread(rt):
    rt.wait_for(lambda s: s.pose is not None, 10)
    before = rt.snapshot().goal.copy()
    for bad in [(100.0, 3.0), (float("nan"), 3.0), (10.0, -0.05), ("a", 1.0)]:
        with pytest.raises(CommandError):
            rt.set_goal(*bad)
    time.sleep(0.2)
    assert np.array_equal(rt.snapshot().goal, before)  # nothing changed
    rt.set_goal(10.0, 4.0)
    s = rt.wait_for(lambda s: s.goal is not None and np.allclose(s.goal, [10.0, 4.0]), 5)
    assert s.mode in ("waiting", "following")


def test_stop_zeroes_thrust_at_once_and_holds(rt):
    rt.wait_for(lambda s: s.t > 3.0, 10)
    rt.stop()
    assert np.all(rt.backend.f_cmd == 0)  # immediately, not at the next tick
    s = rt.wait_for(lambda s: s.stopped, 5)
    t_stop = s.t
    rt.wait_for(lambda s: s.t > t_stop + 2.0, 10)
    assert np.all(rt.backend.f_cmd == 0)  # held while stopped
    rt.resume()
    rt.wait_for(lambda s: not s.stopped and np.any(rt.backend.f_cmd != 0), 10)


def test_virtual_obstacle_added_live_appears_in_the_map(rt):
    s = rt.wait_for(lambda s: s.pose is not None, 10)
    p = s.pose[:2] + np.array([2.0, 0.0])
    oid = rt.add_obstacle(kind="box", center=tuple(p), size=(0.7, 0.4), virtual=True)
    s = rt.wait_for(lambda s: any(o.id == oid for o in s.obstacles) and s.map.virtual.any(), 10)
    assert any(o.virtual and o.source == "operator" for o in s.obstacles)
    rt.remove_obstacle(oid)
    rt.wait_for(lambda s: all(o.id != oid for o in s.obstacles), 5)
    with pytest.raises(CommandError):
        rt.remove_obstacle(oid)


def test_pause_freezes_simulated_time(rt):
    rt.wait_for(lambda s: s.t > 1.0, 10)
    rt.set_paused(True)
    time.sleep(0.3)
    t1 = rt.snapshot().t
    time.sleep(0.5)
    assert rt.snapshot().t == t1
    assert np.all(rt.backend.f_cmd == 0)
    rt.set_paused(False)
    rt.wait_for(lambda s: s.t > t1 + 1.0, 10)


def test_dw_patch_is_validated_and_applied(rt):
    with pytest.raises(CommandError, match="unknown key"):
        rt.patch_dw({"alpha2": 1.0})
    with pytest.raises(CommandError, match="w_v \\+ w_t"):
        rt.patch_dw({"w_v": 0.9})
    with pytest.raises(CommandError):
        rt.patch_dw({"preset": "nope"})
    rt.patch_dw({"preset": "experiments"})
    rt.wait_for(lambda s: s.dw.preset == "experiments", 5)
    assert rt.dw_config().w_t == pytest.approx(0.85)


def test_scenario_switch_and_reset(rt):
    rt.wait_for(lambda s: s.t > 2.0, 10)
    with pytest.raises(CommandError, match="unknown scenario"):
        rt.load_scenario("no-such-scenario")
    rt.load_scenario("known-static")
    s = rt.wait_for(lambda s: s.scenario == "known-static", 5)
    assert len(s.obstacles) == 3
    rt.reset()
    rt.wait_for(lambda s: s.scenario == "known-static" and s.t < 5.0, 5)


def test_hardware_backend_refused_with_a_reason(rt):
    with pytest.raises(CommandError, match="no hardware devices configured"):
        rt.set_backend("hardware")
    with pytest.raises(CommandError):
        rt.set_backend("teleport")
    assert rt.snapshot().backend == "sim"


def test_loop_error_stops_the_motors():
    r = ConsoleRuntime("open-water", speed=0)

    def boom(t):  # a guidance failure inside the loop thread
        raise RuntimeError("injected fault")

    r.start()
    r.wait_for(lambda s: s.t > 1.0, 10)
    r.stack.guidance_tick = boom
    deadline = time.monotonic() + 5
    while r.running and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not r.running
    assert isinstance(r.error, RuntimeError)
    assert np.all(r.backend.f_cmd == 0)
    assert "injected fault" in r.snapshot().message
    assert r.snapshot().health["loop"]["ok"] is False
    # the operator's reset builds a new stack and runs it: the loop is back
    r.reset()
    assert r.running and r.error is None
    s = r.wait_for(lambda s: s.t > 1.0 and s.mode == "following", 10)
    assert s.health["loop"]["ok"] is True and "restarted after: RuntimeError" in s.message
    r.shutdown()


def test_realtime_speed_follows_wall_clock():
    r = ConsoleRuntime("open-water", speed=2.0)
    r.start()
    try:
        t0 = time.monotonic()
        s0 = r.wait_for(lambda s: s.t > 0.5, 5)
        w0 = time.monotonic()
        time.sleep(1.5)
        s1 = r.snapshot()
        ratio = (s1.t - s0.t) / (time.monotonic() - w0)
        assert 1.6 < ratio < 2.2, ratio
        assert time.monotonic() - t0 < 10
    finally:
        r.shutdown()


def test_loop_thread_scheduling_follows_the_clock(rt):
    """As fast as possible (speed 0): normal scheduling, so the loop cannot starve the
    process; in real time: SCHED_FIFO where the system allows it, else normal with a reason."""
    rt.wait_for(lambda s: s.t > 0.5, timeout=30)
    assert rt.scheduling == "normal"
    assert rt.snapshot().health["loop"]["scheduling"] == "normal"
    rt.set_speed(1.0)
    t0 = rt.snapshot().t
    rt.wait_for(lambda s: s.t > t0 + 0.5, timeout=30)
    assert rt.scheduling.startswith("fifo:") or rt.scheduling.startswith("normal (")
    rt.set_speed(0)
    t1 = rt.snapshot().t
    rt.wait_for(lambda s: s.t > t1 + 1.0, timeout=30)
    assert rt.scheduling == "normal"


@pytest.mark.slow
def test_a_fresh_install_does_not_trip_the_watchdog_at_start(tmp_path):
    """Issue 17 item 14: on a fresh install numba compiles the kernels in the first ticks
    (0.58 s and more), which tripped the loop watchdog at every first start. The runtime
    warms up before its loop starts: in a process with an empty numba cache, the watchdog
    stays quiet over the first seconds of a real-time run."""
    import os
    import subprocess
    import sys

    from _helpers import REPO_ROOT

    code = (
        "import time, json\n"
        "from console.live.runtime import ConsoleRuntime\n"
        "rt = ConsoleRuntime('thesis-7.5.1-crossing', speed=1.0)\n"
        "rt.start()\n"
        "rt.wait_for(lambda s: s.t > 3.0, timeout=120)\n"
        "print(json.dumps({'trips': rt._watchdog.trips, 'warmup_s': rt.warmup_s,\n"
        "                  'late': rt.loop.stats.overruns}))\n"
        "rt.shutdown()\n")
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["warmup_s"] > 0.5, res  # it did compile, before the loop
    assert res["trips"] == 0, (res, out.stderr[-2000:])
