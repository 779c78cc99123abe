"""The clocks the GNC loop runs on (DESIGN.md §1): simulated time for headless runs, wall
time for the console and the hardware. A leaf module: the simulator's emulated world uses a
wall clock without importing the runtime."""

from __future__ import annotations

import time
from typing import Protocol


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
