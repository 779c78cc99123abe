"""Generated COLREGS encounter situations at basin scale (issue 23 items 3 and 4).

Each situation is the own vessel crossing open water (the built-in ``empty`` map, 25.6 m
square) straight ahead for ``RUN_M`` and 1-3 non-reactive target vessels on constant
velocities, each set on a collision course: the target reaches the point where the own
vessel is ``t_meet`` seconds after the start (at the LOS speed, on its straight run),
give or take a miss distance of at most ``MISS_MAX_M``.

The situation definitions are those of DNV's ``trafficgen`` (its
``encounter_settings.json``): the relative bearing sectors of the target seen from the own
vessel (head-on within ±5°, crossing between 5° and 112.5° to either side, overtaking ahead
within ±67.5°, being overtaken from the 135° stern sector) and its relative speed ranges,
scaled to the Saucer (own speed 0.2 m/s; see docs/decisions.md for why we do not call the
package).  A drawn situation is kept only when the encounter type the project's own
classifier (:func:`console.gnc.colregs.classify`) gives on the straight-line geometry,
20 s before the meeting, is the type drawn — so a "crossing give-way" really is one.

Situation ``k`` of seed ``s`` depends on (s, k) only: any subset (the first 40 for CI) is a
prefix of the full set.

:func:`escape_exists` decides, independently of the planner, whether the situation can be
survived at all: some constant velocity within the vessel's speed, held from t = 0, keeps
at least ``ESCAPE_CLEARANCE_M`` of clearance against every target until they have passed.
Situations without one are "unavoidable" and are listed apart by the suite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from console.gnc.colregs import classify

GEN_TYPES = ("head_on", "crossing_give_way", "crossing_stand_on", "overtaking", "overtaken")
"""The encounter types drawn (``console.gnc.colregs.ENCOUNTER_TYPES`` minus "none")."""

OWN_START = (7.0, 3.2, 0.0)
"""Own start pose [m, m, rad] on the ``empty`` map (x -0.5 .. 25.1, y -9.6 .. 16.0)."""
RUN_M = 10.0
"""The straight run: goal = start + RUN_M along the start heading [m]."""
OWN_SPEED = 0.2
"""The own speed the geometry is built for (the LOS speed, ``los.speed_mps``) [m/s]."""
HULL_M = 0.274
"""Own hull radius (``vessel.hull_radius_m``) [m]."""
T_MEET = {"head_on": (14.0, 24.0), "crossing_give_way": (14.0, 24.0),
          "crossing_stand_on": (14.0, 24.0), "overtaking": (30.0, 45.0),
          "overtaken": (20.0, 35.0)}
"""Time of the (would-be) collision after the start, per type [s]: overtaking a slow
vessel, or being overtaken, takes longer to develop (the target must start >= 3 m away)."""
MISS_MAX_M = 0.2
"""Largest miss distance of a target at the meeting point [m] (trafficgen: 0)."""
TARGET_RADIUS = (0.2, 0.35)
"""Target vessels are circles of this radius [m] (the Saucer is 0.274 m)."""
MIN_START_RANGE_M = 3.0
"""A target starts at least this far from the own start [m] (and 2 m from the others)."""
MAP_EXTENT = (-0.5, 25.1, -9.6, 16.0)
"""xmin, xmax, ymin, ymax of the ``empty`` map [m]; targets start 0.5 m inside."""
ESCAPE_CLEARANCE_M = 0.1
"""The clearance an escape velocity keeps against every target [m] (the suite's goal)."""

# Relative bearing sectors [deg] (+ = starboard) and target/own speed ratios per type:
# trafficgen's theta13/theta14/theta15 and relativeSpeed, widened to 0.5 .. 2 where the
# issue asks for fast crossers; overtaking keeps trafficgen's slow targets.
_SECTORS = {
    "head_on": [(-5.0, 5.0)],
    "crossing_give_way": [(5.0, 112.5)],
    "crossing_stand_on": [(-112.5, -5.0)],
    "overtaking": [(-67.5, 67.5)],
    "overtaken": [(112.5, 180.0), (-180.0, -112.5)],
}
_RATIOS = {
    "head_on": (0.5, 1.5),
    "crossing_give_way": (0.5, 2.0),
    "crossing_stand_on": (0.5, 2.0),
    "overtaking": (0.25, 0.75),
    "overtaken": (1.5, 2.0),
}
_N_TARGETS_P = (0.4, 0.35, 0.25)
"""Probability of 1, 2, 3 targets."""


@dataclass(frozen=True)
class Target:
    type: str
    start: tuple[float, float]
    velocity: tuple[float, float]
    radius: float
    speed_ratio: float
    t_meet: float
    bearing_deg: float
    miss_m: float


@dataclass(frozen=True)
class Situation:
    seed: int
    index: int
    targets: tuple[Target, ...]
    escape: bool
    escape_velocity: tuple[float, float] | None
    attempts: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"gen-{self.seed}-{self.index:04d}"

    @property
    def types(self) -> tuple[str, ...]:
        return tuple(t.type for t in self.targets)

    @property
    def label(self) -> str:
        """The encounter type(s), '+'-joined in target order."""
        return "+".join(self.types)

    @property
    def straight_time_s(self) -> float:
        return RUN_M / OWN_SPEED

    @property
    def clear_time_s(self) -> float:
        """A time by which every target has passed and cleared on the straight-line geometry
        (the meeting + 12 s; + 25 s for a slow vessel being overtaken) [s]."""
        return max(t.t_meet + (25.0 if t.type == "overtaking" else 12.0) for t in self.targets)

    def scenario_dict(self) -> dict[str, Any]:
        """The situation as a scenario table (``console.missions.scenario.scenario_from_dict``)."""
        x0, y0, psi0 = OWN_START
        gx, gy = x0 + RUN_M * math.cos(psi0), y0 + RUN_M * math.sin(psi0)
        desc = "; ".join(
            f"{t.type} ({t.bearing_deg:+.0f} deg, x{t.speed_ratio:.2f} speed, meets at "
            f"{t.t_meet:.0f} s, miss {t.miss_m:.2f} m)" for t in self.targets)
        return {
            "name": self.name,
            "description": f"generated (seed {self.seed}, #{self.index}): {desc}",
            "seed": int(self.index),
            "time_limit_s": round(2.0 * self.straight_time_s + 20.0, 1),
            "map": {"builtin": "empty", "known": True},
            "start": {"pose": [x0, y0, psi0]},
            "goal": {"position": [round(gx, 4), round(gy, 4)]},
            "obstacles": [
                {"name": f"target{i}-{t.type}", "kind": "circle",
                 "center": [round(t.start[0], 4), round(t.start[1], 4)],
                 "radius": round(t.radius, 4),
                 "velocity": [round(t.velocity[0], 5), round(t.velocity[1], 5)]}
                for i, t in enumerate(self.targets)],
        }


def _own_pos(t: np.ndarray | float) -> np.ndarray:
    x0, y0, psi0 = OWN_START
    t = np.asarray(t, float)
    return np.stack([x0 + OWN_SPEED * math.cos(psi0) * t, y0 + OWN_SPEED * math.sin(psi0) * t], -1)


def _draw_target(rng: np.random.Generator, ty: str) -> Target | None:
    """One target of type ``ty`` on a collision course, or None when the draw fails."""
    x0, y0, psi0 = OWN_START
    lo, hi = _SECTORS[ty][int(rng.integers(len(_SECTORS[ty])))]
    beta = math.radians(rng.uniform(lo, hi))
    ratio = float(rng.uniform(*_RATIOS[ty]))
    s = ratio * OWN_SPEED
    t_m = float(rng.uniform(*T_MEET[ty]))
    miss = float(rng.uniform(-MISS_MAX_M, MISS_MAX_M))
    nrm = np.array([-math.sin(psi0), math.cos(psi0)])
    meet = _own_pos(t_m) + miss * nrm
    d = meet - np.array([x0, y0])
    e = np.array([math.cos(psi0 + beta), math.sin(psi0 + beta)])
    # target start O + r e with |meet - (O + r e)| = s t_m
    b = float(e @ d)
    disc = b * b - float(d @ d) + (s * t_m) ** 2
    if disc < 0.0:
        return None
    roots = [r for r in (b - math.sqrt(disc), b + math.sqrt(disc)) if r >= MIN_START_RANGE_M]
    if not roots:
        return None
    # a slower target ahead is overtaken only from the near root (beyond the meeting point it
    # would come back towards the own vessel: a slow head-on)
    r = roots[0] if ty == "overtaking" else roots[int(rng.integers(len(roots)))]
    p0 = np.array([x0, y0]) + r * e
    v = (meet - p0) / t_m
    if not (MAP_EXTENT[0] + 0.5 <= p0[0] <= MAP_EXTENT[1] - 0.5
            and MAP_EXTENT[2] + 0.5 <= p0[1] <= MAP_EXTENT[3] - 0.5):
        return None
    # the type the project's classifier gives 20 s before the meeting, both on straight lines
    tc = max(0.0, t_m - 20.0)
    own_v = OWN_SPEED * np.array([math.cos(psi0), math.sin(psi0)])
    enc = classify(_own_pos(tc), own_v, psi0, p0 + v * tc, v)
    if enc.type != ty:
        return None
    return Target(ty, (float(p0[0]), float(p0[1])), (float(v[0]), float(v[1])),
                  float(rng.uniform(*TARGET_RADIUS)), ratio, t_m, math.degrees(beta), miss)


def _horizon(targets: tuple[Target, ...]) -> float:
    return max(t.t_meet for t in targets) + 15.0


def _target_paths(targets: tuple[Target, ...], ts: np.ndarray) -> np.ndarray:
    """(K, N, 2) target positions at the times ``ts``."""
    p0 = np.array([t.start for t in targets])[:, None, :]
    v = np.array([t.velocity for t in targets])[:, None, :]
    return p0 + v * ts[None, :, None]


def escape_exists(targets: tuple[Target, ...], *, speeds: tuple[float, ...] = (0.0, 0.05, 0.1, 0.15, 0.2),
                  directions: int = 48, dt: float = 0.2) -> tuple[bool, tuple[float, float] | None]:
    """Whether some constant own velocity from t = 0 keeps ``ESCAPE_CLEARANCE_M`` against
    every target until ``_horizon`` (and stays on the map); that velocity (the one keeping the
    most clearance) or None.  Independent of the planner: straight lines only."""
    ts = np.arange(0.0, _horizon(targets) + 1e-9, dt)
    x0, y0, _ = OWN_START
    ang = np.linspace(0.0, 2 * np.pi, directions, endpoint=False)
    vs = [np.zeros(2)] + [sp * np.array([math.cos(a), math.sin(a)])
                          for sp in speeds if sp > 0 for a in ang]
    V = np.array(vs)                                            # (M, 2)
    own = np.array([x0, y0])[None, None, :] + V[:, None, :] * ts[None, :, None]   # (M, N, 2)
    tp = _target_paths(targets, ts)                             # (K, N, 2)
    rad = np.array([t.radius for t in targets])
    gap = np.linalg.norm(own[:, None] - tp[None], axis=-1) - (HULL_M + rad)[None, :, None]
    worst = gap.min(axis=(1, 2))                                # (M,)
    on_map = ((own[..., 0] >= MAP_EXTENT[0] + HULL_M) & (own[..., 0] <= MAP_EXTENT[1] - HULL_M)
              & (own[..., 1] >= MAP_EXTENT[2] + HULL_M) & (own[..., 1] <= MAP_EXTENT[3] - HULL_M)).all(1)
    ok = (worst >= ESCAPE_CLEARANCE_M) & on_map
    if not ok.any():
        return False, None
    j = int(np.argmax(np.where(ok, worst, -np.inf)))
    return True, (float(V[j, 0]), float(V[j, 1]))


def situation(seed: int, index: int, *, max_attempts: int = 400) -> Situation:
    """Situation ``index`` of ``seed`` (deterministic in both)."""
    rng = np.random.default_rng([int(seed), int(index), 23])
    n = 1 + int(rng.choice(3, p=_N_TARGETS_P))
    # the types are kept over 100 attempts (a hard type is retried, not replaced, so the
    # population stays balanced over the types); a combination that still fails (two fast
    # vessels from astern on one line) is drawn again
    for attempt in range(1, max_attempts + 1):
        if attempt % 100 == 1:
            types = [str(GEN_TYPES[int(rng.integers(len(GEN_TYPES)))]) for _ in range(n)]
        targets: list[Target] = []
        for ty in types:
            for _ in range(50):
                tg = _draw_target(rng, ty)
                if tg is None:
                    continue
                if all(math.dist(tg.start, o.start) >= 2.0 for o in targets):
                    targets.append(tg)
                    break
        if len(targets) < n:
            continue
        tt = tuple(targets)
        if n > 1:  # targets do not run into each other (they do not see each other)
            ts = np.arange(0.0, _horizon(tt), 0.5)
            tp = _target_paths(tt, ts)
            rad = np.array([t.radius for t in tt])
            bad = any(np.min(np.linalg.norm(tp[i] - tp[j], axis=1)) < rad[i] + rad[j]
                      for i in range(n) for j in range(i + 1, n))
            if bad:
                continue
        esc, vel = escape_exists(tt)
        return Situation(int(seed), int(index), tt, esc, vel, attempt)
    raise RuntimeError(f"situation {index} of seed {seed}: no valid draw in {max_attempts} attempts")


def generate(count: int, seed: int = 0, start: int = 0) -> list[Situation]:
    """Situations ``start`` .. ``start + count - 1`` of ``seed``."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    return [situation(seed, k) for k in range(start, start + count)]
