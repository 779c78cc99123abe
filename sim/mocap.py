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

_F64 = np.dtype(np.float64)


class NormalBlock:
    """``rng.standard_normal(3).tolist()``, three at a time, from draws taken in blocks.

    A Generator fills ``standard_normal(n)`` one value after the other from its bit stream, so
    a block holds exactly the values that successive ``standard_normal(3)`` calls would give
    (one call costs about a microsecond; the motion capture takes three per 50 Hz sample).
    Only for a generator nothing else draws from between :meth:`sync` calls: :meth:`sync`
    leaves it where the values taken so far would (the state before the block, then those
    draws again), for a caller about to draw from it directly."""

    def __init__(self, rng: np.random.Generator, size: int = 96) -> None:
        self.rng = rng
        self._size = int(size)
        self._buf: list[float] = []
        self._i = 0
        self._state: dict | None = None

    def take3(self) -> tuple[float, float, float]:
        i = self._i
        buf = self._buf
        if i + 3 > len(buf):
            self.sync()
            self._state = self.rng.bit_generator.state
            buf = self._buf = self.rng.standard_normal(self._size).tolist()
            i = 0
        self._i = i + 3
        return buf[i], buf[i + 1], buf[i + 2]

    def sync(self) -> None:
        """Put the generator where the values taken so far leave it; empty the block."""
        if self._state is not None and self._i < len(self._buf):
            self.rng.bit_generator.state = self._state
            if self._i:
                self.rng.standard_normal(self._i)
        self._state = None
        self._buf = []
        self._i = 0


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
        v = self._sample(t, true_eta, rng)
        return None if v is None else v.copy()

    def _sample(
        self, t: float, true_eta: np.ndarray, rng: np.random.Generator,
        normals: NormalBlock | None = None,
    ) -> np.ndarray | None:
        """:meth:`measure` without its final copy: the sample the zero-order hold keeps (the
        simulator's backend takes it as it is, never writes into it, and hands out copies).
        ``normals``: ``rng``'s draws in blocks (:class:`NormalBlock`), for a caller whose
        generator only this motion capture draws from; the random freezes draw from ``rng``
        itself, so with them on the block is synced and not used."""
        g = self._grid
        nt = g._next_t
        if nt is not None and t < nt - g._eps:  # SampleGrid.due's first test, without the call
            return None
        if not g.due(t):
            return None

        if self.cfg.freeze_rate_per_s > 0.0:
            if normals is not None:
                normals.sync()
                normals = None
            rand_frozen = self._random_frozen(t, rng)
        else:
            rand_frozen = False
        if self.nan_intervals and self._in(t, self.nan_intervals):
            value = np.full(3, np.nan)
        elif (rand_frozen or (self.freezes and self._in(t, self.freezes))) \
                and self._last is not None:
            value = self._last.copy()  # zero-order hold: exactly the previous sample
        else:
            # eta[:3] + std * N(0, 1)³ as floats: the same products and sums, element by
            # element, and the same draw from the generator
            if type(true_eta) is np.ndarray and true_eta.dtype == _F64:
                e0, e1, e2 = true_eta[:3].tolist()  # the values asarray would give
            else:
                e0, e1, e2 = np.asarray(true_eta, dtype=float)[:3].tolist()
            z0, z1, z2 = rng.standard_normal(3).tolist() if normals is None else normals.take3()
            s0, s1, s2 = self._std_f
            value = np.array([e0 + s0 * z0, e1 + s1 * z1, ssa(e2 + s2 * z2)])
        self._last = value
        return value
