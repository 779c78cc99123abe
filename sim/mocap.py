"""Simulated Qualisys motion capture (thesis ch. 4.3, 6.5.2; DESIGN.md §3).

The real system streams the vessel pose at 50 Hz with millimetre noise and "freezes" when
markers are lost: the same value is sent again and again (zero-order hold), which the
fusion of ch. 6.5.2 has to detect. NaN packets also occur. This model reproduces:

* sampling at ``rate_hz`` on a fixed time grid (``measure`` returns None between samples);
* white Gaussian noise (``noise_std_m`` on x, y; ``noise_std_rad`` on ψ);
* freezes: scripted intervals, plus random ones arriving as a Poisson process of rate
  ``freeze_rate_per_s`` with exponentially distributed durations of mean ``freeze_mean_s``;
  a frozen sample is exactly the previous value;
* scripted NaN intervals: ``[nan, nan, nan]``.

Intervals are half-open, ``start <= t < end`` [s].
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from console.config import MocapConfig
from console.gnc.angles import ssa
from sim.sampling import SampleGrid


class MotionCapture:
    """Qualisys pose measurements of the true η = [x, y, ψ]."""

    def __init__(
        self,
        cfg: MocapConfig | None = None,
        *,
        freezes: Sequence[tuple[float, float]] = (),
        nan_intervals: Sequence[tuple[float, float]] = (),
    ) -> None:
        self.cfg = cfg if cfg is not None else MocapConfig()
        if not self.cfg.rate_hz > 0.0:
            raise ValueError(f"mocap rate_hz must be > 0, got {self.cfg.rate_hz}")
        self.period_s = 1.0 / self.cfg.rate_hz
        self.freezes = tuple((float(a), float(b)) for a, b in freezes)
        self.nan_intervals = tuple((float(a), float(b)) for a, b in nan_intervals)
        self._grid = SampleGrid(1.0 / self.period_s)
        self._std = np.array([self.cfg.noise_std_m, self.cfg.noise_std_m, self.cfg.noise_std_rad])
        self._std_f = tuple(self._std.tolist())
        self.reset()

    def reset(self) -> None:
        """Forget the sample clock, the held value and the random freeze schedule."""
        self._grid.reset()
        self._last: np.ndarray | None = None
        self._rand_start: float | None = None  # start of the next random freeze
        self._rand_end = -math.inf  # end of the current/last random freeze

    # ------------------------------------------------------------------ state
    @staticmethod
    def _in(t: float, intervals: tuple[tuple[float, float], ...]) -> bool:
        return any(a <= t < b for a, b in intervals)

    def _random_frozen(self, t: float, rng: np.random.Generator) -> bool:
        """Advance the Poisson freeze schedule to ``t``; is ``t`` in a random freeze?"""
        rate = self.cfg.freeze_rate_per_s
        if rate <= 0.0:
            return False
        if self._rand_start is None:
            self._rand_start = t + rng.exponential(1.0 / rate)
        while t >= self._rand_start:
            self._rand_end = self._rand_start + rng.exponential(self.cfg.freeze_mean_s)
            self._rand_start = self._rand_end + rng.exponential(1.0 / rate)
        return t < self._rand_end

    def frozen(self, t: float) -> bool:
        """Is ``t`` inside a scripted or an already-drawn random freeze?"""
        return self._in(t, self.freezes) or t < self._rand_end

    # ------------------------------------------------------------------ measurement
    def measure(
        self, t: float, true_eta: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray | None:
        """The pose sample due at time ``t`` [s], or None if no sample is due yet.

        The first call samples at once; later samples follow on the grid t_0 + k/rate_hz
        (a call that comes late takes the due sample and skips any missed ones).
        """
        g = self._grid
        nt = g._next_t
        if nt is not None and t < nt - g._eps:  # SampleGrid.due's first test, without the call
            return None
        if not g.due(t):
            return None

        rand_frozen = self._random_frozen(t, rng) if self.cfg.freeze_rate_per_s > 0.0 else False
        if self.nan_intervals and self._in(t, self.nan_intervals):
            value = np.full(3, np.nan)
        elif (rand_frozen or (self.freezes and self._in(t, self.freezes))) \
                and self._last is not None:
            value = self._last.copy()  # zero-order hold: exactly the previous sample
        else:
            # eta[:3] + std * N(0, 1)³ as floats: the same products and sums, element by
            # element, and the same draw from the generator
            e0, e1, e2 = np.asarray(true_eta, dtype=float)[:3].tolist()
            z0, z1, z2 = rng.standard_normal(3).tolist()
            s0, s1, s2 = self._std_f
            value = np.array([e0 + s0 * z0, e1 + s1 * z1, ssa(e2 + s2 * z2)])
        self._last = value
        return value.copy()
