"""The hardware backend over the real protocols against the emulators (issue 7 items 3-5).

Every test here runs in real time: pyserial on ptys for the RPLIDAR and the Arduino board,
the official qtm-rt SDK against the QTM RT server emulator on loopback, all driven by the
simulator (:class:`sim.emulators.world.EmulatedWorld`).
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from console.config import config_from_dict
from console.gnc.stack import GNCStack, Mode
from console.apps.hardware_run import run_on_hardware, warmup
from console.io.hardware import HardwareBackend, HardwareError, parse_qtm_address
from console.io.thrusters import NEUTRAL_US
from console.runtime.loop import GNCLoop, WallClock
from console.apps.runner import run_scenario
from sim.emulators.world import EmulatedWorld
from console.missions.scenario import scenario_from_dict

SHORT = {
    "name": "short-hw", "description": "4 m of open water", "time_limit_s": 40.0,
    "map": {"builtin": "mclab", "known": True},
    "start": {"pose": [2.0, 3.2, 0.0]}, "goal": {"position": [6.0, 3.2]},
}
LONG = dict(SHORT, name="long-hw", time_limit_s=120.0, goal={"position": [20.0, 3.2]})


def _devices(world: EmulatedWorld) -> dict[str, str]:
    host, port = world.qtm_address
    return {"lidar": world.lidar_port, "thrusters": world.thrusters_port, "qtm": f"{host}:{port}"}


class Harness:
    """A hardware backend + stack + loop on the wall clock, stepped in a thread."""

    def __init__(self, world: EmulatedWorld, cfg=None) -> None:
        self.cfg = cfg or world.config
        warmup(self.cfg)
        self.clock = WallClock()
        self.backend = HardwareBackend(self.cfg, self.clock, **_devices(world))
        assert self.backend.wait_ready(15.0), self.backend.devices()
        self.clock._t0 = time.perf_counter()
        self.stack = GNCStack(self.cfg, world.scenario.prior_map)
        self.stack.set_mission(world.scenario.waypoints, 0.0)
        self.loop = GNCLoop(self.stack, self.backend, self.clock, self.cfg)
        self._quit = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self._quit.is_set():
                self.loop.step()
        except BaseException as e:  # noqa: BLE001 - reported by the test
            self.error = e

    def wait_for(self, cond, timeout: float, what: str) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if cond():
                return time.monotonic() - t0
            assert self.error is None, self.error
            time.sleep(0.02)
        raise AssertionError(f"timeout after {timeout} s waiting for {what}; mode "
                             f"{self.stack.mode}, faults {self.stack.faults}, devices "
                             f"{self.backend.devices()}")

    def close(self) -> None:
        self._quit.set()
        self.thread.join(5.0)
        self.backend.close()


@pytest.fixture
def short_world():
    sc = scenario_from_dict(SHORT)
    with EmulatedWorld(sc, seed=1) as w:
        yield w


def _moving(world: EmulatedWorld) -> bool:
    ard = world.arduino
    return ard is not None and any(abs(p - NEUTRAL_US) > 5 for p in ard.pulses)


def test_parse_qtm_address():
    assert parse_qtm_address("127.0.0.1:4000") == ("127.0.0.1", 4000)
    assert parse_qtm_address("qtm.lab") == ("qtm.lab", 22223)
    for bad in ("", "h:0", "h:x", ":80"):
        with pytest.raises(HardwareError):
            parse_qtm_address(bad)


def test_no_device_is_a_clear_error():
    with pytest.raises(HardwareError, match="no device"):
        HardwareBackend(config_from_dict({}), WallClock())


@pytest.mark.slow
def test_mission_on_emulated_hardware_reaches_goal_like_the_simulator(short_world):
    sc = short_world.scenario
    sim = run_scenario(sc, seed=1).report
    hw = run_on_hardware(sc, _devices(short_world)).report
    truth = short_world.truth()
    assert sim["reached_goal"] and hw["reached_goal"], (sim["outcome"], hw["outcome"], hw["events"])
    assert hw["failsafe_stops"] == 0 and hw["faults"] == [], [
        e for e in hw["events"] if e["kind"] not in ("plan", "replan")]
    assert not truth["collided"]
    # the simulated truth behind the devices ended where the sim-backend run ended
    assert np.hypot(*(truth["eta"][:2] - np.array(sim["final_pose"][:2]))) < 0.4
    assert np.hypot(*(truth["eta"][:2] - sc.goal)) < sc.config.los.goal_radius_m + 0.15
    assert abs(hw["time_s"] - sim["time_s"]) < 0.35 * sim["time_s"]
    assert hw["devices"]["lidar"]["samples"] > 50 and hw["devices"]["qtm"]["samples"] > 300


@pytest.mark.slow
def test_hardware_run_records_and_its_watchdog_stops_a_frozen_loop(short_world, tmp_path):
    """``run --backend hardware --record``: the loop freezes once for 1.2 s mid-run; the
    thrusters go neutral on the board, the loop watchdog trips and latches a safety stop,
    the run recovers (``recovery = "healthy"``) and reaches the goal, and the recording
    has the device streams, the events and no simulated truth."""
    from console.recording.reader import McapLog

    sc = short_world.scenario
    frozen: dict[str, float] = {}

    def freeze_once(t: float, lp) -> None:
        if frozen or t < 4.0 or not _moving(short_world):
            return
        t0 = time.monotonic()
        frozen["t"] = t
        while time.monotonic() - t0 < 1.2:  # the loop thread is stuck here
            if "neutral_s" not in frozen and not _moving(short_world):
                frozen["neutral_s"] = time.monotonic() - t0
            time.sleep(0.01)

    out = tmp_path / "hw.mcap"
    rep = run_on_hardware(sc, _devices(short_world), on_tick=freeze_once, record=out).report
    assert frozen and frozen["neutral_s"] < 1.0, frozen
    assert rep["reached_goal"], (rep["outcome"], rep["events"])
    assert rep["watchdog"]["trips"] == 1 and not rep["watchdog"]["running"], rep["watchdog"]
    stops = [e for e in rep["events"] if e["kind"] == "safety_stop"]
    assert len(stops) == 1 and "missed its deadline" in stops[0]["message"], rep["events"]
    # the watchdog says where the loop thread was stuck: in this test's freeze
    assert "the loop thread was in test_hardware.py" in stops[0]["message"], stops[0]
    assert "freeze_once" in stops[0]["message"], stops[0]
    assert not short_world.truth()["collided"]
    log = McapLog(out)
    n = log.topics
    assert rep["record"]["dropped"] == 0 and rep["record"]["messages"]["/scan"] == n["/scan"]
    assert n["/scan"] > 20 and n["/pose/mocap"] > 300 and n["/cmd/thrust"] > 500
    assert n["/pose/truth"] == 0  # the hardware has no simulated truth
    assert log.run["backend"] == "hardware" and log.run["devices"]["qtm"]
    kinds = [e["kind"] for e in log.events()]
    assert "safety_stop" in kinds and "goal_reached" in kinds, kinds


def test_unplugging_the_lidar_stops_the_motors_and_replug_resumes():
    sc = scenario_from_dict(LONG)
    with EmulatedWorld(sc, seed=2) as world:
        h = Harness(world)
        try:
            h.wait_for(lambda: _moving(world) and h.stack.mode == Mode.FOLLOWING, 15, "moving")
            time.sleep(1.0)
            t_unplug = time.monotonic()
            world.unplug("lidar")
            dt = h.wait_for(lambda: not _moving(world), 5.0, "neutral pulses")
            assert h.stack.mode == Mode.FAILSAFE
            assert any(f.startswith("lidar") for f in h.stack.faults), h.stack.faults
            assert h.backend.devices()["lidar"]["state"] == "lost"
            # the motors stay stopped while it is gone
            time.sleep(1.0)
            assert not _moving(world)
            assert dt < h.cfg.navigation.scan_timeout_s + 1.0
            world.replug("lidar")
            h.wait_for(lambda: h.stack.mode == Mode.FOLLOWING and _moving(world), 10.0,
                       "resume after replug")
            assert h.backend.devices()["lidar"]["reconnects"] >= 1
            kinds = [e.kind for e in h.stack.events]
            assert "device_fault" in kinds and "failsafe_stop" in kinds and "failsafe_resume" in kinds
            print(f"LIDAR unplugged -> neutral pulses after {dt:.2f} s "
                  f"(total {time.monotonic() - t_unplug:.1f} s incl. replug)")
        finally:
            h.close()


def test_thruster_board_unplugged_is_a_fault_and_comes_back():
    sc = scenario_from_dict(LONG)
    with EmulatedWorld(sc, seed=3) as world:
        h = Harness(world)
        try:
            h.wait_for(lambda: _moving(world), 15, "moving")
            world.unplug("thrusters")
            h.wait_for(lambda: h.stack.mode == Mode.FAILSAFE, 5.0, "failsafe")
            assert any(f.startswith("thrusters") for f in h.stack.faults)
            # the loop keeps its rate while the link thread retries
            n0 = h.loop._k
            time.sleep(1.0)
            assert h.loop._k - n0 > 35
            world.replug("thrusters")
            h.wait_for(lambda: h.backend.devices()["thrusters"]["state"] == "ok", 10.0,
                       "thruster link back")
            h.wait_for(lambda: h.stack.mode == Mode.FOLLOWING and _moving(world), 10.0, "resume")
        finally:
            h.close()


def test_qtm_disconnect_dead_reckons_then_stops_then_resumes():
    sc = scenario_from_dict(LONG)
    with EmulatedWorld(sc, seed=4) as world:
        h = Harness(world)
        try:
            h.wait_for(lambda: _moving(world) and h.stack.mode == Mode.FOLLOWING, 15, "moving")
            world.unplug("qtm")
            dr = h.cfg.navigation.dead_reckoning_s
            dt = h.wait_for(lambda: h.stack.mode == Mode.FAILSAFE, dr + 3.0, "failsafe")
            assert dt > 0.5 * dr  # dead reckoning first, as on the simulator
            h.wait_for(lambda: not _moving(world), 2.0, "neutral pulses")
            world.replug("qtm")
            h.wait_for(lambda: h.stack.mode == Mode.FOLLOWING and _moving(world), 15.0, "resume")
            assert h.backend.devices()["qtm"]["state"] == "ok"
        finally:
            h.close()


def test_lidar_health_error_is_reported_and_blocks_the_mission(short_world):
    short_world.lidar_emu.health = (2, 0x8001)
    h = None
    clock = WallClock()
    be = HardwareBackend(short_world.config, clock, **_devices(short_world))
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5.0:
            d = be.devices()["lidar"]
            if d["state"] == "error":
                break
            time.sleep(0.05)
        assert d["state"] == "error" and "0x8001" in d["message"], d
        assert any("0x8001" in f for f in be.read().faults)
    finally:
        be.close()
    del h


def test_pwm_motor_mode_and_config_thrust_table(short_world):
    table = [[-2.0, 1200.0], [0.0, 1500.0], [2.0, 1800.0]]
    cfg = config_from_dict({"hardware": {"lidar_motor": "pwm", "lidar_motor_pwm": 700,
                                         "thrust_table": table}}, short_world.config)
    clock = WallClock()
    be = HardwareBackend(cfg, clock, **_devices(short_world))
    try:
        assert be.wait_ready(15.0), be.devices()
        assert short_world.lidar_emu.motor_pwm == 700
        be.command(np.array([1.0, -2.0, 5.0]))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0 and short_world.arduino.pulses != [1650, 1200, 1800]:
            be.command(np.array([1.0, -2.0, 5.0]))
            time.sleep(0.02)
        assert short_world.arduino.pulses == [1650, 1200, 1800]
        # a command that stops coming (the loop died) → zero thrust from the link thread
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0 and short_world.arduino.pulses != [1500] * 3:
            time.sleep(0.02)
        assert short_world.arduino.pulses == [1500] * 3
        assert be.thrusters.stale_zeroed >= 1
    finally:
        be.close()


def test_runtime_switches_sim_to_hardware_and_back(short_world):
    from console.live.runtime import ConsoleRuntime
    from console.apps.server import hardware_factory

    sc = replace(short_world.scenario, time_limit_s=600.0)
    rt = ConsoleRuntime(sc, hardware_factory=hardware_factory(_devices(short_world)))
    rt.start()
    try:
        time.sleep(0.5)
        rt.set_backend("hardware")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 15.0:
            s = rt.snapshot()
            if s.backend == "hardware" and s.devices and all(
                    d["state"] == "ok" for d in s.devices.values()):
                break
            time.sleep(0.1)
        assert s.backend == "hardware", s.message
        assert set(s.devices) == {"lidar", "thrusters", "qtm"}
        with pytest.raises(Exception, match="real time"):
            rt.set_speed(5.0)
        rt.set_backend("sim")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5.0 and rt.snapshot().backend != "sim":
            time.sleep(0.05)
        assert rt.snapshot().backend == "sim"
        assert rt.snapshot().devices == {}
        assert rt.error is None
    finally:
        rt.shutdown()


def test_lidar_that_stops_sending_is_lost_and_stops_the_motors():
    sc = scenario_from_dict(LONG)
    with EmulatedWorld(sc, seed=5) as world:
        h = Harness(world)
        try:
            h.wait_for(lambda: _moving(world) and h.stack.mode == Mode.FOLLOWING, 15, "moving")
            world.lidar_emu.scanning = False  # the device stays plugged in but goes quiet
            dt = h.wait_for(lambda: h.stack.mode == Mode.FAILSAFE, 5.0, "failsafe")
            assert dt <= max(h.cfg.hardware.lidar_timeout_s, h.cfg.navigation.scan_timeout_s) + 1.0
            h.wait_for(lambda: not _moving(world), 1.0, "neutral pulses")
            # the driver re-opens the port and restarts the scan by itself
            h.wait_for(lambda: h.stack.mode == Mode.FOLLOWING and _moving(world), 10.0, "resume")
        finally:
            h.close()


def _fifo_priority(th: threading.Thread) -> int:
    """The SCHED_FIFO priority of a running thread (0 when it runs at normal priority)."""
    import os

    tid = th.native_id
    if os.sched_getscheduler(tid) != os.SCHED_FIFO:
        return 0
    return os.sched_getparam(tid).sched_priority


def test_device_and_emulator_threads_run_just_below_the_loop():
    """An overloaded SCHED_FIFO loop must not starve the threads that feed it (the
    motion-capture stream went stale under load, docs/reliability.md §6): every device
    thread of the backend and every thread of the emulated world runs one priority below
    the loop; with the loop at normal priority they all stay normal."""
    import os

    from console.clocks import set_thread_realtime

    probe = set_thread_realtime(1)
    set_thread_realtime(0)
    if not probe.startswith("fifo"):
        pytest.skip(f"this system refuses SCHED_FIFO: {probe}")
    sc = scenario_from_dict(SHORT)
    for loop_prio, want in ((10, 9), (0, 0)):
        cfg = replace(sc.config, loop=replace(sc.config.loop, rt_priority=loop_prio))
        with EmulatedWorld(sc, cfg, seed=0) as world:
            backend = HardwareBackend(cfg, WallClock(), **_devices(world))
            try:
                assert backend.wait_ready(15.0), backend.devices()
                threads = {
                    "world": world._thread, "lidar emulator": world.lidar_emu._thread,
                    "arduino emulator": world.arduino._thread, "qtm emulator": world.qtm._thread,
                    "lidar reader": backend.lidar.thread,
                    "thruster writer": backend.thrusters.thread,
                    "qtm client": backend.mocap.client._thread,
                }
                got = {k: _fifo_priority(th) for k, th in threads.items()}
                assert got == {k: want for k in threads}, (loop_prio, got)
                assert os.sched_getscheduler(0) != os.SCHED_FIFO  # the caller is untouched
            finally:
                backend.close()


@pytest.mark.slow
def test_sigterm_zeroes_the_thrusters_before_the_hardware_run_exits(tmp_path):
    """``usv-console run --backend hardware`` ended by SIGTERM (a service manager, kill)
    commands neutral pulses itself, at once, before the process goes: the board's own 0.5 s
    watchdog is not what stops the boat (issue 17 item 12)."""
    import os
    import signal
    import subprocess
    import sys

    from _helpers import REPO_ROOT

    sc = scenario_from_dict(LONG)
    path = tmp_path / "long.toml"
    path.write_text('name = "long-hw"\ntime_limit_s = 120.0\n[map]\nbuiltin = "mclab"\n'
                    'known = true\n[start]\npose = [2.0, 3.2, 0.0]\n[goal]\n'
                    'position = [20.0, 3.2]\n')
    with EmulatedWorld(sc, seed=3) as world:
        d = _devices(world)
        env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
        proc = subprocess.Popen(
            [sys.executable, "-m", "console", "run", str(path), "--backend", "hardware",
             "--lidar", d["lidar"], "--thrusters", d["thrusters"], "--qtm", d["qtm"]],
            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            t0 = time.monotonic()
            while not _moving(world) and time.monotonic() - t0 < 120 and proc.poll() is None:
                time.sleep(0.02)
            assert _moving(world), proc.communicate(timeout=10)
            time.sleep(1.0)  # under way
            assert _moving(world)
            timeouts0 = world.arduino.timeouts
            proc.send_signal(signal.SIGTERM)
            t_sig = time.monotonic()
            while _moving(world) and time.monotonic() - t_sig < 5.0:
                time.sleep(0.005)
            neutral_s = time.monotonic() - t_sig
            rc = proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert not _moving(world)
        # neutral by the host's command, not by the board timing out on a dead host
        assert world.arduino.timeouts == timeouts0, (neutral_s, world.arduino.timeout_times)
        assert neutral_s < 0.4, neutral_s
        assert rc == 128 + signal.SIGTERM, (rc, proc.stderr.read().decode()[-2000:])
