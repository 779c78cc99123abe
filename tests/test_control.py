"""Motion control (thesis ch. 6.4): reference filter, allocation, velocity/heading control."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from console.config import ControlConfig, VesselConfig
from console.gnc.angles import rot2, rot3, ssa
from console.gnc.control import (
    ReferenceFilter,
    ThrustAllocator,
    VelocityHeadingController,
    thrust_matrix,
)

VES = VesselConfig()
CTL = ControlConfig()


# ------------------------------------------------------------------------- allocation
def test_thrust_matrix_equals_thesis_eq_6_23():
    r = VES.thruster_radius_m
    thesis = np.array(
        [
            [0.0, math.sin(2 * math.pi / 3), math.sin(4 * math.pi / 3)],
            [1.0, math.cos(2 * math.pi / 3), math.cos(4 * math.pi / 3)],
            [r, r, r],
        ]
    )
    np.testing.assert_allclose(thrust_matrix(VES), thesis, atol=1e-15)


def test_allocation_round_trip_inside_limits():
    alloc = ThrustAllocator(VES)
    T = thrust_matrix(VES)
    rng = np.random.default_rng(1)
    for _ in range(100):
        f_true = rng.uniform(-VES.thrust_max_n, VES.thrust_max_n, 3)
        tau = T @ f_true
        f = alloc.allocate(tau)
        assert not alloc.last_saturated and alloc.last_scale == 1.0
        np.testing.assert_allclose(f, f_true, atol=1e-12)
        np.testing.assert_allclose(T @ f, tau, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=3, max_size=3))
def test_saturation_keeps_direction_and_limit(tau_list):
    tau = np.array(tau_list)
    alloc = ThrustAllocator(VES)
    f = alloc.allocate(tau)
    assert np.max(np.abs(f)) <= VES.thrust_max_n + 1e-12
    achieved = thrust_matrix(VES) @ f
    np.testing.assert_allclose(achieved, alloc.last_scale * tau, atol=1e-9)
    if alloc.last_saturated:
        assert 0 < alloc.last_scale < 1
        assert np.max(np.abs(f)) == pytest.approx(VES.thrust_max_n)


def test_saturation_example_and_nonfinite():
    alloc = ThrustAllocator(VES)
    tau = np.array([10.0, 0.0, 0.5])
    f = alloc.allocate(tau)
    assert alloc.last_saturated
    achieved = thrust_matrix(VES) @ f
    # same direction: parallel to tau
    assert np.linalg.norm(np.cross(achieved, tau)) < 1e-9 and achieved @ tau > 0
    np.testing.assert_array_equal(alloc.allocate(np.array([np.nan, 0.0, 0.0])), np.zeros(3))
    assert alloc.last_nonfinite


def test_pure_yaw_moment_gives_equal_thrusts():
    f = ThrustAllocator(VES).allocate(np.array([0.0, 0.0, 0.3]))
    np.testing.assert_allclose(f, np.full(3, 0.3 / (3 * VES.thruster_radius_m)))


# ------------------------------------------------------------------------- ref filter
@pytest.mark.parametrize("dt", [0.001, 0.02, 0.1])
def test_reference_filter_step_63_percent(dt):
    wc = CTL.ref_cutoff_rad_s
    rf = ReferenceFilter(wc, dim=2)
    steps = int(round((1.0 / wc) / dt))
    y = None
    for _ in range(steps):
        y = rf.update(np.array([0.2, -0.1]), dt)
    np.testing.assert_allclose(y, (1 - math.exp(-1)) * np.array([0.2, -0.1]), rtol=1e-9)
    for _ in range(int(20 / (wc * dt))):
        y = rf.update(np.array([0.2, -0.1]), dt)
    np.testing.assert_allclose(y, [0.2, -0.1], atol=1e-8)


def test_reference_filter_reset():
    rf = ReferenceFilter(2.0)
    rf.update(np.array([1.0, 1.0]), 0.1)
    rf.reset()
    np.testing.assert_array_equal(rf.value, [0.0, 0.0])
    rf.reset(np.array([0.1, 0.2]))
    np.testing.assert_array_equal(rf.update(np.array([0.1, 0.2]), 0.5), [0.1, 0.2])
    np.testing.assert_array_equal(rf.update(np.array([5.0, 5.0]), 0.0), [0.1, 0.2])
    with pytest.raises(ValueError):
        ReferenceFilter(0.0)


# ------------------------------------------------------------------------- controller
def test_zero_error_zero_output():
    c = VelocityHeadingController(CTL)
    for psi in (0.0, 1.0, -2.5, math.pi):
        tau = c.update(np.array([0.1, -0.05]), psi, np.array([3.0, 4.0, psi]),
                       np.array([0.1, -0.05]), 0.0)
        np.testing.assert_allclose(tau, np.zeros(3), atol=1e-12)


def test_heading_sign_and_wrap():
    c = VelocityHeadingController(CTL)
    z = np.zeros(2)
    tau = c.update(z, 0.2, np.zeros(3), z, 0.0)
    assert tau[2] == pytest.approx(CTL.kp_heading * 0.2) and tau[2] > 0
    assert c.update(z, -0.2, np.zeros(3), z, 0.0)[2] < 0
    # ψ_d = 3.0, ψ̂ = −3.0: shortest way is −(2π − 6) rad, not +6 rad
    tau = c.update(z, 3.0, np.array([0.0, 0.0, -3.0]), z, 0.0)
    assert tau[2] == pytest.approx(CTL.kp_heading * ssa(6.0)) and tau[2] < 0
    # derivative term opposes the rate of turn
    assert c.update(z, 0.0, np.zeros(3), z, 0.5)[2] == pytest.approx(-CTL.kd_heading * 0.5)


def test_world_force_rotated_into_body_at_90_deg():
    c = VelocityHeadingController(CTL)
    psi = math.pi / 2
    tau = c.update(np.array([0.1, 0.0]), psi, np.array([0.0, 0.0, psi]), np.zeros(2), 0.0)
    # at ψ = 90° the body x-axis points along world +y, body y along world −x
    np.testing.assert_allclose(tau, [0.0, -CTL.kp_velocity * 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(rot3(psi) @ tau, [CTL.kp_velocity * 0.1, 0.0, 0.0], atol=1e-12)


# ------------------------------------------------------------------------- closed loop
def _vessel_rhs(x: np.ndarray, tau: np.ndarray, v: VesselConfig) -> np.ndarray:
    """ẋ for x = [η; ν]: η̇ = R(ψ)ν, M ν̇ = τ − C(ν)ν − Dν − Dnl(ν)ν (eq. 5.6-5.10)."""
    eta, nu = x[:3], x[3:]
    u, vv, r = nu
    M = np.asarray(v.mass_kg)
    D = np.asarray(v.linear_damping)
    Dnl = np.asarray(v.quadratic_damping) * np.abs(nu)
    C_nu = np.array([-v.coriolis_mass_kg * r * vv, v.coriolis_mass_kg * r * u, 0.0])
    nu_dot = (tau - C_nu - D * nu - Dnl * nu) / M
    return np.concatenate([rot3(eta[2]) @ nu, nu_dot])


def _closed_loop(v_cmd: np.ndarray, psi0: float, t_end: float = 25.0, dt: float = 0.01):
    ctl = VelocityHeadingController(CTL)
    alloc = ThrustAllocator(VES)
    rf = ReferenceFilter(CTL.ref_cutoff_rad_s, 2)
    T = thrust_matrix(VES)
    x = np.array([0.0, 0.0, psi0, 0.0, 0.0, 0.0])
    hist = []
    for i in range(int(round(t_end / dt))):
        psi = x[2]
        v_xy = rot2(psi) @ x[3:5]  # world velocity (a perfect observer)
        vd = rf.update(v_cmd, dt)
        tau_cmd = ctl.update(vd, 0.0, x[:3], v_xy, x[5])
        tau = T @ alloc.allocate(tau_cmd)
        k1 = _vessel_rhs(x, tau, VES)
        k2 = _vessel_rhs(x + 0.5 * dt * k1, tau, VES)
        k3 = _vessel_rhs(x + 0.5 * dt * k2, tau, VES)
        k4 = _vessel_rhs(x + dt * k3, tau, VES)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        hist.append((i * dt, v_xy, x[2]))
    return x, hist


def test_closed_loop_steady_offset_and_heading_hold():
    v_cmd = np.array([0.2, 0.0])
    x, hist = _closed_loop(v_cmd, psi0=0.3)
    v_xy = rot2(x[2]) @ x[3:5]
    assert np.all(np.isfinite(x))
    # heading held at ψ_d = 0
    assert abs(ssa(x[2])) < 1e-3
    assert max(abs(ssa(p)) for t, _, p in hist if t > 10.0) < 1e-2
    # P-only velocity loop: finite steady speed below the command, along the command
    speed = v_xy[0]
    assert 0.1 < speed < 0.2 and abs(v_xy[1]) < 1e-3
    # analytic steady state k_pv (v_d − u) = d u + d_nl u² (only surge moves, ψ = 0)
    kp, d, dnl = CTL.kp_velocity, VES.linear_damping[0], VES.quadratic_damping[0]
    b = kp + d
    u_ss = (-b + math.sqrt(b * b + 4 * dnl * kp * 0.2)) / (2 * dnl)
    assert speed == pytest.approx(u_ss, abs=1e-4)
    # with the defaults: about 0.159 m/s, i.e. a ~20 % offset as ch. 6.4.4 describes
    assert 0.15 < speed < 0.17
    assert 0.15 < (0.2 - speed) / 0.2 < 0.25


def test_closed_loop_oblique_command_keeps_direction():
    v_cmd = 0.2 * np.array([math.cos(2.0), math.sin(2.0)])
    x, _ = _closed_loop(v_cmd, psi0=-0.5, t_end=25.0)
    v_xy = rot2(x[2]) @ x[3:5]
    assert abs(ssa(x[2])) < 1e-3
    assert np.linalg.norm(v_xy) < 0.2
    # equal axis damping at ψ = 0: world velocity parallel to the command
    assert abs(ssa(math.atan2(v_xy[1], v_xy[0]) - 2.0)) < 0.1
