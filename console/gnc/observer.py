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
The RK4 sub-steps of an update are one numba kernel (:func:`_integrate`, no fastmath: the
arithmetic of the expressions as written, bit for bit); :func:`_advance` adds the residual
and the step count, so an update is one kernel call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from console.config import Config, ObserverConfig, VesselConfig
from console.gnc.angles import ssa, ssa_nb
from console.gnc.estimator import NavEstimate

__all__ = ["ObserverState", "PassiveObserver", "ObserverEstimator", "k2_butterworth", "warmup"]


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


# Layout of the observer's parameter vector (PassiveObserver.params).
_Q_M, _Q_D, _Q_C, _Q_MC, _Q_K2, _Q_K3, _Q_K4, _Q_TINV = 0, 3, 6, 9, 10, 13, 16, 19
_N_Q = 22


@numba.njit(cache=True, inline="always")
def _rates(q, s, has_meas, mx, my, mpsi, lead, psi0, tx, ty, tn, out):
    """Right-hand side of the observer at stage state ``s`` (9 values) into ``out``.

    The measurement (``has_meas``) is (mx, my, mpsi) with mpsi = ssa(y_ψ - psi0) the heading
    innovation against the step's start heading ``psi0`` (wrapped once per step, so the stage
    innovation needs no wrapping), ``lead`` = time from the stage to the measurement.
    """
    x, y, psi, u, v, r, bx, by, bn = s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8]
    c, sn = math.cos(psi), math.sin(psi)
    xd = c * u - sn * v  # R(ψ̂) ν̂  (eq. 5.4)
    yd = sn * u + c * v
    mc = q[_Q_MC]
    if has_meas:
        ex = mx - (x + lead * xd)
        ey = my - (y + lead * yd)
        en = mpsi - (psi - psi0 + lead * r)
    else:
        ex = ey = en = 0.0
    # Force injected in the world frame: b̂ + K4 ỹ, rotated into the body by Rᵀ(ψ̂).
    fx = bx + q[_Q_K4] * ex
    fy = by + q[_Q_K4 + 1] * ey
    fn = bn + q[_Q_K4 + 2] * en
    X = c * fx + sn * fy + tx
    Y = -sn * fx + c * fy + ty
    N = fn + tn
    # M ν̂̇ = τ + Rᵀ(b̂ + K4 ỹ) - C(ν̂)ν̂ - (D + Dnl(ν̂))ν̂; C(ν)ν = [-m r v, m r u, 0] (eq. 5.8)
    out[0] = xd + q[_Q_K2] * ex
    out[1] = yd + q[_Q_K2 + 1] * ey
    out[2] = r + q[_Q_K2 + 2] * en
    out[3] = (X + mc * r * v - (q[_Q_D] + q[_Q_C] * abs(u)) * u) / q[_Q_M]
    out[4] = (Y - mc * r * u - (q[_Q_D + 1] + q[_Q_C + 1] * abs(v)) * v) / q[_Q_M + 1]
    out[5] = (N - (q[_Q_D + 2] + q[_Q_C + 2] * abs(r)) * r) / q[_Q_M + 2]
    out[6] = -q[_Q_TINV] * bx + q[_Q_K3] * ex
    out[7] = -q[_Q_TINV + 1] * by + q[_Q_K3 + 1] * ey
    out[8] = -q[_Q_TINV + 2] * bn + q[_Q_K3 + 2] * en


@numba.njit(cache=True)
def _integrate(q, x, n, h, has_meas, mx, my, d0, tx, ty, tn):
    """``n`` classical RK4 steps of length ``h`` of the observer state ``x`` (9,), in place;
    the measurement (mx, my, heading innovation ``d0`` against ψ̂ at the start) belongs to
    the end of the last step.  ψ̂ is wrapped once at the end."""
    k1, k2, k3, k4, st = np.empty(9), np.empty(9), np.empty(9), np.empty(9), np.empty(9)
    psi_start = x[2]
    h2 = 0.5 * h
    w = h / 6.0
    for i in range(n):
        mpsi = d0 - (x[2] - psi_start) if has_meas else 0.0
        lead_end = (n - 1 - i) * h
        psi0 = x[2]
        _rates(q, x, has_meas, mx, my, mpsi, lead_end + h, psi0, tx, ty, tn, k1)
        for j in range(9):
            st[j] = x[j] + h2 * k1[j]
        _rates(q, st, has_meas, mx, my, mpsi, lead_end + h2, psi0, tx, ty, tn, k2)
        for j in range(9):
            st[j] = x[j] + h2 * k2[j]
        _rates(q, st, has_meas, mx, my, mpsi, lead_end + h2, psi0, tx, ty, tn, k3)
        for j in range(9):
            st[j] = x[j] + h * k3[j]
        _rates(q, st, has_meas, mx, my, mpsi, lead_end, psi0, tx, ty, tn, k4)
        for j in range(9):
            x[j] = x[j] + w * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    a = x[2]
    if not (-math.pi <= a < math.pi):
        x[2] = ssa_nb(a)


@numba.njit(cache=True)
def _advance(q, x, dt, max_step, meas, mx, my, y2, tx, ty, tn):
    """:meth:`PassiveObserver.advance` past its argument checks, in one call: with a
    measurement (``meas``) the heading innovation ``ssa(y2 - ψ̂)`` and the residual of the
    report (the Euler prediction at the measurement time), then ``n = ceil(dt / max_step)``
    RK4 steps (:func:`_integrate`). The float arithmetic of the interpreted code it
    replaced, in its order (no fastmath: no FMA, no reassociation; numba's float ``%``
    and ``math.ceil`` have Python's semantics). Returns the residual, NaN without a
    measurement."""
    d0 = 0.0
    r0 = r1 = r2 = math.nan
    if meas:
        x0, x1, x2, x3, x4, x5 = x[0], x[1], x[2], x[3], x[4], x[5]
        d0 = ssa_nb(y2 - x2)
        c, sn = math.cos(x2), math.sin(x2)
        px = x0 + dt * (c * x3 - sn * x4)
        py = x1 + dt * (sn * x3 + c * x4)
        r0 = mx - px
        r1 = my - py
        a = d0 - dt * x5
        r2 = a if -math.pi <= a < math.pi else ssa_nb(a)
    if dt > 0.0:
        n = max(1, math.ceil(dt / max_step - 1e-9))
        _integrate(q, x, n, dt / n, meas, mx, my, d0, tx, ty, tn)
    return r0, r1, r2


_WARM = [False]


def warmup() -> None:
    """Compile (or load from numba's on-disk cache) the observer's kernel, with the argument
    types of :meth:`PassiveObserver.update`.  The first observer of a process does this when
    it is made, so no control loop compiles it."""
    if not _WARM[0]:
        _WARM[0] = True
        _integrate(np.ones(_N_Q), np.zeros(9), 1, 0.02, True, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        _advance(np.ones(_N_Q), np.zeros(9), 0.02, 0.02, True, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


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
        q = np.zeros(_N_Q)
        q[_Q_M:_Q_M + 3] = vessel.mass_kg
        q[_Q_D:_Q_D + 3] = vessel.linear_damping
        q[_Q_C:_Q_C + 3] = vessel.quadratic_damping
        q[_Q_MC] = vessel.coriolis_mass_kg
        q[_Q_K2:_Q_K2 + 3] = cfg.k2_per_s
        q[_Q_K3:_Q_K3 + 3] = cfg.k3_n_per_m_s
        q[_Q_K4:_Q_K4 + 3] = cfg.k4_n_per_m
        q[_Q_TINV:_Q_TINV + 3] = [1.0 / float(v) for v in cfg.bias_time_constant_s]
        self.params = q
        """The model and the gains as the kernel's parameter vector."""
        self._max_step = float(cfg.max_step_s)
        warmup()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, eta0: np.ndarray | None = None, nu0: np.ndarray | None = None) -> None:
        """Start over at pose ``eta0`` (counts as a measurement: age 0) or at the origin
        with no measurement yet (age inf); ν̂ = ``nu0`` or 0, b̂ = 0."""
        x = np.zeros(9)
        if eta0 is not None:
            e = np.asarray(eta0, dtype=float).reshape(3)
            if not np.all(np.isfinite(e)):
                raise ValueError(f"eta0 must be finite, got {e}")
            x[0], x[1], x[2] = float(e[0]), float(e[1]), ssa(float(e[2]))
            self._age = 0.0
        else:
            self._age = math.inf
        if nu0 is not None:
            x[3:6] = np.asarray(nu0, dtype=float).reshape(3)
        self._x = x
        """[η̂, ν̂, b̂] (9,), advanced in place by the kernel."""
        self._res3: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self._residual: np.ndarray | None = None
        """ỹ as a read-only array, made from ``_res3`` when first asked for."""
        self._state: ObserverState | None = None

    @property
    def state(self) -> ObserverState:
        """The latest snapshot (also returned by :meth:`update`). Made when first read
        after an update (from the state the update left), so an update nobody reads the
        state of costs no snapshot."""
        st = self._state
        if st is None:
            self._state = st = self._snapshot()
        return st

    @property
    def age_s(self) -> float:
        """``state.age_s`` without making the snapshot."""
        return float(self._age)

    @property
    def dead_reckoning(self) -> bool:
        """``state.dead_reckoning`` without making the snapshot."""
        return bool(self._age >= self.cfg.dead_reckoning_after_s)

    @property
    def residual(self) -> np.ndarray:
        """``state.residual`` (read-only) without making the snapshot."""
        res = self._residual
        if res is None:
            self._residual = res = _frozen_copy(self._res3)
        return res

    def estimate_parts(self) -> tuple[np.ndarray, np.ndarray, float, float, bool]:
        """(η̂ copy (writable), ``state.v_xy``, r̂, ``age_s``, ``dead_reckoning``) without
        making the snapshot; the same numbers as reading them from :attr:`state`."""
        x = self._x
        x0, x1, x2, x3, x4, x5 = x[:6].tolist()
        c, s = math.cos(x2), math.sin(x2)
        age = self._age
        return (x[0:3].copy(), np.array([c * x3 - s * x4, s * x3 + c * x4]), x5,
                float(age), bool(age >= self.cfg.dead_reckoning_after_s))

    def _snapshot(self) -> ObserverState:
        x = _frozen_copy(self._x)  # one copy; its slices are read-only views
        age = self._age
        cfg = self.cfg
        res = self.residual
        return ObserverState(
            eta=x[0:3], nu=x[3:6], b=x[6:9],
            residual=res,  # read-only, replaced (never changed) by update
            dead_reckoning=bool(age >= cfg.dead_reckoning_after_s),
            age_s=float(age),
            sigma_pos_m=float(cfg.pos_sigma0_m + cfg.pos_sigma_growth_mps * age),
        )

    def update(self, dt: float, y: np.ndarray | None, tau_body: np.ndarray) -> ObserverState:
        """Advance by ``dt`` [s] (>= 0) and inject ``y`` (pose at the end of the interval)."""
        tau_a = np.asarray(tau_body, dtype=float).reshape(3)
        if y is None:
            self.advance(dt, False, 0.0, 0.0, 0.0, float(tau_a[0]), float(tau_a[1]), float(tau_a[2]))
        else:
            ya = np.asarray(y, dtype=float).reshape(3)
            self.advance(dt, True, float(ya[0]), float(ya[1]), float(ya[2]),
                         float(tau_a[0]), float(tau_a[1]), float(tau_a[2]))
        return self.state

    def advance(self, dt: float, has_y: bool, y0: float, y1: float, y2: float,
                tx: float, ty: float, tn: float) -> None:
        """:meth:`update` with the measurement (``has_y``: y = (y0, y1, y2)) and the force
        as floats, and no snapshot made (read :attr:`state` for it)."""
        dt = float(dt)
        if not (dt >= 0.0) or not math.isfinite(dt):
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tn)):
            tx = ty = tn = 0.0
        meas = bool(has_y) and math.isfinite(y0) and math.isfinite(y1) and math.isfinite(y2)
        if meas:
            r = _advance(self.params, self._x, dt, self._max_step, True, float(y0), float(y1),
                         float(y2), float(tx), float(ty), float(tn))
            self._res3 = r  # ỹ against the prediction at the measurement time (Euler)
            self._residual = None
        elif dt > 0.0:
            _advance(self.params, self._x, dt, self._max_step, False, 0.0, 0.0, 0.0,
                     float(tx), float(ty), float(tn))
        if meas and dt > 0.0:
            self._age = 0.0
        else:
            self._age += dt  # (a measurement with dt = 0 cannot be injected)
        self._state = None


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
