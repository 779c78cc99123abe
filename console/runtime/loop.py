"""The GNC loop: a backend, a clock and the stack, at fixed rates (DESIGN.md §1).

Per control tick (50 Hz): ``backend.read()`` -> estimate -> [guidance every Δt] -> control
-> ``backend.command(f)``.  The loop does not know which backend it drives.  It runs on a
:class:`Clock`: :class:`WallClock` for the console and ``--realtime``, :class:`SimClock` for
headless runs as fast as the CPU allows (deterministic under a seed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from console.clocks import (Clock, SimClock, WallClock,  # noqa: F401 - re-exported
                            set_thread_realtime)
from console.config import Config
from console.gnc.stack import GNCStack, Snapshot
from console.gnc.types import SensorFrame
from console.runtime.safety import SafetyMonitor


class Backend(Protocol):
    """One for the simulator, one for the hardware; the loop drives either."""

    def read(self) -> SensorFrame: ...
    def command(self, thrust: np.ndarray) -> None: ...
    def stop(self) -> None: ...


def percentiles(values, nd: int = 4) -> dict[str, float]:
    """{p50, p99, max} of a sequence of timings (zeros when empty), rounded to ``nd``."""
    if len(values) == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    a = np.asarray(values, dtype=float)
    return {"p50": round(float(np.percentile(a, 50)), nd),
            "p99": round(float(np.percentile(a, 99)), nd),
            "max": round(float(a.max()), nd)}


@dataclass
class LoopStats:
    control_ticks: int = 0
    guidance_ticks: int = 0
    guidance_ms: list[float] = field(default_factory=list)
    overruns: int = 0
    """Control ticks that started later than one period behind schedule (wall clock only)."""

    def guidance_ms_summary(self) -> dict[str, float]:
        return percentiles(self.guidance_ms)


class GNCLoop:
    """Runs ``stack`` against ``backend`` on ``clock``.

    ``on_guidance(t, loop)`` is called after each guidance tick and ``should_stop(t)`` after
    each control tick; both are for the caller (runner, console worker).  ``drain(t)`` is
    called at the start of every control tick to apply queued operator commands.
    """

    def __init__(self, stack: GNCStack, backend: Backend, clock: Clock, config: Config) -> None:
        self.stack = stack
        self.backend = backend
        self.clock = clock
        self.config = config
        self.stats = LoopStats()
        self.dt_control = 1.0 / config.loop.control_hz
        self.guidance_every = max(1, int(round(config.loop.guidance_period_s * config.loop.control_hz)))
        self._k = 0
        self.late = False
        """The last tick started more than one control period behind schedule."""
        self.last_frame: SensorFrame | None = None
        self.safety = SafetyMonitor(config)
        """Filters every thrust command before the backend (console/runtime/safety.py)."""
        self.heartbeat = time.monotonic()
        """``time.monotonic()`` at the end of the last tick, for the runtime's LoopWatchdog."""
        self.guidance_due = False
        """Run a guidance tick at the next control tick whatever the schedule (set by
        :meth:`map_changed`); the regular ticks stay on their grid."""
        self.watchdog: Any = None
        """The :class:`~console.runtime.safety.LoopWatchdog` watching this loop, set by whoever
        started it: every tick holds zero thrust (a latched stop) while it is not alive or
        says the loop limps."""
        self.lazy_snapshot = False
        """Build the end-of-tick :class:`Snapshot` only when :attr:`snapshot` is read, not
        after every tick. Only for a caller that reads it in the loop's own thread between
        ticks (the headless runner): there the lazily built snapshot is the one the tick
        would have published. Another thread must see an eager one (the default)."""
        self._snapshot: Snapshot | None = stack.snapshot()

    @property
    def snapshot(self) -> Snapshot:
        """The stack as the last tick left it: one immutable :class:`Snapshot`, published at
        the end of every tick. The runtime, the recorder and the runners read this, never
        the stack's working state."""
        snap = self._snapshot
        if snap is None:
            self._snapshot = snap = self.stack.snapshot()
        return snap

    @snapshot.setter
    def snapshot(self, snap: Snapshot) -> None:
        self._snapshot = snap

    def publish(self) -> Snapshot:
        """Publish the stack's state now (the loop does after every tick; the runtime also
        after commands applied while the timeline is paused)."""
        self._snapshot = snap = self.stack.snapshot()
        return snap

    def step(self, *, drain: Callable[[float], None] | None = None,
             proceed: Callable[[], bool] | None = None,
             hold: Callable[[], bool] | None = None) -> tuple[float, float | None]:
        """One control tick: wait for its time, drain commands, read, estimate, guidance
        every Δt, control, command.  Returns (t, guidance wall ms or None).

        ``proceed()`` False after the wait skips the tick (shutting down); ``hold()`` True
        commands zero thrust instead of the controller's output (the operator's STOP).
        """
        t = self._k * self.dt_control
        self.clock.sleep_until(t)
        self.late = self.clock.now() - t > self.dt_control
        if proceed is not None and not proceed():
            self.heartbeat = time.monotonic()
            return t, None
        if drain is not None:
            drain(t)
        frame = self.backend.read()
        self.last_frame = frame
        self.stack.estimate(t, frame)
        g_ms = None
        if self._k % self.guidance_every == 0 or self.guidance_due:
            g0 = time.perf_counter()
            self.guidance_due = False
            self.stack.guidance_tick(t)
            g_ms = (time.perf_counter() - g0) * 1e3
        f_ctrl = self.stack.control(t)
        if self.watchdog is not None:
            self._guard(self.watchdog)
        f = self.safety.filter(t, f_ctrl, self.stack.nav, frame)
        for e in self.safety.pop_events():
            self.stack.add_event(e.t, e.kind, e.message)
        if hold is not None and hold():
            f = np.zeros(3)
        if f is not f_ctrl:
            # the observers model the force the thrusters are asked for, not the controller's
            self.stack.thrust_overridden(f)
        self.backend.command(f)
        self._k += 1
        if self.lazy_snapshot:
            self._snapshot = None  # built by the first read (see lazy_snapshot)
        else:
            self.publish()
        self.heartbeat = time.monotonic()
        return t, g_ms

    def map_changed(self) -> None:
        """The operator changed what the map holds (commands.apply calls this, on the live
        loop and in a re-simulation alike): react at the next control tick, not up to a
        guidance period later, unless ``loop.guidance_on_map_change`` is off."""
        if self.config.loop.guidance_on_map_change:
            self.guidance_due = True
            self.stack.map_changed()

    def _guard(self, wd: Any) -> None:
        """Who watches the watchdog: the loop. A dead watchdog thread, or one that says the
        loop limps, keeps the safety layer's stop latched (reported again every tick, so a
        "healthy" recovery cannot end it while the cause lasts)."""
        if not wd.alive():
            self.safety.report_external(
                "watchdog_dead", "the loop watchdog is not running (no check for "
                f"{time.monotonic() - wd.last_check:.2f} s): thrusters held at zero")
        elif wd.limping:
            self.safety.report_external("loop_rate", wd.trip_message())

    def run(
        self,
        t_end: float,
        *,
        should_stop: Callable[[float], bool] | None = None,
        on_guidance: Callable[[float, "GNCLoop"], None] | None = None,
        drain: Callable[[float], None] | None = None,
        hold: Callable[[], bool] | None = None,
    ) -> LoopStats:
        stats = self.stats
        try:
            while self._k * self.dt_control <= t_end + 1e-9:
                t, g_ms = self.step(drain=drain, hold=hold)
                if self.late:
                    stats.overruns += 1
                if g_ms is not None:
                    stats.guidance_ms.append(g_ms)
                    stats.guidance_ticks += 1
                    if on_guidance is not None:
                        on_guidance(t, self)
                stats.control_ticks += 1
                if should_stop is not None and should_stop(t):
                    break
        finally:
            self.backend.command(np.zeros(3))
        return stats
