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
    """``float(np.mean(d))`` of a non-empty deque of floats, bit for bit: ``np.mean`` is the
    ``np.add.reduce`` of the same float64 array divided by the count, without its wrapper
    (and the array is made from the deque without numpy's generic sequence path)."""
    k = len(d)
    return float(np.add.reduce(np.fromiter(d, float, k))) / k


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
        unknown = set(poses) - set(self._src)
        if residuals:
            unknown |= set(residuals) - set(self._src)
        if unknown:
            raise ValueError(f"unknown fusion source(s) {sorted(unknown)}; known: {list(self._src)}")
        residuals = residuals or {}
        parsed: dict[str, tuple[np.ndarray | None, str]] = {n: self._pose(poses.get(n))
                                                              for n in self._src}
        res: dict[str, np.ndarray | None] = {}
        for n in self._src:
            r = residuals.get(n)
            if r is not None:
                r = np.asarray(r, dtype=float).reshape(3)
                if not (math.isfinite(r[0]) and math.isfinite(r[1]) and math.isfinite(r[2])):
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
