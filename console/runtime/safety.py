"""The safety layer: a last line of defence that does not trust the planner (issue 10 item 1).

Two parts, both independent of A*, LOS and the Dynamic Window:

* :class:`SafetyMonitor`, pure (no threads, no I/O): every thrust command passes through
  :meth:`SafetyMonitor.filter` between the controller and the backend
  (``console/runtime/loop.py``). It

  - zeroes a command that is not three finite numbers within ±(``vessel.thrust_max_n`` +
    ``safety.thrust_margin_n``) — a controller bug must not reach the motors;
  - zeroes the command while the navigation has no valid estimate (the stack does so too;
    this is the second, independent check);
  - runs a *collision monitor* in the spirit of Nav2's ``collision_monitor`` (its
    "approach" model with a stop and a slowdown action): the hull is swept along the path
    the current velocity and the acceleration the command asks for (force / mass, damping
    neglected) give over the next ``horizon_s`` seconds, and checked against the points of
    the newest laser scan.  A point that the sweep brings nearer than
    ``stop_clearance_m`` (hull to point) is a stop: the surge/sway force is replaced by a
    braking force against the velocity (or zero thrust, ``stop_action = "zero"``) and the stop
    *latches*.  Nearer than ``slow_clearance_m``: the force along the velocity is limited so
    that the speed falls to ``slow_speed_mps``; the steering part of the command is kept.
    Only approaching points count, so a vessel that moves away from an obstacle (or stands
    still next to one with no command towards it) is never held, while a command that keeps
    pushing towards an obstacle keeps a stop latched (no creeping closer stop by stop);
  - latches every stop (bad command, collision, a loop that missed its deadline reported by
    the :class:`LoopWatchdog`): thrust stays zero until the recovery the config asks for —
    ``recovery = "healthy"``: ``healthy_s`` seconds without any reason to stop;
    ``"operator"``: :meth:`SafetyMonitor.request_clear` (the console's *resume*).

  Every stop, slowdown and recovery is an :class:`~console.gnc.types.Event`
  (``safety_stop``, ``safety_slow``, ``safety_resume``) with the reason; the loop moves them
  into the stack's event list (snapshot, report, console) and they are logged on the
  ``console.runtime.safety`` logger.

* :class:`LoopWatchdog`, a thread for the console and hardware runtimes: the loop cannot
  stop the motors when it is stuck itself (a hung device call, a frozen clock, an endless
  computation), so a separate thread zeroes the backend's thrust (``backend.stop()``) once
  the loop's heartbeat is older than ``loop_deadline_s``, and reports the trip to the monitor,
  which then latches.

Parameters: :class:`console.config.SafetyConfig`. Figures: ``docs/reliability.md``.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import sys
import threading
import time
import traceback
from collections import deque
from typing import Any, Callable

import numba
import numpy as np

from console.clocks import start_thread
from console.config import Config
from console.gnc.control import ThrustAllocator
from console.gnc.types import Event, Scan, SensorFrame

_F64 = np.dtype(np.float64)

log = logging.getLogger("console.runtime.safety")

OK = "ok"
SLOW = "slow"
STOP = "stop"
LATCHED = "latched"

_SLOW_EVENT_EVERY_S = 2.0
"""A new ``safety_slow`` event at most this often (the zone is entered and left often)."""


class SafetyMonitor:
    """Filters each thrust command before the backend; see the module docstring."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.cfg = config.safety
        self.hull_m = float(config.vessel.hull_radius_m)
        self.f_max = float(config.vessel.thrust_max_n)
        self.mass_kg = float(config.vessel.mass_kg[0])
        self.range_max_m = float(config.lidar.range_max_m)
        self.allocator = ThrustAllocator(config.vessel)
        self._T = self.allocator.T
        self._tau = np.linspace(0.0, self.cfg.horizon_s, 21)
        warmup()
        self._external: deque[tuple[str, str]] = deque()
        self._clear_requested = False
        self.zone_source: Callable[[], tuple] | None = None
        """``() -> zones`` (console/gnc/zones.py): the keep-out zones the sweep must not take
        the hull into (console/runtime/session.py hands it the stack's zones)."""
        self._zone_key: tuple | None = None
        self._zone_polys: list[tuple[Any, tuple[float, float, float, float]]] = []
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the scan, the latch and the counters (a new scenario)."""
        self._points = np.zeros((0, 2))
        self._points_t = -math.inf
        self.latched: str = ""
        """Reason of the latched stop ("" = not latched)."""
        self.latched_kind = ""
        self.latched_at: float | None = None
        self._healthy_since: float | None = None
        self.state = OK
        self.events: list[Event] = []
        self.stops = 0
        self.slows = 0
        self.invalid_commands = 0
        self.watchdog_trips = 0
        self.recoveries = 0
        self.zone_stops = 0
        """Stops for a predicted breach of a keep-out zone."""
        self.zone_clearance_m = math.inf
        """Predicted hull clearance to the nearest keep-out zone of the last tick [m]."""
        self.predicted_clearance_m = math.inf
        """Predicted hull clearance of the last tick (inf: nothing approached)."""
        self.min_predicted_clearance_m = math.inf
        self.monitor_ms_max = 0.0
        self._monitor_ms_sum = 0.0
        self._monitor_n = 0
        self._last_slow_event_t = -math.inf
        self._external.clear()
        self._clear_requested = False

    def report_external(self, kind: str, message: str) -> None:
        """Thread-safe: a stop found outside the loop (the :class:`LoopWatchdog`). It latches
        at the loop's next tick."""
        self._external.append((str(kind), str(message)))

    def request_clear(self) -> None:
        """Thread-safe: the operator's recovery (the console's *resume*); applied at the next
        tick. Clears a latched stop whatever ``recovery`` says."""
        self._clear_requested = True

    def pop_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

    def status(self) -> dict[str, Any]:
        """For the snapshot's ``health["safety"]``."""
        pc = self.predicted_clearance_m
        mp = self.min_predicted_clearance_m
        return {
            "ok": self.state in (OK, SLOW),
            "state": self.state,
            "latched": bool(self.latched),
            "reason": self.latched,
            "recovery": self.cfg.recovery,
            "stops": self.stops,
            "slows": self.slows,
            "invalid_commands": self.invalid_commands,
            "watchdog_trips": self.watchdog_trips,
            "recoveries": self.recoveries,
            "zone_stops": self.zone_stops,
            "predicted_clearance_m": round(pc, 4) if math.isfinite(pc) else None,
            "min_predicted_clearance_m": round(mp, 4) if math.isfinite(mp) else None,
            "monitor_ms_max": round(self.monitor_ms_max, 4),
            "monitor_ms_mean": round(self._monitor_ms_sum / self._monitor_n, 4)
            if self._monitor_n else 0.0,
        }

    # ----------------------------------------------------------------- events
    def _event(self, t: float, kind: str, message: str) -> None:
        self.events.append(Event(float(t), kind, message))
        if kind == "safety_stop":
            log.warning("t=%.2f s: %s", t, message)
        else:
            log.info("t=%.2f s: %s", t, message)

    def _latch(self, t: float, kind: str, reason: str) -> None:
        self._healthy_since = None
        if self.latched:
            return  # the same stop goes on; the first reason stays
        self.latched = reason
        self.latched_kind = kind
        self.latched_at = float(t)
        self.stops += 1
        how = ("resume needs the operator" if self.cfg.recovery == "operator"
               else f"resumes after {self.cfg.healthy_s:g} s without a reason to stop")
        self._event(t, "safety_stop", f"safety stop: {reason} ({how})")

    def _release(self, t: float, why: str) -> None:
        self._event(t, "safety_resume", f"safety stop cleared ({why}): {self.latched}")
        self.latched = ""
        self.latched_kind = ""
        self.latched_at = None
        self._healthy_since = None
        self.recoveries += 1

    # ----------------------------------------------------------------- scan
    def update_scan(self, frame: SensorFrame | None, nav: Any) -> None:
        """Keep the newest scan's returns as world points (the pose of the navigation at the
        scan), for the collision monitor."""
        if frame is None or not frame.scan_new or frame.scan is None:
            return
        if nav is None or not getattr(nav, "valid", False):
            return
        scan = Scan.of(frame.scan, self.config.lidar, frame.scan_t)
        if scan.n == 0:
            self._points = np.zeros((0, 2))
            return
        eta = np.asarray(nav.eta, dtype=float)
        self._points = scan.points(eta, scan.within(self.cfg.min_range_m, self.range_max_m))
        t = frame.scan_t if math.isfinite(frame.scan_t) else frame.t
        self._points_t = float(t)

    def predicted_clearance(self, pos: np.ndarray, v_xy: np.ndarray, t: float | None = None,
                            accel_xy: np.ndarray | None = None) -> tuple[float, float]:
        """(clearance, time) of the nearest approach of the swept hull to a scan point.

        The hull centre moves on ``pos + v τ + ½ a τ²`` for τ in [0, horizon_s] (``a``: the
        acceleration the command asks for, none by default), sampled every horizon/20; the
        nearest distance of a scan point to that sweep minus the hull radius is the
        clearance, reached at the returned time. ``(inf, inf)`` when nothing approaches: no
        fresh scan, a sweep shorter than ``still_mps`` · horizon (standing still: velocity
        noise next to an obstacle must not hold a stop), or a sweep that gets no nearer to
        the points than the hull is now, by that much (moving away, sliding along a wall)."""
        v = np.asarray(v_xy, dtype=float)
        p = np.asarray(pos, dtype=float)
        if accel_xy is None:
            ax = ay = 0.0
            has_acc = False
        else:
            a = np.asarray(accel_xy, dtype=float)
            ax, ay, has_acc = float(a[0]), float(a[1]), True
        return self._predicted(float(p[0]), float(p[1]), float(v[0]), float(v[1]), t,
                               has_acc, ax, ay)

    def _predicted(self, px: float, py: float, vx: float, vy: float, t: float | None,
                   has_acc: bool, ax: float, ay: float) -> tuple[float, float]:
        """:meth:`predicted_clearance` with its arguments as floats."""
        pts = self._points
        if pts.shape[0] == 0:
            return math.inf, math.inf
        if t is not None and t - self._points_t > self.cfg.scan_max_age_s:
            return math.inf, math.inf
        if pts.dtype != _F64 or not pts.flags.c_contiguous:  # (scan.points' are)
            pts = np.ascontiguousarray(pts, dtype=float)
        clr, at = _sweep_clearance(pts, px, py, vx, vy,
                                   has_acc, ax, ay, self._tau, self.hull_m,
                                   float(self.cfg.slow_clearance_m),
                                   float(self.cfg.still_mps * self.cfg.horizon_s))
        return clr, at

    def _zone_breach(self, pos: np.ndarray, v: np.ndarray, fc: np.ndarray | None,
                     psi: float) -> str:
        """Why the sweep breaches a keep-out zone ("" if it does not): the hull swept along
        the velocity and the commanded acceleration over ``horizon_s`` (as the collision
        monitor) would overlap the zone, and gets nearer to it than the hull is now (moving
        out of a zone, or along it, is never held). Not while the vessel stands still."""
        zones = self.zone_source()
        if zones != self._zone_key:
            self._zone_key = zones
            self._zone_polys = _keep_out_polys(zones)
        self.zone_clearance_m = math.inf
        if not self._zone_polys:
            return ""
        acc = np.zeros(2)
        if fc is not None:
            tau = self._T @ fc
            c, s = math.cos(psi), math.sin(psi)
            acc = np.array([c * tau[0] - s * tau[1], s * tau[0] + c * tau[1]]) / self.mass_kg
        h = self.cfg.horizon_s
        reach = math.hypot(v[0], v[1]) * h + 0.5 * math.hypot(acc[0], acc[1]) * h * h + self.hull_m
        near = [(z, b) for z, b in self._zone_polys if not (
            pos[0] + reach < b[0] or pos[0] - reach > b[1] or pos[1] + reach < b[2]
            or pos[1] - reach > b[3])]
        if not near:
            return ""
        tt = self._tau[:, None]
        sweep = pos[None, :] + v[None, :] * tt + 0.5 * acc[None, :] * tt * tt   # (21, 2)
        span = float(np.max(np.hypot(*(sweep - pos).T)))
        still = self.cfg.still_mps * h
        if not span >= still:
            return ""
        for z, _ in near:
            ins, d = z.inside_and_distance(sweep)
            d = np.where(ins, -d, d) - self.hull_m                               # hull clearance
            k = int(np.argmin(d))
            self.zone_clearance_m = min(self.zone_clearance_m, float(d[k]))
            if d[k] < 0.0 and d[k] < d[0] - still:
                return (f"keep-out zone{f' {z.name!r}' if z.name else ''}: the hull would enter "
                        f"it in {self._tau[k]:.2f} s at {float(np.hypot(*v)):.2f} m/s "
                        f"(predicted clearance {d[k]:.3f} m, now {d[0]:.3f} m)")
        return ""

    # ----------------------------------------------------------------- forces
    def _world_to_body(self, fx: float, fy: float, psi: float) -> tuple[float, float]:
        c, s = math.cos(psi), math.sin(psi)
        return c * fx + s * fy, -s * fx + c * fy

    def _with_force(self, f_ctrl: np.ndarray, force_world: np.ndarray, psi: float) -> np.ndarray:
        """The controller's yaw moment with ``force_world`` [N] as the surge/sway force."""
        tau = self._T @ f_ctrl
        bx, by = self._world_to_body(float(force_world[0]), float(force_world[1]), psi)
        return self.allocator.allocate(np.array([bx, by, tau[2]]))

    def _brake(self, f_ctrl: np.ndarray | None, v: np.ndarray, psi: float) -> np.ndarray:
        speed = float(np.hypot(v[0], v[1]))
        if self.cfg.stop_action == "zero" or speed < self.cfg.still_mps or f_ctrl is None:
            return np.zeros(3)
        force = -self.mass_kg * np.asarray(v[:2], dtype=float) / self.cfg.brake_time_s
        return self._with_force(np.zeros(3), force, psi)

    def _limit_speed(self, f_ctrl: np.ndarray, v: np.ndarray, psi: float) -> np.ndarray:
        """Keep the steering (force across the velocity), cap the push along it so the speed
        falls to ``slow_speed_mps``."""
        speed = float(np.hypot(v[0], v[1]))
        vmax = self.cfg.slow_speed_mps
        if speed <= vmax:
            return f_ctrl
        u = np.asarray(v[:2], dtype=float) / speed
        tau = self._T @ f_ctrl
        c, s = math.cos(psi), math.sin(psi)
        fw = np.array([c * tau[0] - s * tau[1], s * tau[0] + c * tau[1]])
        along = float(fw @ u)
        cap = -self.mass_kg * (speed - vmax) / self.cfg.brake_time_s
        if along <= cap:
            return f_ctrl
        fw = fw + (cap - along) * u
        return self._with_force(f_ctrl, fw, psi)

    # ----------------------------------------------------------------- the filter
    def filter(self, t: float, f: Any, nav: Any, frame: SensorFrame | None = None) -> np.ndarray:
        """The thrust to command (3,) [N] for the controller's ``f`` at loop time ``t``."""
        cfg = self.cfg
        if not cfg.enabled:
            return f
        self.update_scan(frame, nav)
        while self._external:
            kind, msg = self._external.popleft()
            if kind == "watchdog":
                self.watchdog_trips += 1
            self._latch(t, kind, msg)
        if self._clear_requested:
            self._clear_requested = False
            if self.latched:
                self._release(t, "operator")
        healthy = True
        try:
            fc = f if type(f) is np.ndarray and f.dtype == _F64 else np.asarray(f, dtype=float)
            good = fc.shape == (3,)
            if good:
                a0, a1, a2 = fc.tolist()
                good = math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2) and \
                    max(abs(a0), abs(a1), abs(a2)) <= self.f_max + cfg.thrust_margin_n
        except (TypeError, ValueError):
            fc, good = None, False
        if not good:
            self.invalid_commands += 1
            healthy = False
            self._latch(t, "invalid_thrust", f"thrust command {_short(f)} is not three finite "
                        f"numbers within ±{self.f_max + cfg.thrust_margin_n:g} N")
            fc = None
        valid = nav is not None and bool(getattr(nav, "valid", False))
        v = np.zeros(2)
        psi = 0.0
        zone = OK
        vx = vy = 0.0
        if valid:
            v = nav.v_xy
            v = v if type(v) is np.ndarray and v.dtype == _F64 and v.shape == (2,) \
                else np.asarray(v, dtype=float)[:2]
            psi = float(nav.eta[2])
            if v.shape == (2,):
                vx, vy = v.tolist()
            if not (v.shape == (2,) and math.isfinite(vx) and math.isfinite(vy)) \
                    or not math.isfinite(psi):
                valid = False
        if valid and cfg.collision_monitor:
            t0 = time.perf_counter()
            has_acc, ax, ay = False, 0.0, 0.0
            if fc is not None:
                tx, ty, _ = (self._T @ fc).tolist()
                c, s = math.cos(psi), math.sin(psi)
                m = self.mass_kg  # the acceleration the command asks for, world frame
                has_acc, ax, ay = True, (c * tx - s * ty) / m, (s * tx + c * ty) / m
            eta = nav.eta
            if type(eta) is np.ndarray and eta.dtype == _F64 and eta.shape == (3,):
                ex, ey = float(eta[0]), float(eta[1])
            else:
                ex, ey = np.asarray(eta, dtype=float)[:2].tolist()
            clr, at = self._predicted(ex, ey, vx, vy, t, has_acc, ax, ay)
            ms = (time.perf_counter() - t0) * 1e3
            self._monitor_ms_sum += ms
            self._monitor_n += 1
            if ms > self.monitor_ms_max:
                self.monitor_ms_max = ms
            self.predicted_clearance_m = clr
            if clr < self.min_predicted_clearance_m:
                self.min_predicted_clearance_m = clr
            if clr < cfg.stop_clearance_m:
                zone = STOP
                healthy = False
                self._latch(t, "collision", f"collision monitor: predicted clearance {clr:.3f} m "
                            f"< {cfg.stop_clearance_m:g} m in {at:.2f} s at "
                            f"{float(np.hypot(*v)):.2f} m/s (stop zone)")
            elif clr < cfg.slow_clearance_m:
                zone = SLOW
        else:
            self.predicted_clearance_m = math.inf
        if valid and cfg.zone_monitor and self.zone_source is not None:
            breach = self._zone_breach(np.asarray(nav.eta, dtype=float)[:2], v, fc, psi)
            if breach:
                zone = STOP
                healthy = False
                if not self.latched:
                    self.zone_stops += 1
                self._latch(t, "keep_out", breach)
        if self.latched:
            if healthy:
                if self._healthy_since is None:
                    self._healthy_since = float(t)
                if cfg.recovery == "healthy" and t - self._healthy_since >= cfg.healthy_s - 1e-9:
                    self._release(t, f"healthy for {cfg.healthy_s:g} s")
        if self.latched:
            self.state = LATCHED if zone != STOP else STOP
            if valid and self.latched_kind in ("collision", "keep_out"):
                return self._brake(fc, v, psi)
            return np.zeros(3)
        if fc is None or not valid:
            self.state = OK
            return np.zeros(3)
        if zone == SLOW:
            out = self._limit_speed(fc, v, psi)
            if out is not fc:
                if self.state != SLOW:
                    self.slows += 1
                    if t - self._last_slow_event_t >= _SLOW_EVENT_EVERY_S:
                        self._last_slow_event_t = float(t)
                        self._event(t, "safety_slow", f"collision monitor: predicted clearance "
                                    f"{self.predicted_clearance_m:.3f} m < "
                                    f"{cfg.slow_clearance_m:g} m: speed limited to "
                                    f"{cfg.slow_speed_mps:g} m/s (slow zone)")
                self.state = SLOW
                return out
        self.state = OK
        return fc


_WARM = [False]


def warmup() -> None:
    """Compile (or load from numba's on-disk cache) the collision monitor's kernel with the
    argument types of :meth:`SafetyMonitor.predicted_clearance`; the first monitor of a process
    does this when it is made, so no control loop compiles it (the kernel runs only once
    the vessel moves)."""
    if not _WARM[0]:
        _WARM[0] = True
        _sweep_clearance(np.ones((1, 2)), 0.0, 0.0, 1.0, 0.0, True, 0.0, 0.0,
                         np.linspace(0.0, 1.0, 3), 0.3, 0.2, 0.01)
        from console.gnc import zones  # the keep-out check's polygon kernel

        zones.warmup()


@numba.njit(cache=True)
def _sweep_clearance(pts, px, py, vx, vy, has_acc, ax, ay, tau, hull, slow, still):
    """:meth:`SafetyMonitor.predicted_clearance` past its early exits: (clearance, time)."""
    nt = tau.shape[0]
    sx, sy = np.empty(nt), np.empty(nt)
    span2 = -math.inf
    for k in range(nt):
        sx[k], sy[k] = tau[k] * vx, tau[k] * vy
        if has_acc:
            q = 0.5 * tau[k] * tau[k]
            sx[k], sy[k] = sx[k] + q * ax, sy[k] + q * ay
        s2 = sx[k] * sx[k] + sy[k] * sy[k]
        if s2 > span2 or math.isnan(s2):
            span2 = s2
    span = math.sqrt(span2)
    if not math.isfinite(span) or span < still:
        return math.inf, math.inf
    reach = span + hull + slow + 0.05
    reach2 = reach * reach
    r2min = math.inf
    best, best_k = math.inf, -1
    any_near = False
    for i in range(pts.shape[0]):
        rx, ry = pts[i, 0] - px, pts[i, 1] - py
        r2 = rx * rx + ry * ry
        if r2 < r2min or math.isnan(r2):  # np.min: NaN wins
            r2min = r2
        if r2 < reach2:
            any_near = True
            for k in range(nt):
                dx, dy = rx - sx[k], ry - sy[k]
                d2 = dx * dx + dy * dy
                if d2 < best or best_k < 0:
                    best, best_k = d2, k
    if not any_near:
        return math.inf, math.inf
    now = math.sqrt(r2min)
    nearest = math.sqrt(best)
    if nearest > now - still:
        return math.inf, math.inf  # no nearer than now: moving away or along
    return nearest - hull, tau[best_k]


def _keep_out_polys(zones: tuple) -> list:
    """(zone, bounds) of the keep-out zones."""
    return [(z, z.bounds) for z in zones if getattr(z, "kind", "") == "keep_out"]


def _short(f: Any) -> str:
    try:
        a = np.asarray(f, dtype=float).ravel()
        if a.size <= 6:
            return "[" + ", ".join(f"{x:.3g}" for x in a) + "]"
        return f"array of {a.size}"
    except (TypeError, ValueError):
        return type(f).__name__


class LoopWatchdog:
    """A thread that stops the motors when the loop's heartbeat is older than the deadline.

    ``heartbeat()`` returns the ``time.monotonic()`` of the loop's last completed tick;
    ``stop_motors()`` zeroes the backend's thrust (``backend.stop()``: it only stores a zero
    command and never waits); ``on_trip(age_s)`` is told once per trip (the runtime passes it
    on to the :class:`SafetyMonitor`, which latches).  While the heartbeat stays old the
    motors are zeroed again at every check.  Counters: ``trips``, ``last_trip_age_s``
    (heartbeat age when it tripped) and ``trip_times`` (monotonic, the last 100).

    With ``ticks`` (the loop's tick counter) and ``expected_hz`` it also trips when the loop
    limps: fewer than ``min_rate`` × the expected ticks in a ``rate_window_s`` window, with a
    heartbeat that never gets old (issue 17 item 14). The loop asks :meth:`alive` every tick
    (``GNCLoop.watchdog``) and holds zero thrust while the watchdog is dead or the loop limps;
    an error in a check zeroes the thrusters and the watchdog goes on.

    ``watched`` (set by whoever runs the loop) is the loop's thread: at a trip the watchdog
    records where that thread was (``last_trip_where``, innermost frames first) so a stall can
    be traced to its cause. ``rt_priority`` > 0 runs the watchdog at SCHED_FIFO: it must sit
    *above* a real-time loop, or a runaway loop would starve the thread meant to catch it.
    """

    def __init__(self, heartbeat: Callable[[], float], stop_motors: Callable[[], None], *,
                 deadline_s: float = 0.5, check_s: float = 0.02,
                 on_trip: Callable[[float], None] | None = None, name: str = "gnc-watchdog",
                 rt_priority: int = 0, ticks: Callable[[], int] | None = None,
                 expected_hz: Callable[[], float] | None = None,
                 min_rate: float = 0.5, rate_window_s: float = 1.0) -> None:
        if not deadline_s > 0 or not check_s > 0:
            raise ValueError("deadline_s and check_s must be > 0")
        if not 0.0 <= min_rate < 1.0 or not rate_window_s > 0:
            raise ValueError("min_rate must be in [0, 1) and rate_window_s > 0")
        self.heartbeat = heartbeat
        self.stop_motors = stop_motors
        self.deadline_s = float(deadline_s)
        self.check_s = float(check_s)
        self.on_trip = on_trip
        self.name = name
        self.trips = 0
        self.tripped = False
        self.last_trip_age_s: float | None = None
        self.trip_times: deque[float] = deque(maxlen=100)
        self.last_trip_where: str | None = None
        self.last_trip_others: tuple[str, ...] = ()
        """At the last trip: every other thread of the process, ``name: file:line function``
        of its innermost frame (taken after the stop): a Python thread that holds the GIL
        while the loop waits for it shows up here."""
        self.last_trip_gc: tuple[float, int] | None = None
        """The longest garbage collection during the stall that tripped (s, generation), when
        :class:`GCPauses` is installed."""
        self.watched: threading.Thread | None = None
        self.rt_priority = int(rt_priority)
        self.errors = 0
        self.ticks = ticks
        """The loop's tick counter (None: only the heartbeat's age is watched)."""
        self.expected_hz = expected_hz
        """Ticks per wall second the loop should make now (0: do not check the rate, e.g.
        paused, or as fast as possible)."""
        self.min_rate = float(min_rate)
        self.rate_window_s = float(rate_window_s)
        self.limping = False
        """The last full window saw fewer than ``min_rate`` × the expected ticks."""
        self.last_rate: tuple[float, float] | None = None
        """(ticks per second, expected) over the last full window."""
        self.last_trip_reason = ""
        """Why the last trip happened, for its event: "no tick for …" or "… ticks/s of …"."""
        self.last_check = time.monotonic()
        """``time.monotonic()`` of the last completed check: the loop reads it to see that its
        watchdog is alive (:meth:`alive`)."""
        self._window: tuple[float, int, float] | None = None
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self.running:
            return
        self._quit.clear()
        self.last_check = time.monotonic()
        self._window = None
        self._thread = start_thread(self._run, name=self.name, rt_priority=self.rt_priority)

    def stop(self, timeout: float = 1.0) -> None:
        self._quit.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def age_s(self) -> float:
        """Seconds since the loop's last tick; infinite when the heartbeat cannot be read
        (fail safe: a watchdog that cannot see the loop stops the motors, issue 17 item 14)."""
        try:
            age = time.monotonic() - float(self.heartbeat())
        except Exception:  # noqa: BLE001 - whatever broke, the loop is not seen to be alive
            self.errors += 1
            return math.inf
        return age if math.isfinite(age) else math.inf

    def alive(self) -> bool:
        """The thread runs and has checked within ``max(deadline_s, 10 check_s)``: the loop
        asks this every tick and stops the motors when it is False (a dead watchdog must
        not go unnoticed, issue 17 item 14)."""
        return self.running and \
            time.monotonic() - self.last_check <= max(self.deadline_s, 10 * self.check_s)

    def rate_check(self, now: float) -> bool:
        """Update the tick-rate window; True while the loop limps: over the last full
        ``rate_window_s`` it made fewer than ``min_rate`` × ``expected_hz()`` ticks. A
        loop can tick often enough to keep the heartbeat young and still miss most of its
        deadlines; the heartbeat alone never sees that."""
        if self.ticks is None or self.expected_hz is None or self.min_rate <= 0:
            return False
        try:
            exp, k = float(self.expected_hz()), int(self.ticks())
        except Exception:  # noqa: BLE001 - cannot see the loop: the heartbeat rule decides
            self.errors += 1
            return self.limping
        w = self._window
        if not exp > 0 or not math.isfinite(exp):
            self._window, self.limping = None, False
            return False
        if w is None or k < w[1] or exp != w[2]:  # (re)start: new loop, speed or pause
            self._window = (now, k, exp)
            return self.limping
        span = now - w[0]
        if span < self.rate_window_s:
            return self.limping
        rate = (k - w[1]) / span
        self._window = (now, k, exp)
        self.last_rate = (rate, exp)
        self.limping = rate < self.min_rate * exp
        return self.limping

    def check(self) -> bool:
        """One check (the thread calls this every ``check_s``); True while tripped."""
        now = time.monotonic()
        age = self.age_s()
        late = age > self.deadline_s
        limping = self.rate_check(now)
        self.last_check = now
        if late or limping:
            if not self.tripped:
                if late:
                    self.last_trip_reason = (f"no tick for {age:.2f} s "
                                             f"(> {self.deadline_s:g} s)")
                else:
                    rate, exp = self.last_rate or (0.0, 0.0)
                    self.last_trip_reason = (
                        f"{rate:.1f} ticks/s of the {exp:g} expected over "
                        f"{self.rate_window_s:g} s (< {self.min_rate:.0%})")
                # where the loop is, taken before anything else moves it (microseconds: no
                # source is read); never in the way of the stop below
                try:
                    self.last_trip_where = self.where()
                    gcp = GCPauses._installed
                    self.last_trip_gc = gcp.recent(age + self.check_s) if gcp is not None \
                        else None
                except Exception:  # noqa: BLE001
                    self.errors += 1
            try:
                self.stop_motors()
            except Exception:  # noqa: BLE001 - keep watching whatever the backend does
                self.errors += 1
            if not self.tripped:
                try:
                    self.last_trip_others = self.others()
                except Exception:  # noqa: BLE001
                    self.errors += 1
                self.last_trip_age_s = age
                self.trip_times.append(time.monotonic())
                self.tripped = True
                self.trips += 1
                log.warning("GNC loop missed its deadline: %s; thrusters zeroed; the loop "
                            "thread was in %s", self.last_trip_reason,
                            self.last_trip_where or "(unknown)")
                if self.on_trip is not None:
                    try:
                        self.on_trip(age)
                    except Exception:  # noqa: BLE001
                        self.errors += 1
        elif self.tripped:
            self.tripped = False
        return self.tripped

    def trip_message(self) -> str:
        """The last trip's event text: what was seen, what was done, where the loop was."""
        return (f"GNC loop missed its deadline: {self.last_trip_reason}; the watchdog zeroed "
                "the thrusters" + self.trip_note())

    def trip_note(self) -> str:
        """"; the loop thread was in …" for the last trip's event message ("" if unknown)."""
        note = f"; the loop thread was in {self.last_trip_where}" if self.last_trip_where else ""
        if self.last_trip_others:
            note += f"; {len(self.last_trip_others)} other thread(s): " + " | ".join(
                self.last_trip_others[:12])
        if self.last_trip_gc is not None and self.last_trip_gc[0] > 0:
            dt, gen = self.last_trip_gc
            note += f"; longest garbage collection in that time {dt:.3f} s (generation {gen})"
        return note

    def others(self) -> tuple[str, ...]:
        """``name: file:line function`` of the innermost frame of every thread but this one
        and the watched loop's."""
        frames = sys._current_frames()
        me, loop = threading.get_ident(), getattr(self.watched, "ident", None)
        out = []
        for th in threading.enumerate():
            if th.ident in (me, loop) or th.ident not in frames:
                continue
            f = frames[th.ident]
            out.append(f"{th.name}: {os.path.basename(f.f_code.co_filename)}:{f.f_lineno} "
                       f"{f.f_code.co_name}")
        return tuple(out)

    def where(self, depth: int = 5) -> str | None:
        """Where the watched thread is now: its innermost ``depth`` frames as
        ``file:line function``, innermost first (None without a live watched thread)."""
        th = self.watched
        if th is None or th.ident is None or not th.is_alive():
            return None
        frame = sys._current_frames().get(th.ident)
        if frame is None:
            return None
        stack = list(traceback.StackSummary.extract(traceback.walk_stack(frame),
                                                    lookup_lines=False))[:depth][::-1]
        return " < ".join(f"{os.path.basename(f.filename)}:{f.lineno} {f.name}"
                          for f in reversed(stack))

    def _run(self) -> None:
        while not self._quit.wait(self.check_s):
            try:
                self.check()
            except Exception:  # noqa: BLE001 - fail safe: an error of its own stops the motors
                self.errors += 1
                log.exception("loop watchdog check failed; zeroing the thrusters")
                try:
                    self.stop_motors()
                except Exception:  # noqa: BLE001
                    self.errors += 1

    def status(self) -> dict[str, Any]:
        age = self.age_s()
        return {"deadline_s": self.deadline_s,
                "heartbeat_age_s": round(age, 3) if math.isfinite(age) else None,
                "tripped": self.tripped, "trips": self.trips,
                "last_trip_where": self.last_trip_where, "running": self.running,
                "alive": self.alive(), "limping": self.limping,
                "tick_rate_hz": round(self.last_rate[0], 1) if self.last_rate else None,
                "last_trip_reason": self.last_trip_reason or None}


class GCPauses:
    """The interpreter's garbage collections, timed (``gc.callbacks``): a full collection
    holds the GIL and stops every Python thread, the loop's too, so it is the first suspect
    of a stall. ``recent(window_s)`` gives the longest pause that ended in the last
    ``window_s`` as ``(seconds, generation)``; ``longest`` the longest ever; one instance per
    process (:meth:`install`), cheap enough to stay on (two ``perf_counter`` calls a pass)."""

    _installed: "GCPauses | None" = None

    def __init__(self, keep: int = 256) -> None:
        self._t0 = 0.0
        self.pauses: deque[tuple[float, float, int]] = deque(maxlen=keep)
        """(monotonic end, duration s, generation) of the latest collections."""
        self.longest = (0.0, -1)
        self.collections = 0

    @classmethod
    def install(cls) -> "GCPauses":
        if cls._installed is None:
            cls._installed = cls()
            gc.callbacks.append(cls._installed._callback)
        return cls._installed

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        dt = time.perf_counter() - self._t0
        gen = int(info.get("generation", -1))
        self.collections += 1
        self.pauses.append((time.monotonic(), dt, gen))
        if dt > self.longest[0]:
            self.longest = (dt, gen)

    def recent(self, window_s: float) -> tuple[float, int]:
        t_min = time.monotonic() - window_s
        best = (0.0, -1)
        for t, dt, gen in list(self.pauses):
            if t >= t_min and dt > best[0]:
                best = (dt, gen)
        return best


def watchdog_priority(loop_priority: int) -> int:
    """The watchdog's SCHED_FIFO priority: one above a real-time loop's (0 for a normal loop)."""
    return min(99, int(loop_priority) + 1) if loop_priority > 0 else 0


__all__ = ["LATCHED", "LoopWatchdog", "OK", "SLOW", "STOP", "SafetyMonitor", "watchdog_priority"]
