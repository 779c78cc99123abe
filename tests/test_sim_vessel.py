"""sim.vessel: thrust matrix (eq. 6.23), kinetics (eq. 5.6-5.10), thruster model, RK4."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import VesselConfig
from console.gnc.angles import ssa
from sim.vessel import VesselModel, VesselState, rotation, thrust_matrix

CFG = VesselConfig()


def steady_speed(force: float, d: float, c: float) -> float:
    """Positive root of force = d x + c x² (the surge/sway/yaw balance)."""
    return (-d + math.sqrt(d * d + 4.0 * c * force)) / (2.0 * c)


def test_thrust_matrix_is_eq_6_23() -> None:
    r_t = CFG.thruster_radius_m
    expected = np.array([
        [0.0, math.sin(2 * math.pi / 3), math.sin(4 * math.pi / 3)],
        [1.0, math.cos(2 * math.pi / 3), math.cos(4 * math.pi / 3)],
        [r_t, r_t, r_t],
    ])
    np.testing.assert_allclose(thrust_matrix(CFG), expected, atol=1e-12)


def test_thrust_matrix_follows_configured_angles() -> None:
    cfg = dataclasses.replace(CFG, thruster_angles_deg=(0.0, 120.0, 240.0), thruster_radius_m=0.2)
    T = thrust_matrix(cfg)
    np.testing.assert_allclose(T[:, 1], [-0.5, math.sqrt(3) / 2, 0.2], atol=1e-12)


def test_rotation_and_wrap() -> None:
    np.testing.assert_allclose(rotation(math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    # the simulator wraps ψ with the project's one helper, into [-π, π)
    assert ssa(math.pi) == pytest.approx(-math.pi)
    assert ssa(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert ssa(-7.0) == pytest.approx(-7.0 + 2 * math.pi)


def test_derivatives_match_matrix_form() -> None:
    m = VesselModel(CFG)
    eta = np.array([1.0, 2.0, 0.7])
    nu = np.array([0.2, -0.1, 0.3])
    tau = np.array([0.5, -0.3, 0.05])
    eta_dot, nu_dot = m.derivatives(eta, nu, tau)
    np.testing.assert_allclose(eta_dot, rotation(eta[2]) @ nu)
    rhs = tau - m.coriolis(nu) @ nu - m.D @ nu - m.nonlinear_damping(nu) @ nu
    np.testing.assert_allclose(nu_dot, np.linalg.solve(m.M, rhs))


def test_steady_surge_under_body_force() -> None:
    m = VesselModel(CFG)
    X = 1.0
    s = m.simulate(VesselState(), np.zeros(3), 0.01, 30.0, tau_ext=np.array([X, 0.0, 0.0]))
    u_ss = steady_speed(X, CFG.linear_damping[0], CFG.quadratic_damping[0])
    assert s.nu[0] == pytest.approx(u_ss, rel=5e-3)
    assert abs(s.nu[1]) < 1e-12 and abs(s.nu[2]) < 1e-12
    assert s.eta[0] > 0 and abs(s.eta[1]) < 1e-9


def test_steady_velocity_from_thrusters() -> None:
    """Apply f, τ = T f; the steady body velocity solves the quadratic balance per axis."""
    m = VesselModel(CFG)
    f = np.array([0.8, 0.6, 0.1])  # τ = T f = [0.433, 0.45, 0.206]
    tau = m.T @ f
    # Σf ≠ 0 gives a yaw moment; cancel it externally so ψ stays 0 and surge/sway decouple.
    s = m.simulate(VesselState(), f, 0.01, 30.0, tau_ext=np.array([0.0, 0.0, -tau[2]]))
    for axis in (0, 1):
        want = math.copysign(
            steady_speed(abs(tau[axis]), CFG.linear_damping[axis], CFG.quadratic_damping[axis]),
            tau[axis],
        )
        if abs(want) < 1e-9:
            assert abs(s.nu[axis]) < 1e-9
        else:
            assert s.nu[axis] == pytest.approx(want, rel=5e-3)
    np.testing.assert_allclose(s.thrust, f, atol=1e-9)


def test_pure_thruster_surge_combination() -> None:
    """Surge only from the thrusters (f = T⁻¹ [X, 0, 0]): ψ stays put, no sway."""
    m = VesselModel(CFG)
    X = 0.8
    f = np.linalg.solve(m.T, [X, 0.0, 0.0])
    s = m.simulate(VesselState(), f, 0.005, 25.0)
    assert s.nu[0] == pytest.approx(steady_speed(X, 1.96, 7.095), rel=5e-3)
    assert abs(s.eta[2]) < 1e-9 and abs(s.nu[1]) < 1e-9


def test_steady_yaw_rate() -> None:
    m = VesselModel(CFG)
    N = 0.1
    f = np.linalg.solve(m.T, [0.0, 0.0, N])
    s = m.simulate(VesselState(), f, 0.005, 5.0)
    r_ss = steady_speed(N, CFG.linear_damping[2], CFG.quadratic_damping[2])
    assert s.nu[2] == pytest.approx(r_ss, rel=5e-3)
    assert abs(s.nu[0]) < 1e-9 and abs(s.nu[1]) < 1e-9
    assert -math.pi < s.eta[2] <= math.pi


def test_saturation_and_dead_band() -> None:
    cfg = dataclasses.replace(CFG, thruster_dead_band_n=0.2, thruster_time_constant_s=0.0)
    m = VesselModel(cfg)
    s = m.step(VesselState(), np.array([10.0, -10.0, 0.1]), 0.01)
    np.testing.assert_allclose(s.thrust, [cfg.thrust_max_n, -cfg.thrust_max_n, 0.0])
    s = m.step(VesselState(), np.array([0.25, -0.19, np.nan]), 0.01)
    np.testing.assert_allclose(s.thrust, [0.25, 0.0, 0.0])


def test_thruster_lag_63_percent_at_time_constant() -> None:
    m = VesselModel(CFG)
    tf = CFG.thruster_time_constant_s
    dt = 0.005
    s = VesselState()
    for _ in range(int(round(tf / dt))):
        s = m.step(s, np.array([1.0, 1.0, 1.0]), dt)
    np.testing.assert_allclose(s.thrust, 1.0 - math.exp(-1.0), rtol=1e-9)
    # Independent of the step size (exact discretisation).
    s2 = m.step(VesselState(), np.ones(3), tf)
    np.testing.assert_allclose(s2.thrust, 1.0 - math.exp(-1.0), rtol=1e-12)


def test_coriolis_does_no_work() -> None:
    """With D = Dnl = 0 and M11 = M22 = m, ½ m (u² + v²) is conserved while the body spins."""
    zero = (0.0, 0.0, 0.0)
    cfg = dataclasses.replace(CFG, linear_damping=zero, quadratic_damping=zero)
    m = VesselModel(cfg)
    s = VesselState(nu=np.array([0.3, 0.1, 1.5]))
    e0 = s.nu[0] ** 2 + s.nu[1] ** 2
    for _ in range(1000):
        s = m.step(s, np.zeros(3), 0.01)
    assert s.nu[0] ** 2 + s.nu[1] ** 2 == pytest.approx(e0, rel=1e-6)
    assert s.nu[2] == pytest.approx(1.5)
    # the velocity rotates against the spin in the body frame: world velocity is constant
    v_world = rotation(s.eta[2])[:2, :2] @ s.nu[:2]
    np.testing.assert_allclose(v_world, [0.3, 0.1], atol=1e-6)


def test_deterministic_and_input_untouched() -> None:
    m = VesselModel(CFG)
    f = np.array([0.5, -1.0, 2.0])
    s0 = VesselState(eta=np.array([1.0, 2.0, 3.0]))
    a = m.simulate(s0, f, 0.005, 2.0)
    b = VesselModel(CFG).simulate(s0, f, 0.005, 2.0)
    np.testing.assert_array_equal(a.eta, b.eta)
    np.testing.assert_array_equal(a.nu, b.nu)
    np.testing.assert_array_equal(s0.eta, [1.0, 2.0, 3.0])


@pytest.mark.parametrize("dt", [0.005, 0.01, 0.02])
def test_stable_and_consistent_across_steps(dt: float) -> None:
    m = VesselModel(CFG)
    f = np.array([2.5, -2.5, 1.0])
    ref = m.simulate(VesselState(), f, 0.0025, 4.0)
    s = m.simulate(VesselState(), f, dt, 4.0)
    assert np.all(np.isfinite(s.eta)) and np.all(np.isfinite(s.nu))
    np.testing.assert_allclose(s.nu, ref.nu, atol=2e-4)
    np.testing.assert_allclose(s.eta[:2], ref.eta[:2], atol=2e-4)
