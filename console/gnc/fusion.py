"""Position fusion of converted motion capture and converted SLAM (thesis ch. 6.5).

Per update (10 Hz in the thesis, ch. 6.5.3; any rate works, the windows count updates)
each source hands in its pose, already converted into the basin-relative frame, or
``None``/NaN, plus its own observer residual ỹ (ch. 6.5.1: every position signal has a
nonlinear passive observer, :mod:`console.gnc.observer`).

Health (ch. 6.5.2), checked in this order every update:

1. a missing or NaN pose: out (``"missing"``, ``"nan"``); the pose is not logged;
2. frozen: the last ``frozen_samples`` logged poses exactly equal (Qualisys zero-order
   hold): out (``"frozen"``);
3. only for sources after the first (the reference, most trusted — mocap) and only while
   the reference itself is healthy: the instantaneous deviation |η_ref - η_s| (x, y, ψ
   separately) above the instantaneous limit (``"instant_deviation"``), or the window
   mean of eq. 6.35 above Δη̄_max of eq. 6.36 (``"mean_deviation"``): out;
4. past the thesis: the source's own observer residual above ``residual_limit_m``: out
   (``"residual"``).

A source that was out comes back after ``recover_samples`` consecutive healthy updates
(``"recovering"`` until then); a source is first admitted after ``frozen_samples``
healthy updates, so a signal frozen from the start is caught before it is used.

Weights (ch. 6.5.1): each source's standard deviation comes from the mean absolute
observer residual over the window (eq. 6.34) — σ = sqrt(π/2)·mean|ỹ| by default (the
Gaussian relation between std and mean absolute deviation), or mean|ỹ| taken as the
variance itself (``residual_is_variance``, the thesis' literal wording).  Position uses
the mean of the x and y residuals, heading its own.  The fused pose is the inverse-
variance weighted mean (eq. 6.32) with σ_F² = (Σ σ_s⁻²)⁻¹ (eq. 6.33); the heading is
fused on the circle (weighted mean of ssa-differences to the heaviest source).

Pure module: numpy in, numpy out.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from numpy.typing import ArrayLike

from console.config import FusionConfig
from console.gnc.angles import ssa

__all__ = ["FusionResult", "PositionFusion"]

_SQRT_HALF_PI = math.sqrt(math.pi / 2.0)
_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class FusionResult:
    """Outcome of one :meth:`PositionFusion.update`."""

    eta: np.ndarray | None
    """Fused pose (3,) [x, y, ψ], or None when no source is healthy (stop the motors, or
    let the observer dead-reckon for a bounded time, DESIGN §4)."""
    weights: dict[str, float]
    """Position weight σ_F²/σ_s² of each source (eq. 6.32); 0 for a source that is out."""
    health: dict[str, dict]
    """{source: {"ok": bool, "reason": str}}; reason ``"ok"`` when in use."""
    sigma: np.ndarray | None
    """Fused standard deviation (3,) [σ_x, σ_y, σ_ψ] (eq. 6.33), None with no source."""
    heading_weights: dict[str, float] = field(default_factory=dict)
    """Heading weight of each source."""
    source_sigma: dict[str, np.ndarray] = field(default_factory=dict)
    """Each source's (σ_pos, σ_ψ) as estimated from its residuals (eq. 6.34)."""

    @property
    def ok(self) -> bool:
        return self.eta is not None


def _mean(d) -> float:
    """``float(np.mean(d))`` of a non-empty deque of floats, bit for bit, in Python:
    ``np.mean`` is ``np.add.reduce`` of the float64 array divided by the count, and that
    reduce (numpy 2) adds numpy's pairwise sum of all the values (:func:`_pairwise`) to its
    identity +0.0 (so eight -0.0 give +0.0). Without the array and the ufunc call (~3 µs
    for a window of 10); tests/test_est16.py compares the two on every length to 1000."""
    k = len(d)
    if _PAIRWISE_OK[0] is None:
        _PAIRWISE_OK[0] = _pairwise_matches_numpy()
    if not _PAIRWISE_OK[0]:
        return float(np.add.reduce(np.fromiter(d, float, k))) / k
    return (0.0 + _pairwise(list(d), 0, k)) / k


_PAIRWISE_OK: list = [None]


def _pairwise_matches_numpy() -> bool:
    """Whether this numpy's ``np.add.reduce`` sums as :func:`_mean` does (numpy 2's): a few
    random windows of the lengths that take each branch, and eight -0.0. Once per process;
    otherwise :func:`_mean` calls numpy."""
    rng = np.random.default_rng(16)
    for n in (1, 2, 7, 8, 9, 10, 17, 128, 129, 300):
        v = rng.normal(size=n) * 10.0 ** rng.uniform(-6.0, 6.0, n)
        if (0.0 + _pairwise(v.tolist(), 0, n)).hex() != float(np.add.reduce(v)).hex():
            return False
    z = np.full(8, -0.0)
    return (0.0 + _pairwise(z.tolist(), 0, 8)).hex() == float(np.add.reduce(z)).hex()


def _pairwise(a: list, lo: int, n: int) -> float:
    """numpy's ``pairwise_sum`` (numpy/_core/src/umath/loops_utils.h.src) of
    ``a[lo:lo + n]``: below 8 values a sum from +0.0; up to 128 eight running sums over
    the values with the same index mod 8, added as ((0+1)+(2+3))+((4+5)+(6+7)), then the
    rest one by one; above 128 the two halves (the first a multiple of 8 long), each so."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = a[lo:lo + 8]
        m = lo + n - n % 8
        for i in range(lo + 8, m, 8):
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        for i in range(m, lo + n):
            res += a[i]
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise(a, lo, n2) + _pairwise(a, lo + n2, n - n2)


def _floats3(r) -> tuple[float, float, float]:
    """``np.asarray(r, dtype=float).reshape(3)`` as three floats."""
    if type(r) is np.ndarray and r.dtype == _F64 and r.shape == (3,):
        return tuple(r.tolist())
    return tuple(np.asarray(r, dtype=float).reshape(3).tolist())


def _column_means(rows) -> tuple[float, float, float]:
    """``np.add.reduce(np.array(rows), axis=0) / len(rows)`` of a non-empty sequence of
    (x, y, ψ) float triples, bit for bit: numpy reduces a C-ordered (k, 3) array over axis 0
    row after row, from the first row on (a sequential sum per column, checked in
    tests/test_sim_speed.py), and so does this."""
    it = iter(rows)
    a, b, c = next(it)
    for x, y, z in it:
        a += x
        b += y
        c += z
    k = len(rows)
    return a / k, b / k, c / k


class _Source:
    """Windows and switching state of one position source."""

    def __init__(self, name: str, cfg: FusionConfig, prior_m: float, prior_rad: float) -> None:
        self.name = name
        self.poses: deque[tuple[float, float, float]] = deque(maxlen=max(cfg.frozen_samples, 1))
        """The last logged (finite) poses as float triples, for the frozen test."""
        self.res_pos: deque[float] = deque(maxlen=cfg.window_samples)
        self.res_psi: deque[float] = deque(maxlen=cfg.window_samples)
        self.dev: deque[tuple[float, float, float]] = deque(maxlen=cfg.window_samples)
        """|η_ref - η_s| per update (eq. 6.35), only while both are valid: (x, y, ψ)."""
        self.prior = (prior_m, prior_rad)
        self.in_use = False
        self.ever_used = False
        self.streak = 0


class PositionFusion:
    """Inverse-variance fusion with loss-of-signal detection (module docstring).

    ``update(poses, residuals=None) -> FusionResult`` with ``poses`` = {source: (3,) pose
    or None} and ``residuals`` = {source: (3,) observer residual ỹ or None}, source names
    from ``cfg.sources`` (missing keys count as None).  ``reset()`` forgets everything.
    """

    def __init__(self, cfg: FusionConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else FusionConfig()
        self.reference = self.cfg.sources[0]
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self._src = {n: _Source(n, c, float(c.prior_sigma_m[i]), float(c.prior_sigma_rad[i]))
                     for i, n in enumerate(c.sources)}

    # ------------------------------------------------------------------ helpers
    def _sigma(self, s: _Source) -> tuple[float, float]:
        """(σ_pos, σ_ψ) of a source from its residual window (eq. 6.34)."""
        c = self.cfg
        if not s.res_pos:
            return s.prior
        mp = _mean(s.res_pos)
        mr = _mean(s.res_psi)
        if c.residual_is_variance:
            sp, sr = math.sqrt(max(mp, 0.0)), math.sqrt(max(mr, 0.0))
        else:
            sp, sr = _SQRT_HALF_PI * mp, _SQRT_HALF_PI * mr
        return max(sp, c.sigma_floor_m), max(sr, c.sigma_floor_rad)

    @staticmethod
    def _pose(p: ArrayLike | None) -> tuple[np.ndarray | None, str]:
        if p is None:
            return None, "missing"
        if type(p) is np.ndarray and p.dtype == _F64 and p.shape == (3,):
            a = p  # what asarray and reshape(-1) return for it
        else:
            a = np.asarray(p, dtype=float).reshape(-1)
        if a.shape != (3,):
            raise ValueError(f"a pose has 3 values [x, y, psi], got shape {np.shape(p)}")
        a0, a1, a2 = a.tolist()
        if not (math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2)):
            return None, "nan"
        return a, ""

    def _fault(self, s: _Source, pose: np.ndarray, res: np.ndarray | None,
               ref_pose: np.ndarray | None) -> str:
        """Health checks 2-4 (the pose is finite); '' when healthy."""
        c = self.cfg
        pt = tuple(pose.tolist())
        s.poses.append(pt)
        if len(s.poses) == s.poses.maxlen:
            first = s.poses[0]  # finite poses: == on the values is np.array_equal
            if all(q == first for q in s.poses):
                return "frozen"
        if s.name != self.reference:
            if ref_pose is None:
                s.dev.clear()  # the reference is out: no comparison (ch. 6.5.2)
            else:
                r0, r1, r2 = ref_pose.tolist()
                p0, p1, p2 = pt
                d = (abs(r0 - p0), abs(r1 - p1), abs(ssa(r2 - p2)))
                s.dev.append(d)
                if (d[0] > c.instant_deviation_limit_m or d[1] > c.instant_deviation_limit_m
                        or d[2] > c.instant_deviation_limit_rad):
                    return "instant_deviation"
                m = _column_means(s.dev)  # eq. 6.35 (np.mean over axis 0, bit for bit)
                if (m[0] > c.mean_deviation_limit_m or m[1] > c.mean_deviation_limit_m
                        or m[2] > c.mean_deviation_limit_rad):  # eq. 6.36
                    return "mean_deviation"
        if res is not None and c.residual_limit_m > 0.0:
            if abs(res[0]) > c.residual_limit_m or abs(res[1]) > c.residual_limit_m:
                return "residual"
        return ""

    # ------------------------------------------------------------------ update
    def update(self, poses: Mapping[str, ArrayLike | None],
               residuals: Mapping[str, ArrayLike | None] | None = None) -> FusionResult:
        c = self.cfg
        src = self._src
        if not (all(n in src for n in poses) and (not residuals
                                                  or all(n in src for n in residuals))):
            unknown = set(poses) - set(src)
            if residuals:
                unknown |= set(residuals) - set(src)
            raise ValueError(f"unknown fusion source(s) {sorted(unknown)}; known: {list(src)}")
        residuals = residuals or {}
        parsed: dict[str, tuple[np.ndarray | None, str]] = {n: self._pose(poses.get(n))
                                                              for n in src}
        res: dict[str, tuple[float, float, float] | None] = {}
        for n in src:
            r = residuals.get(n)
            if r is not None:
                # as floats: the |ỹ| windows then hold floats (the same values and sums as
                # the float64 scalars of the array; Python arithmetic on them is faster)
                r0, r1, r2 = r = _floats3(r)
                if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(r2)):
                    r = None
            res[n] = r

        health: dict[str, dict] = {}
        ref_pose: np.ndarray | None = None
        for n, s in self._src.items():  # the reference comes first (cfg.sources order)
            pose, reason = parsed[n]
            if pose is not None:
                reason = self._fault(s, pose, res[n], ref_pose)
            if reason:
                s.in_use = False
                s.streak = 0
                health[n] = {"ok": False, "reason": reason}
            else:
                r = res[n]
                if r is not None:  # eq. 6.34 windows of |ỹ|
                    s.res_pos.append(0.5 * (abs(r[0]) + abs(r[1])))
                    s.res_psi.append(abs(r[2]))
                s.streak += 1
                need = c.recover_samples if s.ever_used else c.frozen_samples
                if not s.in_use and s.streak >= need:
                    s.in_use = s.ever_used = True
                health[n] = {"ok": s.in_use, "reason": "ok" if s.in_use else "recovering"}
            if n == self.reference:
                # Compare the others with the reference only while it is itself healthy.
                ref_pose = pose if (pose is not None and not reason) else None

        used = [n for n, s in self._src.items() if s.in_use]
        sig = {n: self._sigma(s) for n, s in self._src.items()}
        source_sigma = {n: np.array(v) for n, v in sig.items()}
        if not used:
            zero = {n: 0.0 for n in self._src}
            return FusionResult(None, zero, health, None, dict(zero), source_sigma)
        ip = {n: 1.0 / sig[n][0] ** 2 for n in used}
        ih = {n: 1.0 / sig[n][1] ** 2 for n in used}
        sp, sh = sum(ip.values()), sum(ih.values())
        wp = {n: (ip[n] / sp if n in ip else 0.0) for n in self._src}
        wh = {n: (ih[n] / sh if n in ih else 0.0) for n in self._src}
        P = {n: parsed[n][0] for n in used}
        if len(used) == 1:
            eta = P[used[0]].copy()  # "equal to the remaining signal" (ch. 6.5.2)
            if not -math.pi <= eta[2] < math.pi:
                eta[2] = ssa(eta[2])
        else:
            # eq. 6.32: sum(wp[n] * P[n][:2] for n in used) element by element (from int 0)
            x = y = 0
            for n in used:
                w = wp[n]
                px, py, _ = P[n].tolist()
                x = x + w * px
                y = y + w * py
            anchor = max(used, key=lambda n: wh[n])
            psi0 = float(P[anchor][2])
            psi = ssa(psi0 + sum(wh[n] * ssa(float(P[n][2]) - psi0) for n in used))
            eta = np.array([x, y, psi])
        sigma = np.array([math.sqrt(1.0 / sp), math.sqrt(1.0 / sp), math.sqrt(1.0 / sh)])  # eq. 6.33
        return FusionResult(eta, wp, health, sigma, wh, source_sigma)
