"""The clocks the GNC loop runs on (DESIGN.md §1): simulated time for headless runs, wall
time for the console and the hardware. A leaf module: the simulator's emulated world uses a
wall clock without importing the runtime."""

from __future__ import annotations

import os
import threading
import time
from typing import Callable, Protocol


class Clock(Protocol):
    def now(self) -> float: ...
    def sleep_until(self, t: float) -> None: ...


class SimClock:
    """Simulated time: ``sleep_until`` jumps straight to ``t``."""

    def __init__(self, t0: float = 0.0) -> None:
        self._t = float(t0)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        if t > self._t:
            self._t = float(t)


class WallClock:
    """Wall time since construction (monotonic); ``sleep_until`` sleeps."""

    def __init__(self) -> None:
        self._t0 = time.perf_counter()

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def restart(self) -> None:
        """t = 0 is now (after a blocking start-up)."""
        self._t0 = time.perf_counter()

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            time.sleep(dt)


def set_thread_realtime(priority: int) -> str:
    """Give the *calling* thread SCHED_FIFO ``priority`` (Linux), or normal scheduling with 0.

    Returns what it got: "fifo:N", "normal", or "normal (reason)" when the system refused
    (no privilege, not Linux). Never raises: real-time scheduling is a bonus, not a need.
    """
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None:
        return "normal (no sched_setscheduler on this system)"
    try:
        if priority > 0:
            setter(0, os.SCHED_FIFO, os.sched_param(int(priority)))
            return f"fifo:{int(priority)}"
        setter(0, os.SCHED_OTHER, os.sched_param(0))
        return "normal"
    except (PermissionError, OSError) as e:
        return f"normal ({e.strerror or e})"


def device_priority(loop_priority: int) -> int:
    """The real-time priority of the threads that feed the loop (device readers, the emulated
    world): one below the loop's, or normal (0) when the loop itself runs at normal priority.

    A GNC loop at SCHED_FIFO that falls behind stops sleeping; threads at normal priority in
    the same process then wait for it and for every busy process on the machine, and the
    sensors it needs go stale (docs/reliability.md §6). Each of these threads blocks or sleeps
    every cycle, so a real-time priority costs the machine nothing when it keeps up.
    """
    return max(0, int(loop_priority) - 1) if loop_priority > 0 else 0


def start_thread(target: Callable[[], object], *, name: str, rt_priority: int = 0,
                 daemon: bool = True) -> threading.Thread:
    """Start ``target`` on a new thread that first asks for SCHED_FIFO ``rt_priority``
    (nothing asked at 0; refused quietly where the system does not allow it)."""

    def main() -> None:
        if rt_priority > 0:
            set_thread_realtime(rt_priority)
        target()

    th = threading.Thread(target=main, name=name, daemon=daemon)
    th.start()
    return th
