"""The planner-independent safety layer (console/runtime/safety.py): the thrust filter, the collision
monitor, latching and recovery, the loop watchdog, and how the loop and the console use them."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from console.config import Config, ConfigError, SafetyConfig, config_from_dict
from console.gnc.estimator import NavEstimate
from console.gnc.types import SensorFrame
from console.runtime.safety import LATCHED, OK, SLOW, STOP, LoopWatchdog, SafetyMonitor

DT = 0.02
GOOD = np.array([0.5, -0.5, 0.2])


def nav(x=0.0, y=0.0, psi=0.0, vx=0.0, vy=0.0, valid=True) -> NavEstimate:
    return NavEstimate(0.0, np.array([x, y, psi]), np.array([vx, vy]), 0.0, valid, 0.0)


def monitor(**safety) -> SafetyMonitor:
    cfg = Config()
    return SafetyMonitor(replace(cfg, safety=replace(cfg.safety, **safety)))


def wall_scan(distance: float, beams: int = 360) -> np.ndarray:
    """Ranges of a straight wall across x = ``distance`` seen from the origin, heading 0."""
    a = np.arange(beams) * (2 * np.pi / beams)
    with np.errstate(divide="ignore"):
        r = np.where(np.cos(a) > 1e-6, distance / np.cos(a), np.inf)
    r[r > 6.0] = np.inf
    return r


def scan_frame(ranges: np.ndarray, t: float = 0.0) -> SensorFrame:
    return SensorFrame(t=t, scan=ranges, scan_t=t, scan_new=True)


def world_force(m: SafetyMonitor, f: np.ndarray, psi: float = 0.0) -> np.ndarray:
    tau = m.allocator.T @ f
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c * tau[0] - s * tau[1], s * tau[0] + c * tau[1], tau[2]])


# ------------------------------------------------------------------ command checks
@pytest.mark.parametrize("bad", [
    [math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, -math.inf], [2.6, 0.0, 0.0],
    [0.0, -30.0, 0.0], [1e300, 0.0, 0.0], [1.0, 1.0], [[1.0, 1.0, 1.0]], "abc", None,
])
def test_bad_thrust_is_zeroed_with_an_event_and_latches(bad):
    m = monitor()
    out = m.filter(0.0, bad, nav())
    assert np.array_equal(out, np.zeros(3))
    ev = m.pop_events()
    assert [e.kind for e in ev] == ["safety_stop"] and "thrust command" in ev[0].message
    assert m.latched and m.state == LATCHED and m.invalid_commands == 1
    # latched: a good command is still held at zero ...
    assert np.array_equal(m.filter(DT, GOOD, nav()), np.zeros(3))
    assert m.status()["ok"] is False


def test_healthy_interval_releases_the_latch():
    m = monitor(healthy_s=1.0)
    m.filter(0.0, [math.nan] * 3, nav())
    t = 0.0
    while m.latched:
        t += DT
        out = m.filter(t, GOOD, nav())
        assert t < 1.5
    assert t == pytest.approx(1.0 + DT, abs=1.01 * DT)
    np.testing.assert_array_equal(out, GOOD)
    kinds = [e.kind for e in m.pop_events()]
    assert kinds == ["safety_stop", "safety_resume"]
    assert m.recoveries == 1 and m.state == OK


def test_a_new_bad_command_restarts_the_healthy_interval():
    m = monitor(healthy_s=0.5)
    m.filter(0.0, [math.nan] * 3, nav())
    for k in range(1, 20):  # 0.38 s healthy
        m.filter(k * DT, GOOD, nav())
    m.filter(20 * DT, [9.0, 0.0, 0.0], nav())  # bad again: still the same stop, no new event
    assert m.stops == 1 and m.invalid_commands == 2
    for k in range(21, 40):
        m.filter(k * DT, GOOD, nav())
    assert m.latched  # 0.38 s since the second bad one
    for k in range(40, 50):
        m.filter(k * DT, GOOD, nav())
    assert not m.latched


def test_operator_recovery_needs_the_operator():
    m = monitor(recovery="operator", healthy_s=0.1)
    m.filter(0.0, [math.nan] * 3, nav())
    for k in range(1, 200):
        assert np.array_equal(m.filter(k * DT, GOOD, nav()), np.zeros(3))
    assert m.latched
    m.request_clear()
    np.testing.assert_array_equal(m.filter(200 * DT, GOOD, nav()), GOOD)
    assert [e.kind for e in m.pop_events()] == ["safety_stop", "safety_resume"]
    assert "operator" in m.status()["recovery"]


def test_invalid_navigation_gives_zero_thrust_without_an_event():
    m = monitor()
    assert np.array_equal(m.filter(0.0, GOOD, nav(valid=False)), np.zeros(3))
    assert np.array_equal(m.filter(0.0, GOOD, None), np.zeros(3))
    assert m.pop_events() == [] and not m.latched


def test_disabled_passes_everything():
    m = monitor(enabled=False)
    bad = [math.nan, 0.0, 0.0]
    assert m.filter(0.0, bad, nav()) is bad


def test_good_commands_pass_unchanged_in_open_water():
    m = monitor()
    m.update_scan(scan_frame(np.full(360, np.inf)), nav())
    f = np.array([2.5, -2.5, 1.0])
    assert m.filter(0.0, f, nav(vx=0.2)) is f


# ------------------------------------------------------------------ collision monitor
def test_approaching_a_wall_brakes_and_latches_then_recovers():
    m = monitor(stop_clearance_m=0.05, healthy_s=1.0)
    hull = m.hull_m
    # wall 0.5 m ahead of the hull centre; at 0.3 m/s the 1 s sweep reaches 0.3 m: clearance
    # 0.5 - 0.3 - 0.274 < 0.05
    m.filter(0.0, GOOD, nav(), scan_frame(wall_scan(0.5)))
    assert not m.latched  # standing still
    clr, at = m.predicted_clearance(np.zeros(2), np.array([0.3, 0.0]))
    assert clr == pytest.approx(0.5 - 0.3 - hull, abs=1e-9) and at == pytest.approx(1.0)
    push = np.array([0.0, 1.0, -1.0])  # whatever the planner wants
    out = m.filter(DT, push, nav(vx=0.3))
    assert m.latched and m.state == STOP
    ev = m.pop_events()
    assert ev[0].kind == "safety_stop" and "collision monitor" in ev[0].message
    fw = world_force(m, out)
    assert fw[0] < -1.0 and abs(fw[1]) < 1e-6  # braking against the velocity
    # slower than still_mps: no more braking, zero thrust
    assert np.array_equal(m.filter(2 * DT, push, nav(vx=0.01)), np.zeros(3))
    # standing still next to the wall is healthy: released after healthy_s
    t = 2 * DT
    while m.latched:
        t += DT
        m.filter(t, push, nav(vx=0.0))
        assert t < 2.0
    assert m.pop_events()[-1].kind == "safety_resume"


def test_a_command_that_keeps_pushing_at_the_obstacle_keeps_the_stop():
    m = monitor(healthy_s=0.5)
    m.update_scan(scan_frame(wall_scan(0.36)), nav())  # 0.086 m of clearance
    toward = m.allocator.allocate(np.array([2.0, 0.0, 0.0]))  # +x: at the wall
    away = m.allocator.allocate(np.array([-2.0, 0.0, 0.0]))
    out = m.filter(0.0, toward, nav())  # at rest, but the command would close the gap
    assert m.latched and np.array_equal(out, np.zeros(3))
    wall = wall_scan(0.36)
    for k in range(1, 100):  # two seconds of pushing: held, no creeping closer
        f = scan_frame(wall, k * DT)
        assert np.array_equal(m.filter(k * DT, toward, nav(), f), np.zeros(3))
    assert m.latched and m.stops == 1
    for k in range(100, 200):
        out = m.filter(k * DT, away, nav(), scan_frame(wall, k * DT))
    assert not m.latched and out is away  # backing off is healthy: released


def test_moving_away_or_along_a_wall_is_not_stopped():
    m = monitor()
    m.update_scan(scan_frame(wall_scan(0.35)), nav())
    # 0.076 m from the wall: moving away, and sliding along it
    for v in ([-0.2, 0.0], [0.0, 0.2], [0.0, -0.2]):
        f = m.filter(0.0, GOOD, nav(vx=v[0], vy=v[1]))
        assert f is GOOD and not m.latched, v
    # velocity noise next to the wall does not hold a stop
    assert m.filter(0.0, GOOD, nav(vx=0.005)) is GOOD


def test_slow_zone_limits_the_approach_speed_but_keeps_the_steering():
    m = monitor(stop_clearance_m=0.05, slow_clearance_m=0.12, slow_speed_mps=0.1)
    m.update_scan(scan_frame(wall_scan(0.6)), nav())
    # at 0.25 m/s: predicted clearance 0.6 - 0.25 - 0.274 = 0.076 m: slow zone
    f = np.array([1.5, -0.7, -0.7])  # pushes forward (+x world) and a little sideways
    fw_in = world_force(m, f)
    out = m.filter(0.0, f, nav(vx=0.25))
    assert m.state == SLOW and not m.latched
    fw = world_force(m, out)
    assert fw[0] <= -m.mass_kg * (0.25 - 0.1) / m.cfg.brake_time_s + 1e-6  # decelerates
    assert fw[1] == pytest.approx(fw_in[1], abs=1e-6)  # steering kept
    assert fw[2] == pytest.approx(fw_in[2], abs=1e-6)  # heading moment kept
    assert [e.kind for e in m.pop_events()] == ["safety_slow"]
    # already slow enough: the command passes
    assert m.filter(DT, f, nav(vx=0.09)) is f


def test_zero_stop_action_and_scan_age():
    m = monitor(stop_action="zero", scan_max_age_s=0.5)
    m.update_scan(scan_frame(wall_scan(0.4), t=0.0), nav())
    assert np.array_equal(m.filter(0.1, GOOD, nav(vx=0.3)), np.zeros(3))
    m2 = monitor(scan_max_age_s=0.5)
    m2.update_scan(scan_frame(wall_scan(0.4), t=0.0), nav())
    assert m2.filter(0.6, GOOD, nav(vx=0.3)) is GOOD  # scan too old to trust


def test_scan_points_follow_the_pose_and_the_mount_angle():
    cfg = config_from_dict({"lidar": {"mount_angle_rad": math.pi / 2}})
    m = SafetyMonitor(cfg)
    r = np.full(360, np.inf)
    r[0] = 1.0  # the sensor's 0° beam points along body y (mount angle 90°)
    m.update_scan(scan_frame(r), nav(x=5.0, y=2.0, psi=math.pi / 2))
    np.testing.assert_allclose(m._points, [[4.0, 2.0]], atol=1e-12)  # world -x of the vessel
    # ignored: the own hull
    r[0] = 0.2
    m.update_scan(scan_frame(r), nav())
    assert m._points.shape == (0, 2)


def test_collision_monitor_is_fast():
    m = monitor()
    # the worst case: every one of the 360 returns within reach of the sweep
    m.update_scan(scan_frame(np.full(360, 0.6)), nav())
    v, a = np.array([0.2, 0.1]), np.array([0.1, -0.05])
    for _ in range(50):
        m.predicted_clearance(np.zeros(2), v, None, a)
    ts = []
    for _ in range(2000):
        t0 = time.perf_counter()
        m.predicted_clearance(np.zeros(2), v, None, a)
        ts.append(time.perf_counter() - t0)
    med = float(np.median(ts)) * 1e3
    print(f"collision monitor, 360 points in reach x 21 sweep samples: median {med:.3f} ms, "
          f"p99 {float(np.percentile(ts, 99)) * 1e3:.3f} ms")
    assert med < 0.2


# ------------------------------------------------------------------ external stops
def test_an_external_stop_latches_at_the_next_tick():
    m = monitor()
    m.report_external("watchdog", "GNC loop missed its deadline")
    assert np.array_equal(m.filter(0.0, GOOD, nav()), np.zeros(3))
    assert m.watchdog_trips == 1 and m.latched_kind == "watchdog"
    assert "deadline" in m.pop_events()[0].message


def test_loop_watchdog_zeroes_once_the_heartbeat_is_late():
    beat = [time.monotonic()]
    stops: list[float] = []
    trips: list[float] = []
    wd = LoopWatchdog(lambda: beat[0], lambda: stops.append(time.monotonic()), deadline_s=0.2,
                      check_s=0.01, on_trip=trips.append)
    wd.start()
    try:
        t_end = time.monotonic() + 0.4
        while time.monotonic() < t_end:  # a healthy loop
            beat[0] = time.monotonic()
            time.sleep(0.01)
        assert stops == [] and wd.trips == 0
        stuck = beat[0]
        while not stops and time.monotonic() - stuck < 2.0:
            time.sleep(0.002)
        dt = stops[0] - stuck
        assert 0.2 <= dt < 0.2 + 0.1, dt
        # the watchdog thread stops the backend first, then reports the trip: wait for it
        t_wait = time.monotonic() + 0.5
        while not trips and time.monotonic() < t_wait:
            time.sleep(0.002)
        assert len(trips) == 1 and trips[0] >= 0.2
        time.sleep(0.1)
        assert len(stops) > 3 and wd.trips == 1  # held at zero while stuck, one trip
        beat[0] = time.monotonic()  # the loop is back
        time.sleep(0.05)
        assert not wd.tripped
        assert wd.status()["trips"] == 1
    finally:
        wd.stop()
    assert not wd.running


def test_the_watchdog_says_where_the_loop_was_stuck_and_sits_above_it():
    """At a trip the watchdog records the watched thread's innermost frames (the cause of a
    stall, in the event message); at a real-time loop priority it runs one above the loop."""
    import os
    import threading

    from console.clocks import set_thread_realtime
    from console.runtime.safety import watchdog_priority

    assert watchdog_priority(10) == 11 and watchdog_priority(99) == 99
    assert watchdog_priority(0) == 0
    release = threading.Event()
    beat = [time.monotonic()]

    def stuck_in_a_long_call() -> None:
        release.wait(120.0)  # until the test releases it (a loaded machine may be slow)

    th = threading.Thread(target=stuck_in_a_long_call, daemon=True)
    th.start()
    fifo = set_thread_realtime(1).startswith("fifo")
    set_thread_realtime(0)
    wd = LoopWatchdog(lambda: beat[0], lambda: None, deadline_s=0.05, check_s=0.01,
                      rt_priority=watchdog_priority(10) if fifo else 0)
    wd.watched = th
    assert wd.trip_note() == ""
    wd.start()
    try:
        t_end = time.monotonic() + 60.0
        while wd.trips == 0 and time.monotonic() < t_end:
            time.sleep(0.005)
        assert wd.trips == 1
        where = wd.last_trip_where
        assert where is not None and "test_safety.py" in where and "stuck_in_a_long_call" in where, where
        assert "threading.py" in where.split(" < ")[0]  # innermost first: in Event.wait
        assert wd.trip_note().startswith("; the loop thread was in ")
        assert wd.status()["last_trip_where"] == where
        if fifo:
            assert os.sched_getscheduler(wd._thread.native_id) == os.SCHED_FIFO
            assert os.sched_getparam(wd._thread.native_id).sched_priority == 11
    finally:
        release.set()
        wd.stop()
        th.join(1.0)
    wd.watched = th  # a thread that ended: nowhere to point at
    assert wd.where() is None


def test_a_failing_stop_does_not_kill_the_watchdog():
    calls = []

    def broken():
        calls.append(1)
        raise OSError("port gone")

    wd = LoopWatchdog(lambda: 0.0, broken, deadline_s=0.05, check_s=0.01)
    assert wd.check() is True and wd.errors == 1
    assert wd.check() is True and len(calls) == 2


# ------------------------------------------------------------------ config
def test_safety_config_from_toml_dict_and_validation():
    cfg = config_from_dict({"safety": {"recovery": "operator", "loop_deadline_s": 0.3,
                                       "stop_clearance_m": 0.02, "slow_clearance_m": 0.05}})
    assert cfg.safety.recovery == "operator" and cfg.safety.loop_deadline_s == 0.3
    for bad in ({"recovery": "never"}, {"stop_action": "swerve"}, {"horizon_s": 0.0},
                {"slow_clearance_m": 0.01}, {"healthy_s": -1.0}, {"watchdog_check_s": 1.0},
                {"nope": 1}):
        with pytest.raises(ConfigError):
            config_from_dict({"safety": bad})
    assert SafetyConfig().slow_clearance_m >= SafetyConfig().stop_clearance_m


# ------------------------------------------------------------------ in the loop and the console
def test_loop_filters_the_controller_output_and_logs_the_event():
    from _helpers import sim_loop

    from console.missions.scenario import load_scenario

    sc = load_scenario("open-water")
    cfg = sc.config
    loop, stack, be, clock = sim_loop(sc)
    for _ in range(200):
        loop.step()
    assert np.any(be.f_cmd != 0)
    real = stack.control
    stack.control = lambda t: np.full(3, np.nan)
    t, _ = loop.step()
    assert np.array_equal(be.f_cmd, np.zeros(3))
    assert np.array_equal(stack._tau_applied, np.zeros(3))  # the observers are told
    ev = [e for e in stack.events if e.kind == "safety_stop"]
    assert ev and ev[0].t == pytest.approx(t)
    stack.control = real
    for _ in range(int(cfg.safety.healthy_s / DT) + 3):
        loop.step()
    assert not loop.safety.latched and np.any(be.f_cmd != 0)
    assert any(e.kind == "safety_resume" for e in stack.events)


def test_console_snapshot_shows_safety_and_resume_clears_it():
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime("open-water", speed=0,
                        config=config_from_dict({"safety": {"recovery": "operator"}}))
    try:
        h = rt.snapshot().health["safety"]
        assert h["state"] == "ok" and h["latched"] is False and h["watchdog"]["running"] is False
        rt.loop.safety.report_external("watchdog", "injected for the test")
        rt.loop.step()
        rt._publish()
        s = rt.snapshot()
        assert s.health["safety"]["latched"] is True and "injected" in s.health["safety"]["reason"]
        assert "SAFETY STOP" in s.message
        assert any(e.kind == "safety_stop" for e in s.events)
        rt.resume()
        rt.loop.step()
        rt._publish()
        assert rt.snapshot().health["safety"]["latched"] is False
    finally:
        rt.shutdown()


def test_console_watchdog_runs_with_the_worker():
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime("open-water", speed=1.0)
    rt.start()
    try:
        s = rt.wait_for(lambda s: s.t > 0.5, 10)
        wd = s.health["safety"]["watchdog"]
        assert wd["running"] is True and wd["trips"] == 0
        assert wd["heartbeat_age_s"] < rt.config.safety.loop_deadline_s
    finally:
        rt.shutdown()
    assert rt._watchdog is None
    assert threading.active_count() >= 1


def test_garbage_collections_are_timed_for_the_watchdog():
    """A full collection stops every thread: GCPauses times them, and a trip's note names the
    longest one of the stall (the first suspect when the loop misses its deadline)."""
    import gc

    from console.runtime.safety import GCPauses

    gcp = GCPauses.install()
    assert GCPauses.install() is gcp  # one per process
    n0 = gcp.collections
    junk = [[i] for i in range(200_000)]  # something to scan
    gc.collect()
    del junk
    assert gcp.collections > n0
    dt, gen = gcp.recent(5.0)
    assert dt > 0 and gen == 2 and gcp.longest[0] >= dt
    wd = LoopWatchdog(lambda: 0.0, lambda: None, deadline_s=0.05, check_s=0.01)
    assert wd.check() is True  # heartbeat 0: stale at once
    assert wd.last_trip_gc is not None
    wd.last_trip_gc = (0.25, 2)
    assert "longest garbage collection in that time 0.250 s (generation 2)" in wd.trip_note()


def test_a_watchdog_that_cannot_read_the_heartbeat_stops_the_motors():
    """Issue 17 item 14: ``age_s()`` returned 0 on any error, so a broken heartbeat would
    never trip. Now it fails safe: the motors are stopped, the error counted, and the
    status stays plain JSON."""
    import json

    stops = []

    def broken() -> float:
        raise AttributeError("no loop")

    wd = LoopWatchdog(broken, lambda: stops.append(1), deadline_s=0.05, check_s=0.01)
    assert wd.check() is True and wd.trips == 1 and stops == [1] and wd.errors >= 1
    st = wd.status()
    assert st["heartbeat_age_s"] is None and st["tripped"]
    json.dumps(st, allow_nan=False)
    nan = LoopWatchdog(lambda: float("nan"), lambda: None, deadline_s=0.05, check_s=0.01)
    assert nan.check() is True  # a NaN heartbeat is no heartbeat


def test_a_limping_loop_trips_the_watchdog_and_a_recovered_one_clears_it():
    """Issue 17 item 14: a loop at 10 % of its rate keeps its heartbeat young (a tick every
    0.2 s < the 0.5 s deadline) and never tripped. The rate window sees it; the trip says
    the rate; back at full rate the trip ends; a paused clock (expected 0) is not checked."""
    rate = [5.0]
    count = [0.0, time.monotonic()]

    def ticks() -> int:  # a loop ticking at rate[0] per second
        now = time.monotonic()
        count[0] += (now - count[1]) * rate[0]
        count[1] = now
        return int(count[0])

    expected = [50.0]
    stops: list[int] = []
    wd = LoopWatchdog(time.monotonic, lambda: stops.append(1), deadline_s=0.5, check_s=0.01,
                      ticks=ticks, expected_hz=lambda: expected[0], rate_window_s=0.2)
    heartbeat_only = LoopWatchdog(time.monotonic, lambda: None, deadline_s=0.5, check_s=0.01)
    end = time.monotonic() + 2.0
    while not wd.tripped and time.monotonic() < end:
        wd.check()
        heartbeat_only.check()
        time.sleep(0.01)
    assert wd.tripped and wd.limping and wd.trips == 1 and stops
    assert not heartbeat_only.tripped  # the old rule alone never sees it
    assert "ticks/s of the 50 expected" in wd.trip_message()
    assert wd.last_rate is not None and wd.last_rate[0] < 25
    assert wd.status()["limping"] and wd.status()["tick_rate_hz"] < 25
    rate[0] = 60.0
    end = time.monotonic() + 2.0
    while wd.tripped and time.monotonic() < end:
        wd.check()
        time.sleep(0.01)
    assert not wd.tripped and not wd.limping
    rate[0], expected[0] = 0.0, 0.0  # paused: no ticks owed
    for _ in range(40):
        assert wd.check() is False
        time.sleep(0.01)
    with pytest.raises(ValueError, match="min_rate"):
        LoopWatchdog(time.monotonic, lambda: None, min_rate=1.5)


def test_the_watchdog_survives_its_own_errors_and_its_death_is_seen():
    """A check that raises zeroes the motors and the thread goes on; ``alive()`` is False
    once the thread is gone (the loop asks it every tick: test_faults)."""
    stops: list[int] = []
    wd = LoopWatchdog(time.monotonic, lambda: stops.append(1), deadline_s=0.5, check_s=0.01)
    assert not wd.alive()  # not started
    wd.rate_check = lambda now: 1 / 0  # type: ignore[method-assign]
    wd.start()
    try:
        time.sleep(0.15)
        assert wd.running and wd.errors >= 3 and len(stops) >= 3
    finally:
        wd.stop()
    ok = LoopWatchdog(time.monotonic, lambda: None, deadline_s=0.05, check_s=0.01)
    ok.start()
    time.sleep(0.05)
    assert ok.alive() and ok.status()["alive"]
    ok.stop()
    assert not ok.alive()
