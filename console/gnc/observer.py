"""Nonlinear passive observer for the C/S Saucer (thesis ch. 6.4.3; Fossen 2011 ch. 11.4).

The basin has no waves, so the observer is Fossen's passive observer without the wave
filter (the form Ueland 2016 implemented for the CS Saucer)::

    η̂̇  = R(ψ̂) ν̂ + K2 ỹ                                               (Fossen 11.4, K2 eq. 6.27)
    b̂̇  = -T⁻¹ b̂ + K3 ỹ                                                (T eq. 6.26, K3 eq. 6.28)
    M ν̂̇ = -D ν̂ - Dnl(ν̂) ν̂ - C(ν̂) ν̂ + Rᵀ(ψ̂) b̂ + τ + Rᵀ(ψ̂) K4 ỹ      (K4 eq. 6.29)

    ỹ = y - η̂,  heading component wrapped with :func:`~console.gnc.angles.ssa`

η̂ = [x, y, ψ] world frame (eq. 5.1), ν̂ = [u, v, r] body frame (eq. 5.2), b̂ a slowly
varying world-frame force bias [N, N, N m] that absorbs model error (thruster lag,
dead band, mis-modelled damping).  M, D, Dnl and C are the model of eq. 5.7-5.10 with the
numbers of :class:`~console.config.VesselConfig` (DESIGN §3).

Discretisation: classical RK4 over each update interval, split into sub-steps of at most
``ObserverConfig.max_step_s``.  The measurement y belongs to the *end* of the interval; at
an RK stage at time s it is compared with the stage estimate moved kinematically to the
measurement time, ỹ_s = y - (η̂_s + (t - s) R(ψ̂_s) ν̂_s), so the injection sees the
innovation at the measurement time (not a lead of v·dt, which at 0.2 m/s and 50 Hz would
be 4 mm, more than the mocap noise).  With ``y is None`` the step is prediction only
(dead reckoning): K2, K3 and K4 inject nothing.

:class:`ObserverEstimator` puts the observer behind the loop's ``Estimator`` interface
(``console.gnc.estimator``).  Pure module: numpy in, numpy out, no threads, I/O or globals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from console.config import Config, ObserverConfig, VesselConfig
from console.gnc.angles import ssa
from console.gnc.estimator import NavEstimate

__all__ = ["ObserverState", "PassiveObserver", "ObserverEstimator", "k2_butterworth"]


def k2_butterworth(vessel: VesselConfig, k4: tuple[float, float, float]) -> np.ndarray:
    """K2 that gives the linearised η/ν error pair a damping ratio of 1/√2 (per axis).

    Per axis, with the bias loop left out, the error dynamics of the observer are
    ``s² + (d + K2) s + (d K2 + k4) = 0`` with ``d = D_i/M_i`` and ``k4 = K4_i/M_i``;
    ζ = 1/√2 gives ``K2_i = sqrt(2 k4 - d²)`` (0 where that is negative).  For the lab model
    and K4 of eq. 6.29 this is (1.00, 1.00, 2.40) 1/s.
    """
    m = np.asarray(vessel.mass_kg, dtype=float)
    d = np.asarray(vessel.linear_damping, dtype=float) / m
    k = np.asarray(k4, dtype=float) / m
    return np.sqrt(np.maximum(2.0 * k - d * d, 0.0))


def _wrap(a: float) -> float:
    """ssa() only when needed: most values are already in [-π, π) (saves ~10 µs a call)."""
    return a if -math.pi <= a < math.pi else ssa(a)


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class ObserverState:
    """Snapshot of the observer after one :meth:`PassiveObserver.update` (arrays read-only)."""

    eta: np.ndarray
    """η̂ (3,) = [x, y, ψ] world frame [m, m, rad]; ψ wrapped to [-π, π)."""
    nu: np.ndarray
    """ν̂ (3,) = [u, v, r] body frame [m/s, m/s, rad/s]."""
    b: np.ndarray
    """b̂ (3,) world-frame bias force [N, N, N m]."""
    residual: np.ndarray
    """ỹ (3,) of the last measurement: y minus the prediction η̂⁻ at the measurement time
    (heading wrapped).  NaN until the first measurement.  Fusion uses |ỹ| (eq. 6.34)."""
    dead_reckoning: bool
    """True once no measurement came for ``ObserverConfig.dead_reckoning_after_s``."""
    age_s: float
    """Time since the last measurement [s] (inf before the first one)."""
    sigma_pos_m: float
    """Position standard deviation: σ0 + growth · age (ObserverConfig) [m]."""

    @property
    def v_xy(self) -> np.ndarray:
        """World-frame velocity [ẋ, ẏ] = (R(ψ̂) ν̂)[:2] [m/s] (eq. 5.4)."""
        c, s = math.cos(float(self.eta[2])), math.sin(float(self.eta[2]))
        u, v = float(self.nu[0]), float(self.nu[1])
        return np.array([c * u - s * v, s * u + c * v])


class PassiveObserver:
    """The nonlinear passive observer (module docstring); one instance per position source.

    ``update(dt, y, tau_body)`` advances the estimate by ``dt`` seconds under the body
    force ``tau_body`` = [X, Y, N] held over the interval, with ``y`` the pose measured at
    the end of the interval or ``None`` (dead reckoning).  A non-finite ``y`` is treated as
    ``None``; a non-finite ``tau_body`` as zero force.
    """

    def __init__(self, vessel: VesselConfig | None = None, cfg: ObserverConfig | None = None) -> None:
        self.vessel = vessel = vessel if vessel is not None else VesselConfig()
        self.cfg = cfg = cfg if cfg is not None else ObserverConfig()
        self._m = tuple(float(v) for v in vessel.mass_kg)
        self._d = tuple(float(v) for v in vessel.linear_damping)
        self._c = tuple(float(v) for v in vessel.quadratic_damping)
        self._mc = float(vessel.coriolis_mass_kg)
        self._k2 = tuple(float(v) for v in cfg.k2_per_s)
        self._k3 = tuple(float(v) for v in cfg.k3_n_per_m_s)
        self._k4 = tuple(float(v) for v in cfg.k4_n_per_m)
        self._tinv = tuple(1.0 / float(v) for v in cfg.bias_time_constant_s)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, eta0: np.ndarray | None = None, nu0: np.ndarray | None = None) -> None:
        """Start over at pose ``eta0`` (counts as a measurement: age 0) or at the origin
        with no measurement yet (age inf); ν̂ = ``nu0`` or 0, b̂ = 0."""
        if eta0 is not None:
            e = np.asarray(eta0, dtype=float).reshape(3)
            if not np.all(np.isfinite(e)):
                raise ValueError(f"eta0 must be finite, got {e}")
            self._x = [float(e[0]), float(e[1]), ssa(float(e[2]))]
            self._age = 0.0
        else:
            self._x = [0.0, 0.0, 0.0]
            self._age = math.inf
        n = np.zeros(3) if nu0 is None else np.asarray(nu0, dtype=float).reshape(3)
        self._x += [float(n[0]), float(n[1]), float(n[2]), 0.0, 0.0, 0.0]
        self._residual = np.full(3, np.nan)
        self._state = self._snapshot()

    @property
    def state(self) -> ObserverState:
        """The latest snapshot (also returned by :meth:`update`)."""
        return self._state

    def _snapshot(self) -> ObserverState:
        x = self._x
        age = self._age
        cfg = self.cfg
        return ObserverState(
            eta=_frozen_copy(x[0:3]), nu=_frozen_copy(x[3:6]), b=_frozen_copy(x[6:9]),
            residual=_frozen_copy(self._residual),
            dead_reckoning=bool(age >= cfg.dead_reckoning_after_s),
            age_s=float(age),
            sigma_pos_m=float(cfg.pos_sigma0_m + cfg.pos_sigma_growth_mps * age),
        )

    # ------------------------------------------------------------------ dynamics
    def _rates(self, s: list[float], meas: tuple[float, float, float] | None,
               lead: float, psi0: float, tau: tuple[float, float, float]) -> list[float]:
        """Right-hand side of the observer at stage state ``s`` (9 values).

        ``meas`` = (y_x, y_y, ỹ_ψ0) with ỹ_ψ0 = ssa(y_ψ - psi0) the heading innovation
        against the step's start heading ``psi0`` (wrapped once per step, so the stage
        innovation needs no wrapping), ``lead`` = time from the stage to the measurement.
        """
        x, y, psi, u, v, r, bx, by, bn = s
        c, sn = math.cos(psi), math.sin(psi)
        xd = c * u - sn * v  # R(ψ̂) ν̂  (eq. 5.4)
        yd = sn * u + c * v
        mu, mv, mr = self._m
        du, dv, dr = self._d
        cu, cv, cr = self._c
        mc = self._mc
        tx, ty, tn = tau
        ti = self._tinv
        if meas is None:
            ex = ey = en = 0.0
        else:
            ex = meas[0] - (x + lead * xd)
            ey = meas[1] - (y + lead * yd)
            en = meas[2] - (psi - psi0 + lead * r)
        k2, k3, k4 = self._k2, self._k3, self._k4
        # Force injected in the world frame: b̂ + K4 ỹ, rotated into the body by Rᵀ(ψ̂).
        fx = bx + k4[0] * ex
        fy = by + k4[1] * ey
        fn = bn + k4[2] * en
        X = c * fx + sn * fy + tx
        Y = -sn * fx + c * fy + ty
        N = fn + tn
        # M ν̂̇ = τ + Rᵀ(b̂ + K4 ỹ) - C(ν̂)ν̂ - (D + Dnl(ν̂))ν̂; C(ν)ν = [-m r v, m r u, 0] (eq. 5.8)
        return [
            xd + k2[0] * ex,
            yd + k2[1] * ey,
            r + k2[2] * en,
            (X + mc * r * v - (du + cu * abs(u)) * u) / mu,
            (Y - mc * r * u - (dv + cv * abs(v)) * v) / mv,
            (N - (dr + cr * abs(r)) * r) / mr,
            -ti[0] * bx + k3[0] * ex,
            -ti[1] * by + k3[1] * ey,
            -ti[2] * bn + k3[2] * en,
        ]

    def _rk4(self, h: float, meas: tuple[float, float, float] | None,
             lead_end: float, tau: tuple[float, float, float]) -> None:
        """One RK4 step of length ``h``; the measurement lies ``lead_end`` after its end.

        ``meas`` = (y_x, y_y, ỹ_ψ0) with the heading innovation against this step's start
        heading already wrapped; ψ̂ is left unwrapped here (the caller wraps once).
        """
        s0 = self._x
        psi0 = s0[2]
        f = self._rates
        h2 = 0.5 * h
        k1 = f(s0, meas, lead_end + h, psi0, tau)
        s1 = [a + h2 * b for a, b in zip(s0, k1)]
        k2 = f(s1, meas, lead_end + h2, psi0, tau)
        s2 = [a + h2 * b for a, b in zip(s0, k2)]
        k3 = f(s2, meas, lead_end + h2, psi0, tau)
        s3 = [a + h * b for a, b in zip(s0, k3)]
        k4 = f(s3, meas, lead_end, psi0, tau)
        w = h / 6.0
        self._x = [a + w * (p + 2.0 * q + 2.0 * r_ + z)
                   for a, p, q, r_, z in zip(s0, k1, k2, k3, k4)]

    def update(self, dt: float, y: np.ndarray | None, tau_body: np.ndarray) -> ObserverState:
        """Advance by ``dt`` [s] (>= 0) and inject ``y`` (pose at the end of the interval)."""
        dt = float(dt)
        if not (dt >= 0.0) or not math.isfinite(dt):
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        tau_a = np.asarray(tau_body, dtype=float).reshape(3)
        tau = (0.0, 0.0, 0.0) if not np.all(np.isfinite(tau_a)) else \
            (float(tau_a[0]), float(tau_a[1]), float(tau_a[2]))
        meas_xy = None
        d0 = 0.0  # heading innovation against ψ̂ at the start of the interval, wrapped once
        x = self._x
        if y is not None:
            ya = np.asarray(y, dtype=float).reshape(3)
            if np.all(np.isfinite(ya)):
                meas_xy = (float(ya[0]), float(ya[1]))
                d0 = ssa(float(ya[2]) - x[2])
        if meas_xy is not None:
            # Innovation against the prediction at the measurement time (Euler, for the report).
            c, sn = math.cos(x[2]), math.sin(x[2])
            px = x[0] + dt * (c * x[3] - sn * x[4])
            py = x[1] + dt * (sn * x[3] + c * x[4])
            self._residual = np.array([meas_xy[0] - px, meas_xy[1] - py,
                                       _wrap(d0 - dt * x[5])])
        if dt > 0.0:
            n = max(1, int(math.ceil(dt / self.cfg.max_step_s - 1e-9)))
            h = dt / n
            psi_start = x[2]
            for i in range(n):
                meas = None
                if meas_xy is not None:
                    meas = (meas_xy[0], meas_xy[1], d0 - (self._x[2] - psi_start))
                self._rk4(h, meas, (n - 1 - i) * h, tau)
            self._x[2] = _wrap(self._x[2])
        if meas_xy is not None and dt > 0.0:
            self._age = 0.0
        else:
            self._age += dt  # (a measurement with dt = 0 cannot be injected)
        self._state = self._snapshot()
        return self._state


class ObserverEstimator:
    """The passive observer behind the loop's ``Estimator`` interface (console.gnc.estimator).

    ``update(t, eta_meas | None, tau_body) -> NavEstimate``: ``tau_body`` is the body force
    commanded last, held since the previous call.  The first finite measurement initialises
    the observer there (ν̂ = 0); until then the estimate is invalid.  A measurement exactly
    equal to the previous one is a Qualisys zero-order hold (ch. 6.5.2) and is not injected
    when ``observer.reject_repeated``; a NaN pose is no measurement.  Without measurements
    the observer dead-reckons; the estimate stays ``valid`` for
    ``navigation.dead_reckoning_s`` (the one dead-reckoning bound of the project), then turns
    invalid (the stack stops the motors).
    ``source`` names the estimate (``"dead_reckoning"`` once the observer dead-reckons).
    """

    def __init__(self, cfg: Config | None = None, source: str = "mocap") -> None:
        self.config = cfg = cfg if cfg is not None else Config()
        self.cfg = cfg.observer
        self.dead_reckoning_s = float(cfg.navigation.dead_reckoning_s)
        self.source = source
        self.observer = PassiveObserver(cfg.vessel, cfg.observer)
        self.reset()

    def reset(self) -> None:
        self._t: float | None = None
        self._last_meas: np.ndarray | None = None
        self._started = False
        self.observer.reset()

    @property
    def state(self) -> ObserverState:
        """The observer's latest state (residual for the fusion, bias, σ_pos)."""
        return self.observer.state

    def update(self, t: float, eta_meas: np.ndarray | None, tau_body: np.ndarray) -> NavEstimate:
        t = float(t)
        y = None
        if eta_meas is not None:
            ya = np.asarray(eta_meas, dtype=float).reshape(3)
            if np.all(np.isfinite(ya)):
                repeated = self._last_meas is not None and np.array_equal(ya, self._last_meas)
                if not (repeated and self.cfg.reject_repeated):
                    y = ya
                self._last_meas = ya.copy()
        if not self._started:
            if y is None:
                self._t = t
                return NavEstimate(t, np.zeros(3), np.zeros(2), 0.0, False, math.inf,
                                   self.source)
            self.observer.reset(y)
            self._started = True
            self._t = t
        else:
            dt = t - self._t if self._t is not None else 0.0
            self._t = max(t, self._t if self._t is not None else t)
            self.observer.update(max(0.0, dt), y, tau_body)
        st = self.observer.state
        valid = st.age_s <= self.dead_reckoning_s
        source = "dead_reckoning" if st.dead_reckoning else self.source
        return NavEstimate(t, np.array(st.eta), st.v_xy, float(st.nu[2]), bool(valid),
                           float(st.age_s), source)
