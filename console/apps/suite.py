"""Scenario suites: ``usv-console suite NAME|DIR`` (issue 8; docs/colregs.md).

A suite is a directory of scenario files, optionally with a ``suite.toml`` manifest that
lists them with the COLREGS encounter each moving obstacle is meant to create::

    name = "encounters"
    description = "..."
    [[scenario]]
    file = "head-on.toml"
    expected = ["head_on"]        # one per moving obstacle, in file order ("none" = no rule)
    small = true                  # part of the --small subset (CI)

Without a manifest every ``*.toml`` of the directory runs, with no expectation.  Each
scenario runs (once per seed) through :func:`console.apps.runner.run_scenario`, in a process
pool when ``jobs`` > 1; its trace (one row per guidance tick, simulated truth) is scored in
memory by :func:`score_trace` against the COLREGS rules of :mod:`console.gnc.colregs`.

The scoring reads nothing but the trace columns ``t, x, y, psi, vx, vy, obs{i}_x, obs{i}_y``
(and the run report for ``collided`` / ``min_clearance_m`` when given), so it can be checked
on hand-built traces independently of the planner.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from console.gnc.angles import ssa
from console.config import ConfigError, parse_toml
from console.gnc.colregs import ENCOUNTER_TYPES, ColregsConfig, Encounter, EncounterTracker

REPORT_VERSION = 1
TRACE_COLUMNS = ("t", "x", "y", "psi", "vx", "vy")
"""Trace columns the scoring needs, besides ``obs{i}_x``, ``obs{i}_y`` per moving obstacle."""


class SuiteError(ValueError):
    """A suite, its manifest or an option is malformed (one-line message)."""


# ====================================================================================
# Scoring
# ====================================================================================
@dataclass(frozen=True)
class ScoreConfig:
    """Thresholds of the compliance scoring (docs/colregs.md, "What complied means")."""

    colregs: ColregsConfig = field(default_factory=ColregsConfig)
    """The classification (onset, type, end of an encounter)."""
    deviation_m: float = 0.15
    """A manoeuvre: the own vessel leaves the straight line of its course at the onset by
    more than this to one side [m] (rules 14(a), 17(c): to starboard / not to port)."""
    keep_course_deg: float = 30.0
    """Overtaken (rule 17(a)(i), keep course): the own course stays within this of its course
    at the onset until the CPA [deg]."""
    clear_centre_m: float = 0.9
    """Overtaking (rule 13, keep out of the way): the CPA, centre to centre, must exceed this
    (hull 0.274 m + obstacle half-size ~0.3 m + ~0.3 m) [m]."""
    collision_centre_m: float = 0.55
    """Traces scored without a run report: a centre distance below this is a collision [m]."""
    stop_speed_fraction: float = 0.5
    """Stand-on: a speed below this fraction of the speed at the onset counts as slowing
    down / stopping (allowed by rule 17(b), reported)."""
    min_speed_mps: float = 0.03
    """The own course is measured only when the own vessel moves faster than this [m/s]."""
    act_tcpa_s: float = 12.0
    """Overtaken (rule 17(a)(ii), (b)): action by the stand-on vessel is due once the
    straight-line CPA with the target (from the truth velocities) is this near in time ...
    [s] (the planner's ``colregs.stand_on_act_tcpa_s``)."""
    act_dcpa_centre_m: float = 0.9
    """... and closer than this, centre to centre [m] (hull 0.274 m + a target of ~0.3 m +
    margin 0.15 m + 0.2 m: the planner's close-quarters test).  Course is kept until then."""


@dataclass
class _Trace:
    t: np.ndarray
    pos: np.ndarray       # (N, 2)
    psi: np.ndarray
    vel: np.ndarray       # (N, 2)
    obs: np.ndarray       # (K, N, 2)
    obs_vel: np.ndarray   # (K, N, 2)


def parse_trace(header: Sequence[str], rows: Sequence[Sequence[float]]) -> _Trace:
    """Columns of a run trace (``RunResult.trace_header/trace_rows`` or its CSV) as arrays;
    the obstacle velocities are estimated from their positions (central differences)."""
    cols = {name: i for i, name in enumerate(header)}
    missing = [c for c in TRACE_COLUMNS if c not in cols]
    if missing:
        raise ValueError(f"trace lacks column(s) {', '.join(missing)}")
    k = 0
    while f"obs{k}_x" in cols and f"obs{k}_y" in cols:
        k += 1
    a = np.asarray(rows, dtype=float).reshape(len(rows), len(header)) if len(rows) else \
        np.zeros((0, len(header)))
    t = a[:, cols["t"]]
    keep = np.zeros(len(t), dtype=bool)
    last = -np.inf
    for j, tj in enumerate(t):  # drop rows whose time does not increase (finite differences)
        if tj > last + 1e-9:
            keep[j] = True
            last = tj
    a = a[keep]
    t = a[:, cols["t"]]
    pos = a[:, [cols["x"], cols["y"]]]
    vel = a[:, [cols["vx"], cols["vy"]]]
    obs = np.stack([a[:, [cols[f"obs{i}_x"], cols[f"obs{i}_y"]]] for i in range(k)]) if k else \
        np.zeros((0, len(t), 2))
    if k and len(t) >= 2:
        obs_vel = np.gradient(obs, t, axis=1)
    else:
        obs_vel = np.zeros_like(obs)
    return _Trace(t, pos, a[:, cols["psi"]], vel, obs, obs_vel)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of a × b in the world frame: > 0 when b lies to starboard of direction a."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def _side(x: float) -> str:
    return "starboard" if x > 0 else "port"


def _expected_list(expected: Any, k: int) -> list[str | None]:
    if expected is None:
        return [None] * k
    if isinstance(expected, str):
        return [expected] + [None] * (k - 1) if k else []
    exp = list(expected)
    if len(exp) != k:
        raise ValueError(f"expected lists {len(exp)} encounter(s) for {k} moving obstacle(s)")
    return [None if e is None else str(e) for e in exp]


def score_trace(header: Sequence[str], rows: Sequence[Sequence[float]], expected: Any = None,
                config: ScoreConfig | None = None, *,
                report: dict[str, Any] | None = None) -> dict[str, Any]:
    """Score one run against the COLREGS (docs/colregs.md).

    ``expected``: the encounter type each moving obstacle is meant to create (a list, one
    per ``obs{i}`` column pair; a single string applies to obstacle 0; None entries are
    judged by the type seen).  ``report``: the run report; gives ``collided``,
    ``min_clearance_m``, ``reached_goal``, ``time_s`` and ``path_length_m`` (without it
    ``collided`` is a centre distance below ``collision_centre_m`` and the rest is measured
    on the trace).

    Per obstacle the trace is run through an :class:`EncounterTracker` on the truth; the
    encounter seen is the type at its onset (the first tick classified as an encounter),
    and the rules of that type — of the expected type, when one is given — are checked
    between the onset and the CPA (the closest approach until the encounter ends).
    """
    cfg = config or ScoreConfig()
    tr = parse_trace(header, rows)
    n, k = len(tr.t), tr.obs.shape[0]
    exp = _expected_list(expected, k)
    for e in exp:
        if e is not None and e not in ENCOUNTER_TYPES:
            raise ValueError(f"unknown encounter type {e!r} (one of {', '.join(ENCOUNTER_TYPES)})")

    # ---------------------------------------------------------------- encounters over time
    tracker = EncounterTracker(cfg.colregs)
    types = np.full((k, n), "none", dtype=object)
    encs: list[list[Encounter | None]] = [[None] * n for _ in range(k)]
    for j in range(n):
        out = tracker.update(float(tr.t[j]), tr.pos[j], tr.vel[j], float(tr.psi[j]),
                             [(i, tr.obs[i, j], tr.obs_vel[i, j]) for i in range(k)])
        for i, e in out.items():
            types[i, j] = e.type
            encs[i][j] = e
    dist = np.linalg.norm(tr.obs - tr.pos[None], axis=2) if k else np.zeros((0, n))

    # ---------------------------------------------------------------- collisions
    if report is not None:
        collided = bool(report.get("collided", False))
        hit_obs = None
        at = report.get("collided_at_s")
        if collided and k and at is not None and n:
            j = int(np.argmin(np.abs(tr.t - float(at))))
            i = int(np.argmin(dist[:, j]))
            if dist[i, j] < 1.0:  # else the hull touched a wall or a static obstacle
                hit_obs = i
    else:
        collided = bool(k and n and float(dist.min()) < cfg.collision_centre_m)
        hit_obs = int(np.unravel_index(np.argmin(dist), dist.shape)[0]) if collided else None

    # conflicting obligations (issue 23 item 2, docs/colregs.md "Several targets"): while the
    # own vessel must keep out of the way of one target (head-on, give-way: from that
    # encounter's onset to its closest approach), its stand-on duty to another is suspended
    duty = np.zeros((k, n), dtype=bool)
    for i in range(k):
        act = np.flatnonzero(types[i] != "none")
        if not len(act):
            continue
        i0 = int(act[0])
        judged = exp[i] if exp[i] is not None else str(types[i, i0])
        if judged in ("head_on", "crossing_give_way"):
            rest = np.flatnonzero(types[i, i0:] != types[i, i0])
            i1 = i0 + int(rest[0]) if len(rest) else n - 1
            ic = i0 + int(np.argmin(dist[i, i0:i1 + 1]))
            duty[i, i0:ic + 1] = True
    encounters = [_score_obstacle(i, tr, types[i], encs[i], dist[i], exp[i], cfg, hit_obs == i,
                                  duty_other=np.delete(duty, i, axis=0).any(axis=0) if k > 1
                                  else np.zeros(n, dtype=bool))
                  for i in range(k)]
    judged = [e for e in encounters if e["judged_as"] != "none"]
    complied = (not collided) and all(e["complied"] for e in judged)
    reasons: list[str] = []
    if collided:
        reasons.append("collision" + (f" with obstacle {hit_obs}" if hit_obs is not None else ""))
    for e in judged:
        reasons += [f"obs{e['obstacle']} {e['judged_as']}: {r}" for r in e["reasons"]]
    path = float(np.sum(np.linalg.norm(np.diff(tr.pos, axis=0), axis=1))) if n > 1 else 0.0
    seen = [e["seen"] for e in encounters]
    out = {
        "collided": collided,
        "min_clearance_m": report.get("min_clearance_m") if report else None,
        "min_centre_distance_m": _r(float(dist.min())) if k and n else None,
        "encounter": seen[0] if len(seen) == 1 else seen,
        "complied": bool(complied),
        "reasons": reasons,
        "type_matched": all(e["expected"] in (None, e["seen"]) for e in encounters),
        "encounters": encounters,
        "reached_goal": report.get("reached_goal") if report else None,
        "time_s": report.get("time_s") if report else (_r(float(tr.t[-1] - tr.t[0])) if n else 0.0),
        "path_length_m": report.get("path_length_m") if report else _r(path),
    }
    return out


def _r(x: float | None, nd: int = 4) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), nd)


def _score_obstacle(i: int, tr: _Trace, types: np.ndarray, encs: list[Encounter | None],
                    dist: np.ndarray, expected: str | None, cfg: ScoreConfig,
                    hit: bool, duty_other: np.ndarray | None = None) -> dict[str, Any]:
    n = len(tr.t)
    active = np.flatnonzero(types != "none")
    seq: list[str] = []
    for ty in types:
        if ty != "none" and (not seq or seq[-1] != ty):
            seq.append(str(ty))
    res: dict[str, Any] = {"obstacle": i, "expected": expected, "seen": "none", "types": seq,
                           "onset_s": None, "end_s": None, "onset": None, "cpa_s": None,
                           "cpa_centre_m": _r(float(dist.min())) if n else None,
                           "collided": hit}
    if len(active):
        i0 = int(active[0])
        seen = str(types[i0])
        rest = np.flatnonzero(types[i0:] != seen)
        i1 = i0 + int(rest[0]) if len(rest) else n - 1   # the onset type's last tick + 1
        onset = encs[i0]
        res.update(seen=seen, onset_s=_r(float(tr.t[i0]), 3), end_s=_r(float(tr.t[i1]), 3),
                   onset=onset.as_dict() if onset is not None else None)
    else:
        i0, i1 = 0, n - 1
    judged = expected if expected is not None else res["seen"]
    res["judged_as"] = judged
    if n == 0 or judged == "none":
        res.update(complied=not hit, reasons=["no encounter"] if not hit else ["collision"])
        return res
    ic = i0 + int(np.argmin(dist[i0:i1 + 1]))
    res["cpa_s"] = _r(float(tr.t[ic]), 3)
    res["cpa_centre_m"] = _r(float(dist[ic]))

    # reference: the own course at the onset, and the straight line along it
    v0 = tr.vel[i0]
    chi0 = math.atan2(v0[1], v0[0]) if np.hypot(*v0) >= cfg.min_speed_mps else float(tr.psi[i0])
    d0 = _unit(chi0)
    lat = _cross(d0, tr.pos - tr.pos[i0])              # + = starboard of the onset course line
    side_cpa = float(_cross(d0, tr.obs[i, ic] - tr.pos[ic]))
    res["side_at_cpa"] = _side(side_cpa)
    dev = np.flatnonzero(np.abs(lat[i0:ic + 1]) > cfg.deviation_m)
    first = None
    if len(dev):
        jd = i0 + int(dev[0])
        first = _side(float(lat[jd]))
        res["first_manoeuvre"] = {"side": first, "at_s": _r(float(tr.t[jd]), 3)}
    else:
        res["first_manoeuvre"] = None
    reasons: list[str] = []
    ok = not hit
    if hit:
        reasons.append("collided with it")

    if judged == "head_on":
        # rule 14(a): each alters her course to starboard so that each passes on the port
        # side of the other
        if side_cpa < 0:
            reasons.append("passed port to port")
        else:
            ok = False
            reasons.append("passed starboard to starboard (target on own starboard side at CPA)")
        if first == "starboard":
            reasons.append(f"turned to starboard before the CPA (at {res['first_manoeuvre']['at_s']} s)")
        elif first == "port":
            ok = False
            reasons.append("first turned to port")
        else:
            ok = False
            reasons.append(f"no turn to starboard before the CPA (< {cfg.deviation_m} m off course)")

    elif judged == "crossing_give_way":
        # rules 15, 16: keep out of the way, avoid crossing ahead -> pass astern
        ev = _track_crossings(i, tr, i0, cfg)
        ahead = [e for e in ev if e[1] > 0]
        astern = [e for e in ev if e[1] <= 0]
        res["track_crossings"] = [{"at_s": _r(t, 3), "along_m": _r(a)} for t, a in ev]
        if ahead:
            ok = False
            t, a = ahead[0]
            reasons.append(f"crossed ahead of the target ({a:.2f} m ahead of it at {t:.1f} s)")
        if astern:
            t, a = astern[0]
            reasons.append(f"passed astern (crossed its track {-a:.2f} m behind it at {t:.1f} s)")
        if not ev:
            reasons.append("never crossed the target's track"
                           + ("" if hit else " (kept out of its way)"))
        if first is not None:  # informative: rule 16 does not name a side
            reasons.append(f"first manoeuvre to {first} (at {res['first_manoeuvre']['at_s']} s)")

    elif judged == "crossing_stand_on":
        # rule 17(a)(i) keep course and speed; the scripted give-way vessel never acts, so
        # rule 17(b) applies: action to avoid collision allowed, but (c) not to port
        speed = np.hypot(tr.vel[:, 0], tr.vel[:, 1])
        s0 = float(speed[i0])
        slowed = s0 > 0 and float(speed[i0:ic + 1].min()) < cfg.stop_speed_fraction * s0
        # 17(c) is about a vessel on the own port side: once the target has crossed ahead to
        # starboard, moving to port is passing astern of it, away from it
        tgt_port = _cross(d0, tr.obs[i, i0:ic + 1] - tr.pos[i0:ic + 1]) < 0.0
        port = bool(np.any((lat[i0:ic + 1] < -cfg.deviation_m) & tgt_port))
        if port:
            ok = False
            reasons.append("altered course to port for a vessel on her own port side (rule 17(c))")
        if first == "starboard":
            reasons.append("manoeuvred to starboard (rule 17(b))")
        if slowed:
            reasons.append("slowed down / stopped (rule 17(b))")
        if first is None and not slowed:
            reasons.append("kept course and speed")

    elif judged == "overtaking":
        # rule 13: keep out of the way of the vessel being overtaken, on either side
        if float(dist[ic]) > cfg.clear_centre_m:
            reasons.append(f"kept clear (CPA {dist[ic]:.2f} m centre to centre)")
        else:
            ok = False
            reasons.append(f"did not keep clear (CPA {dist[ic]:.2f} m <= {cfg.clear_centre_m} m)")
        passed = _passed_side(i, tr, i0, cfg)
        res["passed_side"] = passed
        reasons.append(f"passed on its {passed} side" if passed else "did not get past it")

    elif judged == "overtaken":
        # rules 13, 17(a)(i): the overtaken vessel keeps her course (and speed)
        # until action is due (rule 17(a)(ii)/(b): a target that keeps coming on a collision
        # course has not kept out of the way; then the overtaken vessel may act)
        due = _action_due(i, tr, i0, ic, cfg)
        res["action_due_s"] = _r(float(tr.t[due]), 3) if due is not None else None
        # giving way to another target suspends the stand-on duty (documented priority)
        if duty_other is not None:
            c = np.flatnonzero(duty_other[i0:ic + 1])
            if len(c) and (due is None or i0 + int(c[0]) < due):
                due = i0 + int(c[0])
                res["suspended_s"] = _r(float(tr.t[due]), 3)
        speed = np.hypot(tr.vel[:, 0], tr.vel[:, 1])
        sl = slice(i0, (due if due is not None else ic) + 1)
        mv = speed[sl] >= cfg.min_speed_mps
        course = np.arctan2(tr.vel[sl, 1], tr.vel[sl, 0])
        dev_c = float(np.degrees(np.max(np.abs(ssa(course[mv] - chi0))))) if mv.any() else 0.0
        res["max_course_change_deg"] = _r(dev_c, 2)
        until = (f" until it had to give way to another target at {tr.t[due]:.1f} s"
                 if "suspended_s" in res else
                 f" until action was due at {tr.t[due]:.1f} s" if due is not None else "")
        if dev_c <= cfg.keep_course_deg:
            reasons.append(f"kept course{until} (max change {dev_c:.0f} deg)")
        else:
            ok = False
            reasons.append(f"changed course by {dev_c:.0f} deg (> {cfg.keep_course_deg:g}){until}")
    res["complied"] = bool(ok)
    res["reasons"] = reasons
    return res


def _action_due(i: int, tr: _Trace, i0: int, ic: int, cfg: ScoreConfig) -> int | None:
    """First tick in [i0, ic] at which the straight-line CPA of the own vessel and target
    ``i`` (truth positions and velocities) is within ``act_tcpa_s`` and closer than
    ``act_dcpa_centre_m``: the stand-on vessel's action is due (rule 17(b)); None if never."""
    rel = tr.obs[i, i0:ic + 1] - tr.pos[i0:ic + 1]
    rv = tr.obs_vel[i, i0:ic + 1] - tr.vel[i0:ic + 1]
    v2 = np.sum(rv * rv, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tcpa = np.where(v2 > 1e-12, -np.sum(rel * rv, axis=1) / v2, 0.0)
    dcpa = np.linalg.norm(rel + rv * tcpa[:, None], axis=1)
    hit = np.flatnonzero((tcpa >= 0.0) & (tcpa <= cfg.act_tcpa_s) & (dcpa < cfg.act_dcpa_centre_m))
    return i0 + int(hit[0]) if len(hit) else None


def _target_dirs(i: int, tr: _Trace, cfg: ScoreConfig) -> np.ndarray:
    """(N, 2) unit course of obstacle i, held over its stops; NaN before it first moves."""
    v = tr.obs_vel[i]
    sp = np.hypot(v[:, 0], v[:, 1])
    d = np.full_like(v, np.nan)
    moving = sp >= cfg.colregs.target_min_speed_mps
    d[moving] = v[moving] / sp[moving, None]
    last = np.array([np.nan, np.nan])
    for j in range(len(d)):  # forward fill, then the first course backwards
        if moving[j]:
            last = d[j]
        else:
            d[j] = last
    first = np.flatnonzero(moving)
    if len(first):
        d[: first[0]] = d[first[0]]
    return d


def _track_crossings(i: int, tr: _Trace, i0: int, cfg: ScoreConfig) -> list[tuple[float, float]]:
    """Times the own vessel crosses the target's track line from the onset on, with the
    along-track position of the own vessel relative to the target then [m]: > 0 ahead of
    the target (it had not yet reached that point), <= 0 astern (it had passed it)."""
    d = _target_dirs(i, tr, cfg)[i0:]
    rel = tr.pos[i0:] - tr.obs[i, i0:]
    c = _cross(d, rel)
    a = np.sum(d * rel, axis=1)
    out = []
    good = np.flatnonzero(np.isfinite(c) & (c != 0))
    for p, q in zip(good[:-1], good[1:]):
        if c[p] * c[q] < 0:
            f = c[p] / (c[p] - c[q])
            t = tr.t[i0 + p] + f * (tr.t[i0 + q] - tr.t[i0 + p])
            out.append((float(t), float(a[p] + f * (a[q] - a[p]))))
    return out


def _passed_side(i: int, tr: _Trace, i0: int, cfg: ScoreConfig) -> str | None:
    """Overtaking: the side of the target on which the own vessel drew ahead of it."""
    d = _target_dirs(i, tr, cfg)[i0:]
    rel = tr.pos[i0:] - tr.obs[i, i0:]
    a = np.sum(d * rel, axis=1)
    ahead = np.flatnonzero(np.isfinite(a) & (a > 0))
    if not len(ahead):
        return None
    j = int(ahead[0])
    return _side(float(_cross(d[j], rel[j])))


# ====================================================================================
# Suites
# ====================================================================================
@dataclass(frozen=True)
class SuiteEntry:
    file: Path
    expected: tuple[str | None, ...] | None = None
    small: bool = False


@dataclass(frozen=True)
class Suite:
    name: str
    directory: Path
    description: str
    entries: tuple[SuiteEntry, ...]


def builtin_suite_dir() -> Path:
    from console.missions.scenario import builtin_scenario_dir

    return builtin_scenario_dir()


def builtin_suites() -> list[str]:
    """Names of the built-in suites: the sub-directories of ``sim/scenarios``."""
    d = builtin_suite_dir()
    return sorted(p.name for p in d.iterdir() if p.is_dir() and any(p.glob("*.toml")))


def load_suite(name_or_dir: str | Path) -> Suite:
    """A suite from a directory, its ``suite.toml`` manifest, or a built-in suite name."""
    p = Path(name_or_dir)
    if p.is_file():
        if p.suffix != ".toml":
            raise SuiteError(f"{p}: a suite is a directory or its suite.toml manifest")
        return _manifest(p)
    if not p.is_dir():
        cand = builtin_suite_dir() / str(name_or_dir)
        if "/" in str(name_or_dir) or not cand.is_dir():
            raise SuiteError(f"unknown suite {str(name_or_dir)!r}: not a directory, and not a "
                             f"built-in (built-ins: {', '.join(builtin_suites()) or 'none'})")
        p = cand
    if (p / "suite.toml").is_file():
        return _manifest(p / "suite.toml")
    files = sorted(f for f in p.glob("*.toml"))
    if not files:
        raise SuiteError(f"{p}: no scenario files (*.toml)")
    return Suite(p.name, p, "", tuple(SuiteEntry(f) for f in files))


_MANIFEST_KEYS = {"name", "description", "scenario"}
_ENTRY_KEYS = {"file", "expected", "small"}


def _manifest(path: Path) -> Suite:
    src = str(path)
    try:
        data = parse_toml(path.read_text(encoding="utf-8"), src)
    except (OSError, UnicodeDecodeError) as e:
        raise SuiteError(f"cannot read {src}: {e}") from None
    except ConfigError as e:
        raise SuiteError(str(e)) from None
    for k in data:
        if k not in _MANIFEST_KEYS:
            raise SuiteError(f"{src}: {k}: unknown key (allowed: {', '.join(sorted(_MANIFEST_KEYS))})")
    name = data.get("name", path.parent.name)
    desc = data.get("description", "")
    if not isinstance(name, str) or not isinstance(desc, str):
        raise SuiteError(f"{src}: name and description must be strings")
    raw = data.get("scenario", [])
    if not isinstance(raw, list) or not raw:
        raise SuiteError(f"{src}: scenario: needs at least one [[scenario]] table")
    entries = []
    for j, e in enumerate(raw):
        key = f"scenario[{j}]"
        if not isinstance(e, dict):
            raise SuiteError(f"{src}: {key}: expected a table")
        for k in e:
            if k not in _ENTRY_KEYS:
                raise SuiteError(f"{src}: {key}.{k}: unknown key "
                                 f"(allowed: {', '.join(sorted(_ENTRY_KEYS))})")
        f = e.get("file")
        if not isinstance(f, str):
            raise SuiteError(f"{src}: {key}.file: expected the scenario file name")
        fp = Path(f) if Path(f).is_absolute() else path.parent / f
        if not fp.is_file():
            raise SuiteError(f"{src}: {key}.file: {fp} not found")
        exp = e.get("expected")
        if exp is not None:
            if isinstance(exp, str):
                exp = [exp]
            if not isinstance(exp, list) or not all(isinstance(x, str) for x in exp):
                raise SuiteError(f"{src}: {key}.expected: expected a list of encounter types")
            for x in exp:
                if x not in ENCOUNTER_TYPES:
                    raise SuiteError(f"{src}: {key}.expected: unknown type {x!r} "
                                     f"(one of {', '.join(ENCOUNTER_TYPES)})")
            exp = tuple(exp)
        small = e.get("small", False)
        if not isinstance(small, bool):
            raise SuiteError(f"{src}: {key}.small: expected true or false")
        entries.append(SuiteEntry(fp, exp, small))
    return Suite(name, path.parent, desc, tuple(entries))


def _config_list(config: str | Path | Sequence[str | Path] | None) -> list[str | None]:
    """``--config``: none (the scenario's own), one file / variant, or several."""
    if config is None:
        return [None]
    if isinstance(config, (str, Path)):
        return [str(config)]
    return [str(c) for c in config] or [None]


def _config_label(path: str | None) -> str:
    return "scenario" if path is None else str(path)


VARIANTS: dict[str, dict[str, Any]] = {
    "thesis-dw": {"dw": {"predict_moving": False, "colregs": False, "evade": False}},
    "no-evade": {"dw": {"evade": False}},
    "default": {},
}
"""Built-in planner variants of ``suite generated --compare``: the thesis' Dynamic Window in
the static frame (moving obstacles are where they were last seen; brake when nothing is
admissible), today's DW before the evasive fallback (prediction + COLREGS), and the default
(prediction + COLREGS + the evasive fallback)."""


def _gen():
    import sim.encounter_gen as g

    return g


def _apply_config(sc: Any, config: str | None) -> Any:
    from console.config import config_from_dict, load_config

    if config is None:
        return sc
    if config in VARIANTS and not Path(config).is_file():
        return replace(sc, config=config_from_dict(VARIANTS[config], base=sc.config))
    return replace(sc, config=load_config(config, base=sc.config))


def _load_generated(seed: int, index: int, config: str | None, until_clear: bool = False):
    """(situation, scenario) of generated situation ``index``; ``until_clear``: the run ends
    once its targets have cleared (the encounters only, not the rest of the way)."""
    from console.missions.scenario import scenario_from_dict

    sit = _gen().situation(seed, index)
    sc = scenario_from_dict(sit.scenario_dict(), source=sit.name)
    if until_clear:
        sc = replace(sc, time_limit_s=min(sc.time_limit_s, sit.clear_time_s))
    return sit, _apply_config(sc, config)


def _load(file: Path, config_path: str | None):
    from console.missions.scenario import load_scenario

    return _apply_config(load_scenario(file), config_path)


def _score_config(sc_config: Any, base: ScoreConfig) -> ScoreConfig:
    col = getattr(sc_config, "colregs", None)  # once ColregsConfig lives in console/config.py
    return replace(base, colregs=col) if isinstance(col, ColregsConfig) else base


def _run_one(job: dict[str, Any], progress: Callable[[float, float], None] | None = None
             ) -> dict[str, Any]:
    """One scenario run + its score (top level: runs in a worker process)."""
    from console.apps.runner import run_scenario, write_trace

    w0 = time.perf_counter()
    gen = job.get("generated")
    entry: dict[str, Any] = {"scenario": Path(job["file"]).stem if job.get("file") else
                             f"gen-{gen[0]}-{gen[1]:04d}", "file": job.get("file"),
                             "seed": job["seed"], "config": _config_label(job["config"]),
                             "expected": job["expected"]}
    try:
        if gen is not None:
            sit, sc = _load_generated(gen[0], gen[1], job["config"], bool(job.get("until_clear")))
            job = dict(job, expected=list(sit.types))
            if job.get("until_clear"):
                entry["until_clear"] = True
            entry.update(expected=list(sit.types), label=sit.label, n_targets=len(sit.targets),
                         escape=sit.escape, escape_velocity=sit.escape_velocity,
                         straight_time_s=sit.straight_time_s, straight_length_m=_gen().RUN_M)
        else:
            sc = _load(Path(job["file"]), job["config"])
        entry["scenario"] = sc.name
        res = run_scenario(sc, seed=job["seed"], progress=progress)
        rep = res.report
        score = score_trace(res.trace_header, res.trace_rows, job["expected"],
                            _score_config(sc.config, job["score"]), report=rep)
        if job.get("traces_dir"):
            tag = f"{sc.name}-seed{rep['seed']}"
            if job.get("config_index"):
                tag += f"-cfg{job['config_index']}"
            write_trace(Path(job["traces_dir"]) / f"{tag}.csv", res)
        entry.update({
            "seed": rep["seed"],
            "outcome": rep["outcome"],
            "reached_goal": rep["reached_goal"],
            "collided": rep["collided"],
            "min_clearance_m": rep["min_clearance_m"],
            "time_s": rep["time_s"],
            "path_length_m": rep["path_length_m"],
            "encounter": score["encounter"],
            "complied": score["complied"],
            "type_matched": score["type_matched"],
            "reasons": score["reasons"],
            "encounters": score["encounters"],
            "replans": rep.get("replans"),
            "loop_ms": rep.get("loop_ms"),
            "dw_evade_ticks": rep.get("dw_evade_ticks"),
            "dw_no_admissible_ticks": rep.get("dw_no_admissible_ticks"),
        })
        if gen is not None:
            st, sl = entry["straight_time_s"], entry["straight_length_m"]
            entry["time_loss_s"] = _r(rep["time_s"] - st, 3) if rep["reached_goal"] else None
            entry["path_loss_m"] = _r(rep["path_length_m"] - sl, 3) if rep["reached_goal"] else None
            entry["reached_in_2x"] = bool(rep["reached_goal"] and rep["time_s"] <= 2.0 * st)
    except Exception as e:  # noqa: BLE001 - one failing run must not sink the suite
        entry.update({"error": f"{type(e).__name__}: {e}", "collided": None, "complied": False})
    entry["wall_s"] = round(time.perf_counter() - w0, 3)
    return entry


def summarize(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """n, collisions, complied fraction, per encounter type (by the type judged)."""
    ok = [r for r in runs if "error" not in r]
    n = len(ok)
    by_type: dict[str, dict[str, int]] = {}
    for r in ok:
        for e in r.get("encounters", []):
            ty = e["judged_as"]
            if ty == "none":
                continue
            b = by_type.setdefault(ty, {"n": 0, "complied": 0, "collisions": 0})
            b["n"] += 1
            b["complied"] += int(bool(e["complied"]))
            b["collisions"] += int(bool(e["collided"]))
    for b in by_type.values():
        b["complied_fraction"] = round(b["complied"] / b["n"], 3) if b["n"] else None  # type: ignore[assignment]
    clear = [r["min_clearance_m"] for r in ok if r.get("min_clearance_m") is not None]
    complied = sum(bool(r["complied"]) for r in ok)
    return {
        "n": n,
        "errors": len(runs) - n,
        "collisions": sum(bool(r["collided"]) for r in ok),
        "reached_goal": sum(bool(r["reached_goal"]) for r in ok),
        "complied": complied,
        "complied_fraction": round(complied / n, 3) if n else None,
        "type_mismatches": sum(not r["type_matched"] for r in ok),
        "min_clearance_m": min(clear) if clear else None,
        "by_type": dict(sorted(by_type.items())),
    }


class _Bar:
    """Runs done of a suite, one line on a terminal; silent when the stream is not a TTY."""

    def __init__(self, label: str, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.label = label
        self._last = ""

    def __call__(self, done: float, total: int, entry: dict[str, Any] | None = None) -> None:
        if not self.enabled or total <= 0:
            return
        n = int(25 * min(1.0, done / total))
        note = ""
        if entry is not None:
            note = f"  {entry.get('scenario', '')}: " + (
                "error" if "error" in entry else
                ("collided" if entry["collided"] else "complied" if entry["complied"] else "not complied"))
        line = f"\r{self.label} [{'#' * n}{'.' * (25 - n)}] {int(done)}/{total} runs{note}"
        if line != self._last:
            pad = max(0, len(self._last) - len(line))
            self.stream.write(line + " " * pad)
            self.stream.flush()
            self._last = line

    def close(self) -> None:
        if self.enabled and self._last:
            self.stream.write("\r" + " " * len(self._last) + "\r")
            self.stream.flush()


def run_suite(name_or_dir: str | Path, *, jobs: int = 1,
              progress: bool | Callable[[float, int, dict[str, Any] | None], None] | None = None,
              seeds: Sequence[int] | None = None, small: bool = False,
              config: str | Path | Sequence[str | Path] | None = None,
              score: ScoreConfig | None = None,
              traces_dir: str | Path | None = None, dask: str | None = None) -> dict[str, Any]:
    """Run every scenario of a suite (× seeds × configs) and score it; the JSON report.

    ``jobs`` > 1: a process pool of that many workers; 1: in this process.  ``progress``:
    None/True = a bar on stderr when it is a terminal, False = none, or a callable
    ``(runs_done, runs_total, entry_or_None)``.  ``seeds``: run each scenario once per seed
    (default: once, with the scenario's own seed).  ``config``: one TOML override file or a
    list of them, each applied to every scenario (``load_config(path, base=scenario.config)``);
    every file is a variant of the whole suite (e.g. static-frame DW vs prediction), reported
    per variant in ``by_config``.  ``traces_dir``: also write each run's trace CSV there.
    """
    if int(jobs) < 1:
        raise SuiteError(f"--jobs must be >= 1, got {jobs}")
    suite = load_suite(name_or_dir)
    entries = [e for e in suite.entries if e.small] if small else list(suite.entries)
    if not entries:
        raise SuiteError(f"suite {suite.name}: no scenarios" + (" marked small" if small else ""))
    if seeds is not None:
        seeds = [int(s) for s in seeds]
        if not seeds or any(s < 0 for s in seeds):
            raise SuiteError("--seeds: needs one or more seeds >= 0")
    configs = _config_list(config)
    # bad input fails here, in one line, before any run starts
    from console.gnc.grid import MapError
    from console.missions.scenario import ScenarioError

    for e in entries:
        for c in configs:
            try:
                sc = _load(e.file, c)
            except (ScenarioError, ConfigError, MapError) as err:
                raise SuiteError(str(err)) from None
            k = len(sc.moving_obstacles)
            if e.expected is not None and len(e.expected) != k:
                raise SuiteError(f"{e.file}: the manifest expects {len(e.expected)} encounter(s), "
                                 f"the scenario has {k} moving obstacle(s)")
    base_score = score or ScoreConfig()
    jobs_list = []
    for ci, c in enumerate(configs):
        for e in entries:
            for s in (seeds if seeds is not None else [None]):
                jobs_list.append({"file": str(e.file), "seed": s, "config": c, "config_index": ci,
                                  "expected": list(e.expected) if e.expected is not None else None,
                                  "score": base_score,
                                  "traces_dir": str(traces_dir) if traces_dir else None})
    if traces_dir:
        Path(traces_dir).mkdir(parents=True, exist_ok=True)
    w0 = time.perf_counter()
    runs = _execute(jobs_list, int(jobs), progress, f"suite {suite.name}", dask=dask)
    labels = [_config_label(c) for c in configs]
    return {
        "suite": suite.name,
        "description": suite.description,
        "directory": str(suite.directory),
        "small": bool(small),
        "jobs": int(jobs),
        "seeds": seeds,
        "configs": labels,
        "runs": runs,
        "summary": summarize(runs),
        "by_config": {lab: summarize([r for r in runs if r["config"] == lab]) for lab in labels},
        "wall_s": round(time.perf_counter() - w0, 3),
        "report_version": REPORT_VERSION,
    }


class _Released:
    """``with`` for an executor whose release is not ``shutdown`` (a Dask client's close)."""

    def __init__(self, ex: Any, release: Callable[[], Any]) -> None:
        self.ex, self.release = ex, release

    def __enter__(self) -> Any:
        return self.ex

    def __exit__(self, *exc: Any) -> None:
        self.release()


def _execute(jobs_list: list[dict[str, Any]], jobs: int,
             progress: bool | Callable[[float, int, dict[str, Any] | None], None] | None,
             label: str, dask: str | None = None) -> list[dict[str, Any]]:
    """Run the jobs in this process (jobs == 1), a process pool, or — ``dask`` =
    ``tcp://HOST:PORT`` — on a Dask cluster (the sweep's path, console/apps/sweep.py);
    results in job order. ``progress`` as for :func:`run_suite` (a bar labelled ``label``)."""
    bar: _Bar | None = None
    cb: Callable[[float, int, dict[str, Any] | None], None] | None
    if callable(progress):
        cb = progress
    elif progress is False:
        cb = None
    else:
        bar = _Bar(label)
        cb = bar
    total = len(jobs_list)
    results: list[dict[str, Any] | None] = [None] * total
    try:
        if dask is None and (int(jobs) == 1 or total == 1):
            for j, job in enumerate(jobs_list):
                def sub(t: float, tl: float, j: int = j) -> None:
                    if cb is not None and tl > 0:
                        cb(j + min(1.0, t / tl), total, None)
                results[j] = _run_one(job, sub if cb is not None else None)
                if cb is not None:
                    cb(j + 1, total, results[j])
        else:
            if dask is not None:
                from console.apps.sweep import SweepError, _executor

                try:
                    ex, release, _ = _executor(None, dask)
                except SweepError as e:
                    raise SuiteError(str(e)) from None
            else:
                ex = cf.ProcessPoolExecutor(max_workers=min(int(jobs), total))
                release = ex.shutdown
            with _Released(ex, release) as pool:
                futs = {pool.submit(_run_one, job): j for j, job in enumerate(jobs_list)}
                done = 0
                for fut in cf.as_completed(futs):
                    j = futs[fut]
                    try:
                        results[j] = fut.result()
                    except Exception as err:  # noqa: BLE001 - a worker died
                        job = jobs_list[j]
                        g = job.get("generated")
                        results[j] = {"scenario": Path(job["file"]).stem if job.get("file")
                                      else f"gen-{g[0]}-{g[1]:04d}", "file": job.get("file"),
                                      "seed": job["seed"], "config": _config_label(job["config"]),
                                      "expected": job["expected"], "collided": None,
                                      "complied": False, "error": f"{type(err).__name__}: {err}"}
                    done += 1
                    if cb is not None:
                        cb(done, total, results[j])
    finally:
        if bar is not None:
            bar.close()
    return [r for r in results if r is not None]


# ====================================================================================
# The generated encounter suite (issue 23 items 3-4; sim/encounter_gen.py)
# ====================================================================================
GENERATED = "generated"
"""The suite name that runs :mod:`sim.encounter_gen`'s situations instead of files."""


def _pct(a: Sequence[float], q: float) -> float | None:
    return _r(float(np.percentile(np.asarray(a, float), q)), 3) if len(a) else None


def summarize_generated(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The goals of issue 23 over generated runs: collisions and separation counted over the
    situations with an escape (the unavoidable ones apart), compliance per situation overall,
    per encounter (by type) and per number of targets, goal within 2x the straight-run time,
    time/path loss, guidance tick p99."""
    ok = [r for r in runs if "error" not in r]
    esc = [r for r in ok if r.get("escape")]
    unav = [r for r in ok if not r.get("escape")]
    base = summarize(ok)

    def frac(k: int, n: int) -> float | None:
        return round(k / n, 3) if n else None

    by_n: dict[str, dict[str, Any]] = {}
    for r in ok:
        b = by_n.setdefault(str(r.get("n_targets")), {"n": 0, "complied": 0, "collisions": 0,
                                                      "reached_in_2x": 0})
        b["n"] += 1
        b["complied"] += int(bool(r["complied"]))
        b["collisions"] += int(bool(r["collided"]))
        b["reached_in_2x"] += int(bool(r.get("reached_in_2x")))
    for b in by_n.values():
        b["complied_fraction"] = frac(b["complied"], b["n"])
    clear = [r["min_clearance_m"] for r in esc if r.get("min_clearance_m") is not None]
    tl = [r["time_loss_s"] for r in ok if r.get("time_loss_s") is not None]
    pl = [r["path_loss_m"] for r in ok if r.get("path_loss_m") is not None]
    p99 = [r["loop_ms"]["p99"] for r in ok if r.get("loop_ms")]
    by_type = base["by_type"]
    return {
        "n": len(ok),
        "errors": len(runs) - len(ok),
        "with_escape": len(esc),
        "unavoidable": [r["scenario"] for r in unav],
        "unavoidable_fraction": frac(len(unav), len(ok)),
        "collisions": sum(bool(r["collided"]) for r in esc),
        "collisions_unavoidable": sum(bool(r["collided"]) for r in unav),
        "collided": [r["scenario"] for r in ok if r["collided"]],
        "min_clearance_m": min(clear) if clear else None,
        "below_0.1_m": sum(c < 0.1 for c in clear),
        "complied": sum(bool(r["complied"]) for r in ok),
        "complied_fraction": frac(sum(bool(r["complied"]) for r in ok), len(ok)),
        "worst_type_complied_fraction": min((b["complied_fraction"] for b in by_type.values()
                                             if b["complied_fraction"] is not None), default=None),
        "reached_goal": sum(bool(r["reached_goal"]) for r in ok),
        "reached_in_2x": sum(bool(r.get("reached_in_2x")) for r in ok),
        "reached_in_2x_fraction": frac(sum(bool(r.get("reached_in_2x")) for r in ok), len(ok)),
        "time_loss_s": {"p50": _pct(tl, 50), "p90": _pct(tl, 90), "max": _pct(tl, 100)},
        "path_loss_m": {"p50": _pct(pl, 50), "p90": _pct(pl, 90), "max": _pct(pl, 100)},
        "guidance_tick_p99_ms": {"p50": _pct(p99, 50), "max": _pct(p99, 100)},
        "by_type": by_type,
        "by_targets": dict(sorted(by_n.items())),
    }


def worst(runs: Sequence[dict[str, Any]], k: int = 10) -> list[dict[str, Any]]:
    """The ``k`` worst runs: collisions first, then not complied, then by clearance."""
    ok = [r for r in runs if "error" not in r]
    return sorted(ok, key=lambda r: (not r["collided"], bool(r["complied"]),
                                     r.get("min_clearance_m") if r.get("min_clearance_m") is not None
                                     else math.inf))[:k]


def worst_figures(runs: Sequence[dict[str, Any]], out_dir: str | Path, k: int = 10,
                  seed: int = 0) -> list[dict[str, Any]]:
    """Re-run the ``k`` worst generated runs with a recording and write their ``report``
    figures to ``out_dir/NN-NAME/`` (``map.png`` first); [{scenario, config, dir, map}]."""
    from console.apps.runner import run_scenario
    from console.recording.report import write_report

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    listed = []
    for rank, r in enumerate(worst([x for x in runs if x.get("generated")], k), 1):
        g = r["generated"]
        _, sc = _load_generated(g[0], g[1], None if r["config"] == "scenario" else r["config"],
                                bool(r.get("until_clear")))
        cfg_tag = "" if r["config"] == "scenario" else "-" + Path(str(r["config"])).stem
        d = out / f"{rank:02d}-{sc.name}{cfg_tag}"
        d.mkdir(parents=True, exist_ok=True)
        mcap = d / "run.mcap"
        run_scenario(sc, seed=r["seed"], record=mcap)
        rep = write_report(mcap, d)
        mcap.unlink(missing_ok=True)  # the figures are what a person looks at
        listed.append({"rank": rank, "scenario": sc.name, "config": r["config"],
                       "collided": r["collided"], "complied": r["complied"],
                       "min_clearance_m": r["min_clearance_m"], "reasons": r["reasons"],
                       "dir": str(d), "map": rep["figures"].get("map")})
    return listed


def run_generated(count: int = 500, seed: int = 0, *, start: int = 0, jobs: int = 1,
                  config: str | Sequence[str] | None = None, compare: bool = False,
                  progress: bool | Callable[[float, int, dict[str, Any] | None], None] | None = None,
                  figures: str | Path | None = None, figures_k: int = 10,
                  until_clear: bool = False, dask: str | None = None) -> dict[str, Any]:
    """Run situations ``start`` .. ``start + count - 1`` of ``seed`` (sim/encounter_gen.py)
    once per planner variant and score them; the JSON report.

    ``config``: override files or :data:`VARIANTS` names (default: the scenario's, i.e. the
    default config); ``compare``: all of :data:`VARIANTS`, side by side.  ``figures``: write
    the worst ``figures_k`` runs' report figures there (re-run with a recording).
    ``until_clear``: end each run once its targets have passed and cleared
    (:attr:`sim.encounter_gen.Situation.clear_time_s`), not at the goal — the collision and
    COLREGS figures at about half the cost; the goal figures are then not measured.
    """
    if int(count) < 1:
        raise SuiteError(f"--count must be >= 1, got {count}")
    if int(seed) < 0 or int(start) < 0:
        raise SuiteError("--seed and --start must be >= 0")
    if int(jobs) < 1:
        raise SuiteError(f"--jobs must be >= 1, got {jobs}")
    configs: list[str | None] = list(VARIANTS) if compare else _config_list(config)
    from console.missions.scenario import ScenarioError

    for c in configs:  # bad overrides fail here, in one line
        if c is not None and not (c in VARIANTS and not Path(c).is_file()):
            try:
                _load_generated(int(seed), int(start), c)
            except (ScenarioError, ConfigError) as err:
                raise SuiteError(str(err)) from None
    jobs_list = [{"generated": (int(seed), k), "seed": None, "config": c, "config_index": ci,
                  "expected": None, "score": ScoreConfig(), "traces_dir": None,
                  "until_clear": bool(until_clear)}
                 for ci, c in enumerate(configs) for k in range(int(start), int(start) + int(count))]
    w0 = time.perf_counter()
    runs = _execute(jobs_list, int(jobs), progress, f"suite {GENERATED}", dask=dask)
    for r, job in zip(runs, jobs_list):
        r["generated"] = list(job["generated"])
    labels = [_config_label(c) for c in configs]
    rep: dict[str, Any] = {
        "suite": GENERATED,
        "description": "generated encounters (sim/encounter_gen.py, trafficgen's situation "
                       "definitions at basin scale)",
        "seed": int(seed), "start": int(start), "count": int(count), "jobs": int(jobs),
        "until_clear": bool(until_clear),
        "configs": labels,
        "runs": runs,
        "summary": summarize_generated(runs),
        "by_config": {lab: summarize_generated([r for r in runs if r["config"] == lab])
                      for lab in labels},
        "wall_s": round(time.perf_counter() - w0, 3),
        "report_version": REPORT_VERSION,
    }
    if figures is not None:
        rep["worst"] = worst_figures(runs, figures, figures_k)
    return rep


def _generated_table(rep: dict[str, Any]) -> str:
    lines = []
    for lab, s in rep["by_config"].items():
        lines.append(
            f"[{lab}] {s['n']} situations ({s['with_escape']} with an escape, "
            f"{len(s['unavoidable'])} unavoidable): {s['collisions']} collision(s), min clearance "
            f"{s['min_clearance_m']} m ({s['below_0.1_m']} below 0.1 m), complied "
            f"{s['complied']}/{s['n']} ({s['complied_fraction']}), goal within 2x "
            f"{s['reached_in_2x']}/{s['n']}, time loss p50 {s['time_loss_s']['p50']} s, "
            f"tick p99 max {s['guidance_tick_p99_ms']['max']} ms"
            + (f", {s['errors']} error(s)" if s["errors"] else ""))
        lines.append("    by type:    " + ", ".join(
            f"{t} {b['complied']}/{b['n']}" for t, b in s["by_type"].items()))
        lines.append("    by targets: " + ", ".join(
            f"{n}: {b['complied']}/{b['n']} ({b['collisions']} coll.)"
            for n, b in s["by_targets"].items()))
    for w in rep.get("worst", []):
        lines.append(f"worst {w['rank']}: {w['scenario']} [{w['config']}] "
                     f"{'COLLIDED' if w['collided'] else 'no collision'}, clearance "
                     f"{w['min_clearance_m']} m -> {w['map']}")
    return "\n".join(lines)


# ====================================================================================
# Command line
# ====================================================================================
def _parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip() != ""]
    except ValueError:
        raise SuiteError(f"--seeds: expected comma-separated integers, got {text!r}") from None
    return seeds


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """``usv-console suite NAME|DIR [--jobs N] [--report FILE.json] [--seeds 0,1] [--small]
    [--config FILE]... [--traces DIR]``."""
    p = subparsers.add_parser(
        "suite", help="run a suite of scenarios (e.g. the COLREGS encounters) and score them",
        description="Run every scenario of a suite and score it against the COLREGS "
                    "(docs/colregs.md). Built-in suites: the sub-directories of sim/scenarios.")
    p.add_argument("suite", help="built-in suite name (e.g. encounters; thesis: the six "
                                 "chapter-7 scenarios in both profiles; generated), a "
                                 "directory of scenario files, or its suite.toml manifest")
    p.add_argument("--jobs", type=int, default=1, help="parallel runs (default 1: in-process)")
    p.add_argument("--dask", default=None, metavar="tcp://HOST:PORT",
                   help="run on a Dask cluster instead (extra 'dask'; every worker needs "
                        "this package), as `sweep --dask`")
    p.add_argument("--report", help="write the JSON report here (default: print it)")
    p.add_argument("--seeds", default=None, help="comma-separated seeds, each scenario runs "
                                                 "once per seed (default: the scenario's)")
    p.add_argument("--small", action="store_true", help="only the scenarios marked small (CI)")
    p.add_argument("--config", action="append", default=None, metavar="FILE",
                   help="TOML overrides applied to every scenario; repeat to run the suite "
                        "once per file and compare (e.g. static-frame DW vs prediction)")
    p.add_argument("--traces", default=None, metavar="DIR", help="also write each run's trace CSV")
    g = p.add_argument_group(f"the generated suite (`suite {GENERATED}`, docs/colregs.md)")
    g.add_argument("--count", type=int, default=500, help="situations to generate (default 500)")
    g.add_argument("--seed", type=int, default=0,
                   help="generator seed (default 0); `suite thesis`: the runs' seed")
    g.add_argument("--start", type=int, default=0, help="first situation index (default 0)")
    g.add_argument("--compare", action="store_true",
                   help=f"run every planner variant side by side ({', '.join(VARIANTS)})")
    g.add_argument("--figures", default=None, metavar="DIR",
                   help="write the 10 worst runs' report figures here (`suite thesis`: "
                        "every run's)")
    g.add_argument("--until-clear", action="store_true",
                   help="end each run once its targets have cleared, not at the goal "
                        "(collision/COLREGS figures at half the cost; no goal figures)")
    p.set_defaults(func=main)
    return p


def _table(rep: dict[str, Any]) -> str:
    lines = []
    multi = len(rep["configs"]) > 1
    for r in rep["runs"]:
        cfg = f" [{r['config']}]" if multi else ""
        if "error" in r:
            lines.append(f"{r['scenario']}{cfg} seed {r['seed']}: ERROR {r['error']}")
            continue
        enc = r["encounter"] if isinstance(r["encounter"], str) else "+".join(r["encounter"])
        lines.append(f"{r['scenario']}{cfg} seed {r['seed']}: {r['outcome']}, "
                     f"{'COLLIDED' if r['collided'] else 'no collision'}, min clearance "
                     f"{r['min_clearance_m']} m, {enc}: "
                     f"{'complied' if r['complied'] else 'NOT complied'}"
                     f" ({'; '.join(r['reasons'])})")
    for lab, s in rep["by_config"].items():
        head = f"[{lab}] " if multi else ""
        lines.append(f"{head}{s['n']} runs: {s['collisions']} collision(s), "
                     f"{s['reached_goal']} reached the goal, complied {s['complied']}/{s['n']}"
                     + (f", {s['errors']} error(s)" if s["errors"] else ""))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """The ``suite`` subcommand; bad input raises ``console.cli.CLIError`` (exit status 2)."""
    from console.errors import CLIError

    generated = args.suite == GENERATED and not Path(args.suite).exists()
    try:
        if generated:
            rep = run_generated(args.count, args.seed, start=args.start, jobs=args.jobs,
                                config=args.config, compare=args.compare, figures=args.figures,
                                until_clear=args.until_clear, dask=args.dask)
            text = json.dumps(rep, indent=2)
            print(_generated_table(rep), file=sys.stderr)
            return _write(args, text)
        seeds = _parse_seeds(args.seeds) if args.seeds is not None else None
        rep = run_suite(args.suite, jobs=args.jobs, seeds=seeds, small=args.small,
                        config=args.config, traces_dir=args.traces, dask=args.dask)
    except SuiteError as e:
        raise CLIError(str(e)) from None
    text = json.dumps(rep, indent=2)
    print(_table(rep), file=sys.stderr)
    return _write(args, text)


def _write(args: argparse.Namespace, text: str) -> int:
    from console.apps.runner import emit_report

    return emit_report(args.report, text)


if __name__ == "__main__":  # pragma: no cover - `python -m console.apps.suite ...`
    _p = argparse.ArgumentParser(prog="python -m console.apps.suite")
    _sub = _p.add_subparsers(dest="command", required=True)
    add_parser(_sub)
    _a = _p.parse_args(["suite"] + sys.argv[1:])
    try:
        sys.exit(main(_a))
    except Exception as _e:  # noqa: BLE001
        from console.errors import CLIError as _C

        if isinstance(_e, _C):
            print(f"usv-console: error: {_e}", file=sys.stderr)
            sys.exit(2)
        raise
