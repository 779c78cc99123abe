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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from console.config import VesselConfig
from console.gnc.angles import ssa
from console.gnc.control import thrust_matrix  # one T for the simulator and the allocator


def rotation(psi: float) -> np.ndarray:
    """R(ψ) of eq. 5.3: body -> world for a 3-DOF vector."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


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


class VesselModel:
    """The C/S Saucer: thruster dynamics + rigid body, stepped with RK4.

    ``step`` is the hot path (200 calls per simulated second at dt = 5 ms): the dynamics
    are written out in scalar arithmetic, so a step allocates only the returned state.
    """

    def __init__(self, cfg: VesselConfig | None = None) -> None:
        self.cfg = cfg = cfg if cfg is not None else VesselConfig()
        self.T = thrust_matrix(cfg)
        """Thrust configuration matrix (eq. 6.23)."""
        self.M = np.diag(cfg.mass_kg).astype(float)
        """Inertia matrix incl. added mass, eq. 5.7 [kg, kg, kg m²]."""
        self.D = np.diag(cfg.linear_damping).astype(float)
        """Linear damping, eq. 5.9."""
        # Scalars for the hot path.
        self._m = tuple(float(v) for v in cfg.mass_kg)
        self._d = tuple(float(v) for v in cfg.linear_damping)
        self._c = tuple(float(v) for v in cfg.quadratic_damping)
        self._mc = float(cfg.coriolis_mass_kg)
        self._T = tuple(tuple(float(v) for v in row) for row in self.T)
        self._f_max = float(cfg.thrust_max_n)
        self._dead = float(cfg.thruster_dead_band_n)
        self._tau_f = float(cfg.thruster_time_constant_s)
        self._lag_dt = -1.0
        self._lag_e = 0.0
        self._lag_eh = 0.0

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
        c, s = math.cos(psi), math.sin(psi)
        mu, mv, mr = self._m
        du, dv, dr = self._d
        cu, cv, cr = self._c
        mc = self._mc
        # η̇ = R(ψ) ν  (eq. 5.4)
        xd = c * u - s * v
        yd = s * u + c * v
        ur = u - (c * cx + s * cy)
        vr = v - (-s * cx + c * cy)
        # M ν̇ = τ - C(ν)ν - Dν_r - Dnl(ν_r)ν_r  (eq. 5.6); C(ν)ν = [-m r v, m r u, 0]
        ud = (X + mc * r * v - (du + cu * abs(ur)) * ur) / mu
        vd = (Y - mc * r * u - (dv + cv * abs(vr)) * vr) / mv
        rd = (N - (dr + cr * abs(r)) * r) / mr
        return xd, yd, r, ud, vd, rd

    # ------------------------------------------------------------------ integration
    def _lag_factors(self, dt: float) -> None:
        """Exact discretisation of ḟ = (f_c - f)/T_f: e = exp(-dt/T_f), also at dt/2."""
        if dt == self._lag_dt:
            return
        self._lag_dt = dt
        if self._tau_f > 0.0:
            self._lag_e = math.exp(-dt / self._tau_f)
            self._lag_eh = math.exp(-0.5 * dt / self._tau_f)
        else:
            self._lag_e = self._lag_eh = 0.0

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
        self._lag_factors(dt)
        fm, dead = self._f_max, self._dead
        # Dead band, then saturation of each command.
        tgt = [0.0, 0.0, 0.0]
        for i in range(3):
            fc = float(f_cmd[i])
            if not math.isfinite(fc) or abs(fc) < dead:
                fc = 0.0
            tgt[i] = fm if fc > fm else (-fm if fc < -fm else fc)
        # Thruster forces at the RK4 stage times 0, dt/2, dt: f(t) = f_c + (f0 - f_c) e^{-t/T}
        f0 = state.thrust
        e, eh = self._lag_e, self._lag_eh
        fa = [float(f0[i]) for i in range(3)]
        fh = [tgt[i] + (fa[i] - tgt[i]) * eh for i in range(3)]
        fb = [tgt[i] + (fa[i] - tgt[i]) * e for i in range(3)]
        (t00, t01, t02), (t10, t11, t12), (t20, t21, t22) = self._T
        if tau_ext is None:
            ex = ey = en = 0.0
        else:
            ex, ey, en = float(tau_ext[0]), float(tau_ext[1]), float(tau_ext[2])

        def tau(f: list[float]) -> tuple[float, float, float]:  # τ = T f (eq. 6.22)
            return (t00 * f[0] + t01 * f[1] + t02 * f[2] + ex,
                    t10 * f[0] + t11 * f[1] + t12 * f[2] + ey,
                    t20 * f[0] + t21 * f[1] + t22 * f[2] + en)

        ta, th, tb = tau(fa), tau(fh), tau(fb)
        x, y, psi = (float(q) for q in state.eta)
        u, v, r = (float(q) for q in state.nu)
        rates = self._rates
        h2 = 0.5 * dt
        cx, cy = float(current[0]), float(current[1])
        k1 = rates(psi, u, v, r, *ta, cx, cy)
        k2 = rates(psi + h2 * k1[2], u + h2 * k1[3], v + h2 * k1[4], r + h2 * k1[5], *th, cx, cy)
        k3 = rates(psi + h2 * k2[2], u + h2 * k2[3], v + h2 * k2[4], r + h2 * k2[5], *th, cx, cy)
        k4 = rates(psi + dt * k3[2], u + dt * k3[3], v + dt * k3[4], r + dt * k3[5], *tb, cx, cy)
        w = dt / 6.0
        out = [0.0] * 6
        s0 = (x, y, psi, u, v, r)
        for i in range(6):
            out[i] = s0[i] + w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        out[2] = ssa(out[2])
        return VesselState(np.array(out[:3]), np.array(out[3:]), np.array(fb))

    def simulate(
        self, state: VesselState, f_cmd: np.ndarray, dt: float, duration_s: float,
        tau_ext: np.ndarray | None = None,
    ) -> VesselState:
        """Hold ``f_cmd`` for ``duration_s`` (rounded to whole steps); return the end state."""
        n = max(0, int(round(duration_s / dt)))
        for _ in range(n):
            state = self.step(state, f_cmd, dt, tau_ext)
        return state
