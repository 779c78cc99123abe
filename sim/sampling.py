"""The sample clock shared by the simulated sensors."""

from __future__ import annotations

import math


class SampleGrid:
    """Samples on the grid t_0 + k / rate_hz, t_0 = the first call.

    :meth:`due` is True when a sample is due at ``t`` and advances the grid; a call that comes
    late takes the due sample and skips any missed ones (re-aligned to the grid ahead).
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / float(rate_hz)
        self._eps = 1e-9 + 1e-6 * self.period_s
        self.reset()

    def reset(self) -> None:
        self._next_t: float | None = None

    def due(self, t: float) -> bool:
        if self._next_t is not None and t < self._next_t - self._eps:
            return False
        if self._next_t is None:
            self._next_t = t + self.period_s
        else:
            self._next_t += self.period_s
            if self._next_t <= t + self._eps:  # called late: re-align to the grid ahead
                k = math.floor((t - self._next_t) / self.period_s + self._eps) + 1
                self._next_t += k * self.period_s
        return True
