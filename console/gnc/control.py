"""Motion control of the C/S Saucer (thesis ch. 6.4): reference filter, velocity-P /
heading-PD controller and thrust allocation.

Data flow per control tick: LOS/DW velocity demand V_xyd -> :class:`ReferenceFilter`
(eq. 6.25) -> :class:`VelocityHeadingController` (eq. 6.30-6.31) -> τ_body ->
:class:`ThrustAllocator` (eq. 6.22-6.24) -> thruster forces f.

Frames: world = NED-like basin frame, ψ positive from x towards y; body ν = [u, v, r];
``R(ψ)`` of eq. 5.3 maps body to world, so ``R^T(ψ)`` maps world forces into the body.
"""

from __future__ import annotations

import math

import numpy as np

from console.config import ControlConfig, VesselConfig
from console.gnc.angles import rot3, ssa

_F64 = np.dtype(np.float64)

__all__ = [
    "ReferenceFilter",
    "thrust_matrix",
    "ThrustAllocator",
    "VelocityHeadingController",
]


class ReferenceFilter:
    """First-order Butterworth low-pass ``b(s) = ω_c / (s + ω_c)`` (eq. 6.25), per component.

    Exact (zero-order-hold) discretisation for a step ``dt``:
    ``y ← a·y + (1 − a)·u`` with ``a = exp(−ω_c·dt)``, so a step input reaches
    1 − e^{−1} ≈ 63.2 % after 1/ω_c seconds for any step size.

    ``cutoff_rad_s`` = ω_c [rad/s] (``ControlConfig.ref_cutoff_rad_s``); ``dim`` = length of
    the filtered vector (2 for V_xyd).
    """

    def __init__(self, cutoff_rad_s: float, dim: int = 2) -> None:
        if not (math.isfinite(cutoff_rad_s) and cutoff_rad_s > 0):
            raise ValueError(f"cutoff_rad_s must be > 0, got {cutoff_rad_s}")
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.cutoff_rad_s = float(cutoff_rad_s)
        self.dim = int(dim)
        self._y: list[float] = [0.0] * self.dim
        """y as floats (an array is made for each caller)."""
        self._dt = math.nan  # the last dt and its (a, 1 − a); NaN matches no dt
        self._ab = (math.nan, math.nan)

    def reset(self, value: np.ndarray | None = None) -> None:
        """Set the filter state to ``value`` (e.g. the current velocity estimate), or zero."""
        if value is None:
            self._y = [0.0] * self.dim
        else:
            self._y = np.array(value, dtype=float).reshape(self.dim).tolist()

    @property
    def value(self) -> np.ndarray:
        """Current filter output y (a copy)."""
        return np.array(self._y, dtype=float)

    def update(self, u: np.ndarray, dt: float) -> np.ndarray:
        """Advance by ``dt`` [s] with input ``u`` held over the step; returns y (a copy)."""
        if dt < 0:
            raise ValueError(f"dt must be >= 0, got {dt}")
        if type(u) is not np.ndarray or u.dtype != _F64 or u.shape != (self.dim,):
            u = np.asarray(u, dtype=float).reshape(self.dim)
        if dt == self._dt:  # exp of the same dt (the control period, tick after tick)
            a, b = self._ab
        else:
            a = math.exp(-self.cutoff_rad_s * dt)
            b = 1.0 - a  # element by element: the same arithmetic as a·y + (1 − a)·u on arrays
            self._dt, self._ab = dt, (a, b)
        self._y = ys = [a * yi + b * xi for yi, xi in zip(self._y, u.tolist())]
        return np.array(ys, dtype=float)


def thrust_matrix(cfg: VesselConfig) -> np.ndarray:
    """Thrust configuration matrix T of ``τ = T f`` (eq. 6.22-6.23), 3 × 3.

    Column i = ``[cos α_i, sin α_i, r_t]``: thruster i pushes along body angle α_i
    (``cfg.thruster_angles_deg``) and sits tangentially on the circle of radius
    r_t = ``cfg.thruster_radius_m``, so each gives the yaw moment r_t·f_i.  For α = 90°, −30°,
    −150° this is the thesis' ``[[0, sin 2π/3, sin 4π/3], [1, cos 2π/3, cos 4π/3],
    [r_t, r_t, r_t]]``.  τ = [X, Y, N] in [N, N, N m], f in [N].
    """
    a = np.deg2rad(np.asarray(cfg.thruster_angles_deg, dtype=float))
    return np.vstack([np.cos(a), np.sin(a), np.full_like(a, cfg.thruster_radius_m)])


class ThrustAllocator:
    """``f = T^{-1} τ`` (eq. 6.24) with saturation at ±``cfg.thrust_max_n``.

    Saturation (decision): when some |f_i| exceeds f_max the whole vector f is scaled by
    ``f_max / max|f_i|``.  Then ``T f = c·τ`` with 0 < c < 1: the direction of the
    generalised force τ (force direction *and* the force/moment ratio) is kept and only
    its magnitude shrinks.  A non-finite τ gives zero thrust (safe stop).

    After each :meth:`allocate`: ``last_saturated`` (bool), ``last_scale`` (c, 1.0 when not
    saturated, 0.0 for a non-finite τ) and ``last_nonfinite`` (bool).
    """

    def __init__(self, cfg: VesselConfig) -> None:
        self.cfg = cfg  # thrust_max_n in (0, 100]: validated by console.config
        self.T = thrust_matrix(cfg)
        self.T_inv = np.linalg.inv(self.T)
        self.f_max = float(cfg.thrust_max_n)
        self.last_saturated = False
        self.last_scale = 1.0
        self.last_nonfinite = False

    def allocate(self, tau_body: np.ndarray) -> np.ndarray:
        """Thruster forces f (3,) [N] for the body-frame generalised force τ = [X, Y, N]."""
        tau = tau_body
        if type(tau) is not np.ndarray or tau.dtype != _F64 or tau.shape != (3,):
            tau = np.asarray(tau_body, dtype=float).reshape(3)
        t0, t1, t2 = tau.tolist()
        if not (math.isfinite(t0) and math.isfinite(t1) and math.isfinite(t2)):
            self.last_saturated, self.last_scale, self.last_nonfinite = False, 0.0, True
            return np.zeros(3)
        f = self.T_inv @ tau
        f0, f1, f2 = f.tolist()
        peak = max(abs(f0), abs(f1), abs(f2))
        if math.isnan(f0) or math.isnan(f1) or math.isnan(f2):  # np.max propagates NaN
            peak = math.nan
        self.last_nonfinite = False
        if peak > self.f_max:
            self.last_saturated = True
            self.last_scale = self.f_max / peak
            f = f * self.last_scale
        else:
            self.last_saturated = False
            self.last_scale = 1.0
        return f


class VelocityHeadingController:
    """Velocity P and heading PD controller of eq. 6.30-6.31.

    ``K_p = diag(k_pv, k_pv, k_ph)``, ``K_d = diag(0, 0, k_dh)`` (eq. 6.30) with
    k_pv = ``cfg.kp_velocity`` [N s/m], k_ph = ``cfg.kp_heading`` [N m/rad],
    k_dh = ``cfg.kd_heading`` [N m s/rad]::

        τ_body = R^T(ψ̂) K_p [V_xyd − v̂_xy ; ssa(ψ_d − ψ̂)] − K_d [0 ; 0 ; r̂]     (6.31)

    R^T(ψ̂) (eq. 5.3 transposed) rotates the world-frame force into the body and leaves the
    yaw moment unchanged.  The velocity loop is P only, so a steady offset remains
    (ch. 6.4.4); the heading error is wrapped with :func:`ssa`.
    """

    def __init__(self, cfg: ControlConfig) -> None:
        self.cfg = cfg
        self.Kp = np.diag([cfg.kp_velocity, cfg.kp_velocity, cfg.kp_heading])
        self.Kd = np.diag([0.0, 0.0, cfg.kd_heading])
        self.Kd.setflags(write=False)
        self._kd_diag = self.Kd  # update() takes Kd's one entry while Kd is this matrix
        self.Kp.setflags(write=False)
        self._kp_diag = self.Kp  # and Kp's diagonal while Kp is this one
        self._kp = (float(cfg.kp_velocity), float(cfg.kp_velocity), float(cfg.kp_heading))

    def update(
        self,
        v_xy_desired: np.ndarray,
        psi_d: float,
        eta_hat: np.ndarray,
        v_xy_hat: np.ndarray,
        r_hat: float,
    ) -> np.ndarray:
        """τ_body (3,) = [X, Y, N] [N, N, N m].

        ``v_xy_desired`` V_xyd (2,) and ``v_xy_hat`` v̂_xy (2,) are world-frame velocities
        [m/s]; ``psi_d`` ψ_d [rad]; ``eta_hat`` η̂ = [x, y, ψ] (only ψ̂ is used); ``r_hat``
        r̂ [rad/s].
        """
        vd0, vd1 = _floats(v_xy_desired, 2)
        vh0, vh1 = _floats(v_xy_hat, 2)
        if type(eta_hat) is np.ndarray and eta_hat.dtype == _F64 and eta_hat.shape == (3,):
            psi_hat = float(eta_hat[2])
        else:
            psi_hat = float(np.asarray(eta_hat, dtype=float).reshape(3)[2])
        e0, e1, e2 = vd0 - vh0, vd1 - vh1, ssa(float(psi_d) - psi_hat)
        r = float(r_hat)
        w = None
        if self.Kp is self._kp_diag:
            # Kp @ err for the diagonal Kp made at construction, row by row kp_i·e_i plus
            # two products 0·e_j: for finite e those are ±0, which leave a non-zero kp_i·e_i
            # as it is in any summation order, with or without FMA. A zero or non-finite
            # product (where the zeros' signs or a NaN could matter) takes the matmul.
            k0, k1, k2 = self._kp
            p0, p1, p2 = k0 * e0, k1 * e1, k2 * e2
            # (a finite non-zero product has a finite factor)
            if p0 != 0.0 and p1 != 0.0 and p2 != 0.0 and math.isfinite(p0) \
                    and math.isfinite(p1) and math.isfinite(p2):
                w = (p0, p1, p2)
        if w is None:
            wa = self.Kp @ np.array([e0, e1, e2])
            w0, w1, w2 = wa.tolist()
        else:
            w0, w1, w2 = w
        rt = _rotate_back(psi_hat, w0, w1, w2)
        if rt is None:
            tau = rot3(psi_hat).T @ np.array([w0, w1, w2])
            if self.Kd is self._kd_diag and math.isfinite(r):
                tau[2] -= self._kd_diag[2, 2] * r + 0.0
                return tau
            return tau - self.Kd @ np.array([0.0, 0.0, r])
        t0, t1, t2 = rt
        if self.Kd is self._kd_diag and math.isfinite(r):
            # Kd @ [0, 0, r] for Kd = diag(0, 0, kd), in any summation order and with or
            # without FMA: rows 0 and 1 are +0.0 (x - 0.0 is x) and row 2 is kd·r + 0.0
            return np.array([t0, t1, t2 - (self._kd_diag[2, 2] * r + 0.0)])
        return np.array([t0, t1, t2]) - self.Kd @ np.array([0.0, 0.0, r])


def _floats(a, n: int) -> list[float]:
    """``np.asarray(a, dtype=float).reshape(n).tolist()``, without the two calls for a
    float64 array that already has that shape."""
    if type(a) is np.ndarray and a.dtype == _F64 and a.shape == (n,):
        return a.tolist()
    return np.asarray(a, dtype=float).reshape(n).tolist()


def _rotate_back_plain(psi: float, w0: float, w1: float, w2: float):
    """``rot3(ψ).T @ [w0, w1, w2]`` as numpy's matmul computes it here: per row the three
    products summed left to right, no FMA (``[[c, s, 0], [−s, c, 0], [0, 0, 1]]``). None
    where the summation order could show — a row that comes out ±0 (its zeros' signs
    depend on where the sum starts) or a value that is not finite (NaN's bits): the caller
    takes the matmul then."""
    c, s = math.cos(psi), math.sin(psi)
    t0 = c * w0 + s * w1 + 0.0 * w2
    t1 = -s * w0 + c * w1 + 0.0 * w2
    t2 = 0.0 * w0 + 0.0 * w1 + 1.0 * w2
    if t0 == 0.0 or t1 == 0.0 or t2 == 0.0 or not (
            math.isfinite(t0) and math.isfinite(t1) and math.isfinite(t2)):
        return None
    return t0, t1, t2


def _plain_matches_matmul() -> bool:
    """Whether this numpy/BLAS computes ``rot3(ψ).T @ w`` as :func:`_rotate_back_plain`
    does, bit for bit, on 256 random (ψ, w) over many magnitudes (with FMA or another
    order about half of them differ). Checked once per process; otherwise the controller
    keeps the matmul."""
    rng = np.random.default_rng(24)
    psi = rng.uniform(-7.0, 7.0, 256)
    w = rng.normal(size=(256, 3)) * 10.0 ** rng.uniform(-4.0, 4.0, (256, 3))
    for k in range(256):
        w0, w1, w2 = w[k].tolist()
        got = _rotate_back_plain(float(psi[k]), w0, w1, w2)
        ref = rot3(float(psi[k])).T @ w[k]
        if got is None or np.array(got).tobytes() != ref.tobytes():
            return False
    return True


def _rotate_back(psi: float, w0: float, w1: float, w2: float):
    """:func:`_rotate_back_plain` once :func:`_plain_matches_matmul` said yes (the first
    call asks), else None (the caller's matmul)."""
    global _rotate_back
    _rotate_back = _rotate_back_plain if _plain_matches_matmul() else _no_fast_rotation
    return _rotate_back(psi, w0, w1, w2)


def _no_fast_rotation(psi: float, w0: float, w1: float, w2: float) -> None:
    return None
