"""The thesis' modified Dynamic Window (ch. 3.2, 6.3, eq. 6.10-6.21, table D.1; DESIGN.md §4).

The C/S Saucer is fully actuated and steered by a world-frame velocity command, so the
window lives in world velocities ``(v_x, v_y)`` rather than in (surge, yaw rate).

One evaluation, step by step
----------------------------
1. *Candidates* (eq. 6.17, first part): constant accelerations ``a_can`` on an
   ``accel_steps x accel_steps`` grid over ``[-a_max, a_max]^2``; only those with
   ``|a| <= a_max`` are kept, (0, 0) among them (:func:`candidate_accelerations`).
2. *Trajectories* (eq. 6.10-6.11): ``V(t) = V̂ + a t`` for ``t <= T_a`` (the acceleration
   phase, ``accel_phase_s``), then the constant candidate velocity ``v_c = V̂ + a T_a`` for
   ``const_phase_s`` (evaluated by the distance function), then for ``extension_s`` more
   (checked only for intersections).  Positions are sampled every ``step_s``; the position
   is the exact integral of V(t) (the thesis' Riemann sum of eq. 6.11 with the step -> 0),
   so ``trajectories[:, k]`` is the position at ``t = k * step_s``.
3. *Distance function* (eq. 6.12-6.15): at the current position (index 0), the mid point
   (``mid_index``, halfway to the end point) and the end point (``end_index``, end of the
   constant-velocity phase), over a square search area of ``search_cells`` cells a side
   centred at the point:

   * ``d_t`` = distance to the nearest occupied cell centre in the area;
   * ``d_v`` = the same over the quadrant(s) :func:`quadrant_mask` picks for the predicted
     velocity at that point (``V̂`` at index 0, ``V(t_mid)`` at the mid point, ``v_c`` at the
     end point);
   * both are ``h = search_cells / 2 * res`` when the area holds no obstacle ("a constant
     that approximately corresponds to the maximum achievable distance in the search
     area"), and capped at ``h`` otherwise, so an obstacle in a corner of the square never
     scores better than no obstacle at all;
   * ``dist = w_v d_v + w_t d_t - r_hull`` (eq. 6.14, hull radius subtracted), and the
     candidate's ``dist`` is the minimum over the three points (the thesis' "weighted
     minimum distance along the path" and "from the current vessel position").

   ``d_v`` and ``d_t`` in the result are the minima over the same points.
4. *Admissible set* ``V_r = V_s ∩ V_a ∩ V_d`` (eq. 3.8):

   * dynamic window (eq. 6.17): ``|a| <= a_max`` and ``|v_c| <= offset_factor * v_d`` -
     the 0.8 offset of ch. 6.3.4 compensating the P controller's steady-state offset;
   * safe speed (eq. 6.16): ``|v_x|, |v_y| <= sqrt(2 max(dist, 0) V̇_b)`` with ``v_c``;
   * no intersection: no trajectory sample, and no cell any segment between two samples
     passes through (exact grid traversal, corner crossings touching both side cells), is
     blocked in the locally inflated map or lies outside the grid, over both extensions.

5. *Score* (eq. 6.18-6.19): ``G = α heading + β(dist) dist + γ speed`` with
   ``heading = 180 - θ`` [deg], θ the angle between ``v_c`` (the velocity at the tip) and
   the direction from the tip (the end point) to the LOS target, ``speed = |v_c|`` and the
   step function β of eq. 6.19; past the thesis, ``- colregs_weight * violation``.  Each
   term is a named :class:`Critic` (:data:`CRITICS`: ``heading``, ``distance``,
   ``velocity``, ``colregs``); ``DWResult.terms[name]`` holds its per-candidate value,
   ``DWResult.weights[name]`` its weight, and ``G = DWResult.total`` is
   :func:`weighted_sum` of the two for every candidate, admissible or not.
   ``DWResult.score`` is G where admissible and ``-inf`` elsewhere (the admissible mask is
   kept apart from every term).  The admissible candidate with the highest G wins (the
   lowest index on a tie); its velocity divided by ``offset_factor`` is the command.  With
   no admissible candidate the command is zero (brake / hold).

Decisions where the thesis is silent (documented here, DESIGN.md §4)
---------------------------------------------------------------------
* Phase lengths are rounded to whole steps (``n = max(1, round(T / step_s))`` for the
  acceleration phase, ``round`` for the other two); the window uses the rounded ``T_a``.
* Quadrants are closed: an obstacle exactly on an axis through the point counts in both
  quadrants that share that axis.
* θ is 90° (heading = 90, neutral) for a zero candidate velocity, and 0° when the tip is
  on the target.
* A negative ``dist`` (hull overlapping an obstacle) leaves only ``v_c = 0`` safe in
  eq. 6.16 (the square root is taken of ``max(dist, 0)``); it still enters G as it is.

The distance and intersection kernels are compiled with numba (``cache=True``); call
:func:`warmup` once before timing anything.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from console.config import DWConfig
from console.gnc.angles import ssa

__all__ = [
    "REASON_OK",
    "REASON_WINDOW",
    "REASON_CLEARANCE",
    "REASON_INTERSECTS",
    "REASON_APPROACHING",
    "REASON_NAMES",
    "CRITICS",
    "Critic",
    "CriticInputs",
    "DWResult",
    "DynamicWindow",
    "weighted_sum",
    "candidate_accelerations",
    "quadrant_mask",
    "beta",
    "warmup",
]

REASON_OK = 0
"""Admissible."""
REASON_WINDOW = 1
"""Outside the dynamic window (eq. 6.17): |a| > a_max or |v| > offset_factor * v_d."""
REASON_CLEARANCE = 2
"""Too fast for its clearance (eq. 6.16)."""
REASON_INTERSECTS = 3
"""The trajectory (both extensions included) crosses a blocked cell or leaves the grid."""
REASON_APPROACHING = 4
"""Escape mode only: the trajectory gets closer to an obstacle than the vessel already is."""
RULE_NONE = 0
"""No COLREGS constraint for this mover (also: overtaking / being overtaken — keep clear)."""
RULE_GIVE_WAY = 1
"""Head-on (rule 14) or crossing give-way (rules 15-16): pass astern, target to port."""
RULE_STAND_ON = 2
"""Crossing stand-on (rule 17a): keep course and speed."""
RULE_HEAD_ON = 3
"""Head-on (rule 14): alter course to starboard, pass port to port (side only)."""
RULE_STAND_ON_ACT = 4
"""Stand-on vessel that must act (rule 17(b), (c)): do not cross ahead of the target and do
not alter course to port (for a target on the port side): in practice, slow down."""
REASON_NAMES = ("ok", "outside window", "too fast for clearance", "intersects", "approaching")
"""``REASON_NAMES[code]``; the first failing check in this order gives the code."""

_TOL = 1e-9


# --------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------

_EVADE_THREAT_M = 1.0
"""The evasive fallback only acts when braking would leave a tracked obstacle nearer than
this (predicted, over the horizon): a window that closed for a static reason still brakes."""
_EVADE_TTC_GAIN_S = 0.2
"""An evasive move that puts the first predicted contact this much later than braking is
taken even when both end in contact within the horizon (it buys time to get clear)."""

@dataclass(frozen=True, eq=False)
class DWResult:
    """Every candidate of one evaluation, its score parts, and the choice."""

    accelerations: np.ndarray
    """(N, 2) candidate accelerations a_can [m/s^2]."""
    velocities: np.ndarray
    """(N, 2) candidate velocities v_c = V̂ + a T_a (end of the acceleration phase) [m/s]."""
    trajectories: np.ndarray
    """(N, T, 2) predicted positions at t = k * step_s, T = 1 + n_accel + n_const + n_ext."""
    n_accel: int
    """Steps of the acceleration phase."""
    n_const: int
    """Steps of the constant-velocity phase evaluated by the distance function."""
    n_ext: int
    """Steps of the second extension (intersection check only)."""
    mid_index: int
    """Trajectory index of the mid point (``end_index // 2``)."""
    end_index: int
    """Trajectory index of the end point (``n_accel + n_const``), the "tip"."""
    d_v: np.ndarray
    """(N,) min over the evaluated points of the velocity-direction distance [m]."""
    d_t: np.ndarray
    """(N,) min over the evaluated points of the all-quadrant distance [m]."""
    dist: np.ndarray
    """(N,) min over the evaluated points of w_v d_v + w_t d_t - r_hull (eq. 6.14) [m]; the
    current position included: used for admissibility (eq. 6.16)."""
    dist_path: np.ndarray
    """(N,) the same over the trajectory's own points (mid and end) only: used in the score
    (eq. 6.18-6.19), so that near an obstacle the candidates that move away score higher."""
    dist_moving: np.ndarray
    """(N,) predicted clearance to the tracked moving obstacles over the trajectory's own
    points (min over movers and over t = step_s ... tip, hull and mover radius subtracted)
    [m]; +inf without movers.  Already folded into ``dist_path`` (the minimum of the two):
    the "prediction" is an input of the distance critic, not an additive term."""
    beta: np.ndarray
    """(N,) β(dist_path) (eq. 6.19)."""
    terms: dict[str, np.ndarray]
    """Per-critic (N,) values, in :data:`CRITICS` order: ``heading`` 180 - θ [deg],
    ``distance`` β(dist_path) dist_path [score units], ``velocity`` |v_c| [m/s], ``colregs``
    -violation in [-1, 0] (zeros without COLREGS rules)."""
    weights: dict[str, float]
    """Weight of each critic (same keys): α, 1, γ, ``colregs_weight`` (0 when off)."""
    total: np.ndarray
    """(N,) G (eq. 6.18) = Σ_k weights[k] terms[k] (:func:`weighted_sum`) for *every*
    candidate, admissible or not."""
    score: np.ndarray
    """(N,) ``total`` where admissible, -inf elsewhere: what the choice maximises."""
    in_window: np.ndarray
    """(N,) bool, eq. 6.17."""
    safe_speed: np.ndarray
    """(N,) bool, eq. 6.16."""
    intersects: np.ndarray
    """(N,) bool, the trajectory crosses a blocked cell or leaves the grid."""
    admissible: np.ndarray
    """(N,) bool, in_window & safe_speed & ~intersects."""
    reason: np.ndarray
    """(N,) int8 REASON_* codes."""
    best: int
    """Index of the chosen candidate; -1 when none is admissible."""
    command: np.ndarray
    """(2,) world velocity command velocities[best] / offset_factor; zeros when best == -1."""
    fallback: str = ""
    """When no candidate is admissible: ``"evade"`` (``best`` is the reachable candidate with
    the most predicted clearance to the tracked obstacles, not an admissible one) or
    ``"brake"``; "" when one was admissible."""
    fallback_clearance_m: float = float("nan")
    """Predicted clearance to the tracked obstacles over the horizon of the evasive choice."""
    brake_clearance_m: float = float("nan")
    """The same for braking (the slowest reachable candidate), for the event log."""
    speed_cap: np.ndarray | None = None
    """(N,) the lowest speed-limit zone cap [m/s] along each candidate's trajectory (inf
    where it touches none; console/gnc/zones.py); None without speed-limit zones. A
    candidate faster than ``offset_factor`` times it is outside the window."""

    @property
    def n_candidates(self) -> int:
        return int(self.accelerations.shape[0])

    @property
    def heading_deg(self) -> np.ndarray:
        """(N,) 180 - θ [deg]: the ``heading`` critic's values."""
        return self.terms["heading"]

    @property
    def speed(self) -> np.ndarray:
        """(N,) |v_c| [m/s]: the ``velocity`` critic's values."""
        return self.terms["velocity"]

    def weighted_terms(self) -> dict[str, np.ndarray]:
        """weights[k] * terms[k] per critic: the parts that add up to ``total``."""
        return {k: self.weights[k] * v for k, v in self.terms.items()}

    def chosen_trajectory(self) -> np.ndarray | None:
        """(T, 2) trajectory of the chosen candidate, or None when none was admissible."""
        if self.best < 0:
            return None
        return self.trajectories[self.best]


# --------------------------------------------------------------------------------------
# Pieces
# --------------------------------------------------------------------------------------
def candidate_accelerations(cfg: DWConfig) -> np.ndarray:
    """(N, 2) accelerations of the grid ``accel_steps^2`` over [-a_max, a_max]^2 with
    ``|a| <= a_max`` (eq. 6.17, first part).  (0, 0) is always one of them."""
    n = int(cfg.accel_steps)  # >= 3: bounded in console.config
    a_max = float(cfg.accel_max_mps2)
    k = np.arange(n) - (n - 1) / 2.0                 # symmetric integer/half-integer steps
    unit = k / ((n - 1) / 2.0)                        # in [-1, 1]
    ax, ay = np.meshgrid(unit, unit, indexing="ij")
    keep = ax * ax + ay * ay <= 1.0 + _TOL
    acc = np.stack([ax[keep], ay[keep]], axis=1) * a_max
    if not np.any(np.all(acc == 0.0, axis=1)):      # even accel_steps: no grid point at 0
        acc = np.vstack([acc, np.zeros((1, 2))])
    return np.ascontiguousarray(acc)


def quadrant_mask(vx, vy, c_i: float) -> np.ndarray:
    """Quadrants searched for d_v (eq. 6.12-6.13, fig. 6.5), bool array (..., 4).

    Order Q1 (+x, +y), Q2 (-x, +y), Q3 (-x, -y), Q4 (+x, -y).  One quadrant,
    (sign v_x, sign v_y), when ``|v_x| >= C_i |v|`` and ``|v_y| >= C_i |v|``; otherwise the
    two in front along the dominant axis (``|v_x| >= |v_y|``: the two with sign x = sign v_x,
    else the two with sign y = sign v_y); all four for v = 0.
    """
    vx = np.asarray(vx, dtype=float)
    vy = np.asarray(vy, dtype=float)
    vx, vy = np.broadcast_arrays(vx, vy)
    ax, ay = np.abs(vx), np.abs(vy)
    speed = np.hypot(vx, vy)
    zero = speed == 0.0
    lim = c_i * speed
    one = (ax >= lim) & (ay >= lim) & ~zero
    px, py = vx >= 0.0, vy >= 0.0                     # direction signs (0 counts as +)
    x_dom = ax >= ay
    # per quadrant: (sign x of the quadrant, sign y of the quadrant)
    qx = np.array([True, False, False, True])
    qy = np.array([True, True, False, False])
    px4, py4 = px[..., None], py[..., None]
    match_x = px4 == qx
    match_y = py4 == qy
    single = match_x & match_y
    double = np.where(x_dom[..., None], match_x, match_y)
    out = np.where(one[..., None], single, double)
    out = out | zero[..., None]
    return out


@njit(cache=True)
def _quadrant_kernel(vx, vy, c_i):
    """:func:`quadrant_mask` of 1-D ``vx``, ``vy`` (the same comparisons, element by element)."""
    n = vx.shape[0]
    out = np.zeros((n, 4), dtype=np.bool_)
    for i in range(n):
        ax = abs(vx[i])
        ay = abs(vy[i])
        speed = np.hypot(vx[i], vy[i])
        if speed == 0.0:
            out[i, :] = True
            continue
        lim = c_i * speed
        px = vx[i] >= 0.0
        py = vy[i] >= 0.0
        for q in range(4):
            mx = px == (q == 0 or q == 3)   # Q1, Q4: +x
            my = py == (q == 0 or q == 1)   # Q1, Q2: +y
            if ax >= lim and ay >= lim:
                out[i, q] = mx and my
            elif ax >= ay:
                out[i, q] = mx
            else:
                out[i, q] = my
    return out


@njit(cache=True)
def _mover_centres(mv, t):
    """(K, T) x and y of each mover's centre at the times ``t`` (constant velocity)."""
    k_n, nt = mv.shape[0], t.shape[0]
    cx = np.empty((k_n, nt))
    cy = np.empty((k_n, nt))
    for k in range(k_n):
        for j in range(nt):
            cx[k, j] = mv[k, 0] + mv[k, 2] * t[j]
            cy[k, j] = mv[k, 1] + mv[k, 3] * t[j]
    return cx, cy


@njit(cache=True)
def _mover_clearance_kernel(traj, mv, t, hull):
    """:meth:`DynamicWindow._mover_clearance`, element by element (the same floats)."""
    n, nt = traj.shape[0], traj.shape[1]
    k_n = mv.shape[0]
    cx, cy = _mover_centres(mv, t)
    out = np.empty((n, k_n, nt))
    for i in range(n):
        for k in range(k_n):
            r = mv[k, 4]
            for j in range(nt):
                out[i, k, j] = np.hypot(traj[i, j, 0] - cx[k, j], traj[i, j, 1] - cy[k, j]) - r - hull
    return out


@njit(cache=True)
def _mover_terms_kernel(traj, mv, t, hull, margin, upto, hit, d_path, d_now):
    """:meth:`DynamicWindow._mover_terms` from the same floats as
    :func:`_mover_clearance_kernel`, ``d = hypot(p - c) - r - hull``, evaluating ``hypot``
    only where it can matter. Returns False (nothing written that counts) when an input is
    not finite.

    Exact, not approximate: ``s2 = dx² + dy²`` and ``hypot`` are each within a few ulps of
    the true distance, so (1) a point with ``s2 > (margin + r + hull + 1e-6)² (1 + 1e-9)``
    has ``d >= margin``, and (2) the smallest ``hypot`` over a point's times is among the times
    whose ``s2`` is within a factor 1 + 1e-9 of the smallest ``s2``; ``(h - r) - hull`` is
    monotone in ``h``, so the smallest d is that of the smallest h. The minimum of finite
    floats does not depend on the order."""
    n, nt = traj.shape[0], traj.shape[1]
    k_n = mv.shape[0]
    for k in range(k_n):
        for c in range(5):
            if not np.isfinite(mv[k, c]):
                return False
    for i in range(n):
        for j in range(nt):
            if not (np.isfinite(traj[i, j, 0]) and np.isfinite(traj[i, j, 1])):
                return False
    cx, cy = _mover_centres(mv, t)
    s2 = np.empty(nt)
    for i in range(n):
        best_path = np.inf
        best_now = np.inf
        for k in range(k_n):
            r = mv[k, 4]
            thr = margin + r + hull + 1e-6
            thr2 = thr * thr * (1.0 + 1e-9)
            lo = np.inf
            for j in range(nt):
                dx = traj[i, j, 0] - cx[k, j]
                dy = traj[i, j, 1] - cy[k, j]
                q = dx * dx + dy * dy
                s2[j] = q
                if j >= 1 and j < upto and q < lo:
                    lo = q
                if not hit[i] and thr > 0.0 and q <= thr2:
                    if np.hypot(dx, dy) - r - hull < margin:
                        hit[i] = True
            now = np.hypot(traj[i, 0, 0] - cx[k, 0], traj[i, 0, 1] - cy[k, 0]) - r - hull
            if now < best_now:
                best_now = now
            if upto > 1:
                cut = lo * (1.0 + 1e-9) + 1e-300
                h_min = np.inf
                for j in range(1, min(upto, nt)):
                    if s2[j] <= cut:
                        h = np.hypot(traj[i, j, 0] - cx[k, j], traj[i, j, 1] - cy[k, j])
                        if h < h_min:
                            h_min = h
                dk = h_min - r - hull
            else:
                dk = now
            if dk < best_path:
                best_path = dk
        d_path[i] = best_path
        d_now[i] = best_now
    return True


_WARM = [False]


def beta(dist, cfg: DWConfig) -> np.ndarray:
    """β(dist) of eq. 6.19: β_1 for dist <= d_b, else β_1 d_b / dist + β_2."""
    d = np.asarray(dist, dtype=float)
    d_b = float(cfg.d_b_m)
    if d.ndim == 1:  # the DW's (N,): one compiled pass, the same floats
        out = np.empty(d.shape[0])
        _beta_kernel(np.ascontiguousarray(d), d_b, float(cfg.beta1), float(cfg.beta1 * d_b),
                     float(cfg.beta2), out)
        return out
    with np.errstate(divide="ignore", invalid="ignore"):
        far = cfg.beta1 * d_b / d + cfg.beta2
    return np.where(d <= d_b, float(cfg.beta1), far)


@njit(cache=True, error_model="numpy")
def _beta_kernel(d, d_b, b1, b1_db, b2, out):
    """:func:`beta`'s ``where(d <= d_b, β_1, (β_1 d_b) / d + β_2)`` element by element
    (numpy's error model: d = 0 gives inf, as the array expression)."""
    for i in range(d.shape[0]):
        x = d[i]
        out[i] = b1 if x <= d_b else b1_db / x + b2


# --------------------------------------------------------------------------------------
# Critics (eq. 6.18-6.19; past the thesis: COLREGS)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CriticInputs:
    """What the critics read, one row per candidate."""

    velocities: np.ndarray
    """(N, 2) v_c [m/s]."""
    speed: np.ndarray
    """(N,) |v_c| [m/s]."""
    tips: np.ndarray
    """(N, 2) end points (``end_index``) [m]."""
    target: np.ndarray
    """(2,) LOS target [m]."""
    dist_path: np.ndarray
    """(N,) distance over the trajectory's own points, movers included [m]."""
    beta: np.ndarray
    """(N,) β(dist_path) (eq. 6.19)."""
    colregs_violation: np.ndarray
    """(N,) in [0, 1] (:meth:`DynamicWindow._colregs_violation`); zeros without rules."""


@dataclass(frozen=True)
class Critic:
    """One named objective term: per-candidate values (higher is better) and a weight."""

    name: str
    unit: str
    equation: str
    weight: Callable[[DWConfig], float]
    values: Callable[[CriticInputs], np.ndarray]


def _heading_values(c: CriticInputs) -> np.ndarray:
    """180 - θ [deg]: θ between v_c and the direction from the tip to the target; 90 for
    v_c = 0, θ = 0 with the tip on the target."""
    to_t = c.target - c.tips
    v = c.velocities
    ang = ssa(np.arctan2(to_t[:, 1], to_t[:, 0]) - np.arctan2(v[:, 1], v[:, 0]))
    theta = np.degrees(np.abs(ang))
    theta = np.where(np.hypot(to_t[:, 0], to_t[:, 1]) <= _TOL, 0.0, theta)
    theta = np.where(c.speed <= _TOL, 90.0, theta)
    return 180.0 - theta


CRITICS: tuple[Critic, ...] = (
    Critic("heading", "deg", "eq. 6.18, α·(180 - θ)", lambda cfg: cfg.alpha, _heading_values),
    # β of eq. 6.19 depends on the candidate's own dist: it is part of the value, weight 1
    Critic("distance", "score (β [1/m] · dist [m])", "eq. 6.18-6.19, β(dist)·dist",
           lambda cfg: 1.0, lambda c: c.beta * c.dist_path),
    Critic("velocity", "m/s", "eq. 6.18, γ·|v_c|", lambda cfg: cfg.gamma, lambda c: c.speed),
    Critic("colregs", "1", "past the thesis (docs/colregs.md), -colregs_weight·violation",
           lambda cfg: cfg.colregs_weight if cfg.colregs else 0.0,
           lambda c: -c.colregs_violation),
)
"""The score's terms, in summation order (the order of eq. 6.18)."""


def weighted_sum(terms: Mapping[str, np.ndarray], weights: Mapping[str, float]) -> np.ndarray:
    """Σ_k weights[k] terms[k], added in the order of ``terms`` (G of eq. 6.18)."""
    total = None
    for name, values in terms.items():
        part = weights[name] * values
        total = part if total is None else total + part
    if total is None:
        raise ValueError("no critic terms")
    return total


# --------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _distance_kernel(px, py, qmask, obx, oby, rows, ox, i0, res, half, out_dt, out_dv):
    """Nearest obstacle centre within the square ±half of each point: all / masked quadrants.

    The obstacles are the window's cells in C order (:func:`_obstacle_centres`);
    ``rows[r]:rows[r + 1]`` are those of grid row ``i0 + r``. A point looks only at the rows
    within ``half`` (one row more each side) and applies the same ±half test to each
    obstacle there, so it takes the minimum over the same set as a pass over all of them:
    the same floats (a minimum does not depend on the order)."""
    m_pts = px.shape[0]
    n_rows = rows.shape[0] - 1
    h2 = half * half
    for m in range(m_pts):
        x = px[m]
        y = py[m]
        q1 = qmask[m, 0]
        q2 = qmask[m, 1]
        q3 = qmask[m, 2]
        q4 = qmask[m, 3]
        dt2 = h2
        dv2 = h2
        if np.isfinite(x) and np.isfinite(y):
            r0 = int(math.floor((x - half - ox) / res)) - i0 - 1
            r1 = int(math.floor((x + half - ox) / res)) - i0 + 1
            k0 = rows[min(max(r0, 0), n_rows)]
            k1 = rows[min(max(r1 + 1, 0), n_rows)]
        else:  # NaN: every test below is False, as over all obstacles
            k0 = 0
            k1 = 0
        for k in range(k0, k1):
            dx = obx[k] - x
            if dx > half or dx < -half:
                continue
            dy = oby[k] - y
            if dy > half or dy < -half:
                continue
            d2 = dx * dx + dy * dy
            if d2 < dt2:
                dt2 = d2
            if d2 < dv2:
                if ((q1 and dx >= 0.0 and dy >= 0.0) or (q2 and dx <= 0.0 and dy >= 0.0)
                        or (q3 and dx <= 0.0 and dy <= 0.0)
                        or (q4 and dx >= 0.0 and dy <= 0.0)):
                    dv2 = d2
        out_dt[m] = math.sqrt(dt2)
        out_dv[m] = math.sqrt(dv2)


@njit(cache=True)
def _predict_kernel(acc, gain, t, p0x, p0y, v0x, v0y, traj):
    """``traj[n, j, c] = acc[n, c] · gain[j] + (p0[c] + v0[c] · t[j])``: the numpy
    expressions of :meth:`DynamicWindow.predict`, element by element."""
    nt = t.shape[0]
    bx = np.empty(nt)
    by = np.empty(nt)
    for j in range(nt):
        bx[j] = p0x + v0x * t[j]
        by[j] = p0y + v0y * t[j]
    for n in range(acc.shape[0]):
        ax = acc[n, 0]
        ay = acc[n, 1]
        for j in range(nt):
            traj[n, j, 0] = ax * gain[j] + bx[j]
            traj[n, j, 1] = ay * gain[j] + by[j]


@njit(cache=True)
def _obstacle_centres(obs, i0, i1, j0, j1, ox, oy, res):
    """World centres (x, y) of the set cells of ``obs[i0:i1, j0:j1]`` in C order: the
    ``np.nonzero`` of the window and ``o + (ii + (i0 + 0.5)) * res``, operation for
    operation; and where each row's cells start (``rows``, i1 - i0 + 1 offsets)."""
    n = 0
    rows = np.empty(i1 - i0 + 1, dtype=np.int64)
    for i in range(i0, i1):
        rows[i - i0] = n
        for j in range(j0, j1):
            if obs[i, j]:
                n += 1
    rows[i1 - i0] = n
    obx = np.empty(n)
    oby = np.empty(n)
    fi = i0 + 0.5
    fj = j0 + 0.5
    k = 0
    for i in range(i0, i1):
        for j in range(j0, j1):
            if obs[i, j]:
                obx[k] = ox + ((i - i0) + fi) * res
                oby[k] = oy + ((j - j0) + fj) * res
                k += 1
    return obx, oby, rows


@njit(cache=True, inline="always")
def _blocked_at(blocked, ix, iy):
    if ix < 0 or iy < 0 or ix >= blocked.shape[0] or iy >= blocked.shape[1]:
        return True
    return blocked[ix, iy]


@njit(cache=True)
def _segment_hits(blocked, x0, y0, x1, y1):
    """Does the segment (grid units, cell i spans [i, i+1)) touch a blocked/outside cell?"""
    ix = int(math.floor(x0))
    iy = int(math.floor(y0))
    if _blocked_at(blocked, ix, iy):
        return True
    ex = int(math.floor(x1))
    ey = int(math.floor(y1))
    if ex == ix and ey == iy:
        return False
    if _blocked_at(blocked, ex, ey):
        return True
    dx = x1 - x0
    dy = y1 - y0
    inf = np.inf
    if dx > 0.0:
        sx = 1
        tdx = 1.0 / dx
        tmx = (ix + 1.0 - x0) * tdx
    elif dx < 0.0:
        sx = -1
        tdx = -1.0 / dx
        tmx = (x0 - ix) * tdx
    else:
        sx = 0
        tdx = inf
        tmx = inf
    if dy > 0.0:
        sy = 1
        tdy = 1.0 / dy
        tmy = (iy + 1.0 - y0) * tdy
    elif dy < 0.0:
        sy = -1
        tdy = -1.0 / dy
        tmy = (y0 - iy) * tdy
    else:
        sy = 0
        tdy = inf
        tmy = inf
    guard = abs(ex - ix) + abs(ey - iy) + 4
    while guard > 0:
        guard -= 1
        if tmx < tmy:
            if tmx > 1.0:
                break
            ix += sx
            tmx += tdx
        elif tmy < tmx:
            if tmy > 1.0:
                break
            iy += sy
            tmy += tdy
        else:                                        # through a corner: both side cells
            if tmx > 1.0:
                break
            if _blocked_at(blocked, ix + sx, iy) or _blocked_at(blocked, ix, iy + sy):
                return True
            ix += sx
            iy += sy
            tmx += tdx
            tmy += tdy
        if _blocked_at(blocked, ix, iy):
            return True
    return False


@njit(cache=True)
def _intersect_kernel(traj, blocked, ox, oy, res, out):
    """out[n]: does the polyline traj[n] touch a blocked cell or leave the grid?"""
    n_c = traj.shape[0]
    n_t = traj.shape[1]
    nx = blocked.shape[0]
    ny = blocked.shape[1]
    inv = 1.0 / res
    for n in range(n_c):
        gx0 = (traj[n, 0, 0] - ox) * inv
        gy0 = (traj[n, 0, 1] - oy) * inv
        ix0 = int(math.floor(gx0))
        iy0 = int(math.floor(gy0))
        hit = ix0 < 0 or iy0 < 0 or ix0 >= nx or iy0 >= ny or blocked[ix0, iy0]
        k = 1
        while not hit and k < n_t:
            gx1 = (traj[n, k, 0] - ox) * inv
            gy1 = (traj[n, k, 1] - oy) * inv
            ix1 = int(math.floor(gx1))
            iy1 = int(math.floor(gy1))
            if ix1 != ix0 or iy1 != iy0:
                if abs(ix1 - ix0) + abs(iy1 - iy0) == 1:     # into a 4-neighbour: that cell
                    hit = (ix1 < 0 or iy1 < 0 or ix1 >= nx or iy1 >= ny
                           or blocked[ix1, iy1])
                else:                                          # longer step: walk the grid
                    hit = _segment_hits(blocked, gx0, gy0, gx1, gy1)
            gx0 = gx1
            gy0 = gy1
            ix0 = ix1
            iy0 = iy1
            k += 1
        out[n] = hit


# --------------------------------------------------------------------------------------
# The window
# --------------------------------------------------------------------------------------
def _vec2(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (2,) or not (math.isfinite(a[0]) and math.isfinite(a[1])):
        raise ValueError(f"{name} must be 2 finite numbers, got {v!r}")
    return a


class DynamicWindow:
    """The modified DW of ch. 6.3 for one configuration and hull radius.

    The candidate set and the time grid are fixed at construction; :meth:`evaluate` is the
    one call per guidance tick.
    """

    def __init__(self, cfg: DWConfig, hull_radius_m: float):
        if not _WARM[0]:  # the movers' kernel runs only with tracks: load it now, not then
            _mover_clearance_kernel(np.zeros((1, 1, 2)), np.zeros((1, 5)), np.zeros(1), 0.0)
            _mover_terms_kernel(np.zeros((1, 1, 2)), np.zeros((1, 5)), np.zeros(1), 0.0, 0.0, 1,
                                np.zeros(1, dtype=np.bool_), np.zeros(1), np.zeros(1))
            _quadrant_kernel(np.zeros(1), np.zeros(1), 0.5)
            _obstacle_centres(np.zeros((1, 1), dtype=np.bool_), 0, 1, 0, 1, 0.0, 0.0, 1.0)
            _beta_kernel(np.zeros(1), 0.0, 0.0, 0.0, 0.0, np.zeros(1))
            _predict_kernel(np.zeros((1, 2)), np.zeros(1), np.zeros(1), 0.0, 0.0, 0.0, 0.0,
                            np.zeros((1, 1, 2)))
            _WARM[0] = True
        self.cfg = cfg  # console.config bounds it: step_s in [0.01, 0.5], offset_factor (0, 1]
        self.hull_radius_m = float(hull_radius_m)
        self.accelerations = candidate_accelerations(cfg)
        self.accelerations.setflags(write=False)
        dt = float(cfg.step_s)
        self.n_accel = max(1, int(round(cfg.accel_phase_s / dt)))
        self.n_const = max(0, int(round(cfg.const_phase_s / dt)))
        self.n_ext = max(0, int(round(cfg.extension_s / dt)))
        self.end_index = self.n_accel + self.n_const
        self.mid_index = self.end_index // 2
        self.t_accel = self.n_accel * dt
        t = np.arange(1 + self.end_index + self.n_ext) * dt
        tau = np.minimum(t, self.t_accel)              # time spent accelerating
        # p(t) = p0 + V̂ t + a (tau^2 / 2 + T_a (t - tau))
        self._t = t
        self._acc_gain = (0.5 * tau * tau + self.t_accel * (t - tau))[None, :]
        # velocity at the evaluated points (current, mid, end): V̂ + a * min(t, T_a)
        self._eval_tau = tau[[0, self.mid_index, self.end_index]]
        self._half = 0.5 * cfg.search_cells          # in cells; times res in evaluate()
        a_norm = np.hypot(self.accelerations[:, 0], self.accelerations[:, 1])
        self._acc_ok = a_norm <= cfg.accel_max_mps2 * (1.0 + _TOL) + _TOL
        self._ring: dict[int, np.ndarray] = {}

    @property
    def n_candidates(self) -> int:
        return int(self.accelerations.shape[0])

    def candidates(self, velocity, v_lim: float, also: tuple[float, ...] = ()) -> np.ndarray:
        """The thesis' acceleration grid plus, past the thesis, ``edge_candidates``
        accelerations that take V̂ exactly to the window's speed limit ``v_lim`` in evenly
        spaced directions (kept when |a| <= a_max).  Without them the grid's velocity step
        (2 a_max T_a / (steps - 1)) leaves the vessel cruising up to one step below v_lim.
        ``also``: more speed limits to add such candidates for (a speed-limit zone's cap)."""
        k = int(self.cfg.edge_candidates)
        if k <= 0:
            return self.accelerations
        v0 = _vec2("velocity", velocity)
        ring = self._ring.get(k)
        if ring is None:  # the unit directions of the edge candidates, made once per k
            phi = np.arange(k) * (2.0 * math.pi / k)
            ring = self._ring[k] = np.stack([np.cos(phi), np.sin(phi)], axis=1)
        parts = [self.accelerations]
        for lim in (v_lim, *also):
            if lim > 0:
                a = (lim * ring - v0) / self.t_accel
                parts.append(a[np.hypot(a[:, 0], a[:, 1]) <= self.cfg.accel_max_mps2])
        return np.concatenate(parts) if len(parts) > 1 else self.accelerations

    def predict(self, position, velocity, accelerations: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """(velocities (N, 2), trajectories (N, T, 2)) from ``position`` and ``velocity``."""
        p0 = _vec2("position", position)
        v0 = _vec2("velocity", velocity)
        acc = self.accelerations if accelerations is None else accelerations
        traj = np.empty((acc.shape[0], self._t.shape[0], 2))
        _predict_kernel(np.ascontiguousarray(acc, dtype=float), self._acc_gain[0], self._t,
                        float(p0[0]), float(p0[1]), float(v0[0]), float(v0[1]), traj)
        vel = v0 + acc * self.t_accel
        return vel, traj

    def evaluate(self, *, position, velocity, target, desired_speed: float,
                 obstacles: np.ndarray, blocked: np.ndarray | None = None,
                 resolution: float, origin, escape: bool = False,
                 movers: np.ndarray | None = None,
                 mover_rules: np.ndarray | None = None,
                 mover_weights: np.ndarray | None = None,
                 projected: np.ndarray | None = None,
                 speed_cap: np.ndarray | None = None) -> DWResult:
        """Evaluate every candidate and choose one (see the module docstring).

        ``obstacles``: bool [nx, ny] of sensed + known occupied cells (not inflated), used
        by the distance function; ``blocked``: the locally inflated map for the intersection
        check (None -> ``obstacles``).  ``target`` is the LOS lookahead point, ``desired_speed``
        v_d [m/s], ``velocity`` the estimated world velocity V̂.

        ``movers`` (past the thesis, issue 8): (K, 5) tracked moving obstacles [x, y, vx, vy,
        radius] now; each is predicted at constant velocity along every candidate's own time
        axis. A trajectory point closer than hull + radius + ``moving_margin_m`` to the
        obstacle's predicted position at that point's time makes the candidate intersect, and
        the predicted clearance enters ``dist``/``dist_path`` like the static distance.
        ``mover_rules`` (K,) int8 COLREGS action per mover (:data:`RULE_NONE`,
        :data:`RULE_GIVE_WAY` — pass astern, target on own port side —, :data:`RULE_HEAD_ON`
        — target on own port side — and :data:`RULE_STAND_ON` — keep course and speed): a
        candidate that breaks it loses up to ``colregs_weight`` of score (the ``colregs``
        critic, ``DWResult.terms["colregs"]``).
        ``projected``: bool [nx, ny], the movers' projected areas that ``blocked`` includes
        (console/gnc/mapping.py ``set_projected``); the evasive fallback checks its moves
        against ``blocked`` without them (the movers themselves it predicts), else a vessel
        overtaken from astern stands inside its pursuer's projection and every move counts as
        blocked.
        ``speed_cap`` (issue 18 item 3): float [nx, ny], each cell's speed cap [m/s] (inf:
        none; console/gnc/zones.py ``speed_cap_grid``). A candidate whose trajectory (both
        extensions included) touches a capped cell is outside the window when |v_c| >
        ``offset_factor`` · the lowest cap it touches (the same offset as v_d: the command
        v_c / offset_factor stays within the cap); edge candidates are added at that speed.
        """
        cfg = self.cfg
        res = float(resolution)
        if not (np.isfinite(res) and res > 0):
            raise ValueError(f"resolution must be > 0, got {resolution!r}")
        ox, oy = (float(c) for c in origin)
        tgt = _vec2("target", target)
        v_d = float(desired_speed)
        if not (np.isfinite(v_d) and v_d >= 0):
            raise ValueError(f"desired_speed must be >= 0, got {desired_speed!r}")
        obs = np.asarray(obstacles)
        if obs.ndim != 2:
            raise ValueError(f"obstacles must be a 2-D array, got shape {obs.shape}")
        if obs.dtype != np.bool_:
            obs = obs.astype(bool)
        blk = obs if blocked is None else np.asarray(blocked)
        if blk.shape != obs.shape:
            raise ValueError(f"blocked shape {blk.shape} != obstacles shape {obs.shape}")
        if blk.dtype != np.bool_:
            blk = blk.astype(bool)

        v0 = _vec2("velocity", velocity)
        v_lim = cfg.offset_factor * v_d
        cap = None
        also: tuple[float, ...] = ()
        if speed_cap is not None:
            cap = np.asarray(speed_cap, dtype=float)
            if cap.shape != obs.shape:
                raise ValueError(f"speed_cap shape {cap.shape} != obstacles shape {obs.shape}")
            # the lowest cap the window can reach: edge candidates at that speed too
            p0 = _vec2("position", position)
            reach = (float(np.hypot(*v0)) + cfg.accel_max_mps2 * self.t_accel) * self._t[-1] + res
            i0, i1 = (int(math.floor((p0[0] - ox + d * reach) / res)) for d in (-1.0, 1.0))
            j0, j1 = (int(math.floor((p0[1] - oy + d * reach) / res)) for d in (-1.0, 1.0))
            sub = cap[max(0, i0):max(0, i1 + 1), max(0, j0):max(0, j1 + 1)]
            low = float(sub.min()) if sub.size else math.inf
            if cfg.offset_factor * low < v_lim:
                also = (cfg.offset_factor * low,)
            else:
                cap = None  # nothing within reach is capped below v_d
        acc = self.candidates(v0, v_lim, also)
        vel, traj = self.predict(position, v0, acc)
        n_c = vel.shape[0]

        # ---------------------------------------------------------- distance function
        # evaluated points: the current position once (shared by every candidate, with the
        # quadrants of V̂), then every candidate's mid and end point
        mid = traj[:, self.mid_index, :]
        end = traj[:, self.end_index, :]
        v_mid = v0 + acc * self._eval_tau[1]
        pts = np.concatenate([traj[:1, 0, :], mid, end], axis=0)        # (2N + 1, 2)
        pvel = np.concatenate([v0[None, :], v_mid, vel], axis=0)
        qm = _quadrant_kernel(np.ascontiguousarray(pvel[:, 0]), np.ascontiguousarray(pvel[:, 1]),
                              float(cfg.c_i))                           # (2N + 1, 4)
        half = self._half * res
        lo = pts.min(axis=0) - half
        hi = pts.max(axis=0) + half
        nx, ny = obs.shape
        i0 = max(0, int(math.floor((lo[0] - ox) / res)))
        j0 = max(0, int(math.floor((lo[1] - oy) / res)))
        i1 = min(nx, int(math.floor((hi[0] - ox) / res)) + 1)
        j1 = min(ny, int(math.floor((hi[1] - oy) / res)) + 1)
        if i1 > i0 and j1 > j0:
            obx, oby, rows = _obstacle_centres(np.ascontiguousarray(obs), i0, i1, j0, j1,
                                               ox, oy, res)
        else:
            obx = oby = np.empty(0)
            rows = np.zeros(1, dtype=np.int64)
        m = pts.shape[0]
        dt_pts = np.empty(m)
        dv_pts = np.empty(m)
        _distance_kernel(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]),
                         qm, obx, oby, rows, ox, i0, res, half, dt_pts, dv_pts)
        dist_pts = cfg.w_v * dv_pts + cfg.w_t * dt_pts - self.hull_radius_m
        dist_path = np.minimum(dist_pts[1:n_c + 1], dist_pts[n_c + 1:])
        dist = np.minimum(dist_path, dist_pts[0])
        d_v = np.minimum(np.minimum(dv_pts[1:n_c + 1], dv_pts[n_c + 1:]), dv_pts[0])
        d_t = np.minimum(np.minimum(dt_pts[1:n_c + 1], dt_pts[n_c + 1:]), dt_pts[0])

        violation = np.zeros(n_c)
        dist_moving = np.full(n_c, np.inf)
        hit_moving = np.zeros(n_c, dtype=np.bool_)
        d_mov = None
        mv = None
        if movers is not None and len(movers):
            mv = np.asarray(movers, dtype=float).reshape(-1, 5)
            hit_moving, d_path, d_now = self._mover_terms(traj, mv)
            dist_moving = d_path
            dist_path = np.minimum(dist_path, d_path)
            dist = np.minimum(dist, np.minimum(d_path, d_now))
            if mover_rules is not None and cfg.colregs:
                violation = self._colregs_violation(
                    traj, vel, v0, mv, np.asarray(mover_rules, dtype=np.int8).reshape(-1),
                    course=tgt - _vec2("position", position),
                    weights=None if mover_weights is None
                    else np.asarray(mover_weights, dtype=float).reshape(-1))

        # ---------------------------------------------------------- admissibility
        speed = np.hypot(vel[:, 0], vel[:, 1])
        acc_ok = np.hypot(acc[:, 0], acc[:, 1]) <= cfg.accel_max_mps2 * (1.0 + _TOL) + _TOL
        in_window = acc_ok & (speed <= v_lim * (1.0 + _TOL) + _TOL)
        cap_n = None
        if cap is not None:
            nx_c, ny_c = cap.shape
            ci = np.clip(np.floor((traj[:, :, 0] - ox) / res).astype(np.intp), 0, nx_c - 1)
            cj = np.clip(np.floor((traj[:, :, 1] - oy) / res).astype(np.intp), 0, ny_c - 1)
            cap_n = cap[ci, cj].min(axis=1)
            in_window &= speed <= cfg.offset_factor * cap_n * (1.0 + _TOL) + _TOL
        v_safe = np.sqrt(2.0 * np.maximum(dist, 0.0) * cfg.brake_mps2)
        safe_speed = (np.abs(vel[:, 0]) <= v_safe + _TOL) & (np.abs(vel[:, 1]) <= v_safe + _TOL)
        intersects = np.empty(n_c, dtype=np.bool_)
        _intersect_kernel(traj, np.ascontiguousarray(blk), ox, oy, res, intersects)
        static_hit = intersects.copy()
        intersects |= hit_moving
        admissible = in_window & safe_speed & ~intersects
        reason = np.full(n_c, REASON_OK, dtype=np.int8)
        if escape:
            # Past the thesis: the vessel is already inside the local inflation (an obstacle
            # came to it) and ``blocked`` is the hull alone; only candidates that do not
            # close in further (all-quadrant distance at mid and end >= now) may be chosen.
            dt_path = np.minimum(dt_pts[1:n_c + 1], dt_pts[n_c + 1:])
            approaching = dt_path < dt_pts[0] - _TOL
            admissible &= ~approaching
            reason[approaching] = REASON_APPROACHING
        reason[intersects] = REASON_INTERSECTS
        reason[~safe_speed] = REASON_CLEARANCE
        reason[~in_window] = REASON_WINDOW

        # ---------------------------------------------------------- score
        b = beta(dist_path, cfg)
        inp = CriticInputs(velocities=vel, speed=speed, tips=end, target=tgt,
                           dist_path=dist_path, beta=b, colregs_violation=violation)
        terms = {c.name: c.values(inp) for c in CRITICS}
        weights = {c.name: float(c.weight(cfg)) for c in CRITICS}
        g = weighted_sum(terms, weights)
        score = np.where(admissible, g, -np.inf)
        fallback, fb_clear, brake_clear = "", math.nan, math.nan
        if admissible.any():
            best = int(np.argmax(score))
            command = vel[best] / cfg.offset_factor
        else:
            best = -1
            command = np.zeros(2)
            fallback = "brake"
            if mv is not None and cfg.evade:
                d_mov = self._mover_clearance(traj, mv)                # (N, K, T)
                # never brake and wait while something closes in: the reachable candidate
                # that stays clear of the static map and keeps the most clearance to the
                # tracks over the whole horizon, when it beats braking
                if projected is not None and np.any(projected):
                    static_hit = np.empty(n_c, dtype=np.bool_)
                    _intersect_kernel(traj, np.ascontiguousarray(blk & ~np.asarray(projected, bool)),
                                      ox, oy, res, static_hit)
                ok = in_window & ~static_hit
                if escape:
                    ok &= ~approaching
                if ok.any():
                    # ahead of now only (the clearance now is every candidate's): the time of
                    # the first contact (the horizon when none), then the least clearance
                    c = d_mov[:, :, 1:].min(axis=1)                        # (N, T-1)
                    t = self._t[1:]
                    hit = c < 0.0
                    ttc = np.where(hit.any(axis=1), t[np.argmax(hit, axis=1)], np.inf)
                    clear = c.min(axis=1)
                    key = np.where(ok, np.minimum(ttc, 1e6) * 1e3 + clear, -np.inf)
                    k = int(np.argmax(key))
                    kb = int(np.argmin(np.where(ok, speed, np.inf)))
                    fb_clear, brake_clear = float(clear[k]), float(clear[kb])
                    later = ttc[k] > ttc[kb] + _EVADE_TTC_GAIN_S
                    clearer = ttc[k] >= ttc[kb] and fb_clear > brake_clear + cfg.evade_gain_m
                    if brake_clear < _EVADE_THREAT_M and (later or clearer):
                        best, fallback = k, "evade"
                        command = vel[k] / cfg.offset_factor

        return DWResult(
            accelerations=acc, velocities=vel, trajectories=traj,
            n_accel=self.n_accel, n_const=self.n_const, n_ext=self.n_ext,
            mid_index=self.mid_index, end_index=self.end_index,
            d_v=d_v, d_t=d_t, dist=dist, dist_path=dist_path, dist_moving=dist_moving, beta=b,
            terms=terms, weights=weights, total=g, score=score,
            in_window=in_window, safe_speed=safe_speed, intersects=intersects,
            admissible=admissible, reason=reason, best=best, command=command,
            fallback=fallback, fallback_clearance_m=fb_clear, brake_clearance_m=brake_clear,
            speed_cap=cap_n,
        )

    def _mover_terms(self, traj: np.ndarray, mv: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hit (N,), d_path (N,), d_now (N,)) of :meth:`_mover_clearance`'s d (N, K, T):
        ``(d < moving_margin_m).any(axis=(1, 2))``, the minimum over the movers and the
        trajectory's own points (1 … end_index; the start point when there are none) and
        the minimum over the movers at the start point. :func:`_mover_terms_kernel` gives
        the same floats without the whole array; for other dtypes or non-finite inputs
        this takes the array."""
        cfg = self.cfg
        upto = self.end_index + 1
        n = traj.shape[0]
        if traj.dtype == np.float64 and mv.dtype == np.float64:
            hit = np.zeros(n, dtype=np.bool_)
            d_path, d_now = np.empty(n), np.empty(n)
            if _mover_terms_kernel(np.ascontiguousarray(traj), np.ascontiguousarray(mv), self._t,
                                   float(self.hull_radius_m), float(cfg.moving_margin_m), upto,
                                   hit, d_path, d_now):
                return hit, d_path, d_now
        d_mov = self._mover_clearance(traj, mv)
        hit = (d_mov < cfg.moving_margin_m).any(axis=(1, 2))
        d_path = d_mov[:, :, 1:upto].min(axis=(1, 2)) if upto > 1 else d_mov[:, :, 0].min(axis=1)
        return hit, d_path, d_mov[:, :, 0].min(axis=1)

    def _mover_clearance(self, traj: np.ndarray, mv: np.ndarray) -> np.ndarray:
        """(N, K, T) distance from each trajectory point to each mover's predicted outline
        at that point's time, minus the hull radius [m]."""
        if traj.dtype == np.float64 and mv.dtype == np.float64:
            return _mover_clearance_kernel(np.ascontiguousarray(traj), np.ascontiguousarray(mv),
                                           self._t, float(self.hull_radius_m))
        t = self._t                                                   # (T,)
        cx = mv[:, 0:1] + mv[:, 2:3] * t[None, :]                     # (K, T)
        cy = mv[:, 1:2] + mv[:, 3:4] * t[None, :]
        dx = traj[:, None, :, 0] - cx[None, :, :]
        dy = traj[:, None, :, 1] - cy[None, :, :]
        return np.hypot(dx, dy) - mv[None, :, 4:5] - self.hull_radius_m

    def _colregs_violation(self, traj: np.ndarray, vel: np.ndarray, v0: np.ndarray,
                           mv: np.ndarray, rules: np.ndarray,
                           course: np.ndarray | None = None,
                           weights: np.ndarray | None = None) -> np.ndarray:
        """(N,) in [0, 1]: how much each candidate breaks the movers' COLREGS rules.

        Give-way / head-on (rules 14-16): at the candidate's closest approach to the target
        (over its whole predicted trajectory), the target must be on own port side, and the
        vessel must not cross the target's course line ahead of it. Stand-on (rule 17a): the
        change of velocity from V̂, relative to the cruise speed. Stand-on that acts (17(b),
        (c)): no alteration to port of the course — V̂'s direction, or ``course`` (the
        direction to the LOS target) once the vessel has slowed below 0.05 m/s, so that a
        vessel that stopped for the target does not then drift to port behind it.
        ``weights`` (K,) in (0, 1]: each target's violation counts times its weight (the
        most urgent obligation 1; default all 1) — the maximum over the targets is kept."""
        n = traj.shape[0]
        out = np.zeros(n)
        t = self._t
        for k in range(mv.shape[0]):
            rule = int(rules[k]) if k < rules.shape[0] else RULE_NONE
            wk = float(weights[k]) if weights is not None and k < weights.shape[0] else 1.0
            if rule in (RULE_GIVE_WAY, RULE_HEAD_ON, RULE_STAND_ON_ACT):
                cx = mv[k, 0] + mv[k, 2] * t
                cy = mv[k, 1] + mv[k, 3] * t
                rx = cx[None, :] - traj[:, :, 0]                     # target rel. to own (N, T)
                ry = cy[None, :] - traj[:, :, 1]
                j = np.argmin(rx * rx + ry * ry, axis=1)
                idx = np.arange(n)
                # own velocity along the trajectory, finite differences (N, T-1) at j
                jj = np.clip(j, 1, traj.shape[1] - 1)
                ux = traj[idx, jj, 0] - traj[idx, jj - 1, 0]
                uy = traj[idx, jj, 1] - traj[idx, jj - 1, 1]
                # z-down frame: starboard of heading (ux, uy) is (-uy, ux); a target with a
                # negative starboard component at CPA is on the port side
                stbd = -uy * rx[idx, j] + ux * ry[idx, j]
                wrong_side = stbd > 0.0
                # crossing ahead: the trajectory crosses the target's course line at a point
                # the target has not reached yet at that time
                tv = mv[k, 2:4]
                sp = float(np.hypot(*tv))
                ahead = np.zeros(n, dtype=bool)
                if sp > 1e-6 and rule in (RULE_GIVE_WAY, RULE_STAND_ON_ACT):
                    d = tv / sp
                    ahead = self._crosses_ahead(traj, mv[k, :2], d, cx, cy)
                    # ... or runs away ahead of it along its course (stays ahead of its beam,
                    # moving its way): the target keeps closing, the encounter never ends
                    e = traj[:, -1, :]
                    along_end = (e[:, 0] - cx[-1]) * d[0] + (e[:, 1] - cy[-1]) * d[1]
                    v_along = vel[:, 0] * d[0] + vel[:, 1] * d[1]
                    sp_c = np.hypot(vel[:, 0], vel[:, 1])
                    ahead |= (along_end > 0.0) & (v_along > 0.3 * sp_c) & (sp_c > 0.02)
                if rule == RULE_STAND_ON_ACT:
                    # rule 17(c): no alteration to port; the side at CPA is free
                    sp0 = float(np.hypot(*v0))
                    port = np.zeros(n, dtype=bool)
                    ref = v0 if sp0 > 0.05 or course is None or not np.hypot(*course) > 1e-6 \
                        else course
                    if float(np.hypot(*ref)) > 0.02:
                        turn = ssa(np.arctan2(vel[:, 1], vel[:, 0]) - math.atan2(ref[1], ref[0]))
                        port = (turn < -math.radians(10.0)) & (np.hypot(vel[:, 0], vel[:, 1]) > 0.02)
                    out = np.maximum(out, np.where(ahead | port, wk, 0.0))
                else:
                    out = np.maximum(out, np.where(wrong_side | ahead, wk, 0.0))
            elif rule == RULE_STAND_ON:
                sp = max(float(np.hypot(*v0)), 0.05)
                dv = np.hypot(vel[:, 0] - v0[0], vel[:, 1] - v0[1]) / sp
                out = np.maximum(out, wk * np.clip(dv, 0.0, 1.0))
        return out

    @staticmethod
    def _crosses_ahead(traj: np.ndarray, c0: np.ndarray, d: np.ndarray,
                       cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
        """(N,) the trajectory crosses the line through ``c0`` along unit ``d`` (the target's
        course) ahead of the target: at the first crossing the target is still short of it."""
        nx_, ny_ = -d[1], d[0]
        lat = (traj[:, :, 0] - c0[0]) * nx_ + (traj[:, :, 1] - c0[1]) * ny_      # (N, T)
        flip = np.signbit(lat[:, 1:]) != np.signbit(lat[:, :-1])                 # (N, T-1)
        has = flip.any(axis=1)
        j = np.argmax(flip, axis=1) + 1
        idx = np.arange(traj.shape[0])
        along = (traj[idx, j, 0] - cx[j]) * d[0] + (traj[idx, j, 1] - cy[j]) * d[1]
        return has & (along > 0.0)

    def warmup(self) -> None:
        """Compile (or load from the cache) the kernels with this window's array types."""
        warmup(self.cfg, self.hull_radius_m)


def warmup(cfg: DWConfig | None = None, hull_radius_m: float = 0.274) -> None:
    """Compile the numba kernels once (a small evaluation with an obstacle in range)."""
    dw = DynamicWindow(cfg or DWConfig(), hull_radius_m)
    grid = np.zeros((40, 40), dtype=bool)
    grid[30, 5:35] = True
    dw.evaluate(position=(2.0, 2.0), velocity=(0.05, 0.02), target=(3.5, 2.0),
                desired_speed=0.2, obstacles=grid, blocked=grid, resolution=0.1,
                origin=(0.0, 0.0))
