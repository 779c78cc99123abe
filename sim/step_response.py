"""Closed-loop step responses and the Dynamic Window's acceleration limits (thesis ch. 6.3.3).

The modified Dynamic Window needs the maximum acceleration a_max (eq. 6.17) and the braking
acceleration V̇_b (eq. 6.16); the thesis does not print them.  It found them from the step
response of the closed loop (reference filter + velocity-P / heading-PD controller + thrust
allocation + vessel): apply the desired speed as a step, take the response from the start of
the step up to the time constant T (63.2 % of the way to the asymptotic value) and use the
two-point slope (eq. 6.21)::

    a = (V_xy(T) - V_xy(t0)) / (T - t0)

once accelerating from rest to the desired speed and once stopping from it.  The vessel is
omnidirectional, so only the speed |v_xy| is looked at; the available force still depends on
the direction through the thrust allocation (eq. 6.22-6.24), so :func:`derive_dynamic_limits`
repeats the test over a few directions and keeps the smallest (worst-case) accelerations.

The loop here is the one ``console.gnc.stack.GNCStack.control`` runs, without the estimator:
perfect state feedback (true η and world-frame velocity), heading held at 0, the controller at
``config.loop.control_hz`` with its thrust command held between ticks, the vessel stepped at
``dt``.  The step goes through the reference filter (eq. 6.25) as in the real loop: the filter
is part of the response the thesis measured.

``python -m sim.step_response [--config FILE]`` prints the table and the ``[dw]`` lines.
See docs/tuning-dw.md.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from console.config import Config, ConfigError, load_config
from console.gnc.control import ReferenceFilter, ThrustAllocator, VelocityHeadingController
from sim.vessel import VesselModel, VesselState

__all__ = [
    "StepResponse",
    "DynamicLimits",
    "time_constant",
    "step_response",
    "derive_dynamic_limits",
    "main",
]

TIME_CONSTANT_FRACTION = 1.0 - math.exp(-1.0)
"""1 - 1/e ≈ 0.632: the fraction of the change a first-order response has covered at t = T."""

DEFAULT_DIRECTIONS: tuple[float, ...] = (0.0, math.pi / 6, math.pi / 4, math.pi / 2)
"""World directions of the step [rad] (ψ = 0, so also body directions).  With the thrusters
at α = 90°, -30°, -150° a force F needs max|f_i| = (2/3) F max|cos(θ - α_i)|: 0° (between two
thrusters) is the cheapest direction, π/6 and π/2 (along a thruster axis) the dearest, π/4 lies
between."""


@dataclass(frozen=True)
class StepResponse:
    """One closed-loop speed step, measured from the instant of the step (t = 0)."""

    t: np.ndarray
    """Sample times from the step [s], t[0] = 0."""
    speed: np.ndarray
    """|v_xy| at those times [m/s] (true speed, perfect state feedback)."""
    command: float
    """Speed commanded after the step [m/s] (v_d when accelerating, 0 when braking)."""
    time_constant_s: float
    """T: first time the speed has covered 63.2 % of the change towards its asymptote [s]."""
    accel_mps2: float
    """Magnitude of the eq. 6.21 slope |V(T) - V(0)| / T [m/s^2]."""
    steady_speed_mps: float
    """Asymptotic speed (mean of the tail of the response) [m/s]; below the command for
    accelerating because the velocity loop is P only (ch. 6.4.4)."""

    @property
    def initial_speed_mps(self) -> float:
        """V(t0): the speed at the step [m/s]."""
        return float(self.speed[0])

    @property
    def speed_at_time_constant_mps(self) -> float:
        """V(T), interpolated on the recorded curve [m/s]."""
        return float(np.interp(self.time_constant_s, self.t, self.speed))


@dataclass(frozen=True)
class DynamicLimits:
    """Worst-case (smallest) accelerations over the tested directions (ch. 6.3.3)."""

    accel_max_mps2: float
    """a_max for eq. 6.17 [m/s^2]."""
    brake_mps2: float
    """V̇_b for eq. 6.16 [m/s^2]."""
    accelerate: StepResponse
    """The limiting accelerate response (smallest accel_mps2)."""
    brake: StepResponse
    """The limiting brake response (smallest accel_mps2)."""
    direction_rad: float
    """Direction of the limiting accelerate response [rad]."""
    brake_direction_rad: float = 0.0
    """Direction of the limiting brake response [rad]."""
    cases: tuple[tuple[float, StepResponse, StepResponse], ...] = ()
    """Every tested (direction_rad, accelerate, brake), in the order tested."""


# --------------------------------------------------------------------------------------
# Analysis of a recorded curve
# --------------------------------------------------------------------------------------
def steady_value(y: np.ndarray, tail_fraction: float = 0.1) -> float:
    """Asymptotic value of a settled response: the mean of its last ``tail_fraction``."""
    y = np.asarray(y, dtype=float)
    if y.size == 0:
        raise ValueError("empty response")
    n = max(1, int(round(tail_fraction * y.size)))
    return float(np.mean(y[-n:]))


def time_constant(
    t: np.ndarray,
    y: np.ndarray,
    *,
    y0: float | None = None,
    y_inf: float | None = None,
) -> float:
    """First time ``y`` has covered 1 - 1/e of the change from ``y0`` to ``y_inf``.

    ``y0`` defaults to ``y[0]`` and ``y_inf`` to :func:`steady_value` of ``y``.  The crossing
    is linearly interpolated between samples.  Works for rising and falling responses;
    raises ``ValueError`` when there is no change or the level is never reached.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.shape != y.shape or t.ndim != 1 or t.size < 2:
        raise ValueError("t and y must be 1-D arrays of the same length (>= 2)")
    y0 = float(y[0]) if y0 is None else float(y0)
    y_inf = steady_value(y) if y_inf is None else float(y_inf)
    change = y_inf - y0
    if not (math.isfinite(change) and abs(change) > 1e-12):
        raise ValueError(f"no change to measure (y0 = {y0}, y_inf = {y_inf})")
    # Progress towards the asymptote, rising from 0 to 1 whatever the sign of the change.
    p = (y - y0) / change
    level = TIME_CONSTANT_FRACTION
    hit = np.nonzero(p >= level)[0]
    if hit.size == 0:
        raise ValueError("the response never reaches 63.2 % of its change")
    k = int(hit[0])
    if k == 0:
        return float(t[0])
    p0, p1 = p[k - 1], p[k]
    frac = (level - p0) / (p1 - p0) if p1 != p0 else 1.0
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def eq_6_21_slope(t: np.ndarray, y: np.ndarray, time_constant_s: float) -> float:
    """|V(T) - V(t0)| / (T - t0) of eq. 6.21, with V(T) interpolated on the curve."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    dt = float(time_constant_s - t[0])
    if not dt > 0:
        raise ValueError(f"time constant must lie after the step, got {time_constant_s}")
    return abs(float(np.interp(time_constant_s, t, y)) - float(y[0])) / dt


# --------------------------------------------------------------------------------------
# Closed-loop simulation
# --------------------------------------------------------------------------------------
class _ClosedLoop:
    """Reference filter + controller + allocator + vessel, perfect state feedback."""

    def __init__(self, config: Config, dt: float, use_reference_filter: bool) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt}")
        self.dt = float(dt)
        self.dt_control = 1.0 / float(config.loop.control_hz)
        if self.dt > self.dt_control + 1e-12:
            raise ValueError(f"dt ({dt} s) must not exceed the control period "
                             f"({self.dt_control} s)")
        self.vessel = VesselModel(config.vessel)
        self.controller = VelocityHeadingController(config.control)
        self.allocator = ThrustAllocator(config.vessel)
        self.ref = ReferenceFilter(config.control.ref_cutoff_rad_s, dim=2) \
            if use_reference_filter else None
        self.psi_d = 0.0
        self.state = VesselState()
        self.f = np.zeros(3)
        self.t = 0.0
        self._next_tick = 0.0

    def speed(self) -> float:
        return math.hypot(float(self.state.nu[0]), float(self.state.nu[1]))

    def _control(self, v_cmd: np.ndarray) -> None:
        st = self.state
        psi = float(st.eta[2])
        c, s = math.cos(psi), math.sin(psi)
        u, v = float(st.nu[0]), float(st.nu[1])
        v_xy = np.array([c * u - s * v, s * u + c * v])  # world velocity, R(ψ)ν (eq. 5.4)
        # As GNCStack.control: the filter advances one control period with the new command.
        v_ref = self.ref.update(v_cmd, self.dt_control) if self.ref is not None else v_cmd
        tau = self.controller.update(v_ref, self.psi_d, st.eta, v_xy, float(st.nu[2]))
        f = self.allocator.allocate(tau)
        self.f = f if np.all(np.isfinite(f)) else np.zeros(3)

    def run(self, v_cmd: np.ndarray, duration_s: float, record: bool) -> tuple[np.ndarray, np.ndarray]:
        """Hold the command ``v_cmd`` (world, (2,)) for ``duration_s``; optionally record
        (t, speed) from the start, including the sample at the start."""
        n = max(1, int(round(duration_s / self.dt)))
        t_out = np.empty(n + 1) if record else np.empty(0)
        v_out = np.empty(n + 1) if record else np.empty(0)
        t0 = self.t
        if record:
            t_out[0], v_out[0] = 0.0, self.speed()
        eps = 1e-9 * self.dt_control
        for k in range(n):
            if self.t >= self._next_tick - eps:  # control tick; thrust held in between
                self._control(v_cmd)
                self._next_tick += self.dt_control
            self.state = self.vessel.step(self.state, self.f, self.dt)
            self.t = t0 + (k + 1) * self.dt
            if record:
                t_out[k + 1] = self.t - t0
                v_out[k + 1] = self.speed()
        return t_out, v_out


def step_response(
    config: Config,
    *,
    speed_mps: float | None = None,
    direction_rad: float = 0.0,
    brake: bool = False,
    dt: float = 0.01,
    duration_s: float = 30.0,
    use_reference_filter: bool = True,
) -> StepResponse:
    """Closed-loop speed step of ch. 6.3.3.

    Accelerate (``brake=False``): from rest, the velocity command steps at t = 0 to
    ``speed_mps`` (default ``config.los.speed_mps`` = v_d) along world direction
    ``direction_rad``.  Brake (``brake=True``): the loop first settles for ``duration_s``
    under that command, then the command steps to zero at t = 0.  Either way the response
    is recorded for ``duration_s`` after the step; its tail gives the asymptotic speed, T is
    the first time 63.2 % of the change towards it is covered, and ``accel_mps2`` the
    eq. 6.21 slope over [0, T].
    """
    v_d = float(config.los.speed_mps if speed_mps is None else speed_mps)
    if not (math.isfinite(v_d) and v_d > 0):
        raise ValueError(f"speed_mps must be > 0, got {v_d}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    loop = _ClosedLoop(config, dt, use_reference_filter)
    v_step = v_d * np.array([math.cos(direction_rad), math.sin(direction_rad)])
    if brake:
        loop.run(v_step, duration_s, record=False)  # settle at the desired speed
        command, v_cmd = 0.0, np.zeros(2)
    else:
        command, v_cmd = v_d, v_step
    t, speed = loop.run(v_cmd, duration_s, record=True)
    v_inf = steady_value(speed)  # the asymptote, not the command (P-only offset)
    T = time_constant(t, speed, y_inf=v_inf)
    a = eq_6_21_slope(t, speed, T)
    return StepResponse(t=t, speed=speed, command=command, time_constant_s=T,
                        accel_mps2=a, steady_speed_mps=v_inf)


def derive_dynamic_limits(
    config: Config,
    *,
    directions: Sequence[float] = DEFAULT_DIRECTIONS,
    speed_mps: float | None = None,
    dt: float = 0.01,
    duration_s: float = 30.0,
    use_reference_filter: bool = True,
) -> DynamicLimits:
    """a_max and V̇_b as the smallest eq. 6.21 accelerations over ``directions``."""
    dirs = [float(d) for d in directions]
    if not dirs:
        raise ValueError("need at least one direction")
    kw = dict(speed_mps=speed_mps, dt=dt, duration_s=duration_s,
              use_reference_filter=use_reference_filter)
    cases = tuple(
        (d, step_response(config, direction_rad=d, brake=False, **kw),
         step_response(config, direction_rad=d, brake=True, **kw))
        for d in dirs
    )
    acc = min(cases, key=lambda c: c[1].accel_mps2)
    brk = min(cases, key=lambda c: c[2].accel_mps2)
    return DynamicLimits(
        accel_max_mps2=acc[1].accel_mps2,
        brake_mps2=brk[2].accel_mps2,
        accelerate=acc[1],
        brake=brk[2],
        direction_rad=acc[0],
        brake_direction_rad=brk[0],
        cases=cases,
    )


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------
def _sig3(x: float) -> str:
    """``x`` to 3 significant digits, as a TOML-friendly decimal."""
    if x == 0 or not math.isfinite(x):
        return repr(float(x))
    digits = max(0, 2 - int(math.floor(math.log10(abs(x)))))
    return f"{x:.{digits}f}"


def format_report(limits: DynamicLimits, config: Config) -> str:
    """The table of every case and the ``[dw]`` lines to paste."""
    c = config.control
    lines = [
        f"Closed-loop step responses (ch. 6.3.3), v_d = {config.los.speed_mps:g} m/s, "
        f"k_pv = {c.kp_velocity:g}, omega_c = {c.ref_cutoff_rad_s:g} rad/s, "
        f"control {config.loop.control_hz:g} Hz",
        "",
        f"{'dir[deg]':>8}  {'case':<10} {'V(t0)':>7} {'V_inf':>7} {'T[s]':>6} "
        f"{'V(T)':>7} {'a[m/s2]':>8}",
    ]
    for d, acc, brk in limits.cases:
        for name, r in (("accelerate", acc), ("brake", brk)):
            lines.append(
                f"{math.degrees(d):8.1f}  {name:<10} {r.initial_speed_mps:7.4f} "
                f"{r.steady_speed_mps:7.4f} {r.time_constant_s:6.3f} "
                f"{r.speed_at_time_constant_mps:7.4f} {r.accel_mps2:8.4f}"
            )
    lines += [
        "",
        f"worst case: accelerate at {math.degrees(limits.direction_rad):.1f} deg, "
        f"brake at {math.degrees(limits.brake_direction_rad):.1f} deg",
        "",
        "[dw]",
        f"accel_max_mps2 = {_sig3(limits.accel_max_mps2)}",
        f"brake_mps2 = {_sig3(limits.brake_mps2)}",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sim.step_response",
        description="Derive the Dynamic Window's a_max and braking acceleration from the "
                    "closed-loop step response (thesis ch. 6.3.3, eq. 6.21).",
    )
    p.add_argument("--config", metavar="FILE", help="TOML configuration (defaults otherwise)")
    p.add_argument("--dt", type=float, default=0.01, help="physics step [s] (default 0.01)")
    p.add_argument("--duration", type=float, default=30.0,
                   help="recorded time after the step, also the settling time [s]")
    p.add_argument("--no-reference-filter", action="store_true",
                   help="step the controller input directly (not what the loop does)")
    args = p.parse_args(argv)
    try:
        config = load_config(args.config) if args.config else Config()
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    limits = derive_dynamic_limits(config, dt=args.dt, duration_s=args.duration,
                                   use_reference_filter=not args.no_reference_filter)
    print(format_report(limits, config))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
