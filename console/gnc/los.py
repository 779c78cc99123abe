"""Lookahead-based LOS guidance for the fully actuated C/S Saucer (thesis ch. 6.1, 6.2, 6.7).

The vessel has no bow, so the course is not steered through the heading: LOS gives a
desired course χ_d, turned into a world-frame velocity command V_xyd while the heading is
held at a constant ψ_d (ch. 6.2, 6.4.4).

Equations and symbols (variable names in brackets)
--------------------------------------------------
* path angle ``α_k = atan2(y_{k+1} - y_k, x_{k+1} - x_k)`` (eq. 6.2) [``alpha``]
* path-relative position ``ε = R_p(α_k)^T (p - P_k) = [s_k, e]`` (eq. 6.4-6.5); the
  cross-track error with DESIGN §6's sign fix of eq. 6.6:
  ``e = -(x - x_k) sin α_k + (y - y_k) cos α_k`` [``cross_track_m``].  In the NED-like world
  frame e > 0 means the vessel is to the right (starboard) of the path direction.
* ``χ_d = α_k + atan(-e/Δ)`` (eq. 6.1, 6.3, 6.8), Δ = ``LOSConfig.lookahead_m`` [``chi_d``]
* ``V_xyd = v_d [cos χ_d, sin χ_d]`` (eq. 6.9), v_d = ``LOSConfig.speed_mps`` [``velocity_xy``]
* along-track distance as ch. 6.7 uses it for re-planning: the path-relative distance
  between the vessel and the lookahead point P_{k+1},
  ``s = (x_{k+1} - x) cos α_k + (y_{k+1} - y) sin α_k`` [``along_track_m``].  Signed:
  positive while P_{k+1} is ahead of the vessel, negative once the vessel has passed it
  without switching (the failure the along-track re-plan criterion detects; test ``|s|``).
  With addition 5 below, s < 0 only happens on the last segment.

Waypoint switching (ch. 6.2.1): a circle of acceptance of radius ``switch_radius_m`` is put
around the vessel; while P_{k+1} lies inside it (or, addition 5, has been passed) and
P_{k+1} is not the last point, k is advanced.  The loop runs until the lookahead lies
outside the circle, so several nodes of a dense A* path (0.1-0.32 m apart) are skipped in
one update.  Each change of the
lookahead point stamps :attr:`LOSGuidance.lookahead_since_s` (the time-limit re-plan
criterion of ch. 6.7).

Goal (ch. 6.1): reached when the lookahead point is the goal node *and* the vessel is
within ``goal_radius_m`` of it.  Then the command is zero velocity and the heading is held.
The flag latches until :meth:`LOSGuidance.set_path` or :meth:`LOSGuidance.reset` (the
thesis does no position keeping after the goal).

Additions to the thesis (documented decisions)
-----------------------------------------------
1. *Goal approach slow-down*: when the lookahead is the goal and the vessel is within Δ of
   it, ``v = v_d · clip(d / Δ, f_min, 1)`` with d the distance to the goal and
   ``f_min = min_speed_fraction`` (default 0.25) so the vessel does not overshoot the goal
   circle and does not crawl either.
2. *Passed-goal pursuit*: on the last segment, once the vessel is level with or past the
   goal along the path (s <= 0) and still outside the goal circle, the line-following law
   would carry it away for ever; the course then points straight at the goal,
   ``χ_d = atan2(y_g - y, x_g - x)``.
3. *Single-point path* (start == goal): reached at once if within the goal radius, else
   the vessel is driven straight at the point (α_k = direction to the point, e = 0,
   s = distance to it).
4. Consecutive duplicate points are dropped in :meth:`LOSGuidance.set_path` (they have no
   α_k); :attr:`LOSGuidance.path` and the index k refer to the de-duplicated path.
5. *Switching on passing* (``switch_on_pass``, default on): P_{k+1} is also accepted when
   the vessel is level with or past it along the current segment,
   ``(P_{k+1} - p)·(P_{k+1} - P_k) <= 0``.  With the circle alone a vessel that is more than
   the circle radius off the path (an offset start, a DW evasion) never gets P_{k+1} into
   its circle, converges onto the extension of segment k and leaves the path - the failure
   that ch. 6.7's along-track criterion exists to catch.  With this test the lookahead keeps
   ahead of the vessel's projection and the segments still pass one at a time, so no part
   of the path is skipped.  ``switch_on_pass=False`` restores the thesis' mechanism.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from console.config import LOSConfig
from console.gnc.angles import ssa

__all__ = ["LOSOutput", "LOSGuidance"]

_DUPLICATE_TOL_M = 1e-9


@numba.njit(cache=True)
def _walk(path, k, left):
    """The point ``left`` metres along ``path`` from P_k, clamped to the last point:
    :meth:`LOSGuidance.carrot`'s walk over the segments, bit for bit the array expressions
    it replaced (``seg = P_{i+1} - P_i``, ``L = hypot(seg)``, ``P_i + seg·(left / L)`` where
    ``left <= L`` and ``L > 0``, else ``left -= L`` and on)."""
    last = path.shape[0] - 1
    i = k
    while i < last:
        s0 = path[i + 1, 0] - path[i, 0]
        s1 = path[i + 1, 1] - path[i, 1]
        L = math.hypot(s0, s1)
        if left <= L and L > 0:
            f = left / L
            return path[i, 0] + s0 * f, path[i, 1] + s1 * f
        left -= L
        i += 1
    return path[last, 0], path[last, 1]


def _clip(v: float, hi: float) -> float:
    """``float(np.clip(v, 0.0, hi))`` for ``hi > 0``: for a non-zero, non-NaN ``v`` every
    clip gives ``v``, 0.0 or ``hi``; a zero (whose sign numpy's versions treat apart) or a
    NaN goes to numpy itself."""
    if v > 0.0:
        return v if v < hi else hi
    if v < 0.0:
        return 0.0
    return float(np.clip(v, 0.0, hi))


_WARM = [False]


def warmup() -> None:
    """Compile (or load from numba's disk cache) :func:`_walk`; the first
    :class:`LOSGuidance` of a process does it."""
    if not _WARM[0]:
        _WARM[0] = True
        _walk(_frozen(np.array([[0.0, 0.0], [1.0, 0.0]])), 0, 0.5)  # paths are read-only


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class LOSOutput:
    """One LOS guidance result (immutable snapshot; arrays are read-only)."""

    velocity_xy: np.ndarray
    """(2,) desired world velocity V_xyd (eq. 6.9) [m/s]; zeros once the goal is reached."""
    chi_d: float
    """Desired course χ_d (eq. 6.1/6.8) [rad], wrapped with ssa."""
    heading_d: float
    """Desired heading ψ_d to hold [rad]."""
    cross_track_m: float
    """e = -(x - x_k) sin α_k + (y - y_k) cos α_k (eq. 6.6 with DESIGN §6's sign) [m]."""
    along_track_m: float
    """s: path-relative distance from the vessel to the lookahead point P_{k+1} (ch. 6.7)
    [m]; negative once the vessel has passed P_{k+1}."""
    index: int
    """k: index of the current segment's start point into :attr:`LOSGuidance.path`."""
    lookahead: np.ndarray
    """(2,) the lookahead point P_{k+1} [m] (the single point of a one-point path)."""
    reached: bool
    """True once the goal is reached (latched)."""
    alpha_k: float = 0.0
    """Path angle α_k (eq. 6.2) of the current segment [rad] (extra field)."""


class LOSGuidance:
    """Lookahead LOS steering with circle-of-acceptance switching (ch. 6.2, 6.2.1).

    Parameters come from :class:`console.config.LOSConfig`: Δ = ``lookahead_m``, circle of
    acceptance = ``switch_radius_m``, goal circle = ``goal_radius_m``, v_d = ``speed_mps``,
    ψ_d = ``heading_rad``.  Not yet in the config: ``min_speed_fraction``, the floor of the
    goal-approach slow-down (addition 1 of the module docstring), and ``switch_on_pass``
    (addition 5; ``False`` gives the thesis' circle-only switching).
    """

    def __init__(
        self, cfg: LOSConfig, *, min_speed_fraction: float = 0.25, switch_on_pass: bool = True
    ) -> None:
        # cfg is validated by console.config (lookahead_m > 0, radii >= 0)
        if not 0.0 <= min_speed_fraction <= 1.0:
            raise ValueError(f"min_speed_fraction must be in [0, 1], got {min_speed_fraction}")
        self.cfg = cfg
        self.min_speed_fraction = float(min_speed_fraction)
        self.switch_on_pass = bool(switch_on_pass)
        warmup()
        self._path: np.ndarray | None = None
        self._k = 0
        self._since = 0.0
        self._reached = False

    # ------------------------------------------------------------------ state
    def set_path(self, points: np.ndarray, t: float = 0.0) -> None:
        """Follow a new path of world waypoints ``points`` (n, 2), n >= 1 [m].

        Resets k to 0 and the goal flag; the lookahead point counts as changed at ``t`` [s].
        """
        p = np.asarray(points, dtype=float)
        if p.ndim == 1 and p.shape == (2,):
            p = p[None, :]
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
            raise ValueError(f"path must have shape (n >= 1, 2), got {np.shape(points)}")
        if not np.all(np.isfinite(p)):
            raise ValueError("path contains non-finite coordinates")
        keep = np.ones(len(p), dtype=bool)
        if len(p) > 1:
            keep[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) > _DUPLICATE_TOL_M
        self._path = _frozen(p[keep])
        self._k = 0
        self._since = float(t)
        self._reached = False

    def skip_to(self, k: int, t: float) -> None:
        """Make segment ``k`` the current one (never backwards; a mission waypoint reached
        within its own acceptance radius, console/gnc/mission.py)."""
        if self._path is None:
            return
        k = min(max(int(k), self._k), max(0, len(self._path) - 2))
        if k != self._k:
            self._k = k
            self._since = float(t)

    def reset(self) -> None:
        """Forget the path: back to the idle state of a fresh instance."""
        self._path = None
        self._k = 0
        self._since = 0.0
        self._reached = False

    @property
    def path(self) -> np.ndarray | None:
        """The (de-duplicated, read-only) path being followed, or None."""
        return self._path

    @property
    def index(self) -> int:
        """k, the start index of the current segment."""
        return self._k

    @property
    def lookahead_since_s(self) -> float:
        """Time [s] at which the lookahead point last changed (ch. 6.7 time limit)."""
        return self._since

    @property
    def reached(self) -> bool:
        return self._reached

    def carrot(self, position: np.ndarray, distance_m: float) -> np.ndarray:
        """The point ``distance_m`` ahead along the path from the projection of ``position``
        onto the current segment (clamped to the goal).  The local planner aims its
        trajectories' tips at it (the LOS target seen from the predicted tip)."""
        path = self._path
        if path is None:
            raise RuntimeError("no path set")
        last = len(path) - 1
        if last == 0:
            return path[0].copy()
        k = min(self._k, last - 1)
        a, b = path[k], path[k + 1]
        seg = b - a
        L = float(np.hypot(seg[0], seg[1]))
        s = 0.0 if L == 0 else _clip(float(np.dot(np.asarray(position) - a, seg) / L), L)
        left = float(distance_m) + s  # measured from P_k
        x, y = _walk(path, k, left)
        return np.array([x, y])

    def _switch(self, path: np.ndarray, pos: np.ndarray, r_switch: float) -> bool:
        """Switching test for P_{k+1}: inside the circle of acceptance (ch. 6.2.1) or,
        with ``switch_on_pass``, already passed along the segment (addition 5)."""
        k = self._k
        to_next = path[k + 1] - pos
        if to_next[0] * to_next[0] + to_next[1] * to_next[1] <= r_switch * r_switch:
            return True
        if self.switch_on_pass:
            seg = path[k + 1] - path[k]
            return bool(to_next[0] * seg[0] + to_next[1] * seg[1] <= 0.0)
        return False

    # ------------------------------------------------------------------ update
    def update(
        self, position: np.ndarray, t: float, speed_mps: float | None = None
    ) -> LOSOutput:
        """One guidance step for vessel world position ``position`` = [x, y] [m] at ``t`` [s].

        ``speed_mps`` overrides v_d of eq. 6.9 for this call (e.g. the DW's speed choice).
        Raises RuntimeError if no path is set.
        """
        if self._path is None:
            raise RuntimeError("LOSGuidance.update called without a path (call set_path)")
        pos = np.asarray(position, dtype=float).reshape(2)
        v_d = self.cfg.speed_mps if speed_mps is None else float(speed_mps)
        if not (math.isfinite(v_d) and v_d >= 0):
            raise ValueError(f"speed_mps must be finite and >= 0, got {speed_mps}")
        path = self._path
        n = len(path)
        last = n - 1
        r_switch = self.cfg.switch_radius_m
        delta = self.cfg.lookahead_m

        # Waypoint switching, ch. 6.2.1: skip every node that is inside the circle.
        if not self._reached and n > 1:
            k0 = self._k
            while self._k + 1 < last and self._switch(path, pos, r_switch):
                self._k += 1
            if self._k != k0:
                self._since = float(t)

        k = self._k
        j = min(k + 1, last)  # lookahead index
        p_la = path[j]
        # (floats: the same IEEE operations as on the 2-vectors, element by element)
        px, py = pos.tolist()
        lx, ly = p_la.tolist()
        to0, to1 = lx - px, ly - py  # P_{k+1} - p
        dist_la = float(np.hypot(to0, to1))

        if n == 1:
            alpha = math.atan2(to1, to0) if dist_la > 0 else self.cfg.heading_rad
            e = 0.0
            s = dist_la
        else:
            ax, ay = path[k].tolist()
            bx, by = path[k + 1].tolist()
            alpha = math.atan2(by - ay, bx - ax)
            ca, sa = math.cos(alpha), math.sin(alpha)
            r0, r1 = px - ax, py - ay  # p - P_k
            e = -r0 * sa + r1 * ca  # eq. 6.6 with DESIGN §6's sign
            s = to0 * ca + to1 * sa  # ch. 6.7: vessel -> P_{k+1} along the path

        la_is_goal = j == last
        if la_is_goal and dist_la <= self.cfg.goal_radius_m:
            self._reached = True

        if n == 1 or (la_is_goal and s <= 0.0):
            # Single point / passed the goal: head straight for it (additions 2, 3).
            chi = math.atan2(to1, to0) if dist_la > 0 else alpha
        else:
            chi = alpha + math.atan(-e / delta)  # eq. 6.1, 6.3, 6.8
        chi = ssa(chi)

        if self._reached:
            vel = np.zeros(2)
        else:
            speed = v_d
            if la_is_goal and dist_la < delta:  # goal-approach slow-down (addition 1)
                speed = v_d * min(1.0, max(self.min_speed_fraction, dist_la / delta))
            vel = speed * np.array([math.cos(chi), math.sin(chi)])  # eq. 6.9

        return LOSOutput(
            velocity_xy=_frozen(vel),
            chi_d=float(chi),
            heading_d=float(self.cfg.heading_rad),
            cross_track_m=float(e),
            along_track_m=float(s),
            index=int(k),
            lookahead=_frozen(p_la),
            reached=bool(self._reached),
            alpha_k=float(ssa(alpha)),
        )
