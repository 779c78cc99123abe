"""Typed, frozen configuration with the thesis defaults.

Every parameter carries its unit in its name and cites the thesis equation (or the
section of ``DESIGN.md``) it comes from.  A configuration is a tree of frozen dataclasses;
:func:`load_config` reads a TOML file whose tables mirror that tree, e.g.::

    [los]
    speed_mps = 0.25
    [planner]
    neighbours = 16

An unknown key or a value of the wrong type raises :class:`ConfigError` naming the key
(``planner.neighbours: expected int, got str``).  Values not given keep their defaults.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]


class ConfigError(ValueError):
    """A configuration file or mapping is malformed; the message names the key."""


# --------------------------------------------------------------------------------------
# The vessel (DESIGN.md §3, thesis eq. 5.6-5.10, 6.22-6.23)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VesselConfig:
    """C/S Saucer 3-DOF model, numbers of the NTNU MC-lab CS Saucer simulator.

    ``M ν̇ + C(ν)ν + (D + Dnl(ν))ν = τ`` (eq. 5.6 with g(η) = 0, no current).
    """

    mass_kg: tuple[float, float, float] = (9.51, 9.51, 0.116)
    """Diagonal of M = M_RB + M_A (eq. 5.7) [kg, kg, kg m^2]."""
    linear_damping: tuple[float, float, float] = (1.96, 1.96, 0.196)
    """Diagonal of D (eq. 5.9) [N s/m, N s/m, N m s/rad]."""
    quadratic_damping: tuple[float, float, float] = (7.095, 7.095, 7.095)
    """Coefficients of Dnl = diag(c_u|u|, c_v|v|, c_r|r|) (eq. 5.10)."""
    coriolis_mass_kg: float = 9.51
    """C(ν) = [[0, -m r, 0], [m r, 0, 0], [0, 0, 0]] with this m (eq. 5.8, DESIGN §6)."""
    hull_radius_m: float = 0.274
    """Radius of the top of the hull; used for clearance and collision (DESIGN §3)."""
    thruster_radius_m: float = 0.1375
    """r_t: thrusters sit tangentially on this circle (eq. 6.23; thesis prints 0.138)."""
    thruster_angles_deg: tuple[float, float, float] = (90.0, -30.0, -150.0)
    """α_1..α_3, body-frame orientation of the positive force of each thruster (ch. 6.4.1)."""
    thrust_max_n: float = 2.5
    """Saturation of each thruster, ±[N] (lab PWM->thrust table tops out at 2.565 N)."""
    thruster_time_constant_s: float = 0.1
    """First-order lag from commanded to produced thrust [s]."""
    thruster_dead_band_n: float = 0.0
    """|f| below this produces no thrust (ch. 6.4.3, 9.2); 0 disables the dead band."""


# --------------------------------------------------------------------------------------
# Sensors (DESIGN.md §3)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LidarConfig:
    """RPLIDAR A1/A2 as simulated and as processed (ch. 4.1.2, 6.6.2)."""

    beams: int = 360
    range_min_m: float = 0.15
    range_max_m: float = 6.0
    rate_hz: float = 10.0
    noise_std_m: float = 0.005
    mount_angle_rad: float = 0.0
    """Angle of the sensor's 0° beam relative to the body x-axis, positive as ψ."""
    dropout_prob: float = 0.0
    """Probability that a beam returns nothing although it hit something."""


@dataclass(frozen=True)
class MocapConfig:
    """Qualisys motion capture (ch. 4.3, 6.5.2): 50 Hz, mm noise, freezes."""

    rate_hz: float = 50.0
    noise_std_m: float = 0.001
    noise_std_rad: float = 0.002
    freeze_rate_per_s: float = 0.0
    """Mean number of random freezes (zero-order hold) per second; 0 = none."""
    freeze_mean_s: float = 1.0
    """Mean duration of a random freeze [s]."""


# --------------------------------------------------------------------------------------
# Guidance, navigation and control (ch. 6.1, 6.2, 6.4)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerConfig:
    """A* on the globally inflated grid (ch. 3.1.2, 6.1, 6.6.2; DESIGN §4)."""

    neighbours: int = 32
    """8, 16 or 32 neighbours (ch. 6.1)."""
    inflation_radius_m: float = 0.4
    """Global inflation radius: cells nearer than this to an occupied cell are blocked."""
    unknown_is_free: bool = True
    """Plan through unexplored (-1) cells, as the thesis does."""
    snap_to_free: bool = True
    """Move a start/goal that falls in an inflated cell to the nearest free cell."""


@dataclass(frozen=True)
class LOSConfig:
    """Lookahead LOS steering for a fully actuated vessel (ch. 6.2, eq. 6.1-6.9)."""

    lookahead_m: float = 0.6
    """Δ in χ_r = atan(-e/Δ) (eq. 6.3)."""
    switch_radius_m: float = 0.5
    """Circle of acceptance of the waypoint switching (ch. 6.2.1)."""
    goal_radius_m: float = 0.3
    """Goal circle radius (ch. 6.1 prints "X"; DESIGN §6)."""
    speed_mps: float = 0.2
    """v_d in eq. 6.9 [m/s]."""
    heading_rad: float = 0.0
    """ψ_d held while following the path (ch. 6.4.4)."""
    min_speed_fraction: float = 0.25
    """Past the thesis: within Δ of the goal the speed falls with the distance, never below
    this fraction of v_d, so the vessel does not overshoot the goal circle."""
    switch_on_pass: bool = True
    """Past the thesis: also switch to the next waypoint once the vessel has passed P_{k+1}
    along the segment (the pure circle rule of ch. 6.2.1 stalls when the vessel is further
    off the path than the circle; set false for the thesis' rule alone)."""


@dataclass(frozen=True)
class ControlConfig:
    """Reference filter (eq. 6.25) and velocity-P / heading-PD controller (eq. 6.30-6.31)."""

    ref_cutoff_rad_s: float = 2.0
    """ω_c of the first-order Butterworth reference filter b(s) = ω_c/(s + ω_c)."""
    kp_velocity: float = 12.0
    """k_pv [N s/m]; leaves the ~20 % steady offset the thesis describes (ch. 6.4.4)."""
    kp_heading: float = 1.0
    """k_ph [N m/rad]."""
    kd_heading: float = 0.3
    """k_dh [N m s/rad]."""
    velocity_filter_s: float = 0.1
    """Time constant of the low-pass on the finite-difference velocity used until the
    observer lands [s]."""


@dataclass(frozen=True)
class DWConfig:
    """The thesis' modified Dynamic Window (ch. 6.3, eq. 6.10-6.20, table D.1).

    Defaults are the "simulations" column of table D.1; ``preset = "experiments"`` in a
    TOML ``[dw]`` table loads the other column first (see :func:`dw_preset`).  The
    acceleration limits are not printed in the thesis: they are derived from the simulated
    step response as ch. 6.3.3 describes (``sim/step_response.py``, docs/tuning-dw.md).
    """

    preset: str = "simulations"
    enabled: bool = True
    """False: command the LOS velocity directly (the core without a local planner)."""
    alpha: float = 0.25
    """α: weight of the heading term (degrees, 180 - θ) in G (eq. 6.18)."""
    beta1: float = 200.0
    """β_1 of the step function β(dist) (eq. 6.19), used while dist <= d_b."""
    beta2: float = 8.0
    """β_2 of eq. 6.19 (β_1 >= β_2, eq. 6.20)."""
    gamma: float = 52.0
    """γ: weight of the speed term [per m/s] (eq. 6.18)."""
    c_i: float = 0.45
    """C_i of eq. 6.13: velocity directions with |v_x|, |v_y| >= C_i |v| search one quadrant."""
    w_v: float = 0.8
    """w_v: weight of the velocity-direction distance d_v (eq. 6.14)."""
    w_t: float = 0.2
    """w_t: weight of the all-quadrant distance d_t (eq. 6.14); w_v + w_t = 1 (eq. 6.15)."""
    d_b_m: float = 0.5
    """d_b: the desired clearance at which β switches (eq. 6.19) [m]."""
    accel_max_mps2: float = 0.0847
    """a_max of eq. 6.17 [m/s^2] (derived from the step response, ch. 6.3.3)."""
    brake_mps2: float = 0.0808
    """V̇_b: magnitude of the maximum braking acceleration in eq. 6.16 [m/s^2]."""
    accel_steps: int = 11
    """Candidate accelerations: an accel_steps x accel_steps grid over [-a_max, a_max]^2,
    those with |a| <= a_max kept (eq. 6.17)."""
    edge_candidates: int = 16
    """Past the thesis: this many extra candidates that reach exactly offset_factor * v_d in
    evenly spaced directions, so the grid's velocity step does not cap the cruise speed."""
    accel_phase_s: float = 2.0
    """Length of the constant-acceleration phase (ch. 6.3.4: "relatively high (2 seconds)")."""
    const_phase_s: float = 2.0
    """Constant-velocity extension after the acceleration phase, distance-evaluated."""
    extension_s: float = 2.0
    """Second constant-velocity extension, checked only for intersections (ch. 6.3.1)."""
    step_s: float = 0.1
    """Integration step of the trajectory prediction (eq. 6.10-6.11) [s]."""
    search_cells: int = 60
    """Edge of the square distance search area around a trajectory point [cells] (6.3.4)."""
    offset_factor: float = 0.8
    """Candidates' speed limit is offset_factor * v_d (ch. 6.3.4, the 20 % P-control offset);
    the chosen velocity is commanded divided by it so the vessel actually reaches it."""


def dw_preset(name: str) -> DWConfig:
    """Table D.1 columns as named presets: ``"simulations"`` (default) or ``"experiments"``."""
    if name == "simulations":
        return DWConfig()
    if name == "experiments":
        return DWConfig(preset="experiments", alpha=0.09, beta1=200.0, beta2=80.0 / 7.5,
                        gamma=50.0, c_i=0.46, w_v=0.15, w_t=0.85)
    raise ConfigError(f"dw.preset: must be 'simulations' or 'experiments', got {name!r}")


@dataclass(frozen=True)
class MapConfig:
    """Online map processing (ch. 6.6.2)."""

    local_inflation_m: float = 0.1
    """Local inflation for the DW's intersection check, on top of the hull radius the
    distance function already subtracts [m]."""
    local_range_m: float = 6.0
    """Local inflation and weighing act within this range of the vessel (LIDAR range)."""
    weigh_radius_m: float = 0.6
    """Local node weighing for re-planning: cells within this distance of a sensed obstacle
    get a weight (ch. 6.6.2, 6.7)."""
    weigh_max: float = 8.0
    """Weight next to the vessel; it falls linearly to 0 at local_range_m (farther cells get
    a lower weight, ch. 6.6.2)."""
    hit_decay_s: float = 0.0
    """Sensor-added hits older than this are forgotten unless seen again; 0 = keep until a
    beam passes through the cell (LidarUpdate)."""
    lidar_update: bool = True
    """LidarUpdate: cells a beam passes through are free in the sensor layer."""


@dataclass(frozen=True)
class ReplanConfig:
    """Re-planning criteria (ch. 6.7); each 0 disables that criterion."""

    cross_track_m: float = 1.0
    """Re-plan when |e| exceeds this (cross-track error limit)."""
    along_track_m: float = 2.0
    """Re-plan when |s| exceeds this (along-track distance limit)."""
    lookahead_timeout_s: float = 20.0
    """Re-plan when the lookahead point has not changed for this long (time limit)."""
    blocked_path: bool = True
    """Past the thesis: re-plan when the path ahead crosses a newly sensed obstacle."""
    blocked_lookahead_m: float = 3.0
    """How far along the path ahead the blocked-path check looks [m]."""
    min_interval_s: float = 2.0
    """At most one re-plan per this interval."""
    retry_s: float = 2.0
    """When no path is found: hold position and try again after this long."""


@dataclass(frozen=True)
class LoopConfig:
    """Rates of the GNC loop (DESIGN §1)."""

    control_hz: float = 50.0
    guidance_period_s: float = 0.2
    """Δt of table D.1: one guidance tick (map processing, planning, LOS)."""
    sim_dt_s: float = 0.005
    """Fixed physics step of the simulator [s]."""


@dataclass(frozen=True)
class Config:
    vessel: VesselConfig = field(default_factory=VesselConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    los: LOSConfig = field(default_factory=LOSConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    dw: DWConfig = field(default_factory=DWConfig)
    map: MapConfig = field(default_factory=MapConfig)
    replan: ReplanConfig = field(default_factory=ReplanConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    observer: "ObserverConfig" = field(default_factory=lambda: ObserverConfig())
    fusion: "FusionConfig" = field(default_factory=lambda: FusionConfig())
    navigation: "NavigationConfig" = field(default_factory=lambda: NavigationConfig())

    def replace(self, **sections: Any) -> "Config":
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------
_CHECKS: dict[str, typing.Callable[[Any], str | None]] = {
    "planner.neighbours": lambda v: None if v in (8, 16, 32) else "must be 8, 16 or 32",
    "loop.control_hz": lambda v: None if v > 0 else "must be > 0",
    "loop.guidance_period_s": lambda v: None if v > 0 else "must be > 0",
    "loop.sim_dt_s": lambda v: None if 0 < v <= 0.05 else "must be in (0, 0.05]",
    "lidar.beams": lambda v: None if v >= 8 else "must be >= 8",
    "vessel.thrust_max_n": lambda v: None if v > 0 else "must be > 0",
    "dw.accel_steps": lambda v: None if 3 <= v <= 41 else "must be in [3, 41]",
    "dw.accel_max_mps2": lambda v: None if v > 0 else "must be > 0",
    "dw.brake_mps2": lambda v: None if v > 0 else "must be > 0",
    "dw.step_s": lambda v: None if 0 < v <= 0.5 else "must be in (0, 0.5]",
    "dw.search_cells": lambda v: None if 2 <= v <= 400 else "must be in [2, 400]",
    "dw.offset_factor": lambda v: None if 0 < v <= 1 else "must be in (0, 1]",
}


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected bool, got {type(value).__name__}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected int, got {type(value).__name__}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            v = float(value)
            if not math.isfinite(v):
                raise ConfigError(f"{key}: must be a finite number, got {value!r}")
            return v
        raise ConfigError(f"{key}: expected a number, got {type(value).__name__}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{key}: expected str, got {type(value).__name__}")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list of {len(args)}, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        errors = []
        for a in typing.get_args(tp):
            if a is type(None):
                if value is None:
                    return None
                continue
            try:
                return _coerce(value, a, key)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{key}: bad value")
    if dataclasses.is_dataclass(tp):
        return build_dataclass(tp, value, key)
    raise ConfigError(f"{key}: unsupported type {tp}")  # pragma: no cover


def build_dataclass(cls: type, data: Any, prefix: str = "", base: Any = None) -> Any:
    """Build frozen dataclass ``cls`` from a mapping, checking every key and type.

    ``base`` (an instance of ``cls``) supplies the values not in ``data``.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or cls.__name__}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if k not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{key}: unknown key (known: {known})")
        tp = hints[k]
        if dataclasses.is_dataclass(tp):
            sub_base = getattr(base, k) if base is not None else None
            kwargs[k] = build_dataclass(tp, v, key, sub_base)
        else:
            kwargs[k] = _coerce(v, tp, key)
            check = _CHECKS.get(key)
            if check is not None:
                msg = check(kwargs[k])
                if msg:
                    raise ConfigError(f"{key}: {msg}, got {v!r}")
    if base is not None:
        return dataclasses.replace(base, **kwargs)
    return cls(**kwargs)


def config_from_dict(data: Mapping[str, Any], base: Config | None = None) -> Config:
    """Config from a nested mapping (the parsed TOML); ``base`` supplies defaults.

    ``[dw] preset = NAME`` first loads that column of table D.1, then applies the other
    ``[dw]`` keys on top of it.
    """
    base = base or Config()
    dw = data.get("dw") if isinstance(data, Mapping) else None
    if isinstance(dw, Mapping) and "preset" in dw:
        name = dw["preset"]
        if not isinstance(name, str):
            raise ConfigError(f"dw.preset: expected str, got {type(name).__name__}")
        base = dataclasses.replace(base, dw=dw_preset(name))
    return build_dataclass(Config, data, "", base)


def load_config(path: str | Path, base: Config | None = None) -> Config:
    """Load a TOML configuration file. Raises :class:`ConfigError` with a one-line reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {p}: {e.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    return config_from_dict(data, base)


# --------------------------------------------------------------------------------------
# Navigation: nonlinear passive observer and position fusion (ch. 6.4.3, 6.5)
# Appended after the loader on purpose: ``Config`` refers to these through lambdas and
# string annotations, which resolve when a Config is built.  See docs/navigation.md.
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObserverConfig:
    """Nonlinear passive observer without wave filter (Fossen 2011 ch. 11.4; ch. 6.4.3)::

        η̂̇ = R(ψ̂) ν̂ + K2 ỹ
        b̂̇ = -T⁻¹ b̂ + K3 ỹ
        M ν̂̇ = -D ν̂ - Dnl(ν̂) ν̂ - C(ν̂) ν̂ + Rᵀ(ψ̂) b̂ + τ + Rᵀ(ψ̂) K4 ỹ,   ỹ = y - η̂

    Orders are (x, y, ψ).  The model matrices come from :class:`VesselConfig`.
    """

    k2_per_s: tuple[float, float, float] = (1.0, 1.0, 2.4)
    """K2, position-injection gain (eq. 6.27 prints "diag(x, y, z)") [1/s].  Chosen so
    the η/ν error pair has ζ = 1/√2: K2_i = sqrt(2 K4_i/M_i - (D_i/M_i)²)."""
    k3_n_per_m_s: tuple[float, float, float] = (0.2, 0.2, 0.15)
    """K3, bias-injection gain (eq. 6.28) [N/(m s), N/(m s), N m/(rad s)]."""
    k4_n_per_m: tuple[float, float, float] = (5.0, 5.0, 0.5)
    """K4, velocity-injection gain (eq. 6.29) [N/m, N/m, N m/rad]."""
    bias_time_constant_s: tuple[float, float, float] = (10.0, 10.0, 10.0)
    """T, bias time constants (eq. 6.26 prints T = diag(0.1, 0.1, 0.1), read as
    T⁻¹ = 0.1 1/s; see docs/navigation.md) [s]."""
    max_step_s: float = 0.02
    """Longest RK4 step; a longer ``update`` interval is split into sub-steps [s]."""
    pos_sigma0_m: float = 0.005
    """Position standard deviation while measurements arrive [m]."""
    pos_sigma_growth_mps: float = 0.02
    """Growth of the position std per second without a measurement:
    σ_pos = pos_sigma0_m + pos_sigma_growth_mps · age [m/s]."""
    dead_reckoning_after_s: float = 0.2
    """The state reports ``dead_reckoning`` once no measurement came for this long [s]."""
    reject_repeated: bool = True
    """ObserverEstimator: a pose exactly equal to the previous one is a zero-order hold
    (Qualisys freeze, ch. 6.5.2) and is not injected."""

    def __post_init__(self) -> None:
        for name in ("k2_per_s", "k3_n_per_m_s", "k4_n_per_m"):
            if any(not (v >= 0.0) for v in getattr(self, name)):
                raise ConfigError(f"observer.{name}: gains must be >= 0")
        if any(not (v > 0.0) for v in self.bias_time_constant_s):
            raise ConfigError("observer.bias_time_constant_s: must be > 0")
        if not self.max_step_s > 0.0:
            raise ConfigError("observer.max_step_s: must be > 0")


@dataclass(frozen=True)
class FusionConfig:
    """Position fusion of converted mocap and converted SLAM (ch. 6.5, eq. 6.32-6.36).

    Windows count fusion updates (10 Hz by default, ch. 6.5.3).
    """

    rate_hz: float = 10.0
    """Rate the stack calls the fusion at (ch. 6.5.3); the fusion itself counts samples."""
    sources: tuple[str, ...] = ("mocap", "slam")
    """Source names, most trusted first; the first is the reference of eq. 6.35."""
    window_samples: int = 10
    """Length of the residual (eq. 6.34) and deviation (eq. 6.35) windows."""
    frozen_samples: int = 5
    """A source whose last this-many poses are exactly equal is frozen (ch. 6.5.2)."""
    recover_samples: int = 10
    """A switched-out source comes back after this many consecutive healthy updates."""
    mean_deviation_limit_m: float = 0.15
    """Δη̄_max of eq. 6.36 for x and y [m]."""
    mean_deviation_limit_rad: float = 0.15
    """Δη̄_max of eq. 6.36 for ψ [rad]."""
    instant_deviation_limit_m: float = 0.30
    """Limit on the instantaneous |η_q - η_H| in x and y, "a bit higher" than the mean limit
    (ch. 6.5.2) [m]."""
    instant_deviation_limit_rad: float = 0.30
    """Instantaneous heading deviation limit [rad]."""
    residual_limit_m: float = 0.25
    """Past the thesis: a source whose own observer residual exceeds this in x or y is out
    (0 disables) [m]."""
    sigma_floor_m: float = 1e-4
    """Lower bound of a source's position std, so a zero residual gives no infinite weight."""
    sigma_floor_rad: float = 1e-4
    """Lower bound of a source's heading std [rad]."""
    prior_sigma_m: tuple[float, ...] = (0.001, 0.02)
    """Position std of each source (order of ``sources``) until residuals arrive [m]."""
    prior_sigma_rad: tuple[float, ...] = (0.002, 0.02)
    """Heading std of each source until residuals arrive [rad]."""
    residual_is_variance: bool = False
    """True: use the mean absolute residual itself as the variance (the thesis' literal
    reading of eq. 6.34); False: σ = sqrt(π/2)·mean|r| (Gaussian mean absolute deviation)."""

    def __post_init__(self) -> None:
        if len(self.sources) < 1 or len(set(self.sources)) != len(self.sources):
            raise ConfigError("fusion.sources: need one or more distinct names")
        for name in ("window_samples", "recover_samples"):
            if getattr(self, name) < 1:
                raise ConfigError(f"fusion.{name}: must be >= 1")
        if self.frozen_samples < 2:
            raise ConfigError("fusion.frozen_samples: must be >= 2")
        for name in ("prior_sigma_m", "prior_sigma_rad"):
            if len(getattr(self, name)) != len(self.sources):
                raise ConfigError(f"fusion.{name}: need one value per source")


@dataclass(frozen=True)
class NavigationConfig:
    """The navigation chain in the loop (console.gnc.navigation; docs/navigation.md §5):
    one observer per position source, fusion at ``fusion.rate_hz``, the main observer at the
    control rate, dead reckoning and the failsafe stop when every source is gone."""

    estimator: str = "observer"
    """"observer": the Navigator (observers + fusion); "finite_difference": the interim
    low-passed finite difference of the motion-capture pose (no fusion, no failsafe)."""
    dead_reckoning_s: float = 3.0
    """Longest dead reckoning on the main observer after the last fused fix; then the
    estimate turns invalid and the stack stops the motors (failsafe stop) [s]."""
    max_sigma_m: float = 0.10
    """The estimate also turns invalid once its position std (fused σ at the last fix +
    observer.pos_sigma_growth_mps · age) exceeds this [m]."""
    slow_speed_fraction: float = 0.3
    """While dead reckoning the guidance speed falls linearly from 100 % to this fraction at
    ``dead_reckoning_s``."""
    source_timeout_s: float = 0.5
    """A source with no sample for this long is handed to the fusion as missing [s]."""
    source_reinit_s: float = 1.0
    """A source's own observer that got no measurement for this long restarts at the next
    one (with the main observer's velocity), so its residual does not carry the drift of
    the gap into the fusion's variance window [s]."""
    reinit_jump_m: float = 0.5
    """When the fix returns after dead reckoning farther than this from the estimate, the
    main observer restarts at the fix instead of being pulled over [m]."""
    model_thruster_lag: bool = True
    """Feed the observers the commanded force through the first-order thruster lag of
    ``vessel.thruster_time_constant_s`` (the force the thrusters produce), not the command."""

    def __post_init__(self) -> None:
        if self.estimator not in ("observer", "finite_difference"):
            raise ConfigError("navigation.estimator: must be 'observer' or 'finite_difference', "
                              f"got {self.estimator!r}")
        for name in ("dead_reckoning_s", "max_sigma_m", "source_timeout_s", "source_reinit_s",
                     "reinit_jump_m"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"navigation.{name}: must be > 0")
        if not 0.0 < self.slow_speed_fraction <= 1.0:
            raise ConfigError("navigation.slow_speed_fraction: must be in (0, 1]")
