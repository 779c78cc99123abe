"""3-DOF manoeuvring model of the C/S Saucer (thesis ch. 5.2 and 6.4.1, DESIGN.md §3).

Kinematics (eq. 5.3-5.4)::

    η̇ = R(ψ) ν,          R(ψ) = [[cos ψ, -sin ψ, 0],
                                 [sin ψ,  cos ψ, 0],
                                 [0,      0,     1]]

Kinetics (eq. 5.6 with g(η) = 0 and no current, so ν_r = ν)::

    M ν̇ = τ - C(ν) ν - D ν - Dnl(ν) ν

    M      = diag(m_u, m_v, m_r)                         (eq. 5.7)
    C(ν)   = [[0, -m r, 0], [m r, 0, 0], [0, 0, 0]]       (eq. 5.8, m of DESIGN §6)
    D      = diag(X_u, Y_v, N_r)                          (eq. 5.9)
    Dnl(ν) = diag(c_u |u|, c_v |v|, c_r |r|)              (eq. 5.10)

Actuators (eq. 6.22-6.23): τ = T f with three fixed azimuth thrusters. Each commanded
thruster force passes a dead band, a saturation ±f_max and a first-order lag
``ḟ = (f_c - f) / T_f``.

The state is integrated with a fixed-step classical Runge-Kutta (RK4) scheme; the thruster
lag is discretised exactly and its (known, exponential) trajectory over the step is fed to
the RK4 stages, so the rigid body sees the same thrust the lag produces.

The step is a numba kernel (:func:`advance`, no fastmath: IEEE arithmetic in the order
written, so the compiled step gives the same bits as the same expressions interpreted);
:meth:`VesselModel.advance` runs all the physics steps up to a time in one call (the
simulator's 200 Hz steps between two 50 Hz control ticks) and returns every intermediate
state for the sensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from console.config import VesselConfig
from console.gnc.angles import ssa_nb
from console.gnc.control import thrust_matrix  # one T for the simulator and the allocator

# Layout of the parameter vector of the kernels (VesselModel.params).
_P_M, _P_D, _P_C, _P_MC, _P_T, _P_FMAX, _P_DEAD, _P_TAUF = 0, 3, 6, 9, 10, 19, 20, 21
_N_PARAMS = 22
_ZERO3 = np.zeros(3)
STATE_COLS = 11
"""Columns of a row of :meth:`VesselModel.advance`'s output: x, y, ψ, u, v, r, f1, f2, f3,
the time after the step [s] and the distance travelled so far [m]."""


@numba.njit(cache=True, inline="always")
def _rates_nb(p, psi, u, v, r, X, Y, N, cx, cy):
    """Scalar right-hand side (ẋ, ẏ, ψ̇, u̇, v̇, ṙ): see :meth:`VesselModel._rates`."""
    c, s = math.cos(psi), math.sin(psi)
    mc = p[_P_MC]
    # η̇ = R(ψ) ν  (eq. 5.4)
    xd = c * u - s * v
    yd = s * u + c * v
    ur = u - (c * cx + s * cy)
    vr = v - (-s * cx + c * cy)
    # M ν̇ = τ - C(ν)ν - Dν_r - Dnl(ν_r)ν_r  (eq. 5.6); C(ν)ν = [-m r v, m r u, 0]
    ud = (X + mc * r * v - (p[_P_D] + p[_P_C] * abs(ur)) * ur) / p[_P_M]
    vd = (Y - mc * r * u - (p[_P_D + 1] + p[_P_C + 1] * abs(vr)) * vr) / p[_P_M + 1]
    rd = (N - (p[_P_D + 2] + p[_P_C + 2] * abs(r)) * r) / p[_P_M + 2]
    return xd, yd, r, ud, vd, rd


@numba.njit(cache=True, inline="always")
def _target(p, fc):
    """One thruster's command after the dead band and the saturation."""
    fm = p[_P_FMAX]
    if not math.isfinite(fc) or abs(fc) < p[_P_DEAD]:
        fc = 0.0
    return fm if fc > fm else (-fm if fc < -fm else fc)


@numba.njit(cache=True, inline="always")
def _tau(p, f0, f1, f2, ex, ey, en):
    """τ = T f + τ_ext (eq. 6.22)."""
    T = _P_T
    return (p[T] * f0 + p[T + 1] * f1 + p[T + 2] * f2 + ex,
            p[T + 3] * f0 + p[T + 4] * f1 + p[T + 5] * f2 + ey,
            p[T + 6] * f0 + p[T + 7] * f1 + p[T + 8] * f2 + en)


@numba.njit(cache=True, inline="always")
def _rk4(p, tg0, tg1, tg2, ex, ey, en, cx, cy, x, y, psi, u, v, r, fa0, fa1, fa2, t, t_end,
         dt_max, dist, tf):
    """One RK4 step of at most ``dt_max`` (see :func:`advance`): the state, the thrust, the
    time and the distance after it."""
    dt = min(dt_max, t_end - t)
    if tf > 0.0:  # exact discretisation of ḟ = (f_c - f)/T_f over the step and its half
        e = math.exp(-dt / tf)
        eh = math.exp(-0.5 * dt / tf)
    else:
        e = eh = 0.0
    # thruster forces at the RK4 stage times 0, dt/2, dt: f(t) = f_c + (f0 - f_c) e^{-t/T}
    fh0, fh1, fh2 = tg0 + (fa0 - tg0) * eh, tg1 + (fa1 - tg1) * eh, tg2 + (fa2 - tg2) * eh
    fb0, fb1, fb2 = tg0 + (fa0 - tg0) * e, tg1 + (fa1 - tg1) * e, tg2 + (fa2 - tg2) * e
    ta = _tau(p, fa0, fa1, fa2, ex, ey, en)
    th = _tau(p, fh0, fh1, fh2, ex, ey, en)
    tb = _tau(p, fb0, fb1, fb2, ex, ey, en)
    h2 = 0.5 * dt
    k1 = _rates_nb(p, psi, u, v, r, ta[0], ta[1], ta[2], cx, cy)
    k2 = _rates_nb(p, psi + h2 * k1[2], u + h2 * k1[3], v + h2 * k1[4], r + h2 * k1[5],
                   th[0], th[1], th[2], cx, cy)
    k3 = _rates_nb(p, psi + h2 * k2[2], u + h2 * k2[3], v + h2 * k2[4], r + h2 * k2[5],
                   th[0], th[1], th[2], cx, cy)
    k4 = _rates_nb(p, psi + dt * k3[2], u + dt * k3[3], v + dt * k3[4], r + dt * k3[5],
                   tb[0], tb[1], tb[2], cx, cy)
    w = dt / 6.0
    x1 = x + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    y1 = y + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    psi = ssa_nb(psi + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))
    u = u + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    v = v + w * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
    r = r + w * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
    dist = dist + math.hypot(x1 - x, y1 - y)
    return x1, y1, psi, u, v, r, fb0, fb1, fb2, t + dt, dist


@numba.njit(cache=True)
def advance(p, s, f_cmd, ext, cx, cy, t, t_end, dt_max, eps, dist, out):
    """RK4 steps of at most ``dt_max`` from state ``s`` (9,) at time ``t`` until ``t_end``
    (the last step shorter; a remainder up to ``eps`` is left), under thruster command ``f_cmd`` (3,) and the body force
    ``ext`` (3,) and world current (cx, cy) held over them.  Row i of ``out`` (n, 11) gets
    the state after step i, its time and the distance travelled (``dist`` + the straight
    segments of the steps).  Returns the number of steps (at most ``out.shape[0]``)."""
    tg0, tg1, tg2 = _target(p, f_cmd[0]), _target(p, f_cmd[1]), _target(p, f_cmd[2])
    ex, ey, en = ext[0], ext[1], ext[2]
    x, y, psi, u, v, r = s[0], s[1], s[2], s[3], s[4], s[5]
    fa0, fa1, fa2 = s[6], s[7], s[8]
    tf = p[_P_TAUF]
    n = 0
    while t + eps < t_end and n < out.shape[0]:
        x, y, psi, u, v, r, fa0, fa1, fa2, t, dist = _rk4(
            p, tg0, tg1, tg2, ex, ey, en, cx, cy, x, y, psi, u, v, r, fa0, fa1, fa2, t, t_end,
            dt_max, dist, tf)
        o = out[n]
        o[0], o[1], o[2], o[3], o[4], o[5] = x, y, psi, u, v, r
        o[6], o[7], o[8], o[9], o[10] = fa0, fa1, fa2, t, dist
        n += 1
    return n


def rotation(psi: float) -> np.ndarray:
    """R(ψ) of eq. 5.3: body -> world for a 3-DOF vector."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def warmup() -> None:
    """Compile (or load from numba's on-disk cache) :func:`advance`; the first
    :class:`VesselModel` of a process does this when it is made, so no loop compiles it."""
    if not _WARM[0]:
        _WARM[0] = True
        p = np.ones(_N_PARAMS)
        advance(p, np.zeros(9), np.zeros(3), _ZERO3, 0.0, 0.0, 0.0, 0.01, 0.005, 1e-12, 0.0,
                np.empty((3, STATE_COLS)))


_WARM = [False]


@dataclass
class VesselState:
    """Simulated vessel state."""

    eta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """η = [x, y, ψ] in the world frame [m, m, rad] (eq. 5.1)."""
    nu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """ν = [u, v, r] body-fixed velocity [m/s, m/s, rad/s] (eq. 5.2)."""
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """f = [f_1, f_2, f_3], forces the thrusters actually produce [N] (eq. 6.22)."""

    def __post_init__(self) -> None:
        self.eta = np.asarray(self.eta, dtype=float).reshape(3)
        self.nu = np.asarray(self.nu, dtype=float).reshape(3)
        self.thrust = np.asarray(self.thrust, dtype=float).reshape(3)

    def copy(self) -> "VesselState":
        return VesselState(self.eta.copy(), self.nu.copy(), self.thrust.copy())

    @classmethod
    def of_row(cls, row: np.ndarray) -> "VesselState":
        """The state in the first 9 values of a row of :meth:`VesselModel.advance` (copied)."""
        st = cls.__new__(cls)
        c = row[0:9].copy()  # one copy; η, ν and f are views of it (SimBackend keeps it)
        st.eta, st.nu, st.thrust = c[0:3], c[3:6], c[6:9]
        return st

    def row(self) -> np.ndarray:
        """(9,) = [η, ν, f], the kernels' state vector."""
        return np.concatenate((self.eta, self.nu, self.thrust))


class VesselModel:
    """The C/S Saucer: thruster dynamics + rigid body, stepped with RK4.

    ``advance``/``step`` are the hot path (200 steps per simulated second at dt = 5 ms):
    the dynamics are a compiled scalar kernel (module docstring).
    """

    def __init__(self, cfg: VesselConfig | None = None) -> None:
        self.cfg = cfg = cfg if cfg is not None else VesselConfig()
        self.T = thrust_matrix(cfg)
        """Thrust configuration matrix (eq. 6.23)."""
        self.M = np.diag(cfg.mass_kg).astype(float)
        """Inertia matrix incl. added mass, eq. 5.7 [kg, kg, kg m²]."""
        self.D = np.diag(cfg.linear_damping).astype(float)
        """Linear damping, eq. 5.9."""
        # The model's numbers, as scalars and as the kernels' parameter vector.
        self._m = tuple(float(v) for v in cfg.mass_kg)
        self._d = tuple(float(v) for v in cfg.linear_damping)
        self._c = tuple(float(v) for v in cfg.quadratic_damping)
        self._mc = float(cfg.coriolis_mass_kg)
        self._f_max = float(cfg.thrust_max_n)
        self._dead = float(cfg.thruster_dead_band_n)
        self._tau_f = float(cfg.thruster_time_constant_s)
        p = np.zeros(_N_PARAMS)
        p[_P_M:_P_M + 3], p[_P_D:_P_D + 3], p[_P_C:_P_C + 3] = self._m, self._d, self._c
        p[_P_MC], p[_P_T:_P_T + 9] = self._mc, self.T.ravel()
        p[_P_FMAX], p[_P_DEAD], p[_P_TAUF] = self._f_max, self._dead, self._tau_f
        self.params = p
        """The model as the kernels' parameter vector."""
        warmup()

    # ------------------------------------------------------------------ model terms
    def coriolis(self, nu: np.ndarray) -> np.ndarray:
        """C(ν) of eq. 5.8 (with the lab's m, DESIGN §6)."""
        m, r = self._mc, float(nu[2])
        return np.array([[0.0, -m * r, 0.0], [m * r, 0.0, 0.0], [0.0, 0.0, 0.0]])

    def nonlinear_damping(self, nu: np.ndarray) -> np.ndarray:
        """Dnl(ν) = diag(c_u|u|, c_v|v|, c_r|r|) of eq. 5.10."""
        return np.diag(np.asarray(self.cfg.quadratic_damping) * np.abs(nu))

    def thruster_target(self, f_cmd: np.ndarray) -> np.ndarray:
        """Commanded forces after dead band and saturation (what the lag converges to)."""
        f = np.clip(np.asarray(f_cmd, dtype=float), -self._f_max, self._f_max)
        if self._dead > 0.0:
            f = np.where(np.abs(f) < self._dead, 0.0, f)
        return np.where(np.isfinite(f), f, 0.0)

    def derivatives(
        self, eta: np.ndarray, nu: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(η̇, ν̇) for body force τ = [X, Y, N] [N, N, N m] (eq. 5.4 and 5.6).

        ν̇ = M⁻¹ (τ - C(ν)ν - Dν - Dnl(ν)ν).
        """
        d = self._rates(float(eta[2]), float(nu[0]), float(nu[1]), float(nu[2]),
                        float(tau[0]), float(tau[1]), float(tau[2]))
        return np.array(d[:3]), np.array(d[3:])

    def _rates(
        self, psi: float, u: float, v: float, r: float, X: float, Y: float, N: float,
        cx: float = 0.0, cy: float = 0.0,
    ) -> tuple[float, float, float, float, float, float]:
        """Scalar right-hand side: (ẋ, ẏ, ψ̇, u̇, v̇, ṙ); ``cx, cy``: a constant, irrotational
        current in the world frame [m/s] (Fossen 2011, ch. 10.3: the damping acts on the
        velocity relative to the water, ν_r = ν - R(ψ)ᵀ V_c; C and M on ν, a simplification
        for a current much slower than the vessel's own accelerations)."""
        return _rates_nb(self.params, float(psi), float(u), float(v), float(r), float(X),
                         float(Y), float(N), float(cx), float(cy))

    # ------------------------------------------------------------------ integration
    def advance(
        self, s: np.ndarray, f_cmd: np.ndarray, t: float, t_end: float, dt: float,
        tau_ext: np.ndarray | None = None, current: tuple[float, float] = (0.0, 0.0),
        dist: float = 0.0, max_steps: int | None = None, eps: float = 1e-12,
    ) -> np.ndarray:
        """RK4 steps of ``dt`` [s] (the last one shorter) from state row ``s`` = [η, ν, f] (9,)
        at time ``t`` to ``t_end`` (a remainder below ``eps`` is not stepped), under ``f_cmd``,
        ``tau_ext`` and ``current`` held over them (see :meth:`step`), at most ``max_steps``.

        Returns the (n, :data:`STATE_COLS`) rows after each step: state, time, and ``dist``
        plus the distance travelled.  One compiled call for all the steps."""
        n = int((t_end - t) / dt) + 2 if max_steps is None else int(max_steps)
        out = np.empty((max(n, 0), STATE_COLS))
        ext = _ZERO3 if tau_ext is None else np.ascontiguousarray(tau_ext, dtype=float)
        k = advance(self.params, np.ascontiguousarray(s, dtype=float),
                    np.ascontiguousarray(f_cmd, dtype=float), ext, float(current[0]),
                    float(current[1]), float(t), float(t_end), float(dt), float(eps),
                    float(dist), out)
        return out[:k]

    def step(
        self,
        state: VesselState,
        f_cmd: np.ndarray,
        dt: float,
        tau_ext: np.ndarray | None = None,
        current: tuple[float, float] = (0.0, 0.0),
    ) -> VesselState:
        """Advance ``state`` by ``dt`` [s] under thruster command ``f_cmd`` [N] (3,).

        ``tau_ext`` is an optional extra body-frame force [X, Y, N] held over the step
        (disturbances, tests); ``current`` a world-frame water velocity [m/s] (see
        :meth:`_rates`). Returns a new state; ``state`` is not modified.
        """
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        rows = self.advance(state.row(), f_cmd, 0.0, dt, dt, tau_ext, current,
                            max_steps=1, eps=0.0)
        return VesselState.of_row(rows[0])

    def simulate(
        self, state: VesselState, f_cmd: np.ndarray, dt: float, duration_s: float,
        tau_ext: np.ndarray | None = None,
    ) -> VesselState:
        """Hold ``f_cmd`` for ``duration_s`` (rounded to whole steps); return the end state."""
        n = max(0, int(round(duration_s / dt)))
        for _ in range(n):
            state = self.step(state, f_cmd, dt, tau_ext)
        return state
