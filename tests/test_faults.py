"""Fault injection in the closed loop (issue 10 item 4): each fault ends in zero thrust within a
stated time, and the time is measured (printed; the figures are in docs/reliability.md).

Console runtime on the simulator in real time (speed 1) for the faults measured in wall time
(the loop thread raises, hangs, or its clock freezes); the headless loop on simulated time for
the ones measured in loop time; and the emulated hardware (ptys) for a dropped thruster link,
where the Arduino's own watchdog has to act."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from _helpers import sim_loop

from console.config import config_from_dict
from console.gnc.dwa import DynamicWindow
from console.gnc.stack import GNCStack, Mode
from console.runtime.loop import GNCLoop
from console.live.runtime import ConsoleRuntime
from console.missions.scenario import load_scenario, scenario_from_dict

FIGURES: dict[str, float] = {}


def _report(name: str, value: float, unit: str = "s") -> None:
    FIGURES[name] = value
    print(f"fault {name}: zero thrust after {value:.3f} {unit}")


def _zero(f) -> bool:
    return bool(np.all(np.asarray(f) == 0.0))


def _wait_zero(get_f, timeout: float) -> float:
    """Wall seconds until ``get_f()`` is all zero (polled every 0.5 ms)."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        if _zero(get_f()):
            return time.perf_counter() - t0
        time.sleep(0.0005)
    raise AssertionError(f"thrust not zero after {timeout} s: {get_f()}")


@pytest.fixture
def moving_rt():
    """The console on the simulator, real time, the vessel under way."""
    rt = ConsoleRuntime("open-water", speed=1.0)
    rt.start()
    try:
        rt.wait_for(lambda s: s.mode == "following" and s.t > 1.5
                    and np.any(rt.backend.f_cmd != 0), 15)
        yield rt
    finally:
        rt.shutdown()


def _kinds(rt) -> list[str]:
    return [e.kind for e in rt.stack.events]


# ------------------------------------------------------------------ console, wall time
def test_sensor_read_raises_zero_thrust_at_once(moving_rt):
    rt = moving_rt

    def dead():
        raise OSError("sensor thread died")

    rt.backend.read = dead
    dt = _wait_zero(lambda: rt.backend.f_cmd, 1.0)
    _report("sensor read raises (console)", dt)
    assert dt < 0.1
    rt.wait_for(lambda s: not s.health["loop"]["ok"], 5)
    s = rt.snapshot()
    assert "sensor thread died" in s.message
    assert any(e.kind == "safety_stop" and "OSError" in e.message for e in s.events)
    time.sleep(0.2)
    assert _zero(rt.backend.f_cmd)


def test_dw_raises_zero_thrust_within_a_guidance_period(moving_rt, monkeypatch):
    rt = moving_rt

    def broken(self, **kw):
        raise FloatingPointError("injected DW fault")

    monkeypatch.setattr(DynamicWindow, "evaluate", broken)
    dt = _wait_zero(lambda: rt.backend.f_cmd, 2.0)
    _report("DW raises (console)", dt)
    period = rt.config.loop.guidance_period_s
    assert dt < period + 0.1
    rt.wait_for(lambda s: not s.health["loop"]["ok"], 5)
    assert "injected DW fault" in rt.snapshot().message


def test_frozen_clock_watchdog_zeroes_then_the_loop_recovers(moving_rt):
    rt = moving_rt
    sc = rt.config.safety
    thaw = threading.Event()
    real = rt.clock.sleep_until

    def frozen(t):
        thaw.wait(10.0)

    t0 = time.perf_counter()
    rt.clock.sleep_until = frozen
    dt = _wait_zero(lambda: rt.backend.f_cmd, 3.0)
    _report("frozen clock / hung loop (console watchdog)", dt)
    # the heartbeat is at most one tick old when the clock freezes
    assert dt <= sc.loop_deadline_s + 3 * sc.watchdog_check_s + 0.05
    wd = rt._watchdog
    assert wd is not None and wd.trips == 1
    time.sleep(0.3)
    assert _zero(rt.backend.f_cmd)  # held while the loop is stuck
    rt.clock.sleep_until = real
    thaw.set()
    # the loop is back: the stop is latched, then released after the healthy interval
    rt.wait_for(lambda s: s.health["safety"]["latched"], 5)
    s = rt.wait_for(lambda s: not s.health["safety"]["latched"]
                    and np.any(rt.backend.f_cmd != 0), 10)
    kinds = _kinds(rt)
    assert "safety_stop" in kinds and "safety_resume" in kinds
    stop = next(e for e in rt.stack.events if e.kind == "safety_stop")
    assert "deadline" in stop.message
    assert s.health["safety"]["watchdog_trips"] == 1
    print(f"frozen for {time.perf_counter() - t0:.2f} s in all")


def test_thruster_command_raises_the_watchdog_still_stops(moving_rt):
    rt = moving_rt
    be = rt.backend

    def link_gone(thrust):
        raise OSError("thruster link gone")

    be.command = link_gone
    dt = _wait_zero(lambda: be.f_cmd, 2.0)
    _report("thruster command raises (console)", dt)
    assert dt < 0.1
    rt.wait_for(lambda s: not s.health["loop"]["ok"], 5)


# ------------------------------------------------------------------ headless, loop time
def _headless(name="open-water", seed=0, cfg=None):
    sc = load_scenario(name)
    loop, stack, be, clock = sim_loop(sc, cfg, seed=seed)
    while clock.now() < 5.0:
        loop.step()
    assert stack.mode == Mode.FOLLOWING and not _zero(be.f_cmd)
    return sc, be, stack, loop


def _steps_to_zero(loop, be, limit_s: float) -> float:
    t0 = loop.clock.now()
    while loop.clock.now() - t0 < limit_s:
        loop.step()
        if _zero(be.f_cmd):
            return loop.clock.now() - t0
    raise AssertionError(f"thrust not zero within {limit_s} s of loop time")


def test_nan_thrust_is_zeroed_in_the_same_tick():
    _, be, stack, loop = _headless()
    stack.control = lambda t: np.array([np.nan, 1.0, 0.0])
    t, _ = loop.step()
    assert _zero(be.f_cmd)
    _report("NaN thrust (headless, loop time)", 0.0)
    ev = [e for e in stack.events if e.kind == "safety_stop"]
    assert ev and ev[-1].t == pytest.approx(t) and "thrust command" in ev[-1].message
    stack.control = lambda t: np.array([0.0, 40.0, 0.0])  # out of range
    for _ in range(100):
        loop.step()
        assert _zero(be.f_cmd)


def test_lidar_without_scans_failsafe_within_the_scan_timeout():
    _, be, stack, loop = _headless()
    real = be.read

    def no_scans():
        return dataclasses.replace(real(), scan=None, scan_new=False)

    be.read = no_scans
    dt = _steps_to_zero(loop, be, 5.0)
    _report("LIDAR delivers no scans (headless, loop time)", dt)
    timeout = stack.config.navigation.scan_timeout_s
    assert timeout - 0.2 <= dt <= timeout + 2 * loop.dt_control
    assert stack.mode == Mode.FAILSAFE
    assert any(e.kind == "failsafe_stop" and "lidar" in e.message for e in stack.events)
    # a map change during the stop (zones, an obstacle from the console) re-plans the mission
    # without leaving the failsafe: it used to set WAITING, and the next guidance tick planned
    # and drove for a tick before the fault stopped it again
    stack.replan_mission(loop.clock.now())
    assert stack.mode == Mode.FAILSAFE
    for _ in range(2 * loop.guidance_every):
        loop.step()
        assert stack.mode == Mode.FAILSAFE and _zero(be.f_cmd)
    assert sum(e.kind == "failsafe_stop" for e in stack.events) == 1


def test_dw_raises_in_the_headless_loop_ends_with_zero_thrust(monkeypatch):
    _, be, stack, loop = _headless()

    def broken(self, **kw):
        raise RuntimeError("injected DW fault")

    monkeypatch.setattr(DynamicWindow, "evaluate", broken)
    with pytest.raises(RuntimeError, match="injected"):
        loop.run(60.0)
    assert _zero(be.f_cmd)


def test_all_position_sources_lost_stop_after_dead_reckoning():
    cfg = config_from_dict({})
    _, be, stack, loop = _headless(cfg=cfg)
    real = be.read

    def blind():
        return dataclasses.replace(real(), pose=None, pose_new=False, slam_pose=None,
                                   slam_new=False)

    be.read = blind
    dt = _steps_to_zero(loop, be, 10.0)
    _report("every position source gone (headless, loop time)", dt)
    dr = cfg.navigation.dead_reckoning_s
    assert dr - 0.5 <= dt <= dr + 0.5
    assert stack.mode == Mode.FAILSAFE


# ------------------------------------------------------------------ emulated hardware
def test_dropped_thruster_link_board_watchdog_zeroes_the_motors():
    from console.apps.hardware_run import warmup
    from console.io.hardware import HardwareBackend
    from console.io.thrusters import NEUTRAL_US
    from console.runtime.loop import WallClock
    from sim.emulators.world import EmulatedWorld

    sc = scenario_from_dict({
        "name": "fault-hw", "time_limit_s": 60.0, "map": {"builtin": "mclab", "known": True},
        "start": {"pose": [2.0, 3.2, 0.0]}, "goal": {"position": [12.0, 3.2]}})
    with EmulatedWorld(sc, seed=1) as world:
        cfg = world.config
        warmup(cfg)
        clock = WallClock()
        host, port = world.qtm_address
        be = HardwareBackend(cfg, clock, lidar=world.lidar_port, thrusters=world.thrusters_port,
                             qtm=f"{host}:{port}")
        quit_ = threading.Event()
        errors: list[BaseException] = []
        try:
            assert be.wait_ready(15.0), be.devices()
            clock._t0 = time.perf_counter()
            stack = GNCStack(cfg, sc.prior_map)
            stack.set_mission(sc.waypoints, 0.0)
            loop = GNCLoop(stack, be, clock, cfg)

            def run():
                try:
                    while not quit_.is_set():
                        loop.step()
                except BaseException as e:  # noqa: BLE001 - reported below
                    errors.append(e)

            th = threading.Thread(target=run, daemon=True)
            th.start()
            board = world.arduino

            def moving():
                return any(abs(p - NEUTRAL_US) > 5 for p in board.pulses)

            t0 = time.monotonic()
            while not (moving() and stack.mode == Mode.FOLLOWING):
                assert time.monotonic() - t0 < 20, (stack.mode, be.devices())
                time.sleep(0.02)
            time.sleep(0.5)
            # the link drops: nothing the host sends reaches the board any more
            board._parse_byte = lambda b: None
            t_drop = time.monotonic()
            while moving():
                assert time.monotonic() - t_drop < 3.0
                time.sleep(0.001)
            dt = time.monotonic() - t_drop
            _report("thruster link dropped (emulated board watchdog)", dt)
            assert board.watchdog_s - 0.05 <= dt <= board.watchdog_s + 0.1
            assert board.timeouts == 1
            # the host sees the link go too: a device fault, the failsafe
            while stack.mode != Mode.FAILSAFE:
                assert time.monotonic() - t_drop < 5.0, be.devices()
                time.sleep(0.02)
            print(f"host failsafe after {time.monotonic() - t_drop:.2f} s: {stack.faults}")
            assert any(f.startswith("thrusters") for f in stack.faults)
            assert not errors
        finally:
            quit_.set()
            be.close()


# ------------------------------------------------------------------ a planner about to hit something
@pytest.mark.parametrize("speed", [0.2, 0.6])
def test_blind_planner_driving_at_an_obstacle_is_stopped_short_of_it(speed):
    """The planner's output is replaced by a constant velocity straight at an unknown box
    (a planner bug); the collision monitor alone keeps the hull off it."""
    from console.gnc.stack import GuidanceOutput

    sc = scenario_from_dict({
        "name": "blind", "time_limit_s": 60.0, "map": {"builtin": "mclab", "known": True},
        "start": {"pose": [2.0, 3.2, 0.0]}, "goal": {"position": [12.0, 3.2]},
        "obstacles": [{"kind": "box", "center": [6.0, 3.2], "size": [0.4, 2.0]}]})
    cfg = sc.config
    loop, stack, be, clock = sim_loop(sc)
    vel = np.array([speed, 0.0])

    def blind(t):
        stack.mode = Mode.FOLLOWING
        stack.guidance = GuidanceOutput(t, Mode.FOLLOWING, vel, 0.0)

    stack.guidance_tick = blind
    t_stop = None
    while clock.now() < 40.0:
        loop.step()
        assert not be.collided, be.min_clearance_m
        if t_stop is None and loop.safety.latched:
            t_stop = clock.now()
    assert t_stop is not None
    assert be.min_clearance_m > 0.05
    assert be.state.eta[0] < 6.0 - 0.2 - cfg.vessel.hull_radius_m
    assert any(e.kind == "safety_stop" and "collision monitor" in e.message for e in stack.events)
    FIGURES[f"blind planner at {speed} m/s: min clearance"] = be.min_clearance_m
    print(f"blind planner at {speed} m/s: stopped at t={t_stop:.2f} s, min clearance "
          f"{be.min_clearance_m:.3f} m, {loop.safety.stops} stop(s)")


def test_a_limping_loop_is_stopped_then_released_when_it_recovers(moving_rt):
    """Issue 17 item 14: a sensor read that takes 0.15 s makes the loop tick at ~6 Hz of 50,
    with a heartbeat never older than the 0.5 s deadline: before, nothing tripped. The rate
    rule zeroes the thrust and latches the stop; at full rate again the latch ends."""
    rt = moving_rt
    real = rt.backend.read
    slow = threading.Event()
    slow.set()

    def limping():
        if slow.is_set():
            time.sleep(0.15)
        return real()

    rt.backend.read = limping
    dt = _wait_zero(lambda: rt.backend.f_cmd, 4.0)
    _report("loop limping at ~6 Hz (console watchdog rate rule)", dt)
    s = rt.wait_for(lambda s: s.health["safety"]["latched"], 5)
    assert "ticks/s of the 50 expected" in s.health["safety"]["reason"]
    assert rt._watchdog.trips == 1 and rt._watchdog.last_trip_age_s < 0.5
    slow.clear()
    rt.wait_for(lambda s: not s.health["safety"]["latched"] and np.any(rt.backend.f_cmd != 0),
                10)


def test_a_dead_watchdog_holds_the_thrusters_at_zero(moving_rt):
    """Nothing checked that the watchdog thread is alive: the loop now does, every tick."""
    rt = moving_rt
    rt._watchdog.stop()  # the thread ends as if it had died; the loop still expects it
    dt = _wait_zero(lambda: rt.backend.f_cmd, 3.0)
    _report("watchdog thread dead (loop guard)", dt)
    s = rt.wait_for(lambda s: s.health["safety"]["latched"], 5)
    assert "watchdog is not running" in s.health["safety"]["reason"]
    assert s.health["safety"]["watchdog"]["alive"] is False
    time.sleep(1.5)  # longer than the healthy interval: still held while the cause lasts
    assert _zero(rt.backend.f_cmd) and rt.snapshot().health["safety"]["latched"]
