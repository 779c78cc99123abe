"""Closed-loop step responses and the DW acceleration limits (thesis ch. 6.3.3, eq. 6.21)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import Config, ControlConfig, DWConfig
from sim.step_response import (
    DEFAULT_DIRECTIONS,
    TIME_CONSTANT_FRACTION,
    derive_dynamic_limits,
    eq_6_21_slope,
    main,
    step_response,
    time_constant,
)

CFG = Config()
V_D = CFG.los.speed_mps


@pytest.fixture(scope="module")
def limits():
    return derive_dynamic_limits(CFG)


@pytest.fixture(scope="module")
def accel(limits):
    return limits.cases[0][1]  # direction 0, accelerating from rest


@pytest.fixture(scope="module")
def brake(limits):
    return limits.cases[0][2]  # direction 0, stopping from the settled speed


# ------------------------------------------------------------------- the T finder
@pytest.mark.parametrize("tau", [0.3, 1.0, 2.5])
def test_time_constant_of_exact_rising_exponential(tau):
    t = np.linspace(0.0, 20.0 * tau, 4001)
    y = 0.16 * (1.0 - np.exp(-t / tau))
    # Asymptote from the tail of the curve (the default) and given explicitly.
    assert time_constant(t, y) == pytest.approx(tau, rel=1e-3)
    assert time_constant(t, y, y_inf=0.16) == pytest.approx(tau, rel=1e-4)


def test_time_constant_of_exact_falling_exponential_with_offset():
    tau, y0, y_inf = 0.8, 0.3, 0.05
    t = np.linspace(0.0, 16.0, 1601)
    y = y_inf + (y0 - y_inf) * np.exp(-t / tau)
    assert time_constant(t, y) == pytest.approx(tau, rel=1e-3)


def test_time_constant_interpolates_between_coarse_samples():
    tau = 1.0
    t = np.arange(0.0, 30.0, 0.25)  # T falls between two samples
    y = 1.0 - np.exp(-t / tau)
    assert time_constant(t, y, y_inf=1.0) == pytest.approx(tau, abs=0.01)


def test_time_constant_rejects_flat_or_unfinished_responses():
    t = np.linspace(0.0, 1.0, 11)
    with pytest.raises(ValueError):
        time_constant(t, np.full_like(t, 0.2))
    with pytest.raises(ValueError):
        time_constant(t, 0.1 * t, y_inf=1.0)  # never reaches 63.2 % of 1.0


def test_eq_6_21_slope_of_exact_exponential():
    tau, amp = 0.5, 0.2
    t = np.linspace(0.0, 10.0, 10001)
    y = amp * (1.0 - np.exp(-t / tau))
    assert eq_6_21_slope(t, y, tau) == pytest.approx(TIME_CONSTANT_FRACTION * amp / tau, rel=1e-5)


# ------------------------------------------------------------------- accelerating
def test_accelerate_rises_monotonically_and_settles_below_the_command(accel):
    assert accel.command == pytest.approx(V_D)
    assert accel.t[0] == 0.0 and accel.speed[0] == 0.0
    assert np.all(np.diff(accel.speed) >= -1e-6)  # no oscillation to speak of
    assert accel.speed.max() <= accel.command
    # P-only velocity loop: ~20 % steady offset at the default gains (ch. 6.4.4).
    offset = 1.0 - accel.steady_speed_mps / accel.command
    assert 0.15 <= offset <= 0.25
    # Settled: the last seconds no longer move.
    tail = accel.speed[accel.t >= accel.t[-1] - 5.0]
    assert np.ptp(tail) < 1e-4


def test_accelerate_time_constant_is_63_percent_point(accel):
    T = accel.time_constant_s
    assert 0.2 < T < 5.0
    v_T = accel.speed_at_time_constant_mps
    assert v_T == pytest.approx(TIME_CONSTANT_FRACTION * accel.steady_speed_mps, rel=1e-6)
    # First crossing: every sample before T is below that level.
    assert np.all(accel.speed[accel.t < T] < v_T)


def test_eq_6_21_slope_matches_measured_curve(accel, brake):
    for r in (accel, brake):
        T = r.time_constant_s
        a = abs(r.speed_at_time_constant_mps - r.initial_speed_mps) / T
        assert r.accel_mps2 == pytest.approx(a, rel=1e-9)
        # A secant over [0, T] lies within the instantaneous accelerations of the curve.
        m = r.t <= T
        rate = np.abs(np.diff(r.speed[m]) / np.diff(r.t[m]))
        assert rate.min() - 1e-9 <= r.accel_mps2 <= rate.max() + 1e-9
        # And it is the change covered over T: a T = 0.632 |ΔV|.
        dv = abs(r.steady_speed_mps - r.initial_speed_mps)
        assert r.accel_mps2 * T == pytest.approx(TIME_CONSTANT_FRACTION * dv, rel=1e-6)


# ------------------------------------------------------------------- braking
def test_braking_decelerates_to_rest(accel, brake):
    assert brake.command == 0.0
    # Starts settled at the speed the accelerate test converged to.
    assert brake.initial_speed_mps == pytest.approx(accel.steady_speed_mps, rel=1e-3)
    assert np.all(np.diff(brake.speed) <= 1e-6)
    assert brake.speed[-1] < 1e-4
    assert abs(brake.steady_speed_mps) < 1e-4
    assert 0.2 < brake.time_constant_s < 5.0
    assert brake.speed_at_time_constant_mps == pytest.approx(
        (1.0 - TIME_CONSTANT_FRACTION) * brake.initial_speed_mps, rel=1e-3)


def test_step_response_is_converged_in_dt():
    coarse = step_response(CFG, dt=0.02, duration_s=15.0)
    fine = step_response(CFG, dt=0.005, duration_s=15.0)
    assert coarse.time_constant_s == pytest.approx(fine.time_constant_s, rel=1e-3)
    assert coarse.accel_mps2 == pytest.approx(fine.accel_mps2, rel=1e-3)


def test_reference_filter_slows_the_response():
    with_ref = step_response(CFG, duration_s=15.0)
    without = step_response(CFG, duration_s=15.0, use_reference_filter=False)
    assert without.time_constant_s < with_ref.time_constant_s
    assert without.accel_mps2 > with_ref.accel_mps2
    assert without.steady_speed_mps == pytest.approx(with_ref.steady_speed_mps, rel=1e-3)


def test_limits_depend_on_controller_gains():
    # ch. 6.3.3: the estimates are only valid for the gains they were found with.
    stiff = CFG.replace(control=dataclasses.replace(ControlConfig(), kp_velocity=24.0))
    base = step_response(CFG, duration_s=15.0)
    hi = step_response(stiff, duration_s=15.0)
    assert hi.accel_mps2 > base.accel_mps2
    assert hi.steady_speed_mps > base.steady_speed_mps


def test_bad_arguments_raise():
    with pytest.raises(ValueError):
        step_response(CFG, speed_mps=0.0)
    with pytest.raises(ValueError):
        step_response(CFG, dt=0.0)
    with pytest.raises(ValueError):
        derive_dynamic_limits(CFG, directions=())


# ------------------------------------------------------------------- derived limits
def test_derived_limits_positive_finite_and_worst_case(limits):
    for a in (limits.accel_max_mps2, limits.brake_mps2):
        assert math.isfinite(a) and a > 0
    assert [d for d, _, _ in limits.cases] == pytest.approx(list(DEFAULT_DIRECTIONS))
    assert limits.accel_max_mps2 == min(c[1].accel_mps2 for c in limits.cases)
    assert limits.brake_mps2 == min(c[2].accel_mps2 for c in limits.cases)
    assert limits.accelerate.accel_mps2 == limits.accel_max_mps2
    assert limits.brake.accel_mps2 == limits.brake_mps2
    assert limits.direction_rad in DEFAULT_DIRECTIONS
    assert limits.brake_direction_rad in DEFAULT_DIRECTIONS


def test_main_prints_table_and_dw_lines(capsys):
    assert main(["--dt", "0.02", "--duration", "10"]) == 0
    out = capsys.readouterr().out
    assert "accelerate" in out and "brake" in out
    lines = out.splitlines()
    i = lines.index("[dw]")
    assert lines[i + 1].startswith("accel_max_mps2 = ")
    assert lines[i + 2].startswith("brake_mps2 = ")
    assert float(lines[i + 1].split("=")[1]) > 0
    assert float(lines[i + 2].split("=")[1]) > 0


def test_main_reports_a_bad_config_file(tmp_path, capsys):
    assert main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err


# ------------------------------------------------------------------- guard
def test_dw_config_defaults_match_derived_limits(limits):
    """Guard: the [dw] defaults must follow the step response of the default closed loop.

    Fails when gains, vessel model or v_d change without re-deriving the limits:
    run ``python -m sim.step_response`` and update DWConfig (docs/tuning-dw.md).
    """
    dw = DWConfig()
    assert dw.accel_max_mps2 == pytest.approx(limits.accel_max_mps2, rel=0.15), (
        f"DWConfig.accel_max_mps2 = {dw.accel_max_mps2}, derived {limits.accel_max_mps2:.3g}")
    assert dw.brake_mps2 == pytest.approx(limits.brake_mps2, rel=0.15), (
        f"DWConfig.brake_mps2 = {dw.brake_mps2}, derived {limits.brake_mps2:.3g}")
