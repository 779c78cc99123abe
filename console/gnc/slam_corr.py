"""Correlative scan matching on a likelihood field (issue 20): the front end for sparse logs.

Olson, "Real-time correlative scan matching" (ICRA 2009) and Hess et al., "Real-time loop
closure in 2D LIDAR SLAM" (Cartographer, ICRA 2016, branch-and-bound):

* **Local submap**: the last ``submap_scans`` (20) accepted scans at their estimated poses
  (``near_radius_m`` > 0 adds older scans near the prediction; off).
* **Likelihood field**: on a grid of ``resolution_m`` (5 cm) around the prediction, each
  cell holds ``exp(-d^2 / 2 sigma^2)`` (``sigma_m`` 0.1 m) with d the distance to the
  nearest submap endpoint, the endpoints joined along walls (:func:`densify`: neighbouring
  endpoints closer than 5 beam steps are linked, so a wall is a line, not a row of dots).
  A pose's **score** is the mean field value at the scan's endpoints (0..1).  An endpoint
  where the submap has nothing scores 0, whether that place is unknown or free.
* **Search**: every heading in +-``search_angle_rad`` (1.2 rad) and every translation in
  +-``search_radius_m`` (1.5 m) around a damped constant-velocity prediction (last pose +
  ``window_gain`` x the last motion), exactly: the discretised optimum of score minus a
  weak motion prior (``prior_per_m`` / ``prior_per_rad`` per metre / radian from the full
  constant-velocity prediction), by branch and bound over a max-pooled pyramid of the
  field (Cartographer's "precomputation grids"): a box of 2^h x 2^h translations at one
  heading is bounded by the sum of the level-h maxima.
* **Refinement**: point-to-line ICP (Huber) onto the submap's endpoints with normals from
  their neighbours (:func:`normals`), within two cells of the grid optimum.  Gauss-Newton
  on the interpolated field is the fallback; it is biased where a mapped wall ends (the
  Gaussian tail pulls the scan back onto the mapped part).
* **Guard**: a best score below ``min_score`` -> not matched: the pose is the prediction
  (dead reckoning), the scan is not added to the submap, the next window is widened.
* **Ambiguity** (session 12): after each match, the same search outside ``odom_ambig_m``
  (0.5 m) of the optimum gives the runner-up.  When runner-up / best grid score exceeds
  ``branch_ratio`` (0.85), a second hypothesis is kept alive: after ``branch_scans`` (4)
  more scans the scans from the branch point are re-matched from the runner-up, and the
  branch with the larger summed objective (score minus the motion prior's penalty) is kept
  (:meth:`CorrelativeSLAM._resolve`).  Above ``odom_ambig_ratio`` (0.9) the scan's
  odometry edge is also loosened, up to ``odom_ambig_scale`` (20) x its sigmas at a tie, so
  a loop closure can move the graph there.
* **Session 13** (docs/slam.md, "Session 13"; both off by default, tried and not
  adopted): ``unknown_score`` credits endpoints in space no submap scan saw (outside
  every scan's beam span, or off the field's grid) instead of scoring them 0 -- a scanner
  moving backwards along a corridor otherwise prefers "no motion", which lays its new
  side strip onto mapped wall; ``gap_weight`` penalises steps both short and straight
  (the keyframe gap of logs kept by a SLAM's update thresholds), switching itself off on
  a fixed-rate log.  :meth:`CorrelativeSLAM.quality_figures` gives the off-line quality
  warning its figures (the longest stretch of track no loop closure spans).
* **Dynamic returns** (session 13b, docs/slam.md "Session 13: a dynamic-return test"):
  with ``dynamic_min_miss`` > 0 the submap's beams are traced on the field's grid
  (:func:`_free_hits`); a submap endpoint in a cell other beams passed through more often
  than the submap hit it is a return from something that moved (the crowd at Intel
  826-840) and is not drawn into the field or used as an ICP target, and with
  ``dynamic_free_score`` < 0 the cells seen through score that, so an endpoint laid into
  open space counts against the pose (a max-pooled field either way: the search stays
  exact).  Off by default, not adopted: it fixes ``branch_scans`` 3 but worsens Intel
  455-909, and the negative score breaks ACES's grazed corridor walls.

:class:`CorrelativeSLAM` is the front end + a pose graph with loop closure (``loop_*``;
GTSAM): every ``loop_every`` scans the oldest-enough scan nearest to the estimate gives a
candidate submap (``loop_submap_scans`` around it); the current scan stacked with the
``loop_stack - 1`` before it is matched with the same branch and bound over a window that
grows with the path since the last closure (up to ``loop_search_max_m``, 10 m; on a
``loop_resolution_m`` grid); it passes with score >= ``loop_min_score``, at least the
estimate's own score there, and a unique optimum (the best translation farther than
``loop_unique_m`` scores below ``loop_unique_ratio`` of it: a corridor matches all along
itself); two passes within ``loop_confirm_scans`` implying the same correction become
two loop edges (Cauchy kernel).  Pure: arrays and configuration in, results out; no
threads, no I/O.  Figures: the report of session 12 (docs/slam.md once pasted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numba
import numpy as np

from console.config import SlamConfig
from console.gnc.angles import ssa
from console.gnc.slam import SlamResult, scan_points

__all__ = ["CorrConfig", "CorrelativeSLAM", "MatchResult", "LikelihoodField",
           "build_field", "field_of_scans", "match_scan", "densify", "normals", "warmup"]


# ======================================================================================
# configuration
# ======================================================================================
@dataclass(frozen=True)
class CorrConfig:
    """Correlative front end + loop closure settings (one default set for every log)."""

    resolution_m: float = 0.05
    """Likelihood-field cell [m] (= the translation step of the exhaustive search)."""
    sigma_m: float = 0.1
    """Width of the likelihood field's Gaussian around each submap endpoint [m]."""
    submap_scans: int = 20
    """Local submap: the last this many accepted scans."""
    near_radius_m: float = 0.0
    """> 0: the submap also holds older accepted scans taken within this distance of the
    prediction [m] (the map around the robot, not just its recent past) ..."""
    near_scans: int = 20
    """... at most this many of them, nearest first."""
    range_min_m: float = 1.0
    """Returns nearer than this are dropped (people walking next to the robot)."""
    range_max_m: float = 40.0
    """Returns at or beyond this are no returns."""
    search_radius_m: float = 1.5
    """Half edge of the translation window around the prediction [m]."""
    search_angle_rad: float = 1.2
    """Half width of the heading window around the prediction [rad]."""
    angle_step_min_rad: float = 0.004
    """Heading step floor [rad]; the step is resolution / (90th-percentile range), at most
    ``angle_step_max_rad``."""
    angle_step_max_rad: float = 0.02
    window_gain: float = 0.5
    """The window is centred on the last pose + this x the last motion (a damped
    constant-velocity prediction: it holds the stops and the turns) ..."""
    time_scaled: bool = False
    """Scale the last motion by the ratio of the time steps (the logs' keyframes are
    irregular in time: worse)."""
    prior_per_m: float = 0.02
    """... the motion prior: a mean-score penalty per metre from the full constant-velocity
    prediction ..."""
    prior_per_m2: float = 0.0
    """... plus this per square metre (tried: worse) ..."""
    prior_per_rad: float = 0.02
    """... and per radian."""
    prior_ref_points: int = 0
    """> 0: a scan with n < this many matched points weighs the prior by this / n (tried:
    worse; 0 = off)."""
    min_score: float = 0.15
    """Below this best score the scan is not matched (dead reckoning)."""
    gap_weight: float = 0.0
    """> 0: the keyframe-gap prior (session 13).  Logs kept by a SLAM's update thresholds
    (the corrected CARMEN logs: a scan per ~1 m or ~0.5 rad) almost never hold a step that
    is both short and straight, and "no motion" is what a corridor's tie looks like.  The
    matcher's objective loses up to this (mean-score units) for a step of translation d
    and heading change r: weight (1 - d / ``gap_m``)+ (1 - |r| / ``gap_rad``)+ ..."""
    gap_m: float = 0.5
    gap_rad: float = 0.3
    gap_learn_scans: int = 20
    """... and it switches itself off for good once, of at least this many unambiguous
    steps (runner-up ratio below ``gap_learn_ratio``), more than ``gap_max_fraction`` fell
    in the gap (a log at a fixed scan rate)."""
    gap_learn_ratio: float = 0.8
    gap_max_fraction: float = 0.15
    unknown_score: float = 0.0
    """> 0: an endpoint in space none of the submap's scans saw (outside every scan's field
    of view, or off the field's grid) scores this instead of 0 (session 13: with 0, a
    scanner moving backwards along a corridor is pulled back onto its own mapped past:
    its new side strip was behind every earlier scan)."""
    dynamic_min_miss: int = 0
    """> 0: the dynamic-return test (session 13b).  Each submap scan's beams are traced on
    the field's grid from its scanner to ``dynamic_margin_m`` short of its return; a submap
    endpoint in a cell at least this many submap beams passed through, and more often than
    ``dynamic_ratio`` x the submap's returns in its 3 x 3 cells, was seen through later (or
    earlier): a return from something that moved (people).  It is not drawn into the
    likelihood field and is no ICP target (0 = off) ..."""
    dynamic_margin_m: float = 0.2
    dynamic_ratio: float = 1.0
    dynamic_free_score: float = 0.0
    """... and < 0: a cell seen through that way scores this (not 0), so an endpoint
    there (a wall laid into open space) counts against the pose ..."""
    dynamic_loop: bool = False
    """... and the loop-closure submaps get the same test."""
    widen_max: float = 2.0
    """After k rejected scans in a row the window is (1 + k) times wider, at most this."""
    refine_iterations: int = 5
    """Gauss-Newton steps on the interpolated field after the search."""
    densify_step_m: float = 0.05
    """> 0: the submap's field also holds points this far apart on the segments between a
    scan's neighbouring endpoints (:func:`densify`) ..."""
    link_per_m: float = 0.09
    """... linked when closer than this x their range (5 beam steps of 1°) ..."""
    link_max_m: float = 0.8
    """... and closer than this [m]."""
    icp_iterations: int = 10
    """> 0: refine the search's optimum by point-to-line ICP onto the submap's endpoints
    (normals from each scan's neighbouring endpoints; unbiased where a mapped wall ends,
    unlike the field's Gaussian tail) ..."""
    icp_corr_m: float = 0.3
    """... correspondences within this [m] ..."""
    icp_huber_m: float = 0.05
    """... Huber-weighted beyond this [m]; 0 iterations: Gauss-Newton on the field."""
    max_points: int = 360
    """At most this many endpoints per scan are matched (every k-th)."""
    # ---- loop closure (pose graph) ----
    loop_closure: bool = True
    """Pose graph + loop closure on top of the front end."""
    loop_every: int = 3
    """Search for a loop closure every this many scans."""
    loop_min_age_scans: int = 40
    """Candidate scans are at least this many scans older."""
    loop_radius_m: float = 6.0
    """Candidate when an old scan's pose is within this of the estimate [m] ..."""
    loop_growth: float = 0.05
    """... plus this per metre of path since the last accepted closure."""
    loop_search_radius_m: float = 2.0
    """Verification window half edge [m] (grown like the radius, at most
    ``loop_search_max_m``)."""
    loop_search_max_m: float = 10.0
    loop_search_angle_rad: float = 0.5
    loop_resolution_m: float = 0.1
    """Field cell of the loop-closure search (its window is up to 20 x 20 m; sigma scaled
    alike; the point-to-line refinement restores the precision); 0 = ``resolution_m``."""
    loop_field_sigma_m: float = 0.0
    """Likelihood-field sigma of the loop-closure search [m]; 0 = ``sigma_m`` scaled by the
    resolutions."""
    loop_submap_scans: int = 15
    """Old scans around the candidate that make its submap."""
    loop_min_score: float = 0.55
    """A closure's best score must reach this ..."""
    loop_min_margin: float = 0.0
    """... and beat the front end's own pose on that submap by this."""
    loop_unique_m: float = 0.5
    """> 0: a closure must be unique: the best match farther than this from it [m] ..."""
    loop_unique_ratio: float = 0.95
    """... scores at most this fraction of its (grid) score."""
    loop_stack: int = 3
    """Scans stacked (at their estimates) for the loop-closure match."""
    loop_confirm_scans: int = 15
    """A passed loop match waits this many scans for a second one that implies the same
    correction of the current pose (0: no confirmation) ..."""
    loop_confirm_m: float = 0.3
    loop_confirm_rad: float = 0.05
    odom_sigma_m: float = 0.05
    odom_sigma_per_m: float = 0.05
    odom_sigma_rad: float = 0.01
    odom_sigma_per_rad: float = 0.05
    odom_ambig_m: float = 0.5
    """> 0: after each match, search the runner-up translation farther than this [m] from
    the best (same window, same prior) ..."""
    odom_ambig_ratio: float = 0.9
    """... and when runner-up / best grid score exceeds this (an ambiguous match: a
    corridor, a low-overlap scan) ..."""
    odom_ambig_scale: float = 20.0
    """... scale the scan's odometry-edge sigmas by up to this (linearly from 1 at
    ``odom_ambig_ratio`` to this at a tie), so loop closures can pull the graph back."""
    branch_scans: int = 4
    """> 0: keep a second hypothesis alive for this many scans when a match is ambiguous
    (its runner-up farther than ``branch_min_m`` scores at least ``branch_ratio`` of the
    best), then keep the branch whose later scans match better (:meth:`_resolve`)."""
    branch_min_m: float = 0.5
    branch_ratio: float = 0.85
    branch_old_map: bool = False
    """Judge the two branches by their scans' fit to the submap before the branch point
    (True) rather than to their own submaps (tried: worse, a corridor is ambiguous on the
    old map too)."""
    branch_margin: float = 0.0
    """The runner-up branch must beat the best's summed score by more than this."""
    odom_robust_k: float = 0.0
    """> 0: Cauchy kernel of this width [sigma] on the odometry edges too (0 = Gaussian;
    tried 3: Intel 2.0 m)."""
    loop_sigma_m: float = 0.1
    loop_sigma_rad: float = 0.02
    robust_k: float = 1.0
    """Cauchy kernel width of a loop edge [sigma]."""
    optimise_every: int = 10

    def check(self) -> CorrConfig:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"CorrConfig.{f.name} must be finite")
        if self.resolution_m <= 0 or self.sigma_m <= 0 or self.submap_scans < 1:
            raise ValueError("CorrConfig: resolution_m, sigma_m > 0 and submap_scans >= 1")
        if self.range_max_m <= self.range_min_m:
            raise ValueError("CorrConfig: range_max_m must exceed range_min_m")
        if self.dynamic_min_miss < 0 or self.dynamic_margin_m < 0 or self.dynamic_ratio <= 0:
            raise ValueError("CorrConfig: dynamic_min_miss >= 0, dynamic_margin_m >= 0 and "
                             "dynamic_ratio > 0")
        if not -1.0 <= self.dynamic_free_score <= 0.0:
            raise ValueError("CorrConfig: dynamic_free_score must lie in [-1, 0]")
        if not 0.0 <= self.unknown_score <= 1.0:
            raise ValueError("CorrConfig: unknown_score must lie in [0, 1]")
        if self.gap_weight < 0 or self.gap_m <= 0 or self.gap_rad <= 0 or self.gap_learn_scans < 0:
            raise ValueError("CorrConfig: gap_weight >= 0, gap_m > 0, gap_rad > 0 and "
                             "gap_learn_scans >= 0")
        if not (0.0 <= self.gap_learn_ratio <= 1.0 and 0.0 <= self.gap_max_fraction <= 1.0):
            raise ValueError("CorrConfig: gap_learn_ratio and gap_max_fraction must lie in [0, 1]")
        return self


# ======================================================================================
# kernels
# ======================================================================================
@numba.njit(cache=True)
def _splat_cells(ci, cj, kern, out):
    """out[i, j] = max over the (unique) occupied cells c of kern[i - c_i, j - c_j] (the
    kernel centred, (2 rad + 1)^2)."""
    nx, ny = out.shape
    rad = (kern.shape[0] - 1) // 2
    for k in range(ci.shape[0]):
        a = ci[k]
        b = cj[k]
        for i in range(max(a - rad, 0), min(a + rad + 1, nx)):
            for j in range(max(b - rad, 0), min(b + rad + 1, ny)):
                v = kern[i - a + rad, j - b + rad]
                if v > out[i, j]:
                    out[i, j] = v


@numba.njit(cache=True)
def _pool(prev, s, out):
    """out[i, j] = max of prev over [i, i + s] x [j, j + s] corners (out of grid = 0):
    level h from level h - 1 with s = 2^(h-1) gives the max over a 2^h box."""
    nx, ny = prev.shape
    for i in range(nx):
        for j in range(ny):
            v = prev[i, j]
            if i + s < nx:
                w = prev[i + s, j]
                if w > v:
                    v = w
                if j + s < ny:
                    w = prev[i + s, j + s]
                    if w > v:
                        v = w
            if j + s < ny:
                w = prev[i, j + s]
                if w > v:
                    v = w
            out[i, j] = v


@numba.njit(cache=True)
def _box_score(grid, ci, cj, ix, iy, size, outside=0.0):
    """Sum over points of the level value at (ci + ix, cj + iy); ``grid`` holds the max
    over [i, i + size - 1] x [j, j + size - 1], so a box that starts before the grid's
    edge but reaches into it is bounded by the value at the edge.  A point whose box lies
    outside the grid counts ``outside`` (the field's value off its grid: 0, or the
    unknown-space credit); one whose box straddles an edge max(edge value, outside)."""
    nx, ny = grid.shape
    acc = 0.0
    for p in range(ci.shape[0]):
        i = ci[p] + ix
        j = cj[p] + iy
        if i >= 0 and j >= 0 and i + size <= nx and j + size <= ny:
            acc += grid[i, j]
            continue
        if i + size > 0 and j + size > 0 and i < nx and j < ny:
            v = grid[max(i, 0), max(j, 0)]
            acc += v if v > outside else outside
        else:
            acc += outside
    return acc


@numba.njit(cache=True)
def _bnb(pyr, ox, oy, res, sx, sy, gx, gy, gpsi, dpsi, n_rot, n_t, prior_t, prior_r,
         pcx, pcy, pca, exx, exy, exr, prior_t2, out, outside=0.0, gap_w=0.0, glx=0.0,
         gly=0.0, gla=0.0, gap_d=1.0, gap_r=1.0):
    """Branch and bound over headings gpsi + k dpsi (|k| <= n_rot) and translations
    (gx, gy) + (ix, iy) res (|ix|, |iy| <= n_t).  ``pyr`` (H+1, nx, ny): level h = max over
    2^h x 2^h boxes.  Maximises mean field - prior_t |t - tp| - prior_t2 |t - tp|^2
    - prior_r |dpsi - pca|, the
    prior's centre tp = (pcx, pcy) cells from the window's centre.  Translations within
    exr cells of (exx, exy) are excluded (exr < 0: none; the runner-up search).
    out = [best value, x, y, psi, raw mean score]; ``outside``: the field off its grid.
    ``gap_w`` > 0: minus the keyframe-gap penalty gap_w (1 - d / gap_d)+ (1 - |r| / gap_r)+,
    d [m] the translation's distance from the last pose (glx, gly cells from the window's
    centre), r the heading change from the last heading (gla rad from gpsi); a box is
    bounded with its farthest corner (the penalty falls with d)."""
    H = pyr.shape[0] - 1
    n = sx.shape[0]
    inv_n = 1.0 / n
    n_ang = 2 * n_rot + 1
    ci_all = np.empty((n_ang, n), dtype=np.int64)
    cj_all = np.empty((n_ang, n), dtype=np.int64)
    for a in range(n_ang):
        psi = gpsi + (a - n_rot) * dpsi
        c = math.cos(psi)
        s = math.sin(psi)
        for p in range(n):
            wx = gx + c * sx[p] - s * sy[p]
            wy = gy + s * sx[p] + c * sy[p]
            ci_all[a, p] = int(math.floor((wx - ox) / res))
            cj_all[a, p] = int(math.floor((wy - oy) / res))
    # stack of nodes: angle index, ix0, iy0 (box lower corner offsets), level, bound
    cap = 64 + n_ang * (4 * H + 8) * 4
    st_a = np.empty(cap, dtype=np.int64)
    st_x = np.empty(cap, dtype=np.int64)
    st_y = np.empty(cap, dtype=np.int64)
    st_h = np.empty(cap, dtype=np.int64)
    st_b = np.empty(cap, dtype=np.float64)
    best = -1e9
    bx = 0
    by = 0
    ba = n_rot
    braw = 0.0
    size = 1 << H
    # roots: boxes of 2^H tiling [-n_t, n_t]^2 at every heading, pushed in ascending bound
    n_box = (2 * n_t + 1 + size - 1) // size
    n_roots = n_ang * n_box * n_box
    rb = np.empty(n_roots)
    ra = np.empty(n_roots, dtype=np.int64)
    rx = np.empty(n_roots, dtype=np.int64)
    ry = np.empty(n_roots, dtype=np.int64)
    r = 0
    for a in range(n_ang):
        pen_r = prior_r * abs((a - n_rot) * dpsi - pca)
        gr = 0.0
        if gap_w > 0.0:
            gr = gap_w * max(1.0 - abs((a - n_rot) * dpsi - gla) / gap_r, 0.0)
        for bi in range(n_box):
            for bj in range(n_box):
                ix0 = -n_t + bi * size
                iy0 = -n_t + bj * size
                ra[r] = a
                rx[r] = ix0
                ry[r] = iy0
                bd = _box_dist(ix0, iy0, size, res, pcx, pcy)
                rb[r] = _box_score(pyr[H], ci_all[a], cj_all[a], ix0, iy0, size, outside) * inv_n - pen_r \
                    - prior_t * bd - prior_t2 * bd * bd
                if gr > 0.0:
                    rb[r] -= gr * max(1.0 - _box_far(ix0, iy0, size, res, glx, gly) / gap_d, 0.0)
                r += 1
    order = np.argsort(rb)
    top = 0
    for q in range(n_roots):
        k = order[q]
        if top >= cap:
            break
        st_a[top] = ra[k]
        st_x[top] = rx[k]
        st_y[top] = ry[k]
        st_h[top] = H
        st_b[top] = rb[k]
        top += 1
    cb = np.empty(4)
    cxs = np.empty(4, dtype=np.int64)
    cys = np.empty(4, dtype=np.int64)
    while top > 0:
        top -= 1
        b = st_b[top]
        if b <= best:
            continue
        a = st_a[top]
        ix0 = st_x[top]
        iy0 = st_y[top]
        h = st_h[top]
        if exr >= 0.0 and _inside(ix0, iy0, 1 << h, exx, exy, exr):
            continue
        if h == 0:
            best = b
            bx = ix0
            by = iy0
            ba = a
            continue
        half = 1 << (h - 1)
        pen_r = prior_r * abs((a - n_rot) * dpsi - pca)
        gr = 0.0
        if gap_w > 0.0:
            gr = gap_w * max(1.0 - abs((a - n_rot) * dpsi - gla) / gap_r, 0.0)
        m = 0
        for di in range(2):
            for dj in range(2):
                cx = ix0 + di * half
                cy = iy0 + dj * half
                if cx > n_t or cy > n_t:
                    continue
                # clip the box to the window for the prior's distance
                bd = _box_dist(cx, cy, half, res, pcx, pcy)
                v = _box_score(pyr[h - 1], ci_all[a], cj_all[a], cx, cy, half, outside) * inv_n - pen_r \
                    - prior_t * bd - prior_t2 * bd * bd
                if gr > 0.0:
                    v -= gr * max(1.0 - _box_far(cx, cy, half, res, glx, gly) / gap_d, 0.0)
                if v > best:
                    cb[m] = v
                    cxs[m] = cx
                    cys[m] = cy
                    m += 1
        # push ascending so the best child is popped first
        for u in range(m):
            for w in range(u + 1, m):
                if cb[w] < cb[u]:
                    tb = cb[u]
                    cb[u] = cb[w]
                    cb[w] = tb
                    tx = cxs[u]
                    cxs[u] = cxs[w]
                    cxs[w] = tx
                    ty = cys[u]
                    cys[u] = cys[w]
                    cys[w] = ty
        for u in range(m):
            if top < cap:
                st_a[top] = a
                st_x[top] = cxs[u]
                st_y[top] = cys[u]
                st_h[top] = h - 1
                st_b[top] = cb[u]
                top += 1
    if best > -1e8:
        braw = _box_score(pyr[0], ci_all[ba], cj_all[ba], bx, by, 1, outside) * inv_n
    out[0] = best
    out[1] = gx + bx * res
    out[2] = gy + by * res
    out[3] = gpsi + (ba - n_rot) * dpsi
    out[4] = braw


@numba.njit(cache=True)
def _inside(ix0, iy0, size, exx, exy, exr):
    """The whole translation box lies within exr cells of (exx, exy)."""
    fx = max(abs(ix0 - exx), abs(ix0 + size - 1 - exx))
    fy = max(abs(iy0 - exy), abs(iy0 + size - 1 - exy))
    return fx * fx + fy * fy <= exr * exr


@numba.njit(cache=True)
def _box_far(ix0, iy0, size, res, px, py):
    """Distance [m] from (px, py) [cells] to the farthest corner of the translation box."""
    fx = max(abs(ix0 - px), abs(ix0 + size - 1 - px))
    fy = max(abs(iy0 - py), abs(iy0 + size - 1 - py))
    return math.sqrt(fx * fx + fy * fy) * res


@numba.njit(cache=True)
def _box_dist(ix0, iy0, size, res, pcx, pcy):
    """Distance [m] from the origin to the translation box [ix0, ix0 + size - 1] x [...]."""
    ix1 = ix0 + size - 1
    iy1 = iy0 + size - 1
    dx = 0
    if ix0 > 0:
        dx = ix0
    elif ix1 < 0:
        dx = -ix1
    dy = 0
    if iy0 > 0:
        dy = iy0
    elif iy1 < 0:
        dy = -iy1
    return math.sqrt(float(dx * dx + dy * dy)) * res


@numba.njit(cache=True)
def _field_at(f, ox, oy, res, wx, wy, outside=0.0):
    """Bilinear field value and gradient (world units) at (wx, wy); cell centres at +0.5;
    ``outside`` (no gradient) off the grid."""
    nx, ny = f.shape
    fx = (wx - ox) / res - 0.5
    fy = (wy - oy) / res - 0.5
    i = int(math.floor(fx))
    j = int(math.floor(fy))
    if i < 0 or j < 0 or i + 1 >= nx or j + 1 >= ny:
        return outside, 0.0, 0.0
    ax = fx - i
    ay = fy - j
    v00 = f[i, j]
    v10 = f[i + 1, j]
    v01 = f[i, j + 1]
    v11 = f[i + 1, j + 1]
    v = (1 - ax) * (1 - ay) * v00 + ax * (1 - ay) * v10 + (1 - ax) * ay * v01 + ax * ay * v11
    gx = ((1 - ay) * (v10 - v00) + ay * (v11 - v01)) / res
    gy = ((1 - ax) * (v01 - v00) + ax * (v11 - v10)) / res
    return v, gx, gy


@numba.njit(cache=True)
def _cost(f, ox, oy, res, sx, sy, x, y, psi, outside=0.0):
    c = math.cos(psi)
    s = math.sin(psi)
    acc = 0.0
    for p in range(sx.shape[0]):
        v, _gx, _gy = _field_at(f, ox, oy, res, x + c * sx[p] - s * sy[p],
                                y + s * sx[p] + c * sy[p], outside)
        acc += (1.0 - v) * (1.0 - v)
    return acc


@numba.njit(cache=True)
def _refine(f, ox, oy, res, sx, sy, pose, iters, max_dev, out, outside=0.0):
    """Gauss-Newton on sum (1 - f)^2 from ``pose``; a step is kept only if the cost falls;
    the result stays within max_dev [m] of the start.  out = [x, y, psi, mean f]."""
    x = pose[0]
    y = pose[1]
    psi = pose[2]
    cur = _cost(f, ox, oy, res, sx, sy, x, y, psi, outside)
    H = np.zeros((3, 3))
    g = np.zeros(3)
    for _it in range(iters):
        H[:, :] = 0.0
        g[:] = 0.0
        c = math.cos(psi)
        s = math.sin(psi)
        for p in range(sx.shape[0]):
            wx = x + c * sx[p] - s * sy[p]
            wy = y + s * sx[p] + c * sy[p]
            v, gx, gy = _field_at(f, ox, oy, res, wx, wy, outside)
            jr = gx * (-s * sx[p] - c * sy[p]) + gy * (c * sx[p] - s * sy[p])
            J0 = gx
            J1 = gy
            J2 = jr
            e = 1.0 - v
            # residual e = 1 - f; de/dxi = -J
            g[0] += J0 * e
            g[1] += J1 * e
            g[2] += J2 * e
            H[0, 0] += J0 * J0
            H[0, 1] += J0 * J1
            H[0, 2] += J0 * J2
            H[1, 1] += J1 * J1
            H[1, 2] += J1 * J2
            H[2, 2] += J2 * J2
        H[1, 0] = H[0, 1]
        H[2, 0] = H[0, 2]
        H[2, 1] = H[1, 2]
        for d in range(3):
            H[d, d] += 1e-6 + 1e-3 * H[d, d]
        det = np.linalg.det(H)
        if not (abs(det) > 1e-18):
            break
        step = np.linalg.solve(H, g)
        ok = False
        for _h in range(3):
            nx_ = x + step[0]
            ny_ = y + step[1]
            npsi = psi + step[2]
            if math.hypot(nx_ - pose[0], ny_ - pose[1]) <= max_dev and \
                    abs(npsi - pose[2]) <= max_dev:
                nc = _cost(f, ox, oy, res, sx, sy, nx_, ny_, npsi, outside)
                if nc < cur:
                    x = nx_
                    y = ny_
                    psi = npsi
                    cur = nc
                    ok = True
                    break
            step *= 0.5
        if not ok:
            break
    out[0] = x
    out[1] = y
    out[2] = psi
    c = math.cos(psi)
    s = math.sin(psi)
    acc = 0.0
    for p in range(sx.shape[0]):
        v, _a, _b = _field_at(f, ox, oy, res, x + c * sx[p] - s * sy[p],
                              y + s * sx[p] + c * sy[p], outside)
        acc += v
    out[3] = acc / max(sx.shape[0], 1)


@numba.njit(cache=True)
def _unknown_fill(f, ox, oy, res, block, vx, vy, vpsi, a0, a1, rmax, value):
    """Cells no view saw get at least ``value`` (the unknown-space credit).  View v (a
    scanner pose of the submap) sees a cell whose centre lies within ``rmax`` of it and at
    a bearing within [a0, a1] of its heading (the beams' span; > pi: a blind cone
    behind).  Tested per ``block`` x ``block`` cells at the block's centre."""
    nx, ny = f.shape
    nv = vx.shape[0]
    ca = np.cos(vpsi + a0)
    sa = np.sin(vpsi + a0)
    cb = np.cos(vpsi + a1)
    sb = np.sin(vpsi + a1)
    wide = (a1 - a0) >= math.pi
    r2 = rmax * rmax
    for bi in range(0, nx, block):
        cx = ox + (bi + 0.5 * block) * res
        for bj in range(0, ny, block):
            cy = oy + (bj + 0.5 * block) * res
            seen = False
            for v in range(nv):
                dx = cx - vx[v]
                dy = cy - vy[v]
                if dx * dx + dy * dy > r2:
                    continue
                c0 = ca[v] * dy - sa[v] * dx   # > 0: left of the first beam
                c1 = dx * sb[v] - dy * cb[v]   # > 0: right of the last beam
                if wide:
                    if c0 >= 0.0 or c1 >= 0.0:
                        seen = True
                elif c0 >= 0.0 and c1 >= 0.0:
                    seen = True
                if seen:
                    break
            if not seen:
                for i in range(bi, min(bi + block, nx)):
                    for j in range(bj, min(bj + block, ny)):
                        if f[i, j] < value:
                            f[i, j] = value


@numba.njit(cache=True)
def _free_hits(bx, by, wx, wy, ox, oy, res, margin, miss, hits):
    """Beam k runs from the scanner (bx[k], by[k]) to its return (wx[k], wy[k]): every cell
    it crosses up to ``margin`` short of the return gets one more pass in ``miss`` (once
    per beam), the 3 x 3 cells around the return one more hit in ``hits``."""
    nx, ny = miss.shape
    step = 0.5 * res
    for k in range(wx.shape[0]):
        ci = int(math.floor((wx[k] - ox) / res))
        cj = int(math.floor((wy[k] - oy) / res))
        for i in range(max(ci - 1, 0), min(ci + 2, nx)):
            for j in range(max(cj - 1, 0), min(cj + 2, ny)):
                hits[i, j] += 1
        dx = wx[k] - bx[k]
        dy = wy[k] - by[k]
        L = math.sqrt(dx * dx + dy * dy)
        reach = L - margin
        if reach <= 0.0:
            continue
        ux = dx / L
        uy = dy / L
        li = -(1 << 40)
        lj = -(1 << 40)
        for q in range(int(reach / step) + 1):
            t = q * step
            i = int(math.floor((bx[k] + ux * t - ox) / res))
            j = int(math.floor((by[k] + uy * t - oy) / res))
            if i == li and j == lj:
                continue
            li = i
            lj = j
            if i < 0 or j < 0 or i >= nx or j >= ny:
                continue
            miss[i, j] += 1


@numba.njit(cache=True)
def _nearest_grid(px, py, ox, oy, res, nx, ny, radius, idx, d2):
    """idx[i, j] = index of the point nearest to cell (i, j)'s centre within ``radius``
    (-1: none); d2 the squared distance (the caller fills it with radius^2)."""
    rad = int(math.ceil(radius / res))
    for k in range(px.shape[0]):
        fx = (px[k] - ox) / res
        fy = (py[k] - oy) / res
        ci = int(math.floor(fx))
        cj = int(math.floor(fy))
        for i in range(max(ci - rad, 0), min(ci + rad + 1, nx)):
            dx = (i + 0.5 - fx) * res
            for j in range(max(cj - rad, 0), min(cj + rad + 1, ny)):
                dy = (j + 0.5 - fy) * res
                q = dx * dx + dy * dy
                if q < d2[i, j]:
                    d2[i, j] = q
                    idx[i, j] = k


@numba.njit(cache=True)
def _icp(idx, ox, oy, res, qx, qy, nqx, nqy, sx, sy, pose, iters, max_corr, huber,
         max_dev_t, max_dev_r, out):
    """Point-to-line ICP of the scan (sx, sy) onto the targets q with unit normals nq,
    correspondences from the nearest-target grid ``idx``, Huber-weighted, damped Gauss-
    Newton; the pose stays within max_dev_t [m] / max_dev_r [rad] of ``pose``.
    out = [x, y, psi, inliers]."""
    nx, ny = idx.shape
    x = pose[0]
    y = pose[1]
    psi = pose[2]
    H = np.zeros((3, 3))
    g = np.zeros(3)
    n_in = 0
    for _it in range(iters):
        H[:, :] = 0.0
        g[:] = 0.0
        c = math.cos(psi)
        s = math.sin(psi)
        n_in = 0
        for p in range(sx.shape[0]):
            rx = c * sx[p] - s * sy[p]
            ry = s * sx[p] + c * sy[p]
            wx = x + rx
            wy = y + ry
            i = int(math.floor((wx - ox) / res))
            j = int(math.floor((wy - oy) / res))
            if i < 0 or j < 0 or i >= nx or j >= ny:
                continue
            k = idx[i, j]
            if k < 0:
                continue
            ex = wx - qx[k]
            ey = wy - qy[k]
            if ex * ex + ey * ey > max_corr * max_corr:
                continue
            r = nqx[k] * ex + nqy[k] * ey
            J0 = nqx[k]
            J1 = nqy[k]
            J2 = nqx[k] * (-ry) + nqy[k] * rx
            w = 1.0
            if abs(r) > huber:
                w = huber / abs(r)
            n_in += 1
            g[0] -= w * J0 * r
            g[1] -= w * J1 * r
            g[2] -= w * J2 * r
            H[0, 0] += w * J0 * J0
            H[0, 1] += w * J0 * J1
            H[0, 2] += w * J0 * J2
            H[1, 1] += w * J1 * J1
            H[1, 2] += w * J1 * J2
            H[2, 2] += w * J2 * J2
        if n_in < 10:
            break
        H[1, 0] = H[0, 1]
        H[2, 0] = H[0, 2]
        H[2, 1] = H[1, 2]
        tr = H[0, 0] + H[1, 1] + H[2, 2]
        for d in range(3):
            H[d, d] += 1e-3 * tr + 1e-9
        step = np.linalg.solve(H, g)
        x += step[0]
        y += step[1]
        psi += step[2]
        # stay near the search's optimum (the search decided the basin)
        ddx = x - pose[0]
        ddy = y - pose[1]
        dd = math.sqrt(ddx * ddx + ddy * ddy)
        if dd > max_dev_t:
            x = pose[0] + ddx * max_dev_t / dd
            y = pose[1] + ddy * max_dev_t / dd
        if psi - pose[2] > max_dev_r:
            psi = pose[2] + max_dev_r
        elif psi - pose[2] < -max_dev_r:
            psi = pose[2] - max_dev_r
        if abs(step[0]) + abs(step[1]) < 1e-5 and abs(step[2]) < 1e-6:
            break
    out[0] = x
    out[1] = y
    out[2] = psi
    out[3] = n_in


# ======================================================================================
# likelihood field and matching (pure functions)
# ======================================================================================
@dataclass
class LikelihoodField:
    """A likelihood field with its max-pooled pyramid (level h: max over 2^h boxes)."""

    pyramid: np.ndarray
    """(H + 1, nx, ny) float64; level 0 is the field."""
    origin: tuple[float, float]
    resolution: float
    targets: tuple | None = None
    """(qx, qy, nx, ny): points with unit normals for the point-to-line refinement."""
    nearest: np.ndarray | None = None
    """(nx, ny) index of the nearest target per cell (-1: none within the radius)."""
    outside: float = 0.0
    """The field's value off its grid (the unknown-space credit, or 0)."""

    @property
    def field(self) -> np.ndarray:
        return self.pyramid[0]


def build_field(px: np.ndarray, py: np.ndarray, center: tuple[float, float], half_m: float,
                resolution: float, sigma: float, depth: int,
                targets: tuple | None = None, corr_m: float = 0.3, *,
                views: np.ndarray | None = None, fov: tuple[float, float] = (-math.pi, math.pi),
                unknown: float = 0.0, view_range: float = 40.0, rays: tuple | None = None,
                dynamic: tuple = (0, 1.0, 0.2, 0.0)) -> LikelihoodField:
    """The field of points (px, py) on a square grid of half edge ``half_m`` around
    ``center`` (or, ``half_m`` = (x0, x1, y0, y1), on that box), clipped to the points'
    extent + 3 sigma, with ``depth`` pooled levels.  ``unknown`` > 0 with ``views`` ((m, 3)
    scanner poses whose beams span ``fov`` out to ``view_range``): cells none of them saw,
    and everything off the grid, score at least ``unknown`` (:func:`_unknown_fill`).
    ``rays`` = (bx, by, wx, wy) (the submap's beams, scanner to return) with ``dynamic`` =
    (min passes, ratio, margin [m], free score), min passes > 0: the dynamic-return test of
    ``CorrConfig.dynamic_min_miss`` (:func:`_free_hits`) drops the points and targets in
    cells seen through; a free score < 0 is the value of the cells seen free."""
    res = float(resolution)
    m = 3.0 * sigma + res
    if isinstance(half_m, tuple):
        bx0, bx1, by0, by1 = half_m
    else:
        bx0, bx1 = center[0] - half_m, center[0] + half_m
        by0, by1 = center[1] - half_m, center[1] + half_m
    if px.size:
        x0 = max(bx0, float(px.min()) - m)
        x1 = min(bx1, float(px.max()) + m)
        y0 = max(by0, float(py.min()) - m)
        y1 = min(by1, float(py.max()) + m)
    else:
        x0, x1, y0, y1 = center[0] - res, center[0] + res, center[1] - res, center[1] + res
    x1 = max(x1, x0 + res)
    y1 = max(y1, y0 + res)
    ox = math.floor(x0 / res) * res
    oy = math.floor(y0 / res) * res
    nx = int(math.ceil((x1 - ox) / res)) + 1
    ny = int(math.ceil((y1 - oy) / res)) + 1
    pyr = np.empty((depth + 1, nx, ny), dtype=np.float32)  # levels >= 1: all written
    pyr[0] = 0.0
    free = None
    if rays is not None and dynamic[0] > 0 and rays[0].size:
        miss = np.zeros((nx, ny), dtype=np.int32)
        hits = np.zeros((nx, ny), dtype=np.int32)
        _free_hits(*(np.ascontiguousarray(a, dtype=np.float64) for a in rays), ox, oy, res,
                   float(dynamic[2]), miss, hits)
        seen = (miss >= int(dynamic[0])) & (miss > float(dynamic[1]) * hits)

        def moved(x, y):
            i = np.floor((np.asarray(x) - ox) / res).astype(np.int64)
            j = np.floor((np.asarray(y) - oy) / res).astype(np.int64)
            ok = (i >= 0) & (j >= 0) & (i < nx) & (j < ny)
            out = np.zeros(i.shape, dtype=bool)
            out[ok] = seen[i[ok], j[ok]]
            return out

        keep = ~moved(px, py)
        px, py = np.asarray(px)[keep], np.asarray(py)[keep]
        if targets is not None and targets[0].size:
            keep = ~moved(targets[0], targets[1])
            targets = tuple(np.asarray(a)[keep] for a in targets)
        if dynamic[3] < 0.0:
            free = seen
    if px.size:
        # the points snapped to their cells, each cell once (overlapping scans hit the
        # same cells); the sub-cell precision comes from the point-to-line refinement
        ci = np.floor((np.asarray(px) - ox) / res).astype(np.int64)
        cj = np.floor((np.asarray(py) - oy) / res).astype(np.int64)
        ok = (ci >= -1000) & (ci < nx + 1000) & (cj >= -1000) & (cj < ny + 1000)
        key = np.unique(ci[ok] * (ny + 2000) + cj[ok] + 1000 * (ny + 2000) + 1000)
        ci = key // (ny + 2000) - 1000
        cj = key % (ny + 2000) - 1000
        rad = int(math.ceil(3.0 * sigma / res))
        o = np.arange(-rad, rad + 1) * res
        kern = np.exp(-(o[:, None] ** 2 + o[None, :] ** 2) / (2.0 * sigma * sigma))
        _splat_cells(ci, cj, kern.astype(np.float32), pyr[0])
    if free is not None:
        pyr[0][free] = np.float32(dynamic[3])
    if unknown > 0.0 and views is not None and len(views):
        v = np.asarray(views, dtype=np.float64).reshape(-1, 3)
        _unknown_fill(pyr[0], ox, oy, res, max(int(round(0.2 / res)), 1),
                      np.ascontiguousarray(v[:, 0]), np.ascontiguousarray(v[:, 1]),
                      np.ascontiguousarray(v[:, 2]), float(fov[0]), float(fov[1]),
                      float(view_range), np.float32(unknown))
    for h in range(1, depth + 1):
        _pool(pyr[h - 1], 1 << (h - 1), pyr[h])
    lf = LikelihoodField(pyr, (ox, oy), res,
                         outside=float(unknown) if unknown > 0.0 and views is not None else 0.0)
    if targets is not None and targets[0].size:
        idx = np.full((nx, ny), -1, dtype=np.int64)
        d2 = np.full((nx, ny), corr_m * corr_m)
        tq = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in targets)
        _nearest_grid(tq[0], tq[1], ox, oy, res, nx, ny, float(corr_m), idx, d2)
        lf.targets = tq
        lf.nearest = idx
    return lf


@dataclass(frozen=True)
class MatchResult:
    pose: np.ndarray
    """(3,) refined pose."""
    score: float
    """Mean field value at the endpoints at ``pose`` (0..1)."""
    grid_score: float
    """Raw mean score of the search's discretised optimum."""


def angle_step(sx: np.ndarray, sy: np.ndarray, res: float, lo: float, hi: float) -> float:
    """Heading step: one cell at the 90th-percentile range, within [lo, hi]."""
    if sx.size == 0:
        return hi
    r90 = float(np.percentile(np.hypot(sx, sy), 90))
    return min(max(res / max(r90, 1e-3), lo), hi)


def match_scan(lf: LikelihoodField, sx: np.ndarray, sy: np.ndarray, guess: np.ndarray,
               radius_m: float, angle_rad: float, cfg: CorrConfig,
               prior_per_m: float | None = None, prior_per_rad: float | None = None,
               prior_pose: np.ndarray | None = None, exclude: tuple | None = None,
               gap: tuple | None = None) -> MatchResult:
    """Exhaustive (branch-and-bound) search of the window around ``guess``, then
    Gauss-Newton refinement; the scan's body-frame endpoints (sx, sy).  The motion prior
    is centred on ``prior_pose`` (default: ``guess``).  ``exclude`` = ((x, y), r): search
    only translations farther than r [m] from (x, y) (the runner-up of an earlier match).
    ``gap`` = (last pose, weight, gap_m, gap_rad): the keyframe-gap penalty of
    :func:`_bnb` around the last pose (0 weight: none)."""
    res = lf.resolution
    dpsi = angle_step(sx, sy, res, cfg.angle_step_min_rad, cfg.angle_step_max_rad)
    n_rot = int(math.ceil(angle_rad / dpsi))
    n_t = int(math.ceil(radius_m / res))
    depth = lf.pyramid.shape[0] - 1
    out = np.zeros(5)
    pt = cfg.prior_per_m if prior_per_m is None else prior_per_m
    pr = cfg.prior_per_rad if prior_per_rad is None else prior_per_rad
    if depth < 0 or sx.size == 0:
        return MatchResult(np.asarray(guess, dtype=np.float64).copy(), 0.0, 0.0)
    pp = guess if prior_pose is None else prior_pose
    pcx = (float(pp[0]) - float(guess[0])) / res
    pcy = (float(pp[1]) - float(guess[1])) / res
    pca = ssa(float(pp[2]) - float(guess[2]))
    exx = exy = 0.0
    exr = -1.0
    if exclude is not None:
        exx = (float(exclude[0][0]) - float(guess[0])) / res
        exy = (float(exclude[0][1]) - float(guess[1])) / res
        exr = float(exclude[1]) / res
    gw, glx, gly, gla, gd, gr = 0.0, 0.0, 0.0, 0.0, 1.0, 1.0
    if gap is not None and gap[1] > 0.0:
        gw, gd, gr = float(gap[1]), float(gap[2]), float(gap[3])
        glx = (float(gap[0][0]) - float(guess[0])) / res
        gly = (float(gap[0][1]) - float(guess[1])) / res
        gla = ssa(float(gap[0][2]) - float(guess[2]))
    _bnb(lf.pyramid, lf.origin[0], lf.origin[1], res, sx, sy, float(guess[0]), float(guess[1]),
         float(guess[2]), dpsi, n_rot, n_t, float(pt), float(pr), pcx, pcy, pca, exx, exy, exr,
         float(cfg.prior_per_m2) if pt > 0 else 0.0, out, float(lf.outside), gw, glx, gly, gla,
         gd, gr)
    if out[0] < -1e8:  # nothing outside the exclusion
        return MatchResult(np.asarray(guess, dtype=np.float64).copy(), 0.0, 0.0)
    # the search treats each endpoint as its cell (cell lower corner at ox + i res): the
    # translation optimum is therefore known to one cell; refine on the interpolated field
    start = np.array([out[1], out[2], out[3]])
    ref = np.zeros(4)
    if lf.nearest is not None and cfg.icp_iterations > 0:
        q = lf.targets
        _icp(lf.nearest, lf.origin[0], lf.origin[1], res, q[0], q[1], q[2], q[3], sx, sy,
             start, int(cfg.icp_iterations), float(cfg.icp_corr_m), float(cfg.icp_huber_m),
             2.0 * res, max(2.0 * dpsi, 0.02), ref)
        if ref[3] >= 10:
            start = np.array([ref[0], ref[1], ref[2]])
            iters = 0
        else:
            iters = int(cfg.refine_iterations)
    else:
        iters = int(cfg.refine_iterations)
    _refine(lf.pyramid[0], lf.origin[0], lf.origin[1], res, sx, sy, start, iters, 2.0 * res,
            ref, float(lf.outside))
    pose = np.array([ref[0], ref[1], ssa(ref[2])])
    return MatchResult(pose, float(ref[3]), float(out[4]))


def normals(sx: np.ndarray, sy: np.ndarray, link_rad: float, link_max: float) -> tuple:
    """(x, y, nx, ny) of the endpoints whose two neighbours (in beam order) are linked as in
    :func:`densify`: the unit normal of the chord between the neighbours."""
    n = sx.shape[0]
    if n < 3:
        z = np.zeros(0)
        return z, z, z, z
    r = np.hypot(sx, sy)
    d = np.hypot(np.diff(sx), np.diff(sy))
    lim = np.minimum(link_max, link_rad * np.minimum(r[:-1], r[1:]))
    ok = d <= lim
    both = ok[:-1] & ok[1:]
    tx = sx[2:] - sx[:-2]
    ty = sy[2:] - sy[:-2]
    tn = np.hypot(tx, ty)
    both &= tn > 1e-9
    i = np.flatnonzero(both)
    return (np.ascontiguousarray(sx[1:-1][i]), np.ascontiguousarray(sy[1:-1][i]),
            np.ascontiguousarray(-ty[i] / tn[i]), np.ascontiguousarray(tx[i] / tn[i]))


def densify(sx: np.ndarray, sy: np.ndarray, step: float, link_rad: float, link_max: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """The scan's endpoints (in beam order) plus points every ``step`` [m] on the segment
    between consecutive endpoints closer than min(link_max, link_rad x range) [m]: a wall
    seen with beams 1° apart is then a line in the field, not a row of dots 0.2-0.9 m
    apart (between which a later scan's endpoints would fall into dips)."""
    n = sx.shape[0]
    if n < 2 or step <= 0.0:
        return sx, sy
    dx = np.diff(sx)
    dy = np.diff(sy)
    d = np.hypot(dx, dy)
    r = np.minimum(np.hypot(sx[:-1], sy[:-1]), np.hypot(sx[1:], sy[1:]))
    link = (d <= np.minimum(link_max, link_rad * r)) & (d > step)
    if not np.any(link):
        return sx, sy
    m = np.ceil(d[link] / step).astype(np.int64)
    rep = np.repeat(np.arange(m.size), m - 1)
    frac = (np.arange(rep.size) - np.repeat(np.cumsum(m - 1) - (m - 1), m - 1) + 1) / np.repeat(m, m - 1)
    i0 = np.flatnonzero(link)[rep]
    ex = sx[i0] + frac * dx[i0]
    ey = sy[i0] + frac * dy[i0]
    return np.concatenate([sx, ex]), np.concatenate([sy, ey])


def reach_box(sx: np.ndarray, sy: np.ndarray, guess, radius_m: float, angle_rad: float
              ) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) holding the scan's endpoints at every pose of the search window
    (headings sampled, plus the chord error between the samples, the radius and 1 m)."""
    if sx.size == 0:
        g = (float(guess[0]), float(guess[1]))
        return g[0] - 1.0, g[0] + 1.0, g[1] - 1.0, g[1] + 1.0
    k = 9
    psis = float(guess[2]) + np.linspace(-angle_rad, angle_rad, k)
    c, s = np.cos(psis)[:, None], np.sin(psis)[:, None]
    wx = c * sx[None, :] - s * sy[None, :]
    wy = s * sx[None, :] + c * sy[None, :]
    rmax = float(np.sqrt(np.max(sx * sx + sy * sy)))
    step = 2.0 * angle_rad / (k - 1)
    m = rmax * (1.0 - math.cos(step / 2.0)) + rmax * math.sin(step / 2.0) + radius_m + 1.0
    return (float(guess[0] + wx.min() - m), float(guess[0] + wx.max() + m),
            float(guess[1] + wy.min() - m), float(guess[1] + wy.max() + m))


def field_of_scans(poses, scans, center, radius_m: float, cfg: CorrConfig) -> LikelihoodField:
    """The likelihood field (and ICP targets) of body-frame scans ``scans`` [(sx, sy), ...]
    at ``poses`` for a search of half edge ``radius_m`` around ``center`` (x, y)."""
    xs, ys, tq = [], [], [[], [], [], []]
    for p, (sx, sy) in zip(poses, scans):
        p = np.asarray(p, dtype=np.float64)
        dx, dy = densify(sx, sy, cfg.densify_step_m, cfg.link_per_m, cfg.link_max_m)
        wx, wy = _to_world(p, dx, dy)
        xs.append(wx)
        ys.append(wy)
        bx, by, bnx, bny = normals(sx, sy, cfg.link_per_m, cfg.link_max_m)
        tx, ty = _to_world(p, bx, by)
        c, s = math.cos(p[2]), math.sin(p[2])
        for lst, v in zip(tq, (tx, ty, c * bnx - s * bny, s * bnx + c * bny)):
            lst.append(v)
    n_t = int(math.ceil(radius_m / cfg.resolution_m))
    depth = max(int(math.ceil(math.log2(2 * n_t + 1))), 1)
    targets = tuple(np.concatenate(v) for v in tq) if cfg.icp_iterations > 0 else None
    return build_field(np.concatenate(xs), np.concatenate(ys), center,
                       cfg.range_max_m + radius_m + 1.0, cfg.resolution_m, cfg.sigma_m, depth,
                       targets, cfg.icp_corr_m)


def _mean_field(f: np.ndarray, ox: float, oy: float, res: float, sx: np.ndarray,
                sy: np.ndarray, x: float, y: float, psi: float) -> float:
    """Mean bilinear field value of the body-frame endpoints (sx, sy) at pose (x, y, psi)
    (0 outside the field)."""
    if sx.size == 0:
        return 0.0
    c, s = math.cos(psi), math.sin(psi)
    fx = (x + c * sx - s * sy - ox) / res - 0.5
    fy = (y + s * sx + c * sy - oy) / res - 0.5
    i = np.floor(fx).astype(np.int64)
    j = np.floor(fy).astype(np.int64)
    ok = (i >= 0) & (j >= 0) & (i + 1 < f.shape[0]) & (j + 1 < f.shape[1])
    i, j, ax, ay = i[ok], j[ok], (fx - np.floor(fx))[ok], (fy - np.floor(fy))[ok]
    v = ((1 - ax) * (1 - ay) * f[i, j] + ax * (1 - ay) * f[i + 1, j]
         + (1 - ax) * ay * f[i, j + 1] + ax * ay * f[i + 1, j + 1])
    return float(np.sum(v)) / sx.size


def _decimate(sx: np.ndarray, sy: np.ndarray, n_max: int) -> tuple[np.ndarray, np.ndarray]:
    if sx.shape[0] <= n_max:
        return sx, sy
    k = int(math.ceil(sx.shape[0] / n_max))
    return np.ascontiguousarray(sx[::k]), np.ascontiguousarray(sy[::k])


def _to_world(pose: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[0] + c * sx - s * sy, pose[1] + s * sx + c * sy


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], ssa(a[2] + b[2])])


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, ssa(b[2] - a[2])])


def _inverse(a: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], ssa(-a[2])])


def warmup() -> None:
    """Compile (or load from numba's cache) the kernels."""
    rng = np.random.default_rng(0)
    px = rng.uniform(-3, 3, 50)
    py = rng.uniform(-3, 3, 50)
    lf = build_field(px, py, (0.0, 0.0), 5.0, 0.1, 0.15, 4)
    match_scan(lf, px, py, np.zeros(3), 0.3, 0.05, CorrConfig())


# ======================================================================================
# SLAM
# ======================================================================================
@dataclass
class CorrStats:
    rejected: int = 0
    candidates: int = 0
    accepted: int = 0
    rejected_score: int = 0
    rejected_contradiction: int = 0
    optimisations: int = 0
    rebuilds: int = 0
    branches: int = 0
    branches_switched: int = 0


class CorrelativeSLAM:
    """Correlative likelihood-field front end (+ pose graph with loop closure).

    ``update(angles, ranges, t)`` -> :class:`~console.gnc.slam.SlamResult` (``score``: the
    mean likelihood-field value at the endpoints); :meth:`trajectory`; :meth:`global_map`
    (a :class:`~console.gnc.slam.HectorSLAM` with every scan ray-traced at its pose, for
    the map files); :meth:`optimise` (the final pose-graph pass).
    """

    def __init__(self, cfg: CorrConfig | None = None, *, initial_pose=(0.0, 0.0, 0.0),
                 map_cfg: SlamConfig | None = None) -> None:
        self.cfg = (cfg if cfg is not None else CorrConfig()).check()
        self.map_cfg = map_cfg if map_cfg is not None else SlamConfig()
        self.initial_pose = np.asarray(initial_pose, dtype=np.float64).reshape(3).copy()
        self.stats = CorrStats()
        self._poses: list[np.ndarray] = []      # graph estimate per scan
        self._times: list[float | None] = []
        self._pts: list[tuple[np.ndarray, np.ndarray]] = []
        self._dense: list[tuple[np.ndarray, np.ndarray]] = []
        self._normals: list[tuple] = []
        self._raw: list[tuple[np.ndarray, np.ndarray]] = []
        self._matched: list[bool] = []
        self._lost = 0
        self._fov: tuple[float, float] | None = None
        self._gap_on = True
        self._gap_n = 0
        self._gap_in = 0
        self._vel = np.zeros(3)
        self._edges: list[tuple[int, int, np.ndarray, np.ndarray, bool]] = []
        self._dirty = False
        self._last_opt = 0
        self._path_since_loop = 0.0
        self._last_loop = -10**9
        self.trace: list | None = None
        """A list to note every loop-closure verification in (k, anchor, score, score at
        the estimate, matched pose, estimate); None = off."""
        self._pending: list[tuple[int, int, np.ndarray, np.ndarray]] = []
        self.map_updates = 0
        self._ratio = 0.0
        self._scores: list[float] = []
        self._pen: list[float] = []
        self._ratios: list[float] = []
        self._loop_log: list[tuple[int, bool]] = []
        """(scan, the map matched somewhere in the window) per loop verification."""
        self._npts: list[int] = []
        self._branch: tuple | None = None
        self._rerun = False
        self.ambig_trace: list | None = None
        """A list to note every runner-up search in (k, best grid score, runner-up grid
        score, runner-up pose, best pose); None = off."""

    # ------------------------------------------------------------------ state
    @property
    def pose(self) -> np.ndarray:
        return self._poses[-1].copy() if self._poses else self.initial_pose.copy()

    def trajectory(self) -> np.ndarray:
        return np.array(self._poses).reshape(-1, 3)

    def _predict(self, t: float | None, gain: float = 1.0) -> np.ndarray:
        """Last pose + ``gain`` x the last motion (in the last body frame); with
        ``time_scaled`` the motion is scaled by the ratio of the time steps (at most 3)."""
        if not self._poses:
            return self.initial_pose.copy()
        p1 = self._poses[-1]
        if len(self._poses) < 2 or self._lost:
            return p1.copy() if len(self._poses) < 2 else _compose(p1, gain * self._vel)
        p0 = self._poses[-2]
        d = _between(p0, p1)
        scale = 1.0
        t1, t0 = self._times[-1], self._times[-2]
        if (self.cfg.time_scaled and t is not None and t1 is not None and t0 is not None
                and (t1 - t0) > 1e-6):
            scale = min(max((t - t1) / (t1 - t0), 0.0), 3.0)
        self._vel = scale * d
        return _compose(p1, gain * scale * d)

    def _submap_targets(self, idx: list[int]) -> tuple:
        """World endpoints and unit normals of the submap's scans (ICP targets)."""
        xs, ys, nxs, nys = [], [], [], []
        for j in idx:
            bx, by, bnx, bny = self._normals[j]
            p = self._poses[j]
            wx, wy = _to_world(p, bx, by)
            c, s = math.cos(p[2]), math.sin(p[2])
            xs.append(wx)
            ys.append(wy)
            nxs.append(c * bnx - s * bny)
            nys.append(s * bnx + c * bny)
        if not xs:
            z = np.zeros(0)
            return z, z, z, z
        return (np.concatenate(xs), np.concatenate(ys), np.concatenate(nxs),
                np.concatenate(nys))

    def _submap_points(self, idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        xs, ys = [], []
        for j in idx:
            wx, wy = _to_world(self._poses[j], *self._dense[j])
            xs.append(wx)
            ys.append(wy)
        if not xs:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(xs), np.concatenate(ys)

    def _submap_rays(self, idx: list[int]) -> tuple:
        """(bx, by, wx, wy): every beam of the submap's scans, scanner to return (world)."""
        bxs, bys, wxs, wys = [], [], [], []
        for j in idx:
            p = self._poses[j]
            wx, wy = _to_world(p, *self._pts[j])
            bxs.append(np.full(wx.shape, p[0]))
            bys.append(np.full(wx.shape, p[1]))
            wxs.append(wx)
            wys.append(wy)
        if not wxs:
            z = np.zeros(0)
            return z, z, z, z
        return (np.concatenate(bxs), np.concatenate(bys), np.concatenate(wxs),
                np.concatenate(wys))

    def _dynamic_args(self) -> tuple:
        c = self.cfg
        return (int(c.dynamic_min_miss), float(c.dynamic_ratio), float(c.dynamic_margin_m),
                float(c.dynamic_free_score))

    def _submap_index(self, guess: np.ndarray) -> list[int]:
        """The last ``submap_scans`` accepted scans, plus (``near_radius_m`` > 0) the older
        accepted scans taken within that distance of ``guess``, nearest first, at most
        ``near_scans`` of them."""
        cfg = self.cfg
        recent = [j for j in range(len(self._poses) - 1, -1, -1) if self._matched[j]]
        idx = recent[: cfg.submap_scans]
        older = recent[cfg.submap_scans:]
        if cfg.near_radius_m > 0.0 and older:
            P = np.array([self._poses[j][:2] for j in older])
            d = np.hypot(P[:, 0] - guess[0], P[:, 1] - guess[1])
            order = np.argsort(d, kind="stable")[: cfg.near_scans]
            idx += [older[int(o)] for o in order if d[o] <= cfg.near_radius_m]
        return idx

    def _depth(self, radius_m: float) -> int:
        n_t = int(math.ceil(radius_m / self.cfg.resolution_m))
        return max(int(math.ceil(math.log2(2 * n_t + 1))), 1)

    # ------------------------------------------------------------------ update
    def update(self, angles: np.ndarray, ranges: np.ndarray, t: float | None = None
               ) -> SlamResult:
        cfg = self.cfg
        sx, sy, _ok = scan_points(angles, ranges, cfg.range_min_m, cfg.range_max_m)
        n_pts = int(sx.shape[0])
        t = None if t is None else float(t)
        if self._fov is None:
            a = np.asarray(angles, dtype=np.float64)
            a = a[np.isfinite(a)]
            self._fov = (float(a.min()), float(a.max())) if a.size else (-math.pi, math.pi)
        self._raw.append((np.asarray(angles, dtype=np.float64), np.asarray(ranges, dtype=np.float64)))
        msx, msy = _decimate(sx, sy, cfg.max_points)
        self._npts.append(n_pts)
        k = len(self._poses)
        if k == 0:
            self._push(self.initial_pose.copy(), t, (msx, msy), True, None)
            self._scores.append(1.0)
            self._pen.append(0.0)
            self._ratios.append(0.0)
            return SlamResult(self.initial_pose.copy(), np.eye(3) * 1e-4, 0, True, True, 1.0,
                              n_pts, False)
        matched, score, alt = self._step(msx, msy, n_pts, t)
        if self._branch is None and alt is not None:
            self._branch = (k, alt)
        if self._branch is not None and k - self._branch[0] >= cfg.branch_scans:
            self._resolve()
        if cfg.loop_closure:
            self._loop(k)
        pose_out = self._poses[-1].copy()
        cov = np.eye(3) * (1e-4 if matched else 1e6)
        self.map_updates += int(matched)
        return SlamResult(pose_out, cov, 0, matched, matched, float(score), n_pts, True)

    def _step(self, msx, msy, n_pts: int, t, forced: np.ndarray | None = None) -> tuple:
        """Match one scan against the local submap and push it (``forced``: push it at this
        pose, matched, without a search).  -> (matched, score, runner-up pose or None)."""
        cfg = self.cfg
        k = len(self._poses)
        prior = self._predict(t)
        guess = self._predict(t, cfg.window_gain)
        f = min(1.0 + self._lost, cfg.widen_max)
        radius, ang = cfg.search_radius_m * f, min(cfg.search_angle_rad * f, math.pi)
        matched = False
        score = 0.0
        pose = prior
        ratio = 0.0
        branch = None
        if forced is not None:
            pose, matched, score = np.asarray(forced[0], dtype=np.float64).copy(), True, forced[1]
            n_pts = 0
        idx = self._submap_index(guess) if n_pts else []
        px, py = self._submap_points(idx) if n_pts else (np.zeros(0), np.zeros(0))
        if n_pts >= 20 and px.size >= 20:
            lf = build_field(px, py, (guess[0], guess[1]), reach_box(msx, msy, guess, radius, ang),
                             cfg.resolution_m, cfg.sigma_m, self._depth(radius),
                             self._submap_targets(idx) if cfg.icp_iterations > 0 else None,
                             cfg.icp_corr_m,
                             views=np.array([self._poses[j] for j in idx])
                             if cfg.unknown_score > 0.0 else None,
                             fov=self._fov, unknown=cfg.unknown_score,
                             view_range=cfg.range_max_m,
                             rays=self._submap_rays(idx) if cfg.dynamic_min_miss > 0 else None,
                             dynamic=self._dynamic_args())
            # the scan's evidence grows with its points, the prior does not: in mean-score
            # units the prior weighs more for a scan with few returns
            wp = max(1.0, cfg.prior_ref_points / max(msx.size, 1)) if cfg.prior_ref_points > 0 else 1.0
            gap = self._gap()
            mr = match_scan(lf, msx, msy, guess, radius, ang, cfg, prior_pose=prior,
                            prior_per_m=cfg.prior_per_m * wp, prior_per_rad=cfg.prior_per_rad * wp,
                            gap=gap)
            score = mr.score
            if mr.grid_score >= cfg.min_score and np.all(np.isfinite(mr.pose)):
                pose = mr.pose
                matched = True
                want_branch = cfg.branch_scans > 0 and self._branch is None and not self._rerun
                if cfg.odom_ambig_m > 0.0 or want_branch:
                    alt = match_scan(lf, msx, msy, guess, radius, ang, cfg, prior_pose=prior,
                                     prior_per_m=cfg.prior_per_m * wp,
                                     prior_per_rad=cfg.prior_per_rad * wp,
                                     exclude=((mr.pose[0], mr.pose[1]),
                                              max(cfg.odom_ambig_m, cfg.branch_min_m)),
                                     gap=gap)
                    ratio = alt.grid_score / max(mr.grid_score, 1e-9)
                    if self.ambig_trace is not None:
                        self.ambig_trace.append((k, mr.grid_score, alt.grid_score,
                                                 alt.pose.copy(), mr.pose.copy()))
                    if (want_branch and ratio >= cfg.branch_ratio
                            and alt.grid_score >= cfg.min_score):
                        branch = (alt.pose.copy(), float(alt.score))
        self._ratio = ratio if cfg.odom_ambig_m > 0.0 else 0.0
        if matched:
            self._lost = 0
        else:
            self._lost += 1
            self.stats.rejected += 1
        prev = self._poses[-1]
        self._push(pose, t, (msx, msy), matched, prev)
        # the matcher's objective at the chosen pose: score - the motion prior's penalty
        dp = math.hypot(pose[0] - prior[0], pose[1] - prior[1])
        pen = cfg.prior_per_m * dp + cfg.prior_per_rad * abs(ssa(float(pose[2]) - float(prior[2])))
        z = _between(prev, pose)
        zd, zr = math.hypot(z[0], z[1]), abs(float(z[2]))
        if matched and forced is None and cfg.gap_weight > 0.0:
            if self._gap_on:
                pen += cfg.gap_weight * max(1.0 - zd / cfg.gap_m, 0.0) \
                    * max(1.0 - zr / cfg.gap_rad, 0.0)
            if ratio < cfg.gap_learn_ratio and not self._rerun:
                self._gap_n += 1
                self._gap_in += int(zd < cfg.gap_m and zr < cfg.gap_rad)
                if (self._gap_n >= cfg.gap_learn_scans
                        and self._gap_in > cfg.gap_max_fraction * self._gap_n):
                    self._gap_on = False
        self._scores.append(float(score) - pen if matched else 0.0)
        self._pen.append(pen if matched else 0.0)
        self._ratios.append(float(ratio))
        return matched, score, branch

    def _gap(self) -> tuple | None:
        """The keyframe-gap prior's arguments for :func:`match_scan` (None: off)."""
        c = self.cfg
        if c.gap_weight <= 0.0 or not self._gap_on or not self._poses:
            return None
        return (self._poses[-1], c.gap_weight, c.gap_m, c.gap_rad)

    def _resolve(self) -> None:
        """Multiple hypotheses, two at a time: scan b's match was ambiguous (its runner-up,
        farther than ``branch_min_m``, scored at least ``branch_ratio`` of it).  After
        ``branch_scans`` more scans on the best, re-run scans b.. from the runner-up and
        keep the branch whose scans b.. score better in sum on the matcher's own objective
        (mean field value on the branch's local submap minus the motion prior's penalty)."""
        cfg = self.cfg
        b, alt = self._branch
        self._branch = None
        n = len(self._poses)
        if cfg.branch_old_map:
            old = [j for j in range(b - 1, -1, -1) if self._matched[j]][: cfg.submap_scans]
            poses_a = [self._poses[j] for j in range(b, n)]
            pen_a = self._pen[b:n]
        else:
            sum_a = float(np.sum(self._scores[b:n]))
        saved = self._snapshot(b)
        self._truncate(b)
        self._rerun = True
        try:
            self._step(*self._pts_at(saved, b), forced=alt)
            for j in range(b + 1, n):
                self._step(*self._pts_at(saved, j))
        finally:
            self._rerun = False
        if cfg.branch_old_map:
            poses_b = [self._poses[j] for j in range(b, n)]
            sum_a, sum_b = self._old_map_scores(old, b, n, poses_a, poses_b)
            sum_a -= float(np.sum(pen_a))
            sum_b -= float(np.sum(self._pen[b:n]))
        else:
            sum_b = float(np.sum(self._scores[b:n]))
        self.stats.branches += 1
        if self.ambig_trace is not None:
            self.ambig_trace.append(("branch", b, sum_a, sum_b, saved["_poses"][b - 1].copy(),
                                     saved["_poses"][b].copy(), np.asarray(alt[0]).copy()))
        if sum_b > sum_a + cfg.branch_margin:
            self.stats.branches_switched += 1
            return
        self._restore(saved)

    def _old_map_scores(self, old: list[int], b: int, n: int, poses_a, poses_b) -> tuple:
        """Summed mean field value of scans b..n-1 at the two branches' poses on the field
        of the submap before b (the map both branches share)."""
        cfg = self.cfg
        px, py = self._submap_points(old)
        wxs, wys = [], []
        for P in (poses_a, poses_b):
            for j, p in zip(range(b, n), P):
                wx, wy = _to_world(p, *self._pts[j])
                wxs.append(wx)
                wys.append(wy)
        wx, wy = np.concatenate(wxs), np.concatenate(wys)
        box = (float(wx.min()) - 1.0, float(wx.max()) + 1.0, float(wy.min()) - 1.0,
               float(wy.max()) + 1.0)
        lf = build_field(px, py, (0.0, 0.0), box, cfg.resolution_m, cfg.sigma_m, 1)
        out = []
        for P in (poses_a, poses_b):
            tot = 0.0
            for j, p in zip(range(b, n), P):
                sx, sy = self._pts[j]
                tot += _mean_field(lf.pyramid[0], lf.origin[0], lf.origin[1],
                                   lf.resolution, sx, sy, float(p[0]), float(p[1]), float(p[2]))
            out.append(tot)
        return out[0], out[1]

    _BRANCH_LISTS = ("_poses", "_times", "_pts", "_normals", "_dense", "_matched", "_scores",
                     "_pen", "_ratios")

    def _snapshot(self, b: int) -> dict:
        d = {name: list(getattr(self, name)) for name in self._BRANCH_LISTS}
        d["_edges"] = list(self._edges)
        d["_pending"] = list(self._pending)
        d["_dirty"] = self._dirty
        d["_npts"] = list(self._npts)
        for name in ("_lost", "_vel", "_path_since_loop", "_ratio"):
            d[name] = getattr(self, name)
        d["rejected"] = self.stats.rejected
        return d

    def _pts_at(self, saved: dict, j: int) -> tuple:
        msx, msy = saved["_pts"][j]
        return msx, msy, saved["_npts"][j], saved["_times"][j]

    def _truncate(self, b: int) -> None:
        for name in self._BRANCH_LISTS:
            del getattr(self, name)[b:]
        drop = [e for e in self._edges if not e[4] and e[1] >= b]
        self._path_since_loop -= sum(math.hypot(e[2][0], e[2][1]) for e in drop)
        self._path_since_loop = max(self._path_since_loop, 0.0)
        # the loop edges and pending closures of the scans from b on belong to the branch
        self._edges = [e for e in self._edges if e[1] < b]
        self._pending = [h for h in self._pending if h[0] < b]
        self._dirty = True
        self._vel = np.zeros(3)
        self._lost = 0

    def _restore(self, saved: dict) -> None:
        for name in self._BRANCH_LISTS:
            setattr(self, name, saved[name])
        self._edges = saved["_edges"]
        self._pending = saved["_pending"]
        self._dirty = saved["_dirty"]
        for name in ("_lost", "_vel", "_path_since_loop", "_ratio"):
            setattr(self, name, saved[name])
        self.stats.rejected = saved["rejected"]

    def _push(self, pose, t, pts, matched, prev) -> None:
        k = len(self._poses)
        self._poses.append(np.asarray(pose, dtype=np.float64).copy())
        self._times.append(t)
        self._pts.append(pts)
        c = self.cfg
        self._normals.append(normals(pts[0], pts[1], c.link_per_m, c.link_max_m))
        self._dense.append(densify(pts[0], pts[1], c.densify_step_m, c.link_per_m, c.link_max_m)
                           if c.densify_step_m > 0 else pts)
        self._matched.append(bool(matched))
        if prev is not None:
            z = _between(prev, pose)
            step = math.hypot(z[0], z[1])
            c = self.cfg
            if matched:
                sig = np.array([c.odom_sigma_m + c.odom_sigma_per_m * step] * 2
                               + [c.odom_sigma_rad + c.odom_sigma_per_rad * abs(z[2])])
                r0 = c.odom_ambig_ratio
                if c.odom_ambig_m > 0.0 and self._ratio > r0 and r0 < 1.0:
                    sig = sig * (1.0 + (c.odom_ambig_scale - 1.0)
                                 * min((self._ratio - r0) / (1.0 - r0), 1.0))
            else:
                sig = np.array([1.0, 1.0, 0.5])
            self._edges.append((k - 1, k, z, sig, False))
            self._path_since_loop += step

    # ------------------------------------------------------------------ loop closure
    def _loop(self, k: int) -> None:
        cfg = self.cfg
        if k < cfg.loop_min_age_scans or k % cfg.loop_every != 0 or not self._matched[k]:
            return
        if k - self._last_loop < cfg.loop_every:
            return
        cur = self._poses[k]
        grow = cfg.loop_growth * self._path_since_loop
        rad = cfg.loop_radius_m + grow
        old = np.array(self._poses[: k - cfg.loop_min_age_scans + 1])
        d = np.hypot(old[:, 0] - cur[0], old[:, 1] - cur[1])
        if d.size == 0 or d.min() > rad:
            return
        c = int(np.argmin(d))
        h = cfg.loop_submap_scans // 2
        lim = k - cfg.loop_min_age_scans
        idx = [j for j in range(max(c - h, 0), min(c + h + 1, lim + 1)) if self._matched[j]]
        if len(idx) < 3:
            return
        self.stats.candidates += 1
        px, py = self._submap_points(idx)
        # the current scan stacked with the ones before it, in the current scan's frame
        sx, sy = self._stack(k)
        radius = min(cfg.loop_search_radius_m + grow, cfg.loop_search_max_m)
        lres = cfg.loop_resolution_m if cfg.loop_resolution_m > 0 else cfg.resolution_m
        n_t = int(math.ceil(radius / lres))
        lf = build_field(px, py, (cur[0], cur[1]),
                         reach_box(sx, sy, cur, radius, cfg.loop_search_angle_rad),
                         lres, cfg.loop_field_sigma_m if cfg.loop_field_sigma_m > 0
                         else cfg.sigma_m * lres / cfg.resolution_m,
                         max(int(math.ceil(math.log2(2 * n_t + 1))), 1),
                         self._submap_targets(idx) if cfg.icp_iterations > 0 else None,
                         cfg.icp_corr_m,
                         rays=self._submap_rays(idx)
                         if cfg.dynamic_min_miss > 0 and cfg.dynamic_loop else None,
                         dynamic=self._dynamic_args())
        mr = match_scan(lf, sx, sy, cur, radius, cfg.loop_search_angle_rad, cfg,
                        prior_per_m=0.0, prior_per_rad=0.0)
        here = match_scan(lf, sx, sy, cur, 0.0, 0.0, cfg, 0.0, 0.0)
        if self.trace is not None:
            self.trace.append((k, idx[0], mr.score, here.score, mr.pose.copy(), cur.copy()))
        if mr.score < cfg.loop_min_score or mr.score < here.score + cfg.loop_min_margin:
            self.stats.rejected_score += 1
            self._loop_log.append((k, False))
            return
        self._loop_log.append((k, True))
        if cfg.loop_unique_m > 0.0:
            # a corridor matches all along itself: the best translation farther than
            # loop_unique_m away must score clearly less
            alt = match_scan(lf, sx, sy, cur, radius, cfg.loop_search_angle_rad, cfg,
                             prior_per_m=0.0, prior_per_rad=0.0,
                             exclude=((mr.pose[0], mr.pose[1]), cfg.loop_unique_m))
            if alt.grid_score > mr.grid_score * cfg.loop_unique_ratio:
                self.stats.rejected_contradiction += 1
                return
        anchor = idx[0]
        z = _between(self._poses[anchor], mr.pose)
        # the correction this closure implies for the current pose (world frame)
        corr = _compose(mr.pose, _inverse(cur))
        hyp = (k, anchor, z, corr)
        self._pending = [h for h in self._pending if k - h[0] <= cfg.loop_confirm_scans]
        agree = None
        for h in self._pending:
            q = _compose(h[3], cur)
            if (math.hypot(q[0] - mr.pose[0], q[1] - mr.pose[1]) <= cfg.loop_confirm_m
                    and abs(ssa(q[2] - mr.pose[2])) <= cfg.loop_confirm_rad):
                agree = h
                break
        if cfg.loop_confirm_scans > 0 and agree is None:
            self._pending.append(hyp)
            return
        sig = np.array([cfg.loop_sigma_m, cfg.loop_sigma_m, cfg.loop_sigma_rad])
        for h in ([agree] if agree is not None else []) + [hyp]:
            self._edges.append((h[1], h[0], h[2], sig, True))
            self.stats.accepted += 1
        self._pending = [h for h in self._pending if h is not agree]
        self._dirty = True
        self._last_loop = k
        self._path_since_loop = 0.0
        if k - self._last_opt >= cfg.optimise_every:
            self.optimise()

    def _stack(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Endpoints of scan k and the ``loop_stack - 1`` matched scans before it, in scan
        k's frame at their current estimates."""
        xs, ys = [self._pts[k][0]], [self._pts[k][1]]
        inv = _inverse(self._poses[k])
        j = k - 1
        while j >= 0 and len(xs) < self.cfg.loop_stack:
            if self._matched[j]:
                rel = _compose(inv, self._poses[j])
                wx, wy = _to_world(rel, *self._pts[j])
                xs.append(wx)
                ys.append(wy)
            j -= 1
        return np.ascontiguousarray(np.concatenate(xs)), np.ascontiguousarray(np.concatenate(ys))

    def optimise(self) -> None:
        if not self._dirty or len(self._poses) < 2:
            return
        import gtsam

        graph = gtsam.NonlinearFactorGraph()
        init = gtsam.Values()
        for i, p in enumerate(self._poses):
            init.insert(i, gtsam.Pose2(float(p[0]), float(p[1]), float(p[2])))
        p0 = self._poses[0]
        graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(*map(float, p0)),
                                         gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-6] * 3))))
        for i, j, z, sig, robust in self._edges:
            nm = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sig, dtype=np.float64))
            if robust:
                nm = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Cauchy.Create(self.cfg.robust_k), nm)
            elif self.cfg.odom_robust_k > 0.0:
                nm = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Cauchy.Create(self.cfg.odom_robust_k), nm)
            graph.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*map(float, z)), nm))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(50)
        result = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize()
        for i in range(len(self._poses)):
            q = result.atPose2(i)
            self._poses[i] = np.array([q.x(), q.y(), q.theta()])
        self.stats.optimisations += 1
        self._dirty = False
        self._last_opt = len(self._poses) - 1

    def quality_figures(self) -> dict:
        """Figures for the off-line quality warning (session 13): ``path_m`` (the estimated
        track's length), ``unclosed_path_m`` (the longest stretch of it that no accepted
        loop closure spans: nothing bounds the drift there), ``ambiguous_fraction`` (matched
        scans whose runner-up, farther than ``odom_ambig_m``, scored at least
        ``odom_ambig_ratio`` of the best) and the branch counts."""
        n = len(self._poses)
        P = np.array(self._poses).reshape(-1, 3)
        step = np.hypot(np.diff(P[:, 0]), np.diff(P[:, 1])) if n > 1 else np.zeros(0)
        covered = np.zeros(max(n - 1, 0), dtype=bool)  # step j -> j + 1 spanned by a loop
        for i, j, _z, _sig, robust in self._edges:
            if robust:
                a, b = min(i, j), max(i, j)
                covered[a:b] = True
        longest = run = 0.0
        for d, c in zip(step, covered):
            run = 0.0 if c else run + float(d)
            longest = max(longest, run)
        # how far the optimiser bent the front end's chain: the residual of every odometry
        # edge at the final poses [m / rad]
        odo_t, odo_r = [0.0], [0.0]
        for i, j, z, _sig, robust in self._edges:
            if not robust:
                e = _between(z, _between(self._poses[i], self._poses[j]))
                odo_t.append(math.hypot(e[0], e[1]))
                odo_r.append(abs(float(e[2])))
        odo_t_a, odo_r_a = np.array(odo_t), np.array(odo_r)
        # the longest stretch of path over which every loop verification found no match
        # (score below loop_min_score anywhere in its window): the estimate says "back at a
        # mapped place", the map disagrees
        cum = np.concatenate([[0.0], np.cumsum(step)])
        miss = 0.0
        first = None
        for k, ok in self._loop_log:
            if k >= n:
                continue
            if ok:
                first = None
                continue
            if first is None:
                first = k
            miss = max(miss, float(cum[k] - cum[first]))
        r = np.array(self._ratios[1:]) if n > 1 else np.zeros(0)
        m = np.array(self._matched[1:], dtype=bool) if n > 1 else np.zeros(0, dtype=bool)
        amb = float(np.mean(r[m] >= self.cfg.odom_ambig_ratio)) if m.any() else 0.0
        return {"path_m": round(float(step.sum()), 2), "unclosed_path_m": round(longest, 2),
                "ambiguous_fraction": round(amb, 4),
                "loop_miss_path_m": round(miss, 2),
                "odometry_bend_max_m": round(float(odo_t_a.max()), 3),
                "odometry_bend_max_rad": round(float(odo_r_a.max()), 4),
                "odometry_bent_edges": int(np.sum((odo_t_a > 0.3) | (odo_r_a > 0.1))),
                "branches": self.stats.branches,
                "branches_switched": self.stats.branches_switched,
                "gap_prior_on": bool(self._gap_on) if self.cfg.gap_weight > 0 else False}

    def loop_residuals(self) -> np.ndarray:
        out = []
        for i, j, z, sig, robust in self._edges:
            if robust:
                e = _between(z, _between(self._poses[i], self._poses[j]))
                out.append(float(np.sqrt(np.sum((e / sig) ** 2))))
        return np.array(out)

    # ------------------------------------------------------------------ map
    def global_map(self, cfg: SlamConfig | None = None):
        """A HectorSLAM map with every matched scan (and scan 0) ray-traced at its pose."""
        from console.gnc.slam import HectorSLAM

        hs = HectorSLAM(cfg if cfg is not None else self.map_cfg, initial_pose=self._poses[0])
        for j, (a, r) in enumerate(self._raw):
            if self._matched[j] or j == 0:
                hs.insert(self._poses[j], a, r)
        return hs


def corr_config(**overrides: Any) -> CorrConfig:
    """CorrConfig with overrides (for scripts)."""
    return replace(CorrConfig(), **overrides)
