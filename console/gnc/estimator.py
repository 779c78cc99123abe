"""State estimation interface, and the interim finite-difference estimator.

The loop talks to an *estimator*: every control tick it hands over the time, the newest
position measurement (or ``None``) and the body-frame force it commanded last, and gets a
:class:`NavEstimate` back.  The nonlinear passive observer of thesis ch. 6.4.3 (Fossen 2011,
ch. 11) and the fusion of ch. 6.5 will implement the same ``update``; until then
:class:`FiniteDifferenceEstimator` differentiates the motion-capture pose and low-passes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from console.gnc.angles import ssa


@dataclass(frozen=True)
class NavEstimate:
    t: float
    eta: np.ndarray
    """(3,) pose [x, y, psi] in the world frame."""
    v_xy: np.ndarray
    """(2,) world-frame velocity [m/s]."""
    r: float
    """Yaw rate [rad/s]."""
    valid: bool
    """False until a first position has been received."""
    age_s: float
    """Time since the last fresh position measurement."""
    source: str = "mocap"


class Estimator(Protocol):
    def reset(self) -> None: ...
    def update(self, t: float, eta_meas: np.ndarray | None, tau_body: np.ndarray) -> NavEstimate: ...


class FiniteDifferenceEstimator:
    """Pose = last measurement; velocity = low-passed finite difference of measurements.

    A frozen measurement (exactly the same value again, DESIGN §3: Qualisys holds the last
    value when markers are lost) is not used for differencing, so a freeze does not read as
    a stop.  ``filter_s`` is the time constant of the first-order low-pass [s].
    """

    def __init__(self, filter_s: float = 0.1) -> None:
        self.filter_s = float(filter_s)
        self.reset()

    def reset(self) -> None:
        self._eta: np.ndarray | None = None
        self._t_meas = -np.inf
        self._v = np.zeros(3)

    def update(self, t: float, eta_meas: np.ndarray | None, tau_body: np.ndarray) -> NavEstimate:
        if eta_meas is not None and np.all(np.isfinite(eta_meas)):
            eta_meas = np.asarray(eta_meas, dtype=float)
            fresh = self._eta is None or not np.array_equal(eta_meas, self._eta)
            if fresh:
                if self._eta is not None and t > self._t_meas:
                    dt = t - self._t_meas
                    d = eta_meas - self._eta
                    d[2] = ssa(d[2])
                    raw = d / dt
                    a = 1.0 - np.exp(-dt / self.filter_s) if self.filter_s > 0 else 1.0
                    self._v = self._v + a * (raw - self._v)
                self._eta = eta_meas.copy()
                self._t_meas = t
        if self._eta is None:
            return NavEstimate(t, np.zeros(3), np.zeros(2), 0.0, False, np.inf)
        return NavEstimate(t, self._eta.copy(), self._v[:2].copy(), float(self._v[2]), True,
                           float(t - self._t_meas))
