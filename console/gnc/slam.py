"""Hector-style scan-matching SLAM on a laser scan stream alone (thesis ch. 3.3.1; DESIGN §4).

The map is a stack of log-odds occupancy grids (level 0 the finest, level k with cells 2^k
times larger, all with the same world extent).  A scan is matched against the map coarse to
fine by Gauss-Newton on the bilinearly interpolated occupancy probability (eq. 3.10-3.19,
with the 2 × 3 Jacobian of DESIGN §4), then — when the pose has moved far enough since the
last update — ray-traced into every level: the cells a beam crosses get a "miss", the cell
it ends in a "hit".  No odometry is used; the initial guess of a match is the last pose, or
the last pose plus the last motion (constant-velocity prediction, ``constant_velocity``).

Past the thesis' description, and documented in docs/slam.md:

* Gauss-Newton steps are clamped and accepted only if they lower the cost (step halving);
* a correlative pre-search on the coarsest level (a brute-force grid of headings and
  translations scored by the dilated map) that seeds Gauss-Newton with its best few poses,
  used when a plain match scores poorly (``search_mode="auto"``), for every scan
  (``"always"``, for logs whose scans are far apart), after rejected scans (with a widened
  window) and by :meth:`HectorSLAM.localize` to re-localise from a wrong guess on a prior
  map (redeployment, thesis 5.1.4, 6.6.2).  The refined candidates are ranked by the
  map's negative evidence first (beams through occupied cells, endpoints in free space),
  then by score minus a motion prior around the prediction;
* a sanity guard: too few returns, a match that jumps too far or one that scores too low
  gives ``matched=False``; the previous pose is kept and the map is not touched;
* a covariance σ² H⁻¹ from the cost's curvature on the coarsest level.

Geometry is the project's (DESIGN §2): pose [x, y, ψ], a scan endpoint at
``[x + r cos(ψ + a), y + r sin(ψ + a)]`` with ``a`` the sensor-frame beam angle including
the mounting angle.  Map cells are ``[ix, iy]`` with the first index along x.

Pure: no threads, no I/O.  The inner loops are numba kernels (compiled on first use and
cached on disk; :func:`warmup` compiles them up front).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from console.config import SlamConfig
from console.gnc.angles import ssa
from console.gnc.grid import OCCUPIED_THRESHOLD, OccupancyGrid

__all__ = ["HectorSLAM", "SlamResult", "warmup", "logodds", "scan_points"]


def logodds(p: float) -> float:
    """log(p / (1 - p))."""
    return math.log(p / (1.0 - p))


# ======================================================================================
# numba kernels
# ======================================================================================
@numba.njit(cache=True, inline="always")
def _prob(lv: float) -> float:
    """Occupancy probability of a log-odds value (0 → 0.5, unknown)."""
    return 1.0 / (1.0 + math.exp(-lv))


@numba.njit(cache=True)
def _interp(buf, off, nx, ny, inv_res, ox, oy, wx, wy):
    """Bilinear map value and world-frame gradient at (wx, wy) on one level (eq. 3.10-3.12).

    The samples are the cell centres.  Returns (valid, M, dM/dx, dM/dy); a point whose four
    neighbouring centres are not all inside the grid is not valid.
    """
    u = (wx - ox) * inv_res - 0.5
    v = (wy - oy) * inv_res - 0.5
    if not (u >= 0.0 and v >= 0.0 and u < nx - 1 and v < ny - 1):
        return False, 0.0, 0.0, 0.0
    i = int(u)
    j = int(v)
    fx = u - i
    fy = v - j
    k = off + i * ny + j
    m00 = _prob(buf[k])
    m01 = _prob(buf[k + 1])
    m10 = _prob(buf[k + ny])
    m11 = _prob(buf[k + ny + 1])
    m = fy * (fx * m11 + (1.0 - fx) * m01) + (1.0 - fy) * (fx * m10 + (1.0 - fx) * m00)
    du = fy * (m11 - m01) + (1.0 - fy) * (m10 - m00)
    dv = fx * (m11 - m10) + (1.0 - fx) * (m01 - m00)
    return True, m, du * inv_res, dv * inv_res


@numba.njit(cache=True)
def _accumulate(pose, sx, sy, buf, off, nx, ny, inv_res, ox, oy, H, g):
    """H = Σ JᵀJ, g = Σ Jᵀ(1 - M) over the endpoints (eq. 3.18-3.19).

    J = ∇M · ∂S/∂ξ with ∂S/∂ξ = [[1, 0, -sinψ s_x - cosψ s_y], [0, 1, cosψ s_x - sinψ s_y]]
    (DESIGN §4).  Returns (valid points, Σ (1 - M)², Σ M).
    """
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    x = pose[0]
    y = pose[1]
    for a in range(3):
        g[a] = 0.0
        for b in range(3):
            H[a, b] = 0.0
    n = 0
    sse = 0.0
    msum = 0.0
    for i in range(sx.shape[0]):
        px = sx[i]
        py = sy[i]
        rx = c * px - s * py
        ry = s * px + c * py
        ok, m, gx, gy = _interp(buf, off, nx, ny, inv_res, ox, oy, x + rx, y + ry)
        if not ok:
            continue
        # ∂S/∂ψ = [-s px - c py, c px - s py] = [-ry, rx]
        j0 = gx
        j1 = gy
        j2 = -gx * ry + gy * rx
        r = 1.0 - m
        n += 1
        sse += r * r
        msum += m
        g[0] += j0 * r
        g[1] += j1 * r
        g[2] += j2 * r
        H[0, 0] += j0 * j0
        H[0, 1] += j0 * j1
        H[0, 2] += j0 * j2
        H[1, 1] += j1 * j1
        H[1, 2] += j1 * j2
        H[2, 2] += j2 * j2
    H[1, 0] = H[0, 1]
    H[2, 0] = H[0, 2]
    H[2, 1] = H[1, 2]
    return n, sse, msum


@numba.njit(cache=True)
def _solve3(H, g, out):
    """out = H⁻¹ g for a symmetric 3 × 3 H by cofactors; False when H is singular."""
    a = H[0, 0]
    b = H[0, 1]
    c = H[0, 2]
    d = H[1, 1]
    e = H[1, 2]
    f = H[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    scale = abs(a) + abs(d) + abs(f)
    if not (abs(det) > 1e-18 * scale * scale * scale) or scale == 0.0:
        return False
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    out[0] = (c00 * g[0] + c01 * g[1] + c02 * g[2]) / det
    out[1] = (c01 * g[0] + c11 * g[1] + c12 * g[2]) / det
    out[2] = (c02 * g[0] + c12 * g[1] + c22 * g[2]) / det
    return True


@numba.njit(cache=True)
def _match(pose0, sx, sy, buf, offs, nxs, nys, ress, ox, oy, level_hi, level_lo,
           it_coarse, it_fine, max_dpsi, max_step_cells, H):
    """Gauss-Newton coarse (level_hi) to fine (level_lo); returns (pose, iterations).

    Each step Δξ = H⁻¹ g (eq. 3.18) is clamped (``max_dpsi``, ``max_step_cells``) and
    accepted only if it does not raise the cost Σ (1 - M)² of eq. 3.13 on that level
    (endpoints off the map count as M = 0.5); otherwise it is halved, up to three times,
    and the level ends when no halving helps.  ``H`` receives the Hessian at the final pose
    on level ``level_lo``.
    """
    pose = pose0.copy()
    trial = np.empty(3)
    g = np.zeros(3)
    g2 = np.zeros(3)
    H2 = np.zeros((3, 3))
    d = np.zeros(3)
    npt = sx.shape[0]
    iters = 0
    for lev in range(level_hi, level_lo - 1, -1):
        n_it = it_fine if lev == 0 else it_coarse
        inv_res = 1.0 / ress[lev]
        max_t = max_step_cells * ress[lev]
        n, sse, _ms = _accumulate(pose, sx, sy, buf, offs[lev], nxs[lev], nys[lev],
                                  inv_res, ox, oy, H, g)
        cost = sse + 0.25 * (npt - n)
        for _ in range(n_it):
            if n < 3 or not _solve3(H, g, d):
                break
            st = math.sqrt(d[0] * d[0] + d[1] * d[1])
            if st > max_t:
                d[0] *= max_t / st
                d[1] *= max_t / st
            if d[2] > max_dpsi:
                d[2] = max_dpsi
            elif d[2] < -max_dpsi:
                d[2] = -max_dpsi
            accepted = False
            for _half in range(4):
                trial[0] = pose[0] + d[0]
                trial[1] = pose[1] + d[1]
                trial[2] = pose[2] + d[2]
                n2, sse2, _ms2 = _accumulate(trial, sx, sy, buf, offs[lev], nxs[lev], nys[lev],
                                             inv_res, ox, oy, H2, g2)
                cost2 = sse2 + 0.25 * (npt - n2)
                if cost2 <= cost:
                    accepted = True
                    break
                d[0] *= 0.5
                d[1] *= 0.5
                d[2] *= 0.5
            if not accepted:
                break
            iters += 1
            pose[0] = trial[0]
            pose[1] = trial[1]
            pose[2] = trial[2]
            cost = cost2
            n = n2
            for a in range(3):
                g[a] = g2[a]
                for b in range(3):
                    H[a, b] = H2[a, b]
            if math.sqrt(d[0] * d[0] + d[1] * d[1]) < 1e-3 * ress[lev] and abs(d[2]) < 1e-5:
                break
    if level_lo != level_hi or iters == 0:
        _accumulate(pose, sx, sy, buf, offs[level_lo], nxs[level_lo], nys[level_lo],
                    1.0 / ress[level_lo], ox, oy, H, g)
    return pose, iters


@numba.njit(cache=True)
def _cost(pose, sx, sy, buf, off, nx, ny, inv_res, ox, oy):
    """Σ (1 - M)² of eq. 3.13 at ``pose`` on one level (endpoints off the map: M = 0.5)."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    tot = 0.0
    for i in range(sx.shape[0]):
        ok, m, _gx, _gy = _interp(buf, off, nx, ny, inv_res, ox, oy,
                                  pose[0] + c * sx[i] - s * sy[i],
                                  pose[1] + s * sx[i] + c * sy[i])
        if not ok:
            m = 0.5
        tot += (1.0 - m) * (1.0 - m)
    return tot


@numba.njit(cache=True)
def _fd_hessian(pose, sx, sy, buf, off, nx, ny, inv_res, ox, oy, h, H):
    """Curvature of the cost by central differences with steps ``h``; returns the cost."""
    q = np.empty(3)
    c0 = _cost(pose, sx, sy, buf, off, nx, ny, inv_res, ox, oy)
    for i in range(3):
        for k in range(3):
            q[k] = pose[k]
        q[i] = pose[i] + h[i]
        cp = _cost(q, sx, sy, buf, off, nx, ny, inv_res, ox, oy)
        q[i] = pose[i] - h[i]
        cm = _cost(q, sx, sy, buf, off, nx, ny, inv_res, ox, oy)
        H[i, i] = (cp - 2.0 * c0 + cm) / (h[i] * h[i])
        for j in range(i + 1, 3):
            acc = 0.0
            for si in (1.0, -1.0):
                for sj in (1.0, -1.0):
                    for k in range(3):
                        q[k] = pose[k]
                    q[i] = pose[i] + si * h[i]
                    q[j] = pose[j] + sj * h[j]
                    acc += si * sj * _cost(q, sx, sy, buf, off, nx, ny, inv_res, ox, oy)
            H[i, j] = acc / (4.0 * h[i] * h[j])
            H[j, i] = H[i, j]
    return c0


@numba.njit(cache=True)
def _score(pose, sx, sy, buf, off, nx, ny, res, ox, oy):
    """(mean M, Σ (1 - M)², valid points) of the endpoints at ``pose`` on one level.

    Endpoints outside the map count as unknown (M = 0.5)."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    inv_res = 1.0 / res
    tot = 0.0
    sse = 0.0
    n = 0
    for i in range(sx.shape[0]):
        wx = pose[0] + c * sx[i] - s * sy[i]
        wy = pose[1] + s * sx[i] + c * sy[i]
        ok, m, _gx, _gy = _interp(buf, off, nx, ny, inv_res, ox, oy, wx, wy)
        if not ok:
            m = 0.5
        else:
            n += 1
        tot += m
        sse += (1.0 - m) * (1.0 - m)
    if sx.shape[0] == 0:
        return 0.0, 0.0, 0
    return tot / sx.shape[0], sse, n


@numba.njit(cache=True)
def _trace_level(buf, marks, off, nx, ny, res, ox, oy, x0, y0, ex, ey, hit,
                 l_free, l_occ, l_max, stamp):
    """Ray-trace one scan into one level (Bresenham from the sensor cell to each endpoint).

    Cells a beam crosses get ``l_free`` once per scan, the endpoint cell of a beam with
    ``hit`` gets ``l_occ`` once per scan; a cell both crossed and hit in the same scan ends
    up hit (the miss is undone), as in hector_mapping.  ``marks`` holds the stamp of the
    last scan that touched a cell: ``stamp`` (missed) or ``stamp + 1`` (hit).
    """
    inv = 1.0 / res
    cx0 = int(math.floor((x0 - ox) * inv))
    cy0 = int(math.floor((y0 - oy) * inv))
    for b in range(ex.shape[0]):
        cx1 = int(math.floor((ex[b] - ox) * inv))
        cy1 = int(math.floor((ey[b] - oy) * inv))
        dx = abs(cx1 - cx0)
        dy = -abs(cy1 - cy0)
        stx = 1 if cx0 < cx1 else -1
        sty = 1 if cy0 < cy1 else -1
        err = dx + dy
        cx = cx0
        cy = cy0
        while cx != cx1 or cy != cy1:
            if 0 <= cx < nx and 0 <= cy < ny:
                k = off + cx * ny + cy
                if marks[k] != stamp and marks[k] != stamp + 1:
                    marks[k] = stamp
                    v = buf[k] + l_free
                    buf[k] = v if v > -l_max else -l_max
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                cx += stx
            if e2 <= dx:
                err += dx
                cy += sty
        if hit[b] and 0 <= cx1 < nx and 0 <= cy1 < ny:
            k = off + cx1 * ny + cy1
            if marks[k] != stamp + 1:
                v = buf[k]
                if marks[k] == stamp:
                    v -= l_free
                v += l_occ
                buf[k] = v if v < l_max else l_max
                marks[k] = stamp + 1


@numba.njit(cache=True)
def _consistency(pose, sx, sy, buf, off, nx, ny, res, ox, oy, l_occ_min, l_free_max, tol_cells):
    """Beam-consistency counts of a scan at ``pose`` on one level.

    For every endpoint: is the beam *consistent* — does it reach its endpoint without
    crossing an occupied cell (log-odds > ``l_occ_min``) more than ``tol_cells`` cells
    (Chebyshev) before the endpoint cell?  Then is the endpoint cell known (log-odds != 0)?
    Returns (Σ M over consistent known endpoints, their count, consistent unknown endpoints,
    inconsistent beams); M is the bilinear value (0.5 off the map).
    """
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    inv = 1.0 / res
    x0 = pose[0]
    y0 = pose[1]
    cx0 = int(math.floor((x0 - ox) * inv))
    cy0 = int(math.floor((y0 - oy) * inv))
    m_sum = 0.0
    n_known = 0
    n_unknown = 0
    n_bad = 0
    n_free = 0
    for b in range(sx.shape[0]):
        wx = x0 + c * sx[b] - s * sy[b]
        wy = y0 + s * sx[b] + c * sy[b]
        cx1 = int(math.floor((wx - ox) * inv))
        cy1 = int(math.floor((wy - oy) * inv))
        dx = abs(cx1 - cx0)
        dy = -abs(cy1 - cy0)
        stx = 1 if cx0 < cx1 else -1
        sty = 1 if cy0 < cy1 else -1
        err = dx + dy
        cx = cx0
        cy = cy0
        bad = False
        while abs(cx - cx1) > tol_cells or abs(cy - cy1) > tol_cells:
            if 0 <= cx < nx and 0 <= cy < ny and buf[off + cx * ny + cy] > l_occ_min:
                bad = True
                break
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                cx += stx
            if e2 <= dx:
                err += dx
                cy += sty
        if bad:
            n_bad += 1
            continue
        if 0 <= cx1 < nx and 0 <= cy1 < ny and buf[off + cx1 * ny + cy1] != 0.0:
            ok, m, _gx, _gy = _interp(buf, off, nx, ny, inv, ox, oy, wx, wy)
            m_sum += m if ok else 0.5
            n_known += 1
            # an endpoint with only confidently free cells around it contradicts the map
            free = True
            for a in range(cx1 - 1, cx1 + 2):
                for bb in range(cy1 - 1, cy1 + 2):
                    if not (0 <= a < nx and 0 <= bb < ny) or buf[off + a * ny + bb] > l_free_max:
                        free = False
            if free:
                n_free += 1
        else:
            n_unknown += 1
    return m_sum, n_known, n_unknown, n_bad, n_free


@numba.njit(cache=True)
def _search_map(buf, off, nx, ny, i0, i1, j0, j1, out):
    """out[i - i0, j - j0] = max probability over the 3 × 3 cells around (i, j).

    The dilated map scores the correlative pre-search: a point within one cell of a wall
    scores as on it, so a translation grid at the cell size cannot step over the optimum.
    Cells outside the grid are unknown (0.5).
    """
    for i in range(i0, i1):
        for j in range(j0, j1):
            best = 0.0
            for a in range(i - 1, i + 2):
                for b in range(j - 1, j + 2):
                    if 0 <= a < nx and 0 <= b < ny:
                        p = _prob(buf[off + a * ny + b])
                    else:
                        p = 0.5
                    if p > best:
                        best = p
            out[i - i0, j - j0] = best


@numba.njit(cache=True)
def _search(gx, gy, gpsi, sx, sy, smap, i0, j0, ox, oy, res, dpsi, n_rot, n_t, scores):
    """Correlative search: scores[r, a, b] = Σ smap at the endpoints for heading
    gpsi + (r - n_rot) dpsi and translation ((a - n_t) res, (b - n_t) res) from (gx, gy).

    Endpoints outside ``smap`` score 0.5 (unknown).
    """
    ni = smap.shape[0]
    nj = smap.shape[1]
    npt = sx.shape[0]
    ci = np.empty(npt, dtype=np.int64)
    cj = np.empty(npt, dtype=np.int64)
    nt = 2 * n_t + 1
    inv = 1.0 / res
    for r in range(2 * n_rot + 1):
        psi = gpsi + (r - n_rot) * dpsi
        c = math.cos(psi)
        s = math.sin(psi)
        for k in range(npt):
            wx = gx + c * sx[k] - s * sy[k]
            wy = gy + s * sx[k] + c * sy[k]
            ci[k] = int(math.floor((wx - ox) * inv)) - i0 - n_t
            cj[k] = int(math.floor((wy - oy) * inv)) - j0 - n_t
        for a in range(nt):
            for b in range(nt):
                tot = 0.0
                for k in range(npt):
                    ii = ci[k] + a
                    jj = cj[k] + b
                    if 0 <= ii < ni and 0 <= jj < nj:
                        tot += smap[ii, jj]
                    else:
                        tot += 0.5
                scores[r, a, b] = tot


def warmup() -> None:
    """Compile (or load from numba's on-disk cache) every kernel of this module."""
    slam = HectorSLAM(SlamConfig(size_m=4.0, levels=2, resolution_m=0.1))
    a = np.linspace(-math.pi, math.pi, 64, endpoint=False)
    r = np.full(64, 1.5)
    slam.update(a, r, 0.0)
    slam.update(a, r, 0.1)
    slam.localize(a, r, (0.05, 0.0, 0.02), 0.2, 0.1)


# ======================================================================================
# public API
# ======================================================================================
@dataclass(frozen=True)
class SlamResult:
    """Outcome of one scan."""

    pose: np.ndarray
    """(3,) [x, y, ψ] in the SLAM map frame (the previous pose when not matched)."""
    covariance: np.ndarray
    """(3, 3) covariance of the pose, σ² H⁻¹ (see :meth:`HectorSLAM._covariance`); 1e6 on
    the diagonal when the scan was rejected."""
    iterations: int
    """Gauss-Newton iterations over all levels (and all refined candidates)."""
    matched: bool
    """False when the scan was rejected (too few points, jump, low score)."""
    map_updated: bool
    """True when this scan was written into the map."""
    score: float
    """Mean occupancy probability of the finest level at the scan endpoints (0..1)."""
    n_points: int
    """Valid returns of the scan."""
    searched: bool = False
    """True when the correlative pre-search ran for this scan."""


def scan_points(angles: np.ndarray, ranges: np.ndarray, range_min: float, range_max: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sensor-frame endpoints (x, y) of the valid returns, and the valid mask.

    Valid: finite, > 0, ``range_min <= r < range_max``.
    """
    a = np.asarray(angles, dtype=np.float64).ravel()
    r = np.asarray(ranges, dtype=np.float64).ravel()
    if a.shape != r.shape:
        raise ValueError(f"angles and ranges differ in length: {a.shape[0]} vs {r.shape[0]}")
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r > 0.0) & (r >= range_min) & (r < range_max)
    rv = r[ok]
    av = a[ok]
    return (np.ascontiguousarray(rv * np.cos(av)), np.ascontiguousarray(rv * np.sin(av)), ok)


class HectorSLAM:
    """Multi-resolution Hector-style SLAM; see the module docstring and docs/slam.md."""

    def __init__(self, cfg: SlamConfig | None = None, *, initial_pose=(0.0, 0.0, 0.0),
                 prior: OccupancyGrid | None = None) -> None:
        self.cfg = cfg = cfg if cfg is not None else SlamConfig()
        pose = np.asarray(initial_pose, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"initial pose must be finite, got {initial_pose!r}")
        pose[2] = ssa(pose[2])
        L = int(cfg.levels)
        res0 = float(cfg.resolution_m)
        coarse = res0 * 2 ** (L - 1)
        n_c = max(4, int(math.ceil(cfg.size_m / coarse - 1e-9)))
        n0 = n_c * 2 ** (L - 1)
        ox = pose[0] - cfg.map_start[0] * n0 * res0
        oy = pose[1] - cfg.map_start[1] * n0 * res0
        if prior is not None:
            # align the grid lines with the prior's so resampling moves no wall
            px, py = prior.origin
            ox = px + round((ox - px) / coarse) * coarse
            oy = py + round((oy - py) / coarse) * coarse
        self.origin = (float(ox), float(oy))
        self._nxs = np.array([n0 >> k for k in range(L)], dtype=np.int64)
        self._nys = self._nxs.copy()
        self._ress = np.array([res0 * 2 ** k for k in range(L)], dtype=np.float64)
        sizes = self._nxs * self._nys
        self._offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._buf = np.zeros(int(sizes.sum()), dtype=np.float32)
        self._marks = np.zeros(int(sizes.sum()), dtype=np.int32)
        self._stamp = 0
        self._l_free = float(logodds(cfg.p_miss))
        self._l_occ = float(logodds(cfg.p_hit))
        self._H = np.zeros((3, 3))
        self._l_occ_min = float(logodds(cfg.rank_occupied_prob))
        self._l_free_max = float(logodds(cfg.rank_free_prob))
        self._pose = pose
        self._t: float | None = None
        self._prev: tuple[np.ndarray, float | None] | None = None
        self._last_map_pose: np.ndarray | None = None
        self._lost = 0
        """Consecutive rejected scans (widens the next pre-search)."""
        self.scans = 0
        self.map_updates = 0
        self.has_prior = prior is not None
        if prior is not None:
            self._load_prior(prior)

    # ------------------------------------------------------------------ geometry
    @property
    def levels(self) -> int:
        return int(self._nxs.shape[0])

    @property
    def pose(self) -> np.ndarray:
        """Current pose [x, y, ψ] (a copy)."""
        return self._pose.copy()

    def level_logodds(self, level: int = 0) -> np.ndarray:
        """The log-odds array [nx, ny] of one level (a view: do not write)."""
        self._check_level(level)
        n = int(self._nxs[level])
        o = int(self._offs[level])
        return self._buf[o:o + n * n].reshape(n, n)

    def _check_level(self, level: int) -> None:
        if not 0 <= level < self.levels:
            raise ValueError(f"level must be in [0, {self.levels - 1}], got {level}")

    def map_grid(self, level: int = 0) -> OccupancyGrid:
        """The map of one level as a ROS occupancy grid (-1 never touched, else 0..100)."""
        lo = self.level_logodds(level).astype(np.float64)
        p = 1.0 / (1.0 + np.exp(-lo))
        data = np.rint(100.0 * p).astype(np.int16)
        data[lo == 0.0] = -1
        return OccupancyGrid(data.astype(np.int8), float(self._ress[level]), self.origin)

    def reset_pose(self, pose, *, t: float | None = None,
                   previous: tuple[np.ndarray, float | None] | None = None) -> None:
        """Put the vessel at ``pose`` without touching the map.

        Forgets the velocity unless ``previous`` = (pose, time) of the scan before and ``t``
        (the time of ``pose``) are given: then the constant-velocity prediction goes on from
        them (the pose-graph back end re-anchors the front end this way, slam_graph)."""
        p = np.asarray(pose, dtype=np.float64).reshape(3).copy()
        if not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be finite, got {pose!r}")
        p[2] = ssa(p[2])
        self._pose = p
        self._prev = None
        self._t = None
        if previous is not None:
            self._prev = (np.asarray(previous[0], dtype=np.float64).reshape(3).copy(),
                          None if previous[1] is None else float(previous[1]))
            self._t = None if t is None else float(t)
        self._lost = 0
        if self._last_map_pose is not None or self.has_prior:
            self._last_map_pose = p.copy()

    # ------------------------------------------------------------------ prior map
    def _load_prior(self, prior: OccupancyGrid) -> None:
        """Initialise every level's log-odds from a ROS grid (nearest-cell resampling).

        A level cell is occupied if the prior cell under its centre is, or any prior cell
        whose centre lies in it is (so a coarser level keeps one-cell walls); otherwise free
        if either of those is free; otherwise unknown.
        """
        pd = np.asarray(prior.data)
        pnx, pny = pd.shape
        pres = float(prior.resolution)
        pox, poy = prior.origin
        lp = float(self.cfg.prior_logodds)
        pi, pj = np.nonzero(pd >= 0)
        pv = pd[pi, pj]
        pcx = pox + (pi + 0.5) * pres
        pcy = poy + (pj + 0.5) * pres
        for lev in range(self.levels):
            n = int(self._nxs[lev])
            res = float(self._ress[lev])
            ox, oy = self.origin
            occ = np.zeros((n, n), dtype=bool)
            free = np.zeros((n, n), dtype=bool)
            # (a) the prior cell under each level cell's centre
            cx = ox + (np.arange(n) + 0.5) * res
            cy = oy + (np.arange(n) + 0.5) * res
            ii = np.floor((cx - pox) / pres).astype(np.int64)
            jj = np.floor((cy - poy) / pres).astype(np.int64)
            vi = (ii >= 0) & (ii < pnx)
            vj = (jj >= 0) & (jj < pny)
            if vi.any() and vj.any():
                sub = pd[np.ix_(ii[vi], jj[vj])]
                blk_occ = sub > OCCUPIED_THRESHOLD
                blk_free = (sub >= 0) & ~blk_occ
                ix = np.nonzero(vi)[0]
                jx = np.nonzero(vj)[0]
                occ[np.ix_(ix, jx)] |= blk_occ
                free[np.ix_(ix, jx)] |= blk_free
            # (b) every prior cell's centre into the level cell holding it
            li = np.floor((pcx - ox) / res).astype(np.int64)
            lj = np.floor((pcy - oy) / res).astype(np.int64)
            inside = (li >= 0) & (li < n) & (lj >= 0) & (lj < n)
            o_sel = inside & (pv > OCCUPIED_THRESHOLD)
            f_sel = inside & (pv <= OCCUPIED_THRESHOLD)
            occ[li[o_sel], lj[o_sel]] = True
            free[li[f_sel], lj[f_sel]] = True
            lvl = self.level_logodds(lev)
            lvl[free & ~occ] = -lp
            lvl[occ] = lp

    # ------------------------------------------------------------------ matching
    def _match_from(self, guess: np.ndarray, sx: np.ndarray, sy: np.ndarray,
                    top_level: int | None = None) -> tuple[np.ndarray, int]:
        top = self.levels - 1 if top_level is None else top_level
        pose, it = _match(guess, sx, sy, self._buf, self._offs, self._nxs, self._nys,
                          self._ress, self.origin[0], self.origin[1], top, 0,
                          int(self.cfg.iterations_coarse), int(self.cfg.iterations_fine),
                          float(self.cfg.max_step_rad), float(self.cfg.max_step_cells),
                          self._H)
        pose[2] = ssa(pose[2])
        return pose, int(it)

    def _score(self, pose: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> float:
        m, _sse, _n = _score(pose, sx, sy, self._buf, int(self._offs[0]), int(self._nxs[0]),
                             int(self._nys[0]), float(self._ress[0]), self.origin[0],
                             self.origin[1])
        return float(m)

    def _covariance(self, pose: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
        """Pose covariance σ² H⁻¹ on the coarsest level (docs/slam.md, "Covariance").

        H is the Gauss-Newton Hessian JᵀJ of eq. 3.19 — but taken as half the curvature of
        the cost Σ(1 − M)² by central differences one coarse cell (and one coarse cell at
        the mean range, in heading) wide, not from the analytic gradients: on the finest
        level the rasterised walls and the fan of free-space rays in front of them give
        gradients *along* a wall, so the analytic JᵀJ hardly tells a corridor from a corner;
        the wide difference does.  σ² = Σ(1 − M)² / (n − 3), the residual variance of the
        same level.  Eigenvalues of H are floored at 1e-9 of the largest and the result gets
        ``covariance_floor_m``² (rad²: (floor / 1 m)²) on the diagonal.
        """
        big = np.diag([1e6, 1e6, 1e6])
        n = int(sx.shape[0])
        if n <= 3:
            return big
        lev = self.levels - 1
        res = float(self._ress[lev])
        r_med = max(float(np.mean(np.hypot(sx, sy))), res)
        h = np.array([res, res, res / r_med])
        H = np.zeros((3, 3))
        c0 = _fd_hessian(pose, sx, sy, self._buf, int(self._offs[lev]), int(self._nxs[lev]),
                         int(self._nys[lev]), 1.0 / res, self.origin[0], self.origin[1], h, H)
        H *= 0.5  # the cost's curvature is 2 JᵀJ
        if not np.all(np.isfinite(H)):
            return big
        w, V = np.linalg.eigh(H)
        if not w[-1] > 0.0:
            return big
        w = np.maximum(w, 1e-9 * w[-1])
        s2 = max(c0 / max(n - 3, 1), 1e-6)
        cov = s2 * (V / w) @ V.T
        fl = float(self.cfg.covariance_floor_m)
        cov = 0.5 * (cov + cov.T) + np.diag([fl * fl, fl * fl, fl * fl])
        return np.clip(cov, -1e6, 1e6)

    def _penalty(self, pose: np.ndarray, prior: np.ndarray | None) -> float:
        """Motion prior of the candidate ranking: score units per m / rad off ``prior``."""
        if prior is None:
            return 0.0
        return (self.cfg.motion_prior_per_m * math.hypot(pose[0] - prior[0], pose[1] - prior[1])
                + self.cfg.motion_prior_per_rad * abs(ssa(pose[2] - prior[2])))

    def _contradiction(self, pose: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> float:
        """Fraction of the scan that contradicts the map at ``pose`` (0..1).

        A contradiction is a beam that crosses an occupied cell before its endpoint, or an
        endpoint amid confidently free cells: negative evidence, which — unlike the mean
        map value at the endpoints — does not reward a pose for putting endpoints onto the
        mapped part of the world (in a corridor, shifting the scan back along it always
        raises the mean; docs/slam.md).
        """
        lev = min(self.cfg.rank_level, self.levels - 1)
        res = float(self._ress[lev])
        tol = max(1, int(math.ceil(self.cfg.rank_tolerance_m / res - 1e-9)))
        _m, n_k, n_u, n_bad, n_free = _consistency(
            pose, sx, sy, self._buf, int(self._offs[lev]), int(self._nxs[lev]),
            int(self._nys[lev]), res, self.origin[0], self.origin[1], self._l_occ_min,
            self._l_free_max, tol)
        n = n_k + n_u + n_bad
        return float((n_bad + n_free) / n) if n else 1.0

    def _search_candidates(self, center: np.ndarray, sx: np.ndarray, sy: np.ndarray,
                           radius: float, angle: float, k: int,
                           prior: np.ndarray | None = None) -> list[np.ndarray]:
        """Best ``k`` distinct poses of a correlative grid search on the coarsest level.

        Candidates: headings ``center ψ ± angle`` at a step that moves the 90th-percentile
        endpoint by 1.5 coarse cells, translations ``± radius`` at the coarse cell size.
        Each is scored by the mean of the dilated coarse map at its endpoints, minus the
        motion prior when ``prior`` is given; non-maximum suppression keeps distinct ones.
        """
        lev = self.levels - 1
        res = float(self._ress[lev])
        n = int(self._nxs[lev])
        ox, oy = self.origin
        n_t = max(0, int(math.ceil(radius / res - 1e-9)))
        r = np.hypot(sx, sy)
        r_ref = max(float(np.percentile(r, 90)) if r.size else 1.0, 1.0)
        dpsi = min(max(1.5 * res / r_ref, 0.002), 0.05)
        n_rot = max(0, int(math.ceil(angle / dpsi - 1e-9)))
        if n_rot > 0:
            dpsi = angle / n_rot
        reach = (float(r.max()) if r.size else 0.0) + radius + 2 * res
        ci = int(math.floor((center[0] - ox) / res))
        cj = int(math.floor((center[1] - oy) / res))
        m = int(math.ceil(reach / res)) + 1
        i0, i1 = max(0, ci - m), min(n, ci + m + 1)
        j0, j1 = max(0, cj - m), min(n, cj + m + 1)
        if i1 <= i0 or j1 <= j0 or sx.shape[0] == 0:
            return [center.copy()]
        smap = np.empty((i1 - i0, j1 - j0), dtype=np.float64)
        _search_map(self._buf, int(self._offs[lev]), n, n, i0, i1, j0, j1, smap)
        scores = np.empty((2 * n_rot + 1, 2 * n_t + 1, 2 * n_t + 1))
        _search(float(center[0]), float(center[1]), float(center[2]), sx, sy, smap, i0, j0,
                ox, oy, res, dpsi, n_rot, n_t, scores)
        scores /= sx.shape[0]
        rot = center[2] + (np.arange(2 * n_rot + 1) - n_rot) * dpsi
        tx = center[0] + (np.arange(2 * n_t + 1) - n_t) * res
        ty = center[1] + (np.arange(2 * n_t + 1) - n_t) * res
        if prior is not None:
            dr = np.abs(ssa(rot - prior[2]))
            dt = np.hypot(tx[:, None] - prior[0], ty[None, :] - prior[1])
            scores -= (self.cfg.motion_prior_per_rad * dr[:, None, None]
                       + self.cfg.motion_prior_per_m * dt[None, :, :])
        flat = scores.ravel()
        m_top = min(flat.size, max(64, 16 * k))
        top = np.argpartition(-flat, m_top - 1)[:m_top]
        top = top[np.argsort(-flat[top])]
        picked: list[tuple[int, int, int]] = []
        for idx in top:
            rr, aa, bb = np.unravel_index(int(idx), scores.shape)
            if any(abs(rr - p[0]) <= 2 and abs(aa - p[1]) <= 2 and abs(bb - p[2]) <= 2
                   for p in picked):
                continue
            picked.append((int(rr), int(aa), int(bb)))
            if len(picked) >= k:
                break
        return [np.array([tx[aa], ty[bb], rot[rr]]) for rr, aa, bb in picked]

    def _best_of(self, starts: list[np.ndarray], sx: np.ndarray, sy: np.ndarray,
                 prior: np.ndarray | None = None,
                 window: tuple[np.ndarray, float, float] | None = None
                 ) -> tuple[np.ndarray, float, int]:
        """Refine every start by Gauss-Newton and pick one (returns pose, score, iterations).

        Lexicographic: first the candidates whose contradiction fraction is within
        ``rank_contradiction_slack`` of the least, then among those the highest score
        (mean map value) minus the motion prior.  With ``window`` = (centre, max distance,
        max heading change), refined poses that left it are dropped.
        """
        iters = 0
        cands = []
        for st in starts:
            p, it = self._match_from(st, sx, sy)
            iters += it
            if not np.all(np.isfinite(p)):
                continue
            if window is not None:
                c, lt, lr = window
                if (math.hypot(p[0] - c[0], p[1] - c[1]) > lt
                        or abs(ssa(p[2] - c[2])) > lr):
                    continue
            cands.append((p, self._score(p, sx, sy), self._contradiction(p, sx, sy)))
        if not cands:
            return starts[0], 0.0, iters
        c_min = min(c for _p, _s, c in cands)
        slack = self.cfg.rank_contradiction_slack
        best = max((c for c in cands if c[2] <= c_min + slack),
                   key=lambda c: c[1] - self._penalty(c[0], prior))
        return best[0], best[1], iters

    def _predict(self, t: float | None) -> np.ndarray:
        guess = self._pose.copy()
        if not self.cfg.constant_velocity or self._prev is None:
            return guess
        p0, t0 = self._prev
        d = self._pose - p0
        d[2] = ssa(d[2])
        scale = 1.0
        if t is not None and t0 is not None and self._t is not None:
            dt_prev = self._t - t0
            if dt_prev > 1e-6:
                scale = min(max((t - self._t) / dt_prev, 0.0), 3.0 + self._lost)
        # the last motion expressed in the previous body frame, applied again
        c0, s0 = math.cos(p0[2]), math.sin(p0[2])
        bx = c0 * d[0] + s0 * d[1]
        by = -s0 * d[0] + c0 * d[1]
        psi = self._pose[2]
        c1, s1 = math.cos(psi), math.sin(psi)
        guess[0] += scale * (c1 * bx - s1 * by)
        guess[1] += scale * (s1 * bx + c1 * by)
        guess[2] = ssa(psi + scale * d[2])
        return guess

    def _window(self) -> tuple[float, float]:
        """Pre-search half widths (translation, heading), widened after rejected scans.

        After k consecutive rejections the vessel has moved on while the pose stood still,
        so the window grows to (1 + k) times the configured one, at most
        ``search_widen_max`` times (heading at most ±π)."""
        cfg = self.cfg
        f = min(1.0 + self._lost, float(cfg.search_widen_max))
        return cfg.search_radius_m * f, min(cfg.search_angle_rad * f, math.pi)

    def _jump_limits(self, searched: bool, radius: float, angle: float) -> tuple[float, float]:
        cfg = self.cfg
        lim_t, lim_r = float(cfg.max_jump_m), float(cfg.max_jump_rad)
        if searched:
            lim_t = max(lim_t, radius * math.sqrt(2.0) + float(self._ress[-1]))
            lim_r = max(lim_r, angle + 0.05)
        return lim_t, lim_r

    # ------------------------------------------------------------------ update
    def update(self, angles: np.ndarray, ranges: np.ndarray, t: float | None = None,
               guess: np.ndarray | None = None) -> SlamResult:
        """Match one scan against the map, then (past the thresholds) add it to the map.

        ``angles``: sensor-frame beam angles including the mounting angle [rad];
        ``ranges``: [m], inf / NaN / <= 0 / beyond ``range_max_m`` = no return;
        ``t``: scan time [s] (scales the constant-velocity prediction; optional);
        ``guess``: the initial pose of the match, from outside (e.g. the navigation's motion
        since the last scan: the role odometry plays in a SLAM that has it) in place of the
        constant-velocity prediction; optional. With it, a position direction the scan leaves
        unconstrained (σ > ``degenerate_sigma_m``) keeps the guess's value.
        """
        cfg = self.cfg
        sx, sy, ok = scan_points(angles, ranges, cfg.range_min_m, cfg.range_max_m)
        n_pts = int(sx.shape[0])
        t = None if t is None else float(t)
        self.scans += 1
        first = self._last_map_pose is None and not self.has_prior
        if first:
            updated = self._integrate(self._pose, angles, ranges, ok, sx, sy)
            self._advance(self._pose, t)
            return SlamResult(self._pose.copy(), self._covariance(self._pose, sx, sy), 0,
                              True, updated, self._score(self._pose, sx, sy), n_pts)
        if n_pts < cfg.min_points:
            return self._reject(n_pts, 0.0, 0)
        external = guess is not None and bool(np.all(np.isfinite(guess)))
        if external:
            guess = np.asarray(guess, dtype=np.float64).reshape(3).copy()
            guess[2] = ssa(guess[2])
        else:
            guess = self._predict(t)
        pose, iters = self._match_from(guess, sx, sy)
        score = self._score(pose, sx, sy)
        radius, angle = self._window()
        searched = (cfg.search_mode == "always" or self._lost > 0
                    or (cfg.search_mode == "auto" and score < cfg.search_score_min))
        lim_t, lim_r = self._jump_limits(searched, radius, angle)
        if searched and (radius > 0.0 or angle > 0.0):
            # the window is centred on the last pose (it holds every motion up to the
            # search radius whatever the prediction says); the prediction is the prior
            # (while lost, around the prediction, which dead-reckons over the gap)
            center = self._pose if self._lost == 0 else guess
            starts = self._search_candidates(center, sx, sy, radius, angle,
                                             cfg.search_candidates, prior=guess)
            starts.append(pose)
            pose, score, it2 = self._best_of(starts, sx, sy, prior=guess,
                                             window=(center, lim_t, lim_r))
            iters += it2
        cov = None
        if external and cfg.degenerate_sigma_m > 0.0:
            # solution remapping (Zhang, Kaess & Singh 2016): along a direction the scan does
            # not constrain (a corridor, the basin's middle) keep the outside guess, or the
            # match sticks where the map was last written
            cov = self._covariance(pose, sx, sy)
            w, v = np.linalg.eigh(cov[:2, :2])
            for k in range(2):
                if w[k] > cfg.degenerate_sigma_m ** 2:
                    d = v[:, k]
                    pose[:2] += d * float(d @ (guess[:2] - pose[:2]))
        # the search window is around the last pose (or, while lost, the prediction)
        ref = self._pose if (searched and self._lost == 0) else guess
        jump_t = math.hypot(pose[0] - ref[0], pose[1] - ref[1])
        jump_r = abs(ssa(pose[2] - ref[2]))
        if (not np.all(np.isfinite(pose)) or jump_t > lim_t or jump_r > lim_r
                or score < cfg.min_score):
            return self._reject(n_pts, score, iters, searched)
        self._lost = 0
        self._advance(pose, t)
        updated = False
        lp = self._last_map_pose
        moved = lp is None or (
            math.hypot(pose[0] - lp[0], pose[1] - lp[1]) >= cfg.map_update_distance_m
            or abs(ssa(pose[2] - lp[2])) >= cfg.map_update_angle_rad)
        if moved and score >= cfg.insert_score_min:
            updated = self._integrate(pose, angles, ranges, ok, sx, sy)
        if cov is None:
            cov = self._covariance(pose, sx, sy)
        return SlamResult(pose.copy(), cov, iters, True, updated, score, n_pts, searched)

    def _reject(self, n_pts: int, score: float, iters: int, searched: bool = False) -> SlamResult:
        self._lost += 1
        big = np.diag([1e6, 1e6, 1e6])
        return SlamResult(self._pose.copy(), big, iters, False, False, float(score), n_pts,
                          searched)

    def _advance(self, pose: np.ndarray, t: float | None) -> None:
        self._prev = (self._pose.copy(), self._t)
        self._pose = pose.copy()
        self._t = t

    def _integrate(self, pose: np.ndarray, angles, ranges, ok: np.ndarray,
                   sx: np.ndarray, sy: np.ndarray) -> bool:
        """Ray-trace the scan at ``pose`` into every level."""
        cfg = self.cfg
        c, s = math.cos(pose[2]), math.sin(pose[2])
        ex = pose[0] + c * sx - s * sy
        ey = pose[1] + s * sx + c * sy
        hit = np.ones(ex.shape[0], dtype=np.bool_)
        if cfg.no_return_clear_m > 0.0:
            a = np.asarray(angles, dtype=np.float64).ravel()
            r = np.asarray(ranges, dtype=np.float64).ravel()
            with np.errstate(invalid="ignore"):
                miss = ~ok & ~(np.isfinite(r) & (r > 0.0) & (r < cfg.range_min_m))
            am = a[miss] + pose[2]
            rc = cfg.no_return_clear_m
            ex = np.concatenate([ex, pose[0] + rc * np.cos(am)])
            ey = np.concatenate([ey, pose[1] + rc * np.sin(am)])
            hit = np.concatenate([hit, np.zeros(am.shape[0], dtype=np.bool_)])
        if ex.shape[0] == 0:
            return False
        self._stamp += 2
        if self._stamp > 2_000_000_000:
            self._marks[:] = 0
            self._stamp = 2
        ox, oy = self.origin
        for lev in range(self.levels):
            _trace_level(self._buf, self._marks, int(self._offs[lev]), int(self._nxs[lev]),
                         int(self._nys[lev]), float(self._ress[lev]), ox, oy,
                         float(pose[0]), float(pose[1]), ex, ey, hit, self._l_free,
                         self._l_occ, float(cfg.logodds_max), self._stamp)
        self._last_map_pose = pose.copy()
        self.map_updates += 1
        return True

    # ------------------------------------------------------------------ back-end helpers
    def insert(self, pose, angles: np.ndarray, ranges: np.ndarray) -> bool:
        """Ray-trace one scan into the map at a given ``pose`` (no matching, the pose and
        the velocity are not changed); False when the scan has no valid return.  The
        pose-graph back end builds its submaps and rebuilt maps with this."""
        p = np.asarray(pose, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be finite, got {pose!r}")
        cfg = self.cfg
        sx, sy, ok = scan_points(angles, ranges, cfg.range_min_m, cfg.range_max_m)
        return self._integrate(p, angles, ranges, ok, sx, sy)

    def match_points(self, sx: np.ndarray, sy: np.ndarray, guess, search_radius_m: float,
                     search_angle_rad: float, candidates: int | None = None
                     ) -> tuple[np.ndarray, float, float]:
        """Match sensor-frame points against this map from ``guess`` without changing any
        state: the correlative pre-search over ±radius × ±angle, Gauss-Newton from its best
        ``candidates`` (default ``search_candidates``) and the guess, ranked as in
        :meth:`update` without motion prior.  Returns (pose, score, contradiction fraction);
        the loop-closure verification of the pose-graph back end (slam_graph)."""
        g = np.asarray(guess, dtype=np.float64).reshape(3).copy()
        if not np.all(np.isfinite(g)):
            raise ValueError(f"guess must be finite, got {guess!r}")
        g[2] = ssa(g[2])
        sx = np.ascontiguousarray(sx, dtype=np.float64)
        sy = np.ascontiguousarray(sy, dtype=np.float64)
        if sx.shape[0] < 3:
            return g, 0.0, 1.0
        k = int(candidates if candidates is not None else self.cfg.search_candidates)
        starts = self._search_candidates(g, sx, sy, max(float(search_radius_m), 0.0),
                                         max(float(search_angle_rad), 0.0), max(k, 1))
        starts.append(g)
        pose, score, _it = self._best_of(starts, sx, sy)
        return pose, float(score), self._contradiction(pose, sx, sy)

    # ------------------------------------------------------------------ redeployment
    def localize(self, angles: np.ndarray, ranges: np.ndarray, guess, search_radius_m: float,
                 search_angle_rad: float) -> SlamResult:
        """Re-localise on the current (e.g. prior) map from a possibly wrong ``guess``.

        A correlative search over ±search_radius_m × ±search_angle_rad around the guess on
        the coarsest level seeds Gauss-Newton (coarse to fine) from its best few poses; the
        best refined score wins.  On success (score >= ``min_score`` and enough points) the
        pose is set to the result and the velocity forgotten; the map is not changed.
        """
        cfg = self.cfg
        g = np.asarray(guess, dtype=np.float64).reshape(3).copy()
        if not np.all(np.isfinite(g)):
            raise ValueError(f"guess must be finite, got {guess!r}")
        g[2] = ssa(g[2])
        sx, sy, _ok = scan_points(angles, ranges, cfg.range_min_m, cfg.range_max_m)
        n_pts = int(sx.shape[0])
        if n_pts < cfg.min_points:
            return self._reject(n_pts, 0.0, 0)
        k = max(int(cfg.search_candidates), 4)
        starts = self._search_candidates(g, sx, sy, max(float(search_radius_m), 0.0),
                                         max(float(search_angle_rad), 0.0), k)
        starts.append(g)
        pose, score, iters = self._best_of(starts, sx, sy)
        if not np.all(np.isfinite(pose)) or score < cfg.min_score:
            return self._reject(n_pts, score, iters, True)
        self._pose = pose.copy()
        self._prev = None
        self._t = None
        self._lost = 0
        self._last_map_pose = pose.copy()
        return SlamResult(pose.copy(), self._covariance(pose, sx, sy), iters, True, False,
                          score, n_pts, True)
