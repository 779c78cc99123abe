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
    loop: LoopConfig = field(default_factory=LoopConfig)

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
    """Config from a nested mapping (the parsed TOML); ``base`` supplies defaults."""
    return build_dataclass(Config, data, "", base or Config())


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
