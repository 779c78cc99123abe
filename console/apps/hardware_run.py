"""``usv-console run SCENARIO --backend hardware``: the scenario's map and goal, the devices'
world (the real boat, or ``usv-console emulate``), in real time.

The loop is the same :class:`console.runtime.loop.GNCLoop` as on the simulator; only the backend
differs. The report has the keys of DESIGN.md §5; on hardware there is no simulated truth,
so the clearance and the travelled distance come from the *estimated* pose against the
a-priori map (``"truth": false`` in the report says so).
"""

from __future__ import annotations

import contextlib
import gc
import signal
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from console.config import Config
from console.gnc.stack import Mode
from console.io.hardware import HardwareBackend
from console.runtime.loop import GNCLoop, WallClock, set_thread_realtime
from console.runtime.session import Session
from console.apps.runner import REPORT_VERSION, RunResult, _r
from console.runtime.safety import GCPauses, LoopWatchdog, watchdog_priority
from console.missions.scenario import Scenario

READY_TIMEOUT_S = 15.0


def warmup(cfg: Config) -> None:
    """Compile (or load from numba's cache) the planner and the DW before the boat moves, so
    the first plan does not stall the real-time loop."""
    from console.gnc import dwa, planner

    planner.warmup(cfg.planner.neighbours)
    dwa.warmup(cfg.dw, cfg.vessel.hull_radius_m)


class DevicesNotReady(RuntimeError):
    """A configured device did not come up; the message lists each device's state."""


def run_on_hardware(
    scenario: Scenario,
    devices: dict[str, str],
    *,
    config: Config | None = None,
    progress: Callable[[float, float], None] | None = None,
    ready_timeout_s: float = READY_TIMEOUT_S,
    on_tick: Callable[[float, GNCLoop], None] | None = None,
    record: str | Path | None = None,
) -> RunResult:
    """Run ``scenario`` on the devices in real time.

    ``record``: write the run to this MCAP file like ``run_scenario`` does (no ``/pose/truth``:
    the hardware has no simulated truth; device faults are in ``/events``).  The recorder is
    made, and its path checked, before any device is opened.  A :class:`LoopWatchdog` beside
    the loop zeroes the thrusters when the loop misses ``safety.loop_deadline_s``.
    """
    cfg = config or scenario.config
    rec = None
    if record is not None:
        from console.recording.writer import Recorder

        rec = Recorder(record, cfg, run={"scenario": scenario.name, "seed": None,
                                         "backend": "hardware", "devices": dict(devices),
                                         "source": str(scenario.source),
                                         "scenario_raw": scenario.raw,
                                         "time_limit_s": scenario.time_limit_s})
    warmup(cfg)
    with _terminated_like_interrupted():
        return _devices_run(scenario, cfg, devices, ready_timeout_s, progress, on_tick, rec)


@contextlib.contextmanager
def _terminated_like_interrupted():
    """SIGTERM (a service manager, ``kill``) ends the run the way Ctrl-C does: by an
    exception in the loop's thread, so every ``finally`` on the way out commands zero thrust
    and closes the ports; the exit status is 128 + 15. Without it the process died at once
    and the board went neutral only by its own 0.5 s watchdog (issue 17 item 12). Only the
    main thread can take signals; elsewhere (a test's thread) nothing is installed."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: Any) -> None:  # noqa: ARG001
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _devices_run(scenario: Scenario, cfg: Config, devices: dict[str, str],
                 ready_timeout_s: float, progress, on_tick, rec) -> RunResult:
    clock = WallClock()
    backend = HardwareBackend(cfg, clock, lidar=devices.get("lidar") or None,
                              thrusters=devices.get("thrusters") or None,
                              qtm=devices.get("qtm") or None)
    try:
        if not backend.wait_ready(ready_timeout_s):
            states = "; ".join(f"{n}: {d['state']}" + (f" ({d['message']})" if d["message"] else "")
                               for n, d in backend.devices().items())
            raise DevicesNotReady(f"devices not ready after {ready_timeout_s:g} s: {states}")
        return _run(scenario, cfg, backend, clock, progress, on_tick, rec)
    finally:
        backend.close()
        if rec is not None:
            rec.close()  # harmless after _run closed it; finishes the file on a device error


def _run(scenario: Scenario, cfg: Config, backend: HardwareBackend, clock: WallClock,
         progress, on_tick, rec=None) -> RunResult:
    from sim.backend import WallClearance

    # the loop's t = 0 is now: re-base the clock after the (blocking) device start-up
    clock.restart()
    session = Session.build(scenario, backend=backend, clock=clock, config=cfg)
    stack, loop = session.stack, session.loop
    walls = WallClearance(scenario.prior_map)
    hull = cfg.vessel.hull_radius_m
    header = ["t", "x", "y", "psi", "vx", "vy"]
    rows: list[list[float]] = []
    st: dict[str, Any] = {"dist": 0.0, "prev": None, "min_clear": float("inf"), "min_at": 0.0,
                          "planned": None}

    def on_guidance(t: float, lp: GNCLoop) -> None:
        snap = lp.snapshot  # the stack as this tick left it
        nav = snap.nav
        if nav is None or not nav.valid:
            return
        eta = nav.eta
        rows.append([round(t, 4), float(eta[0]), float(eta[1]), float(eta[2]),
                     float(nav.v_xy[0]), float(nav.v_xy[1])])
        if st["prev"] is not None:
            st["dist"] += float(np.hypot(*(eta[:2] - st["prev"])))
        st["prev"] = eta[:2].copy()
        c = walls.distance(eta[:2]) - hull
        if c < st["min_clear"]:
            st["min_clear"], st["min_at"] = c, t
        if snap.route is not None and st["planned"] is None:
            st["planned"] = snap.route.length_m
        if progress is not None:
            progress(t, scenario.time_limit_s)
        if on_tick is not None:
            on_tick(t, lp)

    def should_stop(t: float) -> bool:
        if rec is not None:
            rec.record_control(t, loop)
        return loop.snapshot.mode == Mode.REACHED

    def guidance(t: float, lp: GNCLoop) -> None:
        if rec is not None:
            rec.record_guidance(t, lp)
        on_guidance(t, lp)

    sc = cfg.safety
    watchdog = None
    if sc.enabled:
        def trip(age_s: float) -> None:
            loop.safety.report_external("watchdog", watchdog.trip_message())

        watchdog = LoopWatchdog(lambda: loop.heartbeat, backend.stop, deadline_s=sc.loop_deadline_s,
                                check_s=sc.watchdog_check_s, on_trip=trip,
                                rt_priority=watchdog_priority(cfg.loop.rt_priority),
                                ticks=lambda: loop._k, expected_hz=lambda: cfg.loop.control_hz,
                                min_rate=sc.loop_min_rate, rate_window_s=sc.loop_rate_window_s)
        watchdog.watched = threading.current_thread()
    GCPauses.install()
    gc.freeze()  # see ConsoleRuntime.start: collections scan only what came after start-up
    scheduling = set_thread_realtime(cfg.loop.rt_priority)
    rec_summary = None
    w0 = time.perf_counter()
    try:
        if rec is not None:
            rec.start()
        loop.heartbeat = time.monotonic()
        if watchdog is not None:
            watchdog.start()
            loop.watchdog = watchdog
        stats = loop.run(scenario.time_limit_s, should_stop=should_stop, on_guidance=guidance)
    finally:
        set_thread_realtime(0)
        try:
            backend.command(np.zeros(3))
        except Exception:  # noqa: BLE001 - stopping whatever state the link is in
            backend.stop()
        if watchdog is not None:
            watchdog.stop()
        if rec is not None:
            rec_summary = rec.close()
    wall = time.perf_counter() - w0
    t_end = clock.now()
    mode = stack.mode
    outcome = {Mode.REACHED: "reached_goal", Mode.NO_PATH: "no_path",
               Mode.FAILSAFE: "failsafe"}.get(mode, "time_limit")
    nav = stack.nav
    eta = nav.eta if nav is not None else np.full(3, np.nan)
    goal = scenario.goal
    report: dict[str, Any] = {
        "scenario": scenario.name,
        "seed": None,
        "backend": "hardware",
        "truth": False,
        "devices": backend.devices(),
        "outcome": outcome,
        "reached_goal": outcome == "reached_goal",
        "collided": bool(st["min_clear"] < 0.0),
        "min_clearance_m": _r(st["min_clear"]),
        "min_clearance_at_s": _r(st["min_at"], 3),
        "time_s": _r(t_end, 3),
        "path_length_m": _r(st["dist"]),
        "planned_path_length_m": _r(st["planned"]) if st["planned"] is not None else None,
        "replans": stack.replans,
        "loop_ms": stats.guidance_ms_summary(),
        "overruns": stats.overruns,
        "scheduling": scheduling,
        "wall_s": round(wall, 3),
        "goal_error_m": _r(float(np.hypot(*(eta[:2] - goal)))),
        "final_pose": [_r(eta[0]), _r(eta[1]), _r(eta[2])],
        "time_limit_s": scenario.time_limit_s,
        "ticks": {"control": stats.control_ticks, "guidance": stats.guidance_ticks},
        "events": [{"t": round(e.t, 3), "kind": e.kind, "message": e.message} for e in stack.events],
        "failsafe_stops": stack.failsafe_stops,
        "faults": list(stack.faults),
        "watchdog": watchdog.status() if watchdog is not None else {"running": False},
        "report_version": REPORT_VERSION,
    }
    if rec_summary is not None:
        report["record"] = {"path": rec_summary["path"], "messages": rec_summary["messages"],
                            "dropped": rec_summary["dropped"]}
        if rec_summary["error"]:
            report["record"]["error"] = rec_summary["error"]
    return RunResult(report, header, rows)
