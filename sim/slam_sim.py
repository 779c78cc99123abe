"""Simulated SLAM pose source: stands in for the Hector-style SLAM until it lands.

The real SLAM (``console.gnc.slam``, DESIGN §4) turns each LIDAR scan into a pose in its own
map frame; after the on-line conversion (ch. 5.1.4) that is a pose in the basin-relative
frame, which the backend hands over in ``SensorFrame.slam_pose`` / ``slam_t`` /
``slam_new``.  This module fills the same fields from the simulated truth, with the
failure modes of ch. 6.5.2 that the fusion has to catch:

* one pose per LIDAR scan (``rate_hz``, 10 Hz by default, on the grid t = k / rate_hz);
* white Gaussian noise, ``noise_m`` on x and y, ``noise_rad`` on ψ (default 2 cm, 0.01 rad);
* an optional constant drift ``drift_mps`` = [vx, vy]: the error grows as drift · t;
* scripted jumps (``at_s``, ``offset`` = [dx, dy, dψ]): a scan-matching failure that leaves
  a persistent offset from ``at_s`` on (offsets of several jumps add up);
* dropouts: intervals ``[t0, t1)`` in which the SLAM reports no pose (``None``).

``measure(t, true_eta, rng)`` returns ``None`` when no pose is due, otherwise a
:class:`SlamSample` whose ``pose`` is ``None`` inside a dropout.  Pure numpy, seeded by the
caller's generator, so a run is deterministic for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from console.gnc.angles import ssa
from console.missions.scenario import SlamFaults, SlamJump  # the scenario file's spec
from sim.sampling import SampleGrid

__all__ = ["SlamJump", "SlamFaults", "SlamSample", "SimulatedSlam"]


@dataclass(frozen=True)
class SlamSample:
    t: float
    pose: np.ndarray | None
    """(3,) [x, y, ψ] in the basin-relative frame, or None (dropout)."""


class SimulatedSlam:
    """Truth + noise + drift + jumps, with dropouts, one sample per scan period."""

    def __init__(self, faults: SlamFaults | None = None, rate_hz: float = 10.0) -> None:
        self.faults = faults if faults is not None else SlamFaults()
        if not rate_hz > 0.0:
            raise ValueError(f"SLAM rate_hz must be > 0, got {rate_hz}")
        self.period_s = 1.0 / float(rate_hz)
        self._std = np.array([self.faults.noise_m, self.faults.noise_m, self.faults.noise_rad])
        self._std_f = tuple(self._std.tolist())
        self._grid = SampleGrid(1.0 / self.period_s)
        self.reset()

    def reset(self) -> None:
        self._grid.reset()

    def error(self, t: float) -> np.ndarray:
        """The deterministic part of the error at ``t``: drift · t plus the jumps so far."""
        f = self.faults
        e = np.array([f.drift_mps[0] * t, f.drift_mps[1] * t, 0.0])
        for j in f.jumps:
            if t >= j.at_s:
                e += np.asarray(j.offset, dtype=float)
        return e

    def in_dropout(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.faults.dropouts)

    def measure(self, t: float, true_eta: np.ndarray, rng: np.random.Generator) -> SlamSample | None:
        """The sample due at ``t`` (first call samples at once), or None between samples."""
        f = self.faults
        if not f.enabled:
            return None
        if not self._grid.due(t):
            return None
        z0, z1, z2 = rng.standard_normal(3).tolist()  # drawn in dropouts too: same stream
        if f.dropouts and self.in_dropout(t):
            return SlamSample(t, None)
        # eta[:3] + error(t) + std · z, element by element as floats: the same operations
        s0, s1, s2 = self._std_f
        e0, e1, e2 = f.drift_mps[0] * t, f.drift_mps[1] * t, 0.0
        for j in f.jumps:
            if t >= j.at_s:
                o0, o1, o2 = np.asarray(j.offset, dtype=float).tolist()
                e0, e1, e2 = e0 + o0, e1 + o1, e2 + o2
        x0, x1, x2 = np.asarray(true_eta, dtype=float)[:3].tolist()
        pose = np.array([(x0 + e0) + s0 * z0, (x1 + e1) + s1 * z1,
                         ssa((x2 + e2) + s2 * z2)])
        return SlamSample(t, pose)
