"""console.gnc.observer: nonlinear passive observer (ch. 6.4.3, Fossen 2011 ch. 11.4)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import Config, ObserverConfig
from console.gnc.angles import ssa
from console.gnc.control import thrust_matrix
from console.gnc.estimator import FiniteDifferenceEstimator
from console.gnc.observer import ObserverEstimator, PassiveObserver, k2_butterworth
from sim.vessel import VesselModel

CFG = Config()
DT = 0.02  # 50 Hz (DESIGN §1)
MODEL = VesselModel(CFG.vessel)
T = thrust_matrix(CFG.vessel)


def thrust_profile(t: float) -> np.ndarray:
    """Smooth thruster forces [N] well inside the ±2.5 N limit."""
    return np.array([1.2 * math.sin(0.31 * t), 0.9 * math.cos(0.17 * t + 0.4),
                     0.7 * math.sin(0.23 * t + 1.0)])


def true_step(eta: np.ndarray, nu: np.ndarray, tau: np.ndarray, dt: float, sub: int = 2):
    """The true vessel: RK4 of the same model (VesselModel.derivatives) with τ held."""
    h = dt / sub
    for _ in range(sub):
        a1, b1 = MODEL.derivatives(eta, nu, tau)
        a2, b2 = MODEL.derivatives(eta + 0.5 * h * a1, nu + 0.5 * h * b1, tau)
        a3, b3 = MODEL.derivatives(eta + 0.5 * h * a2, nu + 0.5 * h * b2, tau)
        a4, b4 = MODEL.derivatives(eta + h * a3, nu + h * b3, tau)
        eta = eta + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        nu = nu + h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4)
    eta[2] = ssa(eta[2])
    return eta, nu


def run(obs: PassiveObserver, seconds: float, *, noise=(0.0, 0.0), seed: int = 0,
        eta0=(1.0, 2.0, 0.3), nu0=(0.0, 0.0, 0.0), measure=lambda t: True, profile=thrust_profile):
    """Simulate and observe; returns per-tick arrays (t, true eta, true nu, states, meas)."""
    rng = np.random.default_rng(seed)
    eta, nu = np.array(eta0, float), np.array(nu0, float)
    out = {"t": [], "eta": [], "nu": [], "st": [], "y": []}
    n = int(round(seconds / DT))
    for k in range(n):
        t = (k + 1) * DT
        tau = T @ profile(k * DT)
        eta, nu = true_step(eta, nu, tau, DT)
        y = None
        if measure(t):
            y = eta + rng.normal(0.0, 1.0, 3) * np.array([noise[0], noise[0], noise[1]])
            y[2] = ssa(y[2])
        st = obs.update(DT, y, tau)
        out["t"].append(t)
        out["eta"].append(eta.copy())
        out["nu"].append(nu.copy())
        out["st"].append(st)
        out["y"].append(y)
    return out


def errors(out, k0: int = 0):
    e_eta = np.array([s.eta - e for s, e in zip(out["st"], out["eta"])])[k0:]
    e_eta[:, 2] = ssa(e_eta[:, 2])
    e_nu = np.array([s.nu - v for s, v in zip(out["st"], out["nu"])])[k0:]
    return e_eta, e_nu


# ------------------------------------------------------------------ gains
def test_default_gains_are_the_thesis_numbers_and_k2_rule() -> None:
    c = ObserverConfig()
    assert c.k3_n_per_m_s == (0.2, 0.2, 0.15)  # eq. 6.28
    assert c.k4_n_per_m == (5.0, 5.0, 0.5)  # eq. 6.29
    assert c.bias_time_constant_s == (10.0, 10.0, 10.0)  # eq. 6.26 read as T⁻¹ = 0.1 1/s
    k2 = k2_butterworth(CFG.vessel, c.k4_n_per_m)
    np.testing.assert_allclose(c.k2_per_s, k2, atol=0.01)
    # Passivity (SPR) of the no-wave-filter observer: 1/T_i + K3_i/K4_i < K2_i.
    for i in range(3):
        assert 1.0 / c.bias_time_constant_s[i] + c.k3_n_per_m_s[i] / c.k4_n_per_m[i] < c.k2_per_s[i]


def test_linearised_error_dynamics_are_stable_and_damped() -> None:
    c = ObserverConfig()
    m, d = np.array(CFG.vessel.mass_kg), np.array(CFG.vessel.linear_damping)
    for i in range(3):
        a = 1.0 / c.bias_time_constant_s[i]
        # (s+a)(s+d/m)(s+K2) + K4/m (s+a) + K3/m = 0
        p = np.polymul(np.polymul([1, a], [1, d[i] / m[i]]), [1, c.k2_per_s[i]])
        p = np.polyadd(p, np.polyadd(np.polymul([c.k4_n_per_m[i] / m[i]], [1, a]),
                                     [c.k3_n_per_m_s[i] / m[i]]))
        roots = np.roots(p)
        assert np.all(roots.real < -0.1)
        assert np.all(np.abs(roots.imag) <= 1.5 * np.abs(roots.real))  # ζ >= 0.55


# ------------------------------------------------------------------ convergence
def test_converges_to_true_pose_and_velocity_noise_free() -> None:
    obs = PassiveObserver(CFG.vessel, CFG.observer)
    obs.reset(np.array([1.05, 1.95, 0.25]))  # 5 cm, 5 cm, 0.05 rad off; true ν0 ≠ 0
    out = run(obs, 40.0, nu0=(0.1, -0.05, 0.1))
    e_eta, e_nu = errors(out)
    assert np.max(np.abs(e_eta[-250:, :2])) < 5e-4  # last 5 s: < 0.5 mm
    assert np.max(np.abs(e_eta[-250:, 2])) < 5e-4
    assert np.max(np.abs(e_nu[-250:, :2])) < 5e-4  # < 0.5 mm/s
    assert np.max(np.abs(e_nu[-250:, 2])) < 1e-3
    assert np.max(np.abs(np.array([s.b for s in out["st"][-250:]]))) < 0.01
    # Errors shrink monotonically on the whole (no blow-up at 50 Hz).
    assert np.max(np.abs(e_eta[-250:])) < 0.02 * np.max(np.abs(e_eta[:50]))


def test_stable_at_50hz_from_large_errors_and_through_the_heading_wrap() -> None:
    obs = PassiveObserver(CFG.vessel, CFG.observer)
    obs.reset(np.array([0.0, 0.0, 0.3 + 2.5]), nu0=np.array([0.5, -0.5, 1.0]))
    # A constant yaw moment spins the vessel through ±π many times.
    out = run(obs, 40.0, eta0=(1.0, 1.0, 0.3), profile=lambda t: np.array([2.0, 2.0, 2.2]))
    psi = np.array([e[2] for e in out["eta"]])
    assert np.sum(np.abs(np.diff(psi)) > math.pi) >= 2  # crossed the wrap
    assert all(np.all(np.isfinite(s.eta)) and np.all(np.abs(s.nu) < 5) for s in out["st"])
    e_eta, e_nu = errors(out)
    assert np.max(np.abs(e_eta[-250:])) < 2e-3
    assert np.max(np.abs(e_nu[-250:])) < 5e-3
    assert all(-math.pi <= s.eta[2] < math.pi for s in out["st"])


def test_long_interval_is_sub_stepped() -> None:
    a = PassiveObserver(CFG.vessel, CFG.observer)
    b = PassiveObserver(CFG.vessel, CFG.observer)
    a.reset(np.zeros(3), nu0=np.array([0.2, 0.0, 0.1]))
    b.reset(np.zeros(3), nu0=np.array([0.2, 0.0, 0.1]))
    tau = np.array([1.0, 0.5, 0.05])
    sa = a.update(1.0, None, tau)
    for _ in range(50):
        sb = b.update(0.02, None, tau)
    np.testing.assert_allclose(sa.eta, sb.eta, atol=1e-9)
    np.testing.assert_allclose(sa.nu, sb.nu, atol=1e-9)
    # dt = 0 changes nothing but the report.
    s0 = a.update(0.0, None, tau)
    np.testing.assert_array_equal(s0.eta, sa.eta)
    with pytest.raises(ValueError):
        a.update(-0.1, None, tau)


# ------------------------------------------------------------------ noise
def test_velocity_is_smoother_than_finite_differences() -> None:
    obs = PassiveObserver(CFG.vessel, CFG.observer)
    obs.reset(np.array([1.0, 2.0, 0.3]))
    out = run(obs, 40.0, noise=(0.001, 0.002), seed=3)
    k0 = 500  # after 10 s
    v_true = np.array([MODEL_R(e[2]) @ v for e, v in zip(out["eta"], out["nu"])])[k0:, :2]
    v_obs = np.array([s.v_xy for s in out["st"]])[k0:]
    ys = np.array(out["y"])
    v_fd = (np.diff(ys[:, :2], axis=0) / DT)[k0 - 1:]
    fde = FiniteDifferenceEstimator(CFG.control.velocity_filter_s)
    v_lp = np.array([fde.update(t, y, np.zeros(3)).v_xy for t, y in zip(out["t"], ys)])[k0:]
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))  # noqa: E731
    e_obs, e_fd, e_lp = rms(v_obs - v_true), rms(v_fd - v_true), rms(v_lp - v_true)
    assert e_obs < 0.05 * e_fd  # raw differences: ~0.1 m/s of noise
    assert e_obs < 0.2 * e_lp  # the interim low-passed estimator
    assert e_obs < 3e-3
    # The estimate is also smooth: the noise-driven tick-to-tick jitter of its error is
    # orders of magnitude below that of the differences.
    jitter = lambda v: float(np.std(np.diff(v - v_true, axis=0)))  # noqa: E731
    assert jitter(v_obs) < 1e-3 * jitter(v_fd)


def MODEL_R(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_residual_statistics_match_the_measurement_noise() -> None:
    sig_m, sig_r = 0.001, 0.002
    obs = PassiveObserver(CFG.vessel, CFG.observer)
    obs.reset(np.array([1.0, 2.0, 0.3]))
    out = run(obs, 40.0, noise=(sig_m, sig_r), seed=5)
    r = np.array([s.residual for s in out["st"]])[250:]
    assert np.all(np.abs(r.mean(axis=0)) < 0.15 * np.array([sig_m, sig_m, sig_r]))
    std = r.std(axis=0)
    np.testing.assert_allclose(std, [sig_m, sig_m, sig_r], rtol=0.15)
    # eq. 6.34: the mean |ỹ| measures the noise (Gaussian: σ sqrt(2/π)).
    np.testing.assert_allclose(np.mean(np.abs(r), axis=0) * math.sqrt(math.pi / 2),
                               [sig_m, sig_m, sig_r], rtol=0.15)
    # Residuals are nearly white: lag-1 autocorrelation small.
    x = r[:, 0] - r[:, 0].mean()
    assert abs(np.dot(x[1:], x[:-1]) / np.dot(x, x)) < 0.15


# ------------------------------------------------------------------ dead reckoning
def test_dead_reckoning_drift_is_small_and_uncertainty_grows() -> None:
    obs = PassiveObserver(CFG.vessel, CFG.observer)
    obs.reset(np.array([1.0, 2.0, 0.3]))
    out = run(obs, 35.0, measure=lambda t: t <= 30.0 + 1e-9)
    e_eta, _ = errors(out)
    k30 = int(round(30.0 / DT)) - 1
    assert np.max(np.abs(e_eta[k30])) < 5e-4
    drift = np.hypot(e_eta[k30:, 0], e_eta[k30:, 1])
    assert np.max(drift) < 5e-3  # exact model: 5 s of dead reckoning drift < 5 mm
    assert np.max(np.abs(e_eta[k30:, 2])) < 5e-3
    st = out["st"]
    assert not st[k30].dead_reckoning and st[k30].age_s == 0.0
    assert st[k30 + 5].age_s == pytest.approx(0.1)
    assert not st[k30 + 5].dead_reckoning  # 0.1 s < dead_reckoning_after_s
    assert st[-1].dead_reckoning and st[-1].age_s == pytest.approx(5.0)
    c = CFG.observer
    assert st[-1].sigma_pos_m == pytest.approx(c.pos_sigma0_m + 5.0 * c.pos_sigma_growth_mps)
    assert st[-1].sigma_pos_m > st[k30 + 50].sigma_pos_m > st[k30].sigma_pos_m
    # The truth stays inside a few σ of the estimate.
    assert drift[-1] < st[-1].sigma_pos_m
    # A new measurement ends dead reckoning.
    s = obs.update(DT, out["eta"][-1], np.zeros(3))
    assert not s.dead_reckoning and s.age_s == 0.0


def test_nan_measurement_is_prediction_only_and_state_is_read_only() -> None:
    a = PassiveObserver(CFG.vessel, CFG.observer)
    b = PassiveObserver(CFG.vessel, CFG.observer)
    for o in (a, b):
        o.reset(np.array([0.0, 0.0, 0.1]), nu0=np.array([0.1, 0.0, 0.0]))
    sa = a.update(DT, np.array([np.nan, 0.0, 0.0]), np.ones(3))
    sb = b.update(DT, None, np.ones(3))
    np.testing.assert_array_equal(sa.eta, sb.eta)
    assert np.all(np.isnan(sa.residual))  # no measurement yet
    with pytest.raises(ValueError):
        sa.eta[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        sa.age_s = 0.0  # type: ignore[misc]
    # A non-finite force is no force.
    sc = a.update(DT, None, np.array([np.inf, 0, 0]))
    assert np.all(np.isfinite(sc.nu))


# ------------------------------------------------------------------ estimator adapter
def test_observer_estimator_implements_the_estimator_interface() -> None:
    est = ObserverEstimator(CFG)
    nav = est.update(0.0, None, np.zeros(3))
    assert not nav.valid and nav.age_s == math.inf
    eta, nu = np.array([1.0, 2.0, 0.8]), np.array([0.1, 0.05, 0.02])
    t, tau_last = 0.0, np.zeros(3)
    for _ in range(1500):
        # As in GNCStack.estimate: the pose measured now and the force commanded last tick,
        # which acted over the interval that just ended.
        nav = est.update(t, eta.copy(), tau_last)
        tau_last = T @ thrust_profile(t)
        eta, nu = true_step(eta, nu, tau_last, DT)
        t += DT
    nav = est.update(t, eta.copy(), tau_last)
    assert nav.valid and nav.age_s == 0.0 and nav.source == "mocap"
    R = MODEL_R(float(nav.eta[2]))
    np.testing.assert_allclose(nav.v_xy, (R @ est.state.nu)[:2], atol=1e-12)
    v_true = (MODEL_R(eta[2]) @ nu)[:2]
    assert np.linalg.norm(nav.v_xy - v_true) < 1e-3
    assert np.linalg.norm(nav.eta[:2] - eta[:2]) < 1e-3
    assert nav.r == pytest.approx(float(est.state.nu[2]))


def test_observer_estimator_hold_and_timeout() -> None:
    cfg = CFG.replace(navigation=dataclasses.replace(CFG.navigation, dead_reckoning_s=1.0))
    est = ObserverEstimator(cfg)
    p = np.array([1.0, 1.0, 0.0])
    est.update(0.0, p, np.zeros(3))
    nav = est.update(0.02, p.copy(), np.zeros(3))  # exact repeat: Qualisys hold, not injected
    assert nav.age_s == pytest.approx(0.02) and nav.valid
    nav = est.update(0.5, p, np.zeros(3))
    assert nav.source == "dead_reckoning" and nav.valid
    nav = est.update(1.1, None, np.zeros(3))
    assert not nav.valid  # past navigation.dead_reckoning_s: the stack stops the motors
    nav = est.update(1.12, p + 0.001, np.zeros(3))
    assert nav.valid and nav.age_s == 0.0 and nav.source == "mocap"
    est.reset()
    assert not est.update(2.0, None, np.zeros(3)).valid
