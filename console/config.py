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

Every number declares its allowed interval beside it (:func:`bounded`), modes are
``Literal[...]``; :func:`validate` checks them, and the relational rules of :data:`_RULES`,
whenever a table is built, so a file, a scenario's ``[config]`` and an API patch are all
refused the same way: ``dw.extension_s: must be <= 10 (allowed range [0, 10]), got 1e9``.
How the bounds were chosen: docs/decisions.md, "Config bounds".
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]


class ConfigError(ValueError):
    """A configuration file or mapping is malformed; the message names the key."""


# --------------------------------------------------------------------------------------
# Declared bounds: one validation mechanism for every field (docs/decisions.md, "Config bounds")
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bound:
    """The allowed interval of a number: [lo, hi], (lo, hi], [lo, hi) or (lo, hi)."""

    lo: float
    hi: float
    excl: str = ""
    """Which ends are open: "" (none), "lo", "hi" or "both"."""

    def __contains__(self, v: float) -> bool:
        lo_ok = v > self.lo if self.excl in ("lo", "both") else v >= self.lo
        hi_ok = v < self.hi if self.excl in ("hi", "both") else v <= self.hi
        return lo_ok and hi_ok

    def __str__(self) -> str:
        left = "(" if self.excl in ("lo", "both") else "["
        right = ")" if self.excl in ("hi", "both") else "]"
        return f"{left}{_num(self.lo)}, {_num(self.hi)}{right}"


_PI_NAMES = {math.pi: "pi", 2 * math.pi: "2pi", -2 * math.pi: "-2pi"}


def _num(x: float) -> str:
    return _PI_NAMES.get(x, f"{x:g}")


def check_number(v: Any, bound: Bound, key: str, *, integer: bool = False) -> float:
    """``v`` as a float if it is a finite number (an int when ``integer``) inside ``bound``;
    else :class:`ConfigError` ``"<key>: must be >= lo (allowed range [lo, hi]), got <v>"``.
    Scenario files check their own numbers with it too (console.missions.scenario)."""
    if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)):
        raise ConfigError(f"{key}: expected {'int' if integer else 'a number'}, "
                          f"got {type(v).__name__}")
    if not math.isfinite(v):
        raise ConfigError(f"{key}: must be a finite number (allowed range {bound}), got {v!r}")
    if v not in bound:
        side = (f"{'>' if bound.excl in ('lo', 'both') else '>='} {_num(bound.lo)}"
                if v <= bound.lo else
                f"{'<' if bound.excl in ('hi', 'both') else '<='} {_num(bound.hi)}")
        raise ConfigError(f"{key}: must be {side} (allowed range {bound}), got {v!r}")
    return float(v)


def bounded(default: Any, lo: float | None = None, hi: float | None = None, *, excl: str = "",
            length: tuple[int, int] | None = None,
            items: tuple[Bound, ...] | None = None) -> Any:
    """A dataclass field whose allowed values are declared beside it.

    ``lo``/``hi`` bound a number or every number of a tuple (``excl`` opens ends, see
    :class:`Bound`); ``length`` bounds the length of a variable-length tuple; ``items`` gives
    one bound per position of the pairs of a tuple of pairs.  The type hint says the rest:
    ``int`` fields must be ints, ``Literal[...]`` fields one of the listed values.
    """
    md: dict[str, Any] = {}
    if lo is not None or hi is not None:
        assert lo is not None and hi is not None, "a bound needs both ends"
        md["bound"] = Bound(float(lo), float(hi), excl)
    if length is not None:
        md["length"] = length
    if items is not None:
        md["items"] = items
    return field(default=default, metadata=md)


def _alternatives(values: tuple[Any, ...]) -> str:
    r = [repr(v) for v in values]
    return r[0] if len(r) == 1 else ", ".join(r[:-1]) + " or " + r[-1]


def _check_value(v: Any, tp: Any, md: Mapping[str, Any], key: str,
                 bound: Bound | None = None) -> None:
    """Raise :class:`ConfigError` unless ``v`` is of type ``tp`` and inside its declared bound."""
    origin = typing.get_origin(tp)
    bound = bound or md.get("bound")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if not any(v == a and type(v) is type(a) for a in allowed):
            raise ConfigError(f"{key}: must be {_alternatives(allowed)}, got {v!r}")
        return
    if tp is bool or tp is str:
        if not isinstance(v, tp):
            raise ConfigError(f"{key}: expected {tp.__name__}, got {type(v).__name__}")
        return
    if tp is int or tp is float:
        if bound is None:  # pragma: no cover - tests/test_config.py guards every field
            raise ConfigError(f"{key}: declares no bound")
        check_number(v, bound, key, integer=tp is int)
        return
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(v, tuple):
            raise ConfigError(f"{key}: expected a tuple, got {type(v).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            lo, hi = md.get("length", (0, 0))
            if not lo <= len(v) <= hi:
                raise ConfigError(f"{key}: needs {lo} to {hi} values, got {len(v)}")
            args = (args[0],) * len(v)
        elif len(v) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(v)}")
        items = md.get("items")
        for i, (x, a) in enumerate(zip(v, args)):
            if items is not None and typing.get_origin(a) is tuple:
                sub = typing.get_args(a)
                if not isinstance(x, tuple) or len(x) != len(sub):
                    raise ConfigError(f"{key}[{i}]: expected {len(sub)} values, got {x!r}")
                for j, (y, b) in enumerate(zip(x, sub)):
                    _check_value(y, b, {}, f"{key}[{i}][{j}]", items[j])
            else:
                _check_value(x, a, md, f"{key}[{i}]", bound)
        return
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if v is None and type(None) in args:
            return
        (arm,) = [a for a in args if a is not type(None)]
        _check_value(v, arm, md, key, bound)
        return
    raise ConfigError(f"{key}: unsupported type {tp}")  # pragma: no cover


_HINTS: dict[type, dict[str, Any]] = {}
_PLANS: dict[type, tuple[str, list[tuple[str, Any, Mapping[str, Any]]], list[tuple]]] = {}


def _hints(cls: type) -> dict[str, Any]:
    h = _HINTS.get(cls)
    if h is None:
        h = _HINTS[cls] = typing.get_type_hints(cls)
    return h


def _plan(cls: type) -> tuple[str, list[tuple[str, Any, Mapping[str, Any]]], list[tuple]]:
    """Once per table class: its dotted path in :class:`Config` (``DWConfig`` -> ``dw``), its
    fields to check (name, type hint, metadata; sub-tables check themselves) and its rules."""
    plan = _PLANS.get(cls)
    if plan is None:
        path = next((n for n, tp in _hints(Config).items() if tp is cls), cls.__name__)
        hints = _hints(cls)
        checks = [(f.name, hints[f.name], f.metadata) for f in dataclasses.fields(cls)
                  if not dataclasses.is_dataclass(hints[f.name])]
        plan = _PLANS[cls] = (path if cls is not Config else "", checks,
                              [r for r in _RULES if r[0] is cls])
    return plan


class _Validated:
    """Base of every config table: construction (``Cls(...)``, ``dataclasses.replace``, the
    TOML loader, an API patch) checks every field against its declared type and bound, then
    the table's relational rules (:data:`_RULES`)."""

    def __post_init__(self) -> None:
        validate(self)


def validate(obj: Any, prefix: str | None = None) -> None:
    """Check one config table: field types, declared bounds, then its relational rules.
    :class:`ConfigError` names ``section.field``, the value and what is allowed."""
    path, checks, rules = _plan(type(obj))
    prefix = path if prefix is None else prefix
    for name, tp, md in checks:
        _check_value(getattr(obj, name), tp, md, f"{prefix}.{name}" if prefix else name)
    for _, name, ok, msg in rules:
        if not ok(obj):
            key = f"{prefix}.{name}" if prefix else name
            raise ConfigError(f"{key}: " + msg.format(c=obj))


# --------------------------------------------------------------------------------------
# The vessel (DESIGN.md §3, thesis eq. 5.6-5.10, 6.22-6.23)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VesselConfig(_Validated):
    """C/S Saucer 3-DOF model, numbers of the NTNU MC-lab CS Saucer simulator.

    ``M ν̇ + C(ν)ν + (D + Dnl(ν))ν = τ`` (eq. 5.6 with g(η) = 0, no current).
    """

    mass_kg: tuple[float, float, float] = bounded((9.51, 9.51, 0.116), 0.01, 10000.0)
    """Diagonal of M = M_RB + M_A (eq. 5.7) [kg, kg, kg m^2]."""
    linear_damping: tuple[float, float, float] = bounded((1.96, 1.96, 0.196), 0.0, 10000.0)
    """Diagonal of D (eq. 5.9) [N s/m, N s/m, N m s/rad]."""
    quadratic_damping: tuple[float, float, float] = bounded((7.095, 7.095, 7.095), 0.0, 10000.0)
    """Coefficients of Dnl = diag(c_u|u|, c_v|v|, c_r|r|) (eq. 5.10)."""
    coriolis_mass_kg: float = bounded(9.51, 0.0, 10000.0)
    """C(ν) = [[0, -m r, 0], [m r, 0, 0], [0, 0, 0]] with this m (eq. 5.8, DESIGN §6)."""
    hull_radius_m: float = bounded(0.274, 0.0, 10.0, excl="lo")
    """Radius of the top of the hull; used for clearance and collision (DESIGN §3)."""
    thruster_radius_m: float = bounded(0.1375, 0.0, 10.0, excl="lo")
    """r_t: thrusters sit tangentially on this circle (eq. 6.23; thesis prints 0.138)."""
    thruster_angles_deg: tuple[float, float, float] = bounded((90.0, -30.0, -150.0), -360.0, 360.0)
    """α_1..α_3, body-frame orientation of the positive force of each thruster (ch. 6.4.1)."""
    thrust_max_n: float = bounded(2.5, 0.0, 100.0, excl="lo")
    """Saturation of each thruster, ±[N] (lab PWM->thrust table tops out at 2.565 N)."""
    thruster_time_constant_s: float = bounded(0.1, 0.0, 10.0)
    """First-order lag from commanded to produced thrust [s]."""
    thruster_dead_band_n: float = bounded(0.0, 0.0, 100.0)
    """|f| below this produces no thrust (ch. 6.4.3, 9.2); 0 disables the dead band."""
    thruster_rate_n_per_s: float = bounded(0.0, 0.0, 1000.0)
    """Simulated: a thruster's commanded force changes at most this fast [N/s]; 0 = no limit."""
    thruster_reversal_s: float = bounded(0.0, 0.0, 5.0)
    """Simulated: a thruster whose command changes sign gives no thrust for this long (the
    ESC reversing; the thesis, 7.5.2: "unreliability in the thrust when the thrust changes
    direction") [s]; 0 = off."""
    command_dropout_prob: float = bounded(0.0, 0.0, 1.0)
    """Simulated: each thrust command is lost with this probability (the previous one stays,
    as on a serial link that drops a frame); seeded by the run's seed."""


# --------------------------------------------------------------------------------------
# Sensors (DESIGN.md §3)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LidarConfig(_Validated):
    """RPLIDAR A1/A2 as simulated and as processed (ch. 4.1.2, 6.6.2)."""

    beams: int = bounded(360, 8, 2048)
    range_min_m: float = bounded(0.15, 0.0, 50.0, excl="hi")
    range_max_m: float = bounded(6.0, 0.0, 50.0, excl="lo")
    rate_hz: float = bounded(10.0, 0.5, 20.0)
    noise_std_m: float = bounded(0.005, 0.0, 1.0)
    mount_angle_rad: float = bounded(0.0, -2 * math.pi, 2 * math.pi)
    """Angle of the sensor's 0° beam relative to the body x-axis, positive as ψ."""
    dropout_prob: float = bounded(0.0, 0.0, 1.0)
    """Probability that a beam returns nothing although it hit something."""
    blind_sectors_deg: tuple[tuple[float, float], ...] = bounded(
        (), length=(0, 16), items=(Bound(-360.0, 360.0), Bound(-360.0, 360.0)))
    """Blind sectors (ch. 6.6.3): body-frame ``[from, to]`` bearings [deg, positive as ψ,
    counter-clockwise from ``from`` to ``to``] that the mount hides (the cap's pillars of the
    C/S Saucer). The simulated LIDAR sees the pillar there (a return below ``range_min_m``);
    the map neither clears nor marks inside them, the tracker does not count a track hidden
    there as missed, and the DW slows down towards them (``dw.blind_speed_factor``).
    The thesis' geometry: ``BLIND_SECTORS_SAUCER`` (docs/thesis-comparison.md)."""


BLIND_SECTORS_SAUCER: tuple[tuple[float, float], ...] = ((55.0, 65.0), (175.0, 185.0), (295.0, 305.0))
"""The C/S Saucer's blind sectors as the thesis' scenarios use them (ch. 4, fig. 4.1, 6.6.3):
the three pillars of the reflector cap, 120° apart, each about 2 cm wide some 12 cm from
the LIDAR (2·atan(1/12) ≈ 9.5°, rounded to 10°); the thesis gives no angles, so the
pillars are placed at ±60° off the bow and astern, the bow itself clear as the twisted
mount of 6.6.3 intends. A guess, documented in docs/thesis-comparison.md."""


@dataclass(frozen=True)
class MocapConfig(_Validated):
    """Qualisys motion capture (ch. 4.3, 6.5.2): 50 Hz, mm noise, freezes."""

    rate_hz: float = bounded(50.0, 1.0, 500.0)
    noise_std_m: float = bounded(0.001, 0.0, 1.0)
    noise_std_rad: float = bounded(0.002, 0.0, math.pi)
    freeze_rate_per_s: float = bounded(0.0, 0.0, 10.0)
    """Mean number of random freezes (zero-order hold) per second; 0 = none."""
    freeze_mean_s: float = bounded(1.0, 0.0, 600.0, excl="lo")
    """Mean duration of a random freeze [s]."""


# --------------------------------------------------------------------------------------
# Guidance, navigation and control (ch. 6.1, 6.2, 6.4)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerConfig(_Validated):
    """A* on the globally inflated grid (ch. 3.1.2, 6.1, 6.6.2; DESIGN §4)."""

    neighbours: Literal[8, 16, 32] = 32
    """8, 16 or 32 neighbours (ch. 6.1)."""
    inflation_radius_m: float = bounded(0.4, 0.0, 5.0)
    """Global inflation radius: cells nearer than this to an occupied cell are blocked."""
    unknown_is_free: bool = True
    """Plan through unexplored (-1) cells, as the thesis does."""
    snap_to_free: bool = True
    """Move a start/goal that falls in an inflated cell to the nearest free cell."""


@dataclass(frozen=True)
class LOSConfig(_Validated):
    """Lookahead LOS steering for a fully actuated vessel (ch. 6.2, eq. 6.1-6.9)."""

    lookahead_m: float = bounded(0.6, 0.0, 20.0, excl="lo")
    """Δ in χ_r = atan(-e/Δ) (eq. 6.3)."""
    switch_radius_m: float = bounded(0.5, 0.0, 20.0)
    """Circle of acceptance of the waypoint switching (ch. 6.2.1)."""
    goal_radius_m: float = bounded(0.3, 0.0, 20.0)
    """Goal circle radius (ch. 6.1 prints "X"; DESIGN §6)."""
    speed_mps: float = bounded(0.2, 0.0, 5.0)
    """v_d in eq. 6.9 [m/s]."""
    heading_rad: float = bounded(0.0, -2 * math.pi, 2 * math.pi)
    """ψ_d held while following the path (ch. 6.4.4)."""
    min_speed_fraction: float = bounded(0.25, 0.0, 1.0)
    """Past the thesis: within Δ of the goal the speed falls with the distance, never below
    this fraction of v_d, so the vessel does not overshoot the goal circle."""
    switch_on_pass: bool = True
    """Past the thesis: also switch to the next waypoint once the vessel has passed P_{k+1}
    along the segment (the pure circle rule of ch. 6.2.1 stalls when the vessel is further
    off the path than the circle; set false for the thesis' rule alone)."""


@dataclass(frozen=True)
class ControlConfig(_Validated):
    """Reference filter (eq. 6.25) and velocity-P / heading-PD controller (eq. 6.30-6.31)."""

    ref_cutoff_rad_s: float = bounded(2.0, 0.0, 100.0, excl="lo")
    """ω_c of the first-order Butterworth reference filter b(s) = ω_c/(s + ω_c)."""
    kp_velocity: float = bounded(12.0, 0.0, 10000.0)
    """k_pv [N s/m]; leaves the ~20 % steady offset the thesis describes (ch. 6.4.4)."""
    kp_heading: float = bounded(1.0, 0.0, 10000.0)
    """k_ph [N m/rad]."""
    kd_heading: float = bounded(0.3, 0.0, 10000.0)
    """k_dh [N m s/rad]."""
    velocity_filter_s: float = bounded(0.1, 0.0, 10.0)
    """Time constant of the low-pass on the finite-difference velocity used until the
    observer lands [s]."""


@dataclass(frozen=True)
class DWConfig(_Validated):
    """The thesis' modified Dynamic Window (ch. 6.3, eq. 6.10-6.20, table D.1).

    Defaults are the "simulations" column of table D.1; ``preset = "experiments"`` in a
    TOML ``[dw]`` table loads the other column first (see :func:`dw_preset`).  The
    acceleration limits are not printed in the thesis: they are derived from the simulated
    step response as ch. 6.3.3 describes (``sim/step_response.py``, docs/tuning-dw.md).
    """

    preset: Literal["simulations", "experiments"] = "simulations"
    enabled: bool = True
    """False: command the LOS velocity directly (the core without a local planner)."""
    alpha: float = bounded(0.25, 0.0, 100.0)
    """α: weight of the heading term (degrees, 180 - θ) in G (eq. 6.18)."""
    beta1: float = bounded(200.0, 0.0, 10000.0)
    """β_1 of the step function β(dist) (eq. 6.19), used while dist <= d_b."""
    beta2: float = bounded(8.0, 0.0, 10000.0)
    """β_2 of eq. 6.19 (β_1 >= β_2, eq. 6.20)."""
    gamma: float = bounded(52.0, 0.0, 10000.0)
    """γ: weight of the speed term [per m/s] (eq. 6.18)."""
    c_i: float = bounded(0.45, 0.0, 1.0)
    """C_i of eq. 6.13: velocity directions with |v_x|, |v_y| >= C_i |v| search one quadrant."""
    w_v: float = bounded(0.8, 0.0, 1.0)
    """w_v: weight of the velocity-direction distance d_v (eq. 6.14)."""
    w_t: float = bounded(0.2, 0.0, 1.0)
    """w_t: weight of the all-quadrant distance d_t (eq. 6.14); w_v + w_t = 1 (eq. 6.15)."""
    d_b_m: float = bounded(0.5, 0.0, 10.0)
    """d_b: the desired clearance at which β switches (eq. 6.19) [m]."""
    accel_max_mps2: float = bounded(0.0847, 0.0, 10.0, excl="lo")
    """a_max of eq. 6.17 [m/s^2] (derived from the step response, ch. 6.3.3)."""
    brake_mps2: float = bounded(0.0808, 0.0, 10.0, excl="lo")
    """V̇_b: magnitude of the maximum braking acceleration in eq. 6.16 [m/s^2]."""
    accel_steps: int = bounded(11, 3, 41)
    """Candidate accelerations: an accel_steps x accel_steps grid over [-a_max, a_max]^2,
    those with |a| <= a_max kept (eq. 6.17)."""
    edge_candidates: int = bounded(16, 0, 64)
    """Past the thesis: this many extra candidates that reach exactly offset_factor * v_d in
    evenly spaced directions, so the grid's velocity step does not cap the cruise speed."""
    predict_moving: bool = True
    """Past the thesis (issue 8, docs/colregs.md): check every candidate against the tracked
    obstacles' predicted positions along its own time axis, and keep their returns out of
    the static map. False = the thesis' static-frame DW (each obstacle frozen where it was
    last seen), for comparison."""
    moving_margin_m: float = bounded(0.15, 0.0, 5.0)
    """Extra clearance to a moving obstacle's predicted outline, on top of the hull [m]."""
    moving_min_speed_mps: float = bounded(0.04, 0.0, 5.0)
    """Tracks slower than this are left in the map as static obstacles [m/s]."""
    projection_s: float = bounded(3.0, 0.0, 30.0)
    """The projected obstacle areas (thesis 2.2.2): the local inflation and the re-planner's
    node weighing grow along each moving track's predicted motion for this long [s];
    0 = off."""
    evade: bool = True
    """Past the thesis (issue 23): when no candidate is admissible and tracked obstacles are
    near, take the reachable candidate that keeps the most predicted clearance to them over
    the whole horizon (sideways and astern included) instead of braking, if that beats
    braking by ``evade_gain_m``. False = brake, as the thesis' DW."""
    evade_gain_m: float = bounded(0.02, 0.0, 5.0)
    """How much more predicted clearance than braking an evasive move must keep [m]."""
    colregs: bool = True
    """Bias the choice by the COLREGS encounter (rules 13-17; needs ``predict_moving``)."""
    colregs_weight: float = bounded(40.0, 0.0, 10000.0)
    """Score penalty (score units of eq. 6.18; the heading term spans 0-45 with the default
    alpha) of a candidate that would pass a give-way or head-on target on the wrong side or
    ahead of it (rules 14-16), or leave its course while standing on (rule 17)."""
    accel_phase_s: float = bounded(2.0, 0.0, 10.0, excl="lo")
    """Length of the constant-acceleration phase (ch. 6.3.4: "relatively high (2 seconds)")."""
    const_phase_s: float = bounded(2.0, 0.0, 10.0)
    """Constant-velocity extension after the acceleration phase, distance-evaluated."""
    extension_s: float = bounded(2.0, 0.0, 10.0)
    """Second constant-velocity extension, checked only for intersections (ch. 6.3.1)."""
    step_s: float = bounded(0.1, 0.01, 0.5)
    """Integration step of the trajectory prediction (eq. 6.10-6.11) [s]."""
    search_cells: int = bounded(60, 2, 400)
    """Edge of the square distance search area around a trajectory point [cells] (6.3.4)."""
    blind_speed_factor: float = bounded(0.5, 0.0, 1.0, excl="lo")
    """Past the thesis (6.6.3 left the blind spots uncompensated): while the commanded velocity
    points within ``blind_margin_deg`` of a LIDAR blind sector, it is scaled by this; 1 = off."""
    blind_margin_deg: float = bounded(15.0, 0.0, 90.0)
    """How far either side of a blind sector the slow-down reaches [deg]."""
    offset_factor: float = bounded(0.8, 0.0, 1.0, excl="lo")
    """Candidates' speed limit is offset_factor * v_d (ch. 6.3.4, the 20 % P-control offset);
    the chosen velocity is commanded divided by it so the vessel actually reaches it."""


PRESET_FIELDS = ("alpha", "beta1", "beta2", "gamma", "c_i", "w_v", "w_t")
"""The fields a table D.1 column sets (``dw.preset``); the rest of ``[dw]`` is left alone."""


def dw_preset(name: str, base: DWConfig | None = None) -> DWConfig:
    """Table D.1 columns as named presets: ``"simulations"`` (default) or ``"experiments"``.

    Only the weights of :data:`PRESET_FIELDS` (and ``preset``) change; with ``base`` every
    other field (``predict_moving`` of a profile, say) is kept from it."""
    if name == "simulations":
        col = DWConfig()
    elif name == "experiments":
        col = DWConfig(preset="experiments", alpha=0.09, beta1=200.0, beta2=80.0 / 7.5,
                       gamma=50.0, c_i=0.46, w_v=0.15, w_t=0.85)
    else:
        raise ConfigError(f"dw.preset: must be 'simulations' or 'experiments', got {name!r}")
    if base is None:
        return col
    return dataclasses.replace(base, preset=col.preset,
                               **{f: getattr(col, f) for f in PRESET_FIELDS})


@dataclass(frozen=True)
class MapConfig(_Validated):
    """Online map processing (ch. 6.6.2)."""

    local_inflation_m: float = bounded(0.1, 0.0, 5.0)
    """Local inflation for the DW's intersection check, on top of the hull radius the
    distance function already subtracts [m]."""
    local_range_m: float = bounded(6.0, 0.0, 50.0, excl="lo")
    """Local inflation and weighing act within this range of the vessel (LIDAR range)."""
    weigh_radius_m: float = bounded(0.6, 0.0, 5.0)
    """Local node weighing for re-planning: cells within this distance of a sensed obstacle
    get a weight (ch. 6.6.2, 6.7)."""
    weigh_max: float = bounded(8.0, 0.0, 1000.0)
    """Weight next to the vessel; it falls linearly to 0 at local_range_m (farther cells get
    a lower weight, ch. 6.6.2)."""
    hit_decay_s: float = bounded(0.0, 0.0, 3600.0)
    """Sensor-added hits older than this are forgotten unless seen again; 0 = keep until a
    beam passes through the cell (LidarUpdate)."""
    lidar_update: bool = True
    """LidarUpdate: cells a beam passes through are free in the sensor layer."""


@dataclass(frozen=True)
class ReplanConfig(_Validated):
    """Re-planning criteria (ch. 6.7); each 0 disables that criterion."""

    cross_track_m: float = bounded(1.0, 0.0, 100.0)
    """Re-plan when |e| exceeds this (cross-track error limit)."""
    along_track_m: float = bounded(2.0, 0.0, 100.0)
    """Re-plan when |s| exceeds this (along-track distance limit)."""
    lookahead_timeout_s: float = bounded(20.0, 0.0, 3600.0)
    """Re-plan when the lookahead point has not changed for this long (time limit)."""
    blocked_path: bool = True
    """Past the thesis: re-plan when the path ahead crosses a newly sensed obstacle."""
    blocked_lookahead_m: float = bounded(3.0, 0.0, 50.0)
    """How far along the path ahead the blocked-path check looks [m]."""
    min_interval_s: float = bounded(2.0, 0.0, 600.0)
    """At most one re-plan per this interval."""
    retry_s: float = bounded(2.0, 0.0, 600.0)
    """When no path is found: hold position and try again after this long."""


@dataclass(frozen=True)
class MissionConfig(_Validated):
    """Missions (console/gnc/mission.py, docs/missions.md): station keeping and what to do when
    the vessel makes no progress (issue 18)."""

    hold_kp: float = bounded(0.4, 0.0, 10.0)
    """Station keeping: position error -> velocity command [1/s]."""
    hold_ki: float = bounded(0.04, 0.0, 10.0)
    """Station keeping: integral of the position error -> velocity command [1/s²] (drift)."""
    hold_max_speed_mps: float = bounded(0.12, 0.0, 2.0, excl="lo")
    """Station keeping: speed limit of the position loop [m/s]."""
    pass_radius_m: float = bounded(1.0, 0.0, 20.0)
    """A waypoint within this and beyond the bisector of its legs counts as passed [m]."""
    no_progress_s: float = bounded(40.0, 0.0, 3600.0)
    """Blocked when the distance to the current item has not shrunk by ``progress_m`` for
    this long while following [s]; 0 = off."""
    progress_m: float = bounded(0.3, 0.0, 100.0, excl="lo")
    """What counts as progress towards the current item [m]."""
    on_blocked: Literal["replan", "hold", "return"] = "replan"
    """What a blocked vessel does: re-plan from where it is (after ``max_blocked_replans`` in a
    row without progress: hold), hold position until the operator acts, or go back to where
    the mission started."""
    max_blocked_replans: int = bounded(3, 1, 100)
    """Re-plans for "no progress" in a row before the vessel holds and waits for the operator."""
    origin_lat_deg: float = bounded(63.4206, -89.0, 89.0)
    """Latitude of the map frame's origin, for QGroundControl .plan files (default: about the
    MC-lab basin, Tyholt, Trondheim) [deg] (console/missions/files.py)."""
    origin_lon_deg: float = bounded(10.4037, -180.0, 180.0)
    """Longitude of the map frame's origin [deg]; x points north, y east."""


@dataclass(frozen=True)
class TeleopConfig(_Validated):
    """Teleoperation from the console (issue 20 item 3b; ``POST /api/teleop``): the operator
    gives a velocity and a turn rate, the stack holds them until the next command; the safety
    layer filters the thrust as always."""

    deadman_s: float = bounded(0.3, 0.05, 5.0)
    """No teleop command for this long: velocity zero, heading held (the dead-man) [s]."""
    max_speed_mps: float = bounded(0.25, 0.01, 2.0)
    """Speed limit of a teleop command [m/s] (longer vectors are scaled down)."""
    max_rate_dps: float = bounded(20.0, 0.0, 180.0)
    """Turn-rate limit of a teleop command [deg/s]."""


@dataclass(frozen=True)
class LoopConfig(_Validated):
    """Rates of the GNC loop (DESIGN §1)."""

    control_hz: float = bounded(50.0, 1.0, 200.0)
    guidance_period_s: float = bounded(0.2, 0.05, 2.0)
    """Δt of table D.1: one guidance tick (map processing, planning, LOS)."""
    guidance_latency_s: float = bounded(0.0, 0.0, 5.0)
    """The velocity command reaches the controller this long after its guidance tick [s].
    0 = at once (ours). The thesis profile: its planner node took 0.5-0.6 s an iteration
    (ch. 8: "the collision avoidance system's reaction time"), so its commands came that
    late and that seldom."""
    guidance_on_map_change: bool = True
    """An operator's map change (a virtual obstacle added or removed, a map upload, new
    zones) runs a guidance tick at the next control tick instead of waiting up to
    ``guidance_period_s`` for the regular one (issue 24: the reaction in < 0.1 s). The
    thesis profile: off (its node ran at its own rate)."""
    sim_dt_s: float = bounded(0.005, 0.0001, 0.05)
    """Fixed physics step of the simulator [s]."""
    rt_priority: int = bounded(10, 0, 99)
    """Linux SCHED_FIFO priority (1-99) of the control-loop thread when it runs in real time
    (console, hardware) and the process may (root or CAP_SYS_NICE): a browser or any other
    program on the same computer then cannot delay a control tick. 0 = normal scheduling."""


DEFAULT_THRUST_TABLE: tuple[tuple[float, float], ...] = (
    (-2.5, 1100.0), (-2.0, 1180.0), (-1.0, 1330.0), (-0.5, 1410.0), (0.0, 1500.0),
    (0.5, 1590.0), (1.0, 1670.0), (2.0, 1820.0), (2.5, 1900.0),
)
"""Thrust [N] → ESC pulse [µs], ±2.5 N ↔ 1100–1900 µs (DESIGN §3: the lab's table tops out
at 2.565 N). A placeholder shape: put the lab's measured table in ``[hardware] thrust_table``."""


@dataclass(frozen=True)
class HardwareConfig(_Validated):
    """The devices of the real boat (thesis ch. 4, appendices A-C; issue 7; docs/hardware.md).

    Device addresses may also come from the command line (``--lidar``, ``--thrusters``,
    ``--qtm``), which wins over these."""

    lidar: str = ""
    """RPLIDAR serial device or pyserial URL ("" = none)."""
    lidar_baudrate: Literal[115200, 256000] = 115200
    """115200 (A1, A2M8) or 256000 (A2M12, A3)."""
    lidar_motor: Literal["dtr", "pwm"] = "dtr"
    """How the LIDAR motor is driven: "dtr" (A1, A2 without the PWM board: DTR asserted stops
    it) or "pwm" (SET_MOTOR_PWM 0xF0 with ``lidar_motor_pwm``)."""
    lidar_motor_pwm: int = bounded(660, 0, 1023)
    """Motor PWM duty for ``lidar_motor = "pwm"`` (0..1023; Slamtec's default 660)."""
    lidar_timeout_s: float = bounded(1.0, 0.0, 60.0, excl="lo")
    """No revolution for this long: the LIDAR counts as lost (reported; the stack's scan
    watchdog ``navigation.scan_timeout_s`` then stops the motors) [s]."""
    thrusters: str = ""
    """Arduino thruster board serial device or URL ("" = none)."""
    thrusters_baudrate: int = bounded(115200, 300, 4000000)
    thrust_table: tuple[tuple[float, float], ...] = bounded(
        DEFAULT_THRUST_TABLE, length=(2, 64), items=(Bound(-100.0, 100.0), Bound(800.0, 2200.0)))
    """(thrust N, pulse µs) pairs, strictly increasing thrust, interpolated and saturated."""
    thruster_angles_deg: tuple[float, float, float] = bounded((90.0, -30.0, -150.0), -360.0, 360.0)
    """Servo azimuth of each thruster (eq. 6.23: fixed at α_i)."""
    command_hz: float = bounded(50.0, 0.0, 500.0, excl="lo")
    """Rate at which the thruster thread sends the newest command (also the heartbeat)."""
    qtm: str = ""
    """Qualisys QTM RT server "host:port" ("" = none; port defaults to 22223)."""
    qtm_body: str = "saucer"
    """Name of the vessel's 6-DOF body in QTM."""
    mocap_to_world: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), -10000.0, 10000.0)
    """Rigid transform [dx, dy, dψ] from the Qualisys lab frame (after its z-up → z-down
    flip) into the world/map frame, e.g. from the off-line grid search of ch. 5.1.3."""
    reconnect_s: float = bounded(1.0, 0.0, 600.0, excl="lo")
    """A lost device is re-opened every this long [s]."""


@dataclass(frozen=True)
class ServerConfig(_Validated):
    """``usv-console serve``: where it listens and who may change anything (docs/security.md).
    ``--host``/``--port`` on the command line win over host/port here."""

    host: str = "127.0.0.1"
    """Address of the API (``port``) and the viewer (``port + 1``).  Any address other than a
    loopback one needs a token (generated and printed at start when none is configured)."""
    port: int = bounded(8000, 1, 65534)
    token: str = field(default="", repr=False, metadata={"secret": True})
    """Bearer token for commands (``Authorization: Bearer <token>``); "" = none configured.
    The environment variable USV_CONSOLE_TOKEN wins over this.  A configured token is
    required even on 127.0.0.1.  At least 16 characters."""
    read_open: bool = True
    """With a token required: reads (GET /api/..., the telemetry WebSocket, the viewer's
    scene) stay open to anyone who can reach the console; false: they need the token too, and
    the viewer listens on 127.0.0.1 only (viser streams the scene before anyone can log in)."""
    recordings: str = "out/recordings"
    """Folder of the console's Record toggle (relative: to the directory the console started
    in); made on the first recording.  ``--recordings DIR`` wins."""


@dataclass(frozen=True)
class ProfileConfig(_Validated):
    """Which profile the configuration started from (:data:`PROFILES`,
    docs/thesis-comparison.md). Carried into every report and recording; set it with
    ``--profile`` or a scenario's ``[profile] name = ...``. In a configuration table,
    ``[profile] name = NAME`` first sets every key the profiles differ in (like
    ``dw.preset``), then the table's other keys apply on top."""

    name: Literal["default", "thesis"] = "default"
    """``thesis`` = the thesis' own system (:data:`THESIS_PROFILE`), ``default`` = ours."""


@dataclass(frozen=True)
class Config(_Validated):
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
    slam: "SlamConfig" = field(default_factory=lambda: SlamConfig())
    tracking: "TrackingConfig" = field(default_factory=lambda: TrackingConfig())
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    colregs: "ColregsConfig" = field(default_factory=lambda: ColregsConfig())
    server: ServerConfig = field(default_factory=ServerConfig)
    safety: "SafetyConfig" = field(default_factory=lambda: SafetyConfig())
    mission: MissionConfig = field(default_factory=MissionConfig)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    profile: "ProfileConfig" = field(default_factory=lambda: ProfileConfig())

    def replace(self, **sections: Any) -> "Config":
        return dataclasses.replace(self, **sections)

    def to_dict(self, *, secrets: bool = False) -> dict[str, Any]:
        """The configuration as plain data. Secrets (fields declared with ``secret``
        metadata: ``server.token``) come out as "" unless ``secrets=True``: this is what
        recordings, reports and API answers are made of, and a secret never enters them."""
        d = dataclasses.asdict(self)
        if not secrets:
            for section, name in SECRET_FIELDS:
                if d.get(section, {}).get(name):
                    d[section][name] = ""
        return d


SECRET_KEYS = frozenset({"token"})
"""Keys whose value is a secret wherever they appear in plain data (see :func:`redact`)."""


def redact(obj: Any) -> Any:
    """``obj`` (plain data: dicts, lists, scalars) with the value of every key in
    :data:`SECRET_KEYS` replaced by "" at any depth — for recording headers and reports
    that carry a scenario's raw ``[config]`` table or a config dict."""
    if isinstance(obj, dict):
        return {k: ("" if k in SECRET_KEYS and obj[k] not in ("", None) else redact(v))
                for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(redact(v) for v in obj)
    return obj


# --------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------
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
            return float(value)  # finite and in bounds: checked by validate() on construction
        raise ConfigError(f"{key}: expected a number, got {type(value).__name__}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{key}: expected str, got {type(value).__name__}")
    if origin is Literal:  # the type of the listed values; which ones: validate()
        return _coerce(value, type(typing.get_args(tp)[0]), key)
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
    hints = _hints(cls)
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
    if base is not None:
        return dataclasses.replace(base, **kwargs)
    return cls(**kwargs)


THESIS_PROFILE: dict[str, dict[str, Any]] = {
    # ch. 6.3: the DW in the static frame (every obstacle frozen where it was last seen), no
    # COLREGS bias, brake when nothing is admissible; table D.1's "experiments" column
    # (ch. 7.3-7.6 ran in the MC-lab).  The edge candidates stay: without them the candidate
    # grid caps the speed below the 0.8 v_d the thesis' DW aims at (docs/thesis-comparison.md)
    "dw": {"alpha": 0.09, "beta2": 80.0 / 7.5, "gamma": 50.0, "c_i": 0.46,
           "w_v": 0.15, "w_t": 0.85, "preset": "experiments",
           "predict_moving": False, "colregs": False, "evade": False,
           # ch. 6.6.3: "the blind spots is not compensated for in any way"
           "blind_speed_factor": 1.0},
    # ch. 6.7: cross-track, along-track and lookahead-time triggers only
    "replan": {"blocked_path": False},
    # ch. 6.2.1: the circle of acceptance alone; v_d all the way into the goal circle
    "los": {"switch_on_pass": False, "min_speed_fraction": 1.0},
    # issue 18's "blocked" mode is ours
    "mission": {"no_progress_s": 0.0},
    # ch. 8: "the computational time of the node as a whole was found to be approximately
    # 0.5-0.6 seconds": one guidance iteration per 0.56 s (28 control ticks), its command
    # reaching the controller one iteration late
    "loop": {"guidance_period_s": 0.56, "guidance_latency_s": 0.56,
             "guidance_on_map_change": False},
    # 7.5.2: the thrust is unreliable when it changes direction (a guessed 0.3 s reversal)
    "vessel": {"thruster_reversal_s": 0.3},
    # ch. 6.5.2: the deviation checks of eq. 6.35-6.36 alone
    "fusion": {"residual_limit_m": 0.0},
    # ch. 6.6.2, the known-map update from the redeployed SLAM map: every iteration of the
    # node, every cell the SLAM touched (table 6.1's thresholds), a node "updated if it is
    # not already marked as explored", nothing known about moving obstacles. Both guards
    # (offset_guard_m, source_guard) are on in both profiles.
    "slam": {"known_map_update_s": 0.56, "known_map_explored_logodds": 0.0,
             "known_map_write_once": True, "known_map_track_margin_m": 0.0},
}
"""The thesis profile: every key where our default departs from the thesis' system in a way
that changes chapter 7's behaviour (docs/thesis-comparison.md lists each with its section)."""


def _profile_table(name: str) -> dict[str, dict[str, Any]]:
    if name == "thesis":
        return THESIS_PROFILE
    if name == "default":  # the same keys at our defaults, so switching back undoes thesis
        d = Config()
        return {sec: {k: getattr(getattr(d, sec), k) for k in keys}
                for sec, keys in THESIS_PROFILE.items()}
    raise ConfigError(f"profile.name: must be 'default' or 'thesis', got {name!r}")


PROFILES = ("default", "thesis")
"""The profiles (``--profile``): ``default`` is ours, ``thesis`` the thesis' own system."""


def apply_profile(name: Any, base: Config | None = None) -> Config:
    """``base`` (default: :class:`Config` defaults) with profile ``name``'s keys set.

    Every key a profile touches is set by both profiles, so applying ``default`` over a
    thesis configuration gives back our defaults for them (and nothing else changes)."""
    if not isinstance(name, str):
        raise ConfigError(f"profile.name: expected str, got {type(name).__name__}")
    base = base or Config()
    cfg = build_dataclass(Config, _profile_table(name), "", base)
    return dataclasses.replace(cfg, profile=ProfileConfig(name))


def config_from_dict(data: Mapping[str, Any], base: Config | None = None) -> Config:
    """Config from a nested mapping (the parsed TOML); ``base`` supplies defaults.

    ``[dw] preset = NAME`` first loads that column of table D.1, then applies the other
    ``[dw]`` keys on top of it.
    """
    base = base or Config()
    prof = data.get("profile") if isinstance(data, Mapping) else None
    if isinstance(prof, Mapping) and "name" in prof:
        base = apply_profile(prof["name"], base)
    dw = data.get("dw") if isinstance(data, Mapping) else None
    if isinstance(dw, Mapping) and "preset" in dw:
        name = dw["preset"]
        if not isinstance(name, str):
            raise ConfigError(f"dw.preset: expected str, got {type(name).__name__}")
        base = dataclasses.replace(base, dw=dw_preset(name, base.dw))
    return build_dataclass(Config, data, "", base)


MAX_TOML_DEPTH = 16
"""Deepest nesting of tables and arrays a configuration, scenario, suite or sweep file may
have (the deepest real one, a scenario's ``[[obstacles]]`` velocity changes, has 6)."""
MAX_TOML_CHARS = 4 * 1024 * 1024
"""Longest file parse_toml reads: the largest scenario the bounds allow (256 polygons of 256
points) is about 2 MB; tomllib needs seconds for every few MB."""


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """``tomllib.loads`` for every file the program reads: a syntax error, or nesting deeper
    than :data:`MAX_TOML_DEPTH` (tomllib recurses, so 100 000 ``[`` would crash it, and deep
    tables would crash what walks them), is a one-line :class:`ConfigError`
    ``"<where>: not valid TOML: ..."``."""
    if len(text) > MAX_TOML_CHARS:
        raise ConfigError(f"{where}: too large ({len(text) / 2**20:.1f} MiB; at most "
                          f"{MAX_TOML_CHARS / 2**20:g} MiB)")
    too_deep = ConfigError(f"{where}: not valid TOML: nested deeper than {MAX_TOML_DEPTH} "
                           "tables or arrays")
    # Before tomllib: it recurses into nested arrays and inline tables, and a key of 100 000
    # dotted parts takes it minutes and gigabytes.  Strings and comments are skipped.
    depth = dots = 0
    for m in _TOML_TOKEN.finditer(text):
        t = m.group()
        if t in "[{":
            depth += 1
        elif t in "]}":
            depth -= 1
        elif t == ".":
            dots += 1
        elif t in "=,\n":
            dots = 0
        if depth > MAX_TOML_DEPTH or dots >= MAX_TOML_DEPTH:
            raise too_deep
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML: {e}") from None
    except RecursionError:  # pragma: no cover - the scan above refuses it first
        raise too_deep from None
    return data


_TOML_TOKEN = re.compile(
    r'"""(?:[^\\]|\\.)*?"""'    # multi-line basic string
    r"|'''.*?'''"                # multi-line literal string
    r'|"(?:[^"\\\n]|\\.)*"'    # basic string
    r"|'[^'\n]*'"                # literal string
    r"|#[^\n]*"                  # comment
    r"|[][{}=,.\n]", re.S)
"""Tokens of :func:`parse_toml`'s nesting scan: strings and comments (skipped whole) and the
characters that open, close or separate tables, arrays and dotted keys."""


def load_config(path: str | Path, base: Config | None = None) -> Config:
    """Load a TOML configuration file. Raises :class:`ConfigError` with a one-line reason."""
    return config_from_dict(read_config_table(path), base)


def read_config_table(path: str | Path) -> dict[str, Any]:
    """The parsed TOML of a configuration file (not yet checked against :class:`Config`).
    Raises :class:`ConfigError` with a one-line reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {p}: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"cannot read config file {p}: not UTF-8 ({e.reason})") from None
    return parse_toml(text, str(p))


# --------------------------------------------------------------------------------------
# Navigation: nonlinear passive observer and position fusion (ch. 6.4.3, 6.5)
# Appended after the loader on purpose: ``Config`` refers to these through lambdas and
# string annotations, which resolve when a Config is built.  See docs/navigation.md.
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObserverConfig(_Validated):
    """Nonlinear passive observer without wave filter (Fossen 2011 ch. 11.4; ch. 6.4.3)::

        η̂̇ = R(ψ̂) ν̂ + K2 ỹ
        b̂̇ = -T⁻¹ b̂ + K3 ỹ
        M ν̂̇ = -D ν̂ - Dnl(ν̂) ν̂ - C(ν̂) ν̂ + Rᵀ(ψ̂) b̂ + τ + Rᵀ(ψ̂) K4 ỹ,   ỹ = y - η̂

    Orders are (x, y, ψ).  The model matrices come from :class:`VesselConfig`.
    """

    k2_per_s: tuple[float, float, float] = bounded((1.0, 1.0, 2.4), 0.0, 100.0)
    """K2, position-injection gain (eq. 6.27 prints "diag(x, y, z)") [1/s].  Chosen so
    the η/ν error pair has ζ = 1/√2: K2_i = sqrt(2 K4_i/M_i - (D_i/M_i)²)."""
    k3_n_per_m_s: tuple[float, float, float] = bounded((0.2, 0.2, 0.15), 0.0, 10000.0)
    """K3, bias-injection gain (eq. 6.28) [N/(m s), N/(m s), N m/(rad s)]."""
    k4_n_per_m: tuple[float, float, float] = bounded((5.0, 5.0, 0.5), 0.0, 10000.0)
    """K4, velocity-injection gain (eq. 6.29) [N/m, N/m, N m/rad]."""
    bias_time_constant_s: tuple[float, float, float] = bounded((10.0, 10.0, 10.0), 0.0, 10000.0,
                                                               excl="lo")
    """T, bias time constants (eq. 6.26 prints T = diag(0.1, 0.1, 0.1), read as
    T⁻¹ = 0.1 1/s; see docs/navigation.md) [s]."""
    max_step_s: float = bounded(0.02, 0.0, 0.1, excl="lo")
    """Longest RK4 step; a longer ``update`` interval is split into sub-steps [s]."""
    pos_sigma0_m: float = bounded(0.005, 0.0, 10.0)
    """Position standard deviation while measurements arrive [m]."""
    pos_sigma_growth_mps: float = bounded(0.02, 0.0, 10.0)
    """Growth of the position std per second without a measurement:
    σ_pos = pos_sigma0_m + pos_sigma_growth_mps · age [m/s]."""
    dead_reckoning_after_s: float = bounded(0.2, 0.0, 60.0)
    """The state reports ``dead_reckoning`` once no measurement came for this long [s]."""
    reject_repeated: bool = True
    """ObserverEstimator: a pose exactly equal to the previous one is a zero-order hold
    (Qualisys freeze, ch. 6.5.2) and is not injected."""


@dataclass(frozen=True)
class FusionConfig(_Validated):
    """Position fusion of converted mocap and converted SLAM (ch. 6.5, eq. 6.32-6.36).

    Windows count fusion updates (10 Hz by default, ch. 6.5.3).
    """

    rate_hz: float = bounded(10.0, 0.1, 200.0)
    """Rate the stack calls the fusion at (ch. 6.5.3); the fusion itself counts samples."""
    sources: tuple[str, ...] = bounded(("mocap", "slam"), length=(1, 8))
    """Source names, most trusted first; the first is the reference of eq. 6.35."""
    window_samples: int = bounded(10, 1, 1000)
    """Length of the residual (eq. 6.34) and deviation (eq. 6.35) windows."""
    frozen_samples: int = bounded(5, 2, 1000)
    """A source whose last this-many poses are exactly equal is frozen (ch. 6.5.2)."""
    recover_samples: int = bounded(10, 1, 1000)
    """A switched-out source comes back after this many consecutive healthy updates."""
    mean_deviation_limit_m: float = bounded(0.15, 0.0, 100.0)
    """Δη̄_max of eq. 6.36 for x and y [m]."""
    mean_deviation_limit_rad: float = bounded(0.15, 0.0, math.pi)
    """Δη̄_max of eq. 6.36 for ψ [rad]."""
    instant_deviation_limit_m: float = bounded(0.30, 0.0, 100.0)
    """Limit on the instantaneous |η_q - η_H| in x and y, "a bit higher" than the mean limit
    (ch. 6.5.2) [m]."""
    instant_deviation_limit_rad: float = bounded(0.30, 0.0, math.pi)
    """Instantaneous heading deviation limit [rad]."""
    residual_limit_m: float = bounded(0.25, 0.0, 100.0)
    """Past the thesis: a source whose own observer residual exceeds this in x or y is out
    (0 disables) [m]."""
    sigma_floor_m: float = bounded(1e-4, 0.0, 10.0, excl="lo")
    """Lower bound of a source's position std, so a zero residual gives no infinite weight."""
    sigma_floor_rad: float = bounded(1e-4, 0.0, math.pi, excl="lo")
    """Lower bound of a source's heading std [rad]."""
    prior_sigma_m: tuple[float, ...] = bounded((0.001, 0.02), 0.0, 100.0, excl="lo", length=(1, 8))
    """Position std of each source (order of ``sources``) until residuals arrive [m]."""
    prior_sigma_rad: tuple[float, ...] = bounded((0.002, 0.02), 0.0, math.pi, excl="lo",
                                                 length=(1, 8))
    """Heading std of each source until residuals arrive [rad]."""
    residual_is_variance: bool = False
    """True: use the mean absolute residual itself as the variance (the thesis' literal
    reading of eq. 6.34); False: σ = sqrt(π/2)·mean|r| (Gaussian mean absolute deviation)."""


@dataclass(frozen=True)
class NavigationConfig(_Validated):
    """The navigation chain in the loop (console.gnc.navigation; docs/navigation.md §5):
    one observer per position source, fusion at ``fusion.rate_hz``, the main observer at the
    control rate, dead reckoning and the failsafe stop when every source is gone."""

    estimator: Literal["observer", "finite_difference"] = "observer"
    """"observer": the Navigator (observers + fusion); "finite_difference": the interim
    low-passed finite difference of the motion-capture pose (no fusion, no failsafe)."""
    dead_reckoning_s: float = bounded(3.0, 0.0, 600.0, excl="lo")
    """Longest dead reckoning on the main observer after the last fused fix; then the
    estimate turns invalid and the stack stops the motors (failsafe stop) [s]."""
    max_sigma_m: float = bounded(0.10, 0.0, 100.0, excl="lo")
    """The estimate also turns invalid once its position std (fused σ at the last fix +
    observer.pos_sigma_growth_mps · age) exceeds this [m]."""
    slow_speed_fraction: float = bounded(0.3, 0.0, 1.0, excl="lo")
    """While dead reckoning the guidance speed falls linearly from 100 % to this fraction at
    ``dead_reckoning_s``."""
    source_timeout_s: float = bounded(0.5, 0.0, 60.0, excl="lo")
    """A source with no sample for this long is handed to the fusion as missing [s]."""
    source_reinit_s: float = bounded(1.0, 0.0, 600.0, excl="lo")
    """A source's own observer that got no measurement for this long restarts at the next
    one (with the main observer's velocity), so its residual does not carry the drift of
    the gap into the fusion's variance window [s]."""
    reinit_jump_m: float = bounded(0.5, 0.0, 100.0, excl="lo")
    """When the fix returns after dead reckoning farther than this from the estimate, the
    main observer restarts at the fix instead of being pulled over [m]."""
    slam: Literal["backend", "hector", "graph", "off"] = "backend"
    """The SLAM position source: "backend" (the backend's own: the simulator's simulated SLAM
    pose, none on hardware), "hector" (console.gnc.slam on the LIDAR scans, in the loop; see
    ``[slam]`` and docs/slam.md), "graph" (the same front end with the pose graph and loop
    closure of console.gnc.slam_graph; in the console its optimisation runs on a worker
    thread, ``[slam] graph_*``) or "off"."""
    scan_timeout_s: float = bounded(1.5, 0.0, 60.0, excl="lo")
    """Once a LIDAR has delivered scans, none for this long is a device fault: failsafe stop
    (the DW cannot see obstacles), resumed when scans return [s]."""
    model_thruster_lag: bool = True
    """Feed the observers the commanded force through the first-order thruster lag of
    ``vessel.thruster_time_constant_s`` (the force the thrusters produce), not the command."""


# --------------------------------------------------------------------------------------
# Obstacle tracking from the laser scan (issue 8; console.gnc.tracking, docs/tracking.md)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrackingConfig(_Validated):
    """Multi-target tracking of obstacles from the laser scan alone: static-map filtering,
    clustering, a constant-velocity Kalman filter per track, χ² gating and global
    nearest-neighbour association, N-of-K confirmation and M-miss deletion."""

    static_tolerance_m: float = bounded(0.15, 0.0, 10.0)
    """A scan point whose grid cell lies within this distance (cell centre to cell centre)
    of an occupied cell of the a-priori map belongs to the map, not to an obstacle [m]."""
    min_range_m: float = bounded(0.3, 0.0, 50.0)
    """Points nearer than this to the sensor are the own hull or spray and are ignored (the
    hull radius is 0.274 m, DESIGN §3) [m]."""
    cluster_distance_m: float = bounded(0.15, 0.0, 10.0, excl="lo")
    """Two points belong to the same cluster when closer than this, or than the adaptive
    distance below if that is larger [m]."""
    cluster_beam_factor: float = bounded(2.5, 0.0, 100.0)
    """Adaptive linking distance = factor · range · beam_spacing_rad, so that an object far
    away, whose points lie one beam spacing apart, stays one cluster even when a beam drops."""
    beam_spacing_rad: float = bounded(0.017453292519943295, 0.0, math.pi, excl="lo")
    """Angle between neighbouring beams (360 beams: 2π/360) [rad]."""
    min_points: int = bounded(2, 1, 4096)
    """Clusters with fewer points are dropped (single-beam spray)."""
    max_cluster_radius_m: float = bounded(1.5, 0.0, 50.0, excl="lo")
    """Clusters larger than this (unmapped walls, the basin's edge) are not tracked [m]."""
    min_radius_m: float = bounded(0.05, 0.0, 10.0, excl="lo")
    """Lower bound of a cluster's (and so a track's) radius estimate [m]."""
    center_push_fraction: float = bounded(1.0, 0.0, 10.0)
    """The LIDAR sees only the near side: where the rectangle fitted to a cluster is thinner
    than it is long, this fraction of the missing depth is filled in behind it, away from
    the sensor, as if the obstacle were square (1.0 is exact for squares seen face- or
    corner-on; docs/tracking.md)."""
    accel_psd: float = bounded(0.01, 0.0, 100.0)
    """q, power spectral density of the white-noise acceleration of the constant-velocity
    model: Q = q [[dt³/3, dt²/2], [dt²/2, dt]] per axis [m²/s³]."""
    measurement_std_m: float = bounded(0.06, 0.0, 10.0, excl="lo")
    """Standard deviation of a cluster centre measurement, per axis [m] (covers the
    aspect-dependent bias of the centre estimate, not only the 5-10 mm range noise)."""
    init_speed_std_mps: float = bounded(0.4, 0.0, 100.0, excl="lo")
    """Standard deviation of each velocity component of a new track (obstacles move up to
    about the vessel's speed, 0.3-0.5 m/s) [m/s]."""
    max_speed_mps: float = bounded(1.5, 0.0, 100.0, excl="lo")
    """Tracks whose estimated speed exceeds this are dropped as mis-associations [m/s]."""
    gate_probability: float = bounded(0.99, 0.0, 1.0, excl="both")
    """Gate: a cluster may update a track when its squared Mahalanobis distance is below the
    χ²(2 dof) quantile of this probability (0.99 → 9.21)."""
    confirm_hits: int = bounded(3, 1, 32)
    """N: a tentative track is confirmed after N hits in the last K scans."""
    confirm_window: int = bounded(5, 1, 32)
    """K of the N-of-K confirmation rule (scans)."""
    max_misses: int = bounded(10, 1, 1000)
    """M: a confirmed track is deleted after M consecutive scans without a cluster."""
    tentative_max_misses: int = bounded(2, 1, 1000)
    """A tentative track is deleted after this many consecutive misses."""
    occluded_miss_weight: float = bounded(0.25, 0.0, 1.0, excl="lo")
    """A miss of a confirmed track whose angular width is at least half covered by returns
    nearer than its near side (hidden behind another obstacle or the map) counts this much
    towards ``max_misses`` (1.0: occlusion makes no difference)."""
    occluded_noise_factor: float = bounded(4.0, 0.0, 100.0, excl="lo")
    """A cluster with a nearer return just beside either end of its angular span is partly
    hidden and its centre biased: its measurement std is multiplied by this (also for the
    pieces of a split cluster)."""
    split_margin_m: float = bounded(0.1, 0.0, 10.0)
    """A cluster with points within (radius + this) of the predicted centres of two or more
    confirmed tracks is two obstacles seen as one: it is split between them [m]."""
    birth_exclusion_m: float = bounded(0.15, 0.0, 10.0)
    """An unassociated cluster within (track radius + this) of a track's predicted centre
    starts no new track (it is a fragment of that obstacle) [m]."""
    max_tracks: int = bounded(64, 1, 256)
    """At most this many tracks at once; further clusters start none."""


# --------------------------------------------------------------------------------------
# Hector-style scan-matching SLAM (ch. 3.3.1, eq. 3.10-3.20; DESIGN §4; docs/slam.md)
# Appended after the loader like the navigation tables: ``Config`` refers to it through a
# lambda and a string annotation.
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SlamConfig(_Validated):
    """Multi-resolution log-odds grid + Gauss-Newton scan matching (console.gnc.slam).

    Defaults suit a LIDAR stream at 2-10 Hz (the RPLIDAR of ch. 4.1.2, or any laser whose
    scans come at most a few decimetres apart).  The off-line runner (``usv-console slam``)
    starts from the "sparse log" overrides of ``console.apps.slam_offline.LOG_DEFAULTS`` because
    the corrected CARMEN logs keep one scan per ~0.7 m / ~20° of motion.
    """

    redeploy: bool = True
    """In the loop (``navigation.slam = "hector"``): start on the a-priori map when the
    scenario has one (thesis 5.1.4, 6.6.2: the map of an earlier SLAM run), at the first
    fused pose; False: start on an empty map there."""
    known_map_update_s: float = bounded(5.0, 0.0, 3600.0)
    """In the loop: every this long, unknown cells of the known (a-priori) map take the
    redeployed SLAM map's value — only while both guards of ch. 6.6.2 hold: the SLAM–mocap
    offset stays within ``offset_guard_m`` of its first value and neither fusion source is
    switched out. 0 = never [s]."""
    offset_guard_m: float = bounded(0.15, 0.0, 100.0)
    """Guard 1 of the known-map update: largest drift of the SLAM–mocap offset [m]; 0 = the
    guard is off."""
    source_guard: bool = True
    """Guard 2 of the known-map update (ch. 6.6.2): no update while the fusion has switched
    out either position source (motion capture or SLAM)."""
    known_map_explored_logodds: float = bounded(2.0, 0.0, 100.0)
    """A SLAM cell counts for the known-map update when its |log-odds| exceeds this (2 ≈
    p 0.88 / 0.12: a few consistent scans); 0 = any cell a beam touched (the thesis' table
    6.1: the ROS value > 50 occupied, 0..50 free)."""
    known_map_write_once: bool = False
    """True (thesis 6.6.2: a node is "updated if it is not already marked as explored"):
    a once-unknown cell the update filled keeps that value for good. False: it keeps
    following the SLAM map, so an obstacle that moved on is cleared again."""
    known_map_track_margin_m: float = bounded(0.3, 0.0, 10.0)
    """No SLAM opinion is taken within a confirmed obstacle track's radius + this (the
    tracker follows it: it is not part of the static map) [m]; 0 = off (the thesis had no
    tracking, ch. 6.6.2)."""
    degenerate_sigma_m: float = bounded(0.05, 0.0, 100.0)
    """With an outside guess (``navigation_guess``): along a position direction whose σ from
    the match's covariance exceeds this, the guess's value is kept (solution remapping) [m];
    0 = never."""
    navigation_guess: bool = True
    """In the loop: start each match from the navigation's pose estimate at the scan (the
    role odometry plays), not from the SLAM's own constant-velocity guess. Where the scan cannot fix a direction — the basin's middle,
    its end walls beyond the LIDAR's 6 m — the SLAM then follows the vessel instead of
    sticking where it was (docs/slam.md)."""
    guess_motion: Literal["own", "fused"] = "own"
    """With ``navigation_guess``: "own" = the SLAM's own last pose moved by what its own
    source observer (SLAM poses and the thrust model, no motion capture) predicts — the
    SLAM stays independent of motion capture (issue 19 item 5) — when it runs on a known
    map (redeployed); a SLAM mapping from an empty map (the survey) keeps the fused seed.
    "fused" = the fused estimate at the scan (until session 10: along an unobservable
    direction the SLAM then copies motion capture, and eq. 6.35-6.36 compare it with
    itself)."""
    graph_submap_scans: int = bounded(30, 2, 10000)
    """``navigation.slam = "graph"``: scans per submap (the off-line runner's 10 suit a sparse
    log; at 10 Hz and 0.2 m/s, 30 scans are 3 s and ~0.6 m of track)."""
    graph_loop_every: int = bounded(5, 1, 10000)
    """``navigation.slam = "graph"``: search for a loop closure every this many scans."""
    graph_loop_search_m: float = bounded(0.3, 0.0, 10.0, excl="lo")
    """``navigation.slam = "graph"``: half-width of the loop-closure search window, at most
    (the off-line logs' 1-3 m suit scan-only odometry; in the loop the navigation's guess
    keeps the drift small, and a wider window finds wrong places along a wall) [m]."""
    graph_odom_sigma_m: float = bounded(0.005, 0.0, 10.0, excl="lo")
    """``navigation.slam = "graph"``: σ of one scan-to-scan edge at standstill, x and y [m]
    (plus 10 % of the step; ψ: a fifth of this in rad + 5 % of the turn). The off-line
    logs' 0.05 m suit one scan per 0.7 m; per 10 Hz scan it would let a chain of 100 scans
    bend by 0.5 m under the first loop edge."""
    graph_loop_min_age_scans: int = bounded(300, 1, 100000)
    """``navigation.slam = "graph"``: submaps younger than this many scans are no loop
    candidates (30 s at 10 Hz: the track must have left and come back)."""
    graph_loop_min_constraint: float = bounded(0.1, 0.0, 1.0)
    """``navigation.slam = "graph"``: search for a loop closure only from a scan whose
    surfaces pin down both directions (console.gnc.slam_graph.constraint_ratio at least
    this; 0 = always). Along a basin's side wall every place matches, and such closures
    slid the map by up to 2.4 m (docs/survey.md, "Wrong closures along a wall")."""
    resolution_m: float = bounded(0.05, 0.01, 1.0)
    """Cell edge of the finest level [m] (hector_mapping map_resolution)."""
    levels: int = bounded(3, 1, 6)
    """Number of map levels; level k has cells 2^k times the finest (map_multi_res_levels)."""
    size_m: float = bounded(80.0, 0.0, 200.0, excl="lo")
    """Edge of the square map [m]; rounded up to whole coarsest cells.  A prior map decides
    the grid's alignment but not its size: parts of a prior outside it are dropped."""
    map_start: tuple[float, float] = bounded((0.5, 0.5), 0.0, 1.0)
    """Where the initial pose sits in the map, as fractions of its edge (map_start_x/y)."""
    range_min_m: float = bounded(0.15, 0.0, 100.0, excl="hi")
    """Returns nearer than this are ignored [m] (laser_min_dist; RPLIDAR minimum)."""
    range_max_m: float = bounded(30.0, 0.0, 100.0, excl="lo")
    """Returns at or beyond this count as no return [m] (laser_max_dist)."""
    no_return_clear_m: float = bounded(0.0, 0.0, 100.0)
    """A beam with no return clears free space up to this range; 0 = it changes nothing
    (no return may be open water, glass or a dropout, so by default it is not evidence)."""
    p_hit: float = bounded(0.9, 0.5, 1.0, excl="both")
    """Occupancy probability of one hit, the log-odds increment of an endpoint
    (update_factor_occupied)."""
    p_miss: float = bounded(0.4, 0.0, 0.5, excl="both")
    """Occupancy probability of one pass-through, the log-odds decrement of a cell a beam
    crosses (update_factor_free)."""
    logodds_max: float = bounded(12.0, 0.0, 100.0, excl="lo")
    """Log-odds are clamped to ±this, so a cell can change its mind after a while."""
    prior_logodds: float = bounded(3.0, 0.0, 100.0)
    """Magnitude of the log-odds a prior map's occupied (+) and free (−) cells start at
    (|l| = 3 ≈ p 0.95); unknown prior cells start at 0."""
    map_update_distance_m: float = bounded(0.05, 0.0, 100.0)
    """Map update only once the pose moved this far since the last update [m]
    (map_update_distance_thresh; hector's default is 0.4 — at the vessel's 0.2 m/s an update
    every 0.05 m averages the young map's rasterisation error away, docs/slam.md); the
    first scan always updates."""
    map_update_angle_rad: float = bounded(0.05, 0.0, 2 * math.pi)
    """... or turned this much [rad] (map_update_angle_thresh)."""
    iterations_coarse: int = bounded(3, 1, 100)
    """Gauss-Newton iterations on every level but the finest (eq. 3.18)."""
    iterations_fine: int = bounded(5, 1, 100)
    """Gauss-Newton iterations on the finest level."""
    max_step_rad: float = bounded(0.2, 0.0, math.pi, excl="lo")
    """Largest heading change of one Gauss-Newton step [rad] (as hector's 0.2 clamp)."""
    max_step_cells: float = bounded(2.0, 0.0, 100.0, excl="lo")
    """Largest translation of one Gauss-Newton step, in cells of the level being matched;
    bounds the step along a degenerate direction (a long featureless wall)."""
    constant_velocity: bool = True
    """Initial guess of a match = last pose + the motion between the last two poses
    (scaled by the time stamps when given); False: the last pose."""
    search_mode: Literal["never", "auto", "always"] = "auto"
    """Correlative pre-search on the coarsest level before Gauss-Newton: "never" (pure
    Hector), "auto" (only when the plain match scores below ``search_score_min``) or
    "always" (every scan; for sparse logs)."""
    search_radius_m: float = bounded(0.5, 0.0, 10.0)
    """Half edge of the square of translations the pre-search tries [m]."""
    search_angle_rad: float = bounded(0.35, 0.0, math.pi)
    """Half width of the heading window the pre-search tries [rad]."""
    search_widen_max: float = bounded(3.0, 1.0, 10.0)
    """After k consecutive rejected scans the pre-search runs (whatever search_mode says)
    over (1 + k) times the window, at most this many times."""
    search_candidates: int = bounded(3, 1, 100)
    """Best distinct pre-search poses refined by Gauss-Newton; the best refined score wins."""
    motion_prior_per_m: float = bounded(0.05, 0.0, 100.0)
    """Pre-search ranking: a candidate's score (mean map probability, 0..1) is lowered by this
    per metre it lies from the predicted pose, so that where the scan alone cannot tell
    (a featureless corridor: shifting the scan back along it puts more endpoints on mapped
    wall) the prediction decides.  A MAP estimate with a Laplace prior on the motion."""
    motion_prior_per_rad: float = bounded(0.05, 0.0, 100.0)
    """... and by this per radian of heading off the prediction."""
    rank_contradiction_slack: float = bounded(0.03, 0.0, 1.0)
    """Refined candidates are ranked first by the fraction of the scan contradicting the map
    (beams through occupied cells, endpoints in free space); those within this of the least
    go on, and of them the best score minus motion prior wins (docs/slam.md)."""
    rank_level: int = bounded(0, 0, 5)
    """Map level on which candidates are ranked by beam consistency (docs/slam.md)."""
    rank_occupied_prob: float = bounded(0.8, 0.5, 1.0, excl="both")
    """A beam crossing a cell above this occupancy probability is inconsistent ..."""
    rank_free_prob: float = bounded(0.35, 0.0, 0.5, excl="both")
    """An endpoint whose 3 × 3 cells are all below this occupancy probability lies in
    confidently free space (two misses and more) and contradicts the map."""
    rank_tolerance_m: float = bounded(0.3, 0.0, 10.0)
    """... unless the cell lies within this distance (Chebyshev, in cells of the level)
    of the endpoint's cell (grazing beams, a slightly misplaced endpoint) [m]."""
    search_score_min: float = bounded(0.55, 0.0, 1.0)
    """"auto": a plain match whose score (mean map probability at the endpoints) is below
    this triggers the pre-search."""
    min_points: int = bounded(20, 1, 100000)
    """Fewer valid returns than this: the scan is not matched (matched=False)."""
    max_jump_m: float = bounded(0.5, 0.0, 100.0)
    """Sanity guard: a match that moves farther than this from its initial guess is
    rejected (matched=False, previous pose kept) [m].  With a pre-search the guard is at
    least search_radius_m + one coarse cell."""
    max_jump_rad: float = bounded(0.5, 0.0, 2 * math.pi)
    """... or turns more than this [rad]; with a pre-search at least search_angle_rad + 0.05."""
    min_score: float = bounded(0.2, 0.0, 1.0)
    """Sanity guard: a match scoring below this is rejected (a diverged match puts its
    endpoints into free space, score → 0; unseen space scores 0.5)."""
    insert_score_min: float = bounded(0.0, 0.0, 1.0)
    """A matched scan scoring below this updates the pose but is not written into the map,
    so a doubtful match (people around the sensor, clutter) cannot corrupt it; 0 = every
    matched scan past the update thresholds is written."""
    covariance_floor_m: float = bounded(0.005, 0.0, 10.0, excl="lo")
    """Lower bound of the reported position std [m]; the heading floor is this / 1 m."""


# --------------------------------------------------------------------------------------
# COLREGS encounter classification (issue 8; console.gnc.colregs, docs/colregs.md)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ColregsConfig(_Validated):
    """Thresholds of the encounter classification (docs/colregs.md).

    Defaults are at the scale of the MC-lab basin (a 0.55 m vessel at 0.2 m/s, obstacles
    of about its size); a full-scale vessel needs larger distances and horizons.
    """

    horizon_s: float = bounded(30.0, 0.0, 3600.0, excl="lo")
    """Rule 7 (risk of collision): a target counts only when its TCPA is in (0, horizon_s]
    [s]."""
    dcpa_max_m: float = bounded(1.5, 0.0, 10000.0, excl="lo")
    """Rule 7 / rule 8(d) ("a safe distance"): a target counts only when its DCPA,
    centre to centre, is below this [m] (hull 0.274 m + an obstacle half-size of about
    0.3 m + about 0.9 m of passing distance)."""
    head_on_bearing_deg: float = bounded(15.0, 0.0, 180.0, excl="lo")
    """Rule 14(b): the target is "ahead or nearly ahead" when |relative bearing| <= this
    [deg]."""
    head_on_course_deg: float = bounded(20.0, 0.0, 180.0, excl="lo")
    """Rule 14(a): "reciprocal or nearly reciprocal courses" when the course difference is
    within this of 180° [deg]."""
    overtaking_half_sector_deg: float = bounded(67.5, 0.0, 90.0, excl="both")
    """Rule 13(b): "more than 22.5 degrees abaft her beam" = inside the stern sector of
    ±67.5° about the stern (135° in all) [deg]."""
    use_course: bool = True
    """Reference direction of the own vessel: its course over ground when it moves faster
    than ``own_min_speed_mps`` (the Saucer translates at a held heading), else its heading.
    False: always the heading."""
    own_min_speed_mps: float = bounded(0.05, 0.0, 10.0, excl="lo")
    """Below this the own vessel's course is undefined and its heading is used [m/s]."""
    target_min_speed_mps: float = bounded(0.03, 0.0, 10.0, excl="lo")
    """A slower target is not making way (rule 3(i)): it has no course or aspect and is left
    to the general avoidance of rule 8 (type "none") [m/s]."""
    course_change_deg: float = bounded(30.0, 0.0, 180.0, excl="lo")
    """Tracker (rule 17(a)(ii) / rule 8(b), "large enough to be readily apparent"): a kept
    encounter is re-classified when the target's course differs from its course at the
    onset by more than this [deg]."""
    pass_margin_s: float = bounded(1.0, 0.0, 600.0)
    """Tracker (rule 8(d), "finally past and clear"): a kept encounter ends once the CPA is
    this far in the past (TCPA < −pass_margin_s, so the range opens) and the range has
    opened by ``open_margin_m`` [s].  A target released so may start a new encounter only
    with TCPA > pass_margin_s."""
    open_margin_m: float = bounded(0.3, 0.0, 1000.0)
    """Tracker (rule 8(d)): ... the range must also have grown by this much since the
    closest approach of the encounter, so that two vessels drawing slowly apart abeam
    (TCPA hovering about 0) do not drop and re-enter the encounter [m]."""
    release_horizon_s: float | None = bounded(None, 0.0, 5400.0, excl="lo")
    """Tracker: a kept encounter also ends when its TCPA grows beyond this (the target
    slowed or turned away; no risk of collision within sight any more) [s]; None =
    1.5 · ``horizon_s``."""
    forget_s: float = bounded(2.0, 0.0, 600.0, excl="lo")
    """Tracker: the state of a target not seen for this long is dropped [s]."""
    stand_on_act_tcpa_s: float = bounded(12.0, 0.0, 3600.0)
    """Planner, rule 17(a)(ii)/(b): the stand-on (or overtaken) vessel keeps course and
    speed until the closest approach is this near in time *and* closer than
    ``stand_on_unsafe_m`` beyond hull + target + margin; then the target has "clearly failed
    to act" and the vessel may manoeuvre like for any obstacle [s]."""
    stand_on_unsafe_m: float = bounded(0.2, 0.0, 1000.0)
    """Planner, rule 17(b): the predicted passing distance (beyond hull + target radius +
    ``dw.moving_margin_m``) under which the stand-on vessel acts [m]."""

    @property
    def release_after_s(self) -> float:
        """The TCPA beyond which a kept encounter ends (``release_horizon_s`` resolved)."""
        r = self.release_horizon_s
        return 1.5 * self.horizon_s if r is None else float(r)


# --------------------------------------------------------------------------------------
# The planner-independent safety layer (issue 10; console.runtime.safety, docs/reliability.md)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SafetyConfig(_Validated):
    """The last line of defence between the controller and the thrusters
    (``console.runtime.safety.SafetyMonitor`` in the loop, ``LoopWatchdog`` beside it).

    The collision monitor follows Nav2's ``collision_monitor`` "approach" model with a stop
    and a slowdown action: the hull is swept along the current velocity and the acceleration
    the command asks for, over ``horizon_s``, and checked against the newest scan's points. The zones are set so that they only act when
    the planner is about to hit something (the thesis scenarios keep >= 0.18 m of clearance
    and never enter them)."""

    enabled: bool = True
    """False: commands pass unchanged (no checks, no collision monitor, no watchdog)."""
    thrust_margin_n: float = bounded(0.01, 0.0, 10.0)
    """A command with any |f_i| > ``vessel.thrust_max_n`` + this (or not finite, or not three
    numbers) is refused: zero thrust and a latched stop [N]."""
    collision_monitor: bool = True
    """Run the collision monitor on the laser scan."""
    zone_monitor: bool = True
    """Halt (a latched stop, braking) when the hull swept over ``horizon_s`` would enter a
    keep-out zone (console/gnc/zones.py, docs/zones.md)."""
    horizon_s: float = bounded(1.0, 0.0, 10.0, excl="lo")
    """How far ahead the hull is swept (current velocity + the commanded acceleration) [s]."""
    stop_clearance_m: float = bounded(0.05, 0.0, 5.0)
    """Stop zone: a scan point the sweep brings nearer than this to the hull (beyond the
    hull radius) stops the vessel and latches [m]."""
    slow_clearance_m: float = bounded(0.10, 0.0, 5.0)
    """Slow zone: nearer than this the speed along the motion is limited to
    ``slow_speed_mps`` (the steering part of the command is kept); >= stop_clearance_m [m]."""
    slow_speed_mps: float = bounded(0.1, 0.0, 5.0)
    """Speed limit in the slow zone [m/s]."""
    stop_action: Literal["brake", "zero"] = "brake"
    """In the stop zone: "brake" (a force against the velocity, ``brake_time_s``, until the
    vessel is slower than ``still_mps``; the heading moment stays the controller's) or
    "zero" (zero thrust: the vessel drifts to a stop on its damping)."""
    brake_time_s: float = bounded(0.5, 0.0, 10.0, excl="lo")
    """Braking force = mass · speed / this (saturated by the allocation) [s]."""
    still_mps: float = bounded(0.02, 0.0, 1.0)
    """Slower than this the vessel counts as standing still: the collision monitor does not
    act (velocity noise next to a wall must not hold a stop) and braking ends [m/s]."""
    min_range_m: float = bounded(0.28, 0.0, 10.0)
    """Scan returns nearer than this to the sensor are the own hull or spray, ignored [m]."""
    scan_max_age_s: float = bounded(0.5, 0.0, 10.0, excl="lo")
    """Scan points older than this are not used (a LIDAR that stops is the stack's scan
    watchdog's business: ``navigation.scan_timeout_s``) [s]."""
    recovery: Literal["healthy", "operator"] = "healthy"
    """How a latched stop ends: "healthy" (after ``healthy_s`` without any reason to stop)
    or "operator" (only the operator's resume: ``POST /api/resume``, the GUI's resume)."""
    healthy_s: float = bounded(1.0, 0.0, 600.0, excl="lo")
    """The healthy interval of ``recovery = "healthy"`` [s]."""
    loop_deadline_s: float = bounded(0.5, 0.0, 60.0, excl="lo")
    """Console and hardware runtime: no completed loop tick for this long (the loop hangs,
    its clock froze) and the watchdog thread zeroes the thrusters and latches a stop [s]."""
    watchdog_check_s: float = bounded(0.02, 0.0, 10.0, excl="lo")
    """How often the watchdog thread looks at the loop's heartbeat [s]."""
    loop_min_rate: float = bounded(0.5, 0.0, 1.0, excl="hi")
    """The watchdog also trips when the loop limps: fewer ticks than this fraction of the
    control rate (× the simulator's speed, at most 1) over ``loop_rate_window_s`` of wall
    time, however young the heartbeat (0 = heartbeat only) [-]."""
    loop_rate_window_s: float = bounded(1.0, 0.0, 60.0, excl="lo")
    """The window of ``loop_min_rate`` [s]."""


# --------------------------------------------------------------------------------------
# Relational rules: the few checks that relate two or more fields (each field's own range
# is declared beside it with ``bounded``).  (table, field named in the error, ok, message)
# --------------------------------------------------------------------------------------
def _increasing(values: Any, strict: bool) -> bool:
    return all(b > a if strict else b >= a for a, b in zip(values, values[1:]))


def _valid_token(token: str) -> bool:
    t = token.strip()
    return not t or (len(t) >= 16 and not any(c.isspace() for c in t) and t.isprintable())


def _rk4_stable(c: Config) -> bool:
    return all(d / m * c.loop.sim_dt_s <= 1.0
               for d, m in zip(c.vessel.linear_damping, c.vessel.mass_kg))


DW_MAX_TRAJECTORY_STEPS = 1000
"""Longest DW trajectory prediction, (accel + const + extension phases) / step_s: at the
bounds of accel_steps and edge_candidates that is about 1.4 million predicted points a
guidance tick (docs/decisions.md, "Config bounds")."""

def _sectors_ok(sectors: Any) -> bool:
    return all((b - a) % 360.0 > 0.0 for a, b in sectors)


_RULES: tuple[tuple[type, str, typing.Callable[[Any], bool], str], ...] = (
    (LidarConfig, "range_min_m", lambda c: c.range_min_m < c.range_max_m,
     "must be < range_max_m ({c.range_max_m:g}), got {c.range_min_m:g}"),
    (LidarConfig, "blind_sectors_deg", lambda c: _sectors_ok(c.blind_sectors_deg),
     "every [from, to] must span more than 0 and less than 360 degrees, got "
     "{c.blind_sectors_deg}"),
    (DWConfig, "w_t", lambda c: math.isclose(c.w_v + c.w_t, 1.0, abs_tol=1e-6),
     "w_v + w_t must be 1 (eq. 6.15), got {c.w_v:g} + {c.w_t:g}"),
    (DWConfig, "beta2", lambda c: c.beta1 >= c.beta2,
     "beta1 must be >= beta2 (eq. 6.20), got beta1 = {c.beta1:g}, beta2 = {c.beta2:g}"),
    (DWConfig, "extension_s",
     lambda c: (c.accel_phase_s + c.const_phase_s + c.extension_s) / c.step_s
     <= DW_MAX_TRAJECTORY_STEPS,
     f"(accel_phase_s + const_phase_s + extension_s) / step_s must be <= "
     f"{DW_MAX_TRAJECTORY_STEPS} prediction steps, got "
     "({c.accel_phase_s:g} + {c.const_phase_s:g} + {c.extension_s:g}) / {c.step_s:g}"),
    (FusionConfig, "sources", lambda c: len(set(c.sources)) == len(c.sources),
     "need one or more distinct names, got {c.sources!r}"),
    (FusionConfig, "prior_sigma_m", lambda c: len(c.prior_sigma_m) == len(c.sources),
     "need one value per source, got {c.prior_sigma_m!r} for {c.sources!r}"),
    (FusionConfig, "prior_sigma_rad", lambda c: len(c.prior_sigma_rad) == len(c.sources),
     "need one value per source, got {c.prior_sigma_rad!r} for {c.sources!r}"),
    (TrackingConfig, "confirm_hits", lambda c: c.confirm_hits <= c.confirm_window,
     "need 1 <= confirm_hits <= confirm_window <= 32, got {c.confirm_hits} > {c.confirm_window}"),
    (SlamConfig, "range_min_m", lambda c: c.range_min_m < c.range_max_m,
     "must be in [0, range_max_m) = [0, {c.range_max_m:g}), got {c.range_min_m:g}"),
    (SlamConfig, "rank_level", lambda c: c.rank_level < c.levels,
     "must be < levels ({c.levels}), got {c.rank_level}"),
    (SlamConfig, "size_m", lambda c: c.size_m / c.resolution_m <= 4096,
     "size_m / resolution_m must be <= 4096 cells a side, got {c.size_m:g} / {c.resolution_m:g}"),
    (HardwareConfig, "thrust_table", lambda c: _increasing([f for f, _ in c.thrust_table], True),
     "needs >= 2 (N, µs) pairs with strictly increasing thrust"),
    (HardwareConfig, "thrust_table", lambda c: _increasing([u for _, u in c.thrust_table], False),
     "pulses must be non-decreasing"),
    (ServerConfig, "recordings", lambda c: bool(c.recordings.strip()), "must not be empty"),
    (ServerConfig, "host", lambda c: bool(c.host.strip()),
     "must not be empty (0.0.0.0 = every interface)"),
    (ServerConfig, "token", lambda c: _valid_token(c.token),
     "needs at least 16 characters and no spaces"),
    (ColregsConfig, "release_horizon_s",
     lambda c: c.release_horizon_s is None or c.release_horizon_s >= c.horizon_s,
     "must be >= horizon_s ({c.horizon_s:g}), got {c.release_horizon_s!r}"),
    (SafetyConfig, "slow_clearance_m", lambda c: c.slow_clearance_m >= c.stop_clearance_m,
     "must be >= stop_clearance_m ({c.stop_clearance_m:g}), got {c.slow_clearance_m:g}"),
    (SafetyConfig, "watchdog_check_s", lambda c: c.watchdog_check_s <= c.loop_deadline_s,
     "must be <= loop_deadline_s ({c.loop_deadline_s:g}), got {c.watchdog_check_s:g}"),
    (Config, "loop.sim_dt_s", _rk4_stable,
     "sim_dt_s * vessel.linear_damping / vessel.mass_kg must be <= 1 on every axis (a stable "
     "RK4 step), got sim_dt_s = {c.loop.sim_dt_s:g}"),
)


SECRET_FIELDS: tuple[tuple[str, str], ...] = tuple(
    (sec.name, f.name)
    for sec in dataclasses.fields(Config)
    for f in dataclasses.fields(sec.type if isinstance(sec.type, type) else
                                typing.get_type_hints(Config)[sec.name])
    if f.metadata.get("secret"))
"""(section, field) of every secret of :class:`Config` (``("server", "token")``)."""
